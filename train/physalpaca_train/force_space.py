"""Force-space identification against the forward models and inverse-ls (issue #17, item 5).

    python -m physalpaca_train.force_space --out DIR [--tasks 40] [--steps 1000] [--seed 17017] [--quick]

Writes ``DIR/force_space.md``, ``DIR/force_space.json`` and
``DIR/figures/force_space_errors.png``. Nothing is trained: every estimator
row runs the wheel (``Estimator.run_batch`` with the shipped weights,
``ForceSpaceEstimator.run_batch``, ``InverseLeastSquares``), and the same
``--seed`` gives the same numbers.

The tasks are those of :mod:`physalpaca_train.calibration` (its excitation
families, poles, initial states, forces and unit noise draws, through
``base_draws`` and ``condition_tasks``), plus two effects no estimator here
has a column for, simulated by ``physalpaca.simulate_batch`` with params
``[m_p, l, b_c, b_p, mu, tau]``:

- **actuator lag**: the applied force follows the commanded one (what every
  estimator sees) through a first-order lag of time constant
  tau ~ U[0.05, 0.15] s per task, actuator at rest at t = 0; no friction;
- **Coulomb friction** on the cart: mu·tanh(v / 0.01) with
  mu ~ U[0.2, 1.0] N per task; no viscous friction.

Both at σ = 1e-3 and with the poles, states, forces and noise of the
family's clean conditions, so a row differs from the clean one only by the
effect (tau and mu come from generators of their own, keyed by ``--seed``).
The calibration conditions kept: σ ∈ {1e-3, 3e-3, 1e-2} clean, viscous
friction (σ = 1e-3) and the uniform rod (σ = 1e-3); every condition under
both families (sines+steps, chirp). Switch runs: ``calibration.switch_tasks``
at σ = 1e-3 (seed) and 1e-2 (seed + 1), sines+steps.

Metrics (calibration's definitions: ``param_metrics``, ``one_step``,
``alarms_per_1000``, ``detection_metrics``, ``after_change``):

- errors: median |estimate / truth − 1| after n ∈ ``AT`` transitions (and T);
- parameter 90% coverage at 20 and 100: share of tasks whose 90% interval
  holds the truth, the estimator's own interval (``params_lo``/``params_hi``,
  the belief's 5% and 95% quantiles) as in calibration; the
  ``mean ± 1.645·std`` variant is in the json as ``mp_cover_std@n``;
- one-step 90% coverage over transitions ``START``..T−1: χ²(4) on the state
  increment for the forward models, χ²(2) on the 2-dimensional force-space
  rows (``one_step`` tells them apart by the run's ``observed``);
- false alarms per 1000 transitions: alarm onsets on the no-change runs;
- switch runs: median delay (inf counts as never), missed (no onset within
  ``MISS_WITHIN``), errors ``AFTER`` transitions after the change;
- errors are of the read-out's median ``params_median`` where a method
  reports it (``calibration.point``), else of its ``params_mean``.

``METHODS`` maps a label to ``(model, options)`` (run by ``calibration.run``;
``FORCE`` names the force-space estimator) or to a callable
``(states, forces, at) -> dict`` returning at least ``params_mean`` (N, T, 2)
and optionally the other outputs of ``run_batch``; ``EXTRA_METHODS`` is merged
into it by :func:`main` (the hook for a meta-learned force-space method), and
every extra method is judged against the targets next to the physics-only one.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import physalpaca
from tqdm import tqdm

from . import plots
from .calibration import (AFTER, CHI2_2_90, CHI2_4_90, DEFAULTS, FAMILIES, FORCE, FORCE_ROW, K, MISS_WITHIN, SIGMAS,
                          START, Base, Condition, Tasks, after_change, alarms_per_1000, base_draws, condition_tasks,
                          detection_metrics, intervals, inverse_ls, inverse_ls_variants, one_step, param_metrics,
                          point, rollouts, run, switch_tasks)
from .reproduce import git_commit, machine, timed_stage
from .reproduce_report import num, pct
from .reproduce_stages import param_coverage
from .variants import DEFAULT_WEIGHTS

PROG = "python -m physalpaca_train.force_space"
#: Transitions after which errors (and, at 20 and 100, coverage) are read; T is added.
AT = (3, 5, 10, 20, 100)
COVER_AT = (20, 100)
LAG_RANGE = (0.05, 0.15)  # tau [s]
COULOMB_RANGE = (0.2, 1.0)  # mu [N]
#: Effects of a condition: calibration's (none, viscous friction, rod) and the two new ones.
EFFECTS = {"none": "", "friction": ", friction", "rod": ", rod", "lag": ", actuator lag",
           "coulomb": ", Coulomb friction"}
UNMODELLED = ("lag", "coulomb")
#: Condition effects per family, each at σ = 1e-3 (``none``: every σ of ``SIGMAS``).
SWITCH_SIGMAS = (SIGMAS[0], SIGMAS[-1])
QUICK = {"tasks": 4, "steps": 150}
#: Issue #17's targets.
TARGETS: dict = {"early_ratio": 0.5, "early_n": 5, "late_n": 10, "l_fine": 0.005, "l_fine_n": 20, "mp_unmodelled": 0.05,
           "mp_unmodelled_n": 100, "fa": 1.0, "cov": (0.85, 0.95), "delay": 3.0, "missed": 0.05}
ADAPTIVE = "adaptive scaled"
ILS = "inverse-ls"
ILS_F = "inverse-ls (friction)"
#: The physics-only estimator without change detection (a diagnostic row: what the restarts cost).
FORCE_K1 = "force-physics K=1 scaled"
#: Misses listed per cell of the target table (worst first; the json has them all).
SHOW_MISSES = 3
#: The conditions of the figure.
FIGURE_CONDITIONS = (("sines+steps", SIGMAS[0], "none"), ("sines+steps", SIGMAS[0], "lag"))


class FSCondition(NamedTuple):
    family: str
    sigma: float
    effect: str = "none"

    @property
    def name(self) -> str:
        return f"{self.family}, σ = {self.sigma:g}" + EFFECTS[self.effect]


def conditions() -> list:
    """Every no-change condition, family by family."""
    out = []
    for f in FAMILIES:
        out += [FSCondition(f, s) for s in SIGMAS]
        out += [FSCondition(f, SIGMAS[0], e) for e in ("friction", "rod", *UNMODELLED)]
    return out


# --------------------------------------------------------------------------- tasks


def effect_draws(seed: int, family: str, n: int) -> dict:
    """Per-task tau (lag) and mu (Coulomb), each from a generator of its own."""
    f = list(FAMILIES).index(family)
    return {"lag": np.random.default_rng([seed, f, 17, 0]).uniform(*LAG_RANGE, n),
            "coulomb": np.random.default_rng([seed, f, 17, 1]).uniform(*COULOMB_RANGE, n)}


def tasks_for(cond: FSCondition, base: Base, effects: dict, cache: dict) -> Tasks:
    """The observed rollouts of one condition: ``calibration.condition_tasks``
    for its conditions, else the point-mass pole with the lag or Coulomb
    column of ``simulate_batch`` set (noise-free rollouts cached in ``cache``)."""
    if cond.effect not in UNMODELLED:
        return condition_tasks(Condition(cond.family, cond.sigma, friction=cond.effect == "friction",
                                         rod=cond.effect == "rod"), base, cache)
    key = (cond.family, cond.effect)
    if key not in cache:
        N = len(base.point)
        extra = np.zeros((N, 4))  # b_c, b_p, mu, tau
        extra[:, 2 if cond.effect == "coulomb" else 3] = effects[cond.effect]
        cache[key] = rollouts(np.hstack([base.point, extra]), base.states0, base.forces)
    return Tasks(base.point, cache[key] + cond.sigma * base.noise, base.forces)


# --------------------------------------------------------------------------- methods

def inverse_ls_method(options: dict) -> Callable:
    """An ``InverseLeastSquares`` row as a method callable: only ``params_mean``."""

    def fn(states, forces, at):
        return {"params_mean": inverse_ls(states, forces, at, **options)}

    return fn


def methods() -> dict:
    """Label → method spec of the rows of every condition (see the module docstring)."""
    det = {"max_hypotheses": K, "noise": "scaled"}
    table: dict = {
        ADAPTIVE: ("adaptive", det),
        "adaptive-friction scaled": ("adaptive-friction", det),
    }
    for label, options in inverse_ls_variants().items():
        if options is not None:
            table[label] = inverse_ls_method(options)
    # Its defaults: noise scaled, the whitened rows, the pole row by quadrature,
    # the core's DEFAULT_PROCESS_NOISE in the scale's units.
    table[FORCE_ROW] = (FORCE, {"max_hypotheses": K})
    table[FORCE_K1] = (FORCE, {})
    return table


#: The meta-learned force-space rows: the shipped residual-force basis
#: (``physalpaca-train force-basis``, docs/force_basis.md) with the same defaults.
LEARNED = "force-learned scaled"
LEARNED_K1 = "force-learned K=1 scaled"

#: The hook: label → spec, merged into :func:`methods` by :func:`main`. Each
#: is also judged against the targets.
EXTRA_METHODS: dict = {
    LEARNED: (FORCE, {"max_hypotheses": K, "basis": "force-learned"}),
    LEARNED_K1: (FORCE, {"basis": "force-learned"}),
}


class Runner(NamedTuple):
    fn: Callable  # (states, forces, at) -> run dict
    detects: bool | None  # None: it detects when its run has change_detected


def runner(spec, weights: Path) -> Runner:
    if callable(spec):
        return Runner(spec, None)
    model, options = spec

    def fn(states, forces, at):
        return run(model, options, states, forces, weights)

    return Runner(fn, options.get("max_hypotheses", 1) > 1)


def detects(r: Runner, out: dict) -> bool:
    return ("change_detected" in out) if r.detects is None else r.detects


# --------------------------------------------------------------------------- metrics


def curve(params: np.ndarray, truth: np.ndarray, grid) -> dict:
    """Median m_p and l errors after each n of ``grid`` (None where no task has an estimate)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        err = np.nanmedian(np.abs(params[:, np.asarray(grid) - 1] / truth[:, None] - 1), axis=0)
    return {p: [float(x) if np.isfinite(x) else None for x in err[:, j]] for j, p in enumerate(("mp", "l"))}


