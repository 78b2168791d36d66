"""Reproduce the report's experiments with the shipped models: figures and a results table.

    physalpaca-train reproduce --out DIR [--tasks 200] [--horizon 60] [--long-horizon 200]

Writes ``DIR/results.md``, ``DIR/results.json`` and ``DIR/figures/*.png``:

- Fig. 2: one-step predictions of x, v, θ, ω by ``alpaca`` against the truth
  with 90% bands, for two configurations driven by the same force: A
  (0.2 kg, 0.8 m), inside the training ranges, and B (0.45 kg, 1.8 m), whose
  length is outside them (l ∈ [0.5, 1.5] m in training);
- Fig. 3: one-step prediction errors of ``alpaca``, ``residual``,
  ``adaptive`` and ``adaptive-orth`` with their 90% predictive bands on the
  same two rollouts, and (3b) over the clean held-out tasks;
- Fig. 4: m_p and l over time by ``nominal-ls``, ``inverse-ls`` and
  ``adaptive`` (90% bands) against the truth, and ``residual``'s adapted
  weights, which are not the parameters;
- Fig. 5: a mid-rollout change (0.2 kg, 0.8 m) → (0.45 kg, 1.3 m):
  ``nominal-ls``, ``inverse-ls``, ``adaptive`` without detection, with
  forgetting and with detection, and the detector's change probability;
- the results table, one block per scenario of DESIGN §7 (``clean``,
  ``noisy``, ``friction``, ``switch``) plus tasks outside the training
  ranges, each over ``--tasks`` tasks: one-step NLL and normalized RMSE after
  5/20/50 transitions, 90% coverage, m_p and l errors after 10/20/50,
  detection delay and false alarms (definitions: ``quality.metrics``,
  ``switch.detection_delays``, ``switch.false_alarms_per_1000``);
- the orthogonality ablation (``adaptive`` vs ``adaptive-orth``) and the
  λ_param ablation (``adaptive`` fitted with λ_param ∈ {0, 0.3, 1}, shipped
  in ``train/ablation/``, against the shipped λ_param = 0.1), both measured
  here;
- a reading of the report's claims, computed from the numbers above.

Everything runs through the wheel's Rust estimator with the shipped weights;
nothing is trained. Tasks are seeded, so two runs print the same numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import physalpaca
from tqdm import tqdm

from . import plots, quality, switch
from .config import TrainConfig
from .data import TaskBatch, random_forces, sample_tasks

PROG = "physalpaca-train reproduce"
REPO = Path(__file__).resolve().parents[2]
DEFAULT_WEIGHTS = REPO / "crates" / "physalpaca" / "weights"
ABLATION_DIR = REPO / "train" / "ablation"

#: Fig. 2–4 configurations (m_p [kg], l [m]); B's length is outside the training range.
CONFIGS = ((0.2, 0.8), (0.45, 1.8))
FIG_STATE0 = (0.0, 0.0, 0.5, 0.0)
FIG_SEED = 2_718
NOISE_STD = {"clean": 1e-3, "noisy": 1e-2, "friction": 1e-3, "switch": 1e-3, "out-of-range": 1e-3}
SCENARIO_SEED = {"noisy": 16_180, "friction": 14_142, "switch": 17_320}
DETECTION = dict(max_hypotheses=16, hazard=0.01, window=3, threshold=0.9)
FORGETTING = 0.95
PREDICTORS = ("alpaca", "residual", "adaptive", "adaptive-orth")
#: Weights moved most, shown for ``residual`` in Fig. 4.
RESIDUAL_SHOWN = 4
NLL_AT, PARAM_AT = quality.NLL_AT, quality.PARAM_AT


# --------------------------------------------------------------------------- methods

def estimator(name: str, weights: Path, **kwargs) -> physalpaca.Estimator:
    """A shipped model by name: from ``weights/<name>.safetensors`` when that
    file exists, else the wheel's ``Estimator.pretrained``."""
    path = weights / f"{name}.safetensors"
    if path.exists():
        return physalpaca.Estimator.from_file(path, **kwargs)
    return physalpaca.Estimator.pretrained(name, **kwargs)


def methods(scenario: str) -> dict:
    """Label → (kind, model name, estimator options) of the rows of one scenario."""
    rows = {v: ("est", v, {}) for v in PREDICTORS}
    rows["adaptive-friction"] = ("est", "adaptive-friction", {})
    rows["adaptive + detection"] = ("est", "adaptive", DETECTION)
    if scenario == "switch":
        rows[f"adaptive + forgetting (λ = {FORGETTING:g})"] = ("est", "adaptive", {"forgetting": FORGETTING})
    if "nominal-ls" in physalpaca.Estimator.pretrained_names():
        rows["nominal-ls (Bayesian)"] = ("est", "nominal-ls", {})
        rows["nominal-ls (Bayesian) + detection"] = ("est", "nominal-ls", DETECTION)
    rows["nominal-ls"] = ("nominal-ls", None, {})
    rows["inverse-ls"] = ("inverse-ls", None, {})
    return rows


def run_method(spec, weights: Path, states, forces) -> dict:
    kind, name, kwargs = spec
    if kind == "est":
        return quality.run_estimator(estimator(name, weights, **kwargs), states, forces)
    if kind == "nominal-ls":
        return quality.run_nominal_ls(states, forces)
    return quality.run_inverse_ls(states, forces)


def is_detector(spec) -> bool:
    return spec[0] == "est" and spec[2].get("max_hypotheses", 1) > 1


# --------------------------------------------------------------------------- task sets

