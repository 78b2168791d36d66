"""The training loop: fresh tasks every step, Adam, gradient-norm clipping.

Deterministic on CPU: the network is initialized from ``torch.manual_seed``,
batches and context sizes come from a seeded ``numpy.random.Generator``
(and the simulator's own noise seed is drawn from it), torch runs one
thread with deterministic algorithms. Same config ⇒ bit-identical weights,
for a given number of data-parallel processes too (``distributed.py``).
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import closing
from dataclasses import dataclass, field
from typing import Callable, Iterator, List, Optional

import numpy as np
import torch
from tqdm import tqdm

from .config import TrainConfig
from .data import TaskBatch, input_statistics, sample_tasks
from .distributed import PeerSkipped, Sync, World, rank_seed
from .loss import alpaca_loss, draw_context_sizes, orthogonality
from .model import PhysModel

#: A batch source: each call, the next batch and its context sizes τ.
BatchDraw = Callable[[], "tuple[TaskBatch, np.ndarray]"]

CURVE_COLUMNS = ("iter", "loss", "nll", "param", "orth", "wall_s")


@dataclass
class Curve:
    """The training curve: one row per logging window (window means)."""

    rows: List[tuple] = field(default_factory=list)
    skipped: int = 0
    #: Tasks drawn over all ranks, and the training loop's wall time (s).
    tasks: int = 0
    seconds: float = 0.0

    @property
    def tasks_per_second(self) -> float:
        """Training throughput over all ranks (simulation, loss, gradients, step)."""
        return self.tasks / self.seconds if self.seconds > 0 else math.nan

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


def rank_batches(cfg: TrainConfig, world: World) -> BatchDraw:
    """This rank's task stream: each call draws ``cfg.batch_tasks`` fresh tasks
    and their context sizes from the generator of :func:`distributed.rank_seed`."""
    rng = np.random.default_rng(rank_seed(cfg.seed, world))

    def draw() -> tuple[TaskBatch, np.ndarray]:
        batch = sample_tasks(cfg, rng, cfg.batch_tasks)
        return batch, draw_context_sizes(rng, cfg.batch_tasks, cfg.max_context)

    return draw


def split_batches(cfg: TrainConfig, world: World) -> BatchDraw:
    """A test hook for data-parallel training: step k's global batch is the k-th
    draw of the *single-process* stream at ``world.size × cfg.batch_tasks``
    tasks, and rank r takes tasks ``[r·B, (r+1)·B)`` of it. W ranks fed this
    way train what one process trains with ``batch_tasks = W·B``."""
    whole = rank_batches(cfg.replace(batch_tasks=world.size * cfg.batch_tasks), World())
    share = slice(world.rank * cfg.batch_tasks, (world.rank + 1) * cfg.batch_tasks)

    def draw() -> tuple[TaskBatch, np.ndarray]:
        batch, tau = whole()
        return batch.take(share), tau[share]

    return draw


def batch_stream(draw: BatchDraw, n: int, prefetch: bool) -> Iterator[tuple[TaskBatch, np.ndarray]]:
    """``n`` calls of ``draw``, in order; with ``prefetch``, the next one runs on
    a worker thread while the caller uses the current one.

    One worker, one draw in flight: the draws run one after another in the
    same order either way, so the batches are the same (``simulate_batch``
    releases the interpreter lock, so the simulation overlaps the step).
    """
    if not prefetch:
        for _ in range(n):
            yield draw()
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="physalpaca-prefetch") as pool:
        pending = pool.submit(draw) if n else None
        for k in range(n):
            current = pending.result()
            pending = pool.submit(draw) if k + 1 < n else None
            yield current


def train(cfg: TrainConfig, progress: bool = True, callback=None, every_n: int = 0, world: Optional[World] = None,
          prefetch: Optional[bool] = None, batches=rank_batches) -> tuple[PhysModel, Curve]:
    """Meta-trains one model per ``cfg``; returns it and its curve.

    ``callback(step, model)``, if given, runs every ``every_n`` steps on rank 0
    (for experiments; it must not touch the training random streams).
    ``world`` (default: one process) is this process's rank among
    ``cfg.world_size`` data-parallel processes, whose process group must be up
    (``distributed.session``); rank 0 alone shows the progress bar. The curve
    holds the loss terms averaged over the ranks. ``prefetch`` (default: on
    CUDA only) simulates the next batch on a worker thread; the result is the
    same with or without. ``batches(cfg, world)`` gives the batch source
    (:func:`rank_batches`; :func:`split_batches` for tests).
    """
    world = World() if world is None else world
    if cfg.world_size != world.size:
        raise ValueError(f"cfg.world_size is {cfg.world_size} but {world.size} processes train")
    prefetch = cfg.device.startswith("cuda") if prefetch is None else prefetch
    make_deterministic(cfg.device)
    model = build_model(cfg)
    sync = Sync(world, model) if world.size > 1 else None
    orth_term = orthogonality if sync is None else sync.orthogonality
    opt = torch.optim.Adam([
        {"params": model.network_parameters(), "lr": cfg.lr},
        {"params": model.scale_parameters(), "lr": cfg.lr * cfg.prior_lr_scale},
    ])
    base_lr = [g["lr"] for g in opt.param_groups]
    curve = Curve()
    every = max(1, math.ceil(cfg.iters / cfg.log_rows))
    window = np.zeros(4)
    count = 0
    ema = None
    start = time.perf_counter()
    bar = tqdm(range(cfg.iters), desc=f"fit {cfg.variant}", disable=not (progress and world.is_main),
               dynamic_ncols=True)
    stream = batch_stream(batches(cfg, world), cfg.iters, prefetch)
    with closing(stream):
        for it, (batch, tau) in zip(bar, stream):
            # Cosine decay from lr to lr·lr_final_ratio.
            frac = it / max(1, cfg.iters - 1)
            scale = cfg.lr_final_ratio + (1.0 - cfg.lr_final_ratio) * 0.5 * (1.0 + math.cos(math.pi * frac))
            for g, lr in zip(opt.param_groups, base_lr):
                g["lr"] = lr * scale
            curve.tasks += cfg.effective_batch_tasks
            error = None
            if sync is not None:
                sync.new_step()
            try:
                terms = alpaca_loss(model, batch, tau, orth_term)
            except torch.linalg.LinAlgError as e:
                error = e
            if sync is not None and not sync.agree(error is None) and error is None:
                error = PeerSkipped("a peer rank's batch failed")
            if error is not None:
                curve.skipped += 1  # a numerically failed batch (on any rank): skip it, deterministically
                if curve.skipped > max(10, cfg.iters // 100):
                    raise error
                continue
            opt.zero_grad(set_to_none=True)
            terms.total.backward()
            values = np.array([terms.total.item(), terms.nll.item(), terms.param.item(), terms.orth.item()])
            if sync is not None:
                values = sync.average(model.parameters(), values)  # before clipping: the global gradient's norm
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()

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
            if callback is not None and every_n and (it + 1) % every_n == 0 and world.is_main:
                model.eval()
                callback(it + 1, model)
                model.train()
    curve.seconds = time.perf_counter() - start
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
