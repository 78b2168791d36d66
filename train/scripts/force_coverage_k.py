"""K = 16 against K = 1: the force-space block's parameter coverage and interval width on the power-check tasks.

    python train/scripts/force_coverage_k.py

The 200 no-change tasks of 1000 transitions per condition of `train/scripts/force_power_check.py` (seed 16117,
the calibration's 14 conditions), run by `ForceSpaceEstimator(max_hypotheses=K)` with the defaults for K = 16 and
K = 1: per condition the 90% coverage of m_p and l after 20, 100 and 1000 transitions and the ratio of the
median half-widths of l (K = 16 over K = 1); then the cells in [0.80, 0.95] and the conditions whose six cells
all are, for each K. A diagnosis aid for issue #16 (why the K = 16 intervals over-cover runs without a change),
not part of the evaluation; about 3 minutes.
"""
import numpy as np
import physalpaca
from physalpaca_train import calibration as C

n, at = 200, (20, 100, 1000)
bases: dict = {}
totals = {16: [0, 0], 1: [0, 0]}
for cond in C.conditions():
    if cond.family not in bases:
        bases[cond.family] = (C.base_draws(16117, cond.family, n, 1000), {})
    base, cache = bases[cond.family]
    tasks = C.condition_tasks(cond, base, cache)
    cov, half = {}, {}
    for k in (16, 1):
        out = physalpaca.ForceSpaceEstimator(max_hypotheses=k).run_batch(tasks.states, tasks.forces)
        lo, hi = out["params_lo"], out["params_hi"]
        cov[k] = np.array([np.mean((lo[:, t - 1] < tasks.truth) & (tasks.truth < hi[:, t - 1]), axis=0) for t in at])
        half[k] = np.array([np.median((hi[:, t - 1, 1] - lo[:, t - 1, 1]) / 2 / tasks.truth[:, 1]) for t in at])
        ok = int(np.sum((cov[k] >= 0.8) & (cov[k] <= 0.95)))
        totals[k][0] += ok
        totals[k][1] += int(ok == cov[k].size)
    cells = lambda c: f"m_p {' '.join(f'{x:.3f}' for x in c[:, 0])} | l {' '.join(f'{x:.3f}' for x in c[:, 1])}"
    print(f"{cond.name:36s} K=16 {cells(cov[16])} || K=1 {cells(cov[1])} || l half-width K=16/K=1 "
          f"{' '.join(f'{r:.2f}' for r in half[16] / half[1])}", flush=True)
for k in (16, 1):
    print(f"K = {k}: cells in [0.80, 0.95] {totals[k][0]}/84, whole conditions {totals[k][1]}/14")
