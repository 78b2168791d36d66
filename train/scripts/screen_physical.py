"""A quick screen of a trained file's physical block, in PyTorch alone (no Rust core needed).

    python train/scripts/screen_physical.py FILE.safetensors [FILE ...] [--friction] [--tasks 200] [--noise-scale F ...]

Prints the median relative error of m_p and l after 10, 20 and 50 transitions on `physalpaca-train quality`'s
held-out clean tasks (in and out of the training ranges, 60 transitions, sigma = 1e-3), or with `--friction` on
200 tasks of the friction scenario (seed 31416). The read-out is the posterior mean of the closed-form Gaussian
posterior (`model.information_posterior`) with the file's prior and Sigma_eps, and no noise shape: under the
scaled noise model the mean is the same (the noise scale cancels), so this is the Rust estimator's K = 1 mean with
`noise_shape="none"` (the shipped `adaptive` gives 0.9% / 1.3% after 20 here, and through the wheel). It reads a
file the weights contract of the core would refuse (a research variant, `train/experiments/`), which is what it is
for: screening a recipe in seconds before building it into the core. `--noise-scale F ...` repeats the screen with
Sigma_eps times each F (the prior-to-noise ratio the posterior weighs the data by).
"""
from __future__ import annotations

import argparse

import numpy as np
import torch
from physalpaca_train import export, quality
from physalpaca_train.config import TrainConfig
from physalpaca_train.data import sample_tasks
from physalpaca_train.model import information_posterior

AT = (10, 20, 50)


def errors(model, tasks, at=AT, noise_scale: float = 1.0) -> dict:
    """{n: (median |m_p/truth − 1|, median |l/truth − 1|)} after n transitions,
    with the file's Σ_ε times ``noise_scale``."""
    st = torch.as_tensor(tasks.states, dtype=torch.float64)
    forces = torch.as_tensor(tasks.forces, dtype=torch.float64)
    N, T = forces.shape
    with torch.no_grad():
        Phi, b = model.features(st[:, :-1], forces)
        y = st[:, 1:] - st[:, :-1]
        mu0, P0 = model.prior()
        noise_var = torch.diagonal(model.noise_cov()) * noise_scale
        out = {}
        for n in at:
            mask = (torch.arange(T)[None] < n).to(torch.float64).expand(N, T)
            mean, _ = information_posterior(Phi, b, y, mask, mu0, P0, noise_var)
            m, l = mean[:, 0].numpy(), (mean[:, 1] / mean[:, 0]).numpy()
            out[n] = (float(np.median(np.abs(m / tasks.params[:, 0] - 1))),
                      float(np.median(np.abs(l / tasks.params[:, 1] - 1))))
    return out


def line(res: dict) -> str:
    return " ".join(f"@{n} {m:.1%}/{l:.1%}" for n, (m, l) in res.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--friction", action="store_true", help="the friction scenario's tasks instead of quality's")
    ap.add_argument("--tasks", type=int, default=200)
    ap.add_argument("--noise-scale", type=float, nargs="+", default=[1.0], metavar="F",
                    help="screen with Sigma_eps times each F (default 1)")
    args = ap.parse_args()
    if args.tasks < 1:
        ap.error(f"--tasks must be >= 1, got {args.tasks}")
    if not all(np.isfinite(f) and f > 0 for f in args.noise_scale):
        ap.error(f"--noise-scale must be finite and > 0, got {args.noise_scale}")
    torch.set_num_threads(1)
    if args.friction:
        rng = np.random.default_rng(31_416)
        sets = {"friction": sample_tasks(TrainConfig(scenario="friction"), rng, args.tasks, 60)}
    else:
        sets = {"in range": quality.in_range_tasks(args.tasks), "out of range": quality.out_of_range_tasks(args.tasks)}
    print("m_p / l median relative error after n transitions")
    for path in args.files:
        model = export.load(path)
        for f in args.noise_scale:
            label = path if args.noise_scale == [1.0] else f"{path} (Sigma_eps x {f:g})"
            parts = (f"{name} {line(errors(model, t, noise_scale=f))}" for name, t in sets.items())
            print(f"{label}: " + " | ".join(parts), flush=True)


if __name__ == "__main__":
    main()
