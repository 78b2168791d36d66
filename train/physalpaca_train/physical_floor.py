"""Fits a trained model's physical floor (docs/design.md#physical-read-out).

    physalpaca-train physical-floor --weights FILE [--tasks 128] [--steps 1000] [--seed 29] [--dry-run] [--plot PNG]

The physical block of a meta-learned model is wrong even at the true
parameters: the Euler nominal step, ``D ≈ m_c`` and the features' own error
bias ``m_p`` and ``l`` by an amount that no amount of data averages away.
The posterior does not know that, so its intervals shrink below the bias as
a run goes on (90% intervals that cover the truth a third to two thirds of
the time after 1000 transitions, docs/calibration.md). The floor states that
bias: relative standard deviations ``(f_m, f_l)``, which the read-out adds
in quadrature to the belief's spread (``std² + (f·|x|)²``, and each side of
the 90% interval with ``1.645·f·|x|``). It changes no prediction, no
likelihood and no alarm: only what the read-out says about m_p and l.

The fit runs the estimator the file's defaults give with K = ``HYPOTHESES``
run-length hypotheses and no floor over rollouts of the model's own training
task distribution (its recorded recipe, ``export.config_from_metadata``),
``--steps`` transitions long, initial speeds widened to at least
``noise_shape.FIT_SPEED`` (the training excitation only; the held-out
excitations, noise levels, friction and the rod of
``physalpaca_train.calibration`` stay unseen). For m_p and for l apart, it
finds by bisection the smallest ``f`` whose widened 90% intervals cover the
truth in 90% of the (task, n) pairs with n in ``LATE`` (the late part of the
run, where the belief's own spread is small against the bias). Early in a
run the belief's spread dominates and the floor changes little.

Writes the key ``physical_floor`` {relative_std, command} into the file's
metadata, the tensors unchanged (``--dry-run``: print only); ``--plot``
draws the coverage over n with and without the floor.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .noise_shape import fit_metadata, fit_parser, record_fit
from .plots import Z90

#: Run-length hypotheses of the fit (the change-detecting estimator's).
HYPOTHESES = 16
#: The share of pairs the widened intervals must cover.
TARGET = 0.90
#: The largest floor the bisection searches (the contract's bound).
MAX_FLOOR = 0.5
#: Bisection steps: the floor to MAX_FLOOR / 2**40.
STEPS = 40
#: Transitions after which the fit counts coverage: from 30% of the run on,
#: every 50th.
LATE_FROM = 0.3
LATE_EVERY = 50
#: Transitions reported in the printed table.
REPORT_AT = (20, 100, 300, 1000)
NAMES = ("m_p", "l")


def late(steps: int) -> np.ndarray:
    """The transition counts n whose intervals the fit counts."""
    start = max(int(round(LATE_FROM * steps)), 1)
    return np.arange(start, steps + 1, LATE_EVERY)


def widen(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, f: float) -> tuple:
    """The read-out's widening (``PhysicalEstimate::widened``) of one
    parameter's interval ``(lo, hi)`` around its median ``x`` by the floor ``f``."""
    h2 = (Z90 * f * np.abs(x)) ** 2
    return x - np.sqrt((x - lo) ** 2 + h2), x + np.sqrt((hi - x) ** 2 + h2)


def coverage(out: dict, truth: np.ndarray, j: int, f: float, at) -> np.ndarray:
    """Share of tasks whose widened interval of parameter ``j`` holds the
    truth after each n in ``at``."""
    idx = np.asarray(at) - 1
    lo, hi = widen(out["params_median"][:, idx, j], out["params_lo"][:, idx, j], out["params_hi"][:, idx, j], f)
    t = truth[:, None, j]
    return np.mean((lo <= t) & (t <= hi), axis=0)


