"""Calibration of the online estimator on conditions training never used (issue #16).

    python -m physalpaca_train.calibration --out DIR [--tasks 40] [--steps 1000] [--seed 16016] [--quick]

Writes ``DIR/calibration.md``, ``DIR/calibration.json`` and
``DIR/figures/calibration_*.png``. Every run goes through the wheel's Rust
estimator (``Estimator.run`` over whole trajectories) with the shipped
weights; nothing is trained, and the same ``--seed`` gives the same numbers.

Tasks (none of them a training distribution; training used 60–100-step
rollouts under a 6-sine multisine, docs/design.md#defaults-and-ranges):

- **excitations** (|F| ≤ 10 N at every step): ``sines+steps``, 3 random
  sines (0.05–3 Hz) plus random force doublets (a level held for 3–20
  steps, then its negative for as long, so the cart's speed stays bounded),
  mixed with a random weight; ``chirp``, one sine whose frequency sweeps
  linearly between 0.1–0.3 Hz and 1.5–3 Hz (up or down) over the run, random
  amplitude 3–10 N and phase;
- **no-change runs** of ``--steps`` transitions from random initial states
  (θ over the whole circle), poles from the training ranges, at σ ∈ {1e-3,
  3e-3, 1e-2}, with and without unmodelled friction (b_c ∈ [0, 1] N·s/m,
  b_p ∈ [0, 0.05] N·m·s/rad per task); within a family every σ and the
  friction conditions share the poles, initial states, forces and the unit
  noise draws, so the rows differ only in what the row names;
- **a uniform rod** of mass m and length L: exactly the point mass
  m_p = 3m/4 at l = 2L/3 with m/4 added to the cart, simulated with
  ``cart_mass = 1 + m/4`` (the estimators assume 1); the truth is
  (3m/4, 2L/3), drawn inside the training ranges;
- **switch runs**: m_p and l each move by ≥ 30% at a random transition in
  [0.2, 0.6]·T (200–600 of 1000), the rollout continuing from the state;
- **drift**: m_p ramps by +50% over the last T/2 transitions (constant
  within 10-step chunks), l fixed.

Every estimator row uses the model's fitted noise shape (the default,
docs/design.md#noise-shape) unless its label says ``no shape``.

Metrics (one-step ones over transitions 20..T−1, where ``e`` is the observed
increment minus ``pred_mean`` and ``C`` the reported ``pred_cov``):

- ``cov90``: share of steps with ``eᵀC⁻¹e`` below the χ²(4) 0.9 quantile
  (7.78). With ``noise="scaled"`` the predictive is a Student-t (a mixture
  of them with K > 1) whose covariance C is reported, so this is approximate,
  and with K > 1 the spread of improbable hypotheses widens C;
- ``cov90_z``: share of (step, component) inside the estimator's own 90%
  interval of that component (``pred_lo``, ``pred_hi``: the quantiles of the
  predictive itself, the run-length mixture of Student-t's included);
  ``cov90_mm``: the same with the moment-matched ``|e_i| < 1.645·√C_ii``;
- ``nll``: mean −log_likelihood per step;
- false alarms per 1000 transitions: the alarm onsets (``change_detected``)
  on the no-change runs;
- parameter coverage at n ∈ {20, 100, T}: share of tasks whose 90%
  interval after n transitions holds the truth (m_p, l apart): the
  estimator's own interval (``params_lo``, ``params_hi``, the belief's
  quantiles) where the run has one, else ``mean ± 1.645·std``
  (``reproduce_stages.param_coverage``);
  half-width: median ``1.645·std / truth``; errors: median
  ``|estimate / truth − 1|``, the estimate the read-out's median
  ``params_median`` (:func:`point`: the mean with one hypothesis; under the
  K = 16 mixture the mean is pulled toward the prior by the fresh
  hypotheses), ``inverse-ls``'s least-squares solution;
- switch: delay = transitions from the first one with the new pole to the
  first alarm onset at or after it; missed = no onset within 50 (counted
  as never in the median); errors 50 transitions after the change;
- drift: errors after the last transition against the last true m_p and l.

The process-noise level q of the ``+ q`` rows is picked first, on tuning
tasks of their own seed (:func:`choose_q`); the hazard/window/threshold
sweep runs ``SWEEP_MODEL`` (noise scaled) on switch runs and no-change runs of
sines+steps at σ = 1e-3, also of their own seed (:func:`sweep_stage`,
:func:`best_setting`), and the choice and the defaults are then measured on
the evaluation runs (``sweep_check``).
Not wired into ``physalpaca-train`` yet; run it as a module.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import physalpaca
from tqdm import tqdm

from . import plots, switch
from .config import TrainConfig
from .data import random_states, sample_tasks
from .reproduce import git_commit, machine, timed_stage
from .reproduce_report import num, pct
from .reproduce_stages import estimator, param_coverage
from .variants import DEFAULT_WEIGHTS, SCENARIO_TABLE

PROG = "python -m physalpaca_train.calibration"
CFG = TrainConfig()
FRICTION = SCENARIO_TABLE["friction"]
SIGMAS = (1e-3, 3e-3, 1e-2)
#: χ²(4) 0.9 quantile: 1 − e^{−x/2}(1 + x/2) = 0.9.
CHI2_4_90 = 7.779440339734858
#: The 90% quantile of χ² with 2 degrees of freedom (the force-space rows): −2 ln 0.1.
CHI2_2_90 = 4.605170185988091
Z90 = plots.Z90
#: First transition of the one-step metrics.
START = 20
#: An alarm later than this many transitions after a change counts as missed.
MISS_WITHIN = 50
#: Errors are read this many transitions after a change.
AFTER = 50
FORGETTING = 0.98
#: Process-noise levels tried by :func:`choose_q` (0: none).
Q_GRID = (0.0, 1e-5, 1e-4, 1e-3, 1e-2)
K = 16
#: The rows whose alarms and errors are split by |ω| (sines+steps, σ = 1e-3).
SPEED_ROWS = ("adaptive known, no shape", "adaptive scaled, no shape", "adaptive known", "adaptive scaled")
#: The model whose detector the sweep tunes: the default model.
SWEEP_MODEL = "adaptive"
#: The hazard/threshold/window grid of the detector sweep.
SWEEP = {"hazard": (1e-3, 1e-2, 3e-2), "threshold": (0.5, 0.9, 0.99), "window": (1, 3, 10)}
#: The sweep's no-change runs (sines+steps, σ = 1e-3; name → with friction)
#: and switch runs (name → σ): a setting is judged by its worst set.
SWEEP_STILL = {"σ = 1e-3": False, "σ = 1e-3, friction": True}
SWEEP_SWITCH = {"σ = 1e-3": 1e-3, "σ = 1e-2": 1e-2}
#: The detector's defaults (``Estimator`` options).
DEFAULTS = {"hazard": 0.01, "threshold": 0.9, "window": 3}
DRIFT_CHUNK = 10
SWITCH_MOVE = 0.3
QUICK = {"tasks": 6, "steps": 300}
TRAINING = "training (multisine, 60 steps)"

# --------------------------------------------------------------------------- excitations


def forces_sines_steps(rng: np.random.Generator, n: int, T: int, dt: float = CFG.dt,
                       amplitude: float = CFG.force_amplitude) -> np.ndarray:
    """Family (a), (n, T): ``A·(w·sines + (1 − w)·doublets)`` with A ∈ [0.5, 1]·amplitude,
    w ∈ [0.3, 0.7]; sines: 3 components, 0.05–3 Hz, weights summing to 1;
    doublets: a level uniform in [−1, 1] for 3–20 steps, then its negative
    for as long. |F| ≤ amplitude by construction."""
    scale = amplitude * rng.uniform(0.5, 1.0, n)
    mix = rng.uniform(0.3, 0.7, n)
    freq = rng.uniform(0.05, 3.0, (n, 3))
    phase = rng.uniform(0.0, 2.0 * np.pi, (n, 3))
    weight = rng.uniform(0.2, 1.0, (n, 3))
    weight /= weight.sum(axis=1, keepdims=True)
    t = np.arange(T) * dt
    arg = 2.0 * np.pi * freq[:, None, :] * t[None, :, None] + phase[:, None, :]
    sines = np.einsum("nk,ntk->nt", weight, np.sin(arg))
    steps = np.empty((n, T))
    for i in range(n):
        k = 0
        while k < T:
            d, level = int(rng.integers(3, 21)), rng.uniform(-1.0, 1.0)
            steps[i, k:k + d], steps[i, k + d:k + 2 * d] = level, -level
            k += 2 * d
    return scale[:, None] * (mix[:, None] * sines + (1.0 - mix[:, None]) * steps)


def forces_chirp(rng: np.random.Generator, n: int, T: int, dt: float = CFG.dt,
                 amplitude: float = CFG.force_amplitude) -> np.ndarray:
    """Family (b), (n, T): a linear chirp between f_lo ∈ [0.1, 0.3] Hz and
    f_hi ∈ [1.5, 3] Hz over the whole run (up or down at random), amplitude
    uniform in [0.3, 1]·amplitude, random phase."""
    amp = amplitude * rng.uniform(0.3, 1.0, n)
    lo, hi = rng.uniform(0.1, 0.3, n), rng.uniform(1.5, 3.0, n)
    up = rng.random(n) < 0.5
    f0, f1 = np.where(up, lo, hi), np.where(up, hi, lo)
    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    t = np.arange(T) * dt
    arg = 2.0 * np.pi * (f0[:, None] * t + (f1 - f0)[:, None] * t**2 / (2.0 * T * dt)) + phase[:, None]
    return amp[:, None] * np.sin(arg)


FAMILIES = {"sines+steps": forces_sines_steps, "chirp": forces_chirp}

# --------------------------------------------------------------------------- tasks


def rollouts(params: np.ndarray, states0: np.ndarray, forces: np.ndarray, cart_mass=None) -> np.ndarray:
    """Noise-free states (N, T+1, 4) under ``params`` (N, P) or per transition
    (N, T, P) (P = 2: [m_p, l]; 4: with b_c, b_p; 6: with Coulomb friction μ
    and an actuator lag τ), simulated segment by segment between the
    transitions where any task's parameters change, each segment continuing
    from the state the last one reached. ``cart_mass`` (N,) per task
    (default 1). The actuator restarts at rest in each segment, so a lag is
    exact only in runs whose parameters do not change."""
    N, T = forces.shape
    params = np.asarray(params, dtype=float)
    if params.ndim == 2:
        params = np.repeat(params[:, None], T, axis=1)
    if params.shape[2] == 4 and not np.any(params[..., 2:]):
        params = params[..., :2]  # the frictionless path of the simulator
    masses = np.full(N, CFG.m_c) if cart_mass is None else np.asarray(cart_mass, dtype=float)
    cuts = [0, *np.flatnonzero(np.any(params[:, 1:] != params[:, :-1], axis=(0, 2))) + 1, T]
    clean = np.empty((N, T + 1, 4))
    clean[:, 0] = states0
    for mass in np.unique(masses):
        idx = np.flatnonzero(masses == mass)
        for a, b in zip(cuts[:-1], cuts[1:]):
            clean[idx, a:b + 1] = physalpaca.simulate_batch(
                np.ascontiguousarray(params[idx, a]), np.ascontiguousarray(clean[idx, a]),
                np.ascontiguousarray(forces[idx, a:b]), dt=CFG.dt, substeps=CFG.substeps, cart_mass=float(mass))
    return clean


def uniform(rng: np.random.Generator, ranges, n: int) -> np.ndarray:
    """(n, len(ranges)) draws, column j uniform in ``ranges[j]``."""
    return np.stack([rng.uniform(lo, hi, n) for lo, hi in ranges], axis=1)


class Condition(NamedTuple):
    family: str
    sigma: float
    friction: bool = False
    rod: bool = False

    @property
    def name(self) -> str:
        return f"{self.family}, σ = {self.sigma:g}" + ", friction" * self.friction + ", rod" * self.rod


def conditions() -> list:
    """Every no-change condition: both families × σ × friction, and the rod at σ = 1e-3."""
    out = [Condition(f, s, fr) for f in FAMILIES for fr in (False, True) for s in SIGMAS]
    return out + [Condition(f, SIGMAS[0], rod=True) for f in FAMILIES]


class Base(NamedTuple):
    """One family's draws, shared by its conditions."""

    point: np.ndarray  # (N, 2) m_p, l
    rod: np.ndarray  # (N, 2) m, L of the rod
    friction: np.ndarray  # (N, 2) b_c, b_p
    states0: np.ndarray
    forces: np.ndarray
    noise: np.ndarray  # (N, T+1, 4) unit normal


def base_draws(seed: int, family: str, n: int, T: int) -> Base:
    rng = np.random.default_rng([seed, list(FAMILIES).index(family)])
    point = uniform(rng, (CFG.mass_range, CFG.length_range), n)
    # (3m/4, 2L/3) inside the training ranges.
    rod = uniform(rng, (tuple(4 / 3 * x for x in CFG.mass_range), tuple(1.5 * x for x in CFG.length_range)), n)
    friction = uniform(rng, (FRICTION.cart_friction, FRICTION.pivot_damping), n)
    states0 = random_states(rng, n)
    forces = FAMILIES[family](rng, n, T)
    return Base(point, rod, friction, states0, forces, rng.standard_normal((n, T + 1, 4)))


