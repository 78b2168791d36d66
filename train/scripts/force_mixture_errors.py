"""The K = 16 force-space block's mixture-mean errors at sigma 1e-2 (the calibration's tasks, seed 16016).

    python train/scripts/force_mixture_errors.py [option=value ...]

Prints the median relative error of `params_mean` (m_p, l) after 100 and 1000 transitions on 40 tasks of
sines+steps and of chirp at sigma 1e-2, without friction, for `ForceSpaceEstimator(max_hypotheses=16,
**options)`. A diagnosis aid for the compensated rows' per-step limit (changepoint::MAX_COMPENSATION_SD,
docs/design.md "The compensated rows"), not part of the evaluation.
"""
import sys

import numpy as np
import physalpaca
from physalpaca_train import calibration as C

opts = {k: (v if k in ("smoothing", "noise", "pole_row", "process_noise_units") else float(v))
        for k, v in (a.split("=", 1) for a in sys.argv[1:])}
for fam in ("sines+steps", "chirp"):
    base = C.base_draws(16016, fam, 40, 1000)
    t = C.condition_tasks(C.Condition(fam, 0.01, False), base, {})
    out = physalpaca.ForceSpaceEstimator(max_hypotheses=16, **opts).run_batch(t.states, t.forces)
    e = np.abs(out["params_mean"] / t.truth[:, None, :] - 1)
    print(f"{fam}, sigma 0.01: median |error| (m_p, l) after 100 {np.round(100 * np.median(e[:, 99], 0), 2)}%, "
          f"after 1000 {np.round(100 * np.median(e[:, 999], 0), 2)}%")