def solve(out: dict, truth: np.ndarray, j: int, at) -> float:
    """The smallest floor in [0, MAX_FLOOR] whose pooled coverage over ``at``
    reaches TARGET (0 when the belief alone reaches it; MAX_FLOOR when no
    floor in range does)."""
    pooled = lambda f: float(np.mean(coverage(out, truth, j, f, at)))  # noqa: E731
    if pooled(0.0) >= TARGET:
        return 0.0
    if pooled(MAX_FLOOR) < TARGET:
        return MAX_FLOOR
    a, b = 0.0, MAX_FLOOR
    for _ in range(STEPS):
        c = 0.5 * (a + b)
        a, b = (c, b) if pooled(c) < TARGET else (a, c)
    return b


def fit_runs(path: Path, tasks: int, steps: int, seed: int):
    """The fit's estimator output and truths ``(out, truth (tasks, 2))``."""
    import physalpaca

    from .export import read_metadata
    from .noise_shape import fit_tasks

    batch = fit_tasks(read_metadata(path), tasks, steps, seed)
    est = physalpaca.Estimator.from_file(path, max_hypotheses=HYPOTHESES, physical_floor="none")
    out = est.run_batch(batch.states, batch.forces)
    return out, np.asarray(batch.params[:, :2], dtype=float)


def fit(path: Path, tasks: int = 128, steps: int = 1000, seed: int = 29, log=print, plot: Path | None = None) -> dict:
    """The fitted ``physical_floor`` of the file at ``path`` (not written);
    with ``plot``, also the figure of the fit at that path."""
    out, truth = fit_runs(path, tasks, steps, seed)
    at = late(steps)
    floor = [solve(out, truth, j, at) for j in range(2)]
    log(f"{path.name}: {tasks} tasks × {steps} transitions, K = {HYPOTHESES}, coverage pooled over n = "
        f"{at[0]}, {at[1]}, …, {at[-1]}")
    report = [n for n in REPORT_AT if n <= steps]
    log("| parameter | floor f | " + " | ".join(f"cov90 @{n} (belief / with floor)" for n in report) + " |")
    log("|---|---:|" + "---:|" * len(report))
    for j, name in enumerate(NAMES):
        before, after = coverage(out, truth, j, 0.0, report), coverage(out, truth, j, floor[j], report)
        cells = " | ".join(f"{a:.2f} / {b:.2f}" for a, b in zip(before, after))
        log(f"| {name} | {floor[j]:.4f} | {cells} |")
    if plot is not None:
        log(f"wrote {figure(plot, path.stem, out, truth, floor, (tasks, steps))}")
    return {"relative_std": [round(f, 6) for f in floor]}


def figure(path: Path, name: str, out: dict, truth: np.ndarray, floor: list, size: tuple) -> Path:
    """Coverage of the 90% intervals over n, with and without the floor."""
    from .plots import _save, plt  # plots sets the headless backend first

    n = np.arange(1, out["params_mean"].shape[1] + 1)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for j, ax in enumerate(axes):
        ax.plot(n, coverage(out, truth, j, 0.0, n), label="belief alone")
        ax.plot(n, coverage(out, truth, j, floor[j], n), label=f"with floor f = {floor[j]:.3f}")
        ax.axhspan(0.80, 0.95, color="0.9", zorder=0, label="target band")
        ax.axhline(TARGET, color="0.5", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_xlabel("transitions n")
        ax.set_title(NAMES[j])
    axes[0].set_ylabel("90% interval coverage")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(f"{name}: physical floor fit ({size[0]} training-distribution tasks × {size[1]} transitions)")
    return _save(fig, path, dpi=120)


def main(argv=None) -> int:
    p = fit_parser("physical-floor", __doc__, steps=1000, seed=29)
    args = p.parse_args(argv)
    if args.tasks < 1:
        p.error(f"--tasks must be >= 1, got {args.tasks}")
    if args.steps < 2 * LATE_EVERY:
        p.error(f"--steps must be >= {2 * LATE_EVERY} (the fit counts the late part of each run), got {args.steps}")
    variant = fit_metadata(p, args.weights)["variant"]
    if not variant.startswith("adaptive"):
        p.error(f"--weights {args.weights}: variant {variant!r} has no physical block")
    floor = fit(args.weights, args.tasks, args.steps, args.seed, plot=args.plot)
    record_fit("physical-floor", "physical_floor", floor, args, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