def scenario_tasks(scenario: str, n: int, horizon: int, noise_std=None) -> TaskBatch:
    """The held-out tasks of a non-switching scenario (``clean`` and
    ``out-of-range`` are the quality table's sets). ``noise_std`` 0 gives
    the same tasks without observation noise (the noise is added to the
    simulated states after integration)."""
    if scenario == "clean":
        return quality.in_range_tasks(n, horizon, noise_std)
    if scenario == "out-of-range":
        return quality.out_of_range_tasks(n, horizon, noise_std)
    cfg = TrainConfig(scenario=scenario, noise_std=noise_std)
    return sample_tasks(cfg, np.random.default_rng(SCENARIO_SEED[scenario]), n, horizon)


def switch_tasks(n: int, horizon: int):
    """Switching rollouts (random pairs from the training ranges, both
    parameters moving ≥ 25%, change at horizon/2) and as many rollouts of
    the first parameters without a change (for false alarms)."""
    rng = np.random.default_rng(SCENARIO_SEED["switch"])
    pairs = switch.random_pairs(rng, n)
    t_change = horizon // 2
    states, forces, clean = switch.switching_rollouts(pairs, rng, horizon=horizon, t_change=t_change,
                                                      with_truth=True)
    still = np.stack([pairs[:, 0], pairs[:, 0]], axis=1)
    states_still, forces_still = switch.switching_rollouts(still, rng, horizon=horizon, t_change=t_change)
    return pairs, t_change, (states, forces, clean), (states_still, forces_still)


# --------------------------------------------------------------------------- extra metrics

def error_shape(y_true, run, scale, start: int = 0) -> dict:
    """How the one-step error evolves within a rollout, measured against the
    *noise-free* increments ``y_true`` (N, T, 4) — against the observed ones
    the differenced observation noise alone gives a lag-1 autocorrelation of
    −0.5 — over steps start+1..T−1, normalized per component by ``scale``:

    - ``rho1``: median over tasks and components of the lag-1 autocorrelation
      of the error (negative: an overshoot is followed by an opposite error,
      the report's "oscillating errors");
    - ``rough``: RMS of the step-to-step change of the error (smaller:
      smoother);
    - ``nrmse_all``: RMS of the error over all those steps."""
    e = ((y_true - run["pred_mean"]) / scale)[:, start + 1:]
    e = e[:, np.all(np.isfinite(e), axis=(0, 2))]  # nominal-ls predicts from its 3rd transition on
    if e.shape[1] < 3:
        return {}
    c = e - e.mean(axis=1, keepdims=True)
    num = np.sum(c[:, 1:] * c[:, :-1], axis=1)
    den = np.sum(c**2, axis=1)
    rho = num / np.where(den > 0, den, np.nan)
    return {
        "rho1": float(np.nanmedian(rho)),
        "rough": float(np.sqrt(np.mean(np.diff(e, axis=1) ** 2))),
        "nrmse_all": float(np.sqrt(np.mean(e**2))),
    }


def param_coverage(run, truth, at) -> dict:
    """Share of tasks whose 90% interval of m_p (and of l) holds the truth after n."""
    out = {}
    if run.get("params_std") is None:
        return out
    T = run["params"].shape[1]
    for n in at:
        if n - 1 < T:
            est, sd = run["params"][:, n - 1], run["params_std"][:, n - 1]
            inside = np.abs(est - truth) <= plots.Z90 * sd
            out[f"mp_cover@{n}"] = float(np.mean(inside[:, 0]))
            out[f"l_cover@{n}"] = float(np.mean(inside[:, 1]))
    return out


def residual_probe(weights: Path, batch: TaskBatch, n: int, folds: int = 5) -> dict | None:
    """Can m_p and l be read from ``residual``'s adapted weights at all? A
    ridge-regression probe from θ_net's posterior mean after n transitions
    to (m_p, l), fitted across tasks with ``folds``-fold cross-validation;
    median relative errors of the probe, of the constant training-mean
    guess, and of ``adaptive``'s direct read-out at the same n."""
    N = len(batch)
    if N < 4 * folds or n < 1:
        return None
    est = estimator("residual", weights)
    feats = []
    for i in range(N):
        est.reset()
        est.run(batch.states[i, : n + 1], batch.forces[i, :n])
        feats.append(est.posterior()[0])
    X = np.array(feats)
    truth = batch.params[:, :2]
    pred = np.empty_like(truth)
    idx = np.arange(N)
    for k in range(folds):
        test = idx % folds == k
        mu, sd = X[~test].mean(0), X[~test].std(0) + 1e-12
        Z = (X - mu) / sd
        A = np.hstack([Z[~test], np.ones((np.sum(~test), 1))])
        reg = 1.0 * np.eye(A.shape[1])
        reg[-1, -1] = 0.0
        w = np.linalg.solve(A.T @ A + reg, A.T @ truth[~test])
        pred[test] = np.hstack([Z[test], np.ones((np.sum(test), 1))]) @ w
    rel = np.abs(pred - truth) / truth
    const = np.abs(np.array([0.3, 1.0]) - truth) / truth
    return {"n": n, "probe_mp": float(np.median(rel[:, 0])), "probe_l": float(np.median(rel[:, 1])),
            "const_mp": float(np.median(const[:, 0])), "const_l": float(np.median(const[:, 1]))}


# --------------------------------------------------------------------------- experiments