def row_metrics(out: dict, tasks: Tasks, at, detecting: bool) -> dict:
    """calibration's metrics of one method's run on one no-change condition."""
    m: dict = {"tasks": len(tasks.states)}
    if "pred_mean" in out and "pred_cov" in out:
        m.update(one_step(out, tasks.states))
        m["chi2_dof"] = 2 if "observed" in out else 4
    std = out.get("params_std")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # inverse-ls: all-NaN where undetermined
        m.update(param_metrics(point(out), std, tasks.truth, at, *intervals(out)))
    if std is not None:
        by_std = param_coverage({"params": out["params_mean"], "params_std": std}, tasks.truth, COVER_AT)
        m.update({k.replace("_cover@", "_cover_std@"): v for k, v in by_std.items()})
    if detecting:
        m["false_alarms_per_1000"] = alarms_per_1000(out["change_detected"])
    return m


def grid_for(T: int) -> list:
    """The figure's and the json's n axis: about 40 log-spaced transition counts 1..T."""
    return sorted(set(np.unique(np.geomspace(1, T, 40).round().astype(int)).tolist()) | set(AT) | {T})


def condition_stage(tasks: Tasks, table: dict, at, grid, weights: Path) -> tuple[dict, dict]:
    rows, curves = {}, {}
    ask = sorted(set(at) | set(grid))
    for label, spec in table.items():
        r = runner(spec, weights)
        out = r.fn(tasks.states, tasks.forces, ask)
        rows[label] = row_metrics(out, tasks, at, detects(r, out))
        curves[label] = curve(point(out), tasks.truth, grid)
    return rows, curves


