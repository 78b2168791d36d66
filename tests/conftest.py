"""Shared helpers for the Python test-suite of `physalpaca`.

Everything here is an *independent* NumPy reference of the equations in
docs/design.md (sections 1-4), written from the document and not from the Rust
code, plus small assertion helpers for the error contract.

The test modules import these with ``from conftest import ...``; the tests
directory is put on ``sys.path`` below so that this works under every pytest
import mode.
"""

import math
import os
import re
import sys

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

G = 9.81

# --------------------------------------------------------------------------
# docs/design.md#true-dynamics: true cart-pole dynamics and classic RK4
# --------------------------------------------------------------------------


def ref_derivative(s, force, m_p, l, m_c=1.0, g=G, b_c=0.0, b_p=0.0, mu=0.0):
    """ds/dt of docs/design.md#true-dynamics, with cart friction b_c, pivot damping b_p
    and Coulomb cart friction mu (smoothed as mu·tanh(v / 0.01))."""
    x, v, th, om = s
    sn, cs = math.sin(th), math.cos(th)
    d = m_c + m_p * sn * sn
    xdd = (force - b_c * v - mu * math.tanh(v / 0.01) + m_p * g * sn * cs + m_p * l * om * om * sn + b_p * om * cs / l) / d
    thdd = -(xdd * cs + g * sn) / l - b_p * om / (m_p * l * l)
    return np.array([v, xdd, om, thdd])


def ref_step(s, force, m_p, l, m_c=1.0, g=G, b_c=0.0, b_p=0.0, dt=0.05, substeps=1, mu=0.0, applied=None):
    """One step of length dt: `substeps` classic RK4 steps, the force held constant,
    or, given ``applied = (a0, tau)``, the force of a first-order lag from a0 towards it."""
    s = np.asarray(s, dtype=np.float64).copy()
    h = dt / substeps
    force_at = (lambda t: force) if applied is None else (  # noqa: E731
        lambda t: force + (applied[0] - force) * math.exp(-t / applied[1]))
    f = lambda z, t: ref_derivative(z, force_at(t), m_p, l, m_c, g, b_c, b_p, mu)  # noqa: E731
    for i in range(substeps):
        t = i * h
        k1 = f(s, t)
        k2 = f(s + 0.5 * h * k1, t + 0.5 * h)
        k3 = f(s + 0.5 * h * k2, t + 0.5 * h)
        k4 = f(s + h * k3, t + h)
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return s


def ref_rollout(s0, forces, tau=0.0, **kw):
    """(T+1, 4) states, the first one s0; with ``tau`` > 0 through a lagged actuator at rest."""
    out = [np.asarray(s0, dtype=np.float64)]
    a = 0.0
    for f in forces:
        applied = (a, tau) if tau > 0 else None
        out.append(ref_step(out[-1], float(f), applied=applied, **kw))
        if tau > 0:
            a = float(f) + (a - float(f)) * math.exp(-kw.get("dt", 0.05) / tau)
    return np.array(out)


def ref_energy(s, m_p, l, m_c=1.0, g=G):
    _, v, th, om = s
    return (
        0.5 * (m_c + m_p) * v * v
        + m_p * l * v * om * math.cos(th)
        + 0.5 * m_p * l * l * om * om
        - m_p * g * l * math.cos(th)
    )


# --------------------------------------------------------------------------
# docs/design.md#2-nominal-model-and-baselines: nominal model, affine in theta_nom = [m_p, m_p*l]
# --------------------------------------------------------------------------


def ref_features(s, force, m_c=1.0, g=G, l_est=1.0, dt=0.05):
    """(Phi_nom (4, 2), phi_nom (4,)) of docs/design.md#2-nominal-model-and-baselines."""
    _, v, th, om = s
    sn, cs = math.sin(th), math.cos(th)
    Phi = np.zeros((4, 2))
    Phi[1, 0] = dt * g * sn * cs / m_c
    Phi[1, 1] = dt * om * om * sn / m_c
    Phi[3, 0] = dt * (-g * sn - l_est * om * om * sn * cs) / (l_est * m_c)
    phi = np.array(
        [
            dt * v,
            dt * force / m_c,
            dt * om,
            dt * (-force * cs - m_c * g * sn) / (l_est * m_c),
        ]
    )
    return Phi, phi


