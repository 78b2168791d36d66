"""The scaled-noise (Normal-Inverse-Gamma) meta-loss: its densities against scipy, and
the statistics and one-step density after a context against the Rust estimator online
(docs/design.md#unknown-noise-scale): training optimizes the likelihood the estimator uses."""

import math

import numpy as np
import physalpaca
import pytest
import torch
from scipy import stats

from conftest import make_model
from physalpaca_train import export
from physalpaca_train.data import sample_tasks
from physalpaca_train.loss import (alpaca_loss, context_innovations, draw_context_sizes, nig_log_density,
                                   prefix_innovations, score_tasks, student_t_nll, whiten)
from physalpaca_train.model import closed_form_posterior
from physalpaca_train.variants import VARIANTS

#: Not the estimator's defaults, so that the test sees them passed through.
SCALE = dict(scale_shape=2.5, scale_rate=1.5, scale_discount=0.9)


def _spd(rng, d, n):
    A = rng.normal(size=(n, d, d))
    return A @ A.transpose(0, 2, 1) + 0.1 * np.eye(d)


@pytest.mark.parametrize("d", [2, 4])
def test_student_t_matches_scipy(d):
    rng = np.random.default_rng(d)
    n = 50
    S, r = _spd(rng, d, n), rng.normal(size=(n, d)) * 2.0
    nu = rng.uniform(2.1, 80.0, size=n)
    got = -student_t_nll(torch.from_numpy(r), torch.from_numpy(S), torch.from_numpy(nu)).numpy()
    want = np.array([stats.multivariate_t.logpdf(r[k], shape=S[k], df=nu[k]) for k in range(n)])
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    if d == 4:
        # The estimator's form: ν = 2a, scale (b/a)·S, from zᵀz and ln|L|.
        a, b = 0.5 * nu, rng.uniform(0.01, 50.0, size=n)
        z2, half_logdet = whiten(torch.from_numpy(r), torch.from_numpy(S))
        got = nig_log_density(z2, half_logdet, torch.from_numpy(a), torch.from_numpy(b)).numpy()
        want = np.array([stats.multivariate_t.logpdf(r[k], shape=(b[k] / a[k]) * S[k], df=2 * a[k])
                         for k in range(n)])
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


def _scaled(model, **extra):
    model.cfg = model.cfg.replace(noise_model="scaled", **SCALE, **extra)
    return model


@pytest.mark.parametrize("variant", VARIANTS)
def test_context_statistics_and_next_density_match_the_rust_estimator(tmp_path, variant):
    path = tmp_path / "m.safetensors"
    export.save(make_model(variant, scenario="friction"), path)
    # Read back, the float32 weights run in float64, as in the Rust f64 build.
    net = _scaled(export.load(path), horizon=30, max_context=29)
    batch = sample_tasks(net.cfg.replace(noise_std=3e-3), np.random.default_rng(5), 1)
    states, forces = batch.states[0], batch.forces[0]
    a0, b0, delta = SCALE["scale_shape"], SCALE["scale_rate"], SCALE["scale_discount"]
    est = physalpaca.Estimator.from_file(path, noise="scaled", max_hypotheses=1, **SCALE)
    worst = 0.0
    for n in range(25):
        with torch.no_grad():
            sc = score_tasks(net, batch, np.array([n]))
            after = score_tasks(net, batch, np.array([n + 1]))
        a, b = (float(x[0]) for x in sc.scale)
        if n == 0:
            assert (a, b) == (a0, b0)
        upd = est.update(states[n], forces[n], states[n + 1])
        ll_t = -float(sc.nll_t[0, n])
        worst = max(worst, abs(upd.log_likelihood - ll_t) / max(1.0, abs(ll_t)))
        assert abs(upd.log_likelihood - ll_t) <= 1e-8 * max(1.0, abs(ll_t)), (n, upd.log_likelihood, ll_t)
        # dof: of the time-updated statistics; noise_scale: E[s] after the observation.
        assert abs(upd.dof - 2 * delta * a) <= 1e-12 * upd.dof, (n, upd.dof, a)
        a1, b1 = (float(x[0]) for x in after.scale)
        assert abs(upd.noise_scale - b1 / (a1 - 1)) <= 1e-8 * upd.noise_scale, (n, upd.noise_scale, b1 / (a1 - 1))
    print(f"{variant}: worst relative log-likelihood difference {worst:.1e}")
    assert worst < 1e-8
    # The posterior after the context is the known-noise one (μ, P unscaled).
    mean_r, _ = est.posterior()
    mean_t, _ = closed_form_posterior(net, states, forces, 25)
    np.testing.assert_allclose(mean_r, mean_t, rtol=0, atol=1e-8 * max(1.0, np.abs(mean_t).max()))


