"""NominalModel.features against docs/design.md#2-nominal-model-and-baselines written out in NumPy."""

import numpy as np
import pytest

import physalpaca as pa
from conftest import random_states, ref_derivative, ref_features

MODELS = [
    (1.0, 9.81, 1.0, 0.05),
    (1.3, 9.7, 0.8, 0.02),
    (0.7, 0.0, 1.5, 0.1),
    (2.0, 9.81, 0.4, 0.01),
]


@pytest.mark.parametrize("m_c,g,l_est,dt", MODELS)
def test_features_match_design(m_c, g, l_est, dt):
    model = pa.NominalModel(cart_mass=m_c, gravity=g, l_est=l_est, dt=dt)
    rng = np.random.default_rng(41)
    states = random_states(rng, 50, omega=5.0)
    states[:, 2] *= 2.0  # angles beyond one turn too
    forces = rng.uniform(-10, 10, 50)
    for s, f in zip(states, forces):
        Phi, phi = model.features(s, float(f))
        assert isinstance(Phi, np.ndarray) and Phi.dtype == np.float64 and Phi.shape == (4, 2)
        assert isinstance(phi, np.ndarray) and phi.dtype == np.float64 and phi.shape == (4,)
        Phi_ref, phi_ref = ref_features(s, f, m_c, g, l_est, dt)
        np.testing.assert_allclose(Phi, Phi_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(phi, phi_ref, rtol=1e-12, atol=1e-12)
        # Rows without a parameter are exactly zero.
        assert np.all(Phi[0] == 0.0) and np.all(Phi[2] == 0.0) and Phi[3, 1] == 0.0


def test_defaults_are_the_protocol_values():
    rng = np.random.default_rng(42)
    a, b = pa.NominalModel(), pa.NominalModel(1.0, 9.81, 1.0, 0.05)
    for s in random_states(rng, 10):
        fa, fb = a.features(s, 3.0), b.features(s, 3.0)
        np.testing.assert_array_equal(fa[0], fb[0])
        np.testing.assert_array_equal(fa[1], fb[1])


def test_features_do_not_depend_on_cart_position():
    model = pa.NominalModel()
    s = np.array([0.0, 0.4, 1.1, -2.0])
    Phi0, phi0 = model.features(s, 2.0)
    Phi1, phi1 = model.features(s + np.array([123.0, 0, 0, 0]), 2.0)
    np.testing.assert_array_equal(Phi0, Phi1)
    np.testing.assert_array_equal(phi0, phi1)


@pytest.mark.parametrize("l", [0.6, 1.0, 1.4])
def test_massless_pole_is_euler_step_of_true_dynamics(l):
    """With m_p -> 0 and l_est = l the nominal model is exact (D = m_c):
    Phi theta + phi = dt * f(s, F)."""
    m_p, dt = 1e-12, 0.05
    model = pa.NominalModel(cart_mass=1.0, gravity=9.81, l_est=l, dt=dt)
    rng = np.random.default_rng(43)
    theta = np.array([m_p, m_p * l])
    for s, f in zip(random_states(rng, 20, omega=4.0), rng.uniform(-10, 10, 20)):
        Phi, phi = model.features(s, float(f))
        np.testing.assert_allclose(Phi @ theta + phi, dt * ref_derivative(s, f, m_p, l), rtol=0, atol=1e-9)


def test_features_accept_lists_and_ints():
    model = pa.NominalModel()
    Phi_a, phi_a = model.features([0, 1, 2, -1], 3)
    Phi_b, phi_b = model.features(np.array([0.0, 1.0, 2.0, -1.0]), 3.0)
    np.testing.assert_array_equal(Phi_a, Phi_b)
    np.testing.assert_array_equal(phi_a, phi_b)
    assert Phi_a.dtype == np.float64 and phi_a.dtype == np.float64
