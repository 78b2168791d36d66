"""Choose the force-space block's process noise q on tuning tasks (issue #16).

    python train/scripts/force_choose_q.py [q ...] [option=value ...]

Runs `ForceSpaceEstimator(max_hypotheses=16, process_noise=q, **opts)` on the tuning tasks (seed 16023, not the
evaluation's 16016; 40 tasks of 1000 steps; sines+steps at sigma 1e-3, 3e-3 and 1e-2, with and without
friction) and prints each parameter's 90% coverage at 20, 100 and 1000 transitions. The choice
(`DEFAULT_PROCESS_NOISE` in crates/physalpaca/src/force_space.rs) is the smallest q whose every cell
is >= 0.80 (the target's floor) and >= 0.85 after 100 and 1000 transitions: the random walk is there so
that the intervals do not fall below what the rows leave unmodelled, and a late cell that is only at
0.80 on 40 tuning tasks (one binomial sd is 0.05 there) is under it on others half the time; a larger q
only widens. It also prints each q's total distance of its cells from [0.80, 0.95].
"""
import sys
import numpy as np
import physalpaca
from physalpaca_train import calibration as C

# Estimator options (`smoothing=whiten`, ...): strings for the named choices, numbers otherwise.
opts = {k: (v if k in ("smoothing", "noise", "pole_row", "process_noise_units") else float(v))
        for k, v in (a.split("=", 1) for a in sys.argv[1:] if "=" in a)}
qs = [float(a) for a in sys.argv[1:] if "=" not in a] or [0.0, 1e-7, 1e-6, 3e-6, 1e-5]
base = C.base_draws(16023, "sines+steps", 40, 1000)
conds = [C.Condition("sines+steps", s, f) for s in (1e-3, 3e-3, 1e-2) for f in (False, True)]
tasks = [C.condition_tasks(c, base, {}) for c in conds]
best = None
for q in sorted(qs):
    worst, lowest, first = 0.0, 1.0, 1.0
    cells = []
    for cond, t in zip(conds, tasks):
        out = physalpaca.ForceSpaceEstimator(max_hypotheses=16, process_noise=q, **opts).run_batch(t.states, t.forces)
        for n in (20, 100, 1000):
            lo, hi = out["params_lo"][:, n - 1], out["params_hi"][:, n - 1]
            cov = np.mean((lo < t.truth) & (t.truth < hi), axis=0)
            worst += sum(max(0.80 - c, c - 0.95, 0.0) for c in cov)
            if n >= 100:
                lowest = min(lowest, *cov)
            else:
                first = min(first, *cov)
            z = (0.5 * (lo + hi) - t.truth) / ((hi - lo) / (2 * 1.6448536269514722))
            rms = np.sqrt(np.mean(z**2, axis=0))
            cells.append(f"{cov[0]:.2f}/{cov[1]:.2f} (z {rms[0]:.2f}/{rms[1]:.2f})")
        print(f"q={q:g} sigma={cond.sigma:g} friction={cond.friction}: m_p/l cov90 @20,100,1000 "
              + " ".join(cells[-3:]), flush=True)
    print(f"q={q:g}: lowest cell at 20 {first:.2f}, after >= 100 transitions {lowest:.2f}, total distance "
          f"from [0.80, 0.95] {worst:.3f}", flush=True)
    if best is None and first >= 0.80 and lowest >= 0.85:
        best = q
print(f"chosen q = {best:g}" if best is not None else "no q keeps every cell >= 0.80 (>= 0.85 after 100)")