def switch_stage(seed: int, n: int, T: int, sigma: float, table: dict, weights: Path) -> tuple[dict, dict]:
    """Detection (methods that detect) and errors ``AFTER`` transitions after the
    change (where every change has that many transitions after it)."""
    pairs, t_change, tasks = switch_tasks(seed, n, T, sigma)
    with_after = int(t_change.max()) + AFTER <= T
    ask = sorted(set(int(t) + AFTER for t in t_change if int(t) + AFTER <= T))
    rows = {}
    for label, spec in table.items():
        r = runner(spec, weights)
        out = r.fn(tasks.states, tasks.forces, ask)
        m: dict = {"tasks": n}
        if detects(r, out):
            m.update(detection_metrics(out["change_detected"], t_change))
        if with_after:
            m.update(after_change(point(out), t_change, pairs[:, 1]))
        rows[label] = m
    info = {"tasks": n, "transitions": T, "sigma": sigma, "family": "sines+steps", "seed": seed,
            "t_change": [int(t_change.min()), int(t_change.max())], "after_measured": with_after}
    return rows, info


# --------------------------------------------------------------------------- targets


def _cond_rows(res: dict):
    for c in res["conditions"]:
        yield FSCondition(**c["condition"]), c["rows"]


def _finite(x) -> bool:
    return x is not None and bool(np.isfinite(x))


