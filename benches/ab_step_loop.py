#!/usr/bin/env python3
"""The estimator's step before and after a change, side by side in one run.

Builds `examples/step_loop` twice with the default `cargo build --release`
(no RUSTFLAGS): once from the working tree and once from the commit
`--base` (checked out into a temporary git worktree), then runs the two
binaries alternately, `--rounds` times each, and prints each one's median
time per step and their ratio. Alternating the runs is what makes the ratio
mean something on a shared, noisy host.

    python3 benches/ab_step_loop.py --base bd91362 --k 16
    python3 benches/ab_step_loop.py --base bd91362 --k 16 --kernels avx2

The times include the program's start and its 1000-step trajectory
(about 10 ms), so use enough `--steps` that they do not matter.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def build(tree: Path, target: Path) -> Path:
    """Builds step_loop in `tree` into `target`; returns the binary."""
    env = dict(os.environ, CARGO_TARGET_DIR=str(target))
    env.pop("RUSTFLAGS", None)
    subprocess.run(
        ["cargo", "build", "--release", "--quiet", "-p", "physalpaca-benches", "--example", "step_loop"],
        cwd=tree,
        env=env,
        check=True,
    )
    return target / "release" / "examples" / "step_loop"


def compare(binaries: dict[str, Path], a: argparse.Namespace, k: int, path: str) -> None:
    """Runs the binaries alternately and prints the medians and the ratio."""
    env = dict(os.environ)
    if path != "auto":
        env["STEP_LOOP_KERNELS"] = path
    times: dict[str, list[float]] = {name: [] for name in binaries}
    for _ in range(a.rounds):
        for name, binary in binaries.items():
            t = time.perf_counter()
            subprocess.run(
                [str(binary), a.variant, str(k), a.scalar, str(a.steps)], stdout=subprocess.DEVNULL, env=env, check=True
            )
            times[name].append((time.perf_counter() - t) * 1e6 / a.steps)
    print(f"{a.variant}, K = {k}, {a.scalar}, kernels {path}, {a.steps} steps x {a.rounds} rounds:")
    med = {name: statistics.median(v) for name, v in times.items()}
    for name, v in times.items():
        print(f"  {name:>14}: median {med[name]:.2f} µs/step  ({' '.join(f'{x:.2f}' for x in v)})")
    base, new = med[next(iter(binaries))], med["working tree"]
    print(f"  working tree: {base / new:.2f}x the base's speed", flush=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base", required=True, help="the commit to compare against (any git revision)")
    p.add_argument("--variant", default="adaptive")
    p.add_argument("--k", type=int, nargs="+", default=[16], choices=[1, 4, 16, 32], help="hypotheses (default 16)")
    p.add_argument("--scalar", default="f64", choices=["f64", "f32"])
    p.add_argument("--steps", type=int, default=20000, help="steps per run (default 20000)")
    p.add_argument("--rounds", type=int, default=5, help="runs of each binary (default 5)")
    p.add_argument(
        "--kernels", nargs="+", default=["auto"], help="kernel paths: auto (default), portable, avx2, avx512"
    )
    a = p.parse_args()
    if a.steps < 1 or a.rounds < 1:
        p.error("--steps and --rounds must be >= 1")
    if a.scalar == "f32" and not set(a.k) <= {1, 16}:
        p.error("step_loop runs f32 with --k 1 or 16 only")
    rev = subprocess.run(
        ["git", "rev-parse", "--verify", "--quiet", a.base + "^{commit}"], cwd=ROOT, capture_output=True, text=True
    )
    if rev.returncode != 0:
        p.error(f"--base: {a.base!r} is not a commit of this repository")
    base = rev.stdout.strip()
    work = Path(tempfile.mkdtemp(prefix="physalpaca-ab-"))
    try:
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(work / "tree"), base], cwd=ROOT, check=True)
        print(f"building {base[:7]} and the working tree ...", file=sys.stderr)
        binaries = {
            f"base {base[:7]}": build(work / "tree", work / "target-base"),
            "working tree": build(ROOT, ROOT / "target"),
        }
        for path in a.kernels:
            for k in a.k:
                compare(binaries, a, k, path)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(work / "tree")], cwd=ROOT, check=False)
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
