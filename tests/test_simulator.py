"""CartPole and simulate_batch against an independent NumPy RK4 of docs/design.md#true-dynamics."""

import math

import numpy as np
import pytest

import physalpaca as pa
from conftest import multisine, random_states, ref_energy, ref_rollout, ref_step

# (m_p, l, m_c, g, b_c, b_p): in range, out of range, and with friction/damping.
PLANTS = [
    (0.2, 1.0, 1.0, 9.81, 0.0, 0.0),
    (0.1, 0.5, 1.0, 9.81, 0.0, 0.0),
    (0.5, 1.5, 1.3, 9.7, 0.0, 0.0),
    (0.05, 2.0, 1.5, 9.81, 0.0, 0.0),
    (0.3, 0.8, 1.0, 9.81, 0.7, 0.0),
    (0.3, 0.8, 1.0, 9.81, 0.0, 0.04),
    (0.4, 1.2, 0.8, 9.81, 0.5, 0.02),
]


def _cp(plant, dt=0.05, substeps=1):
    m_p, l, m_c, g, b_c, b_p = plant
    return pa.CartPole(m_p, l, cart_mass=m_c, gravity=g, cart_friction=b_c, pivot_damping=b_p, dt=dt, substeps=substeps)


def _ref_kw(plant, dt=0.05, substeps=1):
    m_p, l, m_c, g, b_c, b_p = plant
    return dict(m_p=m_p, l=l, m_c=m_c, g=g, b_c=b_c, b_p=b_p, dt=dt, substeps=substeps)


def test_version_and_exception_hierarchy():
    assert isinstance(pa.__version__, str) and pa.__version__
    assert issubclass(pa.PhysalpacaError, ValueError)
    for cls in (pa.InvalidInputError, pa.NumericalError, pa.InsufficientDataError):
        assert issubclass(cls, pa.PhysalpacaError)
        assert issubclass(cls, ValueError)
    assert not issubclass(pa.NumericalError, pa.InvalidInputError)
    assert not issubclass(pa.InsufficientDataError, pa.InvalidInputError)


def test_constructor_defaults_and_properties():
    cp = pa.CartPole(0.2, 1.0)
    assert (cp.pole_mass, cp.pole_length) == (0.2, 1.0)
    assert (cp.cart_mass, cp.gravity, cp.cart_friction, cp.pivot_damping) == (1.0, 9.81, 0.0, 0.0)
    assert cp.dt == 0.05 and cp.substeps == 1
    assert isinstance(cp.substeps, int)
    cp = pa.CartPole(0.3, 0.8, cart_mass=1.2, gravity=9.7, cart_friction=0.1, pivot_damping=0.01, dt=0.02, substeps=3)
    assert (cp.pole_mass, cp.pole_length, cp.cart_mass, cp.gravity) == (0.3, 0.8, 1.2, 9.7)
    assert (cp.cart_friction, cp.pivot_damping, cp.dt, cp.substeps) == (0.1, 0.01, 0.02, 3)
    # Boundary values that are physical: g = 0, no friction.
    assert pa.CartPole(0.2, 1.0, gravity=0.0).gravity == 0.0


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("dt,substeps", [(0.05, 1), (0.05, 4), (0.02, 2), (0.1, 3)])
def test_step_matches_numpy_rk4(plant, dt, substeps):
    cp = _cp(plant, dt, substeps)
    rng = np.random.default_rng(11)
    states = random_states(rng, 20, omega=4.0)
    forces = rng.uniform(-10, 10, 20)
    for s, f in zip(states, forces):
        got = cp.step(s, float(f))
        assert isinstance(got, np.ndarray) and got.dtype == np.float64 and got.shape == (4,)
        want = ref_step(s, f, **_ref_kw(plant, dt, substeps))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("substeps", [1, 4])
def test_rollout_matches_numpy_rk4(plant, substeps):
    cp = _cp(plant, 0.05, substeps)
    rng = np.random.default_rng(12)
    for s0 in random_states(rng, 3):
        forces = multisine(rng, 60)
        got = cp.rollout(s0, forces)
        assert got.shape == (61, 4) and got.dtype == np.float64
        np.testing.assert_array_equal(got[0], s0)
        want = ref_rollout(s0, forces, **_ref_kw(plant, 0.05, substeps))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)


