"""The force-space block's parameter intervals against n, on the calibration's tasks (seed 16016, 40 tasks of 1000).

    python train/scripts/force_param_coverage.py FAMILY SIGMA [friction|none] [K] [option=value ...]

Prints, after n transitions: the coverage of the 90% intervals (params_lo, params_hi), the rms and mean of
z = (midpoint - truth) / (half-width / 1.645) (rms 1: intervals of the right width), the median half-width
and error relative to the truth, and the median noise scale and degrees of freedom. A diagnosis aid for
issue #16, not part of the evaluation.
"""
import sys
import numpy as np
import physalpaca
from physalpaca_train import calibration as C

# `floor=F` (not an estimator option): widen each interval as the adaptive models' physical floor does,
# each side sqrt(side² + (1.645·F·|x|)²), x the midpoint, to see what a floor of F would cover.
floor = next((float(a.split("=", 1)[1]) for a in sys.argv[5:] if a.startswith("floor=")), 0.0)
sys.argv = [a for a in sys.argv if not a.startswith("floor=")]
fam, sigma = sys.argv[1], float(sys.argv[2])
fric = len(sys.argv) > 3 and sys.argv[3] == "friction"
K = int(sys.argv[4]) if len(sys.argv) > 4 else 16
# Estimator options: strings for the named choices, numbers otherwise.
opts = {k: (v if k in ("smoothing", "noise", "pole_row") else int(v) if v.isdigit() else float(v)) for k, v in (a.split("=", 1) for a in sys.argv[5:])}
cond = C.Condition(fam, sigma, fric)
base = C.base_draws(16016, fam, 40, 1000)
tasks = C.condition_tasks(cond, base, {})
out = physalpaca.ForceSpaceEstimator(max_hypotheses=K, **opts).run_batch(tasks.states, tasks.forces)
truth = tasks.truth
for n in (10, 20, 50, 100, 200, 500, 1000):
    est, lo, hi, sd = (out[k][:, n - 1] for k in ("params_mean", "params_lo", "params_hi", "params_std"))
    if floor:
        mid, h = 0.5 * (lo + hi), 1.6448536269514722 * floor * np.abs(0.5 * (lo + hi))
        lo, hi = mid - np.sqrt((mid - lo) ** 2 + h ** 2), mid + np.sqrt((hi - mid) ** 2 + h ** 2)
    cov = np.mean((lo < truth) & (truth < hi), axis=0)
    z = (0.5 * (lo + hi) - truth) / ((hi - lo) / (2 * 1.6448536269514722))
    print(f"n={n:5d} cov m_p {cov[0]:.2f} l {cov[1]:.2f} | rms z m_p {np.sqrt(np.mean(z[:,0]**2)):.2f} l {np.sqrt(np.mean(z[:,1]**2)):.2f} "
          f"| mean z m_p {np.mean(z[:,0]):+.2f} l {np.mean(z[:,1]):+.2f} | hw m_p {np.median((hi-lo)[:,0]/2/truth[:,0]):.4f} l {np.median((hi-lo)[:,1]/2/truth[:,1]):.4f} err m_p {np.median(np.abs(est/truth-1)[:,0]):.4f} l {np.median(np.abs(est/truth-1)[:,1]):.4f} "
          f"| noise_scale {np.median(out['noise_scale'][:, n-1]):.2f} dof {np.median(out['dof'][:, n-1]):.1f}")
