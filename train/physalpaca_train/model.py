"""The feature network and the linear-Gaussian model of every variant.

Exactly the contract of docs/weights.md:

    z = [v, sin θ, cos θ, ω, F],  ẑ = (z − input_mean) / input_std
    o = W₂ act(W₁ act(W₀ ẑ + b₀) + b₁) + b₂,   Φ_net = o.reshape(4, n_φ)

    y = Φ θ + b + ε,   ε ~ N(0, Σ_ε),   θ ~ N(μ₀, P₀)

with Φ, b, θ per variant (docs/design.md#variants). The network runs in float32 (what
the file stores); everything downstream of it — nominal features, prior,
posterior, likelihood — is float64.
"""

from __future__ import annotations

import math
from typing import Tuple

import numpy as np
import torch
from torch import nn

from .config import TrainConfig

Tensor = torch.Tensor


def physical_prior(mass_range, length_range) -> Tuple[np.ndarray, np.ndarray]:
    """Mean (2,) and covariance (2, 2) of ``[m_p, m_p·l]`` for independent
    ``m_p ~ U(mass_range)``, ``l ~ U(length_range)`` (closed form)."""
    (m_lo, m_hi), (l_lo, l_hi) = mass_range, length_range
    em, vm = 0.5 * (m_lo + m_hi), (m_hi - m_lo) ** 2 / 12.0
    el, vl = 0.5 * (l_lo + l_hi), (l_hi - l_lo) ** 2 / 12.0
    em2, el2 = vm + em * em, vl + el * el
    mean = np.array([em, em * el])
    c01 = em2 * el - em * em * el
    cov = np.array([[vm, c01], [c01, em2 * el2 - (em * el) ** 2]])
    return mean, cov


def nominal_features(states: Tensor, forces: Tensor, m_c: float, g: float, l_est: float,
                     dt: float) -> Tuple[Tensor, Tensor]:
    """``(Φ_nom (…, 4, 2), φ_nom (…, 4))`` at states (…, 4), forces (…).

    The nominal model of docs/design.md#2-nominal-model-and-baselines."""
    v, omega = states[..., 1], states[..., 3]
    sin, cos = torch.sin(states[..., 2]), torch.cos(states[..., 2])
    dt_mc = dt / m_c
    w2 = omega * omega
    zero = torch.zeros_like(v)
    Phi = torch.stack([
        zero, zero,
        dt_mc * g * sin * cos, dt_mc * w2 * sin,
        zero, zero,
        dt_mc * (-g * sin - l_est * w2 * sin * cos) / l_est, zero,
    ], dim=-1).reshape(*v.shape, 4, 2)
    phi = torch.stack([dt * v, dt_mc * forces, dt * omega, dt_mc * (-forces * cos - m_c * g * sin) / l_est], dim=-1)
    return Phi, phi


def network_inputs(states: Tensor, forces: Tensor) -> Tensor:
    """``z = [v, sin θ, cos θ, ω, F]`` (…, 5)."""
    return torch.stack([states[..., 1], torch.sin(states[..., 2]), torch.cos(states[..., 2]), states[..., 3], forces],
                       dim=-1)