def evaluate_scenario(scenario: str, n: int, horizon: int, long_horizon: int, weights: Path,
                      keep_runs: bool = False):
    """Rows (label → metrics) of one scenario, and the raw runs if asked."""
    rows, runs = {}, {}
    if scenario == "switch":
        pairs, start, (states, forces, clean), (states_still, forces_still) = switch_tasks(n, long_horizon)
        truth = pairs[:, 1]
    else:
        batch = scenario_tasks(scenario, n, horizon)
        states, forces, truth, start = batch.states, batch.forces, batch.params[:, :2], 0
        clean = scenario_tasks(scenario, n, horizon, noise_std=0.0).states
    y = np.diff(states, axis=1)
    y_true = np.diff(clean, axis=1)
    scale = y.reshape(-1, 4).std(axis=0)
    for label, spec in methods(scenario).items():
        run = run_method(spec, weights, states, forces)
        m = quality.metrics(y, run, truth, scale, start=start)
        if run.get("pred_mean") is not None:
            m.update(error_shape(y_true, run, scale, start))
        m.update(param_coverage({k: (None if v is None else v[:, start:]) for k, v in run.items()
                                 if k in ("params", "params_std")}, truth, PARAM_AT))
        if is_detector(spec):
            if scenario == "switch":
                delays = switch.detection_delays(run["detected"], start)
                m["median_delay"] = float(np.median(delays))
                m["missed"] = float(np.mean(~np.isfinite(delays)))
                still = run_method(spec, weights, states_still, forces_still)
                m["false_alarms_per_1000"] = switch.false_alarms_per_1000(still["detected"])
            else:
                m["false_alarms_per_1000"] = switch.false_alarms_per_1000(run["detected"])
        rows[label] = m
        if keep_runs:
            runs[label] = run
    info = {"tasks": int(len(states)), "transitions": int(forces.shape[1]), "noise_std": NOISE_STD[scenario],
            "start": int(start)}
    if scenario == "switch":
        # The error of an estimate that stayed at the old parameters.
        info["unchanged_mp"] = float(np.median(np.abs(pairs[:, 0, 0] / pairs[:, 1, 0] - 1)))
        info["unchanged_l"] = float(np.median(np.abs(pairs[:, 0, 1] / pairs[:, 1, 1] - 1)))
    return rows, info, (runs, y_true, scale) if keep_runs else None


def figure_rollouts(long_horizon: int):
    """The two Fig. 2–4 rollouts: same initial state and force, σ = 1e-3."""
    cfg = TrainConfig(scenario="clean")
    rng = np.random.default_rng(FIG_SEED)
    forces = np.repeat(random_forces(rng, 1, long_horizon, cfg.dt, cfg.force_amplitude, cfg.force_band), 2, axis=0)
    s0 = np.repeat(np.array([FIG_STATE0]), 2, axis=0)
    clean = physalpaca.simulate_batch(np.array(CONFIGS), s0, forces, dt=cfg.dt, substeps=cfg.substeps)
    observed = clean + NOISE_STD["clean"] * rng.standard_normal(clean.shape)
    return clean, observed, forces


def residual_trace(weights: Path, states, forces):
    """``residual``'s θ_net posterior after each transition of one rollout,
    as z-scores against the prior, (μ_t − μ₀)/√diag P₀, and their 90% half-widths."""
    est = estimator("residual", weights)
    mu0, P0 = est.prior()
    sd0 = np.sqrt(np.diag(P0))
    z, half = [], []
    for k in range(len(forces)):
        est.update(states[k], float(forces[k]), states[k + 1])
        mu, P = est.posterior()
        z.append((mu - mu0) / sd0)
        half.append(plots.Z90 * np.sqrt(np.diag(P)) / sd0)
    return np.array(z), np.array(half)


def named_switch(weights: Path, long_horizon: int):
    """Fig. 5's rollout: the named switch of ``switch.NAMED`` at mid-rollout."""
    rng = np.random.default_rng(FIG_SEED + 1)
    t_change = long_horizon // 2
    pairs = np.array([switch.NAMED])
    states, forces = switch.switching_rollouts(pairs, rng, horizon=long_horizon, t_change=t_change)
    specs = {
        "nominal-ls": ("nominal-ls", None, {}),
        "inverse-ls": ("inverse-ls", None, {}),
        "adaptive": ("est", "adaptive", {}),
        f"adaptive + forgetting (λ = {FORGETTING:g})": ("est", "adaptive", {"forgetting": FORGETTING}),
        "adaptive + detection": ("est", "adaptive", DETECTION),
    }
    if "nominal-ls" in physalpaca.Estimator.pretrained_names():
        specs["nominal-ls (Bayesian) + detection"] = ("est", "nominal-ls", DETECTION)
    runs = {k: run_method(s, weights, states, forces) for k, s in specs.items()}
    return t_change, runs, {k: is_detector(s) for k, s in specs.items()}


# --------------------------------------------------------------------------- report

def _f(x, fmt="{:.3f}"):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float) and math.isinf(x):
        return "never"
    return fmt.format(x)


def _p(x):
    return _f(None if x is None else 100 * x, "{:.1f}%")


COLUMNS = ([(f"NLL@{n}", f"nll@{n}", _f) for n in NLL_AT] + [(f"nRMSE@{n}", f"rmse@{n}", _f) for n in NLL_AT]
           + [("cov90", "coverage90", _p)] + [(f"m_p@{n}", f"mp@{n}", _p) for n in PARAM_AT]
           + [(f"l@{n}", f"l@{n}", _p) for n in PARAM_AT]
           + [("delay [steps]", "median_delay", lambda x: _f(x, "{:.0f}")), ("missed", "missed", _p),
              ("FA/1000", "false_alarms_per_1000", lambda x: _f(x, "{:.2f}"))])


