"""The `adaptive` estimator step four ways, in one process on the same inputs.

(a) the wheel's ``Estimator.update`` called once per step from Python,
(b) ``Estimator.run`` over the whole trajectory,
(c) the same step in NumPy, written here (same network from the same
    weights, same posterior update),
(d) the same step in PyTorch eager (float64, one thread),

all with Σ_ε known (the wheel told `noise="known"`: the shipped models run an
unknown noise scale by default).

First all four run over the same trajectory from the prior and must agree
(predictive mean and covariance, log likelihood, final posterior); then each
is timed, side by side: every round times each implementation once (and (b)
once per kernel path, ``physalpaca.kernel_paths()``), so that a machine
whose speed drifts slows them alike. Prints a markdown table of the
per-step medians over the rounds and their ratios to (b) on the fastest
path, and writes it to ``--out``.

    python benches/compare.py [--weights PATH] [--steps 2000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import physalpaca

ROOT = Path(__file__).resolve().parents[1]
# The variants and the weights' place come from the training package's
# variants module, installed (`pip install -e train`) or, failing that, this
# checkout's: it needs neither torch nor an install.
sys.path.append(str(ROOT / "train"))
from physalpaca_train.variants import ADAPTIVE, weights_path  # noqa: E402

LN_2PI = math.log(2 * math.pi)


def load(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Tensors (float32, as stored) and the `physalpaca` metadata object."""
    from safetensors import safe_open

    with safe_open(str(path), framework="np") as f:
        meta = json.loads(f.metadata()["physalpaca"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    if meta["variant"] not in ADAPTIVE:
        raise SystemExit(f"{path}: variant {meta['variant']!r}; the comparison is of the stacked step")
    return tensors, meta


def trajectory(meta: dict, steps: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A pole (m_p = 0.3, l = 0.8) under a multisine force, sensor noise 1e-3."""
    rng = np.random.default_rng(seed)
    dt = meta["dt"]
    t = np.arange(steps) * dt
    freq, phase = rng.uniform(0.1, 2.0, 6), rng.uniform(0, 2 * np.pi, 6)
    weight = rng.uniform(0.2, 1.0, 6)
    forces = 10.0 * (weight / weight.sum()) @ np.sin(2 * np.pi * freq[:, None] * t + phase[:, None])
    s0 = [[0.0, 0.0, rng.uniform(-np.pi, np.pi), 0.0]]
    params = [[0.3, 0.8]]
    states = physalpaca.simulate_batch(params, s0, forces[None], dt=dt, substeps=4, noise_std=1e-3, seed=seed)[0]
    return states, forces


def shape_gains(meta: dict):
    """``|ω| ↦ √g (4,)``, the noise shape the file records (docs/design.md#noise-shape;
    ``np.interp`` is flat beyond the last knot), or None."""
    shape = meta.get("noise_shape")
    if shape is None:
        return None
    knots, log_gain = np.asarray(shape["knots"]), np.asarray(shape["log_gain"])
    return lambda w: np.sqrt(np.exp([np.interp(abs(w), knots, row) for row in log_gain]))


class NumpyStep:
    """The adaptive step in NumPy, float64 throughout."""

    def __init__(self, w: dict[str, np.ndarray], meta: dict):
        f = lambda k: w[k].astype(np.float64)  # noqa: E731
        self.W = [f(f"layers.{i}.weight") for i in range(3)]
        self.b = [f(f"layers.{i}.bias") for i in range(3)]
        self.act = np.tanh if meta["activation"] == "tanh" else (lambda x: np.maximum(x, 0.0))
        self.z_mean, self.z_std = f("input_mean"), f("input_std")
        self.m_c, self.g, self.l, self.dt = meta["m_c"], meta["g"], meta["l_est"], meta["dt"]
        self.noise = f("noise_cov")
        self.gains = shape_gains(meta)
        self.mu, self.P = f("prior_mean"), f("prior_cov")
        self.n_phi = self.W[2].shape[0] // 4

    def features(self, s: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray]:
        v, th, w = s[1], s[2], s[3]
        sin, cos = math.sin(th), math.cos(th)
        z = (np.array([v, sin, cos, w, u]) - self.z_mean) / self.z_std
        h = self.act(self.W[0] @ z + self.b[0])
        h = self.act(self.W[1] @ h + self.b[1])
        net = (self.W[2] @ h + self.b[2]).reshape(4, self.n_phi)
        k = self.dt / self.m_c
        nom = np.zeros((4, 2))
        nom[1] = k * self.g * sin * cos, k * w * w * sin
        nom[3, 0] = k * (-self.g * sin - self.l * w * w * sin * cos) / self.l
        b = np.array([self.dt * v, k * u, self.dt * w, k * (-u * cos - self.m_c * self.g * sin) / self.l])
        return np.hstack([nom, net]), b

    def update(self, s: np.ndarray, u: float, s_next: np.ndarray):
        Phi, b = self.features(s, u)
        mean = Phi @ self.mu + b
        C = self.P @ Phi.T
        noise = self.noise if self.gains is None else self.noise * np.outer(*(2 * [self.gains(s[3])]))
        S = Phi @ C + noise
        L = np.linalg.cholesky(S)
        Linv = np.linalg.inv(L)
        z = Linv @ (s_next - s - mean)
        W = C @ Linv.T
        self.mu = self.mu + W @ z
        self.P = self.P - W @ W.T
        self.P = 0.5 * (self.P + self.P.T)
        ll = -0.5 * z @ z - np.log(np.diag(L)).sum() - 2 * LN_2PI
        return mean, S, ll


class TorchStep:
    """The adaptive step in PyTorch eager, float64 on the CPU."""

    def __init__(self, w: dict[str, np.ndarray], meta: dict):
        import torch

        self.torch = torch
        t = lambda k: torch.from_numpy(w[k].astype(np.float64))  # noqa: E731
        self.W = [t(f"layers.{i}.weight") for i in range(3)]
        self.b = [t(f"layers.{i}.bias") for i in range(3)]
        self.act = torch.tanh if meta["activation"] == "tanh" else torch.relu
        self.z_mean, self.z_std = t("input_mean"), t("input_std")
        self.m_c, self.g, self.l, self.dt = meta["m_c"], meta["g"], meta["l_est"], meta["dt"]
        self.noise = t("noise_cov")
        self.gains = shape_gains(meta)
        self.mu, self.P = t("prior_mean"), t("prior_cov")
        self.n_phi = self.W[2].shape[0] // 4

    def update(self, s: np.ndarray, u: float, s_next: np.ndarray):
        torch = self.torch
        with torch.no_grad():
            v, th, w = float(s[1]), float(s[2]), float(s[3])
            sin, cos = math.sin(th), math.cos(th)
            z = (torch.tensor([v, sin, cos, w, u], dtype=torch.float64) - self.z_mean) / self.z_std
            h = self.act(self.W[0] @ z + self.b[0])
            h = self.act(self.W[1] @ h + self.b[1])
            net = (self.W[2] @ h + self.b[2]).reshape(4, self.n_phi)
            k = self.dt / self.m_c
            nom = torch.zeros(4, 2, dtype=torch.float64)
            nom[1, 0], nom[1, 1] = k * self.g * sin * cos, k * w * w * sin
            nom[3, 0] = k * (-self.g * sin - self.l * w * w * sin * cos) / self.l
            b = torch.tensor([self.dt * v, k * u, self.dt * w, k * (-u * cos - self.m_c * self.g * sin) / self.l], dtype=torch.float64)
            Phi = torch.cat([nom, net], dim=1)
            mean = Phi @ self.mu + b
            C = self.P @ Phi.T
            noise = self.noise
            if self.gains is not None:
                d = torch.from_numpy(self.gains(w))
                noise = noise * torch.outer(d, d)
            S = Phi @ C + noise
            L = torch.linalg.cholesky(S)
            r = torch.from_numpy(s_next - s) - mean
            z = torch.linalg.solve_triangular(L, r[:, None], upper=False)[:, 0]
            W = torch.linalg.solve_triangular(L, C.T, upper=False).T
            self.mu = self.mu + W @ z
            self.P = self.P - W @ W.T
            self.P = 0.5 * (self.P + self.P.T)
            ll = -0.5 * (z @ z) - torch.log(torch.diagonal(L)).sum() - 2 * LN_2PI
            return mean.numpy(), S.numpy(), float(ll)


def check_agreement(path: Path, w, meta, states, forces) -> None:
    """(a)–(d) from the prior over the same trajectory; raises on a mismatch."""
    n = len(forces)
    a = physalpaca.Estimator.from_file(path, noise="known")
    ups = [a.update(states[k], forces[k], states[k + 1]) for k in range(n)]
    ra = {
        "pred_mean": np.array([u.pred_mean for u in ups]),
        "pred_cov": np.array([u.pred_cov for u in ups]),
        "log_likelihood": np.array([u.log_likelihood for u in ups]),
    }
    b = physalpaca.Estimator.from_file(path, noise="known")
    rb = b.run(states, forces)
    results = {"(a) update": (ra, a.posterior()[0]), "(b) run": (rb, b.posterior()[0])}
    for name, cls in (("(c) numpy", NumpyStep), ("(d) torch", TorchStep)):
        step = cls(w, meta)
        out = [step.update(states[k], forces[k], states[k + 1]) for k in range(n)]
        r = {
            "pred_mean": np.array([o[0] for o in out]),
            "pred_cov": np.array([o[1] for o in out]),
            "log_likelihood": np.array([float(o[2]) for o in out]),
        }
        mu = step.mu if isinstance(step.mu, np.ndarray) else step.mu.numpy()
        results[name] = (r, mu)
    ref, ref_mu = results["(a) update"]
    worst = 0.0
    for name, (r, mu) in results.items():
        for key in ref:
            scale = max(np.abs(ref[key]).max(), 1e-12)
            err = np.abs(r[key] - ref[key]).max() / scale
            worst = max(worst, err)
            if not err < 1e-7:
                raise SystemExit(f"{name} disagrees with (a) on {key}: relative difference {err:.2e}")
        err = np.abs(mu - ref_mu).max() / np.abs(ref_mu).max()
        worst = max(worst, err)
        if not err < 1e-6:
            raise SystemExit(f"{name} disagrees with (a) on the final posterior mean: {err:.2e}")
    print(f"agreement: (a)-(d) match over {n} steps (largest relative difference {worst:.1e})")


def interleaved(cases, steps: int, rounds: int) -> list[float]:
    """Median seconds per step of each `(setup, run)` in `cases`, timed once
    per round each, the rounds alternating the cases."""
    times: list[list[float]] = [[] for _ in cases]
    for _ in range(rounds):
        for i, (setup, run) in enumerate(cases):
            obj = setup()
            t0 = time.perf_counter()
            run(obj)
            times[i].append((time.perf_counter() - t0) / steps)
    return [statistics.median(t) for t in times]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", type=Path, default=weights_path("adaptive"))
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=ROOT / "target" / "compare.md")
    args = ap.parse_args()
    if not args.weights.exists():
        raise SystemExit(f"{args.weights} not found: pass --weights PATH to an adaptive model (docs/weights.md)")

    import torch

    torch.set_num_threads(1)
    w, meta = load(args.weights)
    states, forces = trajectory(meta, args.steps)
    check_agreement(args.weights, w, meta, states[:201], forces[:200])

    T = args.steps

    def fresh(kernels: str = "auto"):
        return lambda: physalpaca.Estimator.from_file(args.weights, kernels=kernels, noise="known")

    def loop_update(est):
        for k in range(T):
            est.update(states[k], forces[k], states[k + 1])

    def loop_run(est):
        est.run(states, forces)

    def loop_step(step):
        for k in range(T):
            step.update(states[k], forces[k], states[k + 1])

    paths = physalpaca.kernel_paths()
    fastest = paths[-1]
    names = [
        "(a) `Estimator.update` per step (Python loop)",
        f"(b) `Estimator.run` over the trajectory ({fastest})",
        "(c) NumPy step",
        "(d) PyTorch eager step (float64, 1 thread)",
    ] + [f"(b) on the {p} kernels" for p in paths[:-1]]
    cases = [
        (fresh(), loop_update),
        (fresh(), loop_run),
        (lambda: NumpyStep(w, meta), loop_step),
        (lambda: TorchStep(w, meta), loop_step),
    ] + [(fresh(p), loop_run) for p in paths[:-1]]
    rows = list(zip(names, interleaved(cases, T, args.repeats)))
    ref_name = f"(b) on {fastest}"
    ref = rows[1][1]
    lines = [
        f"`adaptive` step, K = 1, f64, {T} steps ({meta['variant']}, {args.weights.name}); "
        f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, "
        f"NumPy {np.__version__}, torch {torch.__version__}",
        "",
        f"| implementation | median per step | × {ref_name} |",
        "|---|---|---|",
    ]
    for name, t in rows:
        lines.append(f"| {name} | {t * 1e6:.2f} µs | {t / ref:.1f} |")
    table = "\n".join(lines)
    print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(table + "\n")
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