class PhysModel(nn.Module):
    """Feature network, prior and noise of one variant (docs/weights.md).

    Learned: the layers, the prior mean ``mu_net`` of θ_net, its covariance
    ``P₀ = L Lᵀ + diag(exp d)`` (``prior_chol`` strictly below the diagonal
    is used as L's lower triangle, ``prior_log_diag`` is d) and the noise
    log-variances ``log_noise_var``. The θ_nom block of the adaptive
    variants is a fixed buffer. A model read back from a file carries its
    prior and noise covariances verbatim (``frozen``) instead.
    """

    def __init__(self, cfg: TrainConfig, input_mean: np.ndarray, input_std: np.ndarray):
        super().__init__()
        self.cfg = cfg
        sizes = [5, cfg.hidden, cfg.hidden, 4 * cfg.n_phi]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.act = torch.tanh if cfg.activation == "tanh" else torch.relu
        # Frozen input scaling, rounded to float32 now so the file holds
        # exactly what training used.
        mean32 = np.asarray(input_mean, dtype=np.float32).astype(np.float64)
        std32 = np.asarray(input_std, dtype=np.float32).astype(np.float64)
        if not (np.all(np.isfinite(mean32)) and np.all(np.isfinite(std32)) and np.all(std32 > 0)):
            raise ValueError("input scaling must be finite with input_std > 0")
        self.register_buffer("input_mean", torch.tensor(mean32))
        self.register_buffer("input_std", torch.tensor(std32))

        n = cfg.n_phi
        f64 = torch.float64
        self.mu_net = nn.Parameter(torch.zeros(n, dtype=f64))
        self.prior_chol = nn.Parameter(torch.zeros(n, n, dtype=f64))
        self.prior_log_diag = nn.Parameter(torch.full((n,), math.log(cfg.init_prior_var), dtype=f64))
        self.log_noise_var = nn.Parameter(torch.full((4,), 2.0 * math.log(cfg.init_noise_std), dtype=f64))

        # Rounded to float32 like everything the file stores, so the Rust
        # side sees bit for bit the constants training used.
        nom_mean, nom_cov = (a.astype(np.float32).astype(np.float64)
                             for a in physical_prior(cfg.mass_range, cfg.length_range))
        self.register_buffer("nominal_mean", torch.tensor(nom_mean, dtype=f64))
        self.register_buffer("nominal_cov", torch.tensor(nom_cov, dtype=f64))
        # residual: b = Φ_nom θ_guess + φ_nom with θ_guess the prior mean.
        self.register_buffer("theta_guess", torch.tensor(nom_mean, dtype=f64))
        # Set by export.load: prior and noise read back verbatim.
        self.frozen = False
        self.register_buffer("frozen_prior_mean", torch.zeros(0, dtype=f64))
        self.register_buffer("frozen_prior_cov", torch.zeros(0, 0, dtype=f64))
        self.register_buffer("frozen_noise_cov", torch.zeros(0, 0, dtype=f64))

    # -- features ---------------------------------------------------------

    def net_features(self, states: Tensor, forces: Tensor) -> Tensor:
        """Φ_net (…, 4, n_φ) in float64; the layers run in their own dtype (float32 in
        training, float64 in a model read back by ``export.load``)."""
        z = (network_inputs(states, forces) - self.input_mean) / self.input_std
        h = z.to(self.layers[0].weight.dtype)
        for k, layer in enumerate(self.layers):
            h = layer(h)
            if k < len(self.layers) - 1:
                h = self.act(h)
        return h.reshape(*h.shape[:-1], 4, self.cfg.n_phi).to(torch.float64)

    def nominal(self, states: Tensor, forces: Tensor) -> Tuple[Tensor, Tensor]:
        """``(Φ_nom, φ_nom)`` with this model's physical constants."""
        c = self.cfg
        return nominal_features(states, forces, c.m_c, c.g, c.l_est, c.dt)

    def features(self, states: Tensor, forces: Tensor) -> Tuple[Tensor, Tensor]:
        """``(Φ (…, 4, P), b (…, 4))`` of the variant, float64, at states (…, 4) float64."""
        Phi_net = self.net_features(states, forces)
        variant = self.cfg.variant
        if variant == "alpaca":
            return Phi_net, torch.zeros(Phi_net.shape[:-1], dtype=torch.float64, device=Phi_net.device)
        Phi_nom, phi_nom = self.nominal(states, forces)
        if variant == "residual":
            return Phi_net, Phi_nom @ self.theta_guess + phi_nom
        return torch.cat([Phi_nom, Phi_net], dim=-1), phi_nom

    # -- prior and noise --------------------------------------------------

    def net_prior_cov(self) -> Tensor:
        """``P₀ = L Lᵀ + diag(exp d)`` of θ_net."""
        L = torch.tril(self.prior_chol)
        return L @ L.T + torch.diag(torch.exp(self.prior_log_diag))

    def prior(self) -> Tuple[Tensor, Tensor]:
        """Prior mean (P,) and covariance (P, P) of θ (physical block first for adaptive)."""
        if self.frozen:
            return self.frozen_prior_mean, self.frozen_prior_cov
        mean, cov = self.mu_net, self.net_prior_cov()
        if self.cfg.adaptive:
            n, dev = self.cfg.n_phi, cov.device
            zeros = torch.zeros(2, n, dtype=torch.float64, device=dev)
            cov = torch.cat([torch.cat([self.nominal_cov, zeros], 1), torch.cat([zeros.T, cov], 1)], 0)
            mean = torch.cat([self.nominal_mean, mean])
        return mean, cov

    def noise_cov(self) -> Tensor:
        """Σ_ε (4, 4)."""
        if self.frozen:
            return self.frozen_noise_cov
        return torch.diag(torch.exp(self.log_noise_var))

    def set_frozen(self, prior_mean: Tensor, prior_cov: Tensor, noise_cov: Tensor) -> None:
        """Use these prior and noise covariances verbatim (a model read from a file)."""
        self.frozen = True
        f64 = torch.float64
        self.frozen_prior_mean = torch.as_tensor(prior_mean, dtype=f64).clone()
        self.frozen_prior_cov = torch.as_tensor(prior_cov, dtype=f64).clone()
        self.frozen_noise_cov = torch.as_tensor(noise_cov, dtype=f64).clone()
        with torch.no_grad():
            off = 2 if self.cfg.adaptive else 0
            self.mu_net.copy_(self.frozen_prior_mean[off:])
            self.log_noise_var.copy_(torch.log(torch.diagonal(self.frozen_noise_cov)))

    def scale_parameters(self):
        """The prior and noise parameters (their own learning rate)."""
        return [self.mu_net, self.prior_chol, self.prior_log_diag, self.log_noise_var]

    def network_parameters(self):
        """The layers' weights and biases."""
        return list(self.layers.parameters())


