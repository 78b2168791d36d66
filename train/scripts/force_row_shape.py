"""Whether the force-space rows' noise has the size the update gives it, state by state.

    python train/scripts/force_row_shape.py SMOOTHING

On the calibration's sines+steps tasks at sigma 1e-3 (seed 16016, 40 x 1000, no friction), K = 1, no
process noise: the mean square of each row's standardized one-step residual (1: the predictive has the
right size) in quintile bins of |omega|, |cos theta| and |alpha| at the transition's start, and the
lag-1..5 autocorrelations. A diagnosis aid for issue #16 (docs/design.md, "The whitened rows").
"""
import sys
import numpy as np
import physalpaca
from physalpaca_train import calibration as C

sm = sys.argv[1] if len(sys.argv) > 1 else "whiten"
cond = C.Condition("sines+steps", 1e-3, False)
t = C.condition_tasks(cond, C.base_draws(16016, "sines+steps", 40, 1000), {})
out = physalpaca.ForceSpaceEstimator(max_hypotheses=1, smoothing=sm, process_noise=0.0).run_batch(t.states, t.forces)
e = (out["observed"] - out["pred_mean"]) / np.sqrt(np.diagonal(out["pred_cov"], axis1=2, axis2=3))
e = e[:, 50:]
s = t.states[:, 50:-1]
alpha = np.abs(np.diff(t.states[:, 50:, 3], axis=1)) / 0.05
print(f"smoothing={sm}: mean square of the standardized residual, cart row / pole row, by quintile")
for name, x in (("|omega|", np.abs(s[..., 3])), ("|cos theta|", np.abs(np.cos(s[..., 2]))), ("|alpha|", alpha)):
    qs = np.quantile(x, [0, .2, .4, .6, .8, 1])
    cells = []
    for lo, hi in zip(qs[:-1], qs[1:]):
        m = (x >= lo) & (x <= hi)
        cells.append(f"[{lo:.2f}, {hi:.2f}] {np.mean(e[..., 0][m] ** 2):.2f}/{np.mean(e[..., 1][m] ** 2):.2f}")
    print(f"  {name:12s} " + " | ".join(cells))
for lag in range(1, 6):
    r = [float(np.mean(e[:, lag:, k] * e[:, :-lag, k]) / np.mean(e[..., k] ** 2)) for k in range(2)]
    print(f"  lag {lag}: {r[0]:+.3f} / {r[1]:+.3f}")