def judge(res: dict, label: str) -> list:
    """Issue #17's targets for one method: a list of {key, text, cells}, each
    cell (where, ok, detail, excess); a target is met when every cell is.
    ``excess`` orders the misses: value / limit for errors and alarms, the
    distance outside the band for coverage."""
    lo, hi = TARGETS["cov"]
    at = res["at"]
    late = [n for n in at if n >= TARGETS["late_n"]]
    early = [n for n in at if n <= TARGETS["early_n"]]
    fine = [n for n in at if n >= TARGETS["l_fine_n"]]
    out = []

    def add(key, text, cells):
        out.append({"key": key, "text": text, "cells": cells})

    def outside(x):
        return max(lo - x, x - hi, 0.0)

    def vs_ils(ns, ratio):
        cells = []
        for cond, rows in _cond_rows(res):
            m, b = rows[label], rows.get(ILS_F)
            if b is None:
                continue
            worst, ok = None, True
            for p in ("mp", "l"):
                for n in ns:
                    x, y = m[f"{p}@{n}"], b[f"{p}@{n}"]
                    if not _finite(y):
                        continue  # the baseline has no estimate there
                    ok &= _finite(x) and x <= ratio * y
                    r = x / y if _finite(x) and y > 0 else np.inf
                    if worst is None or r > worst[0]:
                        worst = (r, p, n, x, y)
            if worst is None:
                continue
            detail = (f"worst {'m_p' if worst[1] == 'mp' else 'l'}@{worst[2]}: {pct(worst[3])} vs {pct(worst[4])}, "
                      f"×{worst[0]:.2f}")
            cells.append((cond.name, ok, detail, worst[0] / ratio))
        return cells

    def at_most(where, x, limit, fmt):
        return (where, _finite(x) and x <= limit, fmt(x), x / limit if _finite(x) else np.inf)

    ns_late = "/".join(map(str, late))
    add("late", f"m_p and l error at n ≥ {TARGETS['late_n']} ({ns_late}) ≤ `{ILS_F}`'s", vs_ils(late, 1.0))
    add("early", f"m_p and l error at n ≤ {TARGETS['early_n']} ({'/'.join(map(str, early))}) ≤ "
        f"{TARGETS['early_ratio']:g} × `{ILS_F}`'s", vs_ils(early, TARGETS["early_ratio"]))
    add("l_fine", f"l error at n ≥ {TARGETS['l_fine_n']} ({'/'.join(map(str, fine))}) ≤ {pct(TARGETS['l_fine'])}",
        [at_most(cond.name, max(rows[label][f"l@{n}"] for n in fine), TARGETS["l_fine"], lambda x: f"max {pct(x)}")
         for cond, rows in _cond_rows(res)])
    n_u = TARGETS["mp_unmodelled_n"]
    add("mp_unmodelled", f"m_p error at {n_u} under actuator lag and Coulomb friction ≤ "
        f"{pct(TARGETS['mp_unmodelled'])}",
        [at_most(cond.name, rows[label][f"mp@{n_u}"], TARGETS["mp_unmodelled"], pct)
         for cond, rows in _cond_rows(res) if cond.effect in UNMODELLED])
    add("fa", f"false alarms ≤ {TARGETS['fa']:g} / 1000 (no-change runs)",
        [at_most(cond.name, rows[label]["false_alarms_per_1000"], TARGETS["fa"], lambda x: f"{x:.2f}")
         for cond, rows in _cond_rows(res) if "false_alarms_per_1000" in rows[label]])
    add("cov", f"one-step predictive 90% coverage (its own intervals) in [{lo:g}, {hi:g}]",
        [(cond.name, lo <= (x := rows[label]["cov90_z"]) <= hi, frac(x), outside(x))
         for cond, rows in _cond_rows(res) if "cov90_z" in rows[label]])
    cells = []
    for cond, rows in _cond_rows(res):
        m = rows[label]
        keys = [f"{p}_cover@{n}" for p in ("mp", "l") for n in COVER_AT if f"{p}_cover@{n}" in m]
        if keys:
            cells.append((cond.name, all(lo <= m[k] <= hi for k in keys),
                          " ".join(f"{k.replace('_cover@', '@').replace('mp', 'm_p')} {frac(m[k])}" for k in keys),
                          max(outside(m[k]) for k in keys)))
    add("pcov", f"parameter 90% coverage at {'/'.join(map(str, COVER_AT))} (m_p and l) in [{lo:g}, {hi:g}]", cells)
    sw = [(f"switch, σ = {info['sigma']:g}", rows[label]) for rows, info in zip(res["switch"], res["switch_info"])
          if "median_delay" in rows.get(label, {})]
    add("delay", f"median detection delay ≤ {TARGETS['delay']:g} steps (switch runs)",
        [at_most(w, m["median_delay"], TARGETS["delay"], lambda x: num(x, "{:.0f}")) for w, m in sw])
    add("missed", f"missed ≤ {pct(TARGETS['missed'])} (switch runs)",
        [at_most(w, m["missed"], TARGETS["missed"], pct) for w, m in sw])
    return out


def met_all(target: dict) -> bool:
    return all(c[1] for c in target["cells"])


def verdict(target: dict) -> str:
    cells = target["cells"]
    if not cells:
        return "– (not measured)"
    met = sum(c[1] for c in cells)
    return f"{'✓' if met == len(cells) else '✗'} {met}/{len(cells)}"


# --------------------------------------------------------------------------- report


def frac(x) -> str:
    return num(x, "{:.2f}")


def span(xs, fmt=frac) -> str:
    xs = [x for x in xs if _finite(x)]
    if not xs:
        return "–"
    lo, hi = fmt(min(xs)), fmt(max(xs))
    return lo if lo == hi else f"{lo}–{hi}"


