"""Change detection on the cart-pole (report Fig. 5): the pole's parameters
are redrawn at mid-rollout.

    physalpaca-train switch [--weights PATH] [--pairs 200] [--out docs/switch.md]

Each task is a rollout of 200 transitions (dt = 0.05 s, σ = 1e-3, |F| ≤ 10 N)
whose (m_p, l) change after transition 100 — the named case
(0.2 kg, 0.8 m) → (0.45 kg, 1.3 m), and 200 random pairs drawn from the
training ranges with both parameters moving by at least 25%. The same
number of rollouts without a change measure false alarms. Compared:

- ``adaptive + detection``: run-length posterior with K = 16 hypotheses,
  hazard 0.01, window 3, threshold 0.9 (the estimator's defaults);
- ``adaptive``: the plain posterior (K = 1), which the report used;
- ``adaptive + forgetting``: P ← P/λ before each update, λ = 0.95;
- ``nominal-ls (Bayesian)`` with and without detection: the nominal block
  alone (``Estimator.pretrained("nominal-ls")``: training-range prior,
  stated noise covariance of the nominal model's residual), same settings;
- ``inverse-ls``: exact inverse-dynamics least squares over all data.

Reported: median detection delay (transitions after the change until
``change_detected``; rollouts never detected count as missed), false alarms
per 1000 transitions on the rollouts without a change (alarm onsets), and the
median relative errors of m_p and l 20 and 50 transitions after the change.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import physalpaca

from . import quality
from .config import TrainConfig
from .data import random_forces, random_states
from .quality import run_estimator
from .variants import NOISE_STD, weights_path

T_CHANGE = 100
HORIZON = 200
NAMED = ((0.2, 0.8), (0.45, 1.3))
SEED = 4_242
#: The change detector's settings (``Estimator`` options), here and in ``reproduce``.
DETECTION = dict(max_hypotheses=16, hazard=0.01, window=3, threshold=0.9)
#: λ of ``adaptive + forgetting``.
FORGETTING = 0.95
METHODS = {
    "adaptive + detection": DETECTION,
    "adaptive": dict(max_hypotheses=1),
    f"adaptive + forgetting (λ = {FORGETTING:g})": dict(max_hypotheses=1, forgetting=FORGETTING),
    # The Bayesian form of nominal-ls (the nominal block alone, with the
    # training-range prior and its stated noise model): Estimator.nominal.
    "nominal-ls (Bayesian) + detection": dict(nominal=True, **DETECTION),
    "nominal-ls (Bayesian)": dict(nominal=True, max_hypotheses=1),
}


def switching_rollouts(pairs: np.ndarray, rng: np.random.Generator, noise_std: float = NOISE_STD["switch"],
                       horizon: int = HORIZON, t_change: int = T_CHANGE, with_truth: bool = False):
    """Observed states (N, T+1, 4) and forces (N, T) of rollouts whose
    parameters switch from ``pairs[:, 0]`` to ``pairs[:, 1]`` after
    ``t_change`` transitions (pairs (N, 2, 2) of [m_p, l]); with
    ``with_truth``, the noise-free states as well (same draws from ``rng``)."""
    cfg = TrainConfig(scenario="clean")
    n = len(pairs)
    forces = random_forces(rng, n, horizon, cfg.dt, cfg.force_amplitude, cfg.force_band)
    s0 = random_states(rng, n)
    first = physalpaca.simulate_batch(pairs[:, 0], s0, forces[:, :t_change], dt=cfg.dt, substeps=cfg.substeps)
    second = physalpaca.simulate_batch(pairs[:, 1], first[:, -1], forces[:, t_change:], dt=cfg.dt, substeps=cfg.substeps)
    clean = np.concatenate([first, second[:, 1:]], axis=1)
    observed = clean + noise_std * rng.standard_normal(clean.shape)
    return (observed, forces, clean) if with_truth else (observed, forces)


def random_pairs(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 2, 2) pairs in the training ranges, both parameters moving ≥ 25%."""
    out = []
    while len(out) < n:
        a = np.array([rng.uniform(0.1, 0.5), rng.uniform(0.5, 1.5)])
        b = np.array([rng.uniform(0.1, 0.5), rng.uniform(0.5, 1.5)])
        if np.all(np.abs(b / a - 1) >= 0.25):
            out.append((a, b))
    return np.array(out)


