"""The quality table of the shipped models, measured with the Rust estimator.

    physalpaca-train quality [--weights DIR] [--tasks 200] [--out docs/quality.md]

For every variant (``alpaca``, ``residual``, ``adaptive``, ``adaptive-orth``)
and the baselines ``nominal-ls`` and ``inverse-ls``, on held-out clean tasks
from the training ranges and on tasks outside them (docs/design.md#defaults-and-ranges), each a rollout
of 60 transitions with sensor noise σ = 1e-3 under the standard excitation:

- one-step NLL (nats, with the log 2π term) of transition n+1 predicted after
  n transitions, n ∈ {5, 20, 50}, mean over tasks;
- one-step RMSE after n, normalized per component by the standard deviation
  of that component of y over the test set, then averaged over components;
- 90% interval coverage: the fraction of (task, step ≥ 1, component) where
  the observed increment lies in the predictive 90% interval: the
  estimator's own (``pred_lo``, ``pred_hi``: the quantiles of its
  predictive, a Student-t or a run-length mixture of them), or mean ± 1.645
  sd for a plug-in Gaussian without them (``nominal-ls``);
- median relative error of m_p and l after n ∈ {10, 20, 50} transitions.

The variants run through ``physalpaca.Estimator`` (the Rust core, exactly what
ships). ``nominal-ls`` predicts with its least-squares fit and a diagonal
Gaussian whose variances are the per-component mean squared residuals of its
fit so far (a plug-in; it has no prior). ``inverse-ls`` is an inverse model:
it estimates parameters but predicts nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
import physalpaca

from .config import TrainConfig
from .data import TaskBatch, random_forces, random_states, sample_tasks, simulate
from .variants import DEFAULT_WEIGHTS, SHIPPED, VARIANTS, is_adaptive, weights_path

#: Variants whose θ holds no physical block (their params_mean is not m_p, l).
NON_PHYSICAL = tuple(v for v in VARIANTS if not is_adaptive(v))
HORIZON = 60
NLL_AT = (5, 20, 50)
PARAM_AT = (10, 20, 50)
Z90 = 1.6448536269514722
#: Seeds of the test sets (no training run uses them).
IN_RANGE_SEED = 31_415
OUT_OF_RANGE_SEED = 27_182


def in_range_tasks(n: int, horizon: int = HORIZON, noise_std=None) -> TaskBatch:
    """Held-out clean tasks from the training ranges (``noise_std`` 0: the
    same tasks without the observation noise)."""
    cfg = TrainConfig(scenario="clean", noise_std=noise_std)
    return sample_tasks(cfg, np.random.default_rng(IN_RANGE_SEED), n, horizon)


def out_of_range_tasks(n: int, horizon: int = HORIZON, noise_std=None) -> TaskBatch:
    """Clean tasks with (m_p, l) in [0.05, 0.7] × [0.3, 2.0] but outside the
    training box [0.1, 0.5] × [0.5, 1.5] (``noise_std`` as in_range_tasks)."""
    cfg = TrainConfig(scenario="clean", noise_std=noise_std)
    rng = np.random.default_rng(OUT_OF_RANGE_SEED)
    params = []
    while len(params) < n:
        m, l = rng.uniform(0.05, 0.7), rng.uniform(0.3, 2.0)
        if not (0.1 <= m <= 0.5 and 0.5 <= l <= 1.5):
            params.append((m, l, 0.0, 0.0))
    params = np.array(params)
    states0 = random_states(rng, n)
    forces = random_forces(rng, n, horizon, cfg.dt, cfg.force_amplitude, cfg.force_band)
    states = simulate(cfg, params, states0, forces, int(rng.integers(0, 2**62)))
    return TaskBatch(params=params, states=states, forces=forces)


def metrics(y, run: dict, truth, scale, start: int = 0) -> dict:
    """Metrics of one method from the stacked outputs ``run`` of
    :func:`run_estimator`, :func:`run_nominal_ls` or :func:`run_inverse_ls`
    (``pred_mean``, ``pred_var`` (N, T, 4), optionally ``pred_lo``, ``pred_hi`` (N, T, 4), ``nll`` (N, T), ``params``
    (N, T, 2) after each transition; keys absent when the method has no such
    output), targets ``y`` (N, T, 4), true ``truth`` (N, 2) = [m_p, l] and the
    per-component ``scale`` of the normalized RMSE.

    Counts start at transition ``start`` (0, or the change of a switching
    rollout): "after n" means after transitions start..start+n−1; metrics
    whose n runs past the rollout are left out. Coverage is over steps
    start+1..T−1 (the first prediction of a task is the prior's)."""
    out: dict = {}
    T = y.shape[1]
    if run.get("pred_mean") is not None:
        err = (y - run["pred_mean"]) / scale
        for n in NLL_AT:
            if start + n < T:
                if run.get("nll") is not None:
                    out[f"nll@{n}"] = float(np.mean(run["nll"][:, start + n]))
                # Over the tasks with a prediction (a force-space belief may
                # name no plant yet: m_p·l or l ≤ 0); the share without one
                # is reported where there is any.
                e = err[:, start + n]
                ok = np.all(np.isfinite(e), axis=1)
                out[f"rmse@{n}"] = float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else math.nan
                if not ok.all():
                    out[f"no_prediction@{n}"] = float(np.mean(~ok))
        sl = slice(start + 1, None)
        if run.get("pred_lo") is not None:
            inside = (run["pred_lo"][:, sl] <= y[:, sl]) & (y[:, sl] <= run["pred_hi"][:, sl])
            out["coverage90"] = float(np.mean(inside))
        elif run.get("pred_var") is not None:
            inside = np.abs(y - run["pred_mean"])[:, sl] <= Z90 * np.sqrt(run["pred_var"][:, sl])
            out["coverage90"] = float(np.mean(inside))
    if run.get("params") is not None:
        for n in PARAM_AT:
            if start + n - 1 < T:
                est = run["params"][:, start + n - 1]
                out[f"mp@{n}"] = float(np.nanmedian(np.abs(est[:, 0] - truth[:, 0]) / truth[:, 0]))
                out[f"l@{n}"] = float(np.nanmedian(np.abs(est[:, 1] - truth[:, 1]) / truth[:, 1]))
    return out


def run_estimator(est: physalpaca.Estimator, states: np.ndarray, forces: np.ndarray) -> dict:
    """Runs the Rust estimator over every rollout (states (N, T+1, 4), forces
    (N, T)) from its prior; the stacked outputs of ``Estimator.run`` with the
    predictive variances (diagonal of ``pred_cov``) as ``pred_var``, its own
    90% intervals ``pred_lo``, ``pred_hi``, the negative log-likelihood as ``nll``, ``params_median`` (the
    read-out's point estimate: the mean with one hypothesis, inside the
    intervals under a mixture) as ``params`` (None
    for variants without a physical block; likewise ``params_std`` and the
    90% intervals ``params_lo``, ``params_hi``) and ``change_detected`` as
    ``detected``."""
    est.reset()
    out = est.run_batch(states, forces)  # every rollout from the prior, on all cores
    physical = est.variant not in NON_PHYSICAL
    return {
        "pred_mean": out["pred_mean"],
        "pred_var": np.diagonal(out["pred_cov"], axis1=2, axis2=3).copy(),
        "pred_lo": out["pred_lo"],
        "pred_hi": out["pred_hi"],
        "nll": -out["log_likelihood"],
        "params": out["params_median"] if physical else None,
        "params_std": out["params_std"] if physical else None,
        "params_lo": out["params_lo"] if physical else None,
        "params_hi": out["params_hi"] if physical else None,
        "change_prob": out["change_prob"],
        "run_length": out["run_length"],
        "detected": out["change_detected"],
    }


def evaluate_variant(est: physalpaca.Estimator, batch: TaskBatch, scale: np.ndarray) -> dict:
    """Runs the Rust estimator over every task from its prior."""
    run = run_estimator(est, batch.states, batch.forces)
    return metrics(batch.targets, run, batch.params[:, :2], scale)


def run_nominal_ls(states: np.ndarray, forces: np.ndarray) -> dict:
    """``nominal-ls`` over every rollout: after k ≥ 3 transitions, it predicts
    transition k with its least-squares fit of transitions 0..k−1 and a
    diagonal Gaussian whose variances are the per-component mean squared
    residuals of that fit over 0..k−1 (a plug-in; it has no prior). The
    residual sums are kept as running moments, so a rollout costs O(T).
    ``params`` (m_p, l) after each transition, NaN while undetermined."""
    N, T = forces.shape
    model = physalpaca.NominalModel()
    pm = np.full((N, T, 4), np.nan)
    pv = np.full((N, T, 4), np.nan)
    nll = np.full((N, T), np.nan)
    params = np.full((N, T, 2), np.nan)
    y = np.diff(states, axis=1)
    for i in range(N):
        ls = physalpaca.NominalLeastSquares()
        # Per component c: Σ (y−φ)², Σ Φᵀ(y−φ), Σ ΦᵀΦ over the transitions seen.
        s_rr = np.zeros(4)
        s_ar = np.zeros((4, 2))
        s_aa = np.zeros((4, 2, 2))
        for k in range(T):
            s, f = states[i, k], float(forces[i, k])
            Phi, phi = model.features(s, f)
            if k >= 3:
                try:
                    theta = ls.theta()
                except physalpaca.InsufficientDataError:
                    theta = None
                if theta is not None:
                    sq = s_rr - 2.0 * s_ar @ theta + np.einsum("p,cpq,q->c", theta, s_aa, theta)
                    var = np.maximum(sq / k, 1e-12)
                    pm[i, k] = Phi @ theta + phi
                    pv[i, k] = var
                    r = y[i, k] - pm[i, k]
                    nll[i, k] = 0.5 * float(np.sum(r**2 / var + np.log(2 * math.pi * var)))
            r0 = y[i, k] - phi
            s_rr += r0**2
            s_ar += Phi * r0[:, None]
            s_aa += Phi[:, :, None] * Phi[:, None, :]
            ls.update(s, f, states[i, k + 1])
            try:
                params[i, k] = ls.estimate()
            except physalpaca.InsufficientDataError:
                pass
    return {"pred_mean": pm, "pred_var": pv, "nll": nll, "params": params}


def evaluate_nominal_ls(batch: TaskBatch, scale: np.ndarray) -> dict:
    """``nominal-ls`` with a plug-in diagonal Gaussian predictive."""
    run = run_nominal_ls(batch.states, batch.forces)
    return metrics(batch.targets, run, batch.params[:, :2], scale)


def run_force_estimator(est: physalpaca.ForceSpaceEstimator, states: np.ndarray, forces: np.ndarray) -> dict:
    """A force-space estimator over every rollout from its prior, in the
    keys of :func:`run_estimator`. Its next-state prediction (``pred_state``:
    the plant at the posterior mean integrated over the step) gives
    ``pred_mean`` as an increment; that prediction carries θ's uncertainty
    but not the sensor noise, so it is no predictive density of the observed
    increment: ``nll`` and ``pred_var`` are None (no NLL, no coverage; its
    own predictive is of its force-space rows, ``docs/force_space.md``)."""
    est.reset()
    out = est.run_batch(states, forces)
    return {
        "pred_mean": out["pred_state"] - states[:, :-1],
        "pred_var": None,
        "nll": None,
        "params": out["params_median"],
        "params_std": out["params_std"],
        "params_lo": out["params_lo"],
        "params_hi": out["params_hi"],
        "change_prob": out["change_prob"],
        "run_length": out["run_length"],
        "detected": out["change_detected"],
    }


def run_inverse_ls(states: np.ndarray, forces: np.ndarray) -> dict:
    """``inverse-ls`` over every rollout: ``params`` (m_p, l) after each
    transition (NaN while undetermined); it predicts nothing."""
    N, T = forces.shape
    params = np.full((N, T, 2), np.nan)
    for i in range(N):
        ls = physalpaca.InverseLeastSquares()
        for k in range(T):
            ls.update(states[i, k], float(forces[i, k]), states[i, k + 1])
            try:
                params[i, k] = ls.estimate()
            except physalpaca.InsufficientDataError:
                pass
    return {"params": params}


def evaluate_inverse_ls(batch: TaskBatch) -> dict:
    return metrics(batch.targets, run_inverse_ls(batch.states, batch.forces), batch.params[:, :2], None)


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:.3f}"