# --------------------------------------------------------------------------
# docs/design.md#4-posterior-update: Bayesian linear regression references
# --------------------------------------------------------------------------


def random_spd(rng, n, jitter):
    a = rng.normal(size=(n, n))
    m = a @ a.T / n + jitter * np.eye(n)
    return 0.5 * (m + m.T)  # exactly symmetric


def info_form(mu0, P0, Se, obs):
    """Batch closed form after the observations `obs` = [(Phi, b, y), ...]."""
    P0i = np.linalg.inv(P0)
    Sei = np.linalg.inv(Se)
    info = P0i.copy()
    eta = P0i @ mu0
    for Phi, b, y in obs:
        info += Phi.T @ Sei @ Phi
        eta += Phi.T @ Sei @ (y - b)
    cov = np.linalg.inv(info)
    return np.linalg.solve(info, eta), cov


def kalman_update(mu, P, Se, Phi, b, y, forgetting=1.0):
    """Hand-written measurement update of docs/design.md#4-posterior-update (after P <- P / lambda)."""
    P = P / forgetting
    r = y - Phi @ mu - b
    S = Phi @ P @ Phi.T + Se
    G_ = P @ Phi.T @ np.linalg.inv(S)
    return mu + G_ @ r, P - G_ @ S @ G_.T


def mvn_logpdf(y, mean, S):
    """Direct log N(y; mean, S): -0.5 r' S^-1 r - 0.5 log det S - 2 log 2 pi."""
    r = y - mean
    sign, logdet = np.linalg.slogdet(S)
    assert sign > 0
    return -0.5 * r @ np.linalg.solve(S, r) - 0.5 * logdet - 2.0 * math.log(2.0 * math.pi)


