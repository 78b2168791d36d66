"""The least-squares baselines of docs/design.md#classical-baselines: nominal-ls and inverse-ls."""

import numpy as np
import pytest

import physalpaca as pa
from conftest import expect_error, multisine, random_states, ref_features

# --------------------------------------------------------------------------
# nominal-ls
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "m_c,g,l_est,dt", [(1.0, 9.81, 1.0, 0.05), (1.3, 9.7, 0.8, 0.02), (0.9, 9.81, 1.4, 0.1)]
)
@pytest.mark.parametrize("m_p,l", [(0.27, 1.3), (0.1, 0.5), (0.5, 1.5), (0.05, 2.0)])
def test_nominal_ls_recovers_theta_from_nominal_data(m_c, g, l_est, dt, m_p, l):
    theta = np.array([m_p, m_p * l])
    ls = pa.NominalLeastSquares(cart_mass=m_c, gravity=g, l_est=l_est, dt=dt)
    rng = np.random.default_rng(51)
    states = random_states(rng, 30, omega=3.0)
    forces = rng.uniform(-10, 10, 30)
    for k, (s, f) in enumerate(zip(states, forces)):
        Phi, phi = ref_features(s, f, m_c, g, l_est, dt)
        ls.update(s, float(f), s + Phi @ theta + phi)
        assert ls.count == k + 1
    th = ls.theta()
    assert isinstance(th, np.ndarray) and th.shape == (2,) and th.dtype == np.float64
    np.testing.assert_allclose(th, theta, rtol=0, atol=1e-9)
    est = ls.estimate()
    assert isinstance(est, np.ndarray) and est.shape == (2,) and est.dtype == np.float64
    np.testing.assert_allclose(est, [m_p, l], rtol=1e-9, atol=0)


def test_nominal_ls_along_a_trajectory():
    """Data along one trajectory of the nominal model, as in the Rust test."""
    theta = np.array([0.27, 0.27 * 1.3])
    ls = pa.NominalLeastSquares()
    rng = np.random.default_rng(52)
    s = random_states(rng, 1)[0]
    for f in multisine(rng, 40):
        Phi, phi = ref_features(s, f)
        nxt = s + Phi @ theta + phi
        ls.update(s, float(f), nxt)
        s = nxt
    np.testing.assert_allclose(ls.theta(), theta, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ls.estimate(), [0.27, 1.3], rtol=1e-8, atol=0)


def test_nominal_ls_is_the_batch_least_squares_fit():
    """On data the nominal model does not fit exactly (true dynamics), the
    estimate is the ordinary least-squares solution of the stacked system."""
    cp = pa.CartPole(0.3, 0.9, dt=0.05, substeps=4)
    rng = np.random.default_rng(53)
    s = random_states(rng, 1)[0]
    forces = multisine(rng, 40)
    traj = cp.rollout(s, forces)
    ls = pa.NominalLeastSquares()
    A, r = [], []
    for k, f in enumerate(forces):
        ls.update(traj[k], float(f), traj[k + 1])
        Phi, phi = ref_features(traj[k], f)
        A.append(Phi)
        r.append(traj[k + 1] - traj[k] - phi)
    want = np.linalg.lstsq(np.vstack(A), np.concatenate(r), rcond=None)[0]
    np.testing.assert_allclose(ls.theta(), want, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ls.estimate(), [want[0], want[1] / want[0]], rtol=1e-9)


def test_nominal_ls_needs_excitation():
    ls = pa.NominalLeastSquares()
    assert ls.count == 0
    for method in (ls.theta, ls.estimate):
        e = expect_error(pa.InsufficientDataError, method)
        assert isinstance(e, pa.PhysalpacaError) and isinstance(e, ValueError)
    # Hanging at rest: Phi_nom = 0, nothing is learned, but it is counted.
    rest = np.zeros(4)
    ls.update(rest, 1.0, rest + np.array([0.0, 0.05, 0.0, -0.05]))
    assert ls.count == 1
    expect_error(pa.InsufficientDataError, ls.theta)
    expect_error(pa.InsufficientDataError, ls.estimate)


def test_nominal_ls_reset():
    theta = np.array([0.2, 0.2])
    rng = np.random.default_rng(54)
    data = []
    for s, f in zip(random_states(rng, 10), rng.uniform(-10, 10, 10)):
        Phi, phi = ref_features(s, f)
        data.append((s, float(f), s + Phi @ theta + phi))
    ls = pa.NominalLeastSquares()
    for d in data:
        ls.update(*d)
    first = ls.estimate()
    ls.reset()
    assert ls.count == 0
    expect_error(pa.InsufficientDataError, ls.estimate)
    expect_error(pa.InsufficientDataError, ls.theta)
    for d in data[:5]:
        ls.update(*d)
    fresh = pa.NominalLeastSquares()
    for d in data[:5]:
        fresh.update(*d)
    np.testing.assert_array_equal(ls.theta(), fresh.theta())
    for d in data[5:]:
        ls.update(*d)
    np.testing.assert_array_equal(ls.estimate(), first)
    assert ls.count == 10


# --------------------------------------------------------------------------
# inverse-ls
# --------------------------------------------------------------------------


