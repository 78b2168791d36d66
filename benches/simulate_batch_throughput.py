"""Throughput of physalpaca.simulate_batch (transitions per second, one core).

    python benches/simulate_batch_throughput.py [--n 1000] [--t 1000] [--repeats 7]

simulate_batch runs on one thread (it releases the GIL, so callers may use
threads of their own). Reports the median and best of several repeats, for
substeps 1 and 4, clean and with observation noise.
"""

import argparse
import statistics
import time

import numpy as np

import physalpaca


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="trajectories")
    ap.add_argument("--t", type=int, default=1000, help="steps per trajectory")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    params = np.column_stack([rng.uniform(0.1, 0.5, args.n), rng.uniform(0.5, 1.5, args.n)])
    states0 = np.column_stack(
        [rng.uniform(-1, 1, args.n), rng.uniform(-1, 1, args.n), rng.uniform(-np.pi, np.pi, args.n), rng.uniform(-2, 2, args.n)]
    )
    t = np.arange(args.t) * 0.05
    freq = rng.uniform(0.1, 2.0, (args.n, 1))
    forces = 10.0 * np.sin(2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi, (args.n, 1)))
    transitions = args.n * args.t
    print(f"simulate_batch: {args.n} trajectories x {args.t} steps = {transitions:,} transitions, dt = 0.05")
    print(f"{'substeps':>8} {'noise':>6} {'median [M/s]':>13} {'best [M/s]':>11}")
    for substeps in (1, 4):
        for noise in (0.0, 1e-3):
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                physalpaca.simulate_batch(params, states0, forces, dt=0.05, substeps=substeps, noise_std=noise, seed=1)
                times.append(time.perf_counter() - t0)
            med, best = statistics.median(times), min(times)
            print(f"{substeps:>8} {noise:>6g} {transitions / med / 1e6:>13.2f} {transitions / best / 1e6:>11.2f}")


if __name__ == "__main__":
    main()
