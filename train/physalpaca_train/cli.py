"""``physalpaca-train fit --variant V --out PATH [...]``.

Writes PATH (the safetensors weights, docs/weights.md), and beside it
PATH with suffix ``.csv`` (the training curve) and ``.png`` (its plot).
Under ``torchrun`` every process trains (data-parallel, ``distributed.py``)
and rank 0 alone writes these.

``physalpaca-train quality [...]`` measures the quality table of the shipped
models (``quality.py``); ``physalpaca-train switch [...]`` the change-detection
table on the cart-pole (``switch.py``); ``physalpaca-train reproduce --out DIR``
the report's figures and the results table of every scenario
(``reproduce.py``); ``physalpaca-train calibration --out DIR`` the calibration
evaluation on conditions training never used (``calibration.py``). All run the
Rust estimator.
"""

from __future__ import annotations

import argparse
import importlib
import os
import shlex
import sys
import time
from pathlib import Path
from typing import List, Optional

from .config import DEFAULT_INITIAL_SPEED, DEFAULT_LAMBDA_ORTH, DEFAULT_LAMBDA_PARAM, NOISE_MODELS, TrainConfig
from .variants import SCENARIOS, VARIANTS

PROG = "physalpaca-train"
#: Sub-commands with their own argument parsers, by module.
DELEGATED = {
    "quality": ("physalpaca_train.quality", "quality table of the shipped models (Rust estimator)"),
    "switch": ("physalpaca_train.switch", "change detection on the cart-pole (report Fig. 5)"),
    "reproduce": ("physalpaca_train.reproduce", "the report's experiments: figures, results.md and results.json"),
    "calibration": ("physalpaca_train.calibration", "honest uncertainty on unseen conditions: calibration.md"),
    "force-basis": ("physalpaca_train.force_basis", "meta-learn a residual-force basis for force space (#17)"),
    "force-space": ("physalpaca_train.force_space", "every estimator under lag and Coulomb friction: force_space.md"),
    "noise-shape": ("physalpaca_train.noise_shape", "fit a model's state-dependent noise into its file"),
    "physical-floor": ("physalpaca_train.physical_floor", "fit a model's systematic m_p and l error into its file"),
    "noise-form": ("physalpaca_train.noise_form", "choose how a learned noise scale runs (conjugate or plug-in)"),
    "recipe-check": ("physalpaca_train.recipe_check", "trained files side by side: clean tables and held-out targets"),
}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Meta-training of the physalpaca feature networks.")
    sub = p.add_subparsers(dest="command", required=True)
    fit = sub.add_parser("fit", help="train one model and export it")
    d = TrainConfig()
    fit.add_argument("--variant", required=True, choices=VARIANTS)
    fit.add_argument("--out", required=True, type=Path, help="the .safetensors file to write")
    fit.add_argument("--scenario", default="clean", choices=SCENARIOS)
    fit.add_argument("--iters", type=int, default=d.iters, help=f"optimizer steps (default {d.iters})")
    fit.add_argument("--seed", type=int, default=0, help="training seed (same seed: same weights on CPU)")
    fit.add_argument("--device", default="cpu", choices=("cpu", "cuda"),
                     help="where the network and loss run (the simulation stays on the CPU)")
    fit.add_argument("--batch-tasks", type=int, default=d.batch_tasks,
                     help=f"tasks per step and process (default {d.batch_tasks}); under torchrun a step "
                          "sees world_size times as many")
    fit.add_argument("--lr", type=float, default=d.lr, help=f"peak learning rate (default {d.lr:g})")
    fit.add_argument("--prefetch", action=argparse.BooleanOptionalAction, default=None,
                     help="simulate the next batch on a worker thread (default: on with --device cuda); "
                          "same result either way")
    fit.add_argument("--lambda-param", type=float, default=None,
                     help=f"weight of the parameter term (adaptive variants; default {DEFAULT_LAMBDA_PARAM:g})")
    fit.add_argument("--lambda-orth", type=float, default=None,
                     help=f"weight of the orthogonality term (adaptive-orth; default {DEFAULT_LAMBDA_ORTH:g})")
    tasks = fit.add_argument_group("task distribution (issue #16; defaults: the scenario's tasks, byte for byte)")
    tasks.add_argument("--horizon", type=int, default=d.horizon, help=f"transitions per task (default {d.horizon})")
    tasks.add_argument("--max-context", type=int, default=d.max_context,
                       help=f"largest context size τ (default {d.max_context})")
    tasks.add_argument("--noise-std-range", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                       help="observation noise σ of each task log-uniform in [LO, HI] (default: the scenario's σ)")
    tasks.add_argument("--cart-friction", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                       help="b_c range (default: the scenario's)")
    tasks.add_argument("--pivot-damping", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                       help="b_p range (default: the scenario's)")
    tasks.add_argument("--friction-zero-prob", type=float, default=d.friction_zero_prob,
                       help="probability that b_c, b_p (each, independently) is exactly 0 "
                            f"(default {d.friction_zero_prob:g})")
    tasks.add_argument("--initial-speed", type=float, nargs=2, metavar=("V", "OMEGA"), default=d.initial_speed,
                       help="initial v uniform in [−V, V] and ω in [−OMEGA, OMEGA] (default %(default)s)")
    tasks.add_argument("--initial-speed-share", type=float, default=d.initial_speed_share, metavar="P",
                       help="share of the tasks whose initial speeds follow --initial-speed; the others keep "
                            f"±{DEFAULT_INITIAL_SPEED[0]:g} m/s, ±{DEFAULT_INITIAL_SPEED[1]:g} rad/s "
                            "(default %(default)s)")
    tasks.add_argument("--force-amplitude-range", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                       help=f"force bound of each task uniform in [LO, HI] (default {d.force_amplitude:g} N)")
    noise = fit.add_argument_group("noise model of the meta-loss (docs/design.md#unknown-noise-scale)")
    noise.add_argument("--noise-model", default=d.noise_model, choices=NOISE_MODELS,
                       help="known: Gaussian with Σ_ε; scaled: the estimator's noise=\"scaled\" Student-t "
                            f"(default {d.noise_model})")
    noise.add_argument("--scale-shape", type=float, default=d.scale_shape,
                       help=f"a₀ of the noise scale (default {d.scale_shape:g})")
    noise.add_argument("--scale-rate", type=float, default=d.scale_rate,
                       help=f"b₀ of the noise scale (default {d.scale_rate:g})")
    noise.add_argument("--scale-discount", type=float, default=d.scale_discount,
                       help=f"discount δ of (a, b) per step (default {d.scale_discount:g})")
    fit.add_argument("--quiet", action="store_true", help="no progress bar")
    for name, (_, text) in DELEGATED.items():
        sub.add_parser(name, help=f"{text}; see `{PROG} {name} --help`", add_help=False)
    return p


