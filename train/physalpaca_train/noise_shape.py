"""Fits a trained model's state-dependent noise (docs/design.md#noise-shape).

    physalpaca-train noise-shape --weights FILE [--tasks 128] [--steps 300] [--seed 17] [--dry-run] [--plot PNG]

A meta-trained model states one noise covariance Σ_ε for every state, but its
one-step error grows with the pole's speed: on fast spins the features are
extrapolating. The noise shape makes that part of the likelihood. At a state
with pole speed ω the estimator uses ``D Σ_ε D``, ``D = diag(√g_i(|ω|))``,
where ``ln g_i`` is piecewise linear in ``|ω|`` between the knots ``KNOTS``
and flat beyond the last one. The estimator stays linear-Gaussian (a known
noise per step), so the update is still one closed-form step.

The fit uses the model's own training task distribution (its recorded
recipe, ``export.config_from_metadata``), with runs of ``--steps``
transitions and initial speeds of at least |v| ≤ 3, |ω| ≤ 10 so that the
fast spins of long runs are seen (under the training excitation only; the
held-out excitations of ``physalpaca_train.calibration`` stay unseen). The
estimator runs with the file's own noise model (``noise="known"`` or the
unknown scale it was trained with), K = 1 and no shape, and for
transitions ``START`` on, row i's standardized squared error
``z_i = e_i² / C_ii`` (C the predictive covariance) is regressed on |ω| by
maximum likelihood: ``e_i ~ N(0, g_i(|ω|)·C_ii)``, i.e. the convex problem

    min over ln g:  mean(ln g_i(|ω|) + z_i / g_i(|ω|)) + SMOOTH · ‖Δ² ln g_i‖²

(Δ² the second difference over the knots). Because the shape changes the
posterior it is fitted to, the fit is repeated ``PASSES`` times, each on the
errors of the estimator with the shape so far, and the corrections added.

Writes the key ``noise_shape`` {knots, log_gain, command} into the file's
metadata, the tensors unchanged (``--dry-run``: print only); ``--plot``
draws the fitted gains and the errors per |ω| band before and after.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path

import numpy as np

KNOTS = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0)
#: Transitions before the errors count (the posterior has settled).
START = 30
#: Weight of the second-difference penalty on ln g.
SMOOTH = 1e-2
#: Fits, each on the errors of the estimator with the shape so far.
PASSES = 2
#: The widest initial speeds of the fit's tasks: |v| ≤ 3, |ω| ≤ 10.
FIT_SPEED = (3.0, 10.0)
ROWS = ("Δx", "Δv", "Δθ", "Δω")


def hat_basis(w: np.ndarray, knots=KNOTS) -> np.ndarray:
    """(n, len(knots)): ``ln g(w) = B @ log_gain``, linear between the knots,
    flat beyond the last (the Rust ``estimator::shaped_noise``)."""
    k = np.asarray(knots, dtype=float)
    w = np.minimum(np.abs(w), k[-1])
    j = np.clip(np.searchsorted(k, w, side="right") - 1, 0, len(k) - 2)
    t = (w - k[j]) / (k[j + 1] - k[j])
    B = np.zeros((len(w), len(k)))
    rows = np.arange(len(w))
    B[rows, j] = 1.0 - t
    B[rows, j + 1] += t
    return B


def fit_row(B: np.ndarray, z: np.ndarray, smooth: float = SMOOTH) -> np.ndarray:
    """The ``ln g`` at the knots that minimizes the penalized Gaussian NLL of
    standardized squared errors ``z`` (convex; L-BFGS-B with the exact gradient)."""
    from scipy.optimize import minimize

    m = B.shape[1]
    D = np.diff(np.eye(m), n=2, axis=0)

    def f(lg):
        x = B @ lg
        r = z * np.exp(-x)
        pen = D @ lg
        value = np.mean(x + r) + smooth * pen @ pen
        grad = B.T @ (1.0 - r) / len(z) + 2.0 * smooth * D.T @ pen
        return value, grad

    start = np.full(m, np.log(max(np.mean(z), 1e-12)))
    res = minimize(f, start, jac=True, method="L-BFGS-B", options=dict(maxiter=500))
    if not res.success:
        raise RuntimeError(f"noise-shape fit did not converge: {res.message}")
    return np.clip(res.x, -19.0, 19.0)


def fit_tasks(meta: dict, tasks: int, steps: int, seed: int):
    """The fit's rollouts: the model's training tasks, ``steps`` long, with
    initial speeds widened to at least ``FIT_SPEED``."""
    from .data import sample_tasks
    from .export import config_from_metadata

    cfg = config_from_metadata(meta)
    speed = tuple(max(a, b) for a, b in zip(cfg.initial_speed, FIT_SPEED))
    # Every fit task at the widened speeds, whatever share of the training
    # tasks had them.
    cfg = dataclasses.replace(cfg, horizon=steps, initial_speed=speed, initial_speed_share=1.0)
    return sample_tasks(cfg, np.random.default_rng([seed, 0x5A9E]), tasks)


def standardized_errors(est, batch) -> tuple[np.ndarray, np.ndarray]:
    """|ω| at each counted transition (n,) and ``e_i² / C_ii`` (n, 4)."""
    out = est.run_batch(batch.states, batch.forces)
    e = np.diff(batch.states, axis=1) - out["pred_mean"]
    c = np.diagonal(out["pred_cov"], axis1=2, axis2=3)
    z = (e**2 / c)[:, START:].reshape(-1, 4)
    w = np.abs(batch.states[:, :-1, 3])[:, START:].reshape(-1)
    return w, z


def band_means(w: np.ndarray, z: np.ndarray, edges=(0, 2, 4, 6, 8, 10, 12, 14, np.inf)) -> list:
    """(count, mean z per row) in each |ω| band."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (w >= lo) & (w < hi)
        out.append((lo, hi, int(m.sum()), z[m].mean(axis=0) if m.any() else np.full(4, np.nan)))
    return out


