"""A meta-learned residual-force basis for the force-space estimator (issue #17, item 3).

    physalpaca-train force-basis --out DIR [--features 8] [--iterations 1000] [--seed 17003] [--save FILE]
                                 [--export FILE] [--quick]

The force-space estimator (``physalpaca.ForceSpaceEstimator``,
docs/design.md#force-space) regresses two rows per transition on the
physical parameters ``θ = [m_p, m_p·l, b_c, l, β, μ_c]``. Here a network adds
``n_f`` learned columns per row, a residual force ``Φ_net(z)·w`` whose
weights ``w`` are adapted online like θ (Neural-Fly's formulation, stacked
with the physics block as the adaptive variants stack Φ_nom and Φ_net):

    y = H θ + Φ_net(z) w + ε,   θ ~ N(μ₀, s P₀) (fixed: the ranges),  w ~ N(μ_w, s P_w) (learned)
    ε ~ N(0, s f_t Σ_F) (Σ_F learned),   s ~ InvGamma(2, 2)

with ``z = [v̄, sin θ̄, cos θ̄, ω̄, F_k, F_{k−1}, F_{k−2}, F_{k−3}]`` (the
force history lets it represent an actuator lag), and ``Φ_net`` passed
through the estimator's (1, 2, 1)/4 filter like the rows.

The meta-loss is the exact log evidence of each task's rows under this
conjugate model (a multivariate Student-t, which equals the sum of the
one-step predictive log densities of the online recursion without discount
or process noise; ``tests/test_force_basis.py`` checks that), plus
``LAMBDA`` times the negative log posterior density of the true
``[m_p·l, l]`` after 5, 20 and 100 transitions. The evidence alone does
not keep the physical block readable: trained on it alone, the basis
absorbs the cart row's moment term and m_p is lost (median errors of
20–100%); the second term is what the physical block is *for*.

Training tasks (``sample_tasks``): the training ranges of m_p and l, each of
viscous friction, pivot damping, Coulomb friction (≤ 1 N), actuator lag
(≤ 0.15 s) and an offset of the cart mass (≤ 0.15 kg) present with
probability ½, σ log-uniform in [1e-3, 1e-2], 100-step rollouts under the
training multisine. Evaluation (``evaluate``) uses the other excitation
families of the calibration (``calibration.FAMILIES``), 300-step runs and
conditions one at a time, against the physics-only block (``n_f = 0``)
with the same conjugate batch posterior.

``--export FILE`` writes the basis file of the core's
``physalpaca::force_basis`` (``physalpaca.ForceSpaceEstimator(basis=FILE)``):
the core runs the same rows, filter and network online
(``tests/test_force_basis.py`` checks the two against each other).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import NamedTuple, Optional

import numpy as np
import physalpaca
import torch
from tqdm import tqdm

from . import calibration as cal
from .data import random_forces, random_states
from .reproduce import git_commit, machine

PROG = "physalpaca-train force-basis"
DT, G, M_C = 0.05, 9.81, 1.0
#: ``physalpaca.force_space.FORCE_NOISE_COV``'s diagonal: the initial Σ_F.
FORCE_NOISE = (1.39e-3, 1.20e-3)
#: Past forces in the network input, besides the current one.
LAGS = 3
INPUTS = 5 + LAGS
#: Columns of the physics block, θ = [m_p, m_p·l, b_c, l, β, μ_c] (``FORCE_PARAMS`` in the core).
PHYS = 6
#: Weight of the physical term in the meta-loss.
LAMBDA = 1.0
#: The transitions after which the physical term is read.
SUPERVISE_AT = (5, 20, 100)
#: The scale prior ``(a₀, b₀)`` of ``NoiseModel::scaled``.
SCALE_PRIOR = (2.0, 2.0)
EVAL_AT = (3, 5, 10, 20, 100, 300)
#: The probability that each effect is present in a training task.
PRESENT = 0.5
#: Evaluation conditions: name → (effect, σ).
CONDITIONS = {
    "σ = 1e-3": ("none", 1e-3),
    "σ = 1e-2": ("none", 1e-2),
    "viscous friction": ("friction", 1e-3),
    "actuator lag": ("lag", 1e-3),
    "Coulomb friction": ("coulomb", 1e-3),
    "cart mass +0.15 kg": ("offset", 1e-3),
}


# --------------------------------------------------------------------------- rows


def wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def raw_rows(states: np.ndarray, forces: np.ndarray, cart_mass: float = M_C, gravity: float = G,
             dt: float = DT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The raw force-space rows of every transition, as the Rust core builds
    them (``ForceSpaceEstimator.rows``): ``y (N, T, 2)``, ``H (N, T, 2, PHYS)``,
    and the network input ``z (N, T, INPUTS)``."""
    s, s1 = states[:, :-1], states[:, 1:]
    a = (s1[..., 1] - s[..., 1]) / dt
    alpha = (s1[..., 3] - s[..., 3]) / dt
    v = 0.5 * (s[..., 1] + s1[..., 1])
    dtheta = wrap(s1[..., 2] - s[..., 2])
    omega = dtheta / dt
    moment = (s1[..., 3] * np.cos(s1[..., 2]) - s[..., 3] * np.cos(s[..., 2])) / dt
    theta = s[..., 2] + 0.5 * dtheta
    x = 0.5 * dtheta
    small = np.abs(x) < 1e-4
    sinc = np.where(small, 1.0 - x * x / 6.0, np.sin(x) / np.where(small, 1.0, x))
    zero = np.zeros_like(a)
    # The step average of sgn v for a linear v (the Coulomb column).
    v0, v1 = s[..., 1], s1[..., 1]
    dv = v1 - v0
    coulomb = np.where(dv == 0.0, np.sign(v0), (np.abs(v1) - np.abs(v0)) / np.where(dv == 0.0, 1.0, dv))
    H = np.stack([np.stack([a, moment, v, zero, zero, coulomb], -1),
                  np.stack([zero, zero, zero, alpha, omega, zero], -1)], -2)
    y = np.stack([forces - cart_mass * a, -(a * np.cos(theta) + gravity * np.sin(theta)) * sinc], -1)
    past = [np.concatenate([np.zeros((forces.shape[0], j)), forces[:, :-j]], axis=1) for j in range(1, LAGS + 1)]
    z = np.stack([v, np.sin(theta), np.cos(theta), omega, forces, *past], -1)
    return y, H, z