def results_table(rows: dict) -> str:
    head = "| method | " + " | ".join(c[0] for c in COLUMNS) + " |\n|---|" + "---:|" * len(COLUMNS) + "\n"
    return head + "\n".join(f"| {name} | " + " | ".join(fmt(m.get(key)) for _, key, fmt in COLUMNS) + " |"
                            for name, m in rows.items()) + "\n"


def shape_table(rows: dict) -> str:
    out = ["| model | error lag-1 autocorrelation ρ₁ | roughness (RMS of step-to-step change) | nRMSE over all steps "
           "| m_p 90% cover @50 | l 90% cover @50 |", "|---|---:|---:|---:|---:|---:|"]
    for name, m in rows.items():
        if "rho1" in m:
            out.append(f"| {name} | {_f(m['rho1'])} | {_f(m['rough'], '{:.4f}')} | {_f(m['nrmse_all'], '{:.4f}')} | "
                       f"{_p(m.get('mp_cover@50'))} | {_p(m.get('l_cover@50'))} |")
    return "\n".join(out) + "\n"


#: λ_param → weights of the ablation fits (``adaptive``, 12 000 iterations,
#: seed 0, only λ_param differs; λ = 0.1 is the shipped ``adaptive``, whose
#: outputs equal those of its ablation refit).
ABLATION_LAMBDAS = {0.0: ABLATION_DIR / "adaptive-lambda0.safetensors", 0.1: None,
                    0.3: ABLATION_DIR / "adaptive-lambda0.3.safetensors", 1.0: ABLATION_DIR / "adaptive-lambda1.safetensors"}


def ablation_lambda(weights: Path, n: int, horizon: int) -> dict:
    """The λ_param ablation measured on the clean held-out tasks through the
    Rust estimator: λ → metrics (as the scenario rows, with the 90% interval
    coverage of m_p and l)."""
    batch = scenario_tasks("clean", n, horizon)
    y = np.diff(batch.states, axis=1)
    scale = y.reshape(-1, 4).std(axis=0)
    truth = batch.params[:, :2]
    rows = {}
    for lam, path in ABLATION_LAMBDAS.items():
        if path is not None and not path.exists():
            tqdm.write(f"{PROG}: {path} not found (install train/ editable from a checkout); λ_param = {lam:g} skipped",
                       file=sys.stderr)
            continue
        est = estimator("adaptive", weights) if path is None else physalpaca.Estimator.from_file(path)
        run = quality.run_estimator(est, batch.states, batch.forces)
        m = quality.metrics(y, run, truth, scale)
        m.update(param_coverage(run, truth, PARAM_AT))
        rows[f"{lam:g}"] = m
    return rows


