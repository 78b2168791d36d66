"""The stages of ``physalpaca-train reproduce``: the task sets, the methods
and the experiments, each returning the numbers (and figures) of its part
of the report. The report itself is ``reproduce_report``, the reading of the
claims ``claims``, the command and its stage timings ``reproduce``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import physalpaca
from tqdm import tqdm

from . import plots, quality, switch
from .config import DEFAULT_LAMBDA_PARAM, TrainConfig
from .data import TaskBatch, random_forces, sample_tasks
from .switch import DETECTION, FORGETTING
from .variants import NOISE_STD, REPO, SHIPPED, VARIANTS, weights_path

PROG = "physalpaca-train reproduce"
ABLATION_DIR = REPO / "train" / "ablation"

#: Fig. 2–4 configurations (m_p [kg], l [m]); B's length is outside the training range.
CONFIGS = ((0.2, 0.8), (0.45, 1.8))
FIG_STATE0 = (0.0, 0.0, 0.5, 0.0)
FIG_SEED = 2_718
SCENARIO_SEED = {"noisy": 16_180, "friction": 14_142, "switch": 17_320}
#: Weights moved most, shown for ``residual`` in Fig. 4.
RESIDUAL_SHOWN = 4
NLL_AT, PARAM_AT = quality.NLL_AT, quality.PARAM_AT

# --------------------------------------------------------------------------- methods

def estimator(name: str, weights: Path, **kwargs) -> physalpaca.Estimator:
    """A shipped model by name: from ``weights/<name>.safetensors`` when that
    file exists, else the wheel's ``Estimator.pretrained``."""
    path = weights_path(name, weights)
    if path.exists():
        return physalpaca.Estimator.from_file(path, **kwargs)
    return physalpaca.Estimator.pretrained(name, **kwargs)


def methods(scenario: str) -> dict:
    """Label → (kind, model name, estimator options) of the rows of one scenario."""
    rows = {name: ("est", name, {}) for name in SHIPPED}
    rows["adaptive + detection"] = ("est", "adaptive", DETECTION)
    if scenario == "switch":
        rows[f"adaptive + forgetting (λ = {FORGETTING:g})"] = ("est", "adaptive", {"forgetting": FORGETTING})
    rows["nominal-ls (Bayesian)"] = ("est", "nominal-ls", {})
    rows["nominal-ls (Bayesian) + detection"] = ("est", "nominal-ls", DETECTION)
    rows["nominal-ls"] = ("nominal-ls", None, {})
    rows["inverse-ls"] = ("inverse-ls", None, {})
    for name in physalpaca.ForceSpaceEstimator.pretrained_names():
        rows[name] = ("force", name, {})
        rows[f"{name} + detection"] = ("force", name, DETECTION)
    return rows


def run_method(spec, weights: Path, states, forces) -> dict:
    kind, name, kwargs = spec
    if kind == "est":
        return quality.run_estimator(estimator(name, weights, **kwargs), states, forces)
    if kind == "force":
        return quality.run_force_estimator(physalpaca.Estimator.pretrained(name, **kwargs), states, forces)
    if kind == "nominal-ls":
        return quality.run_nominal_ls(states, forces)
    return quality.run_inverse_ls(states, forces)


def is_detector(spec) -> bool:
    return spec[0] in ("est", "force") and spec[2].get("max_hypotheses", 1) > 1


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
    """Share of tasks whose 90% interval of m_p (and of l) holds the truth
    after n: the estimator's own interval (``params_lo``, ``params_hi``, the
    belief's quantiles) where the run has one, else ``params ± 1.645·std``."""
    out = {}
    if run.get("params_std") is None:
        return out
    T = run["params"].shape[1]
    own = run.get("params_lo") is not None and run.get("params_hi") is not None
    for n in at:
        if n - 1 < T:
            if own:
                inside = (run["params_lo"][:, n - 1] <= truth) & (truth <= run["params_hi"][:, n - 1])
            else:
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
                                 if k in ("params", "params_std", "params_lo", "params_hi")}, truth, PARAM_AT))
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
    specs["nominal-ls (Bayesian) + detection"] = ("est", "nominal-ls", DETECTION)
    runs = {k: run_method(s, weights, states, forces) for k, s in specs.items()}
    return t_change, runs, {k: is_detector(s) for k, s in specs.items()}


