"""Whether the force-space rows' propagated sensor noise explains their parameter errors (a batch check).

    python train/scripts/force_gls_check.py [FAMILY] [SIGMA] [TASKS] [STEPS]

On the calibration's tasks (seed 16016; default sines+steps, sigma 1e-3, 40 tasks, 400 steps): the raw
rows of tests/test_force_space.py's NumPy reference (the quadrature pole row at the true coupling), their
noise as the sensor noise (equal on v, theta, omega) propagated through them by central differences at
the true theta, consecutive rows sharing the readings between them (a block-tridiagonal covariance).
Prints the rms over tasks of z = (estimate - truth) / sd for m_p*l and l after 100 and STEPS rows, for
the generalized least squares with that covariance (1: the intervals have the right width) and for
weighted least squares with its diagonal only (what ignoring the rows' correlation gives). The scale is
estimated from the residuals. A diagnosis aid for issue #16 (docs/design.md, "The whitened rows").
"""
import math
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "tests"))
from test_force_space import ref_rows  # noqa: E402
from physalpaca_train import calibration as C  # noqa: E402

fam = sys.argv[1] if len(sys.argv) > 1 else "sines+steps"
sigma = float(sys.argv[2]) if len(sys.argv) > 2 else 1e-3
n_tasks = int(sys.argv[3]) if len(sys.argv) > 3 else 40
T = int(sys.argv[4]) if len(sys.argv) > 4 else 400
t = C.condition_tasks(C.Condition(fam, sigma, False), C.base_draws(16016, fam, 40, 1000), {})
at = (100, T)
gls, diag = {n: [] for n in at}, {n: [] for n in at}
h = 1e-6
for i in range(n_tasks):
    mp, l = t.truth[i]
    theta = np.array([mp, mp * l, 0, l, 0, 0])
    c = -mp * l / (1 + mp)
    S, F = t.states[i], t.forces[i]
    phi, y = np.zeros((2 * T, 6)), np.zeros(2 * T)
    js, je = np.zeros((T, 2, 4)), np.zeros((T, 2, 4))
    for k in range(T):
        phi[2 * k:2 * k + 2], y[2 * k:2 * k + 2] = ref_rows(S[k], F[k], S[k + 1], c)
        for j in range(4):
            for at_end, jac in ((False, js), (True, je)):
                r = []
                for step in (h, -h):
                    s, n = S[k].copy(), S[k + 1].copy()
                    (n if at_end else s)[j] += step
                    p2, y2 = ref_rows(s, F[k], n, c)
                    r.append(y2 - p2 @ theta)
                jac[k, :, j] = (r[0] - r[1]) / (2 * h)
    omega = np.zeros((2 * T, 2 * T))
    for k in range(T):
        omega[2 * k:2 * k + 2, 2 * k:2 * k + 2] = js[k] @ js[k].T + je[k] @ je[k].T
        if k + 1 < T:
            b = je[k] @ js[k + 1].T  # cov(r_k, r_{k+1}): the readings at step k + 1
            omega[2 * k:2 * k + 2, 2 * k + 2:2 * k + 4] = b
            omega[2 * k + 2:2 * k + 4, 2 * k:2 * k + 2] = b.T
    for n in at:
        x, yy, o = phi[:2 * n], y[:2 * n], omega[:2 * n, :2 * n]
        for w, out in ((np.linalg.inv(o), gls), (np.diag(1 / np.diag(o)), diag)):
            a = x.T @ w @ x
            est = np.linalg.solve(a, x.T @ w @ yy)
            e = yy - x @ est
            cov = (e @ w @ e / (2 * n - 6)) * np.linalg.inv(a)
            out[n].append([(est[k] - theta[k]) / math.sqrt(cov[k, k]) for k in (1, 3)])
for n in at:
    g, d = np.array(gls[n]), np.array(diag[n])
    print(f"{fam}, sigma {sigma:g}, n = {n}, {n_tasks} tasks: rms z (m_p*l, l) GLS "
          f"{np.sqrt(np.mean(g[:, 0] ** 2)):.2f} {np.sqrt(np.mean(g[:, 1] ** 2)):.2f} (mean {np.mean(g[:, 0]):+.2f} "
          f"{np.mean(g[:, 1]):+.2f}), diagonal only {np.sqrt(np.mean(d[:, 0] ** 2)):.2f} {np.sqrt(np.mean(d[:, 1] ** 2)):.2f}")