def test_reference_is_discriminating():
    """The 1e-10 comparisons above would catch dropped friction, damping,
    sub-steps or a mis-held force: each changes a 60-step rollout by far more."""
    rng = np.random.default_rng(13)
    s0 = random_states(rng, 1)[0]
    forces = multisine(rng, 60)
    base = _ref_kw(PLANTS[-1], 0.05, 4)
    ref = ref_rollout(s0, forces, **base)
    for change in [dict(b_c=0.0), dict(b_p=0.0), dict(substeps=1), dict(m_c=1.0), dict(g=9.81 * 1.01)]:
        other = ref_rollout(s0, forces, **{**base, **change})
        assert np.max(np.abs(other - ref)) > 1e-6, change
    shifted = ref_rollout(s0, np.concatenate([[0.0], forces[:-1]]), **base)
    assert np.max(np.abs(shifted - ref)) > 1e-3
    # And the simulator agrees with the full reference, not the variants.
    got = _cp(PLANTS[-1], 0.05, 4).rollout(s0, forces)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10)


def test_rollout_equals_repeated_steps_exactly():
    cp = _cp(PLANTS[4], 0.05, 2)
    rng = np.random.default_rng(14)
    s0 = random_states(rng, 1)[0]
    forces = multisine(rng, 25)
    traj = cp.rollout(s0, forces)
    s = s0.copy()
    for k, f in enumerate(forces):
        s = cp.step(s, float(f))
        np.testing.assert_array_equal(traj[k + 1], s)


def test_step_and_rollout_do_not_modify_inputs():
    cp = _cp(PLANTS[0])
    s0 = np.array([0.1, -0.2, 2.0, 1.0])
    forces = np.array([1.0, -2.0, 3.0])
    keep_s, keep_f = s0.copy(), forces.copy()
    cp.step(s0, 1.0)
    cp.rollout(s0, forces)
    np.testing.assert_array_equal(s0, keep_s)
    np.testing.assert_array_equal(forces, keep_f)


def test_hanging_pole_at_rest_stays_at_rest():
    for plant in PLANTS:
        s = np.array([0.3, 0.0, 0.0, 0.0])
        np.testing.assert_array_equal(_cp(plant).step(s, 0.0), s)


@pytest.mark.parametrize("plant", PLANTS)
def test_energy_matches_formula(plant):
    m_p, l, m_c, g, _, _ = plant
    cp = _cp(plant)
    rng = np.random.default_rng(15)
    for s in random_states(rng, 20, omega=5.0):
        e = cp.energy(s)
        assert isinstance(e, float)
        want = ref_energy(s, m_p, l, m_c, g)
        assert abs(e - want) <= 1e-12 * max(1.0, abs(want))


def test_energy_conserved_without_force_and_decreases_with_damping():
    free = pa.CartPole(0.3, 0.9, dt=0.005)
    s0 = np.array([0.0, 0.5, 1.0, 4.0])
    traj = free.rollout(s0, np.zeros(1000))
    e = np.array([free.energy(s) for s in traj])
    scale = max(abs(e[0]), 0.3 * 9.81 * 0.9)
    assert np.max(np.abs(e - e[0])) / scale < 1e-6
    damped = pa.CartPole(0.3, 0.9, cart_friction=0.5, pivot_damping=0.02, dt=0.005)
    traj = damped.rollout(s0, np.zeros(1000))
    e = np.array([damped.energy(s) for s in traj])
    assert np.all(np.diff(e) <= 1e-6 * scale)
    assert e[-1] < e[0] - 1e-2 * scale


# --------------------------------------------------------------------------
# simulate_batch
# --------------------------------------------------------------------------


def _batch_inputs(rng, n, t, with_damping):
    m_p = rng.uniform(0.1, 0.5, n)
    l = rng.uniform(0.5, 1.5, n)
    cols = [m_p, l]
    if with_damping:
        cols += [rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 0.05, n)]
    params = np.column_stack(cols)
    states0 = random_states(rng, n)
    forces = np.array([multisine(rng, t) for _ in range(n)])
    return params, states0, forces