def test_parameter_term_is_the_nig_marginal_of_theta_nom():
    model = _scaled(make_model("adaptive"))
    batch = sample_tasks(model.cfg, np.random.default_rng(8), 4, 12)
    tau = np.array([0, 3, 7, 11])
    with torch.no_grad():
        terms = alpaca_loss(model, batch, tau)
        sc = score_tasks(model, batch, tau)
    want = []
    for n in range(4):
        mean, cov = closed_form_posterior(model, batch.states[n], batch.forces[n], int(tau[n]))
        a, b = float(sc.scale[0][n]), float(sc.scale[1][n])
        want.append(-stats.multivariate_t.logpdf(batch.theta_nom[n], loc=mean[:2], shape=(b / a) * cov[:2, :2],
                                                 df=2 * a))
    assert abs(float(terms.param) - np.mean(want)) <= 1e-8 * max(1.0, abs(np.mean(want)))
    # The prediction term averages the queries' Student-t densities.
    q = sc.query.numpy()
    nll = np.mean((sc.nll_t.numpy() * q).sum(1) / q.sum(1))
    assert math.isclose(float(terms.nll), nll, rel_tol=1e-12)


@pytest.mark.parametrize("block", [1, 3, 10, 64])
def test_the_block_recursion_of_the_innovations_is_the_joint_form(block):
    """``context_innovations`` (a Kalman recursion over blocks) gives each task's
    ``prefix_innovations`` (one Cholesky of all its context targets), value and
    gradient, for τ = 0, blocks that end inside and past a context, and one block
    for all; zero past τ."""
    rng = np.random.default_rng(7)
    N, T, P = 9, 30, 6
    Phi = torch.tensor(0.4 * rng.normal(size=(N, T, 4, P)), requires_grad=True)
    b, y = torch.tensor(0.1 * rng.normal(size=(N, T, 4))), torch.tensor(rng.normal(size=(N, T, 4)))
    mu0 = torch.tensor(rng.normal(size=P))
    P0 = torch.tensor(_spd(rng, P, 1)[0])
    noise = torch.tensor([0.05, 0.2, 0.03, 0.4])
    tau = np.array([0, 1, 4, 10, 11, 17, 23, 29, 30])
    z = context_innovations(Phi, b, y, tau, mu0, P0, noise, block=block)
    assert z.shape == (N, tau.max())
    weights = torch.tensor(rng.uniform(0.5, 1.5, size=z.shape))
    (grad,) = torch.autograd.grad((z * weights).sum(), Phi)
    for n, k in enumerate(tau):
        want = prefix_innovations(Phi[n:n + 1], b[n:n + 1], y[n:n + 1], int(k), mu0, P0, noise)[0]
        np.testing.assert_allclose(z[n, :k].detach().numpy(), want.detach().numpy(), rtol=1e-10, atol=1e-12)
        assert (z[n, k:] == 0).all()
        if k == 0:
            assert (grad[n] == 0).all()
            continue
        (g,) = torch.autograd.grad((want * weights[n, :k]).sum(), Phi)
        np.testing.assert_allclose(grad[n].numpy(), g[n].numpy(), rtol=1e-9, atol=1e-11)
    with pytest.raises(ValueError, match="block"):
        context_innovations(Phi, b, y, tau, mu0, P0, noise, block=0)


def test_scaled_loss_has_finite_gradients_and_differs_from_known():
    model = _scaled(make_model("adaptive-orth"))
    batch = sample_tasks(model.cfg, np.random.default_rng(2), 12)
    tau = draw_context_sizes(np.random.default_rng(3), 12, model.cfg.max_context)
    terms = alpaca_loss(model, batch, tau)
    terms.total.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    model.cfg = model.cfg.replace(noise_model="known")
    with torch.no_grad():
        known = alpaca_loss(model, batch, tau)
    assert float(known.nll) != float(terms.nll.detach()) and float(known.param) != float(terms.param.detach())


@pytest.mark.parametrize("bad", [dict(noise_model="t"), dict(scale_shape=1.0), dict(scale_rate=0.0),
                                 dict(scale_discount=1.5), dict(scale_shape=2.0, scale_discount=0.5)])
def test_config_refuses_what_the_estimator_refuses(bad):
    from physalpaca_train.config import TrainConfig

    with pytest.raises(ValueError):
        TrainConfig(**bad)
