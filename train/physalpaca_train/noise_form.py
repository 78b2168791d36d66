"""Chooses how a model trained with an unknown noise scale runs it
(docs/design.md#unknown-noise-scale).

    physalpaca-train noise-form --weights FILE [--tasks 192] [--steps 600] [--seed 31] [--dry-run] [--plot PNG]

A model meta-trained with ``--noise-model scaled`` learned its features
under the Normal-Inverse-Gamma conjugate form, in which the prior of θ is
scaled by the noise scale s: a sensor 10× noisier also widens the prior of
the physical parameters 10× in variance. The estimator can run the same
learned scale plugged in instead (``noise="plugin"``): the same (a, b)
statistics, each step's noise ``ŝ·Σ_ε`` with ``ŝ = b/a``, and the prior of θ
in θ's own units. Which form predicts better is a property of the trained
features, so it is measured per file, after training and before the noise
shape (``noise-shape`` fits under the form chosen here).

The rule, fixed before any file was scored: run both forms with the
shipped change detector (K = ``HYPOTHESES``, no noise shape, no floor) over
rollouts of the model's own training task distribution (its recorded
recipe, initial speeds widened as for ``noise-shape``: the held-out
excitations, noise levels, friction and rod of
``physalpaca_train.calibration`` stay unseen), and score each task by its
mean one-step log predictive density over transitions ``START``..T (a
proper scoring rule: it rewards intervals that are right, not wide or
narrow). The plug-in form is chosen when its mean paired gain over the
tasks is positive by more than ``MARGIN`` standard errors; otherwise the
trained conjugate form stays.

Writes the key ``run_noise_model`` {model, log_score, command} into the
file's metadata, the tensors unchanged (``--dry-run``: print only);
``--plot`` draws the per-task gains.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .noise_shape import fit_metadata, fit_parser, fit_tasks, record_fit

#: Run-length hypotheses of the runs (the change-detecting estimator's).
HYPOTHESES = 16
#: First transition scored (the first steps carry the prior, not the form).
START = 20
#: Standard errors by which the plug-in form must win.
MARGIN = 2.0
FORMS = ("scaled", "plugin")


def scores(path: Path, tasks: int, steps: int, seed: int) -> dict:
    """Each form's per-task mean log predictive density over ``START``..T."""
    import physalpaca

    from .export import read_metadata

    meta = read_metadata(path)
    batch = fit_tasks(meta, tasks, steps, seed)
    # Both forms with the file's own scale prior (a0, b0, δ).
    prior = {f"scale_{k}": float(v) for k, v in meta["scale_prior"].items()}
    out = {}
    for form in FORMS:
        est = physalpaca.Estimator.from_file(path, max_hypotheses=HYPOTHESES, noise=form, noise_shape="none",
                                             physical_floor="none", **prior)
        ll = est.run_batch(batch.states, batch.forces)["log_likelihood"]
        out[form] = ll[:, START:].mean(axis=1)
    return out


def choose(per_task: dict) -> dict:
    """The form the rule picks, with the scores it read (``run_noise_model``
    without ``command``)."""
    gain = per_task["plugin"] - per_task["scaled"]
    se = float(gain.std(ddof=1) / np.sqrt(len(gain))) if len(gain) > 1 else float("inf")
    model = "plugin" if gain.mean() > MARGIN * se else "scaled"
    return {
        "model": model,
        "log_score": {
            "scaled": float(per_task["scaled"].mean()),
            "plugin": float(per_task["plugin"].mean()),
            "gain": float(gain.mean()),
            "gain_se": se,
            "tasks": int(len(gain)),
            "wins": int(np.sum(gain > 0)),
        },
    }


def plot(per_task: dict, path: Path, name: str) -> Path:
    """Each task's gain of the plug-in form, sorted, with the rule's band."""
    from .plots import _save, plt  # plots sets the headless backend first

    gain = np.sort(per_task["plugin"] - per_task["scaled"])
    se = gain.std(ddof=1) / np.sqrt(len(gain))
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(np.arange(1, len(gain) + 1), gain, ".", label="task")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.axhline(gain.mean(), color="C1", label=f"mean {gain.mean():+.3f}")
    ax.axhspan(-MARGIN * se, MARGIN * se, color="C1", alpha=0.15, label=f"±{MARGIN:g} standard errors")
    ax.set_xlabel("task (sorted)")
    ax.set_ylabel("plug-in minus conjugate log score (nats/step)")
    ax.set_title(f"{name}: noise form ({len(gain)} training-distribution tasks)")
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path, dpi=120)


def main(argv=None) -> int:
    p = fit_parser("noise-form", __doc__, steps=600, seed=31, tasks=192)
    args = p.parse_args(argv)
    if args.tasks < 2:
        p.error(f"--tasks must be >= 2 (the rule needs a standard error), got {args.tasks}")
    if args.steps <= START:
        p.error(f"--steps must be > {START}, got {args.steps}")
    meta = fit_metadata(p, args.weights)
    if meta.get("noise_model", "known") != "scaled":
        p.error(f"--weights {args.weights}: trained with noise_model {meta.get('noise_model', 'known')!r}; "
                "only a model trained with --noise-model scaled has a learned scale to run")
    per_task = scores(args.weights, args.tasks, args.steps, args.seed)
    value = choose(per_task)
    s = value["log_score"]
    print(f"{args.weights.name}: mean log score per step over {s['tasks']} tasks x {args.steps} transitions "
          f"(from {START}): conjugate {s['scaled']:.4f}, plug-in {s['plugin']:.4f}; gain {s['gain']:+.4f} "
          f"± {s['gain_se']:.4f} (one standard error), plug-in better on {s['wins']} of {s['tasks']} tasks "
          f"-> {value['model']}")
    if args.plot is not None:
        print(f"wrote {plot(per_task, args.plot, args.weights.stem)}")
    record_fit("noise-form", "run_noise_model", value, args, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