def condition_table(rows: dict, at) -> str:
    ns = "/".join(map(str, at))
    cs = "/".join(map(str, COVER_AT))
    head = ["method", "tasks", "FA/1000", "cov90 (χ²)", "χ² dof", "cov90 (intervals)", f"m_p err @{ns}", f"l err @{ns}",
            f"m_p cov90 @{cs}", f"l cov90 @{cs}", f"m_p / l cov90 (±1.645·std) @{cs}", "m_p bias @100"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for label, m in rows.items():
        cells = [label, str(m["tasks"]), num(m.get("false_alarms_per_1000"), "{:.2f}"), frac(m.get("cov90")),
                 num(m.get("chi2_dof"), "{:d}"), frac(m.get("cov90_z")), "/".join(pct(m.get(f"mp@{n}")) for n in at),
                 "/".join(pct(m.get(f"l@{n}")) for n in at), "/".join(frac(m.get(f"mp_cover@{n}")) for n in COVER_AT),
                 "/".join(frac(m.get(f"l_cover@{n}")) for n in COVER_AT),
                 " / ".join("/".join(frac(m.get(f"{p}_cover_std@{n}")) for n in COVER_AT) for p in ("mp", "l")),
                 num(None if m.get("mp_bias@100") is None else 100 * m["mp_bias@100"], "{:+.1f}%")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def headline_table(res: dict, labels) -> str:
    n0, n1 = TARGETS["early_n"], TARGETS["mp_unmodelled_n"]
    lines = [f"| condition | method | tasks | m_p err @{n0} | l err @{n0} | m_p err @{n1} | l err @{n1} | FA/1000 | "
             f"cov90 (intervals) | m_p / l cov90 @{n1} |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for cond, rows in _cond_rows(res):
        for label in labels:
            if label not in rows:
                continue
            m = rows[label]
            lines.append(f"| {cond.name} | {label} | {m['tasks']} | {pct(m[f'mp@{n0}'])} | {pct(m[f'l@{n0}'])} | "
                         f"{pct(m[f'mp@{n1}'])} | {pct(m[f'l@{n1}'])} | "
                         f"{num(m.get('false_alarms_per_1000'), '{:.2f}')} | {frac(m.get('cov90_z'))} | "
                         f"{frac(m.get(f'mp_cover@{n1}'))} / {frac(m.get(f'l_cover@{n1}'))} |")
    return "\n".join(lines) + "\n"


def switch_table(rows: dict, info: dict) -> str:
    head = ["method", "tasks", "median delay [steps]", "missed", "alarms before the change / 1000",
            f"m_p err +{AFTER}", f"l err +{AFTER}"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for label, m in rows.items():
        lines.append(f"| {label} | {m['tasks']} | {num(m.get('median_delay'), '{:.0f}')} | {pct(m.get('missed'))} | "
                     f"{num(m.get('alarms_before_per_1000'), '{:.2f}')} | {pct(m.get(f'mp@+{AFTER}'))} | "
                     f"{pct(m.get(f'l@+{AFTER}'))} |")
    return "\n".join(lines) + "\n"


def target_table(res: dict, judged: dict) -> str:
    labels = list(judged)
    head = ["target", *(f"`{lb}`" + (" (diagnostic: no change detection)" if lb == FORCE_K1 else "")
                        for lb in labels)]
    if not res["extra_methods"]:
        head.append("meta-learned force space")
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---|" * (len(head) - 1)]
    first = judged[labels[0]]
    for i, t in enumerate(first):
        cells = [t["text"]]
        for lb in labels:
            tt = judged[lb][i]
            misses = sorted((c for c in tt["cells"] if not c[1]), key=lambda c: -c[3])
            text = "; ".join(f"{w}: {d}" for w, _, d, _ in misses[:SHOW_MISSES])
            if len(misses) > SHOW_MISSES:
                text += f"; {len(misses) - SHOW_MISSES} more"
            cells.append(verdict(tt) + (f" (missed, worst first: {text})" if misses else ""))
        if not res["extra_methods"]:
            cells.append("not there yet")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def reading(res: dict, judged: dict) -> str:
    """The page's reading, every number taken from ``res``."""
    F, n0, n1, T = FORCE_ROW, TARGETS["early_n"], TARGETS["mp_unmodelled_n"], res["steps"]
    conds = list(_cond_rows(res))

    def vals(label, key, where=lambda c: True):
        return [r[label][key] for c, r in conds if where(c) and label in r and key in r[label]]

    def signed(x):
        return f"{100 * x:+.1f}%"

    point = lambda c: c.effect == "none"  # noqa: E731
    out = []
    met = [t["text"] for t in judged[F] if t["cells"] and met_all(t)]
    missed = [f"{t['text']} ({verdict(t)})" for t in judged[F] if t["cells"] and not met_all(t)]
    out.append(f"- **`{F}` (physics only) meets {len(met)} of {len(met) + len(missed)} targets.** Met: "
               + ("; ".join(met) or "none") + ". Missed: " + ("; ".join(missed) or "none") + ".")
    if ILS_F in conds[0][1]:
        late = next(t for t in judged[F] if t["key"] == "late")
        early = next(t for t in judged[F] if t["key"] == "early")
        out.append(
            f"- **Against `{ILS_F}`** (the same unknowns, no prior): after {n0} transitions `{F}` is "
            f"{span(vals(F, f'mp@{n0}'), pct)} off in m_p over the {len(conds)} conditions, `{ILS_F}` "
            f"{span(vals(ILS_F, f'mp@{n0}'), pct)} (l: {span(vals(F, f'l@{n0}'), pct)} against "
            f"{span(vals(ILS_F, f'l@{n0}'), pct)}); after {n1}, {span(vals(F, f'mp@{n1}'), pct)} against "
            f"{span(vals(ILS_F, f'mp@{n1}'), pct)} (l: {span(vals(F, f'l@{n1}'), pct)} against "
            f"{span(vals(ILS_F, f'l@{n1}'), pct)}). At least as accurate at every n ≥ {TARGETS['late_n']} in "
            f"{verdict(late)[2:]} conditions, and within {TARGETS['early_ratio']:g}× at n ≤ {TARGETS['early_n']} in "
            f"{verdict(early)[2:]}.")
    for effect, what in (("lag", "actuator lag"), ("coulomb", "Coulomb friction")):
        w = lambda c, e=effect: c.effect == e  # noqa: E731
        rng = LAG_RANGE if effect == "lag" else COULOMB_RANGE
        unit = "s" if effect == "lag" else "N"
        base = [(c, r) for c, r in conds if c.effect == "none" and c.sigma == SIGMAS[0]]
        clean_mp = [r[F][f"mp@{n1}"] for _, r in base]
        out.append(
            f"- **{what.capitalize()}** ({'tau' if effect == 'lag' else 'mu'} ∈ [{rng[0]:g}, {rng[1]:g}] {unit}; "
            f"{'no column for it in any estimator' if effect == 'lag' else 'the force-space blocks have a column for it, the others do not'}"
            f"): m_p after {n1} transitions `{F}` {span(vals(F, f'mp@{n1}', w), pct)} "
            f"(signed median {span(vals(F, f'mp_bias@{n1}', w), signed)}; on the same tasks without the effect "
            f"{span(clean_mp, pct)}), `{ILS_F}` {span(vals(ILS_F, f'mp@{n1}', w), pct)}, `{ADAPTIVE}` "
            f"{span(vals(ADAPTIVE, f'mp@{n1}', w), pct)}, `adaptive-friction scaled` "
            f"{span(vals('adaptive-friction scaled', f'mp@{n1}', w), pct)}; l after {n1}: `{F}` "
            f"{span(vals(F, f'l@{n1}', w), pct)}, `{ILS_F}` {span(vals(ILS_F, f'l@{n1}', w), pct)}. `{F}` raises "
            f"{span(vals(F, 'false_alarms_per_1000', w))} false alarms / 1000 there (`{ADAPTIVE}`: "
            f"{span(vals(ADAPTIVE, 'false_alarms_per_1000', w))}), one-step coverage "
            f"{span(vals(F, 'cov90_z', w))} ({ADAPTIVE}: {span(vals(ADAPTIVE, 'cov90_z', w))}).")
    unmod = lambda c: c.effect in UNMODELLED  # noqa: E731
    clean_low = lambda c: c.effect == "none" and c.sigma == SIGMAS[0]  # noqa: E731
    if FORCE_K1 in conds[0][1]:
        out.append(
            f"- **What the detector costs under model error.** Under actuator lag and Coulomb friction `{F}` raises "
            f"{span(vals(F, 'false_alarms_per_1000', unmod))} alarm onsets / 1000 transitions, each restarting the "
            f"belief; the same estimator without change detection (`{FORCE_K1}`) is "
            f"{span(vals(FORCE_K1, f'mp@{n1}', unmod), pct)} off in m_p after {n1} there (`{F}`: "
            f"{span(vals(F, f'mp@{n1}', unmod), pct)}) and {span(vals(FORCE_K1, f'mp@{T}', unmod), pct)} after {T} "
            f"(`{F}`: {span(vals(F, f'mp@{T}', unmod), pct)}). On the clean point mass at σ = {SIGMAS[0]:g} it is "
            f"{span(vals(FORCE_K1, f'mp@{n1}', clean_low), pct)} (m_p) / "
            f"{span(vals(FORCE_K1, f'l@{n1}', clean_low), pct)}"
            f" (l) off after {n1} against `{F}`'s {span(vals(F, f'mp@{n1}', clean_low), pct)} / "
            f"{span(vals(F, f'l@{n1}', clean_low), pct)} and `{ILS_F}`'s "
            f"{span(vals(ILS_F, f'mp@{n1}', clean_low), pct)}"
            f" / {span(vals(ILS_F, f'l@{n1}', clean_low), pct)}"
            + (f": the K = {K} mixture's read-out is less sharp than one posterior even with few alarms."
               if max(vals(FORCE_K1, f'mp@{n1}', clean_low)) < min(vals(F, f'mp@{n1}', clean_low)) else "."))
    out.append(
        f"- **Calibration of `{F}`.** One-step coverage of its own 90% intervals {span(vals(F, 'cov90_z'))} over all "
        f"conditions ({span(vals(F, 'cov90_z', point))} on the point mass without an effect; χ²(2) of the "
        f"moment-matched covariance {span(vals(F, 'cov90'))}, {span(vals(F, 'cov90', point))}); parameter coverage after "
        f"{COVER_AT[0]} m_p {span(vals(F, f'mp_cover@{COVER_AT[0]}'))}, l {span(vals(F, f'l_cover@{COVER_AT[0]}'))}; "
        f"after {COVER_AT[1]} m_p {span(vals(F, f'mp_cover@{COVER_AT[1]}'))}, l "
        f"{span(vals(F, f'l_cover@{COVER_AT[1]}'))} (with mean ± 1.645·std instead of its own quantiles: m_p "
        f"{span(vals(F, f'mp_cover_std@{COVER_AT[1]}'))}, l {span(vals(F, f'l_cover_std@{COVER_AT[1]}'))}). "
        f"False alarms {span(vals(F, 'false_alarms_per_1000'))} / 1000 "
        f"(`{ADAPTIVE}`: {span(vals(ADAPTIVE, 'false_alarms_per_1000'))}; one-step coverage of its intervals "
        f"{span(vals(ADAPTIVE, 'cov90_z'))}, χ²(4) {span(vals(ADAPTIVE, 'cov90'))}).")
    sw = []
    for rows, info in zip(res["switch"], res["switch_info"]):
        parts = [f"`{lb}` {num(rows[lb]['median_delay'], '{:.0f}')} / {pct(rows[lb]['missed'])}"
                 for lb in (F, ADAPTIVE, *res["extra_methods"]) if "median_delay" in rows.get(lb, {})]
        sw.append(f"σ = {info['sigma']:g} ({info['tasks']} runs): " + ", ".join(parts))
    out.append("- **Switch runs** (median delay / missed): " + "; ".join(sw) + ".")
    se = float(np.sqrt(0.9 * 0.1 / res["tasks"]))
    out.append(f"- **Resolution.** {res['tasks']} tasks per row: a coverage of 0.90 has a binomial standard error of "
               f"±{se:.2f}; the false-alarm rates rest on {res['tasks'] * T} transitions per row.")
    if not res["extra_methods"]:
        out.append("- **The meta-learned force-space method is not there yet** (no entry in `EXTRA_METHODS`): "
                   "its column of the target table is empty.")
    return "\n".join(out)


def write_markdown(res: dict, judged: dict) -> str:
    T, n, at = res["steps"], res["tasks"], res["at"]
    head_labels = [FORCE_ROW, FORCE_K1, ILS_F, ADAPTIVE, *res["extra_methods"]]
    md = [
        "# Force-space identification under unmodelled effects (issue #17, item 5)",
        "",
        f"Generated by one run of `{res['command']}` on {res['machine']} (physalpaca {res['physalpaca']}, commit "
        f"{res['commit']}, seed {res['seed']}): {res['wall_s']:.0f} s wall. Every number and figure on this page is "
        "that run's output; nothing was trained. Definitions: the docstring of "
        "`train/physalpaca_train/force_space.py` (the metrics are those of `calibration.py`).",
        "",
        f"{n} tasks of {T} transitions per no-change row; {res['switch_info'][0]['tasks']} switch runs per noise "
        "level. "
        f"K = {K} run-length hypotheses, detector defaults (hazard {DEFAULTS['hazard']:g}, window "
        f"{DEFAULTS['window']}, threshold {DEFAULTS['threshold']:g}); the forward models with `noise=\"scaled\"`, "
        f"`{FORCE_ROW}` is `ForceSpaceEstimator(max_hypotheses={K})` with its defaults. Extra methods: "
        + (", ".join(f"`{x}`" for x in res["extra_methods"]) or "none") + ".",
        "",
        "## Reading",
        "",
        reading(res, judged),
        "",
        "## Issue #17's targets",
        "",
        f"Each target is judged per condition (or switch set); ✓ when every one meets it (met / measured); at most "
        f"{SHOW_MISSES} misses are named per cell, the furthest from the target first (all of them: "
        "`targets_judged` in the json). "
        f"Errors against `{ILS_F}` compare medians over the same {n} tasks.",
        "",
        target_table(res, judged),
        "## Headline",
        "",
        headline_table(res, head_labels),
        f"![errors]({res['figures']['errors']})" if res.get("figures") else "",
        "",
        "## Per condition",
        "",
        f"Errors: median |estimate / truth − 1| after n transitions (`–`: no task has an estimate); coverage: the "
        f"estimator's own 90% interval (its 5% and 95% quantiles; ±1.645·std: mean ± 1.645·params_std); cov90: "
        f"one-step coverage over transitions {START}..{T - 1} against the "
        f"χ² quantile of the dof column ({CHI2_4_90:.2f} for 4, {CHI2_2_90:.2f} for 2) with the moment-matched "
        f"`pred_cov`; cov90 (intervals): components inside the estimator's own 90% interval (`pred_lo`, `pred_hi`, "
        f"the predictive's quantiles); bias: signed median.",
        "",
    ]
    for c in res["conditions"]:
        md += [f"### {c['name']}", "", condition_table(c["rows"], at)]
    md += ["## Switch runs", ""]
    for rows, info in zip(res["switch"], res["switch_info"]):
        md += [f"### {info['family']}, σ = {info['sigma']:g}", "",
               f"{info['tasks']} runs of {info['transitions']} transitions (seed {info['seed']}), m_p and l each move "
               f"at a transition in {info['t_change'][0]}..{info['t_change'][1]}; missed: no alarm onset within "
               f"{MISS_WITHIN} transitions. Errors {AFTER} transitions after the change"
               + ("." if info["after_measured"] else " not measured (the run is too short)."), "",
               switch_table(rows, info)]
    md += ["## Stage timings", "", "| stage | seconds |", "|---|---:|"]
    md += [f"| {k} | {v:.1f} |" for k, v in res["stages"].items()]
    return "\n".join(md) + "\n"


# --------------------------------------------------------------------------- figure


def figure_errors(path: Path, res: dict) -> Path:
    import matplotlib.pyplot as plt

    names = [FSCondition(*fc).name for fc in FIGURE_CONDITIONS]
    picked = [c for c in res["conditions"] if c["name"] in names]
    fig, axes = plt.subplots(len(picked), 2, figsize=(10.0, 3.6 * len(picked)), sharex=True, squeeze=False)
    cmap = plt.get_cmap("tab10")
    grid = res["grid"]
    for r, c in enumerate(picked):
        for p, (key, title) in enumerate((("mp", "m_p"), ("l", "l"))):
            ax = axes[r, p]
            for j, (label, cv) in enumerate(c["curves"].items()):
                y = np.asarray(cv[key], dtype=float)
                ax.plot(grid, np.where(y > 0, y, np.nan), color=cmap(j % 10), lw=1.8 if label == FORCE_ROW else 1.0,
                        ls="--" if label.startswith("inverse-ls") else "-", label=label)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"{c['name']}: {title} ({c['rows'][FORCE_ROW]['tasks']} tasks)", fontsize=9)
            ax.set_ylabel("median |estimate / truth − 1|")
            ax.grid(True, which="major", alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("transitions")
    axes[0, 0].legend(fontsize=7)
    return plots._save(fig, path)


# --------------------------------------------------------------------------- the command


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="directory for force_space.md, .json and figures/")
    ap.add_argument("--tasks", type=int, default=None,
                    help=f"tasks per condition (default 40; --quick: {QUICK['tasks']})")
    ap.add_argument("--steps", type=int, default=None,
                    help=f"transitions per run (default 1000; --quick: {QUICK['steps']})")
    ap.add_argument("--seed", type=int, default=17_017)
    ap.add_argument("--quick", action="store_true", help="few tasks, short runs (a smoke test)")
    ap.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS, help="directory of <model>.safetensors")
    args = ap.parse_args(argv)
    n = args.tasks if args.tasks is not None else (QUICK["tasks"] if args.quick else 40)
    T = args.steps if args.steps is not None else (QUICK["steps"] if args.quick else 1000)
    if n < 2 or T < max(AT):
        ap.error(f"need --tasks >= 2 and --steps >= {max(AT)}")
    at = sorted(set(AT) | {T})
    grid = grid_for(T)
    command = " ".join([PROG, *(sys.argv[1:] if argv is None else argv)])
    t0 = time.perf_counter()
    out_dir: Path = args.out
    figdir = out_dir / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    table = {**methods(), **EXTRA_METHODS}
    conds = conditions()
    stages: dict = {}
    bar = tqdm(total=len(conds) + len(SWITCH_SIGMAS) + 2, desc="force space", unit="stage", file=sys.stderr,
               dynamic_ncols=True)

    def stage(name):
        return timed_stage(bar, stages, name, PROG)

    res: dict = {"command": command, "machine": machine(), "physalpaca": physalpaca.__version__, "commit": git_commit(),
                 "seed": args.seed, "tasks": n, "steps": T, "at": at, "cover_at": list(COVER_AT), "start": START,
                 "grid": grid, "targets": TARGETS, "methods": list(table), "extra_methods": list(EXTRA_METHODS),
                 "lag_range": LAG_RANGE, "coulomb_range": COULOMB_RANGE}
    bases = {f: base_draws(args.seed, f, n, T) for f in FAMILIES}
    effects = {f: effect_draws(args.seed, f, n) for f in FAMILIES}
    caches: dict = {f: {} for f in FAMILIES}
    res["conditions"] = []
    for cond in conds:
        with stage(cond.name):
            tasks = tasks_for(cond, bases[cond.family], effects[cond.family], caches[cond.family])
            rows, curves = condition_stage(tasks, table, at, grid, args.weights)
            res["conditions"].append({"condition": cond._asdict(), "name": cond.name, "rows": rows, "curves": curves})
    res["switch"], res["switch_info"] = [], []
    for i, sigma in enumerate(SWITCH_SIGMAS):
        with stage(f"switch, σ = {sigma:g}"):
            rows, info = switch_stage(args.seed + i, n, T, sigma, table, args.weights)
            res["switch"].append(rows)
            res["switch_info"].append(info)
    with stage("figure"):
        fig = figure_errors(figdir / "force_space_errors.png", res)
        res["figures"] = {"errors": fig.relative_to(out_dir).as_posix()}
    with stage("write"):
        judged = {label: judge(res, label) for label in (FORCE_ROW, FORCE_K1, *EXTRA_METHODS) if label in table}
        res["targets_judged"] = {label: [{"key": t["key"], "text": t["text"], "met": met_all(t),
                                          "cells": [{"where": w, "ok": ok, "detail": d, "excess": x}
                                                    for w, ok, d, x in t["cells"]]}
                                         for t in ts] for label, ts in judged.items()}
        res["stages"] = dict(stages)
        res["wall_s"] = time.perf_counter() - t0
        (out_dir / "force_space.md").write_text(write_markdown(res, judged))
        (out_dir / "force_space.json").write_text(json.dumps(res, indent=2, default=float, allow_nan=True))
    bar.close()
    print(f"{PROG}: wrote {out_dir / 'force_space.md'}, {out_dir / 'force_space.json'} and "
          f"{res['figures']['errors']} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
