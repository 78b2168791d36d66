"""The plug-in noise form on data with little or no sensor noise (README,
"Known defect of the plug-in form").

    python train/scripts/plugin_noise_free.py

One 1000-step rollout of a 0.3 kg, 0.8 m pole under a sum of five random
sines (seed 1, |F| ≤ 10 N), with sensor noise σ ∈ {0, 1e-5, 1e-4, 1e-3}
added; each shipped model with a learned scale runs it under
``noise="plugin"`` and ``noise="scaled"`` with K = 1 and K = 16. Prints
whether each run finishes, the smallest noise scale it reported, or the
error it raised.
"""

import numpy as np

import physalpaca

MODELS = ("adaptive", "adaptive-friction", "adaptive-orth", "alpaca", "residual")


def main() -> None:
    rng = np.random.default_rng(1)
    plant = physalpaca.CartPole(pole_mass=0.3, pole_length=0.8, dt=0.05, substeps=4)
    t = 0.05 * np.arange(1000)
    forces = sum(a * np.sin(w * t + p) for a, w, p in zip(rng.uniform(1, 3, 5), rng.uniform(0.5, 6, 5),
                                                         rng.uniform(0, 6.3, 5)))
    forces = np.clip(forces, -10.0, 10.0)
    clean = plant.rollout([0.0, 0.0, 0.3, 0.0], forces)
    for sigma in (0.0, 1e-5, 1e-4, 1e-3):
        states = clean + rng.normal(0.0, sigma, clean.shape) if sigma else clean
        for name in MODELS:
            for noise in ("plugin", "scaled"):
                for k in (1, 16):
                    est = physalpaca.Estimator.pretrained(name, max_hypotheses=k, noise=noise)
                    try:
                        out = est.run(states, forces)
                        result = f"runs, smallest noise scale {np.min(out['noise_scale']):.1e}"
                    except physalpaca.PhysalpacaError as e:
                        result = f"{type(e).__name__}: {e}"
                    print(f"σ = {sigma:g}, {name}, {noise}, K = {k}: {result}", flush=True)


if __name__ == "__main__":
    main()