def _inverse_ls_errors(m_p, l, seed, rollouts=20, steps=20, noise_std=1e-3, damping=(0.0, 0.0)):
    rng = np.random.default_rng(seed)
    params = np.tile([m_p, l, *damping], (rollouts, 1))
    states0 = random_states(rng, rollouts)
    forces = np.array([multisine(rng, steps) for _ in range(rollouts)])
    assert np.max(np.abs(forces)) <= 10.0
    obs = pa.simulate_batch(params, states0, forces, dt=0.05, substeps=4, noise_std=noise_std, seed=seed)
    em, el = [], []
    for i in range(rollouts):
        ls = pa.InverseLeastSquares(cart_mass=1.0, gravity=9.81, dt=0.05)
        for k in range(steps):
            ls.update(obs[i, k], float(forces[i, k]), obs[i, k + 1])
        assert ls.count == steps
        est = ls.estimate()
        assert isinstance(est, np.ndarray) and est.shape == (2,) and est.dtype == np.float64
        em.append(abs(est[0] / m_p - 1.0))
        el.append(abs(est[1] / l - 1.0))
    return float(np.median(em)), float(np.median(el))


@pytest.mark.parametrize("m_p,l,seed", [(0.12, 0.6, 1), (0.3, 1.0, 2), (0.48, 1.4, 3)])
def test_inverse_ls_recovers_pole_from_clean_data(m_p, l, seed):
    em, el = _inverse_ls_errors(m_p, l, seed)
    assert em < 0.02, f"median m_p error {em:.4f}"
    assert el < 0.02, f"median l error {el:.4f}"


def test_inverse_ls_is_misled_by_unmodelled_friction():
    """docs/design.md#classical-baselines: the estimator knows nothing of friction; strong friction
    biases m_p well beyond the clean-data error (so the clean test above
    measures something)."""
    em, _ = _inverse_ls_errors(0.3, 1.0, 4, damping=(1.0, 0.0))
    assert em > 0.05, f"median m_p error {em:.4f} with b_c = 1"


def test_inverse_ls_handles_wrapped_angles():
    """Angles may be wrapped: shifting theta by whole turns changes nothing
    (to rounding)."""
    rng = np.random.default_rng(55)
    cp = pa.CartPole(0.3, 0.9, dt=0.05, substeps=4)
    s0 = random_states(rng, 1)[0]
    forces = multisine(rng, 20)
    traj = cp.rollout(s0, forces)
    a, b = pa.InverseLeastSquares(), pa.InverseLeastSquares()
    shift = np.array([0, 0, 2 * np.pi, 0])
    for k, f in enumerate(forces):
        a.update(traj[k], float(f), traj[k + 1])
        b.update(traj[k] + (k % 3) * shift, float(f), traj[k + 1] - (k % 2) * shift)
    np.testing.assert_allclose(a.estimate(), b.estimate(), rtol=1e-9)
    np.testing.assert_allclose(a.estimate(), [0.3, 0.9], rtol=0.02)


def test_inverse_ls_needs_excitation_and_resets():
    ls = pa.InverseLeastSquares()
    assert ls.count == 0
    e = expect_error(pa.InsufficientDataError, ls.estimate)
    assert isinstance(e, pa.PhysalpacaError)
    s = np.array([0.0, 0.0, 0.5, 0.0])
    # One transition cannot determine two parameters.
    ls.update(s, 1.0, np.array([0.0, 0.05, 0.5, -0.1]))
    assert ls.count == 1
    expect_error(pa.InsufficientDataError, ls.estimate)
    cp = pa.CartPole(0.25, 0.7, dt=0.05, substeps=4)
    rng = np.random.default_rng(56)
    forces = multisine(rng, 20)
    traj = cp.rollout(random_states(rng, 1)[0], forces)
    ls.reset()
    assert ls.count == 0
    expect_error(pa.InsufficientDataError, ls.estimate)
    fresh = pa.InverseLeastSquares()
    for k, f in enumerate(forces):
        ls.update(traj[k], float(f), traj[k + 1])
        fresh.update(traj[k], float(f), traj[k + 1])
    assert ls.count == fresh.count == 20
    np.testing.assert_array_equal(ls.estimate(), fresh.estimate())
    np.testing.assert_allclose(ls.estimate(), [0.25, 0.7], rtol=0.02)


def test_inverse_ls_uses_its_constants():
    """cart_mass, gravity and dt are used: a mismatched dt or cart mass gives
    a visibly different estimate on the same data."""
    rng = np.random.default_rng(57)
    m_c, dt = 1.4, 0.02
    cp = pa.CartPole(0.3, 0.9, cart_mass=m_c, gravity=9.7, dt=dt, substeps=2)
    forces = multisine(rng, 40, dt=dt)
    traj = cp.rollout(random_states(rng, 1)[0], forces)

    def fit(**kw):
        ls = pa.InverseLeastSquares(**kw)
        for k, f in enumerate(forces):
            ls.update(traj[k], float(f), traj[k + 1])
        return ls.estimate()

    right = fit(cart_mass=m_c, gravity=9.7, dt=dt)
    np.testing.assert_allclose(right, [0.3, 0.9], rtol=0.02)
    for wrong in (dict(cart_mass=1.0, gravity=9.7, dt=dt), dict(cart_mass=m_c, gravity=9.7, dt=0.05)):
        assert np.max(np.abs(fit(**wrong) / right - 1.0)) > 0.05, wrong
