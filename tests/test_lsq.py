"""The least-squares baselines of docs/design.md#classical-baselines: nominal-ls and inverse-ls."""

import numpy as np
import pytest

import physalpaca as pa
from conftest import expect_error, expect_named_value_error, multisine, names_argument, random_states, ref_features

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


def _inverse_ls_errors(m_p, l, seed, rollouts=20, steps=20, noise_std=1e-3, damping=(0.0, 0.0), friction=False):
    """Median relative errors of m_p and l over `rollouts` simulated rollouts;
    with `friction`, also the median absolute errors of b_c and b_p."""
    rng = np.random.default_rng(seed)
    params = np.tile([m_p, l, *damping], (rollouts, 1))
    states0 = random_states(rng, rollouts)
    forces = np.array([multisine(rng, steps) for _ in range(rollouts)])
    assert np.max(np.abs(forces)) <= 10.0
    obs = pa.simulate_batch(params, states0, forces, dt=0.05, substeps=4, noise_std=noise_std, seed=seed)
    em, el, ef = [], [], []
    for i in range(rollouts):
        ls = pa.InverseLeastSquares(cart_mass=1.0, gravity=9.81, dt=0.05, friction=friction)
        for k in range(steps):
            ls.update(obs[i, k], float(forces[i, k]), obs[i, k + 1])
        assert ls.count == steps
        est = ls.estimate()
        assert isinstance(est, np.ndarray) and est.shape == (2,) and est.dtype == np.float64
        em.append(abs(est[0] / m_p - 1.0))
        el.append(abs(est[1] / l - 1.0))
        if friction:
            fr = ls.friction_estimate()
            assert isinstance(fr, np.ndarray) and fr.shape == (2,) and fr.dtype == np.float64
            ef.append(np.abs(fr - damping))
    if friction:
        return float(np.median(em)), float(np.median(el)), np.median(ef, axis=0)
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


# --------------------------------------------------------------------------
# inverse-ls with friction regressors
# --------------------------------------------------------------------------


def _friction_rows(s, f, s2, m_c=1.0, g=9.81, dt=0.05):
    """The friction-form rows of docs/design.md#classical-baselines, from the
    document: cart [a, α cosθ̄ − ω̄² sinθ̄, v̄] = F − m_c·a, pole [α, ω̄] = −a cosθ̄ − g sinθ̄."""
    a, alpha = (s2[1] - s[1]) / dt, (s2[3] - s[3]) / dt
    dth = (s2[2] - s[2] + np.pi) % (2 * np.pi) - np.pi
    th, om, v = s[2] + dth / 2, (s[3] + s2[3]) / 2, (s[1] + s2[1]) / 2
    cart = ([a, alpha * np.cos(th) - om * om * np.sin(th), v], f - m_c * a)
    pole = ([alpha, om], -a * np.cos(th) - g * np.sin(th))
    return cart, pole


# (m_p, l, b_c, b_p) in the friction scenario's ranges: b_c in [0, 1] N s/m, b_p in [0, 0.05] N m s/rad.
DAMPED = [(0.12, 0.6, 0.3, 0.01), (0.3, 1.0, 1.0, 0.05), (0.48, 1.4, 0.6, 0.03)]


@pytest.mark.parametrize("m_p,l,b_c,b_p", DAMPED)
def test_inverse_ls_with_friction_recovers_pole_and_friction(m_p, l, b_c, b_p):
    """Noisy data (sigma = 1e-3, 20 rollouts x 20 transitions): the friction
    form reads m_p and l to < 2% and the friction to a few hundredths, where
    the frictionless form on the same data is biased by > 10% on m_p."""
    em, el, (ebc, ebp) = _inverse_ls_errors(m_p, l, 7, damping=(b_c, b_p), friction=True)
    assert em < 0.02 and el < 0.02, f"median errors m_p {em:.4f}, l {el:.4f}"
    assert ebc < 0.05 and ebp < 0.005, f"median friction errors b_c {ebc:.4f} N s/m, b_p {ebp:.5f} N m s/rad"
    rm, rl = _inverse_ls_errors(m_p, l, 7, damping=(b_c, b_p))
    assert rm > 0.1 and rm > 10 * em, f"frictionless m_p error {rm:.3f} vs {em:.4f} with friction"


def test_inverse_ls_with_friction_noise_free_and_discretization():
    """Noise-free, what is left is the O(dt²) finite-difference/midpoint error
    (Rust measures ~0.2% at dt = 0.05 s)."""
    em, el, (ebc, ebp) = _inverse_ls_errors(0.3, 1.0, 8, noise_std=0.0, damping=(1.0, 0.05), friction=True)
    assert em < 5e-3 and el < 5e-3, (em, el)
    assert ebc < 1e-2 and ebp < 1.5e-3, (ebc, ebp)