# -- closed-form posterior and prediction (float64) ------------------------

def _as_f64(x, device) -> Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64) if not torch.is_tensor(x) else x,
                           dtype=torch.float64, device=device)


def information_posterior(Phi: Tensor, b: Tensor, y: Tensor, mask: Tensor, prior_mean: Tensor,
                          prior_cov: Tensor, noise_var: Tensor) -> Tuple[Tensor, Tensor]:
    """Batched information-form posterior (docs/design.md#4-posterior-update).

    ``Phi`` (N, T, 4, P), ``b``, ``y`` (N, T, 4), ``mask`` (N, T) in {0, 1}
    (1 = transition in the context), ``noise_var`` (4,) the diagonal of Σ_ε.
    Returns the posterior mean (N, P) and the Cholesky factor (N, P, P) of
    the posterior *precision* ``Λ = P₀⁻¹ + Σ_t Φ_tᵀ Σ_ε⁻¹ Φ_t``.
    """
    L0 = torch.linalg.cholesky(prior_cov)
    P0_inv = torch.cholesky_inverse(L0)
    N, T, _, P = Phi.shape
    # Whitened, masked rows: Λ = P₀⁻¹ + XᵀX, η = P₀⁻¹μ₀ + Xᵀ(√w ⊙ (y − b)).
    # (mask is 0/1, so √mask = mask; a sqrt of 0 would put NaN in the gradient)
    sw = (mask[..., None] * torch.rsqrt(noise_var)).reshape(N, T * 4, 1)
    X = Phi.reshape(N, T * 4, P) * sw
    Lam = P0_inv + X.mT @ X
    eta = P0_inv @ prior_mean + (X.mT @ (sw * (y - b).reshape(N, T * 4, 1)))[..., 0]
    L_lam, info = torch.linalg.cholesky_ex(Lam)
    if bool(info.any()):
        raise torch.linalg.LinAlgError("posterior precision is not positive definite")
    mean = torch.cholesky_solve(eta[..., None], L_lam)[..., 0]
    return mean, L_lam


def covariance_from_precision(L_lam: Tensor) -> Tensor:
    """``Λ⁻¹`` from the Cholesky factor of Λ."""
    return torch.cholesky_inverse(L_lam)


def closed_form_posterior(model: PhysModel, states, forces, n: int) -> Tuple[np.ndarray, np.ndarray]:
    """Posterior mean (P,) and covariance (P, P), float64, after the first
    ``n`` transitions of ``states`` (T+1, 4), ``forces`` (T,)."""
    dev = model.input_mean.device
    states, forces = _as_f64(states, dev), _as_f64(forces, dev)
    if not 0 <= n <= forces.shape[0]:
        raise ValueError(f"n must be in 0..={forces.shape[0]}, got {n}")
    with torch.no_grad():
        Phi, b = model.features(states[:-1], forces)
        y = states[1:] - states[:-1]
        mask = (torch.arange(forces.shape[0], device=dev) < n).to(torch.float64)
        mu0, P0 = model.prior()
        noise_var = torch.diagonal(model.noise_cov())
        _require_diagonal(model.noise_cov())
        mean, L = information_posterior(Phi[None], b[None], y[None], mask[None], mu0, P0, noise_var)
        cov = covariance_from_precision(L)[0]
        cov = 0.5 * (cov + cov.T)
    return mean[0].cpu().numpy(), cov.cpu().numpy()


def predictive(model: PhysModel, mean, cov, state, force) -> Tuple[np.ndarray, np.ndarray]:
    """Predictive mean (4,) and covariance (4, 4) of ``y`` at ``(state, force)``
    under ``θ ~ N(mean, cov)``: ``N(Φμ + b, Φ P Φᵀ + Σ_ε)``."""
    dev = model.input_mean.device
    with torch.no_grad():
        Phi, b = model.features(_as_f64(state, dev), _as_f64(force, dev))
        mu, P = _as_f64(mean, dev), _as_f64(cov, dev)
        m = Phi @ mu + b
        S = Phi @ P @ Phi.T + model.noise_cov()
    return m.cpu().numpy(), (0.5 * (S + S.T)).cpu().numpy()


def features_numpy(model: PhysModel, state, force) -> Tuple[np.ndarray, np.ndarray]:
    """``(Φ (4, P), b (4,))`` at one ``(state, force)``, as float64 arrays."""
    dev = model.input_mean.device
    with torch.no_grad():
        Phi, b = model.features(_as_f64(state, dev), _as_f64(force, dev))
    return Phi.cpu().numpy(), b.cpu().numpy()


def _require_diagonal(noise_cov: Tensor) -> None:
    off = noise_cov - torch.diag(torch.diagonal(noise_cov))
    if bool((off != 0).any()):
        raise ValueError("the closed-form posterior here assumes a diagonal noise covariance")
