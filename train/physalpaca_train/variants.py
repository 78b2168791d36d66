"""The one list of each: trained variants, shipped models, scenarios and
their noise, and where the weights live.

Every other module of the package, the tests and ``benches/compare.py``
derive their lists from here. It imports nothing beyond the standard library
(no torch), so a checkout's script can import it without the training
dependencies. The Rust core keeps its own copy of the variants (its weights
loader, ``crates/physalpaca/src/weights``); ``train/tests/test_variants.py``
checks this module against the shipped files and the wheel.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, NamedTuple, Tuple

#: Learned features per output row: Φ_net is 4 × N_PHI (docs/weights.md).
N_PHI = 32

#: The trained variants (``physalpaca-train fit --variant``), each with
#: whether its θ starts with the physical block θ_nom = [m_p, m_p·l].
_PHYSICAL_BLOCK: Dict[str, bool] = {"alpaca": False, "residual": False, "adaptive": True, "adaptive-orth": True}
VARIANTS: Tuple[str, ...] = tuple(_PHYSICAL_BLOCK)
#: The adaptive variants: θ = [θ_nom; θ_net].
ADAPTIVE: Tuple[str, ...] = tuple(v for v, physical in _PHYSICAL_BLOCK.items() if physical)
#: The variant trained with the orthogonality term (λ_orth).
ORTHOGONAL = "adaptive-orth"
#: The least-squares baselines every table compares against (no weights).
BASELINES = ("nominal-ls", "inverse-ls")


def is_adaptive(variant: str) -> bool:
    """Whether ``variant``'s θ holds the physical block θ_nom first."""
    return variant in ADAPTIVE


def n_params(variant: str, n_phi: int = N_PHI) -> int:
    """P, the length of θ: n_phi, plus the 2 of θ_nom for the adaptive variants."""
    return n_phi + (2 if is_adaptive(variant) else 0)


class Scenario(NamedTuple):
    """A task distribution of docs/design.md#scenarios: observation noise σ and the per-task
    friction ranges; ``trained`` if ``fit --scenario`` accepts it (the others
    are evaluation sets only)."""

    noise_std: float
    cart_friction: Tuple[float, float] = (0.0, 0.0)
    pivot_damping: Tuple[float, float] = (0.0, 0.0)
    trained: bool = True


#: The noise table: every scenario, in the order of the report's results.
SCENARIO_TABLE: Dict[str, Scenario] = {
    "clean": Scenario(1e-3),
    "out-of-range": Scenario(1e-3, trained=False),
    "noisy": Scenario(1e-2),
    "friction": Scenario(1e-3, cart_friction=(0.0, 1.0), pivot_damping=(0.0, 0.05)),
    "switch": Scenario(1e-3, trained=False),
}
#: The training scenarios (``fit --scenario``).
SCENARIOS: Tuple[str, ...] = tuple(s for s, sc in SCENARIO_TABLE.items() if sc.trained)
#: Observation noise σ of each scenario.
NOISE_STD: Dict[str, float] = {s: sc.noise_std for s, sc in SCENARIO_TABLE.items()}


class Shipped(NamedTuple):
    """What a shipped model was trained as: the variant, the scenario and the
    flags of ``fit`` beyond them (``fit_args``)."""

    variant: str
    scenario: str
    fit_args: Tuple[str, ...] = ()

    def command(self, name: str) -> str:
        """The ``physalpaca-train fit`` command that trains shipped model ``name``
        (``--scenario`` left out where it is ``fit``'s default, ``clean``)."""
        scenario = () if self.scenario == "clean" else ("--scenario", self.scenario)
        return " ".join(["physalpaca-train fit", "--variant", self.variant, *scenario, *self.fit_args, "--out", f"crates/physalpaca/weights/{name}.safetensors"])


#: The recipe of every shipped model (issue #16; train/README.md, "The shipped
#: recipe"): tasks with friction (each coefficient exactly 0 with probability
#: ``zero``), σ log-uniform in [1e-3, 1e-2], initial |v| ≤ 3, |ω| ≤ 10, the
#: scaled-noise likelihood, 32 tasks per step, 72 000 steps.
def wide(zero: float = 0.25) -> Tuple[str, ...]:
    """``fit``'s flags of the shipped recipe, with friction-free share ``zero``."""
    return ("--noise-std-range", "1e-3", "1e-2", "--friction-zero-prob", f"{zero:g}", "--initial-speed", "3", "10",
            "--noise-model", "scaled", "--batch-tasks", "32", "--iters", "72000")


#: The shipped models, ``crates/physalpaca/weights/<name>.safetensors``
#: (embedded in the wheel, ``Estimator.pretrained(name)``): every variant
#: under the shipped recipe, and ``adaptive-friction``: ``adaptive`` with
#: friction in every task. Each records the scaled likelihood, so it runs
#: with ``noise="scaled"`` by default.
SHIPPED: Dict[str, Shipped] = {
    **{v: Shipped(v, "friction", wide()) for v in VARIANTS},
    "adaptive-friction": Shipped("adaptive", "friction", wide(zero=0.0)),
}


#: The repository root of the checkout this package is installed from (editable).
REPO = Path(__file__).resolve().parents[2]
#: The directory of the shipped weights.
DEFAULT_WEIGHTS = REPO / "crates" / "physalpaca" / "weights"


def weights_path(name: str, weights: Path = DEFAULT_WEIGHTS) -> Path:
    """The file of model ``name`` in the directory ``weights``."""
    return Path(weights) / f"{name}.safetensors"
