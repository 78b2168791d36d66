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

With ``noise_model = "scaled"`` (docs/design.md#unknown-noise-scale) the
densities are the estimator's online ones under an unknown noise scale:

- the scale statistics (a, b) after the context run the estimator's
  recursion over the τ_n context transitions, (a, b) ← δ·(a, b), then
  a += 2, b += ½ z_kᵀz_k, with z_k the whitened one-step innovation of
  transition k under the posterior after the first k (``prefix_innovations``);
- every query is scored, as above, with the posterior after the context and
  the statistics time-updated once more, δ·(a, b): the Student-t the
  estimator would use for the next observation (``nig_log_density``);
- the parameter term is the NIG marginal of θ_nom, a Student-t with 2a
  degrees of freedom and scale (b/a)·P[:2, :2] (a, b after the context).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional, Tuple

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


def whiten(r: torch.Tensor, S: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(zᵀz, ln|L|)`` with ``z = L⁻¹r``, ``S = LLᵀ``: r (…, d), S (…, d, d)."""
    L = torch.linalg.cholesky(S)
    w = torch.linalg.solve_triangular(L, r[..., None], upper=False)[..., 0]
    return (w * w).sum(-1), torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)


def gaussian_nll(r: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
    """−log N(r; 0, S) over the last axes: r (…, d), S (…, d, d)."""
    z2, half_logdet = whiten(r, S)
    return 0.5 * (z2 + 2.0 * half_logdet + r.shape[-1] * LOG_2PI)


def student_t_nll(r: torch.Tensor, S: torch.Tensor, nu: torch.Tensor) -> torch.Tensor:
    """−log t_ν(r; 0, S), the multivariate Student-t with ν (…) degrees of
    freedom and scale matrix S (…, d, d), over the last axes of r (…, d)."""
    z2, half_logdet = whiten(r, S)
    d = r.shape[-1]
    log_p = (torch.lgamma(0.5 * (nu + d)) - torch.lgamma(0.5 * nu) - 0.5 * d * torch.log(math.pi * nu)
             - half_logdet - 0.5 * (nu + d) * torch.log1p(z2 / nu))
    return -log_p


def nig_log_density(z2: torch.Tensor, half_logdet: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The estimator's log density of a 4-dim observation under an unknown noise
    scale (``student_log_density`` in crates/physalpaca/src/posterior): the
    Student-t with ν = 2a, scale (b/a)·S, from ``zᵀz = eᵀS⁻¹e`` and ``ln|L|``,
    ``S = LLᵀ`` unscaled (Γ(a + 2)/Γ(a) = a(a + 1) for d = 4)."""
    return (torch.log(a) + torch.log(a + 1.0) - 2.0 * torch.log(2.0 * math.pi * b) - half_logdet
            - (a + 2.0) * torch.log1p(z2 / (2.0 * b)))


def prefix_innovations(Phi: torch.Tensor, b: torch.Tensor, y: torch.Tensor, K: int, prior_mean: torch.Tensor,
                       prior_cov: torch.Tensor, noise_var: torch.Tensor) -> torch.Tensor:
    """``z_kᵀz_k`` (N, K) for k < K: transition k's innovation ``e = y_k − Φ_k μ_k − b_k``
    whitened by ``S = Φ_k P_k Φ_kᵀ + Σ_ε``, with ``(μ_k, P_k)`` the posterior
    after transitions 0..k−1 — what the estimator computes online, step by step.

    All at once: the first K targets of a task, stacked (4K,), are jointly
    Gaussian with covariance ``C = A P₀ Aᵀ + I ⊗ Σ_ε`` (A the stacked Φ_k), and
    block k of ``L⁻¹(ỹ − Aμ₀)``, ``C = LLᵀ``, is ``L_kk⁻¹ e_k`` with ``L_kk L_kkᵀ = S_k``
    (the Cholesky factor of the innovations). Shapes as
    ``model.information_posterior``; ``K ≤ T``.
    """
    N, _, _, P = Phi.shape
    if K == 0:
        return torch.zeros(N, 0, dtype=Phi.dtype, device=Phi.device)
    A = Phi[:, :K].reshape(N, 4 * K, P)
    e = (y[:, :K] - b[:, :K]).reshape(N, 4 * K) - A @ prior_mean
    AL = A @ torch.linalg.cholesky(prior_cov)
    C = AL @ AL.mT + torch.diag(noise_var.repeat(K))
    L, info = torch.linalg.cholesky_ex(C)
    if bool(info.any()):
        raise torch.linalg.LinAlgError("the covariance of the context targets is not positive definite")
    w = torch.linalg.solve_triangular(L, e[..., None], upper=False)[..., 0]
    return (w * w).reshape(N, K, 4).sum(-1)


#: Transitions per block of ``context_innovations``' recursion.
INNOVATION_BLOCK = 10


def context_innovations(Phi: torch.Tensor, b: torch.Tensor, y: torch.Tensor, tau: np.ndarray,
                        prior_mean: torch.Tensor, prior_cov: torch.Tensor, noise_var: torch.Tensor,
                        block: int = INNOVATION_BLOCK) -> torch.Tensor:
    """``z_kᵀz_k`` (N, max τ) of each task's context transitions k < τ_n, zero past τ_n:
    the values of ``prefix_innovations`` (equal to rounding; a test checks them).

    For speed: a Kalman recursion over blocks of ``block`` transitions.
    Within a block the argument of ``prefix_innovations`` holds on the
    block's targets given the posterior after the blocks before (a Cholesky
    of 4·block rows, not of 4·τ); after it, the posterior takes the block's
    update, ``μ += Gᵀw``, ``P −= GᵀG`` with ``G = L⁻¹AP``. A transition past
    τ_n enters with zero rows and unit noise: it adds nothing and is 0.
    The cost grows as τ·block² + τ·P² instead of τ³: at N = 32, τ ≤ 50 the
    scaled loss's training step (loss and backward) took 1.38× less time
    (``train/scripts/bench_scaled_loss.py``, median of 3 rounds, at 54efc31
    on a host loaded by two fits).
    """
    tau = np.asarray(tau)
    N, _, _, P = Phi.shape
    K = int(tau.max()) if N else 0
    if K == 0:
        return torch.zeros(N, 0, dtype=Phi.dtype, device=Phi.device)
    if block < 1:
        raise ValueError(f"block must be at least 1, got {block}")
    tau_t = torch.as_tensor(tau, device=Phi.device)
    mean = prior_mean.expand(N, P)
    cov = prior_cov.expand(N, P, P)
    parts = []
    for s in range(0, K, block):
        c = min(block, K - s)
        seen = (torch.arange(s, s + c, device=Phi.device)[None, :] < tau_t[:, None]).to(Phi.dtype)  # (N, c)
        rows = seen[..., None].expand(N, c, 4).reshape(N, 4 * c)
        A = Phi[:, s:s + c].reshape(N, 4 * c, P) * rows[..., None]
        e = ((y[:, s:s + c] - b[:, s:s + c]).reshape(N, 4 * c) - (A @ mean[..., None])[..., 0]) * rows
        AP = A @ cov
        S = AP @ A.mT + torch.diag_embed(noise_var.repeat(c) * rows + (1.0 - rows))
        L, info = torch.linalg.cholesky_ex(S)
        if bool(info.any()):
            raise torch.linalg.LinAlgError("the covariance of the context targets is not positive definite")
        w = torch.linalg.solve_triangular(L, e[..., None], upper=False)
        parts.append((w * w).reshape(N, c, 4).sum(-1))
        if s + c < K:
            G = torch.linalg.solve_triangular(L, AP, upper=False)
            mean = mean + (G.mT @ w)[..., 0]
            cov = cov - G.mT @ G
    return torch.cat(parts, 1)


def scale_statistics(z2: torch.Tensor, tau: torch.Tensor, shape: float, rate: float,
                     discount: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(a, b)`` (N,) after τ_n transitions with innovations ``z2`` (N, ≥ max τ):
    per transition the estimator's time update ``(a, b) ← δ·(a, b)`` and then
    ``a += 2``, ``b += ½ zᵀz``, from ``(a₀, b₀) = (shape, rate)``."""
    N = tau.shape[0]
    a = torch.full((N,), shape, dtype=z2.dtype, device=z2.device)
    b = torch.full((N,), rate, dtype=z2.dtype, device=z2.device)
    for k in range(int(tau.max()) if N else 0):
        seen = k < tau
        a = torch.where(seen, a * discount + 2.0, a)
        b = torch.where(seen, b * discount + z2[:, k] * 0.5, b)
    return a, b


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


@dataclass
class Scores:
    """Each task's posterior after its context and the density of every transition.

    ``nll_t`` (N, T): −log predictive density of transition t under the
    posterior after the context (the loss averages it over ``query``, (N, T)
    in {0, 1}); ``mean`` (N, P) and ``L_lam`` (N, P, P): the posterior and the
    Cholesky factor of its precision; ``Phi`` (N, T, 4, P); ``scale``: the
    statistics (a, b) (N,) after the context (``noise_model = "scaled"``), else None.
    """

    nll_t: torch.Tensor
    query: torch.Tensor
    mean: torch.Tensor
    L_lam: torch.Tensor
    Phi: torch.Tensor
    scale: Optional[Tuple[torch.Tensor, torch.Tensor]]


def score_tasks(model: PhysModel, batch: TaskBatch, tau: np.ndarray) -> Scores:
    """The posterior after the first ``tau[n]`` transitions of each task and the
    one-step density of every transition under it (module docstring)."""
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
    scale = None
    if cfg.noise_model == "scaled":
        z2 = context_innovations(Phi, b, y, np.asarray(tau), mu0, P0, noise_var)
        scale = a, b_s = scale_statistics(z2, tau_t, cfg.scale_shape, cfg.scale_rate, cfg.scale_discount)
        d = cfg.scale_discount
        # Every query: the Student-t of the next observation after the context.
        nll_t = -nig_log_density(*whiten(r, S), (a * d)[:, None], (b_s * d)[:, None])
    else:
        nll_t = gaussian_nll(r, S)  # (N, T)
    return Scores(nll_t=nll_t, query=query, mean=mean, L_lam=L_lam, Phi=Phi, scale=scale)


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
    sc = score_tasks(model, batch, tau)
    query = sc.query
    nll = ((sc.nll_t * query).sum(1) / query.sum(1)).mean()
    N, T, _, P = sc.Phi.shape

    zero = torch.zeros((), dtype=f64, device=dev)
    param = zero
    if cfg.adaptive:
        # Marginal posterior of θ_nom: the leading 2×2 block of Λ⁻¹ = XᵀX, X = L⁻¹ E.
        E = torch.zeros(N, P, 2, dtype=f64, device=dev)
        E[:, 0, 0] = 1.0
        E[:, 1, 1] = 1.0
        X = torch.linalg.solve_triangular(sc.L_lam, E, upper=False)
        cov_nom = X.transpose(1, 2) @ X
        theta_true = torch.as_tensor(batch.theta_nom, dtype=f64, device=dev)
        r_nom = theta_true - sc.mean[:, :2]
        if sc.scale is not None:
            # The NIG marginal of θ_nom: Student-t, 2a dof, scale (b/a)·P[:2, :2].
            a, b = sc.scale
            param = student_t_nll(r_nom, (b / a)[:, None, None] * cov_nom, 2.0 * a).mean()
        else:
            param = gaussian_nll(r_nom, cov_nom).mean()

    orth = zero
    if cfg.lambda_orth > 0:
        orth = orth_term(sc.Phi.reshape(N * T, 4, P))

    total = nll + cfg.lambda_param * param + cfg.lambda_orth * orth
    return LossTerms(total=total, nll=nll, param=param, orth=orth)
