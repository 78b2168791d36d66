#!/usr/bin/env python3
"""The cost of the noise models per step, side by side in one run.

Builds `examples/step_loop` once (`cargo build --release`, no RUSTFLAGS) and
runs it alternately with Σ_ε known, with the unknown noise scale
(`STEP_LOOP_NOISE=scaled`, the conjugate form) and with the scale plugged
into the θ update (`STEP_LOOP_NOISE=plugin`), `--rounds` times each, for
each K; prints each one's median time per step and its ratio to known noise.
Alternating the runs is what makes the ratio mean something on a shared,
noisy host. Issue #16 asks the unknown scale to cost at most 10% per step.

    python3 benches/noise_cost.py --k 1 16 --rounds 7
    python3 benches/noise_cost.py --forms known scaled plugin

`--forms plugin` fails on the bench's trajectory, which has no sensor noise:
the plug-in scale collapses (to about 1e-15 at K = 16) and the update goes
non-finite (the known defect of the plug-in form on noise-free data, issue
#16's note of stop 38).

The times include the program's start and its 1000-step trajectory
(about 10 ms), so use enough `--steps` that they do not matter.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from ab_step_loop import ROOT, build  # noqa: E402 (the same directory: the same build)

FORMS = {"known": None, "scaled": "scaled", "plugin": "plugin"}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", default="adaptive")
    p.add_argument("--k", type=int, nargs="+", default=[1, 16], choices=[1, 4, 16, 32], help="hypotheses (default 1 16)")
    p.add_argument("--scalar", default="f64", choices=["f64", "f32"])
    p.add_argument("--steps", type=int, default=20000, help="steps per run (default 20000)")
    p.add_argument("--rounds", type=int, default=5, help="runs of each form (default 5)")
    p.add_argument("--forms", nargs="+", default=["known", "scaled"], choices=list(FORMS),
                   help="noise models to time (default: known scaled; known is always timed, the baseline)")
    a = p.parse_args()
    if a.steps < 1 or a.rounds < 1:
        p.error("--steps and --rounds must be >= 1")
    if a.scalar == "f32" and not set(a.k) <= {1, 16}:
        p.error("step_loop runs f32 with --k 1 or 16 only")
    env = dict(os.environ)
    env.pop("RUSTFLAGS", None)
    print("building step_loop ...", file=sys.stderr)
    binary = build(ROOT, Path(env.get("CARGO_TARGET_DIR", ROOT / "target")))
    forms = {f: FORMS[f] for f in dict.fromkeys(["known", *a.forms])}
    for k in a.k:
        times: dict[str, list[float]] = {form: [] for form in forms}
        for _ in range(a.rounds):
            for form, value in forms.items():
                run_env = {key: v for key, v in env.items() if key != "STEP_LOOP_NOISE"}
                if value is not None:
                    run_env["STEP_LOOP_NOISE"] = value
                t = time.perf_counter()
                subprocess.run([str(binary), a.variant, str(k), a.scalar, str(a.steps)], stdout=subprocess.DEVNULL,
                               env=run_env, check=True)
                times[form].append((time.perf_counter() - t) * 1e6 / a.steps)
        med = {form: statistics.median(v) for form, v in times.items()}
        print(f"{a.variant}, K = {k}, {a.scalar}, {a.steps} steps x {a.rounds} rounds:")
        for form, v in times.items():
            print(f"  {form:>7}: median {med[form]:.2f} µs/step, {med[form] / med['known']:.3f}x known"
                  f"  ({' '.join(f'{x:.2f}' for x in v)})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