def _pct(x) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{100 * x:.1f}%"


def table(rows: dict) -> str:
    head = (
        "| model | NLL@5 | NLL@20 | NLL@50 | nRMSE@5 | nRMSE@20 | nRMSE@50 | cov90 "
        "| m_p@10 | m_p@20 | m_p@50 | l@10 | l@20 | l@50 |\n|" + "---|" * 14 + "\n"
    )
    lines = []
    for name, m in rows.items():
        cells = [_fmt(m.get(f"nll@{n}")) for n in NLL_AT] + [_fmt(m.get(f"rmse@{n}")) for n in NLL_AT]
        cells += [_pct(m.get("coverage90"))]
        cells += [_pct(m.get(f"mp@{n}")) for n in PARAM_AT] + [_pct(m.get(f"l@{n}")) for n in PARAM_AT]
        lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="physalpaca-train quality", description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS, help="directory of <variant>.safetensors")
    ap.add_argument("--tasks", type=int, default=200, help="tasks per test set")
    ap.add_argument("--out", type=Path, default=None, help="markdown file to write (and .json beside it)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    sets = {"in-range": in_range_tasks(args.tasks), "out-of-range": out_of_range_tasks(args.tasks)}
    results: dict = {}
    for set_name, batch in sets.items():
        y = batch.targets
        scale = y.reshape(-1, 4).std(axis=0)
        rows = {}
        for v in SHIPPED:
            path = weights_path(v, args.weights)
            if not path.exists():
                print(f"skipping {v}: {path} not found", file=sys.stderr)
                continue
            rows[v] = evaluate_variant(physalpaca.Estimator.from_file(path), batch, scale)
            print(f"{set_name}: {v} done", file=sys.stderr)
        rows["nominal-ls"] = evaluate_nominal_ls(batch, scale)
        rows["inverse-ls"] = evaluate_inverse_ls(batch)
        results[set_name] = rows
    command = "physalpaca-train quality " + " ".join(argv if argv is not None else sys.argv[1:])
    md = [
        "# Quality of the shipped models",
        "",
        f"Measured by `{command.strip()}` (physalpaca {physalpaca.__version__}, {platform.machine()}, "
        f"{time.perf_counter() - t0:.0f} s). {args.tasks} tasks per set, 60 transitions each, σ = 1e-3, "
        "|F| ≤ 10 N. NLL in nats per transition (4-dimensional increment); nRMSE normalized per component "
        "by the test set's standard deviation of y; cov90 the 90% interval coverage; m_p and l the median "
        "relative errors after n transitions. See `train/physalpaca_train/quality.py` for the exact definitions.",
        "",
    ]
    for set_name, rows in results.items():
        label = "Held-out tasks from the training ranges" if set_name == "in-range" else (
            "Tasks outside the training ranges (m_p ∈ [0.05, 0.7], l ∈ [0.3, 2.0], not both inside)")
        md += [f"## {label}", "", table(rows)]
    text = "\n".join(md)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps({"command": command.strip(), "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