def fit(path: Path, tasks: int = 128, steps: int = 300, seed: int = 17, log=print, plot: Path | None = None) -> dict:
    """The fitted ``noise_shape`` of the file at ``path`` (not written);
    with ``plot``, also the figure of the fit at that path."""
    import physalpaca

    from .export import read_metadata

    meta = read_metadata(path)
    batch = fit_tasks(meta, tasks, steps, seed)
    # The model's own noise model (the file's default): with an unknown
    # noise scale the errors are standardized by the online scale, so the
    # shape is the growth with |ω| alone, not the level of the training
    # noise range (which the scale learns, and which in Σ_ε alone would
    # change the prior-to-noise ratio the model was trained with).
    opts = dict(max_hypotheses=1)
    est = physalpaca.Estimator.from_file(path, noise_shape="none", **opts)
    log_gain = np.zeros((4, len(KNOTS)))
    w, z = standardized_errors(est, batch)
    before = band_means(w, z)
    for k in range(PASSES):
        B = hat_basis(w)
        log_gain = np.clip(log_gain + np.stack([fit_row(B, z[:, i]) for i in range(4)]), -19.0, 19.0)
        table = {"knots": list(KNOTS), "log_gain": log_gain.tolist()}
        shaped = physalpaca.Estimator.from_file(path, noise_shape=table, **opts)
        w, z = standardized_errors(shaped, batch)
        log(f"pass {k + 1}: mean z per row {np.round(z.mean(axis=0), 3)}")
    shape = {"knots": list(KNOTS), "log_gain": np.round(log_gain, 6).tolist()}
    log(f"{path.name}: {tasks} tasks × {steps} transitions (from {START} on), {len(w)} errors")
    log("| |ω| band | n | " + " | ".join(f"mean z {r} (no shape / shape)" for r in ROWS) + " |")
    log("|---|---:|" + "---:|" * 4)
    for (lo, hi, n, zb), (_, _, _, za) in zip(before, band_means(w, z)):
        cells = " | ".join(f"{a:.2f} / {b:.2f}" for a, b in zip(zb, za))
        log(f"| {lo:g}–{hi:g} | {n} | {cells} |")
    log("gains g_i at the knots " + str(list(KNOTS)) + ":")
    for r, lg in zip(ROWS, log_gain):
        log(f"  {r}: " + ", ".join(f"{g:.3g}" for g in np.exp(lg)))
    if plot is not None:
        log(f"wrote {figure(plot, path.stem, log_gain, before, band_means(w, z), (tasks, steps))}")
    return shape


