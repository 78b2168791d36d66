"""Reproduce the report's experiments with the shipped models: figures and a results table.

    physalpaca-train reproduce --out DIR [--tasks 200] [--horizon 60] [--long-horizon 200]

Writes ``DIR/results.md``, ``DIR/results.json`` and ``DIR/figures/*.png``:

- Fig. 2: one-step predictions of x, v, θ, ω by ``alpaca`` against the truth
  with 90% bands, for two configurations driven by the same force: A
  (0.2 kg, 0.8 m), inside the training ranges, and B (0.45 kg, 1.8 m), whose
  length is outside them (l ∈ [0.5, 1.5] m in training);
- Fig. 3: one-step prediction errors of ``alpaca``, ``residual``,
  ``adaptive`` and ``adaptive-orth`` with their 90% predictive bands on the
  same two rollouts, and (3b) over the clean held-out tasks;
- Fig. 4: m_p and l over time by ``nominal-ls``, ``inverse-ls`` and
  ``adaptive`` (90% bands) against the truth, and ``residual``'s adapted
  weights, which are not the parameters;
- Fig. 5: a mid-rollout change (0.2 kg, 0.8 m) → (0.45 kg, 1.3 m):
  ``nominal-ls``, ``inverse-ls``, ``adaptive`` without detection, with
  forgetting and with detection, and the detector's change probability;
- the results table, one block per scenario of docs/design.md#scenarios (``clean``,
  ``noisy``, ``friction``, ``switch``) plus tasks outside the training
  ranges, each over ``--tasks`` tasks: one-step NLL and normalized RMSE after
  5/20/50 transitions, 90% coverage, m_p and l errors after 10/20/50,
  detection delay and false alarms (definitions: ``quality.metrics``,
  ``switch.detection_delays``, ``switch.false_alarms_per_1000``);
- the orthogonality ablation (``adaptive`` vs ``adaptive-orth``) and the
  λ_param ablation (``adaptive`` fitted with λ_param ∈ {0, 0.3, 1}, shipped
  in ``train/ablation/``, against the shipped λ_param = 0.1), both measured
  here;
- a reading of the report's claims, computed from the numbers above.

Everything runs through the wheel's Rust estimator with the shipped weights;
nothing is trained. Tasks are seeded, so two runs print the same numbers.

This module is the command and its stages' timings; the stages are
``reproduce_stages``, the reading of the claims ``claims``, the markdown
``reproduce_report``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import physalpaca
from tqdm import tqdm

from .claims import claims
from .reproduce_report import write_markdown
from .reproduce_stages import (PROG, ablation_lambda, evaluate_scenario, figure_5, figures_2_4, residual_probe,
                               scenario_tasks)
from .variants import DEFAULT_WEIGHTS, REPO, SCENARIO_TABLE

#: The stages after the scenarios', in order.
STAGES = ("Figs. 2-4 rollouts", "Fig. 5 switch", "residual probe", "λ_param ablation", "write")


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}, Python {platform.python_version()}"


@contextmanager
def timed_stage(bar, seconds: dict, name: str, prog: str = PROG):
    """One stage of a command: its name on the progress bar, its wall time
    into ``seconds[name]`` and one line when it is done."""
    start = time.perf_counter()
    bar.set_postfix_str(name)
    yield
    seconds[name] = time.perf_counter() - start
    bar.update(1)
    tqdm.write(f"{prog}: {name} done in {seconds[name]:.1f} s", file=sys.stderr)


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


#: What a calibration run's numbers depend on: the core, the bindings, the
#: shipped models and the evaluation code (not the docs).
CODE_PATHS = ("crates", "python", "train/physalpaca_train", "Cargo.lock", "pyproject.toml")


def code_changed(a: str, b: str) -> bool:
    """Whether the code under a run's numbers differs between commits `a` and
    `b` (True where git cannot tell)."""
    if a == b:
        return False
    try:
        r = subprocess.run(["git", "diff", "--quiet", a, b, "--", *CODE_PATHS], cwd=REPO, capture_output=True,
                           timeout=10)
        return r.returncode != 0
    except (OSError, subprocess.SubprocessError):
        return True


def calibration_summary(path: Path, commit: str) -> dict:
    """The targets of issue #16 as the calibration run at `path` measured them
    (``physalpaca-train calibration``, 14 no-change conditions of 1000 steps
    that training never saw, switch and drift runs): its command, commit and
    task counts, the table of conditions met per method and target, and the
    switch and drift rows. ``{"missing": path}`` where there is no such file;
    ``stale`` where it was made from other code than this run's
    (:func:`code_changed`)."""
    from . import calibration as cal

    if not path.is_file():
        return {"missing": str(path)}
    c = json.loads(path.read_text())
    table, counts = cal.target_summary(c, tuple(c["at"]))
    return {"path": str(path), "command": c["command"], "commit": c["commit"], "stale": code_changed(c["commit"], commit),
            "tasks": c["tasks"], "steps": c["steps"], "q": c["q"], "table": table, "counts": counts,
            "switch": cal.tracking_table(c["switch"], True, c["steps"]),
            "switch_noisy": cal.tracking_table(c["switch_noisy"], True, c["steps"]),
            "drift": cal.tracking_table(c["drift"], False, c["steps"])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="directory for results.md, results.json and figures/")
    ap.add_argument("--tasks", type=int, default=200, help="tasks per scenario (default 200)")
    ap.add_argument("--horizon", type=int, default=60, help="transitions per task of the non-switching scenarios")
    ap.add_argument("--long-horizon", type=int, default=200,
                    help="transitions of the switch scenario (change at half) and of the figure rollouts")
    ap.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS, help="directory of <model>.safetensors")
    ap.add_argument("--calibration", type=Path, default=None,
                    help="calibration.json of `physalpaca-train calibration` whose targets table results.md carries "
                         "(default: OUT/calibration.json; the section says so where there is none)")
    args = ap.parse_args(argv)
    if args.tasks < 1 or args.horizon < 4 or args.long_horizon < 8:
        ap.error("need --tasks >= 1, --horizon >= 4, --long-horizon >= 8")
    argv_list = list(sys.argv[1:] if argv is None else argv)
    command = " ".join([PROG, *argv_list])
    t0 = time.perf_counter()
    out: Path = args.out
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)

    scenarios = list(SCENARIO_TABLE)
    stages: dict = {}
    res: dict = {"command": command, "machine": machine(), "physalpaca": physalpaca.__version__,
                 "commit": git_commit(), "scenarios": {}}
    bar = tqdm(total=len(scenarios) + len(STAGES), desc="reproduce", unit="stage", file=sys.stderr,
               dynamic_ncols=True)

    def stage(name):
        return timed_stage(bar, stages, name)

    clean_runs = None
    for s in scenarios:
        with stage(f"scenario {s}"):
            rows, info, raw = evaluate_scenario(s, args.tasks, args.horizon, args.long_horizon, args.weights,
                                                keep_runs=(s == "clean"))
            if raw is not None:
                clean_runs = raw
            res["scenarios"][s] = {"info": info, "rows": rows}

    with stage("Figs. 2-4 rollouts"):
        figs, res["figure_rollouts"] = figures_2_4(figdir, args.weights, args.long_horizon, clean_runs)
    with stage("Fig. 5 switch"):
        figs["Fig. 5"], res["fig5"] = figure_5(figdir, args.weights, args.long_horizon)
    with stage("residual probe"):
        res["residual_probe"] = residual_probe(args.weights, scenario_tasks("clean", args.tasks, args.horizon),
                                               min(50, args.horizon))
    with stage("λ_param ablation"):
        res["ablation_lambda"] = ablation_lambda(args.weights, args.tasks, args.horizon)
    with stage("calibration targets"):
        res["calibration"] = calibration_summary(args.calibration or out / "calibration.json", res["commit"])
    with stage("write"):
        res["claims"] = claims(res)
        res["stages"] = dict(stages)
        res["wall_s"] = time.perf_counter() - t0
        text = write_markdown(res, figs, out)
        (out / "results.md").write_text(text)
        res["figures"] = {k: p.relative_to(out).as_posix() for k, (p, _) in figs.items()}
        (out / "results.json").write_text(json.dumps(res, indent=2, default=float, allow_nan=True))
    bar.close()
    print(text)
    print(f"{PROG}: wrote {out / 'results.md'}, {out / 'results.json'} and {len(figs)} figures in "
          f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