def ablation_lambda_section(rows: dict) -> str:
    out = ["Measured by this run on the `clean` tasks above, through the Rust estimator. The fits are `adaptive` "
           "with only λ_param changed (12 000 iterations, seed 0; `train/ablation/*.safetensors`, fitted by "
           "`python -m physalpaca_train.ablation --lambdas 0 0.3 1` into `train/runs/ablation/`, about 7–12 minutes "
           "each, see `docs/ablation_lambda.md`); λ_param = 0.1 is the shipped `adaptive`.", "",
           "| λ_param | NLL@20 | nRMSE@20 | cov90 | m_p@10 | m_p@20 | m_p@50 | l@10 | l@20 | l@50 | "
           "m_p 90% cover @20 | l 90% cover @20 |",
           "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for lam, m in rows.items():
        out.append(f"| {lam} | {_f(m.get('nll@20'))} | {_f(m.get('rmse@20'))} | {_p(m.get('coverage90'))} | "
                   + " | ".join(_p(m.get(f"{k}@{n}")) for k in ("mp", "l") for n in (10, 20, 50))
                   + f" | {_p(m.get('mp_cover@20'))} | {_p(m.get('l_cover@20'))} |")
    zero, shipped = rows.get("0", {}), rows.get("0.1", {})
    if "mp@20" in zero and "mp@20" in shipped and "nll@20" in zero:
        out += ["", f"Reading: without the parameter term (λ_param = 0) the next-step NLL@20 is "
                f"{_f(zero['nll@20'])} against {_f(shipped['nll@20'])}, but m_p is {_p(zero['mp@20'])} off after 20 "
                f"transitions (λ_param = 0.1: {_p(shipped['mp@20'])}) and its 90% interval holds the truth in "
                f"{_p(zero.get('mp_cover@20'))} of tasks: the prediction loss alone lets the network absorb the "
                "physics, and the physical block stops meaning m_p (DESIGN §5)."]
    return "\n".join(out) + "\n"


def claims(res: dict) -> list:
    """The report's claims, each with the numbers that test it and a verdict
    by the stated criterion. Returns (claim, evidence, verdict) triples."""
    out = []
    c = res["scenarios"]["clean"]["rows"]
    o = res["scenarios"].get("out-of-range", {}).get("rows", {})
    sw = res["scenarios"]["switch"]["rows"]

    def g(rows, name, key):
        return rows.get(name, {}).get(key)

    if all("rho1" in c.get(v, {}) for v in ("alpaca", "residual", "adaptive")):
        ra, rr, rd = (c[v]["rho1"] for v in ("alpaca", "residual", "adaptive"))
        others = [v for v in PREDICTORS if v != "alpaca" and "rho1" in c.get(v, {})]
        if ra < 0:
            verdict = "holds" + ("" if all(c[v]["rho1"] > ra for v in others) else
                                 ", but the other variants' errors alternate as much or more")
        else:
            persistent = all(c[v]["rho1"] < ra for v in others)
            verdict = (f"does not hold in the step-to-step sense: alpaca's error is positively correlated step to step "
                       f"(ρ₁ {ra:+.2f}), it swings slowly (Fig. 3) rather than alternating after each update"
                       + ("; its error is the most persistent of the variants" if persistent else ""))
        out.append(("ALPaCA alone has oscillating errors (overshoot, then correction)",
                    f"lag-1 autocorrelation ρ₁ of the one-step error against the noise-free increment, clean tasks: "
                    f"alpaca {ra:+.3f}, residual {rr:+.3f}, adaptive {rd:+.3f} (ρ₁ < 0: an error tends to be followed "
                    "by one of opposite sign)", verdict))
        ea, er = c["alpaca"]["rough"], c["residual"]["rough"]
        na, nr = c["alpaca"]["nrmse_all"], c["residual"]["nrmse_all"]
        oa, orr = g(o, "alpaca", "nrmse_all"), g(o, "residual", "nrmse_all")
        # A measure improves when it falls by more than 2% (smaller changes are within task-to-task noise).
        better = (er < 0.98 * ea) + (nr < 0.98 * na) + (oa is not None and orr is not None and orr < 0.98 * oa)
        out.append(("Adding the nominal model (residual) reduces the oscillations and the error",
                    f"alpaca → residual: roughness (RMS step-to-step change of the error) {ea:.5f} → {er:.5f}; nRMSE "
                    f"over all steps {na:.4f} → {nr:.4f} (clean), {_f(oa, '{:.4f}')} → {_f(orr, '{:.4f}')} (out of "
                    "range)",
                    {3: "holds", 2: "mostly holds (2 of 3 measures improve by > 2%)",
                     1: "mostly does not hold (1 of 3 measures improves by > 2%)",
                     0: "does not hold (no measure improves by > 2%)"}[better]))
        names = [v for v in PREDICTORS if "rough" in c.get(v, {})]
        smooth = min(names, key=lambda v: c[v]["rough"])
        low = min(names, key=lambda v: c[v]["nrmse_all"])
        lownll = min(names, key=lambda v: c[v].get("nll@20", math.inf))
        ev = "; ".join(f"{v}: roughness {c[v]['rough']:.5f}, nRMSE {c[v]['nrmse_all']:.4f}, NLL@20 "
                       f"{_f(c[v].get('nll@20'))}" for v in names)
        if smooth == low == "adaptive":
            verdict = "holds"
        else:
            gap_r = c["adaptive"]["rough"] / c[smooth]["rough"] - 1
            gap_n = c["adaptive"]["nrmse_all"] / c[low]["nrmse_all"] - 1
            verdict = (f"does not hold as stated: smoothest is {smooth} (adaptive {100 * gap_r:+.0f}% rougher), lowest "
                       f"nRMSE {low} (adaptive {100 * gap_n:+.0f}%); lowest NLL@20 {lownll}")
        out.append(("The stacked model (adaptive) is the smoothest with the lowest average error", ev + " (clean)", verdict))
    ns = [n for n in PARAM_AT if f"mp@{n}" in c.get("adaptive", {})]
    if ns:
        a, n_, i = c["adaptive"], c["nominal-ls"], c["inverse-ls"]
        N = ns[-1]
        seq = lambda key: "/".join(_p(a[f"{key}@{n}"]) for n in ns)  # noqa: E731
        ev = (f"median relative error after {'/'.join(map(str, ns))} transitions, clean: adaptive m_p {seq('mp')}, "
              f"l {seq('l')}; 90% intervals hold the truth in {_p(a.get(f'mp_cover@{N}'))} (m_p) / "
              f"{_p(a.get(f'l_cover@{N}'))} (l) of tasks at {N}; nominal-ls m_p {_p(n_[f'mp@{N}'])}, l "
              f"{_p(n_[f'l@{N}'])}; inverse-ls m_p {_p(i[f'mp@{N}'])}, l {_p(i[f'l@{N}'])}; out of range adaptive m_p "
              f"{_p(g(o, 'adaptive', f'mp@{N}'))}, l {_p(g(o, 'adaptive', f'l@{N}'))}")
        ok = a[f"mp@{N}"] < 0.05 and a[f"l@{N}"] < 0.05 and a[f"mp@{N}"] <= a[f"mp@{ns[0]}"]
        beats_inv = a[f"mp@{N}"] < i[f"mp@{N}"] and a[f"l@{N}"] < i[f"l@{N}"]
        verdict = (f"holds (within 5% by {N} transitions, far better than the report's least squares)" if ok else
                   f"does not hold (not within 5% after {N} transitions)")
        if ok and not beats_inv:
            verdict += "; but the inverse-dynamics least squares is more accurate still on clean data"
        out.append(("adaptive's physical parameters converge to the truth", ev, verdict))
    if "mp@50" in sw.get("adaptive", {}):
        a, d = sw["adaptive"], sw["adaptive + detection"]
        fkey = next(k for k in sw if k.startswith("adaptive + forgetting"))
        f = sw[fkey]
        ev = (f"switch scenario, new parameters' median errors 20/50 transitions after the change: adaptive m_p "
              f"{_p(a.get('mp@20'))}/{_p(a.get('mp@50'))}, l {_p(a.get('l@20'))}/{_p(a.get('l@50'))}; {fkey} m_p "
              f"{_p(f.get('mp@20'))}/{_p(f.get('mp@50'))}; adaptive + detection m_p {_p(d.get('mp@20'))}/"
              f"{_p(d.get('mp@50'))}, l {_p(d.get('l@20'))}/{_p(d.get('l@50'))}, median delay "
              f"{_f(d.get('median_delay'), '{:.0f}')} steps, {_f(d.get('false_alarms_per_1000'), '{:.2f}')} false "
              f"alarms / 1000 steps; inverse-ls m_p {_p(sw['inverse-ls'].get('mp@50'))}")
        info = res["scenarios"]["switch"]["info"]
        ev += (f"; an estimate left at the old parameters would be {_p(info.get('unchanged_mp'))} (m_p) / "
               f"{_p(info.get('unchanged_l'))} (l) off")
        slow = a.get("mp@50", 0) > 0.1 or a.get("l@50", 0) > 0.1
        verdict = ("partly: without detection adaptive moves toward the new values but is still "
                   f"{_p(a.get('mp@50'))} (m_p) off after 50 transitions; with detection it re-identifies within "
                   f"{_p(d.get('mp@50'))}" if slow else "holds: adaptive re-identifies after the change without help")
        out.append(("adaptive adapts after a mid-rollout change", ev, verdict))
    a, r = c.get("adaptive", {}), c.get("adaptive-orth", {})
    if "nll@20" in a and "nll@20" in r:
        ev = (f"clean: NLL@20 {a['nll@20']:.3f} vs {r['nll@20']:.3f}, nRMSE@20 {a['rmse@20']:.3f} vs {r['rmse@20']:.3f}, "
              f"m_p@20 {_p(a.get('mp@20'))} vs {_p(r.get('mp@20'))}, l@20 {_p(a.get('l@20'))} vs {_p(r.get('l@20'))} "
              "(adaptive vs adaptive-orth)")
        helps = r["nll@20"] < a["nll@20"] and r.get("mp@20", 1) < a.get("mp@20", 0)
        out.append(("The orthogonality term does not help", ev,
                    "does not hold: adaptive-orth is better" if helps else "holds: adaptive-orth is no better"))
    probe = res.get("residual_probe")
    if probe:
        ev = (f"a cross-validated linear probe reads m_p from residual's θ_net after {probe['n']} transitions with median "
              f"error {_p(probe['probe_mp'])} (l {_p(probe['probe_l'])}); the constant guess (0.3 kg, 1.0 m) is "
              f"{_p(probe['const_mp'])} ({_p(probe['const_l'])}); adaptive's direct read-out "
              f"{_p(c['adaptive'].get('mp@50'))} ({_p(c['adaptive'].get('l@50'))})")
        out.append(("residual's adapted weights have no physical meaning", ev,
                    "holds for a direct read-out (θ_net is not m_p or l); "
                    + ("yet a fitted probe decodes much of (m_p, l) from them: the information is there, the meaning "
                       "is not" if probe["probe_mp"] < 0.5 * probe["const_mp"] else
                       "a fitted linear probe does not decode them well either")))
    return out


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.release()}, Python {platform.python_version()}"


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


