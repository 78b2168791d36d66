"""Choose the K > 1 force-space block's hazard on tuning tasks by a stated rule (issue #16).

    python train/scripts/force_choose_hazard.py [hazard ...] [option=value ...]

Runs `ForceSpaceEstimator(max_hypotheses=16, hazard=h, **options)` (e.g. `basis=force-learned`) on the tuning tasks only (no-change: seed 16023,
not the evaluation's 16016 or the power check's 16117; 40 tasks of 1000 steps; sines+steps at sigma 1e-3, 3e-3 and
1e-2, with and without friction; switch: 40 runs each at sigma 1e-3 and 1e-2 with seeds 16024 and 16025, not the
evaluation's 16016 and 16017) and prints per hazard the no-change conditions' 90% coverage of m_p and l after 20, 100
and 1000 transitions, their false alarms per 1000, and the switch runs' median delay and missed share.

The rule, fixed before the run: among the hazards whose tuning runs meet the detection targets with a margin (false
alarms <= 1 per 1000 in every no-change condition, median delay <= 5 and at most 1 of 40 changes missed at each
sigma, which leaves room under the 5% target for the binomial noise of 40 runs), take the one whose 36 coverage
cells lie closest to [0.80, 0.95] (total distance); ties go to the larger hazard (the faster detector).
"""
import sys

import numpy as np
import physalpaca
from physalpaca_train import calibration as C

opts = {k: (v if k in ("smoothing", "noise", "pole_row", "process_noise_units", "basis") else float(v))
        for k, v in (a.split("=", 1) for a in sys.argv[1:] if "=" in a)}
hazards = sorted((float(a) for a in sys.argv[1:] if "=" not in a), reverse=True) or [0.03, 0.01, 3e-3, 1e-3, 3e-4]
base = C.base_draws(16023, "sines+steps", 40, 1000)
conds = [C.Condition("sines+steps", s, f) for s in (1e-3, 3e-3, 1e-2) for f in (False, True)]
cache: dict = {}
tasks = [C.condition_tasks(c, base, cache) for c in conds]
switches = [(sigma, C.switch_tasks(seed, 40, 1000, sigma)) for seed, sigma in ((16024, 1e-3), (16025, 1e-2))]
results = []
for h in hazards:
    def estimator():
        return physalpaca.ForceSpaceEstimator(max_hypotheses=16, hazard=h, **opts)
    distance, quiet = 0.0, True
    for cond, t in zip(conds, tasks):
        out = estimator().run_batch(t.states, t.forces)
        cov = np.array([np.mean((out["params_lo"][:, n - 1] < t.truth) & (t.truth < out["params_hi"][:, n - 1]),
                                axis=0) for n in (20, 100, 1000)])
        distance += float(np.sum(np.maximum(np.maximum(0.80 - cov, cov - 0.95), 0.0)))
        fa = C.alarms_per_1000(out["change_detected"])
        quiet &= fa <= 1.0
        print(f"hazard={h:g} sigma={cond.sigma:g} friction={cond.friction}: m_p "
              + " ".join(f"{x:.3f}" for x in cov[:, 0]) + " | l " + " ".join(f"{x:.3f}" for x in cov[:, 1])
              + f" | FA {fa:.2f}", flush=True)
    detects = True
    for sigma, (pairs, t_change, st) in switches:
        out = estimator().run_batch(st.states, st.forces)
        m = C.detection_metrics(out["change_detected"], t_change)
        after = C.after_change(out["params_median"], t_change, pairs[:, 1])
        detects &= m["median_delay"] <= 5 and m["missed"] <= 1.0 / 40 + 1e-12
        print(f"hazard={h:g} switch sigma={sigma:g}: median delay {m['median_delay']:g}, missed {m['missed']:.3f}, "
              f"alarms before the change {m['alarms_before_per_1000']:.2f} / 1000, errors 50 after "
              + ", ".join(f"{k} {v:.2%}" for k, v in after.items()), flush=True)
    eligible = quiet and detects
    results.append((h, distance, eligible))
    print(f"hazard={h:g}: total distance {distance:.3f}, detection targets met with margin: {eligible}", flush=True)
ok = [r for r in results if r[2]]
if ok:
    best = min(ok, key=lambda r: (round(r[1], 9), -r[0]))
    print(f"chosen hazard = {best[0]:g} (total distance {best[1]:.3f})")
else:
    print("no hazard meets the detection targets with margin on the tuning runs")