#: λ_param → weights of the ablation fits (``adaptive`` on the report's clean
#: tasks, 12 000 iterations, seed 0, only λ_param differs; λ = 0.1, the
#: default, is the file shipped as ``adaptive`` until the wide retrain of
#: issue #16, without its fitted noise shape and floor, as the refits are).
ABLATION_LAMBDAS = {lam: weights_path(f"adaptive-lambda{lam:g}", ABLATION_DIR) for lam in (0.0, DEFAULT_LAMBDA_PARAM, 0.3, 1.0)}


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
        if not path.exists():
            tqdm.write(f"{PROG}: {path} not found (install train/ editable from a checkout); λ_param = {lam:g} skipped",
                       file=sys.stderr)
            continue
        est = physalpaca.Estimator.from_file(path)
        run = quality.run_estimator(est, batch.states, batch.forces)
        m = quality.metrics(y, run, truth, scale)
        m.update(param_coverage(run, truth, PARAM_AT))
        rows[f"{lam:g}"] = m
    return rows


# --------------------------------------------------------------------------- figures

def figure_times(T: int) -> np.ndarray:
    """Time of the predicted state s_{k+1} of each of the T transitions of a figure rollout."""
    return TrainConfig().dt * np.arange(1, T + 1)


def figures_2_4(figdir: Path, weights: Path, long_horizon: int, clean_runs) -> tuple[dict, dict]:
    """Figs. 2, 3, 3b and 4: the figures (key → (path, caption)) and the
    figure rollouts' numbers. ``clean_runs`` are the raw runs of the
    ``clean`` scenario (:func:`evaluate_scenario` with ``keep_runs``), for Fig. 3b."""
    figs = {}
    clean, observed, forces = figure_rollouts(long_horizon)
    T = forces.shape[1]
    t = figure_times(T)
    runs = {v: [quality.run_estimator(estimator(v, weights), observed[c:c + 1], forces[c:c + 1])
                for c in range(len(CONFIGS))] for v in VARIANTS}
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
    for v in VARIANTS:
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
    bay = quality.run_estimator(estimator("nominal-ls", weights), observed, forces)
    estimates["nominal-ls (Bayesian)"] = [(bay["params"][c], bay["params_std"][c]) for c in range(len(CONFIGS))]
    traces = [residual_trace(weights, observed[c], forces[c]) for c in range(len(CONFIGS))]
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
        for v in VARIANTS:
            fig_rows[key][v] = error_shape(y_fig[c:c + 1], {"pred_mean": runs[v][c]["pred_mean"][None]}, scale_c)
    return figs, fig_rows


def figure_5(figdir: Path, weights: Path, long_horizon: int) -> tuple[tuple, dict]:
    """Fig. 5 (path, caption) and its numbers: the errors after the named switch and the detection delays."""
    t = figure_times(long_horizon)
    T = len(t)
    t_change, sruns, detectors = named_switch(weights, long_horizon)
    ests = {k: (r["params"][0], None if r.get("params_std") is None else r["params_std"][0]) for k, r in sruns.items()}
    probs = {k: sruns[k]["change_prob"][0] for k, d in detectors.items() if d}
    fig = (plots.fig5_switch(figdir / "fig5_switch.png", t, TrainConfig().dt * t_change, switch.NAMED[0],
                             switch.NAMED[1], ests, probs, DETECTION["threshold"]),
           "Estimates through a change at mid-rollout (truth black dashed); bottom: the detector's "
           f"probability that a change happened within the last {DETECTION['window']} steps.")
    after = np.array(switch.NAMED[1])
    rows = {k: {f"{p}@+{n}": float(abs(e[t_change + n - 1, j] / after[j] - 1))
                for n in (10, 20, 50) if t_change + n - 1 < T for j, p in enumerate(("mp", "l"))}
            for k, (e, _) in ests.items()}
    for k, d in detectors.items():
        if d:
            delays = switch.detection_delays(sruns[k]["detected"], t_change)
            rows[k]["delay"] = float(delays[0])
    return fig, rows