def test_inverse_ls_with_friction_is_the_batch_least_squares_fit():
    """The estimates are the ordinary least-squares solutions of the stacked
    rows, written here from docs/design.md (angles wrapped on purpose)."""
    cp = pa.CartPole(0.25, 0.8, cart_friction=0.4, pivot_damping=0.02, dt=0.05, substeps=4)
    rng = np.random.default_rng(58)
    forces = multisine(rng, 40)
    traj = cp.rollout(random_states(rng, 1, omega=4.0)[0], forces)
    traj[:, 2] = (traj[:, 2] + np.pi) % (2 * np.pi) - np.pi
    ls = pa.InverseLeastSquares(friction=True)
    rows = [_friction_rows(traj[k], f, traj[k + 1]) for k, f in enumerate(forces)]
    for k, f in enumerate(forces):
        ls.update(traj[k], float(f), traj[k + 1])
    cart = np.linalg.lstsq(np.array([r[0][0] for r in rows]), np.array([r[0][1] for r in rows]), rcond=None)[0]
    pole = np.linalg.lstsq(np.array([r[1][0] for r in rows]), np.array([r[1][1] for r in rows]), rcond=None)[0]
    np.testing.assert_allclose(ls.theta(), cart[:2], rtol=1e-9)
    np.testing.assert_allclose(ls.estimate(), [cart[0], pole[0]], rtol=1e-9)
    np.testing.assert_allclose(ls.friction_estimate(), [cart[2], pole[1] * cart[0] * pole[0]], rtol=1e-8)
    np.testing.assert_allclose(ls.estimate(), [0.25, 0.8], rtol=0.01)
    np.testing.assert_allclose(ls.friction_estimate(), [0.4, 0.02], rtol=0.05)


def test_inverse_ls_friction_flag_and_refusals():
    plain, damped = pa.InverseLeastSquares(), pa.InverseLeastSquares(friction=True)
    assert plain.friction is False and damped.friction is True
    with pytest.raises(AttributeError):
        damped.friction = False
    # Keyword-only: a fourth positional argument is refused.
    expect_error(TypeError, pa.InverseLeastSquares, 1.0, 9.81, 0.05, True)
    expect_named_value_error(pa.InverseLeastSquares, cart_mass=0.0, friction=True, argument="cart_mass")
    expect_named_value_error(pa.InverseLeastSquares, dt=float("nan"), friction=True, argument="dt")
    # The frictionless form has no friction to report, whatever it has seen.
    cp = pa.CartPole(0.3, 0.9, cart_friction=0.5, pivot_damping=0.02, substeps=4)
    rng = np.random.default_rng(59)
    forces = multisine(rng, 20)
    traj = cp.rollout(random_states(rng, 1)[0], forces)
    e = expect_error(pa.InvalidInputError, plain.friction_estimate)
    assert names_argument(str(e), "friction"), str(e)
    # Three cart parameters need three transitions.
    for k, f in enumerate(forces):
        if k < 2:
            expect_error(pa.InsufficientDataError, damped.estimate)
            expect_error(pa.InsufficientDataError, damped.friction_estimate)
        plain.update(traj[k], float(f), traj[k + 1])
        damped.update(traj[k], float(f), traj[k + 1])
    plain.estimate()
    e = expect_error(pa.InvalidInputError, plain.friction_estimate)
    assert names_argument(str(e), "friction") and isinstance(e, ValueError)
    # A refused update leaves everything as it was.
    before = (damped.count, damped.theta(), damped.estimate(), damped.friction_estimate())
    for bad in [(traj[0], float("nan"), traj[1]), (traj[0], 0.0, np.array([0.0, 0.0, np.inf, 0.0]))]:
        expect_error(pa.InvalidInputError, damped.update, *bad)
    fast = np.array([0.0, 1e200, 0.5, 0.0])
    expect_error(pa.NumericalError, damped.update, fast, 0.0, fast)
    after = (damped.count, damped.theta(), damped.estimate(), damped.friction_estimate())
    assert before[0] == after[0] == 20
    for x, y in zip(before[1:], after[1:]):
        np.testing.assert_array_equal(x, y)
    # Reset keeps the form.
    damped.reset()
    assert damped.friction is True and damped.count == 0
    expect_error(pa.InsufficientDataError, damped.friction_estimate)
