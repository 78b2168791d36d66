"""Meta-training of the physalpaca feature networks (docs/design.md#5-meta-training).

The pieces, in the order data flows through them:

- ``variants`` — the variants, shipped models, scenarios with their noise,
  and the weights directory: the one list of each;
- ``config``  — :class:`TrainConfig`, every knob of one fit;
- ``data``    — task sampling; every trajectory comes from
  ``physalpaca.simulate_batch`` (one simulator, the Rust one);
- ``model``   — the feature network and the linear-Gaussian model of every
  variant (docs/design.md#variants, docs/weights.md), the closed-form posterior;
- ``loss``    — the ALPaCA loss with the parameter and orthogonality terms;
- ``export``  — the safetensors file of docs/weights.md, and its loader;
- ``cli``     — ``physalpaca-train fit …``;
- ``evaluate``/``ablation`` — held-out metrics and the λ_param ablation.
"""

from .config import TrainConfig
from .variants import SCENARIOS, VARIANTS

__all__ = ["TrainConfig", "VARIANTS", "SCENARIOS"]
__version__ = "0.1.0"
