"""The force-space block's no-change and switch metrics for candidate settings, side by side.

    python train/scripts/force_candidates.py [--seed S] [--tasks N] "label: option=value ..." ...

Per candidate, on every no-change condition of the calibration (N tasks of 1000 transitions, K = 16):
false alarms per 1000 steps, one-step coverage of the rows' own 90% intervals (transitions 20..999),
the 90% coverage of m_p and l at 20, 100, 1000 transitions with the rms of z (midpoint error over the
interval's sd; 1 is right), the median errors after 100; then switch runs at sigma 1e-3 and 1e-2
(median delay, missed share, errors 50 transitions after the change). A diagnosis aid for choosing a
default (issue #16); the evaluation is `python -m physalpaca_train.calibration`. Use a tuning seed
(16023) to choose, and the evaluation's (16016) only to report.
"""
import argparse
import numpy as np
import physalpaca
from physalpaca_train import calibration as C

Z90 = 1.6448536269514722


def parse(spec):
    label, _, rest = spec.partition(":")
    opts = {}
    for a in rest.split():
        k, v = a.split("=", 1)
        opts[k] = v if k in ("smoothing", "noise", "pole_row", "process_noise_units") else float(v)
    return label.strip(), opts


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=16023)
    ap.add_argument("--tasks", type=int, default=40)
    ap.add_argument("candidates", nargs="+")
    args = ap.parse_args()
    cands = [parse(c) for c in args.candidates]
    bases, cache = {}, {}
    summary = {label: {"cells": 0, "in": 0, "fa": [], "cov": []} for label, _ in cands}
    for cond in C.conditions():
        if cond.family not in bases:
            bases[cond.family] = C.base_draws(args.seed, cond.family, args.tasks, 1000)
        t = C.condition_tasks(cond, bases[cond.family], cache)
        print(f"== {cond.name}")
        for label, opts in cands:
            out = physalpaca.ForceSpaceEstimator(max_hypotheses=16, **opts).run_batch(t.states, t.forces)
            fa = C.alarms_per_1000(out["change_detected"])
            y, lo, hi = out["observed"][:, 20:], out["pred_lo"][:, 20:], out["pred_hi"][:, 20:]
            cov1 = float(np.mean((lo < y) & (y < hi)))
            cells = []
            s = summary[label]
            s["fa"].append(fa)
            s["cov"].append(cov1)
            for n in (20, 100, 1000):
                plo, phi = out["params_lo"][:, n - 1], out["params_hi"][:, n - 1]
                cov = np.mean((plo < t.truth) & (t.truth < phi), axis=0)
                z = (0.5 * (plo + phi) - t.truth) / ((phi - plo) / (2 * Z90))
                rms = np.sqrt(np.mean(z ** 2, axis=0))
                s["cells"] += 2
                s["in"] += int(np.sum((cov >= 0.80) & (cov <= 0.95)))
                cells.append(f"{cov[0]:.2f}/{cov[1]:.2f} (z {rms[0]:.2f}/{rms[1]:.2f})")
            err = np.median(np.abs(out["params_mean"][:, 99] / t.truth - 1), axis=0)
            mid = 0.5 * (out["params_lo"][:, 99] + out["params_hi"][:, 99])
            errm = np.median(np.abs(mid / t.truth - 1), axis=0)
            print(f"  {label:14s} FA {fa:5.2f} cov1 {cov1:.3f} | m_p/l @20,100,1000 {' '.join(cells)} "
                  f"| err@100 mean {100 * err[0]:.2f}%/{100 * err[1]:.2f}% mid {100 * errm[0]:.2f}%/{100 * errm[1]:.2f}%",
                  flush=True)
    for sigma in (1e-3, 1e-2):
        pairs, t_change, tasks = C.switch_tasks(args.seed, args.tasks, 200, sigma)
        for label, opts in cands:
            out = physalpaca.ForceSpaceEstimator(max_hypotheses=16, **opts).run_batch(tasks.states, tasks.forces)
            d = C.detection_metrics(out["change_detected"], t_change)
            a = C.after_change(out["params_mean"], t_change, pairs[:, 1])
            print(f"switch σ={sigma:g} {label:14s} {d} {a}", flush=True)
    for label, s in summary.items():
        print(f"{label}: parameter cells in [0.80, 0.95] {s['in']}/{s['cells']}, FA max {max(s['fa']):.2f}, "
              f"one-step cov {min(s['cov']):.3f}-{max(s['cov']):.3f}")


if __name__ == "__main__":
    main()
