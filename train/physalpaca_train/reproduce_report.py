"""The report of ``physalpaca-train reproduce``: ``results.md`` from the
numbers of the stages (``reproduce_stages``) and the claims (``claims``).
"""

from __future__ import annotations

import math
from pathlib import Path

from .quality import NLL_AT, PARAM_AT
from .switch import DETECTION


def num(x, fmt="{:.3f}"):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float) and math.isinf(x):
        return "never"
    return fmt.format(x)


def pct(x):
    """A share as a percentage: one decimal from 1% up, two significant
    digits below (0.045%, not 0.0%), 0.0% for zero."""
    if x is None or not math.isfinite(100 * x) or x == 0 or abs(100 * x) >= 1:
        return num(None if x is None else 100 * x, "{:.1f}%")
    return f"{100 * x:.2g}%"


COLUMNS = ([(f"NLL@{n}", f"nll@{n}", num) for n in NLL_AT] + [(f"nRMSE@{n}", f"rmse@{n}", num) for n in NLL_AT]
           + [("cov90", "coverage90", pct)] + [(f"m_p@{n}", f"mp@{n}", pct) for n in PARAM_AT]
           + [(f"l@{n}", f"l@{n}", pct) for n in PARAM_AT]
           + [("delay [steps]", "median_delay", lambda x: num(x, "{:.0f}")), ("missed", "missed", pct),
              ("FA/1000", "false_alarms_per_1000", lambda x: num(x, "{:.2f}"))])


def results_table(rows: dict) -> str:
    head = "| method | " + " | ".join(c[0] for c in COLUMNS) + " |\n|---|" + "---:|" * len(COLUMNS) + "\n"
    return head + "\n".join(f"| {name} | " + " | ".join(fmt(m.get(key)) for _, key, fmt in COLUMNS) + " |"
                            for name, m in rows.items()) + "\n"


def shape_table(rows: dict) -> str:
    out = ["| model | error lag-1 autocorrelation ρ₁ | roughness (RMS of step-to-step change) | nRMSE over all steps "
           "| m_p 90% cover @50 | l 90% cover @50 |", "|---|---:|---:|---:|---:|---:|"]
    for name, m in rows.items():
        if "rho1" in m:
            out.append(f"| {name} | {num(m['rho1'])} | {num(m['rough'], '{:.4f}')} | {num(m['nrmse_all'], '{:.4f}')} | "
                       f"{pct(m.get('mp_cover@50'))} | {pct(m.get('l_cover@50'))} |")
    return "\n".join(out) + "\n"



