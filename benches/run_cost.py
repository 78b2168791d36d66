"""Per-step cost of `run` (update, read-out and prediction) for the force-space block and `adaptive`, K = 1 and 16.

    python benches/run_cost.py [LABEL]

Runs 8 calibration tasks of 1000 transitions (sines+steps, σ = 1e-3) through each estimator, best of 3, and
prints µs per step. To compare two builds, install each in its own environment and run this script under them
in turn, alternating (the machine is shared: compare ratios within one sitting).
"""
import sys
import time

import physalpaca
from physalpaca_train import calibration as C

tasks = C.condition_tasks(C.Condition("sines+steps", 1e-3, False), C.base_draws(16016, "sines+steps", 8, 1000), {})


def per_step(make) -> float:
    best = float("inf")
    for _ in range(3):
        est = make()
        t0 = time.perf_counter()
        for k in range(len(tasks.states)):
            est.reset()
            est.run(tasks.states[k], tasks.forces[k])
        best = min(best, (time.perf_counter() - t0) / tasks.forces.size * 1e6)
    return best


label = sys.argv[1] if len(sys.argv) > 1 else physalpaca.__file__
print(label, "| force-physics K=16 %.2f µs" % per_step(lambda: physalpaca.ForceSpaceEstimator(max_hypotheses=16)),
      "| K=1 %.2f" % per_step(lambda: physalpaca.ForceSpaceEstimator()),
      "| adaptive K=16 scaled %.2f" % per_step(
          lambda: physalpaca.Estimator.pretrained("adaptive", max_hypotheses=16, noise="scaled")),
      "| adaptive K=1 %.2f" % per_step(lambda: physalpaca.Estimator.pretrained("adaptive")), flush=True)
