"""Draws docs/figures/control.png from the trace the balance example writes.

    cargo run --release -p physalpaca-control --example balance -- --poles 0 --trace /tmp/control.csv
    python benches/plot_control.py /tmp/control.csv docs/figures/control.png

Panels: the angle from upright (both controllers), the force, the pole
estimates of the adaptive controller (the medians the law designs for) with
their 90% intervals (the cautious design's box) against the truth,
and its change-detection alarms (vertical lines); the pole changes at 10 s.
Prints what docs/control.md quotes, for each traced controller with an
estimator (the figure's adaptive one, and the force-space one the trace
also holds): when it balances and stays up, its alarm onsets, and, for
each estimate and each stretch (before and after the change), the range
of the median and how many steps' 90% intervals cover the truth.
"""

import csv
import math
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

def load(path):
    rows = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows.setdefault(r["controller"], []).append(r)
    return rows


def col(rows, key):
    return [float(r[key]) for r in rows]


def upright_error(theta):
    return (theta - math.pi + math.pi) % (2.0 * math.pi) - math.pi


def main(src, dst):
    rows = load(src)
    adaptive, fixed = rows["adaptive K=16"], rows["fixed"]
    t = col(adaptive, "t")
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for name, rs, style in [("adaptive, K = 16", adaptive, "-"), ("fixed", fixed, "--")]:
        ax[0].plot(col(rs, "t"), [upright_error(x) for x in col(rs, "theta")], style, label=name)
        ax[1].plot(col(rs, "t"), col(rs, "force"), style, label=name)
    ax[0].axhspan(-0.2, 0.2, color="green", alpha=0.1, label="|θ − π| < 0.2")
    ax[0].set_ylabel("θ − π (rad)")
    ax[1].set_ylabel("F (N)")
    for k, (key, unit) in enumerate([("pole_mass", "kg"), ("pole_length", "m")], start=2):
        ax[k].plot(t, col(adaptive, key), label="estimate (median)")
        ax[k].fill_between(t, col(adaptive, key + "_lo"), col(adaptive, key + "_hi"), alpha=0.3, label="90% interval")
        ax[k].plot(t, col(adaptive, "true_" + key), "k:", label="truth")
        ax[k].set_ylabel(f"{key.replace('_', ' ')} ({unit})")
    for a in ax:
        a.axvline(10.0, color="grey", lw=0.8)
        for r in adaptive:
            if r["change_detected"] == "1":
                a.axvline(float(r["t"]), color="red", lw=0.8, alpha=0.7)
        a.legend(loc="upper right", fontsize=7)
    ax[-1].set_xlabel("t (s); grey: the pole changes, red: alarm onsets of the K = 16 detector")
    fig.tight_layout()
    fig.savefig(dst, dpi=110)
    for name, rs in rows.items():
        if name != "fixed":
            summarize(name, rs)


def summarize(name, rows):
    t = col(rows, "t")
    balance = next((x for x, r in zip(t, rows) if r["mode"] == "balance"), None)
    errors = [abs(upright_error(x)) for x in col(rows, "theta")]
    up = next((t[i] for i in range(len(t)) if max(errors[i:]) < 0.2), None)
    alarms = [x for x, r in zip(t, rows) if r["change_detected"] == "1"]
    print(f"{name}: balancing from {balance} s, |θ − π| < 0.2 from {up} s on, alarm onsets at {alarms} s")
    change = 10.0
    for key in ("pole_mass", "pole_length"):
        for stretch, lo_t, hi_t in (("before the change", 0.0, change), ("after it", change, math.inf)):
            seg = [r for x, r in zip(t, rows) if lo_t <= x < hi_t]
            med = [float(r[key]) for r in seg]
            covered = sum(float(r[key + "_lo"]) <= float(r["true_" + key]) <= float(r[key + "_hi"]) for r in seg)
            print(f"  {key} {stretch}: median {min(med):.3f}–{max(med):.3f}, the 90% interval covers the truth "
                  f"at {covered} of {len(seg)} steps")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
