"""How much of the force-space rows' errors-in-variables bias the first-order compensation removes (a batch check).

    python train/scripts/force_eiv_check.py batch [FAMILY] [SIGMA] [TASKS] [STEPS] [restart] [noangle]
    python train/scripts/force_eiv_check.py montecarlo [STEPS] [DRAWS] [TASK] [restart] [noangle] [linear]

`batch`: on the calibration's tasks (seed 16016; default sines+steps, sigma 1e-2, 40 tasks, 1000 steps,
no friction), the generalized least squares of the raw rows of tests/test_force_space.py's NumPy
reference under the sensor noise propagated through them (as force_gls_check.py; `restart`: independent
across blocks of 8 transitions, as the estimator's whitening), and the same with the first-order
bias-compensated mean, theta - s*A^-1*beta, beta_k = sum(W o E[dPhi_k dr^T]) from the regressors' and the
residual's sensitivities to the readings (Smoothing::Compensated in the core). Prints the mean and rms over
tasks of z = (estimate - truth)/sd of m_p*l and l, and the mean relative error of l, after 100, 300 and
STEPS rows. `noangle` leaves the angle readings noise-free.

`montecarlo`: one task's noise-free states (default task 0, 200 steps) under DRAWS independent draws of
sensor noise (sigma 1e-2): the bias of the GLS estimate over the draws against the first-order formula's
prediction, both in units of the estimate's sd over the draws. `linear` replaces the rows by their
linearization at the noise-free states, so that the model is exactly linear in the noise and the
prediction's only approximation is the expansion itself.

A diagnosis aid for issue #16 (docs/design.md, "The compensated rows"), not part of the evaluation.
"""
import math
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "tests"))
from test_force_space import ref_rows  # noqa: E402
from physalpaca_train import calibration as C  # noqa: E402

H = 1e-6
WINDOW = 8


def sensitivities(S, F, T, theta, c):
    """Rows (2T, 6), (2T,), and per transition the residual's (T, 2, 4) and the regressors' (T, 2, 6, 4)
    sensitivities to the readings at its start and its end, by central differences."""
    phi, y = np.zeros((2 * T, 6)), np.zeros(2 * T)
    js, je = np.zeros((T, 2, 4)), np.zeros((T, 2, 4))
    gs, ge = np.zeros((T, 2, 6, 4)), np.zeros((T, 2, 6, 4))
    for k in range(T):
        phi[2 * k:2 * k + 2], y[2 * k:2 * k + 2] = ref_rows(S[k], F[k], S[k + 1], c)
        for j in range(1, 4):
            for at_end, jac, reg in ((False, js, gs), (True, je, ge)):
                r, p = [], []
                for step in (H, -H):
                    s, n = S[k].copy(), S[k + 1].copy()
                    (n if at_end else s)[j] += step
                    p2, y2 = ref_rows(s, F[k], n, c)
                    r.append(y2 - p2 @ theta)
                    p.append(p2)
                jac[k, :, j] = (r[0] - r[1]) / (2 * H)
                reg[k, :, :, j] = (p[0] - p[1]) / (2 * H)
    return phi, y, (js, je, gs, ge)


def covariances(T, jacs, restart):
    """The rows' noise covariance (2T, 2T) and E[dPhi[:, q] dr^T] per column q, per unit sensor variance."""
    js, je, gs, ge = jacs
    omega, cross = np.zeros((2 * T, 2 * T)), np.zeros((6, 2 * T, 2 * T))
    for k in range(T):
        a = slice(2 * k, 2 * k + 2)
        omega[a, a] = js[k] @ js[k].T + je[k] @ je[k].T
        for q in range(6):
            cross[q][a, a] = gs[k][:, q] @ js[k].T + ge[k][:, q] @ je[k].T
        if k + 1 < T and not (restart and (k + 1) % WINDOW == 0):
            b = slice(2 * k + 2, 2 * k + 4)
            omega[a, b] = je[k] @ js[k + 1].T
            omega[b, a] = omega[a, b].T
            for q in range(6):
                cross[q][a, b] = ge[k][:, q] @ js[k + 1].T  # this row's end reading is the next row's start
                cross[q][b, a] = gs[k + 1][:, q] @ je[k].T
    return omega, cross


def gls(phi, y, omega, cross, n):
    x, yy, w = phi[:2 * n], y[:2 * n], np.linalg.inv(omega[:2 * n, :2 * n])
    ainv = np.linalg.inv(x.T @ w @ x)
    est = ainv @ (x.T @ w @ yy)
    e = yy - x @ est
    s_hat = e @ w @ e / (2 * n - 6)
    beta = np.array([np.sum(w * cross[q][:2 * n, :2 * n]) for q in range(6)])
    return est, ainv, s_hat, beta


