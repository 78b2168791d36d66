"""The ALPaCA meta-training loss (docs/design.md#meta-loss), batched over tasks, float64.

Per task n with transitions t = 0..T−1 and a context size τ_n drawn
uniformly in 0..=T_ctx:

- posterior from the first τ_n transitions (information form, Cholesky);
- NLL: mean over the queries t ≥ τ_n of −log N(y_t; Φ_t μ + b_t, Φ_t P Φ_tᵀ + Σ_ε)
  (exact, with the log 2π term); the loss averages that over tasks;
- parameter term (adaptive variants): −log N(θ_nom,true; μ[:2], P[:2, :2]);
- orthogonality term (adaptive-orth, eq. 8 read as a batch Gram): with all
  B = N·T inputs of the batch, Σ_i ‖I − Φ_iᵀΦ_i / B‖²_F over the four rows
  i of the full Φ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from .data import TaskBatch
from .model import PhysModel, information_posterior

LOG_2PI = math.log(2.0 * math.pi)


@dataclass
class LossTerms:
    """The total loss and its parts (each a scalar tensor)."""

    total: torch.Tensor
    nll: torch.Tensor
    param: torch.Tensor
    orth: torch.Tensor


def draw_context_sizes(rng: np.random.Generator, n: int, max_context: int) -> np.ndarray:
    """τ (n,) uniform in 0..=max_context."""
    return rng.integers(0, max_context + 1, size=n)


def gaussian_nll(r: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
    """−log N(r; 0, S) over the last axes: r (…, d), S (…, d, d)."""
    L = torch.linalg.cholesky(S)
    w = torch.linalg.solve_triangular(L, r[..., None], upper=False)[..., 0]
    logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    return 0.5 * ((w * w).sum(-1) + logdet + r.shape[-1] * LOG_2PI)


def gram_sum(Phi: torch.Tensor) -> torch.Tensor:
    """Φ_iᵀΦ_i summed over the B inputs (4, P, P), Phi (B, 4, P)."""
    return torch.einsum("bip,biq->ipq", Phi, Phi)


def gram_penalty(gram: torch.Tensor) -> torch.Tensor:
    """Σ_i ‖I − G_i‖²_F of the mean Grams G (4, P, P)."""
    eye = torch.eye(gram.shape[-1], dtype=gram.dtype, device=gram.device)
    return ((eye - gram) ** 2).sum()


def orthogonality(Phi: torch.Tensor) -> torch.Tensor:
    """Σ_i ‖I − Φ_iᵀΦ_i / B‖²_F, Phi (B, 4, P) the full features of B inputs."""
    return gram_penalty(gram_sum(Phi) / Phi.shape[0])


def alpaca_loss(model: PhysModel, batch: TaskBatch, tau: np.ndarray,
                orth_term: Callable[[torch.Tensor], torch.Tensor] = orthogonality) -> LossTerms:
    """The loss of one batch with context sizes ``tau`` (N,).

    ``orth_term`` computes the orthogonality term from the batch's features
    (N·T, 4, P); data-parallel training passes the global batch's
    (``distributed.Sync.orthogonality``). It runs last, after every step that
    can raise ``torch.linalg.LinAlgError``.
    """
    cfg = model.cfg
    dev = model.input_mean.device
    f64 = torch.float64
    states = torch.as_tensor(batch.states, dtype=f64, device=dev)
    forces = torch.as_tensor(batch.forces, dtype=f64, device=dev)
    N, T = forces.shape
    Phi, b = model.features(states[:, :-1], forces)  # (N, T, 4, P), (N, T, 4)
    y = states[:, 1:] - states[:, :-1]
    tau_t = torch.as_tensor(tau, device=dev)
    context = (torch.arange(T, device=dev)[None, :] < tau_t[:, None]).to(f64)  # (N, T)
    query = 1.0 - context

    mu0, P0 = model.prior()
    noise_var = torch.exp(model.log_noise_var) if not model.frozen else torch.diagonal(model.noise_cov())
    mean, L_lam = information_posterior(Phi, b, y, context, mu0, P0, noise_var)

    # Predictive covariance Φ Λ⁻¹ Φᵀ = B Bᵀ with B = Φ L⁻ᵀ, all queries at once.
    P = Phi.shape[-1]
    Phi_flat = Phi.reshape(N, T * 4, P)
    B = torch.linalg.solve_triangular(L_lam.mT, Phi_flat, upper=True, left=False).reshape(N * T, 4, P)
    S = (B @ B.mT).reshape(N, T, 4, 4) + torch.diag(noise_var)
    r = y - (Phi_flat @ mean[..., None]).reshape(N, T, 4) - b
    nll_t = gaussian_nll(r, S)  # (N, T)
    nll = ((nll_t * query).sum(1) / query.sum(1)).mean()

    zero = torch.zeros((), dtype=f64, device=dev)
    param = zero
    if cfg.adaptive:
        # Marginal posterior of θ_nom: the leading 2×2 block of Λ⁻¹ = XᵀX, X = L⁻¹ E.
        E = torch.zeros(N, P, 2, dtype=f64, device=dev)
        E[:, 0, 0] = 1.0
        E[:, 1, 1] = 1.0
        X = torch.linalg.solve_triangular(L_lam, E, upper=False)
        cov_nom = X.transpose(1, 2) @ X
        theta_true = torch.as_tensor(batch.theta_nom, dtype=f64, device=dev)
        param = gaussian_nll(theta_true - mean[:, :2], cov_nom).mean()

    orth = zero
    if cfg.lambda_orth > 0:
        orth = orth_term(Phi.reshape(N * T, 4, P))

    total = nll + cfg.lambda_param * param + cfg.lambda_orth * orth
    return LossTerms(total=total, nll=nll, param=param, orth=orth)
