"""The noise model of the Bayesian ``nominal-ls`` estimator.

    python -m physalpaca_train.nominal_noise [--tasks 500] [--horizon 100] [--seed 0]

The nominal model (docs/design.md#2-nominal-model-and-baselines: an Euler step with ``D ≈ m_c``) is wrong even
at the true parameters, so its noise covariance has to cover that model
error, not only the sensor noise. This prints ``Σ_ε = E[r rᵀ]`` of the
residual ``r = y − Φ_nom θ_true − φ_nom`` over tasks of the ``clean``
scenario — the constant ``NOMINAL_NOISE_COV`` in
``crates/physalpaca/src/nominal_estimator.rs`` — and the spread of the
normalized residual, which is heavy-tailed.
"""

from __future__ import annotations

import argparse

import numpy as np
import physalpaca

from .config import TrainConfig
from .data import sample_tasks


def nominal_residuals(tasks: int, horizon: int, seed: int) -> np.ndarray:
    """Residuals (tasks·horizon, 4) of the nominal model at the true θ_nom."""
    cfg = TrainConfig(scenario="clean")
    batch = sample_tasks(cfg, np.random.default_rng(seed), tasks, horizon)
    model = physalpaca.NominalModel(cfg.m_c, cfg.g, cfg.l_est, cfg.dt)
    theta = batch.theta_nom
    y = batch.targets
    out = np.empty(y.shape)
    for i in range(tasks):
        for k in range(horizon):
            Phi, phi = model.features(batch.states[i, k], batch.forces[i, k])
            out[i, k] = y[i, k] - Phi @ theta[i] - phi
    return out.reshape(-1, 4)


def second_moment(r: np.ndarray) -> np.ndarray:
    """``E[r rᵀ]`` (4, 4)."""
    return r.T @ r / len(r)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m physalpaca_train.nominal_noise", description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", type=int, default=500)
    p.add_argument("--horizon", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    r = nominal_residuals(args.tasks, args.horizon, args.seed)
    S = second_moment(r)
    print(f"Σ_ε = E[r rᵀ] over {args.tasks} tasks × {args.horizon} transitions (clean scenario, seed {args.seed}):")
    for row in S:
        print("    " + ", ".join(f"{v:.2e}" for v in row) + ",")
    sd = np.sqrt(np.diag(S))
    print("standard deviations [Δx, Δv, Δθ, Δω]:", np.array2string(sd, precision=4))
    q = np.percentile(np.abs(r) / sd, [50, 90, 99], axis=0)
    for name, row in zip(("median", "90%", "99%"), q):
        print(f"|r|/σ {name:>6}:", np.array2string(row, precision=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