def batch(args):
    pos = [a for a in args if a not in ("restart", "noangle")]
    fam = pos[0] if pos else "sines+steps"
    sigma = float(pos[1]) if len(pos) > 1 else 1e-2
    n_tasks = int(pos[2]) if len(pos) > 2 else 40
    T = int(pos[3]) if len(pos) > 3 else 1000
    base = C.base_draws(16016, fam, 40, 1000)
    t = C.condition_tasks(C.Condition(fam, sigma, False), base, {})
    states = t.states - sigma * base.noise * (np.arange(4) == 2) if "noangle" in args else t.states
    at = tuple(sorted({min(100, T), min(300, T), T}))
    res = {n: {"plain": [], "compensated": []} for n in at}
    for i in range(n_tasks):
        mp, l = t.truth[i]
        theta = np.array([mp, mp * l, 0, l, 0, 0])
        phi, y, jacs = sensitivities(states[i], t.forces[i], T, theta, -mp * l / (1 + mp))
        omega, cross = covariances(T, jacs, "restart" in args)
        for n in at:
            est, ainv, s_hat, beta = gls(phi, y, omega, cross, n)
            for key, v in (("plain", est), ("compensated", est - s_hat * ainv @ beta)):
                sd = np.sqrt(s_hat * np.diag(ainv))
                res[n][key].append([(v[1] - theta[1]) / sd[1], (v[3] - l) / sd[3], (v[3] - l) / l])
    label = f"{fam}, sigma {sigma:g}, {n_tasks} tasks" + "".join(f", {a}" for a in args if a in ("restart", "noangle"))
    for n in at:
        for key in ("plain", "compensated"):
            g = np.array(res[n][key])
            print(f"{label}, n = {n}, {key:11s}: mean z (m_p*l, l) {g[:, 0].mean():+.2f} {g[:, 1].mean():+.2f}, "
                  f"rms z {np.sqrt(np.mean(g[:, 0] ** 2)):.2f} {np.sqrt(np.mean(g[:, 1] ** 2)):.2f}, "
                  f"mean l error {100 * g[:, 2].mean():+.4f}%")


def montecarlo(args):
    pos = [a for a in args if a not in ("restart", "noangle", "linear")]
    T = int(pos[0]) if pos else 200
    draws = int(pos[1]) if len(pos) > 1 else 200
    task = int(pos[2]) if len(pos) > 2 else 0
    sigma, fam = 1e-2, "sines+steps"
    base = C.base_draws(16016, fam, 40, 1000)
    t = C.condition_tasks(C.Condition(fam, sigma, False), base, {})
    clean, F = t.states[task] - sigma * base.noise[task], t.forces[task]
    mp, l = t.truth[task]
    theta, c = np.array([mp, mp * l, 0, l, 0, 0]), -mp * l / (1 + mp)
    if "linear" in args:
        phi0, y0, fixed = sensitivities(clean, F, T, theta, c)
        omega, cross = covariances(T, fixed, "restart" in args)
    rng = np.random.default_rng(1)
    errs, preds = [], []
    for _ in range(draws):
        noise = rng.standard_normal(clean.shape) * sigma
        noise[:, 0] = 0
        if "noangle" in args:
            noise[:, 2] = 0
        if "linear" in args:
            js, je, gs, ge = fixed
            dphi = np.einsum("kiqj,kj->kiq", gs, noise[:T]) + np.einsum("kiqj,kj->kiq", ge, noise[1:T + 1])
            dr = np.einsum("kij,kj->ki", js, noise[:T]) + np.einsum("kij,kj->ki", je, noise[1:T + 1])
            phi = phi0 + dphi.reshape(2 * T, 6)
            y = y0 + (dr + dphi @ theta).reshape(2 * T)
        else:
            phi, y, jacs = sensitivities(clean + noise, F, T, theta, c)
            omega, cross = covariances(T, jacs, "restart" in args)
        est, ainv, _, beta = gls(phi, y, omega, cross, T)
        errs.append(est - theta)
        preds.append(sigma**2 * ainv @ beta)
    errs, preds = np.array(errs), np.array(preds)
    sd = errs.std(axis=0)
    label = f"task {task}, {T} steps, {draws} draws" + "".join(f", {a}" for a in args if a in ("restart", "noangle", "linear"))
    for k, name in ((1, "m_p*l"), (3, "l")):
        print(f"{label}: {name} bias {errs[:, k].mean() / sd[k]:+.3f} sd (se {1 / math.sqrt(draws):.3f}), "
              f"first-order prediction {preds[:, k].mean() / sd[k]:+.3f} sd")


if __name__ == "__main__":
    mode, rest = (sys.argv[1], sys.argv[2:]) if len(sys.argv) > 1 else ("batch", [])
    {"batch": batch, "montecarlo": montecarlo}[mode](rest)
