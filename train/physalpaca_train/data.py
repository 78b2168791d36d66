"""Task sampling (docs/design.md#5-meta-training, docs/design.md#defaults-and-ranges).

A task is one parameter draw ``(m_p, l[, b_c, b_p])`` and one rollout of
``horizon`` transitions from a random initial state under a band-limited
random force. Every trajectory comes from ``physalpaca.simulate_batch`` —
the Rust simulator, so there is no second copy of the dynamics to drift.
Everything is a deterministic function of a ``numpy.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import physalpaca

from .config import DEFAULT_INITIAL_SPEED, TrainConfig

#: Sinusoids in one random force (as the Rust core's ``MultiSine``).
FORCE_COMPONENTS = 6


@dataclass
class TaskBatch:
    """N rollouts of T transitions.

    ``params`` (N, 4): ``m_p, l, b_c, b_p`` of each task. ``states`` (N, T+1, 4):
    the *observed* states (noise included). ``forces`` (N, T): the force
    held over each step.
    """

    params: np.ndarray
    states: np.ndarray
    forces: np.ndarray
    #: σ of each task's observation noise (N,), where it is drawn per task.
    noise_std: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return self.states.shape[0]

    def take(self, tasks: slice) -> "TaskBatch":
        """The batch of the tasks ``tasks`` selects."""
        noise = None if self.noise_std is None else self.noise_std[tasks]
        return TaskBatch(params=self.params[tasks], states=self.states[tasks], forces=self.forces[tasks],
                         noise_std=noise)

    @property
    def horizon(self) -> int:
        """T, transitions per task."""
        return self.forces.shape[1]

    @property
    def targets(self) -> np.ndarray:
        """``y_t = s_{t+1} − s_t`` (N, T, 4), from the observed states."""
        return np.diff(self.states, axis=1)

    @property
    def theta_nom(self) -> np.ndarray:
        """The true ``[m_p, m_p·l]`` of each task (N, 2)."""
        return np.stack([self.params[:, 0], self.params[:, 0] * self.params[:, 1]], axis=1)


def random_forces(rng: np.random.Generator, n: int, horizon: int, dt: float, amplitude=10.0,
                  band=(0.1, 2.0)) -> np.ndarray:
    """Band-limited random forces (n, horizon), ``|F| ≤ amplitude`` (a number, or one per task (n,)).

    Each is a sum of 6 sinusoids with frequencies uniform in ``band`` (Hz),
    uniform phases and weights uniform in [0.2, 1] normalized to sum 1, so
    the bound holds at every time; sampled at ``t = k·dt`` and held over
    the step.
    """
    freq = rng.uniform(band[0], band[1], size=(n, FORCE_COMPONENTS))
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(n, FORCE_COMPONENTS))
    weight = rng.uniform(0.2, 1.0, size=(n, FORCE_COMPONENTS))
    weight /= weight.sum(axis=1, keepdims=True)
    t = np.arange(horizon) * dt
    arg = 2.0 * np.pi * freq[:, None, :] * t[None, :, None] + phase[:, None, :]
    amplitude = np.asarray(amplitude, dtype=np.float64)
    if amplitude.ndim:
        amplitude = amplitude[:, None]
    return amplitude * np.einsum("nk,ntk->nt", weight, np.sin(arg))


def random_states(rng: np.random.Generator, n: int, speed=(1.0, 2.0)) -> np.ndarray:
    """Initial states (n, 4): ``x ∈ [−1, 1]``, ``θ ∈ [−π, π)``, and ``v``, ``ω``
    within ``±speed`` (default ``v ∈ [−1, 1]``, ``ω ∈ [−2, 2]``)."""
    v, w = speed
    lo = np.array([-1.0, -v, -np.pi, -w])
    hi = np.array([1.0, v, np.pi, w])
    return rng.uniform(lo, hi, size=(n, 4))


def sample_params(cfg: TrainConfig, rng: np.random.Generator, n: int) -> np.ndarray:
    """Task parameters (n, 4) ``m_p, l, b_c, b_p``, uniform in the training ranges;
    with ``cfg.friction_zero_prob`` > 0 each of ``b_c``, ``b_p`` is then set to
    exactly 0 with that probability, independently."""
    ranges = [cfg.mass_range, cfg.length_range, cfg.cart_friction_range, cfg.pivot_damping_range]
    params = np.stack([rng.uniform(lo, hi, size=n) for lo, hi in ranges], axis=1)
    if cfg.friction_zero_prob > 0:
        params[:, 2:][rng.random((n, 2)) < cfg.friction_zero_prob] = 0.0
    return params


def simulate(cfg: TrainConfig, params: np.ndarray, states0: np.ndarray, forces: np.ndarray,
             noise_seed: int, noise_std: Optional[np.ndarray] = None) -> np.ndarray:
    """Observed trajectories (N, T+1, 4) from the Rust simulator, with noise of
    σ ``cfg.noise_std``, or of σ ``noise_std[n]`` (N,) on task n: then the
    simulator's clean states plus Gaussian noise from a generator seeded
    with ``noise_seed``."""
    # (N, 2) when there is no friction: the plain eq. 2 path of the simulator.
    p = params if cfg.friction else params[:, :2]
    states = physalpaca.simulate_batch(
        np.ascontiguousarray(p), np.ascontiguousarray(states0), np.ascontiguousarray(forces),
        dt=cfg.dt, substeps=cfg.substeps, cart_mass=cfg.m_c, gravity=cfg.g,
        noise_std=cfg.noise_std if noise_std is None else 0.0, seed=int(noise_seed),
    )
    if noise_std is not None:
        noise = np.random.default_rng(int(noise_seed)).standard_normal(states.shape)
        states = states + noise_std[:, None, None] * noise
    return states


def sample_tasks(cfg: TrainConfig, rng: np.random.Generator, n: int, horizon: int | None = None) -> TaskBatch:
    """``n`` fresh tasks with ``horizon`` (default ``cfg.horizon``) transitions each.

    The draws of the wider-task options (``config.py``) are made only when
    an option is set, so that the default config draws today's tasks byte for byte.
    """
    horizon = cfg.horizon if horizon is None else horizon
    params = sample_params(cfg, rng, n)
    states0 = random_states(rng, n, cfg.initial_speed)
    if cfg.initial_speed_share < 1.0:
        # The tasks outside the share: the same uniform draws, scaled into
        # the default half-widths (uniform there too).
        default = rng.random(n) >= cfg.initial_speed_share
        for col, (wide, narrow) in zip((1, 3), zip(cfg.initial_speed, DEFAULT_INITIAL_SPEED)):
            if wide > 0:
                states0[default, col] *= narrow / wide
    amplitude = cfg.force_amplitude
    if cfg.force_amplitude_range is not None:
        amplitude = rng.uniform(*cfg.force_amplitude_range, size=n)
    forces = random_forces(rng, n, horizon, cfg.dt, amplitude, cfg.force_band)
    noise_std = None
    if cfg.noise_std_range is not None:
        lo, hi = np.log(cfg.noise_std_range)
        noise_std = np.exp(rng.uniform(lo, hi, size=n))
    noise_seed = int(rng.integers(0, 2**63 - 1))
    states = simulate(cfg, params, states0, forces, noise_seed, noise_std)
    return TaskBatch(params=params, states=states, forces=forces, noise_std=noise_std)


def network_inputs(states: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """``z = [v, sin θ, cos θ, ω, F]`` (…, 5) at states (…, 4) and forces (…)."""
    return np.stack([states[..., 1], np.sin(states[..., 2]), np.cos(states[..., 2]), states[..., 3], forces],
                    axis=-1)


def input_statistics(cfg: TrainConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation (5,) of ``z`` over ``cfg.input_stats_tasks`` tasks."""
    rng = np.random.default_rng([seed, 0x5CA1E])
    batch = sample_tasks(cfg, rng, cfg.input_stats_tasks)
    z = network_inputs(batch.states[:, :-1], batch.forces).reshape(-1, 5)
    return z.mean(axis=0), z.std(axis=0)
