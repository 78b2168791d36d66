"""The figures of ``physalpaca-train reproduce`` (report Figs. 2–5).

One colour per method, used by every figure (:data:`COLORS`); the truth is
always black. Matplotlib runs headless (Agg); figures are small PNGs.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: The one colour map of every figure (the report's: ALPaCA orange, residual
#: green, adaptive purple, least squares blue), keyed by the shipped models'
#: names (``variants.SHIPPED``, each with its own colour: checked in
#: ``tests/test_reproduce.py``) and the other method labels.
COLORS = {
    "alpaca": "tab:orange",
    "residual": "tab:green",
    "adaptive": "tab:purple",
    "adaptive-orth": "tab:pink",
    "adaptive-friction": "tab:brown",
    "adaptive + detection": "tab:red",
    "adaptive + forgetting": "tab:olive",
    "nominal-ls": "tab:blue",
    "nominal-ls (Bayesian)": "slategray",
    "nominal-ls (Bayesian) + detection": "sienna",
    "inverse-ls": "tab:cyan",
    "force-physics": "darkgreen",
    "force-physics + detection": "darkorange",
    "force-learned": "navy",
    "force-learned + detection": "crimson",
    "truth": "black",
}
DPI = 80
Z90 = 1.6448536269514722
STATE_LABELS = ["x [m]", "v [m/s]", "θ [rad]", "ω [rad/s]"]
ERROR_LABELS = ["Δx error [m]", "Δv error [m/s]", "Δθ error [rad]", "Δω error [rad/s]"]


def color(name: str) -> str:
    """The colour of a method label (``adaptive + forgetting (λ = 0.95)`` → ``adaptive + forgetting``)."""
    for key in sorted(COLORS, key=len, reverse=True):
        if name.startswith(key):
            return COLORS[key]
    return "tab:gray"


def _save(fig, path: Path, dpi: int = DPI) -> Path:
    """Writes ``fig`` to ``path`` (its folder made if missing) and closes it."""
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _config_title(cfg) -> str:
    m, l = cfg
    return f"m_p = {m:g} kg, l = {l:g} m"


def fig2_predictions(path: Path, t, configs, truth, states, preds, model: str) -> Path:
    """Fig. 2: one-step predictions of each state component against the truth.

    ``truth`` (C, T, 4) the noise-free next states, ``states`` (C, T+1, 4) the
    observed ones, ``preds[c]`` the run dict of ``model`` on configuration c
    (its predictive of the increment is shifted by the observed state)."""
    C = len(configs)
    fig, axes = plt.subplots(4, C, figsize=(5.2 * C, 8.0), sharex=True, squeeze=False)
    for c, cfg in enumerate(configs):
        mean = states[c, :-1] + preds[c]["pred_mean"]
        half = Z90 * np.sqrt(preds[c]["pred_var"])
        for i in range(4):
            ax = axes[i, c]
            ax.plot(t, truth[c, :, i], color=COLORS["truth"], lw=1.6, label="ground truth")
            ax.plot(t, mean[:, i], color=color(model), lw=1.0, ls="--", label=f"{model} mean")
            ax.fill_between(t, mean[:, i] - half[:, i], mean[:, i] + half[:, i], color=color(model), alpha=0.3,
                            lw=0, label=f"{model} 90% interval")
            ax.set_ylabel(STATE_LABELS[i])
            if i == 0:
                ax.set_title(_config_title(cfg))
        axes[-1, c].set_xlabel("time [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(f"One-step predictions of {model} (prior at t = 0, updated every step)", fontsize=10)
    return _save(fig, path)


def fig3_errors(path: Path, t, configs, y, runs: dict, settle: float = 1.0) -> Path:
    """Fig. 3: one-step prediction error y − mean with the 90% predictive band.

    ``y`` (C, T, 4) observed increments, ``runs[name][c]`` run dicts. The y
    range is fixed from the errors after ``settle`` seconds (the first
    predictions, from the prior, are larger and leave the frame)."""
    C = len(configs)
    fig, axes = plt.subplots(4, C, figsize=(5.2 * C, 8.0), sharex=True, squeeze=False)
    late = t >= settle
    for c, cfg in enumerate(configs):
        for i in range(4):
            ax = axes[i, c]
            lim = 0.0
            for name, per_cfg in runs.items():
                r = per_cfg[c]
                err = y[c, :, i] - r["pred_mean"][:, i]
                half = Z90 * np.sqrt(r["pred_var"][:, i])
                ax.fill_between(t, err - half, err + half, color=color(name), alpha=0.15, lw=0)
                ax.plot(t, err, color=color(name), lw=0.9, label=name)
                lim = max(lim, float(np.max(np.abs(err[late]) + half[late])))
            ax.axhline(0.0, color=COLORS["truth"], lw=0.8)
            ax.set_ylim(-1.1 * lim, 1.1 * lim)
            ax.set_ylabel(ERROR_LABELS[i])
            if i == 0:
                ax.set_title(_config_title(cfg))
        axes[-1, c].set_xlabel("time [s]")
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=2)
    fig.suptitle("One-step prediction error (line) and 90% predictive band (shaded); 0 = perfect", fontsize=10)
    return _save(fig, path)


def fig3_tasks(path: Path, steps, curves: dict, n_tasks: int) -> Path:
    """Fig. 3b: normalized one-step error over many tasks: median and the
    5–95% band across tasks of the component-averaged |error| / scale."""
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for name, (med, lo, hi) in curves.items():
        ax.plot(steps, med, color=color(name), lw=1.3, label=name)
        ax.fill_between(steps, lo, hi, color=color(name), alpha=0.12, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("transitions observed")
    ax.set_ylabel("normalized |one-step error| (–)")
    ax.set_title(f"{n_tasks} clean held-out tasks: median and 5–95% band across tasks", fontsize=10)
    ax.legend(fontsize=8, ncol=2)
    return _save(fig, path)


def _band(ax, t, mean, std, name, label=None):
    ax.plot(t, mean, color=color(name), lw=1.2, label=label or name)
    if std is not None:
        ax.fill_between(t, mean - Z90 * std, mean + Z90 * std, color=color(name), alpha=0.2, lw=0)


def fig4_parameters(path: Path, t, configs, estimates: dict, residual_z, residual_band) -> Path:
    """Fig. 4: m_p and l over time; ``estimates[name][c] = (params (T, 2),
    std (T, 2) or None)``. Bottom row: residual's adapted weights θ_net as
    z-scores against their prior, (μ_t − μ₀)/√P₀, with 90% bands."""
    C = len(configs)
    fig, axes = plt.subplots(3, C, figsize=(5.2 * C, 7.6), sharex=True, squeeze=False)
    for c, cfg in enumerate(configs):
        for j, (label, top) in enumerate((("m_p [kg]", 1.0), ("l [m]", 2.5))):
            ax = axes[j, c]
            for name, per_cfg in estimates.items():
                est, std = per_cfg[c]
                _band(ax, t, est[:, j], None if std is None else std[:, j], name)
            ax.axhline(cfg[j], color=COLORS["truth"], lw=1.4, ls="--", label="truth")
            ax.set_ylim(0.0, max(top, 1.6 * cfg[j]))
            ax.set_ylabel(label)
            if j == 0:
                ax.set_title(_config_title(cfg))
        ax = axes[2, c]
        z, band = residual_z[c], residual_band[c]
        for k in range(z.shape[1]):
            ax.plot(t, z[:, k], color=COLORS["residual"], lw=0.9, alpha=0.5 + 0.5 * (k == 0))
            ax.fill_between(t, z[:, k] - band[:, k], z[:, k] + band[:, k], color=COLORS["residual"], alpha=0.06, lw=0)
        ax.axhline(0.0, color=COLORS["truth"], lw=0.8)
        ax.set_ylabel("residual θ_net z-score (–)")
        ax.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[2, 0].set_title(f"residual: {residual_z[0].shape[1]} adapted weights that moved most, (μ−μ₀)/√P₀ "
                         "(not m_p or l)", fontsize=8)
    fig.suptitle("Parameter estimates with 90% intervals (estimates above the frame are clipped)", fontsize=10)
    return _save(fig, path)


def fig5_switch(path: Path, t, t_change: float, before, after, estimates: dict, change_probs: dict,
                threshold: float) -> Path:
    """Fig. 5: estimates through a mid-rollout change, and the detector's
    change probability underneath."""
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.6), sharex=True,
                             gridspec_kw={"height_ratios": [2, 2, 1.2]})
    truth = np.where(t[:, None] < t_change, np.asarray(before)[None, :], np.asarray(after)[None, :])
    for j, label in enumerate(("m_p [kg]", "l [m]")):
        ax = axes[j]
        for name, (est, std) in estimates.items():
            _band(ax, t, est[:, j], None if std is None else std[:, j], name)
        ax.plot(t, truth[:, j], color=COLORS["truth"], lw=1.4, ls="--", label="truth")
        ax.axvline(t_change, color="0.6", lw=0.8)
        ax.set_ylim(0.0, 1.8 * max(before[j], after[j]))
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7, loc="upper left", ncol=2)
    ax = axes[2]
    for name, p in change_probs.items():
        ax.plot(t, p, color=color(name), lw=1.0, label=name)
    ax.axhline(threshold, color="0.4", lw=0.8, ls=":", label=f"threshold {threshold:g}")
    ax.axvline(t_change, color="0.6", lw=0.8)
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("P(change in window) (–)")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"({before[0]:g} kg, {before[1]:g} m) → ({after[0]:g} kg, {after[1]:g} m) at t = {t_change:g} s",
                 fontsize=10)
    return _save(fig, path)
