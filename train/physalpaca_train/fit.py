"""The training loop: fresh tasks every step, Adam, gradient-norm clipping.

Deterministic on CPU: the network is initialized from ``torch.manual_seed``,
batches and context sizes come from a seeded ``numpy.random.Generator``
(and the simulator's own noise seed is drawn from it), torch runs one
thread with deterministic algorithms. Same config ⇒ bit-identical weights.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import List

import numpy as np
import torch
from tqdm import tqdm

from .config import TrainConfig
from .data import input_statistics, sample_tasks
from .loss import alpaca_loss, draw_context_sizes
from .model import PhysModel

CURVE_COLUMNS = ("iter", "loss", "nll", "param", "orth", "wall_s")


@dataclass
class Curve:
    """The training curve: one row per logging window (window means)."""

    rows: List[tuple] = field(default_factory=list)
    skipped: int = 0

    def write_csv(self, path) -> None:
        with open(path, "w") as f:
            f.write(",".join(CURVE_COLUMNS) + "\n")
            for it, loss, nll, param, orth, wall in self.rows:
                f.write(f"{it},{loss:.6f},{nll:.6f},{param:.6f},{orth:.6f},{wall:.2f}\n")

    @property
    def final(self) -> tuple:
        return self.rows[-1] if self.rows else (0, math.nan, math.nan, math.nan, math.nan, 0.0)


def make_deterministic(device: str) -> None:
    """One thread, deterministic kernels (needed for bit-for-bit repeats)."""
    torch.set_num_threads(1)
    if device.startswith("cuda"):
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True)


def build_model(cfg: TrainConfig) -> PhysModel:
    """A fresh model: input scaling from a seeded data sample, seeded init."""
    mean, std = input_statistics(cfg, cfg.seed)
    torch.manual_seed(cfg.seed)
    return PhysModel(cfg, mean, std).to(cfg.device)


def train(cfg: TrainConfig, progress: bool = True, callback=None, every_n: int = 0) -> tuple[PhysModel, Curve]:
    """Meta-trains one model per ``cfg``; returns it and its curve.

    ``callback(step, model)``, if given, runs every ``every_n`` steps (for
    experiments; it must not touch the training random streams).
    """
    make_deterministic(cfg.device)
    model = build_model(cfg)
    opt = torch.optim.Adam([
        {"params": model.network_parameters(), "lr": cfg.lr},
        {"params": model.scale_parameters(), "lr": cfg.lr * cfg.prior_lr_scale},
    ])
    base_lr = [g["lr"] for g in opt.param_groups]
    rng = np.random.default_rng([cfg.seed, 1])
    curve = Curve()
    every = max(1, math.ceil(cfg.iters / cfg.log_rows))
    window = np.zeros(4)
    count = 0
    ema = None
    start = time.perf_counter()
    bar = tqdm(range(cfg.iters), desc=f"fit {cfg.variant}", disable=not progress, dynamic_ncols=True)
    for it in bar:
        # Cosine decay from lr to lr·lr_final_ratio.
        frac = it / max(1, cfg.iters - 1)
        scale = cfg.lr_final_ratio + (1.0 - cfg.lr_final_ratio) * 0.5 * (1.0 + math.cos(math.pi * frac))
        for g, lr in zip(opt.param_groups, base_lr):
            g["lr"] = lr * scale
        batch = sample_tasks(cfg, rng, cfg.batch_tasks)
        tau = draw_context_sizes(rng, cfg.batch_tasks, cfg.max_context)
        try:
            terms = alpaca_loss(model, batch, tau)
        except torch.linalg.LinAlgError:
            curve.skipped += 1  # a numerically failed batch: skip it, deterministically
            if curve.skipped > max(10, cfg.iters // 100):
                raise
            continue
        opt.zero_grad(set_to_none=True)
        terms.total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()

        values = np.array([terms.total.item(), terms.nll.item(), terms.param.item(), terms.orth.item()])
        window += values
        count += 1
        ema = values[0] if ema is None else 0.98 * ema + 0.02 * values[0]
        if it % 10 == 0 or it == cfg.iters - 1:
            bar.set_postfix(loss=f"{ema:.3f}")
        if (it + 1) % every == 0 or it == cfg.iters - 1:
            mean = window / max(count, 1)
            curve.rows.append((it + 1, *mean, time.perf_counter() - start))
            window[:] = 0.0
            count = 0
        if callback is not None and every_n and (it + 1) % every_n == 0:
            model.eval()
            callback(it + 1, model)
            model.train()
    bar.close()
    model.eval()
    return model, curve


def plot_curve(curve: Curve, path, title: str) -> None:
    """The training curve as a PNG with labelled axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = np.array(curve.rows, dtype=float).reshape(-1, len(CURVE_COLUMNS))
    it = rows[:, 0]
    aux = [(k, label) for k, label in ((3, "parameter term −log N(θ_nom,true; posterior)"), (4, "orthogonality term"))
           if np.any(rows[:, k] != 0)]
    fig, axes = plt.subplots(1, 2 if aux else 1, figsize=(10 if aux else 5.5, 3.8), squeeze=False)
    ax = axes[0, 0]
    ax.plot(it, rows[:, 1], label="total loss")
    ax.plot(it, rows[:, 2], label="predictive NLL", alpha=0.8)
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("loss (nats)")
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    if aux:
        ax = axes[0, 1]
        for k, label in aux:
            ax.plot(it, rows[:, k], label=label)
        ax.set_xlabel("optimizer step")
        ax.set_ylabel("unweighted term")
        ax.set_title("auxiliary terms")
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