def ablation_lambda_section(rows: dict) -> str:
    out = ["Measured by this run on the `clean` tasks above, through the Rust estimator. The fits are `adaptive` "
           "with only λ_param changed (12 000 iterations, seed 0; `train/ablation/*.safetensors`, fitted by "
           "`python -m physalpaca_train.ablation --lambdas 0 0.3 1` into `train/runs/ablation/`, about 7–12 minutes "
           "each, see `docs/ablation_lambda.md`); λ_param = 0.1 is the report-recipe `adaptive` (shipped until the wide "
           "retrain of issue #16; its command in the file). All four are trained on the report's clean tasks, not the "
           "shipped recipe.", "",
           "| λ_param | NLL@20 | nRMSE@20 | cov90 | m_p@10 | m_p@20 | m_p@50 | l@10 | l@20 | l@50 | "
           "m_p 90% cover @20 | l 90% cover @20 |",
           "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for lam, m in rows.items():
        out.append(f"| {lam} | {num(m.get('nll@20'))} | {num(m.get('rmse@20'))} | {pct(m.get('coverage90'))} | "
                   + " | ".join(pct(m.get(f"{k}@{n}")) for k in ("mp", "l") for n in (10, 20, 50))
                   + f" | {pct(m.get('mp_cover@20'))} | {pct(m.get('l_cover@20'))} |")
    zero, shipped = rows.get("0", {}), rows.get("0.1", {})
    if "mp@20" in zero and "mp@20" in shipped and "nll@20" in zero:
        out += ["", f"Reading: without the parameter term (λ_param = 0) the next-step NLL@20 is "
                f"{num(zero['nll@20'])} against {num(shipped['nll@20'])}, but m_p is {pct(zero['mp@20'])} off after 20 "
                f"transitions (λ_param = 0.1: {pct(shipped['mp@20'])}) and its 90% interval holds the truth in "
                f"{pct(zero.get('mp_cover@20'))} of tasks: the prediction loss alone lets the network absorb the "
                "physics, and the physical block stops meaning m_p (docs/design.md#meta-loss)."]
    return "\n".join(out) + "\n"



SCENARIO_TEXT = {
    "clean": "held-out tasks from the training ranges, σ = 1e-3 (the quality table's in-range set)",
    "noisy": "training ranges, observation noise σ = 1e-2 (the top of the shipped recipe's σ range; the λ_param "
             "ablation, of the report's recipe, trained at σ = 1e-3)",
    "friction": "training ranges with cart friction b_c ∈ [0, 1] N·s/m and pivot damping b_p ∈ [0, 0.05] N·m·s/rad "
                "per task, unknown to the nominal model; the shipped recipe trains on it (`adaptive-friction` with friction in "
                "every task, the others with each coefficient zero a quarter of the time)",
    "switch": "(m_p, l) redrawn once at mid-rollout (both move ≥ 25%, training ranges); all metrics count from the "
              "change (NLL@n: the prediction after n new-parameter transitions; errors: of the new parameters); "
              "false alarms on as many rollouts without a change",
    "out-of-range": "m_p ∈ [0.05, 0.7] kg, l ∈ [0.3, 2.0] m, not both inside the training box (the quality table's set)",
}


def calibration_section(c: dict) -> list:
    """The calibration's targets (issue #16), carried from its own run."""
    md = ["## Honest uncertainty: the calibration's targets", ""]
    if "table" not in c:
        return md + [f"No calibration run was found (`{c.get('missing', 'calibration.json')}`): run "
                     "`physalpaca-train calibration --out docs` first (about 7 minutes), then this command.", ""]
    stale = (" **The code has changed since that run: rerun it.**" if c["stale"] else
             " The code under it is this page's.")
    md += [f"Carried from `{c['path']}`, written by `{c['command']}` at commit {c['commit']} "
           f"({c['tasks']} tasks × {c['steps']} transitions per condition, K = 16, the shipped defaults; "
           f"the adaptive models' process noise q = {c['q']:g}; docs/calibration.md has every row).{stale} "
           "Conditions met / measured, per method and target, over the no-change conditions (two excitation "
           "families that training never used, σ ∈ {1e-3, 3e-3, 1e-2}, with and without unmodelled friction, "
           "and a rigid rod):", "", c["table"], "Switch runs (m_p and l each change by ≥ 30% at a random step), "
           "σ = 1e-3:", "", c["switch"], "σ = 1e-2:", "", c["switch_noisy"],
           "Drift (m_p ramps by 50% over 500 steps):", "", c["drift"]]
    return md


def write_markdown(res: dict, figs: dict, out: Path) -> str:
    md = [
        "# Reproducing the report's experiments",
        "",
        f"Generated by one run of `{res['command']}` on {res['machine']} (physalpaca {res['physalpaca']}, commit "
        f"{res['commit']}): {res['wall_s']:.0f} s wall. Every number and figure on this page is that run's output; "
        "nothing was trained. Definitions: `train/physalpaca_train/reproduce_stages.py` (tasks, methods, metrics), `claims.py` and `quality.py`.",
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
           f"predicts nothing. `adaptive + detection`: K = {DETECTION['max_hypotheses']} run-length hypotheses, "
           f"hazard {DETECTION['hazard']:g}, window {DETECTION['window']}, threshold {DETECTION['threshold']:g}. "
           "`force-physics` and `force-learned` are the force-space estimators (`Estimator.pretrained(name)`, "
           "docs/force_space.md; `+ detection` the same detector): their nRMSE is that of the next-state "
           "prediction (the plant at the posterior mean, integrated over the step) over the tasks whose belief names "
           "a plant; that prediction carries no sensor noise, so it has no NLL or cov90 here (their own predictive "
           "is of the force-space rows).", ""]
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
            md.append(f"| {name} | {v} | {num(m.get('nll@20'))} | {num(m.get('rmse@20'))} | {pct(m.get('coverage90'))} | "
                      f"{pct(m.get('mp@20'))} | {pct(m.get('l@20'))} | {pct(m.get('mp@50'))} | {pct(m.get('l@50'))} |")
    md += ["", "## λ_param ablation", "", ablation_lambda_section(res["ablation_lambda"])]
    md += calibration_section(res.get("calibration") or {})
    md += ["## Stage timings", "",
           "| stage | seconds |", "|---|---:|"]
    md += [f"| {k} | {v:.1f} |" for k, v in res["stages"].items()]
    return "\n".join(md) + "\n"