SCENARIO_TEXT = {
    "clean": "held-out tasks from the training ranges, σ = 1e-3 (the quality table's in-range set)",
    "noisy": "training ranges, observation noise σ = 1e-2 (the shipped models were trained at σ = 1e-3)",
    "friction": "training ranges with cart friction b_c ∈ [0, 1] N·s/m and pivot damping b_p ∈ [0, 0.05] N·m·s/rad "
                "per task, unknown to the nominal model; `adaptive-friction` was trained on this scenario",
    "switch": "(m_p, l) redrawn once at mid-rollout (both move ≥ 25%, training ranges); all metrics count from the "
              "change (NLL@n: the prediction after n new-parameter transitions; errors: of the new parameters); "
              "false alarms on as many rollouts without a change",
    "out-of-range": "m_p ∈ [0.05, 0.7] kg, l ∈ [0.3, 2.0] m, not both inside the training box (the quality table's set)",
}


def write_markdown(res: dict, figs: dict, out: Path) -> str:
    md = [
        "# Reproducing the report's experiments",
        "",
        f"Generated by one run of `{res['command']}` on {res['machine']} (physalpaca {res['physalpaca']}, commit "
        f"{res['commit']}): {res['wall_s']:.0f} s wall. Every number and figure on this page is that run's output; "
        "nothing was trained. Definitions: `train/physalpaca_train/reproduce.py` and `quality.py`.",
        "",
        "## The report's claims",
        "",
        "| claim | measured | verdict |",
        "|---|---|---|",
    ]
    md += [f"| {a} | {b} | {v} |" for a, b, v in res["claims"]]
    md += ["", "## Figures", ""]
    for key, (path, caption) in figs.items():
        md += [f"**{key}.** {caption}", "", f"![{key}]({path.relative_to(out).as_posix()})", ""]
    md += ["## Results by scenario", "",
           "NLL: mean negative log predictive density of the next transition after n transitions (nats, 4-dimensional "
           "increment, with the log 2π term). nRMSE: one-step RMSE after n, each component divided by the scenario's "
           "standard deviation of that increment, averaged. cov90: share of (task, step ≥ 1, component) inside the 90% "
           "predictive interval. m_p@n, l@n: median |estimate − truth| / truth after n transitions. delay: median "
           "transitions from the change to the first detection; missed: share never detected; FA/1000: alarm onsets "
           "per 1000 transitions without a change. `nominal-ls` predicts with a plug-in variance (its mean squared "
           "residual); `nominal-ls (Bayesian)` is the wheel's `Estimator.pretrained('nominal-ls')` (the nominal block alone "
           "with a physical prior and a stated noise), with `+ detection` the same change detector; `inverse-ls` "
           "predicts nothing. `adaptive + detection`: K = 16 run-length hypotheses, hazard 0.01, "
           "window 3, threshold 0.9.", ""]
    for name, sc in res["scenarios"].items():
        info = sc["info"]
        md += [f"### `{name}`: {SCENARIO_TEXT[name]}", "",
               f"{info['tasks']} tasks of {info['transitions']} transitions.", "", results_table(sc["rows"])]
    md += ["### Shape of the one-step error (clean tasks)", "",
           "Over steps 1..T−1 of every clean task, errors normalized as nRMSE. ρ₁ < 0 means an error tends to be "
           "followed by one of opposite sign.", "", shape_table(res["scenarios"]["clean"]["rows"])]
    a, r = res["scenarios"]["clean"]["rows"].get("adaptive"), res["scenarios"]["clean"]["rows"].get("adaptive-orth")
    md += ["## Orthogonality ablation (measured by this run)", "", "`adaptive` (λ_orth = 0) against `adaptive-orth` "
           "(λ_orth = 0.1, otherwise the same recipe), on every scenario above:", "",
           "| scenario | model | NLL@20 | nRMSE@20 | cov90 | m_p@20 | l@20 | m_p@50 | l@50 |",
           "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, sc in res["scenarios"].items():
        for v in ("adaptive", "adaptive-orth"):
            m = sc["rows"].get(v, {})
            md.append(f"| {name} | {v} | {_f(m.get('nll@20'))} | {_f(m.get('rmse@20'))} | {_p(m.get('coverage90'))} | "
                      f"{_p(m.get('mp@20'))} | {_p(m.get('l@20'))} | {_p(m.get('mp@50'))} | {_p(m.get('l@50'))} |")
    md += ["", "## λ_param ablation", "", ablation_lambda_section(res["ablation_lambda"]), "## Stage timings", "",
           "| stage | seconds |", "|---|---:|"]
    md += [f"| {k} | {v:.1f} |" for k, v in res["stages"].items()]
    return "\n".join(md) + "\n"


# --------------------------------------------------------------------------- main

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="directory for results.md, results.json and figures/")
    ap.add_argument("--tasks", type=int, default=200, help="tasks per scenario (default 200)")
    ap.add_argument("--horizon", type=int, default=60, help="transitions per task of the non-switching scenarios")
    ap.add_argument("--long-horizon", type=int, default=200,
                    help="transitions of the switch scenario (change at half) and of the figure rollouts")
    ap.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS, help="directory of <model>.safetensors")
    args = ap.parse_args(argv)
    if args.tasks < 1 or args.horizon < 4 or args.long_horizon < 8:
        ap.error("need --tasks >= 1, --horizon >= 4, --long-horizon >= 8")
    argv_list = list(sys.argv[1:] if argv is None else argv)
    command = " ".join([PROG, *argv_list])
    t0 = time.perf_counter()
    out: Path = args.out
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)

    scenarios = ["clean", "out-of-range", "noisy", "friction", "switch"]
    stage_names = [f"scenario {s}" for s in scenarios] + ["Figs. 2-4 rollouts", "Fig. 5 switch", "residual probe",
                                                          "λ_param ablation", "write"]
    stages: dict = {}
    res: dict = {"command": command, "machine": machine(), "physalpaca": physalpaca.__version__,
                 "commit": git_commit(), "scenarios": {}}
    bar = tqdm(total=len(stage_names), desc="reproduce", unit="stage", file=sys.stderr, dynamic_ncols=True)

    def stage(name):
        stages[name] = time.perf_counter()
        bar.set_postfix_str(name)

    def done(name):
        stages[name] = time.perf_counter() - stages[name]
        bar.update(1)
        tqdm.write(f"{PROG}: {name} done in {stages[name]:.1f} s", file=sys.stderr)

    clean_runs = None
    for s in scenarios:
        stage(f"scenario {s}")
        rows, info, raw = evaluate_scenario(s, args.tasks, args.horizon, args.long_horizon, args.weights,
                                            keep_runs=(s == "clean"))
        if raw is not None:
            clean_runs = raw
        res["scenarios"][s] = {"info": info, "rows": rows}
        done(f"scenario {s}")

    figs = {}
    stage("Figs. 2-4 rollouts")
    clean, observed, forces = figure_rollouts(args.long_horizon)
    dt = TrainConfig().dt
    T = forces.shape[1]
    t = dt * np.arange(1, T + 1)  # time of the predicted state s_{k+1}
    runs = {v: [quality.run_estimator(estimator(v, args.weights), observed[c:c + 1], forces[c:c + 1])
                for c in range(len(CONFIGS))] for v in PREDICTORS}
    first = lambda r: {k: (None if v is None else v[0]) for k, v in r.items()}  # noqa: E731
    runs = {v: [first(r) for r in rs] for v, rs in runs.items()}
    figs["Fig. 2"] = (plots.fig2_predictions(figdir / "fig2_predictions.png", t, CONFIGS, clean[:, 1:], observed,
                                             runs["alpaca"], "alpaca"),
                      "`alpaca`'s one-step predictions of the state against the noise-free truth (black), 90% "
                      "predictive band shaded (after the first steps it is narrower than the lines); same initial "
                      "state and force for both configurations, B's length outside the training range.")
    y_fig = np.diff(clean, axis=1)  # noise-free increments: the error is the model's, not the sensor's
    figs["Fig. 3"] = (plots.fig3_errors(figdir / "fig3_errors.png", t, CONFIGS, y_fig, runs),
                      "One-step prediction error (noise-free increment − predictive mean) of each variant on the "
                      "Fig. 2 rollouts, with its 90% predictive band (which includes the learned observation noise); "
                      "the y range is set by the errors after the first second.")
    runs_c, y_c, scale_c = clean_runs
    curves = {}
    for v in PREDICTORS:
        e = np.mean(np.abs(y_c - runs_c[v]["pred_mean"]) / scale_c, axis=2)
        curves[v] = (np.median(e, 0), np.quantile(e, 0.05, 0), np.quantile(e, 0.95, 0))
    figs["Fig. 3b"] = (plots.fig3_tasks(figdir / "fig3b_errors_tasks.png", np.arange(y_c.shape[1]), curves,
                                        y_c.shape[0]),
                       "Component-averaged normalized |one-step error| (against the noise-free increment) after each "
                       "number of transitions seen, over the clean held-out tasks (median, 5–95% band across tasks).")
    nls = quality.run_nominal_ls(observed, forces)
    ils = quality.run_inverse_ls(observed, forces)
    estimates = {
        "nominal-ls": [(nls["params"][c], None) for c in range(len(CONFIGS))],
        "inverse-ls": [(ils["params"][c], None) for c in range(len(CONFIGS))],
        "adaptive": [(runs["adaptive"][c]["params"], runs["adaptive"][c]["params_std"]) for c in range(len(CONFIGS))],
    }
    if "nominal-ls" in physalpaca.Estimator.pretrained_names():
        bay = quality.run_estimator(estimator("nominal-ls", args.weights), observed, forces)
        estimates["nominal-ls (Bayesian)"] = [(bay["params"][c], bay["params_std"][c]) for c in range(len(CONFIGS))]
    traces = [residual_trace(args.weights, observed[c], forces[c]) for c in range(len(CONFIGS))]
    moved = np.argsort(-np.abs(traces[0][0][-1]))[:RESIDUAL_SHOWN]
    figs["Fig. 4"] = (plots.fig4_parameters(figdir / "fig4_parameters.png", t, CONFIGS, estimates,
                                            [z[:, moved] for z, _ in traces], [h[:, moved] for _, h in traces]),
                      "Estimates of m_p and l (90% bands where the method has one) against the truth (black dashed); "
                      "bottom: `residual` adapts only θ_net, shown as z-scores against its prior (the same "
                      f"{RESIDUAL_SHOWN} weights in both columns).")
    fig_rows = {}
    for c, cfg in enumerate(CONFIGS):
        key = f"config {'AB'[c]} ({cfg[0]:g} kg, {cfg[1]:g} m)"
        fig_rows[key] = {}
        for name, per in estimates.items():
            est = per[c][0]
            fig_rows[key][name] = {f"{p}@{n}": float(abs(est[n - 1, j] / cfg[j] - 1))
                                   for n in PARAM_AT if n <= T for j, p in enumerate(("mp", "l"))}
        for v in PREDICTORS:
            fig_rows[key][v] = error_shape(y_fig[c:c + 1], {"pred_mean": runs[v][c]["pred_mean"][None]}, scale_c)
    res["figure_rollouts"] = fig_rows
    done("Figs. 2-4 rollouts")

    stage("Fig. 5 switch")
    t_change, sruns, detectors = named_switch(args.weights, args.long_horizon)
    ests = {k: (r["params"][0], None if r.get("params_std") is None else r["params_std"][0]) for k, r in sruns.items()}
    probs = {k: sruns[k]["change_prob"][0] for k, d in detectors.items() if d}
    figs["Fig. 5"] = (plots.fig5_switch(figdir / "fig5_switch.png", t, dt * t_change, switch.NAMED[0], switch.NAMED[1],
                                        ests, probs, DETECTION["threshold"]),
                      "Estimates through a change at mid-rollout (truth black dashed); bottom: the detector's "
                      f"probability that a change happened within the last {DETECTION['window']} steps.")
    after = np.array(switch.NAMED[1])
    res["fig5"] = {k: {f"{p}@+{n}": float(abs(e[t_change + n - 1, j] / after[j] - 1))
                       for n in (10, 20, 50) if t_change + n - 1 < T for j, p in enumerate(("mp", "l"))}
                   for k, (e, _) in ests.items()}
    for k, d in detectors.items():
        if d:
            delays = switch.detection_delays(sruns[k]["detected"], t_change)
            res["fig5"][k]["delay"] = float(delays[0])
    done("Fig. 5 switch")

    stage("residual probe")
    res["residual_probe"] = residual_probe(args.weights, scenario_tasks("clean", args.tasks, args.horizon),
                                           min(50, args.horizon))
    done("residual probe")

    stage("λ_param ablation")
    res["ablation_lambda"] = ablation_lambda(args.weights, args.tasks, args.horizon)
    done("λ_param ablation")

    stage("write")
    res["claims"] = claims(res)
    res["stages"] = {}
    res["wall_s"] = 0.0
    stages_now = {k: v for k, v in stages.items() if k != "write"}
    res["stages"] = stages_now
    res["wall_s"] = time.perf_counter() - t0
    text = write_markdown(res, figs, out)
    (out / "results.md").write_text(text)
    res["figures"] = {k: p.relative_to(out).as_posix() for k, (p, _) in figs.items()}
    (out / "results.json").write_text(json.dumps(res, indent=2, default=float, allow_nan=True))
    done("write")
    bar.close()
    print(text)
    print(f"{PROG}: wrote {out / 'results.md'}, {out / 'results.json'} and {len(figs)} figures in "
          f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