@pytest.mark.parametrize("with_damping", [False, True])
@pytest.mark.parametrize("dt,substeps,m_c,g", [(0.05, 1, 1.0, 9.81), (0.05, 4, 1.0, 9.81), (0.02, 2, 1.4, 9.7)])
def test_simulate_batch_equals_per_row_rollout(with_damping, dt, substeps, m_c, g):
    rng = np.random.default_rng(21)
    n, t = 7, 30
    params, states0, forces = _batch_inputs(rng, n, t, with_damping)
    out = pa.simulate_batch(params, states0, forces, dt=dt, substeps=substeps, cart_mass=m_c, gravity=g)
    assert isinstance(out, np.ndarray) and out.dtype == np.float64
    assert out.shape == (n, t + 1, 4)
    np.testing.assert_array_equal(out[:, 0, :], states0)
    for i in range(n):
        b_c, b_p = (params[i, 2], params[i, 3]) if with_damping else (0.0, 0.0)
        cp = pa.CartPole(
            params[i, 0],
            params[i, 1],
            cart_mass=m_c,
            gravity=g,
            cart_friction=b_c,
            pivot_damping=b_p,
            dt=dt,
            substeps=substeps,
        )
        np.testing.assert_allclose(out[i], cp.rollout(states0[i], forces[i]), rtol=0, atol=1e-12)
        want = ref_rollout(
            states0[i], forces[i], m_p=params[i, 0], l=params[i, 1], m_c=m_c, g=g, b_c=b_c, b_p=b_p, dt=dt, substeps=substeps
        )
        np.testing.assert_allclose(out[i], want, rtol=0, atol=1e-10)


def test_simulate_batch_defaults():
    rng = np.random.default_rng(22)
    params, states0, forces = _batch_inputs(rng, 3, 10, False)
    out = pa.simulate_batch(params, states0, forces)
    for i in range(3):
        want = pa.CartPole(params[i, 0], params[i, 1]).rollout(states0[i], forces[i])
        np.testing.assert_allclose(out[i], want, rtol=0, atol=1e-12)


def test_simulate_batch_zero_damping_columns_equal_two_columns():
    rng = np.random.default_rng(23)
    params, states0, forces = _batch_inputs(rng, 4, 15, False)
    p4 = np.column_stack([params, np.zeros((4, 2))])
    a = pa.simulate_batch(params, states0, forces, substeps=2)
    b = pa.simulate_batch(p4, states0, forces, substeps=2)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_simulate_batch_options_are_keyword_only():
    rng = np.random.default_rng(24)
    params, states0, forces = _batch_inputs(rng, 2, 5, False)
    with pytest.raises(TypeError):
        pa.simulate_batch(params, states0, forces, 0.05)


def test_simulate_batch_does_not_modify_inputs():
    rng = np.random.default_rng(25)
    params, states0, forces = _batch_inputs(rng, 3, 8, True)
    keep = [a.copy() for a in (params, states0, forces)]
    pa.simulate_batch(params, states0, forces, noise_std=0.1, seed=3)
    for a, k in zip((params, states0, forces), keep):
        np.testing.assert_array_equal(a, k)


# --------------------------------------------------------------------------
# Observation noise
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def noise_case():
    rng = np.random.default_rng(31)
    n, t = 400, 50
    params, states0, forces = _batch_inputs(rng, n, t, True)
    clean = pa.simulate_batch(params, states0, forces, substeps=2)
    return params, states0, forces, clean


def test_noise_is_reproducible_from_seed(noise_case):
    params, states0, forces, clean = noise_case
    a = pa.simulate_batch(params, states0, forces, substeps=2, noise_std=0.01, seed=7)
    b = pa.simulate_batch(params, states0, forces, substeps=2, noise_std=0.01, seed=7)
    c = pa.simulate_batch(params, states0, forces, substeps=2, noise_std=0.01, seed=8)
    np.testing.assert_array_equal(a, b)
    assert a.shape == c.shape == clean.shape
    # Different seeds: different noise nearly everywhere.
    assert np.mean(a == c) < 1e-3
    # And the noise is not simply clean + 0 with another seed.
    assert np.mean(a == clean) < 1e-3