def rel_err(a, b):
    """max |a - b| / max |b| (b is the reference)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# --------------------------------------------------------------------------
# docs/design.md#defaults-and-ranges: excitation
# --------------------------------------------------------------------------


def multisine(rng, T, dt=0.05, amplitude=10.0, f_min=0.1, f_max=2.0, components=6):
    """A band-limited random force: sum of sinusoids, |F| <= amplitude."""
    freq = rng.uniform(f_min, f_max, components)
    phase = rng.uniform(0.0, 2.0 * np.pi, components)
    w = rng.uniform(0.2, 1.0, components)
    w /= w.sum()
    t = np.arange(T) * dt
    return amplitude * (w[None, :] * np.sin(2.0 * np.pi * freq[None, :] * t[:, None] + phase[None, :])).sum(1)


def random_states(rng, n, omega=2.0):
    """x, v in [-1, 1], theta over the whole circle, omega in [-omega, omega]."""
    return np.column_stack(
        [
            rng.uniform(-1, 1, n),
            rng.uniform(-1, 1, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(-omega, omega, n),
        ]
    )


# --------------------------------------------------------------------------
# Error-contract helpers
# --------------------------------------------------------------------------


def assert_student_t_intervals(run):
    """A run's `pred_lo`/`pred_hi` of one Student-t predictive per step are its own
    5%/95% quantiles: `pred_mean ± t95(ν)·sqrt(scale)`, `scale = pred_cov·(ν−2)/ν`,
    against scipy's t.ppf to the Cornish-Fisher expansion's accuracy (3e-4 at
    ν ≥ 4; about 1e-3 below, the first steps' ν = 2·0.95·a₀ = 3.8)."""
    from scipy import stats

    nu = run["dof"][:, None]
    scale_sd = np.sqrt(np.diagonal(run["pred_cov"], axis1=1, axis2=2) * (nu - 2) / nu)
    t95 = stats.t.ppf(0.95, nu)
    tol = np.where(nu >= 4, 2e-4, 2e-3)
    assert np.all(np.abs((run["pred_hi"] - run["pred_mean"]) / scale_sd / t95 - 1) < tol)
    assert np.all(np.abs((run["pred_mean"] - run["pred_lo"]) / scale_sd / t95 - 1) < tol)


def names_argument(msg, name):
    """`name` appears in `msg` as a whole identifier (so `state` does not
    match inside `next_state` or `state0`)."""
    return re.search(r"(?<![A-Za-z0-9_])" + re.escape(name) + r"(?![A-Za-z0-9_])", msg) is not None


def call(fn, *args, **kwargs):
    """Calls fn; returns (True, result) or (False, exception). Fails the test
    at once on a pyo3 PanicException (a BaseException) or any exception that
    is neither ValueError nor TypeError."""
    try:
        return True, fn(*args, **kwargs)
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # noqa: BLE001 - PanicException is a BaseException
        assert type(e).__name__ != "PanicException", f"panic: {e!r}"
        assert isinstance(e, (ValueError, TypeError)), f"{type(e).__name__}: {e}"
        return False, e


def expect_error(cls, fn, *args, **kwargs):
    """Asserts fn(*args) raises an instance of `cls` (never a panic) and
    returns the exception."""
    ok, res = call(fn, *args, **kwargs)
    assert not ok, f"expected {cls}, got a result: {res!r}"
    assert isinstance(res, cls), f"expected {cls}, got {type(res).__name__}: {res}"
    return res


def expect_shape_error(fn, *args, argument, got, expected=None, **kwargs):
    """A ValueError naming `argument`, with the received shape as str(tuple)
    (and the expected one, if given)."""
    e = expect_error(ValueError, fn, *args, **kwargs)
    msg = str(e)
    assert names_argument(msg, argument), f"{argument!r} not named in: {msg}"
    assert str(tuple(got)) in msg, f"received shape {tuple(got)} not in: {msg}"
    if expected is not None:
        assert str(tuple(expected)) in msg, f"expected shape {tuple(expected)} not in: {msg}"
    return e


def expect_named_value_error(fn, *args, argument, **kwargs):
    """A ValueError whose message names `argument` (a str, or a tuple of
    acceptable names)."""
    e = expect_error(ValueError, fn, *args, **kwargs)
    msg = str(e)
    names = (argument,) if isinstance(argument, str) else tuple(argument)
    assert any(names_argument(msg, n) for n in names), f"none of {names} named in: {msg}"
    return e


def random_rollout(m_p=0.3, l=0.9, T=40, seed=0, noise=1e-3):
    """One rollout of the wheel's simulator under a random multisine force
    (|F| ≤ 10 N) from a random state: observed states (T+1, 4) and forces (T,)."""
    import physalpaca

    rng = np.random.default_rng(seed)
    t = np.arange(T) * 0.05
    forces = sum(w * np.sin(2 * np.pi * f * t + p) for w, f, p in zip(rng.uniform(0.2, 1, 6), rng.uniform(0.1, 2, 6), rng.uniform(0, 6.28, 6)))
    forces = 10 * forces / 6
    s0 = np.array([[rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-np.pi, np.pi), rng.uniform(-2, 2)]])
    states = physalpaca.simulate_batch([[m_p, l]], s0, forces[None], substeps=4, noise_std=noise, seed=seed)[0]
    return states, forces


def ref_shaped_noise(est, state):
    """Σ_ε scaled row by row by the estimator's noise shape at the state's
    |ω| (docs/design.md#noise-shape; ``np.interp`` is flat beyond the last knot)."""
    noise = np.asarray(est.noise_cov)
    shape = est.noise_shape
    if shape is None:
        return noise
    lg = [np.interp(abs(state[3]), shape["knots"], row) for row in shape["log_gain"]]
    d = np.sqrt(np.exp(lg))
    return noise * np.outer(d, d)
