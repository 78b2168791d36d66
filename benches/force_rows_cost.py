"""The force-space step with its default rows and filter against the earlier ones, side by side.

    python benches/force_rows_cost.py [--steps 5000] [--rounds 9] [--k 1 16]

Times `ForceSpaceEstimator.run` (the loop is in the core; one call per round and configuration) over
the same noisy trajectory for: the defaults (the pole row by quadrature, the integral filter) and the
earlier defaults (the midpoint pole row, the (1,2,1)/4 filter on both rows), alternating within each
round so that a drifting machine slows both alike. Prints the median µs per step and their ratio.
"""
import argparse
import statistics
import time

import numpy as np
import physalpaca

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--steps", type=int, default=5000)
ap.add_argument("--rounds", type=int, default=9)
ap.add_argument("--k", type=int, nargs="+", default=[1, 16])
args = ap.parse_args()
plant = physalpaca.CartPole(pole_mass=0.3, pole_length=0.9, dt=0.05, substeps=4)
rng = np.random.default_rng(0)
t = 0.05 * np.arange(args.steps)
forces = sum(2.0 * np.sin(w * t + rng.uniform(0, 6.3)) for w in (1.3, 2.9, 5.1, 8.7))
states = plant.rollout([0.0, 0.0, 1.0, 0.0], forces) + rng.normal(0, 1e-3, (args.steps + 1, 4))
configs = {"defaults (quadrature, integral)": {}, "earlier (midpoint, binomial)": {"pole_row": "midpoint",
                                                                                   "smoothing": "binomial"}}
print("| K | configuration | µs / step (median) | ratio to the earlier |")
print("|---:|---|---:|---:|")
for k in args.k:
    times = {name: [] for name in configs}
    for _ in range(args.rounds):
        for name, opts in configs.items():
            est = physalpaca.ForceSpaceEstimator(max_hypotheses=k, **opts)
            t0 = time.perf_counter()
            est.run(states, forces)
            times[name].append((time.perf_counter() - t0) / args.steps * 1e6)
    med = {name: statistics.median(v) for name, v in times.items()}
    base = med["earlier (midpoint, binomial)"]
    for name, m in med.items():
        print(f"| {k} | {name} | {m:.2f} | {m / base:.2f}× |")