def command_line(argv: List[str]) -> str:
    """The command as typed, normalised to start with ``physalpaca-train``."""
    return " ".join([PROG, *argv])


def fit_config(args: argparse.Namespace, world_size: int = 1, device: str = "cpu", command: str = "") -> TrainConfig:
    """The TrainConfig of parsed ``fit`` arguments."""
    return TrainConfig(variant=args.variant, scenario=args.scenario, iters=args.iters, seed=args.seed,
                       device=device, batch_tasks=args.batch_tasks, lr=args.lr,
                       world_size=world_size, lambda_param=args.lambda_param, lambda_orth=args.lambda_orth,
                       horizon=args.horizon, max_context=args.max_context,
                       noise_std_range=None if args.noise_std_range is None else tuple(args.noise_std_range),
                       cart_friction_range=None if args.cart_friction is None else tuple(args.cart_friction),
                       pivot_damping_range=None if args.pivot_damping is None else tuple(args.pivot_damping),
                       friction_zero_prob=args.friction_zero_prob, initial_speed=tuple(args.initial_speed),
                       initial_speed_share=args.initial_speed_share,
                       force_amplitude_range=(None if args.force_amplitude_range is None
                                              else tuple(args.force_amplitude_range)),
                       noise_model=args.noise_model, scale_shape=args.scale_shape, scale_rate=args.scale_rate,
                       scale_discount=args.scale_discount, command=command)


def config_from_command(command: str, world_size: int = 1) -> TrainConfig:
    """The TrainConfig that a recorded ``physalpaca-train fit ...`` command
    (the weights file's ``command``) trains, for ``world_size`` processes."""
    words = shlex.split(command)
    if words[:2] != [PROG, "fit"]:
        raise ValueError(f"not a `{PROG} fit` command: {command!r}")
    return fit_config(parser().parse_args(words[1:]), world_size, command=command)


def run_fit(args: argparse.Namespace, command: str) -> int:
    from . import export
    from .distributed import World, device_for, session
    from .fit import plot_curve, train

    out: Path = args.out
    if out.suffix != ".safetensors":
        print(f"{PROG}: --out should end in .safetensors, got {out}", file=sys.stderr)
        return 2
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            print(f"{PROG}: --device cuda but CUDA is not available (torch {torch.__version__}, "
                  f"CUDA build {torch.version.cuda or 'none'}); use --device cpu", file=sys.stderr)
            return 2
    world = World.from_env()
    cfg = fit_config(args, world.size, device_for(args.device, world), command)
    if world.is_main:
        out.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with session(world, cfg.device):
        model, curve = train(cfg, progress=not args.quiet, world=world, prefetch=args.prefetch)
    if not world.is_main:
        return 0
    export.save(model, out)
    curve.write_csv(out.with_suffix(".csv"))
    plot_curve(curve, out.with_suffix(".png"), f"{cfg.variant} ({cfg.scenario}), seed {cfg.seed}")
    wall = time.perf_counter() - start
    it, loss, nll, param, orth, _ = curve.final
    print(f"{PROG}: wrote {out} ({os.path.getsize(out)} bytes) in {wall:.1f} s; "
          f"final loss {loss:.4f} (nll {nll:.4f}, param {param:.4f}, orth {orth:.4f})"
          + (f", {curve.skipped} batches skipped" if curve.skipped else "")
          + f"; {curve.tasks_per_second:.0f} tasks/s over {world.size} process(es), "
            f"{cfg.effective_batch_tasks} tasks per step")
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point; ``argv`` defaults to ``sys.argv[1:]``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in DELEGATED:
        return importlib.import_module(DELEGATED[argv[0]][0]).main(argv[1:])
    args = parser().parse_args(argv)
    try:
        if args.command == "fit":
            return run_fit(args, command_line(argv))
    except ValueError as e:  # config and export refusals
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    return 2


if __name__ == "__main__":
    sys.exit(main())
