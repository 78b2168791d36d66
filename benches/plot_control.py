"""Draws docs/figures/control.png from the trace the balance example writes.

    cargo run --release -p physalpaca-control --example balance -- --poles 0 --trace /tmp/control.csv
    python benches/plot_control.py /tmp/control.csv docs/figures/control.png

Panels: the angle from upright (both controllers), the force, the pole
estimates of the adaptive controller (the medians the law designs for) with
their 90% intervals (the cautious design's box) against the truth,
and its change-detection alarms (vertical lines); the pole changes at 10 s.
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


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