def run_full(weights: Path, kwargs: dict, states, forces) -> dict:
    """Every output of :func:`quality.run_estimator` for one method."""
    kwargs = dict(kwargs)
    if kwargs.pop("nominal", False):
        est = physalpaca.Estimator.pretrained("nominal-ls", **kwargs)
    else:
        est = physalpaca.Estimator.from_file(weights, **kwargs)
    return run_estimator(est, states, forces)


def run_method(weights: Path, kwargs: dict, states, forces):
    """params (N, T, 2) after each transition and change_detected (N, T)."""
    run = run_full(weights, kwargs, states, forces)
    return run["params"], run["detected"]


def run_inverse_ls(states, forces):
    return quality.run_inverse_ls(states, forces)["params"], None


def detection_delays(detected: np.ndarray, t_change: int = T_CHANGE) -> np.ndarray:
    """Transitions after the change until the first ``change_detected`` of
    each rollout (detected (N, T)); ``inf`` where it never fires."""
    delays = []
    for row in detected[:, t_change:]:
        hit = np.flatnonzero(row)
        delays.append(int(hit[0]) if hit.size else np.inf)
    return np.array(delays, dtype=float)


def false_alarms_per_1000(detected_still: np.ndarray) -> float:
    """Alarm onsets per 1000 transitions on rollouts without a change."""
    onsets = np.sum(detected_still[:, 1:] & ~detected_still[:, :-1]) + np.sum(detected_still[:, 0])
    return float(1000.0 * onsets / detected_still.size)


#: |ω| bands (rad/s) of the false-alarm breakdown.
SPEED_BANDS = ((0.0, 2.0), (2.0, 4.0), (4.0, 6.0), (6.0, 8.0), (8.0, np.inf))


def false_alarms_by_speed(run_still: dict, states_still: np.ndarray) -> dict:
    """On the rollouts without a change (outputs ``run_still`` of
    :func:`run_full`, observed states (N, T+1, 4)), split by the pole's
    angular speed |ω| at the start of the transition: band label → (share of
    transitions in the band, alarm onsets per 1000 of them, mean squared
    standardized one-step error ``(y − ŷ)² / var`` over the 4 components —
    1 where the predictive is calibrated)."""
    detected = run_still["detected"]
    onsets = detected & ~np.concatenate([np.zeros_like(detected[:, :1]), detected[:, :-1]], axis=1)
    speed = np.abs(states_still[:, :-1, 3])
    z2 = np.mean((np.diff(states_still, axis=1) - run_still["pred_mean"]) ** 2 / run_still["pred_var"], axis=2)
    out = {}
    for lo, hi in SPEED_BANDS:
        m = (speed >= lo) & (speed < hi)
        label = f"{lo:g}–{hi:g}" if np.isfinite(hi) else f"≥ {lo:g}"
        if m.any():
            out[label] = (float(m.mean()), float(1000.0 * onsets[m].sum() / m.sum()), float(np.mean(z2[m])))
        else:
            out[label] = (0.0, float("nan"), float("nan"))
    return out


def summarize(params, detected, truth_after, detected_still=None, t_change: int = T_CHANGE) -> dict:
    """Metrics of one method on the switching rollouts (and, for false
    alarms, its detections on the rollouts without a change)."""
    out = {}
    for n in (20, 50):
        est = params[:, t_change + n - 1]
        out[f"mp@{n}"] = float(np.median(np.abs(est[:, 0] / truth_after[:, 0] - 1)))
        out[f"l@{n}"] = float(np.median(np.abs(est[:, 1] / truth_after[:, 1] - 1)))
    if detected is not None:
        delays = detection_delays(detected, t_change)
        out["median_delay"] = float(np.median(delays))
        out["missed"] = float(np.mean(~np.isfinite(delays)))
    if detected_still is not None:
        out["false_alarms_per_1000"] = false_alarms_per_1000(detected_still)
    return out


