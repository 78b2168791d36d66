"""Which speeds a task distribution reaches (issue #16: training that covers where
the estimator runs). ``python -m physalpaca_train.coverage [--tasks N] [--seed S]``
prints the quantiles of |ω| and |v| over every visited state of: today's
training tasks, the wider tasks of ``config.WIDE_TASKS``, and runs of 1000
steps under the default excitation (the estimator's long runs).
"""

from __future__ import annotations

import argparse
from typing import List, Optional

import numpy as np

from .config import WIDE_TASKS, TrainConfig
from .data import sample_tasks

QUANTILES = (0.5, 0.9, 0.99, 0.999, 1.0)
LONG_RUN = 1000


def speed_quantiles(states: np.ndarray, qs=QUANTILES) -> dict:
    """Quantiles ``qs`` of |ω| and |v| over every state of ``states`` (…, 4)."""
    return {"omega": np.quantile(np.abs(states[..., 3]), qs), "v": np.quantile(np.abs(states[..., 1]), qs)}


def rows(tasks: int, seed: int) -> List[tuple]:
    """``(name, speed_quantiles)``: the same number of states for each row."""
    out = []
    for scenario in ("clean", "friction"):
        cfg = TrainConfig(scenario=scenario)
        out.append((f"today's tasks, {scenario}, T={cfg.horizon}",
                    sample_tasks(cfg, np.random.default_rng(seed), tasks)))
    wide = TrainConfig(scenario="friction", **WIDE_TASKS)
    out.append((f"wide tasks (config.WIDE_TASKS), T={wide.horizon}",
                sample_tasks(wide, np.random.default_rng(seed), tasks)))
    n_long = max(1, tasks * TrainConfig().horizon // LONG_RUN)
    for scenario in ("clean", "friction"):
        out.append((f"runs of {LONG_RUN} steps, {scenario}",
                    sample_tasks(TrainConfig(scenario=scenario), np.random.default_rng(seed), n_long, LONG_RUN)))
    return [(name, speed_quantiles(batch.states)) for name, batch in out]


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m physalpaca_train.coverage", description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", type=int, default=4000, help="tasks of 60 steps per row (long runs: as many states)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    qs = " ".join(f"{q:g}" for q in QUANTILES)
    print(f"| tasks | abs(ω) quantiles {qs} (rad/s) | abs(v) quantiles {qs} (m/s) |")
    print("|---|---|---|")
    for name, q in rows(args.tasks, args.seed):
        print(f"| {name} | " + " ".join(f"{x:.2f}" for x in q["omega"]) + " | "
              + " ".join(f"{x:.2f}" for x in q["v"]) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
