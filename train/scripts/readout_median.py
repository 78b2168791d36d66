"""The read-out's mean against its median under the K = 16 run-length mixture (the calibration's tasks, seed 16016).

    python train/scripts/readout_median.py [FAMILY] [SIGMA]

Prints, for the force-space block (`ForceSpaceEstimator(max_hypotheses=16)`) and `adaptive`
(`Estimator.pretrained("adaptive", max_hypotheses=16, noise="scaled")`) on 40 no-change tasks of 1000
transitions (sines+steps at sigma 1e-3 by default), after n transitions: the median relative error of
`params_mean` and of `params_median` (m_p, l), and the share of runs whose mean and whose median lie inside
the 90% interval (`params_lo`, `params_hi`); then, on the same tasks with friction, the median error of the
friction read-out (`friction`) and of the mixture mean's [θ₂, θ₄·θ₁] after the run. A check of
docs/design.md §4 ("Physical read-out"), not part of the evaluation.
"""
import sys

import numpy as np
import physalpaca
from physalpaca_train import calibration as C

fam = sys.argv[1] if len(sys.argv) > 1 else "sines+steps"
sigma = float(sys.argv[2]) if len(sys.argv) > 2 else 1e-3
tasks = C.condition_tasks(C.Condition(fam, sigma, False), C.base_draws(16016, fam, 40, 1000), {})
for name, est in (("force-physics", physalpaca.ForceSpaceEstimator(max_hypotheses=16)),
                  ("adaptive", physalpaca.Estimator.pretrained("adaptive", max_hypotheses=16, noise="scaled"))):
    out = est.run_batch(tasks.states, tasks.forces)
    for n in (20, 100, 1000):
        lo, hi = out["params_lo"][:, n - 1], out["params_hi"][:, n - 1]
        cols = []
        for key in ("params_mean", "params_median"):
            x = out[key][:, n - 1]
            err = 100 * np.median(np.abs(x / tasks.truth - 1), axis=0)
            inside = np.mean((lo <= x) & (x <= hi), axis=0)
            cols.append(f"{key[7:]}: error m_p {err[0]:.3f}% l {err[1]:.3f}%, inside m_p {inside[0]:.2f} l {inside[1]:.2f}")
        print(f"{name:13s} {fam}, σ = {sigma:g}, n = {n:4d} | " + " | ".join(cols))

# The friction read-out ([b_c, b_p], the mixture's medians) against the mixture mean's [θ₂, θ₄·θ₁], after the
# whole run, on the same tasks with the condition's friction (each task run alone, for its posterior).
ftasks = C.condition_tasks(C.Condition(fam, sigma, True), C.base_draws(16016, fam, 40, 1000), {})
truth = C.base_draws(16016, fam, 40, 1000).friction
read, by_mean = [], []
for k in range(len(ftasks.states)):
    est = physalpaca.ForceSpaceEstimator(max_hypotheses=16)
    read.append(est.run(ftasks.states[k], ftasks.forces[k])["friction"][-1])
    th = est.posterior()[0]
    by_mean.append([th[2], th[4] * th[1]])
for name, x in (("median (friction)", np.array(read)), ("mixture mean", np.array(by_mean))):
    err = np.median(np.abs(x - truth), axis=0)
    print(f"force-physics {fam}, σ = {sigma:g}, friction, n = 1000 | {name}: |b_c error| {err[0]:.5f} N·s/m, "
          f"|b_p error| {err[1]:.6f} N·m·s/rad")