class Tasks(NamedTuple):
    truth: np.ndarray  # (N, 2) of the physical block, or (N, T, 2) per transition
    states: np.ndarray  # observed (N, T+1, 4)
    forces: np.ndarray


def condition_tasks(cond: Condition, base: Base, cache: dict) -> Tasks:
    """The observed rollouts of one condition (the noise-free ones cached per
    family, friction and rod in ``cache``)."""
    N = len(base.point)
    if cond.rod:
        m, L = base.rod.T
        truth, cart_mass = np.stack([0.75 * m, 2.0 / 3.0 * L], axis=1), CFG.m_c + m / 4.0
    else:
        truth, cart_mass = base.point, None
    key = (cond.family, cond.friction, cond.rod)
    if key not in cache:
        fr = base.friction if cond.friction else np.zeros((N, 2))
        cache[key] = rollouts(np.hstack([truth, fr]), base.states0, base.forces, cart_mass)
    return Tasks(truth, cache[key] + cond.sigma * base.noise, base.forces)


def switch_tasks(seed: int, n: int, T: int, sigma: float = SIGMAS[0]):
    """Switch runs under family (a): pairs (n, 2, 2) of [m_p, l] with both
    moving ≥ 30% (training ranges), the first transition with the new pole
    (n,), and the tasks (truth: the new pole)."""
    rng = np.random.default_rng([seed, 100])
    pairs = np.empty((0, 2, 2))
    while len(pairs) < n:
        more = switch.random_pairs(rng, n)
        pairs = np.concatenate([pairs, more[np.all(np.abs(more[:, 1] / more[:, 0] - 1) >= SWITCH_MOVE, axis=1)]])
    pairs = pairs[:n]
    t_change = rng.integers(round(0.2 * T), round(0.6 * T) + 1, n)
    forces = forces_sines_steps(rng, n, T)
    s0 = random_states(rng, n)
    per_step = np.where(np.arange(T)[None, :, None] < t_change[:, None, None], pairs[:, :1], pairs[:, 1:])
    clean = rollouts(per_step, s0, forces)
    return pairs, t_change, Tasks(pairs[:, 1], clean + sigma * rng.standard_normal(clean.shape), forces)


