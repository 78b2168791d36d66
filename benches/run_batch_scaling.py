"""`Estimator.run_batch` on all cores against one core (issue #13's target:
>= 1.8x on 2 cores), side by side in one run.

Each configuration runs in its own process with RAYON_NUM_THREADS set (rayon
reads it once), on the same tasks. The processes alternate, one round each
(1 thread, all cores, 1 thread, ...), so that a machine whose speed drifts
slows both alike; the printed speed-up is the median over the rounds of the
per-round ratio. Run after `pip install .`:

    python benches/run_batch_scaling.py [--tasks 64] [--steps 300] [--repeats 3] [--rounds 5]
"""

import argparse
import json
import os
import subprocess
import sys


def worker(tasks: int, steps: int, repeats: int, hypotheses: int) -> None:
    import time

    import numpy as np
    import physalpaca

    rng = np.random.default_rng(0)
    forces = rng.uniform(-10, 10, (tasks, steps))
    params = np.column_stack([rng.uniform(0.1, 0.5, tasks), rng.uniform(0.5, 1.5, tasks)])
    states = physalpaca.simulate_batch(params, np.zeros((tasks, 4)), forces, dt=0.05, noise_std=1e-3, seed=1)
    est = physalpaca.Estimator.pretrained("adaptive", max_hypotheses=hypotheses)
    est.run_batch(states[:2], forces[:2])  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        est.run_batch(states, forces)
        times.append(time.perf_counter() - t0)
    print(json.dumps({"median_s": float(np.median(times)), "steps": tasks * steps}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=64)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--max-hypotheses", type=int, default=1)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args.tasks, args.steps, args.repeats, args.max_hypotheses)
        return 0
    cores = os.cpu_count() or 1
    times: dict[int, list[float]] = {1: [], cores: []}
    steps = 0
    for _ in range(args.rounds):
        for threads in (1, cores):
            env = {**os.environ, "RAYON_NUM_THREADS": str(threads)}
            cmd = [sys.executable, __file__, "--worker", "--tasks", str(args.tasks), "--steps", str(args.steps),
                   "--repeats", str(args.repeats), "--max-hypotheses", str(args.max_hypotheses)]
            r = json.loads(subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout)
            times[threads].append(r["median_s"])
            steps = r["steps"]
    load = os.getloadavg()[0]
    median = lambda v: sorted(v)[len(v) // 2]  # noqa: E731
    for threads, t in times.items():
        print(f"{threads} thread(s): median {median(t) * 1e3:.1f} ms for {steps} steps "
              f"({median(t) / steps * 1e6:.2f} µs per step)")
    ratios = [a / b for a, b in zip(times[1], times[cores])]
    print(f"run_batch speed-up on {cores} cores: {median(ratios):.2f}x, median of {args.rounds} rounds "
          f"(per round {min(ratios):.2f}-{max(ratios):.2f}x; K = {args.max_hypotheses}, {args.tasks} tasks x "
          f"{args.steps} steps; 1-minute load average {load:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