def smooth(x):
    """The causal (1, 2, 1)/4 filter of ``Smoothing::Binomial`` along axis 1
    (the first two transitions: ``r₀``, ``(r₀ + r₁)/2``); NumPy or torch."""
    out = x.clone() if isinstance(x, torch.Tensor) else x.copy()
    out[:, 1] = 0.5 * (x[:, 0] + x[:, 1])
    out[:, 2:] = 0.25 * x[:, :-2] + 0.5 * x[:, 1:-1] + 0.25 * x[:, 2:]
    return out


def noise_factors(T: int) -> np.ndarray:
    """What the filter does to the noise covariance: 1, 1/4, then 1/8."""
    f = np.full(T, 0.125)
    f[0], f[1:2] = 1.0, 0.25
    return f


# --------------------------------------------------------------------------- tasks


class Tasks(NamedTuple):
    truth: np.ndarray  # (N, 2): m_p, l
    y: torch.Tensor  # (N, T, 2), filtered
    H: torch.Tensor  # (N, T, 2, PHYS), filtered
    z: torch.Tensor  # (N, T, INPUTS), raw


def simulate(p: np.ndarray, s0: np.ndarray, forces: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Noise-free rollouts (N, T+1, 4) of ``p`` (N, 6) with cart mass ``1 + offsets``."""
    states = np.empty((len(p), forces.shape[1] + 1, 4))
    for off in np.unique(offsets):
        idx = np.flatnonzero(offsets == off)
        states[idx] = physalpaca.simulate_batch(np.ascontiguousarray(p[idx]), s0[idx], forces[idx], dt=DT,
                                                substeps=4, cart_mass=M_C + float(off))
    return states


def sample_tasks(rng: np.random.Generator, n: int, T: int, effect: str = "mixed", sigma: Optional[float] = None,
                 family: Optional[str] = None) -> Tasks:
    """``n`` tasks of ``T`` transitions. ``effect``: ``"mixed"`` (training:
    each effect present with probability ½) or one effect at a time
    (``none``, ``friction``, ``lag``, ``coulomb``, ``offset``); ``family``:
    the training multisine (None) or a calibration excitation."""
    p = np.zeros((n, 6))
    p[:, :2] = cal.uniform(rng, ((0.1, 0.5), (0.5, 1.5)), n)
    offsets = np.zeros(n)
    if effect == "mixed":
        def present() -> np.ndarray:
            return rng.random(n) < PRESENT
        p[:, 2] = rng.uniform(0.0, 1.0, n) * present()
        p[:, 3] = rng.uniform(0.0, 0.05, n) * present()
        p[:, 4] = rng.uniform(0.0, 1.0, n) * present()
        p[:, 5] = rng.uniform(0.0, 0.15, n) * present()
        offsets = rng.choice([0.0, 0.05, 0.1, 0.15], n) * present()
    elif effect == "friction":
        p[:, 2], p[:, 3] = rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 0.05, n)
    elif effect == "lag":
        p[:, 5] = rng.uniform(0.05, 0.15, n)
    elif effect == "coulomb":
        p[:, 4] = rng.uniform(0.2, 1.0, n)
    elif effect == "offset":
        offsets = np.full(n, 0.15)
    elif effect != "none":
        raise ValueError(f"effect must be mixed, none, friction, lag, coulomb or offset, got {effect!r}")
    if family is None:
        s0, forces = random_states(rng, n, (2.0, 6.0)), random_forces(rng, n, T, DT, 10.0)
    else:
        s0, forces = random_states(rng, n), cal.FAMILIES[family](rng, n, T)
    states = simulate(p, s0, forces, offsets)
    sig = np.exp(rng.uniform(np.log(1e-3), np.log(1e-2), n)) if sigma is None else np.full(n, sigma)
    states = states + sig[:, None, None] * rng.standard_normal(states.shape)
    y, H, z = raw_rows(states, forces)
    return Tasks(p[:, :2], torch.tensor(smooth(y)), torch.tensor(smooth(H)), torch.tensor(z))


# --------------------------------------------------------------------------- model


def physical_prior() -> tuple[torch.Tensor, torch.Tensor]:
    """``ForceSpaceEstimator``'s default prior of θ (mean (PHYS,), covariance (PHYS, PHYS)):
    read from a known-noise estimator, whose belief is in absolute units."""
    mean, cov = physalpaca.ForceSpaceEstimator(noise="known").posterior()
    return torch.tensor(mean), torch.tensor(cov)


class ForceBasis(torch.nn.Module):
    """``Φ_net``, the prior of its weights and the row noise Σ_F. ``features
    = 0`` is the physics-only block (nothing to learn but Σ_F)."""

    def __init__(self, features: int, input_mean: np.ndarray, input_std: np.ndarray, hidden: int = 32):
        super().__init__()
        f64 = torch.float64
        self.features = features
        self.net = torch.nn.Sequential(
            torch.nn.Linear(INPUTS, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, hidden), torch.nn.Tanh(),
            torch.nn.Linear(hidden, 2 * max(features, 1))).to(f64)
        self.register_buffer("input_mean", torch.tensor(input_mean, dtype=f64))
        self.register_buffer("input_std", torch.tensor(input_std, dtype=f64))
        self.mu_w = torch.nn.Parameter(torch.zeros(features, dtype=f64))
        self.chol_w = torch.nn.Parameter(torch.zeros(features, features, dtype=f64))
        self.log_diag_w = torch.nn.Parameter(torch.full((features,), math.log(1e-2), dtype=f64))
        self.log_noise = torch.nn.Parameter(torch.tensor(np.log(FORCE_NOISE), dtype=f64))
        mean, cov = physical_prior()
        self.register_buffer("phys_mean", mean)
        self.register_buffer("phys_cov", cov)
        # Set by :func:`load`: P_w read back verbatim from a file (empty: from the parameters).
        self.register_buffer("frozen_cov_w", torch.zeros(0, 0, dtype=f64))

    def design(self, H: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The filtered rows' regressors ``[H, Φ_net]`` (N, T, 2, PHYS + n_f)."""
        if self.features == 0:
            return H
        out = self.net((z - self.input_mean) / self.input_std)
        return torch.cat([H, smooth(out.reshape(*out.shape[:-1], 2, self.features))], -1)

    def prior(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and covariance of ``[θ, w]`` (in units of s)."""
        n = PHYS + self.features
        P = torch.zeros(n, n, dtype=torch.float64)
        P[:PHYS, :PHYS] = self.phys_cov
        if self.frozen_cov_w.numel():
            P[PHYS:, PHYS:] = self.frozen_cov_w
        elif self.features:
            L = torch.tril(self.chol_w, -1)
            P[PHYS:, PHYS:] = L @ L.T + torch.diag(torch.exp(self.log_diag_w))
        return torch.cat([self.phys_mean, self.mu_w]), P

    def noise(self, T: int) -> torch.Tensor:
        """The filtered rows' noise variances (T, 2), in units of s."""
        return torch.tensor(noise_factors(T))[:, None] * torch.exp(self.log_noise)[None, :]


def log_evidence(model: ForceBasis, tasks: Tasks) -> torch.Tensor:
    """log p(y) of every task (N,): the rows stacked, a multivariate Student-t
    with 2a₀ degrees of freedom, location Xμ and scale (b₀/a₀)(X P Xᵀ + R)."""
    X = model.design(tasks.H, tasks.z)
    N, T = tasks.y.shape[:2]
    d = 2 * T
    mu, P = model.prior()
    Xs, ys = X.reshape(N, d, -1), tasks.y.reshape(N, d)
    C = Xs @ P @ Xs.transpose(1, 2) + torch.diag_embed(model.noise(T).reshape(d).expand(N, d))
    L = torch.linalg.cholesky(C)
    w = torch.linalg.solve_triangular(L, (ys - Xs @ mu)[..., None], upper=False)[..., 0]
    a0, b0 = SCALE_PRIOR
    nu, scale = 2.0 * a0, b0 / a0
    logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1) + d * math.log(scale)
    return (math.lgamma((nu + d) / 2) - math.lgamma(nu / 2) - d / 2 * math.log(nu * math.pi) - 0.5 * logdet
            - (nu + d) / 2 * torch.log1p((w * w).sum(-1) / (scale * nu)))


class Belief(NamedTuple):
    mean: torch.Tensor  # (N, P)
    cov: torch.Tensor  # (N, P, P): (b_n/a_n)·P_n, the scale of θ's marginal Student-t
    shape: torch.Tensor  # (N,) a_n


def posterior(model: ForceBasis, tasks: Tasks, n: int) -> Belief:
    """The conjugate posterior after the first ``n`` transitions (1 ≤ n ≤ T)."""
    if not 1 <= n <= tasks.y.shape[1]:
        raise ValueError(f"n must be in [1, {tasks.y.shape[1]}] (the tasks' transitions), got {n}")
    X = model.design(tasks.H[:, :n], tasks.z[:, :n])
    y = tasks.y[:, :n]
    Rinv = 1.0 / model.noise(n)
    mu, P = model.prior()
    Pinv = torch.linalg.inv(P)
    A = Pinv + torch.einsum("ntip,ti,ntiq->npq", X, Rinv, X)
    b = Pinv @ mu + torch.einsum("ntip,ti,nti->np", X, Rinv, y)
    m = torch.linalg.solve(A, b[..., None])[..., 0]
    a0, b0 = SCALE_PRIOR
    rate = b0 + 0.5 * ((y * y * Rinv).sum((1, 2)) + mu @ Pinv @ mu - (m * b).sum(-1))
    shape = torch.full_like(rate, a0 + n)
    return Belief(m, (rate / shape)[:, None, None] * torch.linalg.inv(A), shape)


def physical_nll(model: ForceBasis, tasks: Tasks, at=SUPERVISE_AT) -> torch.Tensor:
    """−log N([m_p·l, l]_true; the posterior's mean and covariance) after each of
    ``at`` transitions (those beyond the tasks' length: after all of them), averaged (N,)."""
    at = sorted({min(n, tasks.y.shape[1]) for n in at})
    truth = torch.tensor(np.stack([tasks.truth[:, 0] * tasks.truth[:, 1], tasks.truth[:, 1]], 1))
    total = torch.zeros(len(truth), dtype=torch.float64)
    for n in at:
        post = posterior(model, tasks, n)
        L = torch.linalg.cholesky(post.cov[:, [1, 3]][:, :, [1, 3]])
        w = torch.linalg.solve_triangular(L, (truth - post.mean[:, [1, 3]])[..., None], upper=False)[..., 0]
        total = total + 0.5 * (w * w).sum(-1) + torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    return total / len(at)


def read_out(belief: Belief) -> np.ndarray:
    """``(m_p, l) = (θ₁/θ₃, θ₃)`` (N, 2)."""
    m = belief.mean.detach()
    return torch.stack([m[:, 1] / m[:, 3], m[:, 3]], -1).numpy()


# --------------------------------------------------------------------------- training


def build(features: int, seed: int) -> ForceBasis:
    """A fresh model, its input scaling from 500 training tasks of ``seed``."""
    z = sample_tasks(np.random.default_rng([seed, 0x5CA1E]), 500, 100).z.reshape(-1, INPUTS).numpy()
    torch.manual_seed(seed)
    return ForceBasis(features, z.mean(0), z.std(0))


def train(model: ForceBasis, iterations: int, seed: int, batch: int = 32, horizon: int = 100,
          progress: bool = True) -> list:
    """Adam on ``−evidence/(2T) + LAMBDA·physical_nll`` over fresh tasks;
    returns the curve ``[(iteration, loss, evidence term)]`` every 50."""
    rng = np.random.default_rng([seed, 1])
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    curve = []
    bar = tqdm(range(iterations), desc="force basis", disable=not progress)
    for it in bar:
        tasks = sample_tasks(rng, batch, horizon)
        ev = -log_evidence(model, tasks).mean() / (2 * horizon)
        loss = ev + LAMBDA * physical_nll(model, tasks).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if it % 50 == 0 or it == iterations - 1:
            curve.append((it, loss.item(), ev.item()))
            bar.set_postfix(loss=f"{loss.item():.3f}")
    return curve


# --------------------------------------------------------------------------- export

#: The ``format`` the core's loader requires (``physalpaca::force_basis::BASIS_FORMAT``).
BASIS_FORMAT = "physalpaca-force-basis/1"


def export(model: ForceBasis, path: Path, command: str = "") -> None:
    """Writes ``model`` as the core's force-basis file: the layers, input
    scaling, prior of w and row noise in float32, the metadata ``format``
    (and ``command``). Only a model with the compiled 8 columns loads."""
    from safetensors.torch import save_file

    if model.features != 8:
        raise ValueError(f"the core's basis has 8 columns per row, this model {model.features}")
    mean, cov = model.prior()
    linear = [m for m in model.net if isinstance(m, torch.nn.Linear)]
    tensors = {f"layers.{i}.{k}": getattr(layer, k) for i, layer in enumerate(linear) for k in ("weight", "bias")}
    tensors.update(input_mean=model.input_mean, input_std=model.input_std, prior_mean=mean[PHYS:],
                   prior_cov=cov[PHYS:, PHYS:], noise_var=torch.exp(model.log_noise))
    tensors = {k: v.detach().to(torch.float32).contiguous() for k, v in tensors.items()}
    save_file(tensors, str(path), metadata={"format": BASIS_FORMAT, "command": command})


def load(path: Path) -> ForceBasis:
    """A model read back from a basis file, in float64 with the file's
    float32 values (what the core computes with)."""
    from safetensors.torch import load_file

    t = load_file(str(path))
    model = ForceBasis(8, t["input_mean"].double().numpy(), t["input_std"].double().numpy())
    linear = [m for m in model.net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for i, layer in enumerate(linear):
            layer.weight.copy_(t[f"layers.{i}.weight"].double())
            layer.bias.copy_(t[f"layers.{i}.bias"].double())
        model.mu_w.copy_(t["prior_mean"].double())
        model.log_noise.copy_(torch.log(t["noise_var"].double()))
    model.frozen_cov_w = t["prior_cov"].double()
    return model


# --------------------------------------------------------------------------- evaluation


def evaluate(models: dict, seed: int, n: int, T: int, at=EVAL_AT) -> dict:
    """Median m_p and l errors (%) after each of ``at`` transitions, per
    condition, family and model: ``{condition: {family: {model: {"m_p": [...], "l": [...]}}}}``."""
    at = [k for k in at if k <= T]
    out: dict = {}
    for c, (name, (effect, sigma)) in enumerate(CONDITIONS.items()):
        out[name] = {}
        for f, family in enumerate(cal.FAMILIES):
            tasks = sample_tasks(np.random.default_rng([seed, c, f]), n, T, effect, sigma, family)
            out[name][family] = {}
            with torch.no_grad():
                for label, model in models.items():
                    est = np.stack([read_out(posterior(model, tasks, k)) for k in at], 1)
                    err = 100.0 * np.median(np.abs(est / tasks.truth[:, None, :] - 1.0), axis=0)
                    out[name][family][label] = {"m_p": err[:, 0].tolist(), "l": err[:, 1].tolist()}
    return out


def markdown(res: dict) -> str:
    at = res["at"]
    lines = [
        "# A meta-learned residual-force basis (issue #17, item 3): trainer results",
        "",
        f"Made by `{res['command']}` at commit `{res['commit']}` on {res['machine']}, in {res['seconds']:.0f} s "
        f"({res['iterations']} iterations of {res['batch']} tasks, {res['features']} learned columns per row).",
        "",
        "Median m_p / l error (%) of the conjugate batch posterior after n transitions, "
        f"{res['tasks']} tasks per row, {res['steps']}-step runs under excitations training never used "
        "(`calibration.FAMILIES`); `physics-only` is the force-space block without a network, "
        "the same posterior. This is the trainer's view, not yet the online estimator's "
        "(no discount, no process noise, no change detection).",
        "",
        "| condition | excitation | model | " + " | ".join(f"n = {k}" for k in at) + " |",
        "|---|---|---|" + "---|" * len(at),
    ]
    for cond, fams in res["errors"].items():
        for family, models in fams.items():
            for label, e in models.items():
                cells = " | ".join(f"{m:.1f} / {l:.2f}" for m, l in zip(e["m_p"], e["l"]))
                lines.append(f"| {cond} | {family} | {label} | {cells} |")
    lines += ["", "## Reading", ""]
    for cond, fams in res["errors"].items():
        wins = [(k, family) for family, m in fams.items() for i, k in enumerate(at)
                if m["learned"]["m_p"][i] < m["physics-only"]["m_p"][i]]
        lines.append(f"- **{cond}**: the learned basis reads m_p better in {len(wins)} of "
                     f"{len(at) * len(fams)} (n, excitation) cells"
                     + (f" (n = {', '.join(str(k) for k in sorted({k for k, _ in wins}))})." if wins else "."))
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--features", type=int, default=8, help="learned columns per row (default 8)")
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=17003)
    ap.add_argument("--tasks", type=int, default=40, help="evaluation tasks per row")
    ap.add_argument("--steps", type=int, default=300, help="transitions per evaluation run")
    ap.add_argument("--save", type=Path, help="also write the trained basis (a torch state dict) here")
    ap.add_argument("--export", type=Path, help="also write the basis file the core reads "
                    "(physalpaca.ForceSpaceEstimator(basis=FILE))")
    ap.add_argument("--quick", action="store_true", help="a tiny run (a test of the pipeline)")
    args = ap.parse_args(argv)
    if args.features < 1 or args.iterations < 1 or args.tasks < 1 or args.steps < 3:
        ap.error("--features, --iterations and --tasks must be >= 1 and --steps >= 3")
    if args.quick:
        args.iterations, args.tasks, args.steps = 5, 4, 30
    torch.set_num_threads(max(1, torch.get_num_threads()))
    start = time.time()
    learned = build(args.features, args.seed)
    curve = train(learned, args.iterations, args.seed, progress=sys.stderr.isatty())
    models = {"physics-only": build(0, args.seed), "learned": learned}
    errors = evaluate(models, args.seed + 1, args.tasks, args.steps)
    command = f"{PROG} --out {args.out}" + (" --quick" if args.quick else "")
    if not args.quick:
        command += f" --features {args.features} --iterations {args.iterations} --seed {args.seed}"
    if args.export is not None:
        command += f" --export {args.export}"
    res = {"command": command, "commit": git_commit(), "machine": machine(), "seconds": time.time() - start,
           "iterations": args.iterations, "batch": 32, "features": args.features, "tasks": args.tasks,
           "steps": args.steps, "at": [k for k in EVAL_AT if k <= args.steps], "curve": curve, "errors": errors}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "force_basis.json").write_text(json.dumps(res, indent=1) + "\n")
    (args.out / "force_basis.md").write_text(markdown(res))
    if args.save is not None:
        torch.save(learned.state_dict(), args.save)
    if args.export is not None:
        export(learned, args.export, command)
    print(f"wrote {args.out / 'force_basis.md'} ({res['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
