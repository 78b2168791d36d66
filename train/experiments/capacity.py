"""Capacity screen (issue #16): the `adaptive-wide` recipe at another hidden width, screened as it trains.

    python train/experiments/capacity.py HIDDEN ITERS

Trains `adaptive` with the task distribution and likelihood of the shipped `adaptive-wide` (friction with
zero-probability 0.25, sigma log-uniform in [1e-3, 1e-2], initial speeds within 3 m/s and 10 rad/s, the scaled
noise model), one process of 32 tasks per step, seed 0, hidden width HIDDEN, and prints
`train/scripts/screen_physical.py`'s in-range errors at each quarter of ITERS. A width other than 64 is outside
the weights contract (docs/weights.md), so the model is not exported; this measures what width would buy.
"""
import sys
import time
from pathlib import Path

import torch
from physalpaca_train import quality
from physalpaca_train.config import TrainConfig
from physalpaca_train.fit import train

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from screen_physical import errors, line  # noqa: E402

if len(sys.argv) != 3:
    sys.exit(__doc__)
hidden, iters = int(sys.argv[1]), int(sys.argv[2])
torch.set_num_threads(1)
tasks = quality.in_range_tasks(200)
cfg = TrainConfig(variant="adaptive", scenario="friction", friction_zero_prob=0.25, noise_std_range=(1e-3, 1e-2),
                  initial_speed=(3.0, 10.0), noise_model="scaled", batch_tasks=32, iters=iters, hidden=hidden)
start = time.time()


def report(step, model):
    print(f"hidden {hidden}, step {step} ({time.time() - start:.0f} s): in range {line(errors(model, tasks))}",
          flush=True)


train(cfg, progress=False, callback=report, every_n=max(1, iters // 4))
