"""The batched loss against a naive per-task loop (sequential Kalman updates)."""

import math

import numpy as np
import pytest
import torch

from conftest import make_model
from physalpaca_train.data import sample_tasks
from physalpaca_train.loss import alpaca_loss, draw_context_sizes, orthogonality
from physalpaca_train.variants import ORTHOGONAL, VARIANTS


def naive_loss(model, batch, tau):
    """docs/design.md#meta-loss written as plainly as possible: one task at a time, the
    posterior by recursive Kalman updates (docs/design.md#4-posterior-update), one query at a time."""
    cfg = model.cfg
    with torch.no_grad():
        Phi_all, b_all = (t.numpy() for t in model.features(torch.from_numpy(batch.states[:, :-1]),
                                                            torch.from_numpy(batch.forces)))
        mu0, P0 = (t.numpy() for t in model.prior())
        R = model.noise_cov().numpy()
    y_all = np.diff(batch.states, axis=1)
    nlls, params = [], []
    for n in range(len(batch)):
        mu, P = mu0.copy(), P0.copy()
        for t in range(tau[n]):
            Phi, b, y = Phi_all[n, t], b_all[n, t], y_all[n, t]
            S = Phi @ P @ Phi.T + R
            G = P @ Phi.T @ np.linalg.inv(S)
            mu = mu + G @ (y - Phi @ mu - b)
            P = P - G @ S @ G.T
        q = []
        for t in range(tau[n], batch.horizon):
            Phi, b, y = Phi_all[n, t], b_all[n, t], y_all[n, t]
            S = Phi @ P @ Phi.T + R
            r = y - Phi @ mu - b
            q.append(0.5 * (r @ np.linalg.solve(S, r) + np.linalg.slogdet(S)[1] + 4 * math.log(2 * math.pi)))
        nlls.append(np.mean(q))
        if cfg.adaptive:
            th = batch.theta_nom[n]
            C, r = P[:2, :2], th - mu[:2]
            params.append(0.5 * (r @ np.linalg.solve(C, r) + np.linalg.slogdet(C)[1] + 2 * math.log(2 * math.pi)))
    nll = float(np.mean(nlls))
    param = float(np.mean(params)) if params else 0.0
    orth = 0.0
    if cfg.lambda_orth > 0:
        Phi = Phi_all.reshape(-1, 4, Phi_all.shape[-1])
        for i in range(4):
            rows = Phi[:, i, :]  # B × P
            orth += float(np.sum((np.eye(rows.shape[1]) - rows.T @ rows / rows.shape[0]) ** 2))
    total = nll + cfg.lambda_param * param + cfg.lambda_orth * orth
    return total, nll, param, orth


@pytest.mark.parametrize("variant", VARIANTS)
def test_batched_loss_equals_naive_loop(variant):
    model = make_model(variant)
    cfg = model.cfg.replace(horizon=9, max_context=6, lambda_orth=0.3 if variant == ORTHOGONAL else 0.0)
    model.cfg = cfg
    rng = np.random.default_rng(7)
    batch = sample_tasks(cfg, rng, 5)
    tau = np.array([0, 6, 3, 1, 6])  # both ends of 0..=T_ctx
    got = alpaca_loss(model, batch, tau)
    want = naive_loss(model, batch, tau)
    for g, w in zip((got.total, got.nll, got.param, got.orth), want):
        assert abs(float(g.detach()) - w) <= 1e-8 * max(1.0, abs(w)), (float(g.detach()), w)
    if cfg.adaptive:
        assert float(got.param.detach()) != 0.0
    if variant == ORTHOGONAL:
        assert float(got.orth.detach()) > 0.0


def test_loss_has_finite_gradients_for_every_learned_tensor():
    model = make_model(ORTHOGONAL)
    batch = sample_tasks(model.cfg, np.random.default_rng(2), 4)
    terms = alpaca_loss(model, batch, draw_context_sizes(np.random.default_rng(3), 4, model.cfg.max_context))
    terms.total.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_context_sizes_cover_both_ends():
    tau = draw_context_sizes(np.random.default_rng(0), 5000, 50)
    assert tau.min() == 0 and tau.max() == 50
    assert abs(tau.mean() - 25) < 1.0


def test_orthogonality_is_zero_for_orthonormal_columns():
    B, P = 64, 8
    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(B, P)))
    Phi = torch.from_numpy(np.stack([q * math.sqrt(B)] * 4, axis=1))  # (B, 4, P)
    assert float(orthogonality(Phi)) < 1e-20
    assert abs(float(orthogonality(torch.zeros(B, 4, P, dtype=torch.float64))) - 4 * P) < 1e-12
