"""The K = 16 force-space block's parameter coverage on the calibration's power-check tasks, with switch and drift.

    python train/scripts/force_power_check.py [option=value ...]

Runs `ForceSpaceEstimator(max_hypotheses=16, **options)` on the 200 tasks of 1000 transitions per no-change
condition that `python -m physalpaca_train.calibration` uses for its power check (seed 16117, its 14
conditions) and prints each condition's 90% coverage of m_p and l after 20, 100 and 1000 transitions, its false
alarms per 1000 and the median error of `params_median` after 100; then the cells in [0.80, 0.95] and the
conditions whose six cells all are; then the calibration's switch runs (40, seeds 16016 at sigma 1e-3 and 16017
at 1e-2: detection and errors 50 after the change) and drift runs (m_p error at the end, alarms). A diagnosis
aid for issue #16 (what a build or an option does to the power check, in about 1.5 minutes), not part of the
evaluation.
"""
import sys

import numpy as np
import physalpaca
from physalpaca_train import calibration as C

opts = {k: (v if k in ("smoothing", "noise", "pole_row", "process_noise_units") else float(v))
        for k, v in (a.split("=", 1) for a in sys.argv[1:])}


def estimator():
    return physalpaca.ForceSpaceEstimator(max_hypotheses=16, **opts)


n, at = 200, (20, 100, 1000)
bases: dict = {}
inband = cells = whole = 0
for cond in C.conditions():
    if cond.family not in bases:
        bases[cond.family] = (C.base_draws(16117, cond.family, n, 1000), {})
    base, cache = bases[cond.family]
    tasks = C.condition_tasks(cond, base, cache)
    out = estimator().run_batch(tasks.states, tasks.forces)
    cov = np.array([np.mean((out["params_lo"][:, t - 1] < tasks.truth) & (tasks.truth < out["params_hi"][:, t - 1]),
                            axis=0) for t in at])
    ok = int(np.sum((cov >= 0.8) & (cov <= 0.95)))
    inband, cells, whole = inband + ok, cells + cov.size, whole + int(ok == cov.size)
    err = np.median(np.abs(out["params_median"][:, 99] / tasks.truth - 1), axis=0)
    print(f"{cond.name:40s} m_p {' '.join(f'{x:.3f}' for x in cov[:, 0])} | l {' '.join(f'{x:.3f}' for x in cov[:, 1])}"
          f" | FA {C.alarms_per_1000(out['change_detected']):.2f} | error @100 m_p {err[0]:.4%} l {err[1]:.4%}", flush=True)
print(f"cells in band {inband}/{cells}, whole conditions {whole}/{len(C.conditions())}")
for seed, sigma in ((16016, 1e-3), (16017, 1e-2)):
    pairs, t_change, tasks = C.switch_tasks(seed, 40, 1000, sigma)
    out = estimator().run_batch(tasks.states, tasks.forces)
    m = {**C.detection_metrics(out["change_detected"], t_change), **C.after_change(out["params_median"], t_change,
                                                                                   pairs[:, 1])}
    print(f"switch σ = {sigma:g}: " + ", ".join(f"{k} {v:.4g}" for k, v in m.items()), flush=True)
d = C.drift_tasks(16016, 40, 1000)
out = estimator().run_batch(d.states, d.forces)
print(f"drift: m_p error at the end {np.median(np.abs(out['params_median'][:, -1, 0] / d.truth[:, -1, 0] - 1)):.4%}, "
      f"alarms / 1000 {C.alarms_per_1000(out['change_detected']):.2f}")