def figure(path: Path, name: str, log_gain: np.ndarray, before: list, after: list, size: tuple) -> Path:
    """Per output row: the fitted gain g_i(|ω|), and the mean standardized
    squared error per |ω| band without the shape and with it (1: calibrated)."""
    import matplotlib.pyplot as plt

    from .plots import _save

    fig, axes = plt.subplots(1, 4, figsize=(13.0, 3.4), sharex=True)
    w = np.linspace(0.0, KNOTS[-1] + 4.0, 200)
    mids = [0.5 * (lo + min(hi, KNOTS[-1] + 4.0)) for lo, hi, _, _ in before]
    for i, (ax, row) in enumerate(zip(axes, ROWS)):
        ax.plot(w, np.exp(hat_basis(w) @ log_gain[i]), color="black", lw=1.2, label="fitted gain g(|ω|)")
        ax.plot(mids, [b[3][i] for b in before], "o", color="tab:red", ms=4, label="mean e²/C, no shape")
        ax.plot(mids, [a[3][i] for a in after], "s", color="tab:blue", ms=4, label="mean e²/C, with the shape")
        ax.axhline(1.0, color="0.6", lw=0.8, ls=":")
        ax.set_yscale("log")
        ax.set_title(row, fontsize=9)
        ax.set_xlabel("|ω| [rad/s]")
    axes[0].set_ylabel("variance ratio")
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{name}: noise shape fitted on {size[0]} training tasks × {size[1]} transitions "
                 "(physalpaca-train noise-shape)", fontsize=9)
    return _save(fig, path)


def write_shape(path: Path, shape: dict, out: Path | None = None) -> None:
    """Writes ``shape`` as the metadata key ``noise_shape`` of ``path`` (or of
    a copy at ``out``), the tensors and every other key unchanged."""
    from .export import write_fitted

    write_fitted(path, "noise_shape", shape, out)


def fit_args(argv: list) -> list:
    """The arguments that determine a fit (not ``--dry-run``, ``--plot``)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--plot":
            skip = True
        elif a != "--dry-run" and not a.startswith("--plot="):
            out.append(a)
    return out


def fit_parser(command: str, doc: str, steps: int, seed: int, tasks: int = 128) -> argparse.ArgumentParser:
    """The arguments of a ``physalpaca-train`` command that fits a key into a
    weights file (``noise-shape``, ``physical-floor``, ``noise-form``): the file, the fit's
    rollouts and seed, ``--dry-run`` and ``--plot``."""
    p = argparse.ArgumentParser(prog=f"physalpaca-train {command}", description=doc.split("\n\n")[0])
    p.add_argument("--weights", type=Path, required=True, help="the .safetensors file to fit (and write)")
    p.add_argument("--tasks", type=int, default=tasks, help=f"rollouts of the fit (default {tasks})")
    p.add_argument("--steps", type=int, default=steps, help=f"transitions per rollout (default {steps})")
    p.add_argument("--seed", type=int, default=seed)
    p.add_argument("--dry-run", action="store_true", help="print the fit, write nothing to the file")
    p.add_argument("--plot", type=Path, default=None, help="also draw the fit into this .png")
    return p


def fit_metadata(p: argparse.ArgumentParser, path: Path) -> dict:
    """The metadata of the ``--weights`` file a fit command was given; a
    missing file or one that is not a weights file ends the command with a
    usage error that names ``--weights``."""
    from safetensors import SafetensorError

    from .export import WeightsError, read_metadata

    if not path.is_file():
        p.error(f"--weights {path}: no such file")
    try:
        return read_metadata(path)
    except (WeightsError, SafetensorError, ValueError, OSError) as e:
        p.error(f"--weights {path}: not a weights file ({e})")


def record_fit(command: str, key: str, value: dict, args: argparse.Namespace, argv) -> None:
    """Records the fit's own command line in ``value`` and, unless
    ``--dry-run``, writes it as the fitted key ``key`` of ``--weights``."""
    from .export import write_fitted

    argv = sys.argv[1:] if argv is None else argv
    value["command"] = shlex.join(["physalpaca-train", command, *fit_args(argv)])
    if not args.dry_run:
        write_fitted(args.weights, key, value)
        print(f"wrote {key} into {args.weights}")


def main(argv=None) -> int:
    p = fit_parser("noise-shape", __doc__, steps=300, seed=17)
    args = p.parse_args(argv)
    if args.tasks < 1 or args.steps <= START:
        p.error(f"need --tasks >= 1 and --steps > {START}")
    if not args.weights.is_file():
        p.error(f"--weights {args.weights}: no such file")
    shape = fit(args.weights, args.tasks, args.steps, args.seed, plot=args.plot)
    record_fit("noise-shape", "noise_shape", shape, args, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
