"""Times one training step of the scaled-noise meta-loss (loss and backward) with the
context innovations by the block recursion (``loss.context_innovations``, the fit's)
against the joint form it replaced (one Cholesky of each group's 4·τ context targets,
``loss.prefix_innovations`` over groups of 8 tasks sorted by τ), alternating, in one process.

    OMP_NUM_THREADS=1 python train/scripts/bench_scaled_loss.py [--rounds 5] [--batches 6]

The model is ``adaptive`` under the wide recipe of ``adaptive-wide`` (32 tasks per step,
untrained weights: the cost does not depend on them). Prints each round's mean step time in
ms and the median ratio joint / block.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from physalpaca_train import loss
from physalpaca_train.config import WIDE_TASKS, TrainConfig
from physalpaca_train.data import sample_tasks
from physalpaca_train.fit import build_model

GROUP = 8


def joint_innovations(Phi, b, y, tau, prior_mean, prior_cov, noise_var):
    """The joint form: groups of ``GROUP`` tasks sorted by τ, each with the K of its largest τ."""
    tau = np.asarray(tau)
    K = int(tau.max()) if len(tau) else 0
    order = np.argsort(tau, kind="stable")
    parts = []
    for idx in np.array_split(order, max(1, -(-len(tau) // GROUP))):
        k = int(tau[idx].max()) if len(idx) else 0
        z2 = loss.prefix_innovations(Phi[idx], b[idx], y[idx], k, prior_mean, prior_cov, noise_var)
        parts.append(torch.nn.functional.pad(z2, (0, K - k)))
    return torch.cat(parts)[np.argsort(order)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--batches", type=int, default=6)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = TrainConfig(variant="adaptive", scenario="friction", noise_model="scaled", batch_tasks=32, **WIDE_TASKS)
    model = build_model(cfg)
    rng = np.random.default_rng(0)
    batches = [(sample_tasks(cfg, rng, cfg.batch_tasks), loss.draw_context_sizes(rng, cfg.batch_tasks, cfg.max_context))
               for _ in range(args.batches)]
    forms = {"joint": joint_innovations, "block": loss.context_innovations}
    times: dict = {k: [] for k in forms}
    try:
        for _ in range(args.rounds):
            for name, fn in forms.items():
                loss.context_innovations = fn
                start = time.perf_counter()
                for batch, tau in batches:
                    model.zero_grad()
                    loss.alpaca_loss(model, batch, tau).total.backward()
                times[name].append((time.perf_counter() - start) / len(batches) * 1e3)
    finally:
        loss.context_innovations = forms["block"]
    for name, t in times.items():
        print(f"{name:>5}: " + ", ".join(f"{x:.1f}" for x in t) + " ms per step")
    print(f"median ratio joint / block: {np.median(times['joint']) / np.median(times['block']):.2f}x")


if __name__ == "__main__":
    main()
