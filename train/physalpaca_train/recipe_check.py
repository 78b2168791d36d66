"""A retraining recipe's check: trained weights files side by side on the
clean tables and on the held-out conditions, in about a minute per model.

    physalpaca-train recipe-check --weights A.safetensors [B.safetensors ...] [--tasks 40] [--steps 1000] [--out F.md]

Issue #16 asks for a recipe that makes the meta-learned models honest on
conditions training never used *and* keeps the clean tables. The full
evaluation (``python -m physalpaca_train.calibration``, 10–13 minutes on
2 cores) runs about twenty methods; a recipe search needs one row per
candidate. For each file (run ``noise-shape`` on it first, as for a shipped
model) this prints:

- the clean tables of ``docs/quality.md`` (``quality.py``'s test sets and
  metrics): NLL, m_p and l after 20 transitions, in range and out of range;
- the 14 no-change conditions of ``docs/calibration.md`` with
  ``calibration.py``'s tasks, seed, metrics and targets, K = 16 and the
  file's own defaults (its recorded noise model, unless ``--noise`` names
  one, and its noise shape): the conditions where each target is met;
- the switch runs at σ = 1e-3 and σ = 1e-2 (``calibration.switch_tasks``,
  the seeds of ``docs/calibration.md``): median delay, missed changes and
  the errors 50 transitions after the change.

The rows are the ``adaptive scaled``-style rows of ``docs/calibration.md``
for that file: a shipped file checked here gives the numbers that page
gives for it (same tasks, same seed), up to the noise model the page names.
Nothing is trained; the numbers are the files'.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import physalpaca

from . import calibration as cal
from . import quality
from .reproduce_report import num, pct

PROG = "physalpaca-train recipe-check"
#: The clean tables' columns: (quality metric key, header).
CLEAN = (("nll@20", "NLL@20"), ("mp@20", "m_p@20"), ("l@20", "l@20"))
#: The target groups of the no-change conditions, as ``calibration.target_summary`` counts them.
GROUPS = ("false_alarms_per_1000", "cov90", "pcov", "hw", "err")


def clean_tables(path: Path, n: int, noise: dict) -> dict:
    """``docs/quality.md``'s metrics of one file (``noise``: the estimator's
    noise option, empty for the file's own): set → metric → value."""
    out = {}
    for name, batch in (("in-range", quality.in_range_tasks(n)), ("out-of-range", quality.out_of_range_tasks(n))):
        scale = batch.targets.reshape(-1, 4).std(axis=0)
        out[name] = quality.evaluate_variant(physalpaca.Estimator.from_file(path, **noise), batch, scale)
    return out


def held_out(path: Path, n: int, T: int, seed: int, noise: dict) -> dict:
    """The no-change conditions and the switch runs of one file, K = 16, its
    own defaults but for ``noise``."""
    at = (20, 100, T)
    options = {"max_hypotheses": cal.K, **noise}
    weights, model = path.parent, path.stem
    bases = {f: cal.base_draws(seed, f, n, T) for f in cal.FAMILIES}
    caches: dict = {f: {} for f in cal.FAMILIES}
    conditions = []
    for cond in cal.conditions():
        tasks = cal.condition_tasks(cond, bases[cond.family], caches[cond.family])
        m, _ = cal.method_row(model, options, tasks, at, weights)
        conditions.append({"condition": cond._asdict(), "rows": {model: m}})
    # The seeds of calibration.main: σ = 1e-3 at `seed`, σ = 1e-2 at `seed + 1`.
    switch = {f"{sigma:g}": cal.switch_row(model, options, cal.switch_tasks(seed + offset, n, T, sigma), weights)
              for offset, sigma in ((0, cal.SIGMAS[0]), (1, cal.SIGMAS[-1]))}
    _, counts = cal.target_summary({"conditions": conditions}, at)
    return {"conditions": conditions, "counts": counts[model], "switch": switch}