def drift_tasks(seed: int, n: int, T: int, sigma: float = SIGMAS[0]) -> Tasks:
    """m_p ramps linearly by +50% over the last T/2 transitions (constant in
    each 10-step chunk, at the ramp's value mid-chunk), l fixed; family (a).
    Truth (n, T, 2) per transition."""
    rng = np.random.default_rng([seed, 200])
    lo, hi = CFG.mass_range
    pole = uniform(rng, ((lo, hi / 1.5), CFG.length_range), n)
    forces = forces_sines_steps(rng, n, T)
    s0 = random_states(rng, n)
    mid = (np.arange(T) // DRIFT_CHUNK) * DRIFT_CHUNK + DRIFT_CHUNK / 2
    ramp = 1.0 + 0.5 * np.clip((mid - (T - T // 2)) / (T // 2), 0.0, 1.0)
    truth = np.repeat(pole[:, None], T, axis=1)
    truth[..., 0] *= ramp[None, :]
    clean = rollouts(truth, s0, forces)
    return Tasks(truth, clean + sigma * rng.standard_normal(clean.shape), forces)


# --------------------------------------------------------------------------- methods


#: The rows without the fitted noise shape (docs/design.md#noise-shape):
#: every other row uses the model's shape, the estimator's default.
#: The force-space physics block (``physalpaca.ForceSpaceEstimator``), run in place of a model.
FORCE = "force-physics"
FORCE_ROW = "force-physics scaled"
FORCE_BINOMIAL = "force-physics scaled, (1,2,1)/4 on both rows"
FORCE_MIDPOINT = "force-physics scaled, midpoint pole row"
#: The block's defaults until 66a1329: the integral filter and q = 3e-7 in absolute units.
FORCE_INTEGRAL = "force-physics scaled, integral filter, q=3e-7 absolute"
#: The block's defaults from 66a1329 until the compensated rows: the whitened rows alone, q = 3e-9.
FORCE_WHITEN = "force-physics scaled, whitened rows, q=3e-9"
NO_SHAPE_KNOWN = "adaptive known, no shape"
NO_SHAPE = "adaptive scaled, no shape"
#: Rows without the fitted physical floor (docs/design.md#physical-read-out):
#: the belief's spread alone; every other adaptive row has the model's floor.
NO_FLOOR = "adaptive scaled, no floor"
NO_FLOOR_K1 = "adaptive K=1 known, no floor"
#: The models whose fitted floor the page states.
FLOOR_MODELS = ("adaptive", "adaptive-orth", "adaptive-friction")


#: Tasks per condition of the power check: the force-space rows, which are cheap, on this many other tasks, so
#: that the whole-condition parameter-coverage target can be judged (chance_whole(200) ≈ 0.98, against
#: chance_whole(40) ≈ 0.55 for a method whose every cell covers exactly 0.90).
POWER_TASKS = 200


def power_stage(seed: int, n: int, T: int, at, q: float, weights: Path) -> dict:
    """The parameter coverage of the force-space rows of :func:`methods` on ``n`` tasks per no-change
    condition drawn from their own seed (``seed + 101``; 16023, seed + 7, is the tuning seed of train/scripts/force_choose_q.py): label → condition name → metrics."""
    labels = [FORCE_ROW, FORCE_WHITEN]
    bases = {f: base_draws(seed + 101, f, n, T) for f in FAMILIES}
    caches: dict = {f: {} for f in FAMILIES}
    out: dict = {k: {} for k in labels}
    for cond in conditions():
        tasks = condition_tasks(cond, bases[cond.family], caches[cond.family])
        for k in labels:
            model, options = methods(q)[k]
            m, _ = method_row(model, options, tasks, at, weights)
            out[k][cond.name] = {x: v for x, v in m.items() if "_cover@" in x or x == "tasks"}
    return out


def chance_whole(tasks: int, cells: int = 6, p: float = 0.9) -> float:
    """The probability that ``cells`` independent coverages over ``tasks`` runs, each of a method that covers
    exactly ``p``, all fall in the parameter-coverage band [0.80, 0.95]: the best a perfectly calibrated
    method can expect of the whole-condition target (m_p and l at three n) with this many tasks."""
    from math import comb

    lo, hi = 0.80 * tasks - 1e-9, 0.95 * tasks + 1e-9
    one = sum(comb(tasks, k) * p**k * (1 - p) ** (tasks - k) for k in range(tasks + 1) if lo <= k <= hi)
    return one**cells


def methods(q: float) -> dict:
    """Label → (model, ``Estimator`` options) of the rows of each no-change condition."""
    # The noise model is always named: a model's default is the one it records.
    det, sc, kn = {"max_hypotheses": K}, {"noise": "scaled"}, {"noise": "known"}
    flat, bare = {"noise_shape": "none"}, {"physical_floor": "none"}
    return {
        "adaptive known": ("adaptive", {**det, **kn}),
        "adaptive scaled": ("adaptive", {**det, **sc}),
        NO_SHAPE_KNOWN: ("adaptive", {**det, **kn, **flat}),
        NO_SHAPE: ("adaptive", {**det, **sc, **flat}),
        NO_FLOOR: ("adaptive", {**det, **sc, **bare}),
        f"adaptive scaled + q={q:g}": ("adaptive", {**det, **sc, "process_noise": q}),
        # The scale plugged into the θ update: the prior of θ stays in θ's
        # units whatever the noise (design §6), which the clean tables of
        # `quality` favour (docs/quality.md, train/README.md).
        "adaptive plug-in": ("adaptive", {**det, "noise": "plugin"}),
        "adaptive-friction known": ("adaptive-friction", {**det, **kn}),
        "adaptive-friction scaled": ("adaptive-friction", {**det, **sc}),
        "nominal-ls known": ("nominal-ls", {**det, **kn}),
        "nominal-ls scaled": ("nominal-ls", {**det, **sc}),
        "adaptive K=1 known": ("adaptive", kn),
        NO_FLOOR_K1: ("adaptive", {**kn, **bare}),
        "adaptive K=1 scaled": ("adaptive", sc),
        f"adaptive K=1 known + q={q:g}": ("adaptive", {**kn, "process_noise": q}),
        f"adaptive K=1 scaled + q={q:g}": ("adaptive", {**sc, "process_noise": q}),
        # Its defaults: noise scaled, the compensated rows, the pole row by
        # quadrature, the core's DEFAULT_PROCESS_NOISE in the scale's units.
        FORCE_ROW: (FORCE, det),
        FORCE_WHITEN: (FORCE, {**det, "smoothing": "whiten", "process_noise": 3e-9}),
        "force-physics scaled, no smoothing": (FORCE, {**det, "smoothing": "none"}),
        FORCE_BINOMIAL: (FORCE, {**det, "smoothing": "binomial"}),
        FORCE_MIDPOINT: (FORCE, {**det, "pole_row": "midpoint"}),
        FORCE_INTEGRAL: (FORCE, {**det, "smoothing": "integral", "process_noise": 3e-7,
                                 "process_noise_units": "absolute"}),
        "force-physics scaled, q=0": (FORCE, {**det, "process_noise": 0.0}),
        "force-physics plug-in": (FORCE, {**det, "noise": "plugin"}),
        "force-physics K=1 scaled": (FORCE, {}),
    }


def tracking_methods(q: float, hypotheses: int) -> dict:
    """plain / forgetting / process noise, each with the noise known and scaled."""
    out = {}
    for noise in ("known", "scaled"):
        for what, extra in (("plain", {}), (f"λ = {FORGETTING:g}", {"forgetting": FORGETTING}),
                            (f"q = {q:g}", {"process_noise": q})):
            out[f"adaptive K={hypotheses} {noise}, {what}"] = ("adaptive", {"max_hypotheses": hypotheses,
                                                                           "noise": noise, **extra})
    out[f"adaptive K={hypotheses} plug-in, plain"] = ("adaptive", {"max_hypotheses": hypotheses, "noise": "plugin"})
    out[f"force-physics K={hypotheses} scaled"] = (FORCE, {"max_hypotheses": hypotheses})
    return out


def run(model: str, options: dict, states: np.ndarray, forces: np.ndarray, weights: Path = DEFAULT_WEIGHTS) -> dict:
    """Every output of ``Estimator.run`` over every rollout from the prior,
    stacked (N, T, …): ``Estimator.run_batch``, on all cores (for ``FORCE``,
    ``ForceSpaceEstimator.run_batch``)."""
    if model == FORCE:
        return physalpaca.ForceSpaceEstimator(**options).run_batch(states, forces)
    return estimator(model, weights, **options).run_batch(states, forces)


def inverse_ls_friction_available() -> bool:
    """Whether this wheel's ``InverseLeastSquares`` takes ``friction=True``."""
    try:
        physalpaca.InverseLeastSquares(friction=True)
    except TypeError:
        return False
    return True


def inverse_ls(states: np.ndarray, forces: np.ndarray, at, **options) -> np.ndarray:
    """``inverse-ls`` estimates (N, T, 2), NaN except after the n ∈ ``at``
    transitions (NaN where still undetermined)."""
    N, T = forces.shape
    out = np.full((N, T, 2), np.nan)
    for i in range(N):
        ls = physalpaca.InverseLeastSquares(**options)
        k = 0
        for n in sorted(at):
            for k in range(k, n):
                ls.update(states[i, k], float(forces[i, k]), states[i, k + 1])
            k = n
            try:
                out[i, n - 1] = ls.estimate()
            except physalpaca.PhysalpacaError:
                pass
    return out


# --------------------------------------------------------------------------- metrics


def one_step(out: dict, states: np.ndarray, start: int = START) -> dict:
    """Coverage and NLL of the one-step predictive over transitions start..T−1:
    of the state increment, or for a force-space run (one with ``observed``)
    of its 2-dimensional rows."""
    force = "observed" in out
    y = out["observed"] if force else np.diff(states, axis=1)
    e = (y - out["pred_mean"])[:, start:]
    C = out["pred_cov"][:, start:]
    d2 = np.einsum("nti,nti->nt", e, np.linalg.solve(C, e[..., None])[..., 0])
    z = np.abs(e) / np.sqrt(np.diagonal(C, axis1=2, axis2=3))
    yy = y[:, start:]
    inside = (out["pred_lo"][:, start:] < yy) & (yy < out["pred_hi"][:, start:])
    m = {"cov90": float(np.mean(d2 < (CHI2_2_90 if force else CHI2_4_90))), "cov90_z": float(np.mean(inside)),
         "cov90_mm": float(np.mean(z < Z90)), "nll": float(np.mean(-out["log_likelihood"][:, start:]))}
    if np.any(out["noise_scale"] != 1.0):
        m["noise_scale"] = float(np.median(out["noise_scale"][:, start:]))
    return m


def param_metrics(params: np.ndarray, std, truth: np.ndarray, at, lo=None, hi=None) -> dict:
    """Errors (``mp@n``, ``l@n``; signed: ``mp_bias@n``), 90% coverage
    (``mp_cover@n``), half-widths (``mp_hw@n``, relative to the truth) and
    the share of non-physical read-outs (``invalid@n``: m_p or l ≤ 0 or not
    finite) after n ∈ ``at`` transitions. The intervals are the estimator's
    own (``lo``, ``hi``) where given, else ``params ± 1.645·std``."""
    m = {}
    if std is not None:
        m.update(param_coverage({"params": params, "params_std": std, "params_lo": lo, "params_hi": hi}, truth, at))
    for n in at:
        est = params[:, n - 1]
        m[f"mp@{n}"], m[f"l@{n}"] = (float(x) for x in np.nanmedian(np.abs(est / truth - 1), axis=0))
        m[f"mp_bias@{n}"], m[f"l_bias@{n}"] = (float(x) for x in np.nanmedian(est / truth - 1, axis=0))
        m[f"invalid@{n}"] = float(np.mean(~np.all(np.isfinite(est) & (est > 0), axis=1)))
        if std is not None:
            half = Z90 * std[:, n - 1] if lo is None else 0.5 * (hi[:, n - 1] - lo[:, n - 1])
            m[f"mp_hw@{n}"], m[f"l_hw@{n}"] = (float(x) for x in np.median(half / truth, axis=0))
    return m


def point(out: dict) -> np.ndarray:
    """The read-out's point estimate of ``[m_p, l]``: ``params_median``, the
    belief's own median (inside its 90% interval; the mean with one
    hypothesis), where the estimator reports it, else ``params_mean``
    (``inverse-ls``). Under a mixture over run lengths the mean is pulled
    toward the prior by the fresh hypotheses, which the hazard gives weight
    at every step."""
    return out["params_median"] if "params_median" in out else out["params_mean"]


def intervals(out: dict) -> tuple:
    """``(params_lo, params_hi)`` of a run (None, None for one without them)."""
    return out.get("params_lo"), out.get("params_hi")


def alarms_per_1000(detected: np.ndarray) -> float:
    """Alarm onsets per 1000 transitions (``change_detected`` marks onsets);
    the same as ``switch.false_alarms_per_1000``, which counts rising edges,
    unless two onsets were adjacent."""
    return float(1000.0 * np.sum(detected) / detected.size)


def delays(detected: np.ndarray, t_change: np.ndarray) -> np.ndarray:
    """Transitions from each change to the first onset at or after it; inf
    where none comes within ``MISS_WITHIN``."""
    d = np.concatenate([switch.detection_delays(row[None], int(t)) for row, t in zip(detected, t_change)])
    return np.where(d < MISS_WITHIN, d, np.inf)


def detection_metrics(detected: np.ndarray, t_change: np.ndarray) -> dict:
    d = delays(detected, t_change)
    before = np.arange(detected.shape[1])[None, :] < t_change[:, None]
    hit = d[np.isfinite(d)]
    return {"median_delay": float(np.median(d)), "mean_delay": float(np.mean(hit)) if hit.size else float("inf"),
            "missed": float(np.mean(~np.isfinite(d))),
            "alarms_before_per_1000": float(1000.0 * np.sum(detected & before) / np.sum(before))}


def condition_rows(tasks: Tasks, at, q: float, weights: Path, keep=()) -> tuple[dict, dict]:
    """Rows (label → metrics) of one no-change condition, and the raw runs of the labels in ``keep``."""
    rows, kept = {}, {}
    n = len(tasks.states)
    for label, (model, options) in methods(q).items():
        rows[label], out = method_row(model, options, tasks, at, weights)
        if label in keep:
            kept[label] = out
    for label, options in inverse_ls_variants().items():
        if options is None:
            rows[label] = {"tasks": 0, "not_available": True}
        else:
            rows[label] = {"tasks": n, **param_metrics(inverse_ls(tasks.states, tasks.forces, at, **options), None,
                                                        tasks.truth, at)}
    return rows, kept


def method_row(model: str, options: dict, tasks: Tasks, at, weights: Path) -> tuple[dict, dict]:
    """The metrics of one method on one no-change condition, and its raw run."""
    out = run(model, options, tasks.states, tasks.forces, weights)
    m = {"tasks": len(tasks.states), **one_step(out, tasks.states)}
    m.update(param_metrics(point(out), out["params_std"], tasks.truth, at, *intervals(out)))
    if options.get("max_hypotheses", 1) > 1:
        m["false_alarms_per_1000"] = alarms_per_1000(out["change_detected"])
        # Start-up: onsets in the first START transitions, while the noise scale is still being learned.
        m["startup_alarm_share"] = float(np.sum(out["change_detected"][:, :START]) /
                                         max(int(np.sum(out["change_detected"])), 1))
        m["adjacent_onsets"] = int(np.sum(out["change_detected"][:, 1:] & out["change_detected"][:, :-1]))
    return m, out


def switch_row(model: str, options: dict, switch: tuple, weights: Path) -> dict:
    """Detection and the errors after the change of one method on the
    switch runs ``switch`` (what :func:`switch_tasks` returns)."""
    pairs, t_change, tasks = switch
    out = run(model, options, tasks.states, tasks.forces, weights)
    return {"tasks": len(tasks.states), **detection_metrics(out["change_detected"], t_change),
            **after_change(point(out), t_change, pairs[:, 1])}


def inverse_ls_variants() -> dict:
    """Label → ``InverseLeastSquares`` options (None: not in this wheel)."""
    return {"inverse-ls": {}, "inverse-ls (friction)": {"friction": True} if inverse_ls_friction_available() else None}


# --------------------------------------------------------------------------- stages


def choose_q(seed: int, n: int, T: int, at, weights: Path) -> tuple[float, dict]:
    """q of the ``+ q`` rows, chosen on the plain posterior (K = 1, noise
    scaled), whose intervals collapse without it — with K = 16 the mixture's
    intervals are wide already and q barely moves them. On tuning tasks of
    both families (their own seed, no friction, σ = 1e-3 and 1e-2): among
    the q > 0 of ``Q_GRID`` whose median m_p and l errors after T transitions
    stay within 1.25× those without process noise, the smallest whose
    parameter coverage after 100 and T transitions is within 0.01 of the
    best distance to the middle of the target band [0.80, 0.95] (mean
    |cover − 0.875| over m_p, l, both n, families and σ): calibrated first,
    then as sharp as possible."""
    table: dict = {}
    for family in FAMILIES:
        base = base_draws(seed + 1, family, n, T)
        cache: dict = {}
        for sigma in (SIGMAS[0], SIGMAS[-1]):
            tasks = condition_tasks(Condition(family, sigma), base, cache)
            for q in Q_GRID:
                out = run("adaptive", {"noise": "scaled", "process_noise": q}, tasks.states, tasks.forces, weights)
                m = {**one_step(out, tasks.states),
                     **param_metrics(point(out), out["params_std"], tasks.truth, at, *intervals(out))}
                table.setdefault(f"{q:g}", {})[f"{family}, σ = {sigma:g}"] = m
    ends = (at[1], at[-1])

    def score(q):
        return float(np.mean([abs(m[f"{p}_cover@{k}"] - 0.875) for m in table[f"{q:g}"].values()
                              for p in ("mp", "l") for k in ends]))

    def error(q):
        return float(np.mean([m[f"{p}@{at[-1]}"] for m in table[f"{q:g}"].values() for p in ("mp", "l")]))

    allowed = [q for q in Q_GRID if q > 0 and error(q) <= 1.25 * error(0.0)] or [q for q in Q_GRID if q > 0]
    best = min(q for q in allowed if score(q) <= min(map(score, allowed)) + 0.01)
    summary = {f"{q:g}": {"score": score(q), "error": error(q)} for q in Q_GRID}
    return best, {"tasks": n, "rows": table, "summary": summary}


def switch_stage(seed: int, n: int, T: int, q: float, weights: Path, sigma: float = SIGMAS[0]) -> tuple[dict, dict]:
    """The switch runs: detection and errors after the change per tracking
    method (K = 16), with inverse-ls over all data."""
    pairs, t_change, tasks = switch_tasks(seed, n, T, sigma)
    rows = {}
    for label, (model, options) in tracking_methods(q, K).items():
        rows[label] = switch_row(model, options, (pairs, t_change, tasks), weights)
    for label, options in inverse_ls_variants().items():
        if options is None:
            rows[label] = {"tasks": 0, "not_available": True}
            continue
        at = sorted(set(int(t) + AFTER for t in t_change))
        rows[label] = {"tasks": n, **after_change(inverse_ls(tasks.states, tasks.forces, at, **options), t_change,
                                                  pairs[:, 1])}
    info = {"tasks": n, "transitions": T, "sigma": sigma, "family": "sines+steps",
            "unchanged_mp": float(np.median(np.abs(pairs[:, 0, 0] / pairs[:, 1, 0] - 1))),
            "unchanged_l": float(np.median(np.abs(pairs[:, 0, 1] / pairs[:, 1, 1] - 1))),
            "t_change": [int(t_change.min()), int(t_change.max())]}
    return rows, {"info": info, "tasks": (pairs, t_change, tasks)}


def after_change(params: np.ndarray, t_change: np.ndarray, after: np.ndarray) -> dict:
    """Median errors of the new pole ``AFTER`` transitions after each change."""
    est = params[np.arange(len(params)), t_change + AFTER - 1]
    rel = np.abs(est / after - 1)
    return {f"mp@+{AFTER}": float(np.nanmedian(rel[:, 0])), f"l@+{AFTER}": float(np.nanmedian(rel[:, 1]))}


def drift_stage(seed: int, n: int, T: int, q: float, weights: Path) -> dict:
    """The drift runs: errors at the end and alarms, K = 16 and K = 1."""
    tasks = drift_tasks(seed, n, T)
    end = tasks.truth[:, -1]
    ramp_from = T - T // 2
    rows = {}
    for hyp in (K, 1):
        for label, (model, options) in tracking_methods(q, hyp).items():
            out = run(model, options, tasks.states, tasks.forces, weights)
            m = {"tasks": n, **{k.replace(f"@{T}", "@end"): v for k, v in
                                param_metrics(point(out), out["params_std"], end, (T,), *intervals(out)).items()}}
            mid = (ramp_from + T) // 2 - 1
            m["mp@mid-ramp"] = float(np.median(np.abs(point(out)[:, mid, 0] / tasks.truth[:, mid, 0] - 1)))
            if hyp > 1:
                m["alarms_per_1000"] = alarms_per_1000(out["change_detected"])
                m["alarms_per_1000_before_ramp"] = alarms_per_1000(out["change_detected"][:, :ramp_from])
                m["alarms_per_1000_ramp"] = alarms_per_1000(out["change_detected"][:, ramp_from:])
            rows[label] = m
    return rows


def sweep_grid() -> list:
    """Every (hazard, window, threshold) of ``SWEEP``."""
    return [(h, w, thr) for h in SWEEP["hazard"] for w in SWEEP["window"] for thr in SWEEP["threshold"]]


def sweep_stage(still: dict, switched: dict, weights: Path, settings=None) -> list:
    """``SWEEP_MODEL`` with noise scaled (K = 16) over ``settings`` (default: the whole
    hazard/threshold/window grid): false alarms on each set of no-change runs
    ``still`` (name → Tasks), delay and misses on each set of switch runs
    ``switched`` (name → (pairs, t_change, tasks)). A setting's
    ``false_alarms_per_1000``, ``median_delay`` and ``missed`` are the worst
    over the sets (``fa_by``, ``missed_by``: per set); the parameter metrics
    are those of the first no-change set."""
    out = []
    for h, w, thr in (sweep_grid() if settings is None else settings):
        options = {"max_hypotheses": K, "noise": "scaled", "hazard": h, "window": w, "threshold": thr}
        fa_by, widths = {}, None
        for name, tasks in still.items():
            quiet = run(SWEEP_MODEL, options, tasks.states, tasks.forces, weights)
            fa_by[name] = alarms_per_1000(quiet["change_detected"])
            if widths is None:
                T = tasks.forces.shape[1]
                widths = param_metrics(point(quiet), quiet["params_std"], tasks.truth, (T,), *intervals(quiet))
                widths = {k.replace(f"@{T}", "@end"): widths[k] for k in (f"mp_hw@{T}", f"mp_cover@{T}")}
        det_by = {}
        for name, (_, t_change, sw) in switched.items():
            det = run(SWEEP_MODEL, options, sw.states, sw.forces, weights)["change_detected"]
            det_by[name] = detection_metrics(det, t_change)
        worst = {k: max(d[k] for d in det_by.values())
                 for k in ("median_delay", "mean_delay", "missed", "alarms_before_per_1000")}
        out.append({"hazard": h, "window": w, "threshold": thr, "tasks": len(next(iter(still.values())).states),
                    "switch_tasks": len(next(iter(switched.values()))[2].states),
                    "false_alarms_per_1000": max(fa_by.values()), "fa_by": fa_by,
                    "missed_by": {k: d["missed"] for k, d in det_by.items()}, **worst, **widths})
    return out


def best_setting(grid: list) -> dict:
    """The sweep's best: among settings with ≤ 5% missed and ≤ 1 false alarm
    per 1000, the shortest median delay, then the fewest missed, then the
    fewest false alarms; if none qualifies, the fewest false alarms among
    those with ≤ 5% missed (then shortest delay); else the fewest missed."""
    ok = [g for g in grid if g["missed"] <= TARGETS["missed"] and g["false_alarms_per_1000"] <= TARGETS["fa"]]
    if ok:
        return min(ok, key=lambda g: (g["median_delay"], g["missed"], g["false_alarms_per_1000"]))
    few = [g for g in grid if g["missed"] <= TARGETS["missed"]]
    if few:
        return min(few, key=lambda g: (g["false_alarms_per_1000"], g["median_delay"]))
    return min(grid, key=lambda g: (g["missed"], g["false_alarms_per_1000"]))


# --------------------------------------------------------------------------- targets

TARGETS = {"fa": 1.0, "cov": (0.85, 0.95), "pcov": (0.80, 0.95), "hw": 0.05, "err": 0.03, "err_friction": 0.05,
           "delay": 5.0, "missed": 0.05, "after": 0.05}


def verdicts(m: dict, cond: Condition | None, at) -> dict:
    """metric key → met (bool) for every metric of row ``m`` that has a target."""
    v = {}
    if "false_alarms_per_1000" in m:
        v["false_alarms_per_1000"] = m["false_alarms_per_1000"] <= TARGETS["fa"]
    if "cov90" in m:
        lo, hi = TARGETS["cov"]
        v["cov90"] = lo <= m["cov90"] <= hi
        v["cov90_z"] = lo <= m["cov90_z"] <= hi
    lo, hi = TARGETS["pcov"]
    for n in at:
        for p in ("mp", "l"):
            if f"{p}_cover@{n}" in m:
                v[f"{p}_cover@{n}"] = lo <= m[f"{p}_cover@{n}"] <= hi
    n = at[1] if len(at) > 1 else None
    if cond is not None and cond.sigma <= 3e-3:
        for p in ("mp", "l"):
            if f"{p}_hw@{n}" in m:
                v[f"{p}_hw@{n}"] = m[f"{p}_hw@{n}"] <= TARGETS["hw"]
    limit = TARGETS["err_friction" if cond is not None and cond.friction else "err"]
    for p in ("mp", "l"):
        if f"{p}@{n}" in m:
            v[f"{p}@{n}"] = m[f"{p}@{n}"] <= limit
        if f"{p}@+{AFTER}" in m:
            v[f"{p}@+{AFTER}"] = m[f"{p}@+{AFTER}"] <= TARGETS["after"]
    if "median_delay" in m:
        v["median_delay"] = m["median_delay"] <= TARGETS["delay"]
        v["missed"] = m["missed"] <= TARGETS["missed"]
    return v


# --------------------------------------------------------------------------- report


def mark(text: str, key: str, v: dict) -> str:
    return text if key not in v else f"{text} {'✓' if v[key] else '✗'}"


def frac(x) -> str:
    return num(x, "{:.2f}")


def condition_table(rows: dict, cond: Condition, at) -> str:
    n1 = at[1]
    head = ["method", "tasks", "FA/1000", "cov90 (χ²)", "cov90 (intervals)", "cov90 (±1.645 sd)", "NLL", "m_p cov90 @" + "/".join(map(str, at)),
            "l cov90 @" + "/".join(map(str, at)), f"m_p ±@{n1}", f"l ±@{n1}", "m_p err @" + "/".join(map(str, at)),
            "l err @" + "/".join(map(str, at)), "noise scale"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for label, m in rows.items():
        if m.get("not_available"):
            lines.append(f"| {label} | 0 | not available in this wheel (`InverseLeastSquares(friction=True)`) |"
                         + " |" * (len(head) - 3))
            continue
        v = verdicts(m, cond, at)

        def seq(key, fmt, m=m, v=v):
            return "/".join(mark(fmt(m.get(f"{key}@{n}")), f"{key}@{n}", v) for n in at)

        cells = [label, str(m["tasks"]),
                 mark(num(m.get("false_alarms_per_1000"), "{:.2f}"), "false_alarms_per_1000", v),
                 mark(frac(m.get("cov90")), "cov90", v), mark(frac(m.get("cov90_z")), "cov90_z", v),
                 frac(m.get("cov90_mm")),
                 num(m.get("nll"), "{:.2f}"), seq("mp_cover", frac), seq("l_cover", frac),
                 mark(pct(m.get(f"mp_hw@{n1}")), f"mp_hw@{n1}", v), mark(pct(m.get(f"l_hw@{n1}")), f"l_hw@{n1}", v),
                 seq("mp", pct), seq("l", pct), num(m.get("noise_scale"), "{:.1f}")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def headline_table(res: dict, at) -> str:
    """One row per condition × method: FA/1000, one-step coverage of the
    estimator's intervals, parameter coverage, errors @100."""
    n1 = at[1]
    ns = "/".join(map(str, at))
    lines = [f"| condition | method | tasks | FA/1000 | cov90 (intervals) | m_p cov90 @{ns} | l cov90 @{ns} | m_p err @{n1} | "
             f"l err @{n1} |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for cond, label, m, v in measured_rows(res, at):
        cov = "/".join(frac(m.get(f"mp_cover@{n}")) for n in at)
        lcov = "/".join(frac(m.get(f"l_cover@{n}")) for n in at)
        pv = [v.get(f"{p}_cover@{n}") for p in ("mp", "l") for n in at if f"{p}_cover@{n}" in v]
        ok = "" if not pv else (" ✓" if all(pv) else f" ✗{sum(not x for x in pv)}")
        lines.append(f"| {cond.name} | {label} | {m['tasks']} | "
                     f"{mark(num(m.get('false_alarms_per_1000'), '{:.2f}'), 'false_alarms_per_1000', v)} | "
                     f"{mark(frac(m.get('cov90_z')), 'cov90_z', v)} | {cov} | {lcov}{ok} | "
                     f"{mark(pct(m.get(f'mp@{n1}')), f'mp@{n1}', v)} | {mark(pct(m.get(f'l@{n1}')), f'l@{n1}', v)} |")
    return "\n".join(lines) + "\n"


def measured_rows(res: dict, at):
    """(condition, label, metrics, verdicts) of every measured row of the no-change conditions."""
    for c in res["conditions"]:
        cond = Condition(**c["condition"])
        for label, m in c["rows"].items():
            if not m.get("not_available"):
                yield cond, label, m, verdicts(m, cond, at)


TARGET_TEXT = {
    "false_alarms_per_1000": "false alarms ≤ 1 / 1000", "cov90": "one-step cov90 (χ²) in [0.85, 0.95]",
    "cov90_z": "one-step cov90 (intervals) in [0.85, 0.95]", "pcov": "parameter cov90 in [0.80, 0.95] (all n, m_p and l)",
    "hw": "half-widths ≤ 5% @100 (σ ≤ 3e-3)", "err": "errors @100 ≤ 3% (5% with friction)",
}


def target_summary(res: dict, at) -> tuple[str, dict]:
    """Method → target → (conditions met, conditions measured) over all no-change conditions."""
    counts: dict = {}
    for _, label, _, v in measured_rows(res, at):
        groups = {"false_alarms_per_1000": [v.get("false_alarms_per_1000")], "cov90": [v.get("cov90")],
                  "cov90_z": [v.get("cov90_z")], "pcov": [x for k, x in v.items() if "_cover@" in k],
                  "hw": [x for k, x in v.items() if "_hw@" in k],
                  "err": [x for k, x in v.items() if k in (f"mp@{at[1]}", f"l@{at[1]}")]}
        for key, xs in groups.items():
            xs = [x for x in xs if x is not None]
            if xs:
                met, tot = counts.setdefault(label, {}).get(key, (0, 0))
                counts[label][key] = (met + all(xs), tot + 1)
    lines = ["| method | " + " | ".join(TARGET_TEXT.values()) + " |", "|---|" + "---:|" * len(TARGET_TEXT)]
    for label, by in counts.items():
        cells = (f"{by[k][0]}/{by[k][1]}" if k in by else "–" for k in TARGET_TEXT)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n", counts


def tracking_table(rows: dict, switch_like: bool, T: int) -> str:
    if switch_like:
        head = ["method", "tasks", "median delay [steps]", "missed", "alarms before the change / 1000",
                f"m_p err +{AFTER}", f"l err +{AFTER}"]
        lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
        for label, m in rows.items():
            if m.get("not_available"):
                lines.append(f"| {label} | 0 | not available in this wheel |" + " |" * (len(head) - 3))
                continue
            v = verdicts(m, None, (20, 100, T))
            cells = [label, str(m["tasks"]), mark(num(m.get("median_delay"), "{:.0f}"), "median_delay", v),
                     mark(pct(m.get("missed")), "missed", v), num(m.get("alarms_before_per_1000"), "{:.2f}"),
                     *(mark(pct(m[f"{p}@+{AFTER}"]), f"{p}@+{AFTER}", v) for p in ("mp", "l"))]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"
    head = ["method", "tasks", "m_p err at the end", "l err at the end", "m_p err mid-ramp", "m_p cov90 at the end",
            "alarms / 1000 (all)", "before the ramp", "during the ramp"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for label, m in rows.items():
        lines.append(f"| {label} | {m['tasks']} | {pct(m['mp@end'])} | {pct(m['l@end'])} | {pct(m['mp@mid-ramp'])} | "
                     f"{frac(m.get('mp_cover@end'))} | {num(m.get('alarms_per_1000'), '{:.2f}')} | "
                     f"{num(m.get('alarms_per_1000_before_ramp'), '{:.2f}')} | "
                     f"{num(m.get('alarms_per_1000_ramp'), '{:.2f}')} |")
    return "\n".join(lines) + "\n"


def _per_set(g: dict, key: str, fmt) -> str:
    """A setting's per-set values, in the order of the sets: ``a / b``."""
    return " / ".join(fmt(v) for v in g[key].values())


def check_table(check: dict, n: int, n_switch: int) -> str:
    """The tuned setting and the defaults on the evaluation runs."""
    still, switched = " / ".join(check["best"]["fa_by"]), " / ".join(check["best"]["missed_by"])
    rows = [f"| setting | hazard | window | threshold | false alarms / 1000 ({still}; {n} runs each) | median delay "
            f"(worst) | missed ({switched}; {n_switch} switches each) |", "|---|---|---|---|---|---|---|"]
    for label, g in (("tuned (chosen on the tuning runs)", check["best"]), ("shipped defaults", check["defaults"])):
        rows.append(f"| {label} | {g['hazard']:g} | {g['window']} | {g['threshold']:g} | "
                    f"{_per_set(g, 'fa_by', lambda x: f'{x:.2f}')} | {num(g['median_delay'], '{:.0f}')} | "
                    f"{_per_set(g, 'missed_by', pct)} |")
    return "\n".join(rows)


def sweep_table(grid: list, best: dict) -> str:
    still, switched = " / ".join(grid[0]["fa_by"]), " / ".join(grid[0]["missed_by"])
    lines = [f"| hazard | window | threshold | tasks (no-change / switch, per set) | FA/1000 (worst) | FA/1000 ({still}) "
             f"| median delay (worst) | missed (worst) | missed ({switched}) "
             "| alarms before the change / 1000 | m_p ± at the end | m_p cov90 at the end |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for g in grid:
        v = verdicts(g, None, ())
        tag = " **(best)**" if g is best else (" (default)" if all(g[k] == DEFAULTS[k] for k in DEFAULTS) else "")
        lines.append(f"| {g['hazard']:g} | {g['window']} | {g['threshold']:g}{tag} | {g['tasks']} / {g['switch_tasks']} | "
                     f"{mark(num(g['false_alarms_per_1000'], '{:.2f}'), 'false_alarms_per_1000', v)} | "
                     f"{_per_set(g, 'fa_by', lambda x: f'{x:.2f}')} | "
                     f"{mark(num(g['median_delay'], '{:.0f}'), 'median_delay', v)} | "
                     f"{mark(pct(g['missed']), 'missed', v)} | {_per_set(g, 'missed_by', pct)} | "
                     f"{num(g['alarms_before_per_1000'], '{:.2f}')} | "
                     f"{pct(g['mp_hw@end'])} | {frac(g['mp_cover@end'])} |")
    return "\n".join(lines) + "\n"


def speed_section(runs: dict, states: np.ndarray) -> tuple[str, dict]:
    """Alarms and the mean squared standardized one-step error by |ω| band
    (``switch.false_alarms_by_speed``) for the kept runs of one condition."""
    by = {label: switch.false_alarms_by_speed(
        {"detected": o["change_detected"], "pred_mean": o["pred_mean"],
         "pred_var": np.diagonal(o["pred_cov"], axis1=2, axis2=3)}, states) for label, o in runs.items()}
    bands = list(next(iter(by.values())))
    share = next(iter(by.values()))
    lines = ["| \\|ω\\| [rad/s] | " + " | ".join(bands) + " |", "|---|" + "---:|" * len(bands),
             "| share of transitions | " + " | ".join(f"{100 * share[b][0]:.1f}%" for b in bands) + " |"]
    for label, b in by.items():
        lines.append(f"| {label}: alarms / 1000 | " + " | ".join(num(b[x][1], "{:.2f}") for x in bands) + " |")
        lines.append(f"| {label}: mean e²/C_ii (1 = calibrated) | "
                     + " | ".join(num(b[x][2], "{:.2f}") for x in bands) + " |")
    return "\n".join(lines) + "\n", by


def state_ranges(bases: dict, weights: Path = DEFAULT_WEIGHTS) -> tuple[str, dict]:
    """|v| and |ω| percentiles (50, 99, 100) of each family's noise-free rollouts
    against 64 training tasks of the default model (``data.sample_tasks`` with
    the configuration its file records): the table and the numbers."""
    from .export import config_from_metadata, read_metadata

    cfg = config_from_metadata(read_metadata(Path(weights) / "adaptive.safetensors"))
    train = sample_tasks(cfg, np.random.default_rng(0), 64)
    stats = {}
    for name, s in {TRAINING: train.states, **bases}.items():
        v, w = np.abs(s[..., 1]), np.abs(s[..., 3])
        stats[name] = {"v": np.percentile(v, [50, 99, 100]).tolist(), "w": np.percentile(w, [50, 99, 100]).tolist(),
                       "fast_share": float(np.mean(w > 4))}
    lines = ["| excitation | \\|v\\| median / 99% / max [m/s] | \\|ω\\| median / 99% / max [rad/s] "
             "| share of \\|ω\\| > 4 rad/s |", "|---|---:|---:|---:|"]
    for name, st in stats.items():
        lines.append(f"| {name} | " + " / ".join(f"{x:.1f}" for x in st["v"]) + " | "
                     + " / ".join(f"{x:.1f}" for x in st["w"]) + f" | {100 * st['fast_share']:.0f}% |")
    return "\n".join(lines) + "\n", stats


# --------------------------------------------------------------------------- figures


def figure_sweep(path: Path, grid: list, best: dict) -> Path:
    """False alarms against the delay of the detected changes (left) and against the share missed (right)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.4), sharex=True)
    colours = dict(zip(SWEEP["hazard"], ("tab:blue", "tab:orange", "tab:red")))
    markers = dict(zip(SWEEP["window"], ("o", "s", "^")))
    sizes = dict(zip(SWEEP["threshold"], (18, 45, 90)))
    for ax, key, label, limit in ((axes[0], "mean_delay", "mean delay of the detected changes [steps]",
                                   TARGETS["delay"]),
                                  (axes[1], "missed", f"missed (no onset within {MISS_WITHIN} steps)",
                                   TARGETS["missed"])):
        for g in grid:
            ax.scatter(g["false_alarms_per_1000"], g[key], s=sizes[g["threshold"]], marker=markers[g["window"]],
                       color=colours[g["hazard"]], alpha=0.8, lw=0)
        ax.scatter([best["false_alarms_per_1000"]], [best[key]], s=200, facecolors="none", edgecolors="black", lw=1.0)
        ax.axvspan(0, TARGETS["fa"], color="tab:green", alpha=0.08, lw=0)
        ax.axhline(limit, color="tab:green", lw=0.8, ls=":")
        ax.set_xscale("symlog", linthresh=0.1)
        ax.set_xlabel("false alarms / 1000 transitions (no-change runs)")
        ax.set_ylabel(label)
    handles = [axes[0].scatter([], [], color=c, label=f"hazard {h:g}") for h, c in colours.items()]
    handles += [axes[0].scatter([], [], color="0.4", marker=mk, label=f"window {w}") for w, mk in markers.items()]
    handles += [axes[0].scatter([], [], color="0.4", s=sz, label=f"threshold {t:g}") for t, sz in sizes.items()]
    handles.append(axes[0].scatter([], [], s=200, facecolors="none", edgecolors="black", label="best"))
    axes[1].legend(handles=handles, fontsize=7, ncol=2, loc="upper right")
    fig.suptitle("adaptive scaled, K = 16, sines+steps at σ = 1e-3: the detector grid (green: targets; the median "
                 f"delay is {num(float(np.median([g['median_delay'] for g in grid])), '{:.0f}')} for most settings)",
                 fontsize=9)
    return plots._save(fig, path)


def figure_coverage(path: Path, res: dict, at) -> Path:
    import matplotlib.pyplot as plt

    conds = res["conditions"]
    labels = [m for m in conds[0]["rows"] if "cov90" in conds[0]["rows"][m] and "K=1" not in m]
    x = np.arange(len(conds))
    fig, axes = plt.subplots(3, 1, figsize=(9.0, 8.5), sharex=True)
    keys = (("cov90_z", "one-step cov90 (intervals)", TARGETS["cov"]),
            (f"mp_cover@{at[-1]}", f"m_p cov90 @{at[-1]}", TARGETS["pcov"]),
            (f"l_cover@{at[-1]}", f"l cov90 @{at[-1]}", TARGETS["pcov"]))
    cmap = plt.get_cmap("tab10")
    for ax, (key, title, (lo, hi)) in zip(axes, keys):
        ax.axhspan(lo, hi, color="tab:green", alpha=0.12, lw=0)
        for j, label in enumerate(labels):
            ys = [c["rows"][label].get(key, np.nan) for c in conds]
            ax.plot(x + 0.06 * (j - len(labels) / 2), ys, ls="--" if "known" in label else "-", marker="o", ms=3,
                    color=cmap(j), lw=0.9, label=label)
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel(title)
    axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[-1].set_xticks(x)
    axes[-1].set_xticklabels([Condition(**c["condition"]).name for c in conds], rotation=60, ha="right", fontsize=7)
    fig.suptitle(f"Coverage per condition (K = 16; {conds[0]['rows'][labels[0]]['tasks']} tasks each); green: target",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=plots.DPI, bbox_inches="tight")  # the legend sits outside the axes
    plt.close(fig)
    return path


def figure_collapse(path: Path, curves: dict) -> Path:
    """Parameter-interval coverage against transitions seen, K = 1 (known vs scaled, ± q)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(curves), 2, figsize=(9.0, 3.0 * len(curves)), sharex=True, squeeze=False)
    cmap = plt.get_cmap("tab10")
    for r, (cond, by) in enumerate(curves.items()):
        for p, name in enumerate(("m_p", "l")):
            ax = axes[r, p]
            ax.axhspan(*TARGETS["pcov"], color="tab:green", alpha=0.12, lw=0)
            for j, (label, curve) in enumerate(by.items()):
                ax.plot(np.arange(1, len(curve) + 1), curve[:, p], color=cmap(j), lw=1.0, label=label)
            ax.set_xscale("log")
            ax.set_ylim(-0.02, 1.02)
            ax.set_title(f"{cond}: {name}", fontsize=9)
            ax.set_ylabel("share of tasks inside 90% interval")
        axes[-1, 0].set_xlabel("transitions seen")
        axes[-1, 1].set_xlabel("transitions seen")
    axes[0, 0].legend(fontsize=7)
    return plots._save(fig, path)


def coverage_curve(out: dict, truth: np.ndarray) -> np.ndarray:
    """(T, 2): share of tasks whose 90% interval holds the truth after each transition."""
    t = truth[:, None]
    return np.mean((out["params_lo"] <= t) & (t <= out["params_hi"]), axis=0)


# --------------------------------------------------------------------------- the command


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="directory for calibration.md, .json and figures/")
    ap.add_argument("--tasks", type=int, default=None, help="tasks per condition (default 40; --quick: 6)")
    ap.add_argument("--steps", type=int, default=None, help="transitions per run (default 1000; --quick: 300)")
    ap.add_argument("--seed", type=int, default=16_016)
    ap.add_argument("--quick", action="store_true", help="few tasks, short runs (a smoke test)")
    ap.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS, help="directory of <model>.safetensors")
    args = ap.parse_args(argv)
    n = args.tasks if args.tasks is not None else (QUICK["tasks"] if args.quick else 40)
    T = args.steps if args.steps is not None else (QUICK["steps"] if args.quick else 1000)
    if n < 2 or T < 200:
        ap.error("need --tasks >= 2 and --steps >= 200")
    at = (20, 100, T)
    command = " ".join([PROG, *(sys.argv[1:] if argv is None else argv)])
    t0 = time.perf_counter()
    out_dir: Path = args.out
    figdir = out_dir / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    conds = conditions()
    stages: dict = {}
    bar = tqdm(total=len(conds) + 8, desc="calibration", unit="stage", file=sys.stderr, dynamic_ncols=True)

    def stage(name):
        return timed_stage(bar, stages, name, PROG)

    res: dict = {"command": command, "machine": machine(), "physalpaca": physalpaca.__version__, "commit": git_commit(),
                 "seed": args.seed, "tasks": n, "steps": T, "at": list(at), "start": START, "targets": TARGETS,
                 "inverse_ls_friction_available": inverse_ls_friction_available(),
                 "floors": {m: estimator(m, args.weights).physical_floor for m in FLOOR_MODELS}}
    with stage("q sweep"):
        q, res["q_sweep"] = choose_q(args.seed, max(4, n // 2), T, at, args.weights)
        res["q"] = q
    bases = {f: base_draws(args.seed, f, n, T) for f in FAMILIES}
    caches: dict = {f: {} for f in FAMILIES}
    res["conditions"] = []
    curves: dict = {}
    speed_runs = None
    k1 = [m for m in methods(q) if "K=1" in m]
    for cond in conds:
        with stage(cond.name):
            tasks = condition_tasks(cond, bases[cond.family], caches[cond.family])
            keep = set(k1)
            if cond == Condition("sines+steps", SIGMAS[0]):
                keep |= set(SPEED_ROWS)
                still = tasks
            rows, kept = condition_rows(tasks, at, q, args.weights, keep)
            res["conditions"].append({"condition": cond._asdict(), "name": cond.name, "rows": rows})
            if cond in (Condition("sines+steps", SIGMAS[0]), Condition("sines+steps", SIGMAS[-1])):
                curves[cond.name] = {k: coverage_curve(kept[k], tasks.truth) for k in k1}
            if cond == Condition("sines+steps", SIGMAS[0]):
                speed_runs = ({k: kept[k] for k in SPEED_ROWS}, tasks.states)
            if cond == Condition("sines+steps", SIGMAS[0], friction=True):
                still_friction = tasks
    with stage("power check"):
        power_n = max(n, min(POWER_TASKS, 5 * n))
        res["power"] = {"tasks": power_n, "seed": args.seed + 101,
                        "rows": power_stage(args.seed, power_n, T, at, q, args.weights)}
    with stage("switch"):
        res["switch"], sw = switch_stage(args.seed, n, T, q, args.weights)
        res["switch_info"] = sw["info"]
    with stage("switch, σ = 1e-2"):
        res["switch_noisy"], sw_noisy = switch_stage(args.seed + 1, n, T, q, args.weights, SIGMAS[-1])
        res["switch_noisy_info"] = sw_noisy["info"]
    with stage("drift"):
        res["drift"] = drift_stage(args.seed, n, T, q, args.weights)
    with stage("detector sweep"):
        # Tuned on runs of their own seed; the choice and the defaults are
        # then measured on the evaluation runs above.
        tune_n = max(4, n // 2)
        tune_base, tune_cache = base_draws(args.seed + 3, "sines+steps", tune_n, T), {}
        tune_still = {name: condition_tasks(Condition("sines+steps", SIGMAS[0], friction=fr), tune_base, tune_cache)
                      for name, fr in SWEEP_STILL.items()}
        tune_switch = {name: switch_tasks(args.seed + 3, tune_n, T, sigma) for name, sigma in SWEEP_SWITCH.items()}
        res["sweep"] = sweep_stage(tune_still, tune_switch, args.weights)
        res["sweep_tasks"] = tune_n
        best = best_setting(res["sweep"])
        res["sweep_best"] = best
        chosen = [(best["hazard"], best["window"], best["threshold"])]
        defaults = [(DEFAULTS["hazard"], DEFAULTS["window"], DEFAULTS["threshold"])]
        check_still = dict(zip(SWEEP_STILL, (still, still_friction)))
        check_switch = dict(zip(SWEEP_SWITCH, (sw["tasks"], sw_noisy["tasks"])))
        res["sweep_check"] = {"best": sweep_stage(check_still, check_switch, args.weights, chosen)[0],
                              "defaults": sweep_stage(check_still, check_switch, args.weights, defaults)[0]}
    with stage("figures"):
        figs = {
            "sweep": figure_sweep(figdir / "calibration_sweep.png", res["sweep"], best),
            "coverage": figure_coverage(figdir / "calibration_coverage.png", res, at),
            "collapse": figure_collapse(figdir / "calibration_collapse.png", curves),
        }
        res["figures"] = {k: p.relative_to(out_dir).as_posix() for k, p in figs.items()}
    with stage("write"):
        speed_md, res["by_speed"] = speed_section(*speed_runs)
        ranges_md, res["state_ranges"] = state_ranges({f: caches[f][(f, False, False)] for f in FAMILIES}, args.weights)
        res["stages"] = dict(stages)
        res["wall_s"] = time.perf_counter() - t0
        text = write_markdown(res, at, speed_md, ranges_md)
        (out_dir / "calibration.md").write_text(text)
        (out_dir / "calibration.json").write_text(json.dumps(res, indent=2, default=float, allow_nan=True))
    bar.close()
    print(f"{PROG}: wrote {out_dir / 'calibration.md'}, {out_dir / 'calibration.json'} and {len(figs)} figures in "
          f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


def power_section(res: dict, at) -> list:
    """The power check's table: each force-space row's six parameter-coverage cells per condition on
    ``res["power"]["tasks"]`` tasks, and the conditions where all six are in the band."""
    if "power" not in res:
        return []
    pw, lo, hi = res["power"], *TARGETS["pcov"]
    n = pw["tasks"]
    names = [c["name"] for c in res["conditions"]]
    md = [f"## Parameter coverage with the power to judge it ({n} tasks per condition, the force-space rows)", "",
          f"With {res['tasks']} tasks a cell's coverage has a binomial sd of {np.sqrt(0.09 / res['tasks']):.3f} at "
          f"0.90, and a method whose six cells of a condition each cover exactly 0.90 meets the whole-condition "
          f"target with a probability of about {chance_whole(res['tasks']):.2f} (the cells taken as independent). "
          f"The force-space rows are cheap, so this stage runs them on {n} other tasks per condition (seed "
          f"{pw['seed']}; sd {np.sqrt(0.09 / n):.3f}, chance {chance_whole(n):.2f}), the same 14 conditions and "
          f"{res['steps']} transitions.", ""]
    for label, rows in pw["rows"].items():
        cells = [(name, [rows[name][f"{p}_cover@{k}"] for p in ("mp", "l") for k in at]) for name in names]
        whole = sum(all(lo <= x <= hi for x in c) for _, c in cells)
        inside = sum(lo <= x <= hi for _, c in cells for x in c)
        md += [f"`{label}`: whole condition in band in **{whole}/{len(cells)}**, cells in band {inside}/"
               f"{6 * len(cells)}, every cell {min(min(c) for _, c in cells):.2f}–{max(max(c) for _, c in cells):.2f}.",
               "", "| condition | " + " | ".join(f"{p} @{k}" for p in ("m_p", "l") for k in at) + " |",
               "|---|" + "---:|" * 6]
        md += [f"| {name} | " + " | ".join(f"{x:.3f}" + ("" if lo <= x <= hi else " ✗") for x in c) + " |"
               for name, c in cells]
        md.append("")
    return md


def write_markdown(res: dict, at, speed_md: str, ranges_md: str) -> str:
    T, n, q = res["steps"], res["tasks"], res["q"]
    summary_md, counts = target_summary(res, at)
    best = res["sweep_best"]
    md = [
        "# Calibration on conditions training never used (issue #16)",
        "",
        f"Generated by one run of `{res['command']}` on {res['machine']} (physalpaca {res['physalpaca']}, commit "
        f"{res['commit']}, seed {res['seed']}): {res['wall_s']:.0f} s wall. Every number and figure on this page is "
        "that run's output; nothing was trained. Definitions: the docstring of "
        "`train/physalpaca_train/calibration.py`.",
        "",
        "## Reading",
        "",
        reading(res, at, counts),
        "",
        "## Targets met, per method (no-change conditions met / measured)",
        "",
        f"A condition counts as met when every cell of the target holds in it (parameter coverage: m_p and l at "
        f"{', '.join(map(str, at))} transitions). ✓/✗ in the tables below mark each cell.",
        "",
        summary_md,
        *power_section(res, at),
        "## Headline: every no-change condition × method",
        "",
        f"{n} tasks of {T} transitions per row (the `tasks` column); K = 16 run-length hypotheses unless the name "
        f"says K = 1; hazard {DEFAULTS['hazard']:g}, window {DEFAULTS['window']}, threshold {DEFAULTS['threshold']:g} (the defaults). cov90 (intervals): the share of "
        f"one-step components (transitions {START}..{T - 1}) inside the estimator's own 90% interval (`pred_lo`, "
        "`pred_hi`: the predictive's quantiles, the run-length mixture's itself); parameter coverage and errors after n transitions. The ✗ count after the l coverage is "
        "how many of the six parameter-coverage cells miss [0.80, 0.95].",
        "",
        headline_table(res, at),
        "## The process-noise level",
        "",
        "`process_noise = q` adds q·diag(P₀) to P per step. Picked by `choose_q` on tuning tasks of their own seed "
        f"({res['q_sweep']['tasks']} per family, both families, σ = 1e-3 and 1e-2, no friction) with the plain "
        "posterior (K = 1, noise scaled), whose intervals collapse without it: among the q whose errors after the "
        f"run stay within 1.25× those without, the smallest whose parameter coverage after 100 and {T} transitions "
        "is within 0.01 of the best mean distance to 0.875 (the middle of [0.80, 0.95]). "
        f"**q = {q:g}**, used in every `+ q` row (K = 1 and K = 16).",
        "",
        "| q | tasks per family and σ | mean \\|cover − 0.875\\| | mean m_p, l error at the end |",
        "|---:|---:|---:|---:|",
    ]
    md += [f"| {k} | {res['q_sweep']['tasks']} | {v['score']:.3f} | {pct(v['error'])} |"
           for k, v in res["q_sweep"]["summary"].items()]
    md += ["", "## Per condition, every metric", "",
           f"±@{at[1]}: median interval half-width 1.645·std / truth after {at[1]} transitions (target ≤ 5% at "
           "σ ≤ 3e-3). noise scale: median estimated scale E[s] (Σ = s·Σ_ε) over the run, `noise=\"scaled\"` only. "
           "cov90 (χ²): steps with eᵀC⁻¹e below the χ² 0.9 quantile, C the reported (moment-matched) `pred_cov`; "
           "cov90 (intervals): components inside the estimator's own 90% interval (`pred_lo`, `pred_hi`); "
           "cov90 (±1.645 sd): inside the moment-matched `pred_mean ± 1.645·sqrt(C_ii)` (for comparison). "
           "`inverse-ls` reports errors only.", ""]
    for c in res["conditions"]:
        cond = Condition(**c["condition"])
        md += [f"### {cond.name}", "", condition_table(c["rows"], cond, at)]
    si = res["switch_info"]
    md += ["## Switch runs", "",
           f"{si['tasks']} runs of {T} transitions (sines+steps, σ = 1e-3), m_p and l each move by ≥ 30% at a "
           f"transition in {si['t_change'][0]}..{si['t_change'][1]}; an estimate left at the old pole would be "
           f"{pct(si['unchanged_mp'])} (m_p) / {pct(si['unchanged_l'])} (l) off. Missed: no alarm onset within "
           f"{MISS_WITHIN} transitions of the change (these count as never in the median delay).", "",
           tracking_table(res["switch"], True, T),
           "### At σ = 1e-2", "",
           f"{res['switch_noisy_info']['tasks']} runs of their own seed, drawn the same way, at ten times the noise.", "",
           tracking_table(res["switch_noisy"], True, T),
           "## Drift", "",
           f"m_p ramps by +50% over the last {T // 2} transitions (10-step chunks), l fixed; {n} runs. Errors against "
           "the last true value; alarms during a drift are not changes the detector was built for, but each one "
           "restarts the belief.", "", tracking_table(res["drift"], False, T),
           f"## Detector sweep ({SWEEP_MODEL} scaled, K = 16)", "",
           f"Tuning runs of their own seed, each set {res['sweep_tasks']} runs: false alarms on no-change runs of "
           f"sines+steps at σ = 1e-3 without and with unmodelled friction; delay and misses on switch runs at "
           f"σ = 1e-3 and σ = 1e-2. A setting counts by its worst set. Best by `best_setting`: **hazard "
           f"{best['hazard']:g}, window {best['window']}, threshold {best['threshold']:g}** "
           f"({best['false_alarms_per_1000']:.2f} false alarms / 1000, median delay "
           f"{num(best['median_delay'], '{:.0f}')}, missed {pct(best['missed'])} on the tuning runs).", "",
           "Then, on the evaluation runs (the no-change runs of the table above and the switch runs), the choice "
           "against the shipped defaults:", "", check_table(res["sweep_check"], n, si["tasks"]), "",
           f"![sweep]({res['figures']['sweep']})", "", sweep_table(res["sweep"], best),
           "## Where it goes wrong: by angular speed (sines+steps, σ = 1e-3)", "",
           f"The {n} no-change runs of that condition: alarm onsets and the mean squared standardized one-step error "
           "e²/C_ii (averaged over the 4 components; 1 where calibrated) by |ω| at the start of the transition.", "",
           speed_md,
           "## How far the held-out excitations take the state", "",
           f"The {n} noise-free, frictionless point-mass rollouts of each family, against 64 training tasks.", "",
           ranges_md,
           "## Figures", "",
           f"![coverage]({res['figures']['coverage']})", "",
           f"Parameter coverage against transitions seen, K = 1 (the collapse of the intervals): "
           f"![collapse]({res['figures']['collapse']})", "",
           "## Stage timings", "", "| stage | seconds |", "|---|---:|"]
    md += [f"| {k} | {v:.1f} |" for k, v in res["stages"].items()]
    return "\n".join(md) + "\n"


def reading(res: dict, at, counts: dict) -> str:
    """The page's reading: which targets each method meets and why the others
    are missed, every number taken from ``res``."""
    T, n1, q = res["steps"], at[1], res["q"]
    conds = [(Condition(**c["condition"]), c["rows"]) for c in res["conditions"]]
    N = len(conds)

    def vals(label, key, where=lambda c: True):
        return [r[label][key] for c, r in conds if where(c) and key in r.get(label, {})]

    def span(xs, fmt=frac):
        lo, hi = (fmt(min(xs)), fmt(max(xs))) if xs else ("–", "–")
        return lo if lo == hi else f"{lo}–{hi}"

    def f0(x):
        return f"{x:.0f}"

    def f1(x):
        return f"{x:.1f}"

    def f2(x):
        return f"{x:.2f}"

    def signed(x):
        return f"{100 * x:+.1f}%"

    def signed0(x):
        return f"{100 * x:+.0f}%"

    def met(label, key):
        m, t = counts.get(label, {}).get(key, (0, 0))
        return f"{m}/{t}"

    plain = lambda c: not c.friction and not c.rod  # noqa: E731
    low = lambda c: plain(c) and c.sigma == SIGMAS[0]  # noqa: E731
    noisy = lambda c: plain(c) and c.sigma == SIGMAS[-1]  # noqa: E731
    fr = lambda c: c.friction  # noqa: E731
    fr_low = lambda c: c.friction and c.sigma == SIGMAS[0]  # noqa: E731
    fr_sharp = lambda c: c.friction and c.sigma <= 3e-3  # noqa: E731
    rod = lambda c: c.rod  # noqa: E731
    sc, kn, q16, wp = "adaptive scaled", "adaptive known", f"adaptive scaled + q={q:g}", "adaptive plug-in"
    k1k, k1s, k1q = "adaptive K=1 known", "adaptive K=1 scaled", f"adaptive K=1 scaled + q={q:g}"
    fa_met = [c.name for c, r in conds if r[sc]["false_alarms_per_1000"] <= TARGETS["fa"]]
    by, ranges = res["by_speed"], res["state_ranges"]
    spins = ", ".join(f"{st['w'][1]:.1f} ({f})" for f, st in ranges.items() if f != TRAINING)
    faster = all(st["w"][1] > ranges[TRAINING]["w"][1] for f, st in ranges.items() if f != TRAINING)
    ns, nsk = NO_SHAPE, NO_SHAPE_KNOWN
    bands = list(by[sc])
    fast = [b for (lo, _), b in zip(switch.SPEED_BANDS, bands) if lo >= 6.0]
    fast_share = sum(by[sc][b][0] for b in fast)

    def share_fast(label):
        alarms = {k: sum(by[label][b][0] * by[label][b][1] for b in bs) for k, bs in (("fast", fast), ("all", bands))}
        return f"{100 * alarms['fast'] / alarms['all']:.0f}%" if alarms["all"] > 0 else "none (no alarms)"

    def alarms_fast(label):
        return f"{sum(by[label][b][0] * by[label][b][1] for b in fast) / max(fast_share, 1e-12):.2f}"
    grid = res["sweep"]
    default = next(g for g in grid if all(g[k] == DEFAULTS[k] for k in DEFAULTS))
    best = res["sweep_best"]
    def cells(label, ns=tuple(at)):
        """(in the band, below, above, all) over every condition's m_p and l coverage after n ∈ ``ns``."""
        xs = [r[label][f"{p}_cover@{n}"] for c, r in conds for p in ("mp", "l") for n in ns]
        lo, hi = TARGETS["pcov"]
        return sum(lo <= x <= hi for x in xs), sum(x < lo for x in xs), sum(x > hi for x in xs), len(xs)

    floors = "; ".join(f"`{m}` {fl[0]:.1%} / {fl[1]:.1%}" for m, fl in res["floors"].items() if fl is not None) or "none"
    sw, dr = res["switch"], res["drift"]
    tracking = {k: m for k, m in sw.items() if not k.startswith("inverse-ls")}
    noisy_sw = {k: m for k, m in res["switch_noisy"].items() if not k.startswith("inverse-ls")}
    switch_met = noisy_sw[f"adaptive K={K} scaled, plain"]["missed"] <= TARGETS["missed"]
    pcov_best = max(int(counts.get(k, {}).get("pcov", (0, 0))[0]) for k in counts)
    se = float(np.sqrt(0.9 * 0.1 / res["tasks"]))
    k16_cover = vals(sc, f"mp_cover@{T}", plain)
    q_moves = max(abs(a - b) for a, b in zip(vals(q16, f"mp_cover@{T}"), vals(sc, f"mp_cover@{T}")))
    factor_means = {k: [float(np.mean([g["false_alarms_per_1000"] for g in grid if g[k] == v])) for v in SWEEP[k]]
                    for k in SWEEP}
    ils_rod = vals("inverse-ls", f"mp_bias@{n1}", rod)
    F, Fns, Fq0, Fp = FORCE_ROW, "force-physics scaled, no smoothing", "force-physics scaled, q=0", "force-physics plug-in"
    Fb, Fm, Fi, Fw = FORCE_BINOMIAL, FORCE_MIDPOINT, FORCE_INTEGRAL, FORCE_WHITEN

    def err_in(label, pred):
        """'met of measured' conditions selected by ``pred`` where m_p and l after n1 are within the target."""
        sel = [(c, r[label]) for c, r in conds if pred(c) and label in r]
        ok = sum(all(m[f"{p}@{n1}"] <= TARGETS["err_friction" if c.friction else "err"] for p in ("mp", "l"))
                 for c, m in sel)
        return f"{ok} of {len(sel)}"

    def in_band(label, p):
        cells = [r[label][f"{p}_cover@{k}"] for c, r in conds for k in at if label in r]
        return f"{sum(0.80 <= x <= 0.95 for x in cells)}/{len(cells)}"

    fsw, fsw_noisy = sw[f"force-physics K={K} scaled"], noisy_sw[f"force-physics K={K} scaled"]
    fdr = dr[f"force-physics K={K} scaled"]
    every = lambda c: True  # noqa: E731
    f_pcov = [r[F][f"{p}_cover@{k}"] for c, r in conds for p in ("mp", "l") for k in at]
    out = [
        f"What {res['tasks']} tasks per condition show ({N} no-change conditions of {T} transitions, one seed). "
        "Counts are conditions where the target is met / measured; the tables below have each cell.",
        "",
        f"- **The force-space physics block (`{F}`: `physalpaca.ForceSpaceEstimator`, no network, no training; "
        "design §2, \"Force space\"), against the targets.** False alarms ≤ 1 / 1000 in "
        f"{met(F, 'false_alarms_per_1000')} conditions ({span(vals(F, 'false_alarms_per_1000'), f2)}), one-step "
        f"coverage of its own 90% intervals of the 2 rows in [0.85, 0.95] in {met(F, 'cov90_z')} "
        f"({span(vals(F, 'cov90_z'))}; the moment-matched ± 1.645 sd {span(vals(F, 'cov90_mm'))}, χ² of "
        f"the moment-matched covariance {span(vals(F, 'cov90'))}: with K = 16 the young hypotheses, which have seen few "
        "rows, predict far off with a small weight, which widens the mixture's covariance but hardly its quantiles), "
        f"parameter coverage in [0.80, 0.95] at all of {', '.join(map(str, at))} "
        f"in {met(F, 'pcov')} (every cell: {span(f_pcov)}), half-widths ≤ 5% in {met(F, 'hw')}, errors after {n1} in "
        f"{met(F, 'err')} ({span(vals(F, f'mp@{n1}'), pct)} m_p, {span(vals(F, f'l@{n1}'), pct)} l; with friction "
        f"{span(vals(F, f'mp@{n1}', fr), pct)}, with the rod {span(vals(F, f'mp@{n1}', rod), pct)}, where `{sc}` is "
        f"{span(vals(sc, f'mp@{n1}', every), pct)} over all conditions). Its rows are the exact inverse dynamics "
        "averaged over the step, with friction and damping among the unknowns, and `m_p = (m_p·l)/l` does not see "
        "the rod's mass on the cart. Against `inverse-ls (friction)` (the classical baseline with the same unknowns): "
        f"{span(vals('inverse-ls (friction)', f'mp@{n1}', every), pct)} m_p after {n1}, at σ = 1e-2 "
        f"{span(vals('inverse-ls (friction)', f'mp@{n1}', lambda c: c.sigma == SIGMAS[-1]), pct)} against "
        f"`{F}`'s {span(vals(F, f'mp@{n1}', lambda c: c.sigma == SIGMAS[-1]), pct)}. Its rows are whitened: the "
        "recursive generalized least squares of the sensor noise propagated through both rows at each transition's "
        "state (design §2, \"The whitened rows\"), which makes the rows' noise white and of the size the state gives it, "
        "so that the intervals have the width the data leave; and compensated: each update removes the expected "
        "errors-in-variables score of its rows from every hypothesis' mean, to first order in the noise (design §2, "
        "\"The compensated rows\"), which lets a 30× smaller process noise (1e-10 against 3e-9) cover what is left. "
        f"Parameter coverage in [0.80, 0.95] in {in_band(F, 'mp')} m_p and {in_band(F, 'l')} l cells (every cell "
        f"{span(f_pcov)}), against {in_band(Fw, 'mp')} and {in_band(Fw, 'l')} with the whitened rows alone "
        f"(`{Fw}`, the default before; every cell "
        f"{span([r[Fw][f'{p}_cover@{k}'] for c, r in conds for p in ('mp', 'l') for k in at])}, l after {T} "
        f"{span(vals(Fw, f'l_cover@{T}'))} against {span(vals(F, f'l_cover@{T}'))}) and {in_band(Fi, 'mp')} and "
        f"{in_band(Fi, 'l')} with the integral filter (`{Fi}`, the default before that: the cart row summed over 8 "
        f"transitions, the pole row through the (1, 2, 1)/4 filter; errors after {n1} "
        f"{span(vals(Fi, f'mp@{n1}', every), pct)} m_p). With {res['tasks']} tasks a cell's coverage has a binomial sd "
        f"of {se:.3f} at 0.90, so a method whose every cell covers 0.90 meets the whole-condition target (six cells "
        f"in [0.80, 0.95], taken as independent) with a probability of about {chance_whole(res['tasks']):.2f}. "
        f"Either removes most of the errors-in-variables bias of the raw rows (`{Fns}`: "
        f"{span(vals(Fns, f'mp@{n1}', lambda c: c.sigma == SIGMAS[-1]), pct)}, signed "
        f"{span(vals(Fns, f'mp_bias@{n1}', lambda c: c.sigma == SIGMAS[-1]), signed)}; with the (1, 2, 1)/4 filter "
        f"on both rows, `{Fb}`: {span(vals(Fb, f'mp@{n1}', lambda c: c.sigma == SIGMAS[-1]), pct)}; m_p coverage "
        f"in [0.80, 0.95] in {in_band(Fb, 'mp')} cells against {in_band(F, 'mp')}). The pole row by quadrature inside the "
        f"step (design §2): with the midpoint form instead (`{Fm}`) l is covered in "
        f"{span(vals(Fm, f'l_cover@{T}'))} of runs after {T} (with the quadrature {span(vals(F, f'l_cover@{T}'))}; "
        f"l coverage in band in {in_band(Fm, 'l')} cells against {in_band(F, 'l')}). "
        f"Without its process noise (`{Fq0}`) l is covered in {span(vals(Fq0, f'l_cover@{T}'))} after {T}. "
        "Switch runs: median delay "
        f"{num(fsw['median_delay'], '{:.0f}')}, missed {pct(fsw['missed'])} at σ = 1e-3 and "
        f"{num(fsw_noisy['median_delay'], '{:.0f}')} / {pct(fsw_noisy['missed'])} at σ = 1e-2, "
        f"{pct(fsw[f'mp@+{AFTER}'])} / {pct(fsw[f'l@+{AFTER}'])} (m_p / l) off {AFTER} transitions after the change "
        f"({pct(fsw_noisy[f'mp@+{AFTER}'])} / {pct(fsw_noisy[f'l@+{AFTER}'])} at σ = 1e-2). At σ = 1e-2 "
        f"{span(vals(F, 'startup_alarm_share', lambda c: c.sigma == SIGMAS[-1]), pct)} of its alarm onsets fall in "
        f"the first {START} transitions, while the noise scale climbs from Σ_ε's (σ = 1e-3) to the data's "
        f"(`{Fns}` raises {span(vals(Fns, 'false_alarms_per_1000', lambda c: c.sigma == SIGMAS[-1]), f2)} "
        f"there against {span(vals(F, 'false_alarms_per_1000', lambda c: c.sigma == SIGMAS[-1]), f2)}). Drift: {pct(fdr['mp@end'])} off "
        f"in m_p at the end, {fdr['alarms_per_1000_ramp']:.1f} alarms / 1000 during the ramp. The noise scale plugged "
        f"into the θ update instead of scaling the prior (`{Fp}`, design §6) keeps the prior at σ = 1e-2: m_p after "
        f"{at[0]} transitions {span(vals(Fp, f'mp@{at[0]}', lambda c: c.sigma == SIGMAS[-1]), pct)} against "
        f"{span(vals(F, f'mp@{at[0]}', lambda c: c.sigma == SIGMAS[-1]), pct)}, after {n1} "
        f"{span(vals(Fp, f'mp@{n1}', lambda c: c.sigma == SIGMAS[-1]), pct)} against "
        f"{span(vals(F, f'mp@{n1}', lambda c: c.sigma == SIGMAS[-1]), pct)}, one-step coverage "
        f"{span(vals(Fp, 'cov90', lambda c: c.sigma == SIGMAS[-1]))} against {span(vals(F, 'cov90', lambda c: c.sigma == SIGMAS[-1]))}, "
        f"false alarms {span(vals(Fp, 'false_alarms_per_1000', lambda c: c.sigma == SIGMAS[-1]), f2)} against "
        f"{span(vals(F, 'false_alarms_per_1000', lambda c: c.sigma == SIGMAS[-1]), f2)}; the conjugate form stays the default. Effects that "
        "are not here (actuator lag, Coulomb friction, for which the block now has a column) are measured in "
        "docs/force_space.md.",
        f"- **One-step 90% coverage in [0.85, 0.95]: met with the unknown noise scale, missed without it.** "
        f"`{sc}` meets it in {met(sc, 'cov90_z')} conditions with its own intervals ({span(vals(sc, 'cov90_z'))}; "
        f"χ² of the moment-matched covariance {met(sc, 'cov90')}, {span(vals(sc, 'cov90'))}), `{k1s}` in "
        f"{met(k1s, 'cov90_z')}, `nominal-ls scaled` in {met('nominal-ls scaled', 'cov90_z')}. The trained Gaussian does not: "
        f"`{kn}` {met(kn, 'cov90_z')} ({span(vals(kn, 'cov90_z'))}; {span(vals(kn, 'cov90_z', noisy))} at σ = 1e-2, "
        f"where the scaled model estimates the noise scale at {span(vals(sc, 'noise_scale', noisy), lambda x: f'{x:.0f}×')} "
        "the trained Σ_ε). The model was trained over σ ∈ [1e-3, 1e-2] with the scale; run with a fixed Σ_ε "
        f"(`noise=\"known\"`) it cannot follow the noise of the task at hand. Without a noise scale the σ = 1e-2 runs fall apart altogether: `{kn}` raises "
        f"{span(vals(kn, 'false_alarms_per_1000', noisy), f0)} alarms / 1000 and its errors after "
        f"{n1} transitions are {span(vals(kn, f'mp@{n1}', noisy), pct)} (m_p), the belief restarting again and again "
        f"(`{k1k}`, which cannot restart, is {span(vals(k1k, f'mp@{n1}', noisy), pct)} off); "
        f"`{sc}` has {span(vals(sc, 'false_alarms_per_1000', noisy), f2)} and "
        f"{span(vals(sc, f'mp@{n1}', noisy), pct)}.",
        f"- **False alarms ≤ 1 / 1000: met in {met(sc, 'false_alarms_per_1000')} conditions with the fitted noise "
        f"shape (the default; design §6, \"Noise shape\"), in {met(ns, 'false_alarms_per_1000')} without it.** `{sc}` "
        f"meets it in {'; '.join(fa_met) or 'none'}; `{kn}` in {met(kn, 'false_alarms_per_1000')} "
        f"({span(vals(kn, 'false_alarms_per_1000'), f1)}). At σ = 1e-3 on the point mass without friction `{sc}` raises "
        f"{span(vals(sc, 'false_alarms_per_1000', low), f2)} (without the shape "
        f"{span(vals(ns, 'false_alarms_per_1000', low), f2)}), with unmodelled friction "
        f"{span(vals(sc, 'false_alarms_per_1000', fr_low), f1)} (without {span(vals(ns, 'false_alarms_per_1000', fr_low), f1)}), "
        f"with the rod {span(vals(sc, 'false_alarms_per_1000', rod), f1)} (without "
        f"{span(vals(ns, 'false_alarms_per_1000', rod), f1)}). Without the shape the sensor noise is small against the "
        "model's own one-step error, which depends on the state: on sines+steps at σ = 1e-3, "
        f"`{nsk}`'s mean squared standardized error is {by[nsk][bands[0]][2]:.2f} below 2 rad/s and "
        f"{by[nsk][bands[-1]][2]:.2f} above 8 rad/s, and {share_fast(ns)} of `{ns}`'s alarms fall at |ω| ≥ 6 rad/s, "
        f"{100 * fast_share:.0f}% of the transitions; its noise scale (discount 0.95, a memory of about 20 steps) follows "
        "the error with a lag, and a fast spin's first steps look like a change. With the shape, fitted on the training "
        f"excitation only, `{kn}`'s error is {span([by[kn][b][2] for b in bands], f2)} in every band and `{sc}` raises "
        f"{alarms_fast(sc)} alarms / 1000 fast transitions (without: {alarms_fast(ns)}). Under the held-out excitations "
        f"the pole spins {'faster than in training' if faster else 'not faster than in training in every family'} "
        f"(99th percentile of |ω| {spins}, against {f1(ranges[TRAINING]['w'][1])} rad/s). What the shape cannot absorb "
        "are model errors that do not follow |ω|: friction beyond what the features learned and the unknown "
        "cart mass of the rod.",
        f"- **Detector settings** (sweep, `{SWEEP_MODEL} scaled`, on tuning runs of their own seed, {res['sweep_tasks']} per "
        "set: no-change runs of sines+steps at σ = 1e-3 without and with friction, switch runs at σ = 1e-3 and 1e-2; "
        f"a setting counts by its worst set). There the default (hazard {DEFAULTS['hazard']:g}, window {DEFAULTS['window']}, threshold "
        f"{DEFAULTS['threshold']:g}) gives {default['false_alarms_per_1000']:.2f} false alarms / 1000; the best by the "
        f"stated rule, hazard {best['hazard']:g}, window {best['window']}, threshold {best['threshold']:g}, gives "
        f"{best['false_alarms_per_1000']:.2f} with median delay {num(best['median_delay'], '{:.0f}')} and "
        f"{pct(best['missed'])} missed; on the evaluation runs it gives "
        f"{res['sweep_check']['best']['false_alarms_per_1000']:.2f} (defaults "
        f"{res['sweep_check']['defaults']['false_alarms_per_1000']:.2f}), median delay "
        f"{num(res['sweep_check']['best']['median_delay'], '{:.0f}')} and "
        f"{pct(res['sweep_check']['best']['missed'])} missed (defaults {pct(res['sweep_check']['defaults']['missed'])}; "
        "the worst of σ = 1e-3 and 1e-2). "
        + ("The tuned setting is not the default: it misses more changes on the evaluation runs than on the tuning "
           f"runs, where {res['sweep_tasks']} switches per set resolve a miss rate only to "
           f"±{100 / res['sweep_tasks']:.0f}% a switch. "
           if res["sweep_check"]["best"]["missed"] > res["sweep_check"]["defaults"]["missed"] else "")
        + "Mean false alarms / 1000 on the tuning runs over the "
        "other two factors: "
        + "; ".join(f"{k} {' / '.join(f'{v:g}' for v in SWEEP[k])}: {' / '.join(f'{x:.2f}' for x in xs)}"
                    for k, xs in factor_means.items())
        + " (a wider window sums more young hypotheses into change_prob = P(r ≤ w)).",
        f"- **Switch runs ({'met' if switch_met else 'missed'} at σ = 1e-2 by the shipped `{sc}`: "
        f"{pct(noisy_sw[f'adaptive K={K} scaled, plain']['missed'])} missed; with the scale plugged in, "
        f"`adaptive K={K} plug-in, plain`: {pct(noisy_sw[f'adaptive K={K} plug-in, plain']['missed'])}, "
        f"{pct(noisy_sw[f'adaptive K={K} plug-in, plain'][f'mp@+{AFTER}'])} / "
        f"{pct(noisy_sw[f'adaptive K={K} plug-in, plain'][f'l@+{AFTER}'])} (m_p / l) off {AFTER} after, "
        f"against {pct(noisy_sw[f'adaptive K={K} scaled, plain'][f'mp@+{AFTER}'])} / "
        f"{pct(noisy_sw[f'adaptive K={K} scaled, plain'][f'l@+{AFTER}'])}).** At σ = 1e-3 every tracking method "
        f"(plain, λ = {FORGETTING:g}, q = {q:g}; known and scaled, K = 16) detects with median delay "
        f"{span([m['median_delay'] for m in tracking.values()], f0)} "
        f"(the first transition with the new pole is delay 0), misses {span([m['missed'] for m in tracking.values()], pct)} "
        f"and is {span([m[f'mp@+{AFTER}'] for m in tracking.values()], pct)} (m_p) / "
        f"{span([m[f'l@+{AFTER}'] for m in tracking.values()], pct)} (l) off {AFTER} transitions after the change; "
        f"at σ = 1e-2 the scaled ones have median delay "
        f"{span([m['median_delay'] for k, m in noisy_sw.items() if 'scaled' in k], f0)}, miss "
        f"{span([m['missed'] for k, m in noisy_sw.items() if 'scaled' in k], pct)} and are "
        f"{span([m[f'mp@+{AFTER}'] for k, m in noisy_sw.items() if 'scaled' in k], pct)} (m_p) off {AFTER} after "
        f"(the known ones, which restart on the noise itself, miss "
        f"{span([m['missed'] for k, m in noisy_sw.items() if 'known' in k], pct)}); sines+steps without friction. "
        "A missed change is an alarm that did not fire: the belief still moves to the new pole. **Drift:** with K = 16 every method ends "
        f"{span([m['mp@end'] for k, m in dr.items() if f'K={K} ' in k], pct)} off in m_p; K = 1 without help "
        f"{pct(dr['adaptive K=1 scaled, plain']['mp@end'])} (it cannot follow), with λ = {FORGETTING:g} "
        f"{pct(dr[f'adaptive K=1 scaled, λ = {FORGETTING:g}']['mp@end'])}, with q = {q:g} "
        f"{pct(dr[f'adaptive K=1 scaled, q = {q:g}']['mp@end'])}. During the ramp the K = 16 detectors alarm "
        f"{span([m['alarms_per_1000_ramp'] for k, m in dr.items() if f'K={K} known' in k], f1)} "
        f"(known) and {span([m['alarms_per_1000_ramp'] for k, m in dr.items() if f'K={K} scaled' in k], f1)} "
        "(scaled) times per 1000 steps.",
        f"- **Parameter 90% coverage in [0.80, 0.95] at {', '.join(map(str, at))}: met in {met(sc, 'pcov')} "
        f"conditions by `{sc}`, at most {pcov_best} by any method.** Each adaptive model's read-out adds its physical "
        "floor (design §4, \"Physical read-out\"): the model's systematic error of m_p and l, fitted by "
        "`physalpaca-train physical-floor` on 1000-step runs of the model's own training tasks (training "
        f"excitation, σ of training; relative standard deviations {floors}). Without it the intervals are too narrow "
        f"late: on the point-mass conditions without friction `{NO_FLOOR}` covers m_p in "
        f"{span(vals(NO_FLOOR, f'mp_cover@{T}', plain))} of the runs at {T}, `{sc}` in {span(k16_cover)}; with K = 1, "
        f"`{NO_FLOOR_K1}` {span(vals(NO_FLOOR_K1, f'mp_cover@{T}', plain))} against `{k1k}`'s "
        f"{span(vals(k1k, f'mp_cover@{T}', plain))}, while the error stays {span(vals(k1k, f'mp@{T}', plain), pct)}: "
        "the model's bias, which no amount of data averages away and of which the belief alone knows nothing. "
        f"Over all {N} conditions the floor trades under-coverage for over-coverage: of the {cells(sc)[3]} cells "
        f"(conditions × m_p, l × n), `{sc}` has {cells(sc)[0]} in the band, {cells(sc)[1]} below and {cells(sc)[2]} "
        f"above, `{NO_FLOOR}` {cells(NO_FLOOR)[0]}, {cells(NO_FLOOR)[1]} and {cells(NO_FLOOR)[2]}; at {T} alone "
        f"{cells(sc, (T,))[0]}, {cells(sc, (T,))[1]} and {cells(sc, (T,))[2]} of {cells(sc, (T,))[3]} against "
        f"{cells(NO_FLOOR, (T,))[0]}, {cells(NO_FLOOR, (T,))[1]} and {cells(NO_FLOOR, (T,))[2]}. "
        f"Early the floor changes little (m_p at 20: `{sc}` {span(vals(sc, 'mp_cover@20', plain))}, `{NO_FLOOR}` "
        f"{span(vals(NO_FLOOR, 'mp_cover@20', plain))}). What it does not fix: at σ ≥ 3e-3 the intervals are too "
        f"wide early (`{sc}` m_p at {n1}: {span(vals(sc, f'mp_cover@{n1}', lambda c: plain(c) and c.sigma >= 3e-3))}; "
        "under the conjugate form the prior of θ scales with the noise scale, estimated at "
        f"{span(vals(sc, 'noise_scale', noisy), f0)}× Σ_ε's at σ = 1e-2), and with unmodelled friction or the rod the "
        f"bias is larger than the floor of the training tasks (`{sc}` m_p at {T}: "
        f"{span(vals(sc, f'mp_cover@{T}', fr))} with friction, {span(vals(sc, f'mp_cover@{T}', rod))} for the rod; "
        f"`adaptive-friction scaled`, trained with friction in every task, "
        f"{span(vals('adaptive-friction scaled', f'mp_cover@{T}', fr))} with friction). Process noise q = {q:g}, the other remedy, lifts `{k1q}` to "
        f"{span(vals(k1q, f'mp_cover@{T}', plain))} at {T}, but early it over-covers "
        f"({span(vals(k1q, 'mp_cover@20', plain))} at 20), and it widens the belief itself (predictions and alarms "
        f"included), where the floor widens only the read-out. With K = 16, q moves `{sc}`'s m_p coverage at {T} by "
        f"at most {q_moves:.2f}.",
        f"- **Half-widths ≤ 5% after {n1} at σ ≤ 3e-3:** K = 1 `{k1k}` {met(k1k, 'hw')}, `{k1s}` {met(k1s, 'hw')}; "
        f"K = 16 {met(sc, 'hw')} (`{sc}` m_p {span(vals(sc, f'mp_hw@{n1}', lambda c: c.sigma <= 3e-3), pct)}); "
        "the floor included.",
        f"- **The scale plugged into the θ update (`{wp}`, design §6) against the conjugate form (`{sc}`, the "
        f"file's recorded form):** false alarms met in {met(wp, 'false_alarms_per_1000')} against "
        f"{met(sc, 'false_alarms_per_1000')}, one-step coverage in {met(wp, 'cov90')} against {met(sc, 'cov90')}, "
        f"half-widths in {met(wp, 'hw')} against {met(sc, 'hw')}, errors after {n1} in {met(wp, 'err')} against "
        f"{met(sc, 'err')}; on the frictionless point mass {span(vals(wp, f'mp@{n1}', plain), pct)} off in m_p "
        f"(`{sc}`: {span(vals(sc, f'mp@{n1}', plain), pct)}).",
        f"- **Errors after {n1} ≤ 3% (5% with friction), `{sc}`: met in {err_in(sc, plain)} point-mass conditions "
        f"without friction** ({span(vals(sc, f'mp@{n1}', plain), pct)} m_p, {span(vals(sc, f'l@{n1}', plain), pct)} l), "
        f"**in {err_in(sc, fr)} with unmodelled friction** ({span(vals(sc, f'mp@{n1}', fr), pct)} m_p, signed median "
        f"{span(vals(sc, f'mp_bias@{n1}', fr), signed)}; up to {pct(max(vals(sc, 'invalid@20', fr), default=0.0))} "
        "of the read-outs after 20 transitions are non-physical) — `adaptive-friction "
        f"scaled`, trained with friction in every task, gets {span(vals('adaptive-friction scaled', f'mp@{n1}', fr), pct)} "
        f"there and meets the target in {met('adaptive-friction scaled', 'err')} conditions — **and in {err_in(sc, rod)} "
        "for the rod** "
        f"(m_p: `{sc}` {span(vals(sc, f'mp@{n1}', rod), pct)}, `adaptive-friction scaled` "
        f"{span(vals('adaptive-friction scaled', f'mp@{n1}', rod), pct)}): the estimators assume m_c = 1 kg, and no "
        "point mass (m_p, l) on that cart reproduces a cart heavier by m/4. `inverse-ls` then reads the whole "
        f"translating mass m as m_p ({span(ils_rod, signed0)} against 3m/4); `{sc}`'s m_p "
        f"errors scatter both ways (signed median {span(vals(sc, f'mp_bias@{n1}', rod), signed)}). "
        f"`nominal-ls` is {span(vals('nominal-ls scaled', f'mp@{n1}'), pct)} off everywhere "
        f"(the Euler nominal block). `inverse-ls` (errors only) is the most accurate on frictionless point-mass "
        f"data at σ ≤ 3e-3 ({span(vals('inverse-ls', f'mp@{n1}', lambda c: plain(c) and c.sigma <= 3e-3), pct)} m_p) "
        f"but not at σ = 1e-2 ({span(vals('inverse-ls', f'mp@{n1}', noisy), pct)}) or with friction "
        f"({span(vals('inverse-ls', f'mp@{n1}', fr), pct)}); "
        + (f"its friction-aware variant gets {span(vals('inverse-ls (friction)', f'mp@{n1}', fr_sharp), pct)} (m_p) "
           f"and {span(vals('inverse-ls (friction)', f'l@{n1}', fr_sharp), pct)} (l) with friction at σ ≤ 3e-3, "
           f"{span(vals('inverse-ls (friction)', f'mp@{n1}', lambda c: c.friction and c.sigma > 3e-3), pct)} (m_p) "
           "at σ = 1e-2."
           if res["inverse_ls_friction_available"] else
           "its friction-aware variant is not in this wheel (`InverseLeastSquares(friction=True)` raises TypeError)."),
        f"- **Resolution.** With {res['tasks']} tasks a coverage of 0.90 has a binomial standard error of ±{se:.2f}, so "
        "cells near a band's edge (0.80, 0.95) are not decided by this run; the false-alarm rates rest on "
        f"{res['tasks'] * T} transitions per row. q and the sweep's best were chosen by the rules stated below, "
        "each on tuning tasks of its own seed.",
    ]
    return "\n".join(out)


if __name__ == "__main__":
    raise SystemExit(main())
