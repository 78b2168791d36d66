"""The λ_param ablation (docs/design.md#meta-loss): does the parameter term keep θ_nom physical?

Trains ``adaptive`` once per λ_param (each fit is a ``physalpaca-train fit``
subprocess, so two can run on two cores), then reports on the same 200
held-out tasks the median relative error of m_p and l read from the
posterior mean of θ_nom after 20 transitions, the next-step NLL, and the
least-squares baselines for reference, as a markdown table::

    python -m physalpaca_train.ablation                 # λ ∈ {0, 0.1, 1}, default iters
    python -m physalpaca_train.ablation --reuse         # evaluate existing fits only
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from .config import TrainConfig
from .evaluate import evaluate_least_squares, evaluate_model, heldout_tasks
from .variants import BASELINES
from . import export

DEFAULT_DIR = Path(__file__).resolve().parent.parent / "runs" / "ablation"


def fit_command(lam: float, out: Path, iters: int, scenario: str, seed: int) -> list:
    return [sys.executable, "-m", "physalpaca_train.cli", "fit", "--variant", "adaptive", "--scenario", scenario,
            "--iters", str(iters), "--seed", str(seed), "--lambda-param", f"{lam:g}", "--out", str(out), "--quiet"]


def wall_seconds(weights: Path) -> float:
    rows = weights.with_suffix(".csv").read_text().splitlines()
    return float(rows[-1].split(",")[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m physalpaca_train.ablation", description=__doc__.splitlines()[0])
    p.add_argument("--lambdas", type=float, nargs="+", default=[0.0, 0.1, 1.0])
    p.add_argument("--iters", type=int, default=TrainConfig().iters)
    p.add_argument("--scenario", default="clean")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-dir", type=Path, default=DEFAULT_DIR)
    p.add_argument("--jobs", type=int, default=2, help="fits run at once")
    p.add_argument("--n", type=int, default=20, help="context transitions before the read-out")
    p.add_argument("--tasks", type=int, default=200, help="held-out tasks")
    p.add_argument("--reuse", action="store_true", help="skip fits whose weights file exists")
    args = p.parse_args(argv)

    args.out_dir.mkdir(parents=True, exist_ok=True)
    paths = {lam: args.out_dir / f"adaptive-{args.scenario}-lambda{lam:g}.safetensors" for lam in args.lambdas}
    todo = [lam for lam in args.lambdas if not (args.reuse and paths[lam].exists())]
    running = []
    for lam in todo:
        if len(running) >= args.jobs:
            if running.pop(0).wait() != 0:
                raise SystemExit("a fit failed")
        cmd = fit_command(lam, paths[lam], args.iters, args.scenario, args.seed)
        print("running:", " ".join(cmd[2:]), file=sys.stderr, flush=True)
        running.append(subprocess.Popen(cmd))
    for proc in running:
        if proc.wait() != 0:
            raise SystemExit("a fit failed")

    cfg = TrainConfig(variant="adaptive", scenario=args.scenario)
    batch = heldout_tasks(cfg, args.tasks)
    n = args.n
    print(f"\nadaptive, scenario {args.scenario}, {args.tasks} held-out tasks, read-out after {n} transitions "
          f"(median relative error of the posterior mean; share of tasks whose 90% interval holds the truth; NLL of transition {n + 1}, and of transitions {n + 1}..T with the posterior frozen, in nats)\n")
    print("| model | λ_param | iters | train s | m_p error | l error | 90% cover m_p / l | next-step NLL | NLL n..T |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for lam in args.lambdas:
        model = export.load(paths[lam])
        r = evaluate_model(model, batch, n)
        print(f"| adaptive | {lam:g} | {model.cfg.iters} | {wall_seconds(paths[lam]):.0f} | "
              f"{100 * r['mp_err']:.1f}% | {100 * r['l_err']:.1f}% | "
              f"{100 * r['mp_cover90']:.0f}% / {100 * r['l_cover90']:.0f}% | {r['nll_next']:.2f} | {r['nll_rest']:.2f} |")
    for kind in BASELINES:
        r = evaluate_least_squares(kind, batch, cfg, n)
        nll = f"{r['nll_next']:.2f} | {r['nll_rest']:.2f}" if kind == "nominal-ls" else "— | —"
        print(f"| {kind} | — | — | — | {100 * r['mp_err']:.1f}% | {100 * r['l_err']:.1f}% | — | {nll} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