def summary_table(results: dict) -> str:
    """One row per file: the clean tables, the targets met, the switch runs."""
    texts = [cal.TARGET_TEXT[k] for k in GROUPS]
    head = (["file"] + [f"{h} in range" for _, h in CLEAN] + [f"{h} out of range" for _, h in CLEAN] + texts
            + ["switch σ = 1e-3: delay, missed", "switch σ = 1e-2: delay, missed", "m_p / l err +50 (σ = 1e-2)"])
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for name, r in results.items():
        clean = [num(r["clean"][s].get(k), "{:.2f}") if k.startswith("nll") else pct(r["clean"][s].get(k))
                 for s in ("in-range", "out-of-range") for k, _ in CLEAN]
        counts = [f"{r['held_out']['counts'][g][0]}/{r['held_out']['counts'][g][1]}"
                  if g in r["held_out"]["counts"] else "–" for g in GROUPS]
        sw = r["held_out"]["switch"]
        switch = [f"{num(sw[s]['median_delay'], '{:g}')}, {pct(sw[s]['missed'])}" for s in ("0.001", "0.01")]
        after = f"{pct(sw['0.01'][f'mp@+{cal.AFTER}'])} / {pct(sw['0.01'][f'l@+{cal.AFTER}'])}"
        lines.append("| " + " | ".join([f"`{name}`", *clean, *counts, *switch, after]) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, nargs="+", required=True, help="the .safetensors files to check")
    ap.add_argument("--tasks", type=int, default=40, help="tasks per held-out condition (default 40)")
    ap.add_argument("--clean-tasks", type=int, default=200, help="tasks per clean test set (default 200)")
    ap.add_argument("--steps", type=int, default=1000, help="transitions per held-out run (default 1000)")
    ap.add_argument("--seed", type=int, default=16_016, help="the held-out tasks' seed (docs/calibration.md's)")
    ap.add_argument("--noise", default="file", choices=("file", "known", "scaled", "plugin"),
                    help="the estimator's noise model (default: the one each file records)")
    ap.add_argument("--out", type=Path, default=None, help="markdown file to write (and .json beside it)")
    args = ap.parse_args(argv)
    if args.tasks < 2 or args.clean_tasks < 2 or args.steps < 200:
        ap.error("need --tasks >= 2, --clean-tasks >= 2 and --steps >= 200")
    noise = {} if args.noise == "file" else {"noise": args.noise}
    for path in args.weights:
        if not path.is_file():
            ap.error(f"--weights: {path} is not a file")
        try:
            physalpaca.Estimator.from_file(path, **noise)
        except physalpaca.PhysalpacaError as e:
            ap.error(f"--weights: {path}: {e}")
    names = [p.stem if [q.stem for q in args.weights].count(p.stem) == 1 else str(p) for p in args.weights]
    t0 = time.perf_counter()
    results = {}
    for name, path in zip(names, args.weights):
        t = time.perf_counter()
        results[name] = {"path": str(path), "clean": clean_tables(path, args.clean_tasks, noise),
                         "held_out": held_out(path, args.tasks, args.steps, args.seed, noise)}
        print(f"{PROG}: {name} checked in {time.perf_counter() - t:.0f} s", file=sys.stderr, flush=True)
    command = " ".join([PROG, *(sys.argv[1:] if argv is None else argv)])
    text = "\n".join([
        f"Measured by `{command}` (physalpaca {physalpaca.__version__}, commit {cal.git_commit()}, "
        f"{time.perf_counter() - t0:.0f} s): clean tables of {args.clean_tasks} tasks per set; "
        f"{args.tasks} tasks per held-out condition and switch set, {args.steps} transitions, seed {args.seed}, "
        f"K = {cal.K}, " + ("each file's own noise model" if not noise else f"noise {args.noise!r}")
        + " and noise shape. Counts: held-out conditions met / measured.",
        "", summary_table(results)])
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps({"command": command, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