def test_zero_noise_equals_clean(noise_case):
    params, states0, forces, clean = noise_case
    for seed in (0, 7, 12345):
        z = pa.simulate_batch(params, states0, forces, substeps=2, noise_std=0.0, seed=seed)
        np.testing.assert_array_equal(z, clean)


@pytest.mark.parametrize("sigma", [1e-3, 0.05])
def test_noise_statistics(noise_case, sigma):
    params, states0, forces, clean = noise_case
    noisy = pa.simulate_batch(params, states0, forces, substeps=2, noise_std=sigma, seed=99)
    e = noisy - clean
    n = e.size
    # Overall and per state component, the empirical std is within 5%.
    assert abs(e.std() / sigma - 1.0) < 0.05
    for k in range(4):
        assert abs(e[..., k].std() / sigma - 1.0) < 0.05, k
    # Zero mean (5 standard errors).
    assert abs(e.mean()) < 5.0 * sigma / math.sqrt(n)
    # Gaussian rather than, say, uniform: 68.3% within one sigma (uniform: 57.7%).
    frac = np.mean(np.abs(e) < sigma)
    assert abs(frac - 0.6827) < 0.01
    # Observation noise, on every returned row including row 0, not fed back
    # into the dynamics: the same spread at the first and at the last row.
    assert abs(e[:, 0, :].std() / sigma - 1.0) < 0.1
    assert abs(e[:, -1, :].std() / sigma - 1.0) < 0.1
    # Independent over time, components and rollouts.
    flat_t = e.reshape(-1, e.shape[1] * 4)
    lag = np.corrcoef(e[:, :-1, :].ravel(), e[:, 1:, :].ravel())[0, 1]
    assert abs(lag) < 0.05
    comp = np.corrcoef(e[..., 0].ravel(), e[..., 1].ravel())[0, 1]
    assert abs(comp) < 0.05
    rows = np.corrcoef(flat_t[:-1].ravel(), flat_t[1:].ravel())[0, 1]
    assert abs(rows) < 0.05


def test_simulate_batch_with_coulomb_friction_and_actuator_lag():
    """(N, 6) params: Coulomb friction μ and actuator lag τ, against the NumPy
    reference; τ = μ = 0 is the (N, 4) simulator bit for bit."""
    rng = np.random.default_rng(22)
    n, t = 5, 40
    params, states0, forces = _batch_inputs(rng, n, t, True)
    extra = np.column_stack([rng.uniform(0.2, 1.0, n), rng.uniform(0.02, 0.15, n)])
    extra[0] = 0.0
    out = pa.simulate_batch(np.column_stack([params, extra]), states0, forces, substeps=4)
    np.testing.assert_array_equal(out[0], pa.simulate_batch(params[:1], states0[:1], forces[:1], substeps=4)[0])
    for i in range(n):
        want = ref_rollout(states0[i], forces[i], tau=extra[i, 1], m_p=params[i, 0], l=params[i, 1], b_c=params[i, 2],
                           b_p=params[i, 3], mu=extra[i, 0], substeps=4)
        np.testing.assert_allclose(out[i], want, rtol=0, atol=1e-10)
        if i:
            # Each effect matters: the trajectory differs from the one without it.
            assert np.abs(out[i] - pa.simulate_batch(params[i:i + 1], states0[i:i + 1], forces[i:i + 1],
                                                     substeps=4)[0]).max() > 1e-2
    cp = pa.CartPole(0.2, 1.0, coulomb_friction=0.5, substeps=4)
    assert cp.coulomb_friction == 0.5 and "coulomb_friction=0.5" in repr(cp)
    np.testing.assert_array_equal(cp.rollout(states0[1], forces[1]),
                                  pa.simulate_batch([[0.2, 1.0, 0, 0, 0.5, 0]], states0[1:2], forces[1:2], substeps=4)[0])