def evaluate(weights: Path, pairs: np.ndarray, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    states, forces = switching_rollouts(pairs, rng)
    still = np.stack([pairs[:, 0], pairs[:, 0]], axis=1)
    states_still, forces_still = switching_rollouts(still, rng)
    truth_after = pairs[:, 1]
    rows = {}
    for name, kwargs in METHODS.items():
        params, detected = run_method(weights, kwargs, states, forces)
        run_still = run_full(weights, kwargs, states_still, forces_still)
        detected_still = run_still["detected"]
        is_detector = kwargs.get("max_hypotheses", 1) > 1
        rows[name] = summarize(params, detected if is_detector else None, truth_after,
                               detected_still if is_detector else None)
        if is_detector:
            rows[name]["false_alarms_by_speed"] = false_alarms_by_speed(run_still, states_still)
        print(f"  {name} done", file=sys.stderr)
    params, _ = run_inverse_ls(states, forces)
    rows["inverse-ls"] = summarize(params, None, truth_after)
    return rows


def table(rows: dict) -> str:
    def pct(x):
        return "–" if x is None else f"{100 * x:.1f}%"

    def num(x, fmt="{:.1f}"):
        return "–" if x is None else ("never" if not np.isfinite(x) else fmt.format(x))

    lines = ["| method | median delay [steps] | missed | false alarms / 1000 steps | m_p +20 | m_p +50 | l +20 | l +50 |",
             "|---|---|---|---|---|---|---|---|"]
    for name, m in rows.items():
        lines.append(f"| {name} | {num(m.get('median_delay'))} | {pct(m.get('missed'))} | "
                     f"{num(m.get('false_alarms_per_1000'), '{:.2f}')} | {pct(m['mp@20'])} | {pct(m['mp@50'])} | "
                     f"{pct(m['l@20'])} | {pct(m['l@50'])} |")
    return "\n".join(lines) + "\n"


def speed_table(rows: dict) -> str:
    """False alarms per 1000 transitions by |ω| band, for the detectors."""
    det = {k: m["false_alarms_by_speed"] for k, m in rows.items() if "false_alarms_by_speed" in m}
    if not det:
        return ""
    bands = list(next(iter(det.values())))
    share = next(iter(det.values()))
    lines = ["| |ω| [rad/s] | " + " | ".join(bands) + " |", "|---|" + "---|" * len(bands),
             "| share of transitions | " + " | ".join(f"{100 * share[b][0]:.1f}%" for b in bands) + " |"]
    for name, by in det.items():
        lines.append(f"| {name}: false alarms / 1000 | " + " | ".join(f"{by[b][1]:.2f}" for b in bands) + " |")
        lines.append(f"| {name}: mean squared standardized error (1 = calibrated) | "
                     + " | ".join(f"{by[b][2]:.2f}" for b in bands) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="physalpaca-train switch", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=weights_path("adaptive"))
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rng = np.random.default_rng(SEED)
    named = np.array([NAMED] * 20)  # the named switch, 20 rollouts with different excitation
    results = {
        "named": evaluate(args.weights, named, SEED + 1),
        "random": evaluate(args.weights, random_pairs(rng, args.pairs), SEED + 2),
    }
    argv_text = " ".join(argv if argv is not None else sys.argv[1:])
    md = [
        "# Change detection on the cart-pole",
        "",
        f"Measured by `physalpaca-train switch {argv_text}`".rstrip() + f" (physalpaca {physalpaca.__version__}, "
        f"{time.perf_counter() - t0:.0f} s) with `{args.weights.name}`. Rollouts of {HORIZON} transitions, the pole "
        f"changes after transition {T_CHANGE}; errors are medians of |estimate/truth − 1| of the new parameters. "
        "Definitions: `train/physalpaca_train/switch.py`.",
        "",
        f"## (0.2 kg, 0.8 m) → (0.45 kg, 1.3 m), 20 rollouts",
        "",
        table(results["named"]),
        f"## {args.pairs} random pairs from the training ranges (both parameters move ≥ 25%)",
        "",
        table(results["random"]),
        "## Where the false alarms fall (the rollouts without a change of the random pairs)",
        "",
        "By the pole's angular speed at the start of the transition, with the mean squared standardized one-step "
        "error of the same predictions (the squared error over the predictive variance, averaged over the 4 "
        "components; 1 where the prediction is calibrated). The noise Σ_ε of each model is one constant; where "
        "the one-step error outgrows it, an unchanged pole looks like a changed one.",
        "",
        speed_table(results["random"]),
    ]
    text = "\n".join(md)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps({"command": f"physalpaca-train switch {argv_text}".strip(),
                                                             "results": results}, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
