"""The force-space block's one-step rows on the calibration's no-change conditions (K = 1, defaults).

    python train/scripts/force_row_residuals.py [option=value ...]

Per condition: each row's coverage by its own 90% interval, the mean squared standardized residual and its
lag-1 autocorrelation. A diagnosis aid for issue #16, not part of the evaluation.
"""
import sys
import numpy as np
import physalpaca
from physalpaca_train import calibration as C

# Estimator options: strings for the named choices, numbers otherwise.
opts = {k: (v if k in ("smoothing", "noise", "pole_row") else int(v) if v.isdigit() else float(v)) for k, v in (a.split("=", 1) for a in sys.argv[1:])}
for fam in ("sines+steps", "chirp"):
  for sigma in (1e-3, 3e-3, 1e-2):
    for fric in (False, True):
        cond = C.Condition(fam, sigma, fric)
        base = C.base_draws(16016, fam, 40, 1000)
        tasks = C.condition_tasks(cond, base, {})
        out = physalpaca.ForceSpaceEstimator(**opts).run_batch(tasks.states, tasks.forces)
        y = out["observed"][:, 20:]; lo = out["pred_lo"][:, 20:]; hi = out["pred_hi"][:, 20:]
        cov = np.mean((lo < y) & (y < hi), axis=(0, 1))
        e = (y - out["pred_mean"][:, 20:]) / np.sqrt(np.diagonal(out["pred_cov"][:, 20:], axis1=2, axis2=3))
        r1 = [np.mean(e[:, 1:, k] * e[:, :-1, k]) / np.mean(e[:, :, k] ** 2) for k in range(2)]
        print(f"{cond.name:34s} row cov {cov[0]:.3f} {cov[1]:.3f}  ms z {np.mean(e[...,0]**2):.2f} {np.mean(e[...,1]**2):.2f}  lag1 {r1[0]:+.2f} {r1[1]:+.2f}")
