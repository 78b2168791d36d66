"""Every knob of one training run, in one dataclass (docs/design.md#5-meta-training).

Scenario-dependent defaults (observation noise, friction ranges) and
variant-dependent ones (the weights of the parameter and orthogonality
terms) are left as ``None`` and resolved in ``__post_init__``, so that a
config built from the command line and one rebuilt from a weights file's
metadata are the same object.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Optional, Tuple

from . import variants
from .variants import N_PHI, ORTHOGONAL, SCENARIO_TABLE, SCENARIOS, VARIANTS

ACTIVATIONS = ("tanh", "relu")
#: ``noise_model``: the meta-loss's likelihood, as the estimator's ``noise=``
#: (docs/design.md#unknown-noise-scale): ``known`` Σ_ε, or ``scaled`` s·Σ_ε
#: with s ~ InvGamma(a, b) (Student-t predictive).
NOISE_MODELS = ("known", "scaled")

#: λ_param of the adaptive variants unless given (chosen by the ablation,
#: ``python -m physalpaca_train.ablation``: 0.1 keeps θ_nom as calibrated as 1
#: — m_p ~1%, l ~1.4%, 90% intervals covering ~95% — and predicts better).
DEFAULT_LAMBDA_PARAM = 0.1
#: λ_orth of ``adaptive-orth`` unless given. The term is ≈ 4·P while the
#: features are small, and its gradient vanishes there: at 0.01 it stayed
#: inert (≈ 133 after training, ≈ 141 without the term, metrics as adaptive's);
#: at 1 it dominated and cost prediction and identification (after 4000
#: steps m_p 4.3% vs 2.7% at 0.1). At 0.1 it ends at ≈ 112 for a small cost
#: (m_p 1.3%, l 2.1%, next-step NLL −18.46 vs adaptive's 1.1%, 1.3%, −18.69):
#: the report's finding that orthogonality does not help, with the term active.
DEFAULT_LAMBDA_ORTH = 0.1

#: The wider tasks proposed for retraining (issue #16), as TrainConfig fields
#: (with ``scenario="friction"``; train/README.md has the commands):
#: σ log-uniform in [1e-3, 1e-2]; b_c ∈ [0, 1], b_p ∈ [0, 0.05], each exactly 0
#: with probability 1/4; initial |v| ≤ 3, |ω| ≤ 10 so that 60-step tasks
#: reach the speeds of 1000-step runs (``python -m physalpaca_train.coverage``).
#: The initial-speed half-widths (v, ω) of the default tasks, which the
#: tasks outside ``initial_speed_share`` keep.
DEFAULT_INITIAL_SPEED = (1.0, 2.0)
WIDE_TASKS = dict(noise_std_range=(1e-3, 1e-2), friction_zero_prob=0.25, initial_speed=(3.0, 10.0))


@dataclass
class TrainConfig:
    """One meta-training run. Sizes must match docs/weights.md to export."""

    variant: str = "adaptive"
    scenario: str = "clean"
    iters: int = 12000
    seed: int = 0
    device: str = "cpu"

    # Tasks per batch (per process), transitions per task, largest context size τ.
    batch_tasks: int = 32
    horizon: int = 60
    max_context: int = 50

    # Optimizer: Adam with gradient-norm clipping and a cosine decay of the
    # learning rate down to lr·lr_final_ratio. The prior and noise
    # parameters (log-variances, Cholesky factor, prior mean) get
    # lr·prior_lr_scale: they live on log scales where Adam's ~lr-per-step
    # moves would take thousands of steps to cover a decade.
    lr: float = 1e-3
    lr_final_ratio: float = 0.1
    prior_lr_scale: float = 10.0
    grad_clip: float = 10.0

    # Network (docs/weights.md fixes 5 → 64 → 64 → 4·32).
    hidden: int = 64
    n_phi: int = N_PHI
    activation: str = "tanh"

    # Loss weights; None = the variant's default (see __post_init__).
    lambda_param: Optional[float] = None
    lambda_orth: Optional[float] = None

    # Task distribution (docs/design.md#defaults-and-ranges); friction ranges None = by scenario.
    mass_range: Tuple[float, float] = (0.1, 0.5)
    length_range: Tuple[float, float] = (0.5, 1.5)
    cart_friction_range: Optional[Tuple[float, float]] = None
    pivot_damping_range: Optional[Tuple[float, float]] = None
    noise_std: Optional[float] = None
    # Wider tasks (issue #16); the defaults are today's tasks, byte for byte.
    # σ of each task log-uniform in this range (None: every task noise_std);
    # each of b_c, b_p exactly 0 with this probability, independently per task
    # (else uniform in its range); half-widths of the initial v and ω, and
    # the share of tasks that draw within them (the others within the
    # default half-widths, DEFAULT_INITIAL_SPEED);
    # per-task force bound uniform in this range (None: force_amplitude).
    noise_std_range: Optional[Tuple[float, float]] = None
    friction_zero_prob: float = 0.0
    initial_speed: Tuple[float, float] = DEFAULT_INITIAL_SPEED
    initial_speed_share: float = 1.0
    force_amplitude_range: Optional[Tuple[float, float]] = None

    # The meta-loss's noise model and, for "scaled", the estimator's
    # scale_shape a₀, scale_rate b₀ and scale_discount δ (its defaults).
    noise_model: str = "known"
    scale_shape: float = 2.0
    scale_rate: float = 2.0
    scale_discount: float = 0.95

    # Physics and excitation.
    dt: float = 0.05
    substeps: int = 4
    m_c: float = 1.0
    g: float = 9.81
    l_est: float = 1.0
    force_amplitude: float = 10.0
    force_band: Tuple[float, float] = (0.1, 2.0)

    # Initial values of the learned prior of θ_net and of the noise.
    init_prior_var: float = 0.1
    init_noise_std: float = 0.01

    # Tasks used once to compute the frozen input standardization.
    input_stats_tasks: int = 512
    # Rows of the training curve (.csv): one per ceil(iters / log_rows) steps.
    log_rows: int = 1000

    # Processes training together (torchrun, distributed.py); each draws
    # batch_tasks tasks per step, so a step sees world_size × batch_tasks.
    world_size: int = 1

    # Not part of the model: the command that produced it (for metadata).
    command: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario must be one of {SCENARIOS}, got {self.scenario!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        if self.iters < 0:
            raise ValueError(f"iters must be >= 0, got {self.iters}")
        if self.batch_tasks < 1 or self.world_size < 1:
            raise ValueError(f"need batch_tasks >= 1 and world_size >= 1, got {self.batch_tasks}, {self.world_size}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not 0 <= self.max_context < self.horizon:
            raise ValueError(f"need 0 <= max_context < horizon, got {self.max_context}, {self.horizon}")
        self._check_wider_tasks()
        self._check_noise_model()
        self.mass_range = tuple(float(x) for x in self.mass_range)
        self.length_range = tuple(float(x) for x in self.length_range)
        self.force_band = tuple(float(x) for x in self.force_band)
        scenario = SCENARIO_TABLE[self.scenario]
        if self.cart_friction_range is None:
            self.cart_friction_range = scenario.cart_friction
        if self.pivot_damping_range is None:
            self.pivot_damping_range = scenario.pivot_damping
        self.cart_friction_range = tuple(float(x) for x in self.cart_friction_range)
        self.pivot_damping_range = tuple(float(x) for x in self.pivot_damping_range)
        if self.noise_std is None:
            self.noise_std = scenario.noise_std
        if self.lambda_param is None:
            self.lambda_param = DEFAULT_LAMBDA_PARAM if self.adaptive else 0.0
        if self.lambda_orth is None:
            self.lambda_orth = DEFAULT_LAMBDA_ORTH if self.variant == ORTHOGONAL else 0.0
        if self.lambda_param < 0 or self.lambda_orth < 0:
            raise ValueError("lambda_param and lambda_orth must be >= 0")
        if self.lambda_param > 0 and not self.adaptive:
            raise ValueError(f"lambda_param applies to the adaptive variants only, not {self.variant!r}")
        if self.lambda_orth > 0 and self.variant != ORTHOGONAL:
            raise ValueError(f"lambda_orth is the {ORTHOGONAL} variant's term, not {self.variant!r}'s")

    def _check_wider_tasks(self) -> None:
        if self.noise_std_range is not None:
            self.noise_std_range = tuple(float(x) for x in self.noise_std_range)
            lo, hi = self.noise_std_range
            if not 0 < lo <= hi < math.inf:
                raise ValueError(f"noise_std_range must be 0 < lo <= hi, got {self.noise_std_range}")
        if not 0.0 <= self.friction_zero_prob <= 1.0:
            raise ValueError(f"friction_zero_prob must be in [0, 1], got {self.friction_zero_prob}")
        self.initial_speed = tuple(float(x) for x in self.initial_speed)
        if len(self.initial_speed) != 2 or not all(0 <= x < math.inf for x in self.initial_speed):
            raise ValueError(f"initial_speed must be two half-widths >= 0 (v, ω), got {self.initial_speed}")
        if not 0.0 <= self.initial_speed_share <= 1.0:
            raise ValueError(f"initial_speed_share must be in [0, 1], got {self.initial_speed_share}")
        if self.force_amplitude_range is not None:
            self.force_amplitude_range = tuple(float(x) for x in self.force_amplitude_range)
            lo, hi = self.force_amplitude_range
            if not 0 <= lo <= hi < math.inf:
                raise ValueError(f"force_amplitude_range must be 0 <= lo <= hi, got {self.force_amplitude_range}")

    def _check_noise_model(self) -> None:
        """The noise model and the estimator's own refusals of its statistics."""
        if self.noise_model not in NOISE_MODELS:
            raise ValueError(f"noise_model must be one of {NOISE_MODELS}, got {self.noise_model!r}")
        a, b, d = self.scale_shape, self.scale_rate, self.scale_discount
        if not (math.isfinite(a) and a > 1):
            raise ValueError(f"scale_shape must be finite and > 1, got {a}")
        if not (math.isfinite(b) and b > 0):
            raise ValueError(f"scale_rate must be finite and > 0, got {b}")
        if not (0 < d <= 1 and d * a > 1):
            raise ValueError(f"scale_discount must be in (0, 1] with scale_discount * scale_shape > 1, got {d}")

    @property
    def recorded_noise_std(self) -> float:
        """The σ the metadata records: ``noise_std``, or the top of ``noise_std_range``."""
        return self.noise_std if self.noise_std_range is None else self.noise_std_range[1]

    @property
    def adaptive(self) -> bool:
        """Whether θ holds the physical block θ_nom (``variants.ADAPTIVE``)."""
        return variants.is_adaptive(self.variant)

    @property
    def friction(self) -> bool:
        """Whether the tasks carry cart friction or pivot damping."""
        return max(self.cart_friction_range[1], self.pivot_damping_range[1]) > 0.0

    @property
    def effective_batch_tasks(self) -> int:
        """Tasks per optimizer step over all processes."""
        return self.world_size * self.batch_tasks

    @property
    def n_params(self) -> int:
        """P, the length of θ."""
        return variants.n_params(self.variant, self.n_phi)

    def replace(self, **changes) -> "TrainConfig":
        """A copy with some fields changed (already resolved defaults are kept)."""
        return dataclasses.replace(self, **changes)
