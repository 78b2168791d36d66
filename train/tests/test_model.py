"""The torch model against the Rust core: nominal features, posterior, predictive."""

import numpy as np
import physalpaca
import pytest
import torch

from physalpaca_train.config import TrainConfig
from physalpaca_train.data import sample_tasks
from physalpaca_train.model import (closed_form_posterior, features_numpy, nominal_features, physical_prior,
                                    predictive)
from physalpaca_train.variants import SCENARIO_TABLE, VARIANTS, n_params


@pytest.mark.parametrize("consts", [(1.0, 9.81, 1.0, 0.05), (0.7, 3.7, 0.6, 0.01)])
def test_nominal_features_match_rust(consts, rng):
    m_c, g, l_est, dt = consts
    ref = physalpaca.NominalModel(cart_mass=m_c, gravity=g, l_est=l_est, dt=dt)
    states = rng.uniform([-2, -6, -8, -12], [2, 6, 8, 12], size=(200, 4))
    forces = rng.uniform(-10, 10, size=200)
    Phi, phi = nominal_features(torch.from_numpy(states), torch.from_numpy(forces), m_c, g, l_est, dt)
    for k in range(len(states)):
        A, c = ref.features(states[k], float(forces[k]))
        np.testing.assert_allclose(Phi[k].numpy(), A, rtol=0, atol=1e-12)
        np.testing.assert_allclose(phi[k].numpy(), c, rtol=0, atol=1e-12)


def test_physical_prior_matches_monte_carlo():
    mean, cov = physical_prior((0.1, 0.5), (0.5, 1.5))
    r = np.random.default_rng(0)
    m, l = r.uniform(0.1, 0.5, 400_000), r.uniform(0.5, 1.5, 400_000)
    th = np.stack([m, m * l], 1)
    np.testing.assert_allclose(mean, th.mean(0), atol=2e-3)
    np.testing.assert_allclose(cov, np.cov(th.T), atol=5e-4)
    # Known closed form: Var m_p = 0.4² / 12.
    assert abs(cov[0, 0] - 0.16 / 12) < 1e-15


def _trajectory(model, seed=3, horizon=21):
    return sample_tasks(model.cfg, np.random.default_rng(seed), 1, horizon)


@pytest.mark.parametrize("n", [0, 1, 5, 20])
def test_closed_form_posterior_matches_rust_recursive(model, n):
    batch = _trajectory(model)
    states, forces = batch.states[0], batch.forces[0]
    mu0, P0 = (t.detach().numpy() for t in model.prior())
    noise = model.noise_cov().detach().numpy()
    post = physalpaca.Posterior(mu0, P0, noise)
    # The features of the whole trajectory in one call, as the closed form
    # computes them (a float32 network rounds differently per batch shape).
    with torch.no_grad():
        Phi_all, b_all = (t.numpy() for t in model.features(torch.from_numpy(states[:-1]), torch.from_numpy(forces)))
    for t in range(n):
        post.update(Phi_all[t], b_all[t], states[t + 1] - states[t])
    mean, cov = closed_form_posterior(model, states, forces, n)
    scale_m = max(1.0, np.abs(post.mean).max())
    scale_c = np.abs(post.cov).max()
    np.testing.assert_allclose(mean, post.mean, rtol=0, atol=1e-8 * scale_m)
    np.testing.assert_allclose(cov, post.cov, rtol=0, atol=1e-8 * scale_c)
    if n == 0:
        np.testing.assert_allclose(mean, mu0, atol=1e-12)
    # The predictive of the next transition agrees too.
    Phi, b = features_numpy(model, states[n], forces[n])
    m_ref, S_ref = post.predict(Phi, b)
    m, S = predictive(model, mean, cov, states[n], forces[n])
    np.testing.assert_allclose(m, m_ref, rtol=0, atol=1e-8 * max(1.0, np.abs(m_ref).max()))
    np.testing.assert_allclose(S, S_ref, rtol=1e-8, atol=1e-8 * np.abs(S_ref).max())


def test_posterior_concentrates_on_true_parameters_with_exact_nominal_data():
    """With the net's block switched off (tiny prior), noise-free data generated
    *by the nominal model* must be identified exactly by the θ_nom block."""
    from conftest import make_model

    model = make_model("adaptive")
    with torch.no_grad():
        model.prior_chol.zero_()
        model.mu_net.zero_()
        model.prior_log_diag.fill_(np.log(1e-12))
        model.log_noise_var.fill_(np.log(1e-10))
    theta = np.array([0.37, 0.37 * 1.21])
    nominal = physalpaca.NominalModel()
    r = np.random.default_rng(5)
    s = [r.uniform(-1, 1, 4)]
    forces = r.uniform(-10, 10, 30)
    for f in forces:
        A, c = nominal.features(s[-1], float(f))
        s.append(s[-1] + A @ theta + c)
    mean, cov = closed_form_posterior(model, np.array(s), forces, 30)
    np.testing.assert_allclose(mean[:2], theta, rtol=1e-4)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_variant_assembly_shapes_and_bias():
    from conftest import make_model

    s = torch.tensor([[0.1, 0.5, 2.0, -1.0]], dtype=torch.float64)
    f = torch.tensor([3.0], dtype=torch.float64)
    Phi_nom, phi_nom = nominal_features(s, f, 1.0, 9.81, 1.0, 0.05)
    for variant in VARIANTS:
        p = n_params(variant)
        m = make_model(variant)
        Phi, b = m.features(s, f)
        assert Phi.shape == (1, 4, p) and b.shape == (1, 4) and Phi.dtype == torch.float64
        net = m.net_features(s, f)
        if variant == "alpaca":
            assert torch.all(b == 0) and torch.equal(Phi, net)
        elif variant == "residual":
            guess = torch.tensor([0.3, 0.3], dtype=torch.float64).to(torch.float32).to(torch.float64)
            torch.testing.assert_close(b, Phi_nom @ guess + phi_nom, rtol=0, atol=1e-15)
        else:
            assert torch.equal(Phi[..., :2], Phi_nom) and torch.equal(Phi[..., 2:], net)
            assert torch.equal(b, phi_nom)
            mu, P = m.prior()
            assert torch.all(P[:2, 2:] == 0)
            np.testing.assert_allclose(P[:2, :2].detach().numpy(), physical_prior((0.1, 0.5), (0.5, 1.5))[1], rtol=1e-6)


def test_config_refuses_misplaced_terms():
    with pytest.raises(ValueError):
        TrainConfig(variant="alpaca", lambda_param=1.0)
    with pytest.raises(ValueError):
        TrainConfig(variant="adaptive", lambda_orth=0.1)
    assert TrainConfig(variant="adaptive", scenario="noisy").noise_std == SCENARIO_TABLE["noisy"].noise_std
    friction = SCENARIO_TABLE["friction"]
    assert TrainConfig(variant="adaptive", scenario="friction").cart_friction_range == friction.cart_friction
    assert TrainConfig(variant="adaptive").pivot_damping_range == SCENARIO_TABLE["clean"].pivot_damping == (0.0, 0.0)
