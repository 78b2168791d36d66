"""Held-out metrics of a trained model and of the least-squares baselines.

After the first ``n`` transitions of each held-out task (posterior in
closed form, float64):

- ``mp_err``, ``l_err``: median relative error of ``m_p = θ₀`` and
  ``l = θ₁/θ₀`` read from the posterior mean of θ_nom (adaptive variants;
  the baselines' own estimates);
- ``nll_next``: mean over tasks of −log p(y_n) for the next transition
  under the predictive of docs/design.md#4-posterior-update (with the log 2π term);
- ``nll_rest``: the same averaged over all later transitions n..T−1 with
  the posterior frozen after n;
- ``rmse``: per-component RMSE of the predictive mean over transitions n..T−1.
"""

from __future__ import annotations

import math

import numpy as np
import physalpaca
import torch

from .config import TrainConfig
from .data import TaskBatch, sample_tasks
from .loss import gaussian_nll
from .model import PhysModel, covariance_from_precision, information_posterior
from .variants import BASELINES

#: Seed of the held-out tasks (never a training seed: those use [seed, 1]).
HELDOUT_SEED = 20_201_130


def heldout_tasks(cfg: TrainConfig, n_tasks: int = 200, horizon: int | None = None,
                  seed: int = HELDOUT_SEED) -> TaskBatch:
    """Held-out tasks of the config's scenario."""
    return sample_tasks(cfg, np.random.default_rng([seed, 7]), n_tasks, horizon)


def _relative_errors(est: np.ndarray, batch: TaskBatch) -> tuple[np.ndarray, np.ndarray]:
    m_true, l_true = batch.params[:, 0], batch.params[:, 1]
    return np.abs(est[:, 0] - m_true) / m_true, np.abs(est[:, 1] - l_true) / l_true


def evaluate_model(model: PhysModel, batch: TaskBatch, n: int = 20) -> dict:
    """The metrics above for ``model`` on ``batch``."""
    dev = model.input_mean.device
    f64 = torch.float64
    with torch.no_grad():
        states = torch.as_tensor(batch.states, dtype=f64, device=dev)
        forces = torch.as_tensor(batch.forces, dtype=f64, device=dev)
        N, T = forces.shape
        Phi, b = model.features(states[:, :-1], forces)
        y = states[:, 1:] - states[:, :-1]
        context = (torch.arange(T, device=dev) < n).to(f64).expand(N, T)
        mu0, P0 = model.prior()
        noise = model.noise_cov()
        mean, L = information_posterior(Phi, b, y, context, mu0, P0, torch.diagonal(noise))
        cov = covariance_from_precision(L)
        m = torch.einsum("ntip,np->nti", Phi, mean) + b
        S = torch.einsum("ntip,npq,ntjq->ntij", Phi, cov, Phi) + noise
        S = 0.5 * (S + S.transpose(-1, -2))
        nll = gaussian_nll(y - m, S)[:, n:]
        err = (y - m)[:, n:]
    out = {
        "nll_next": float(nll[:, 0].mean()),
        "nll_rest": float(nll.mean()),
        "rmse": err.pow(2).mean(dim=(0, 1)).sqrt().cpu().numpy(),
    }
    if model.cfg.adaptive:
        th = mean[:, :2].cpu().numpy()
        C = cov[:, :2, :2].cpu().numpy()
        est = np.stack([th[:, 0], th[:, 1] / th[:, 0]], axis=1)
        mp, ll = _relative_errors(est, batch)
        out["mp_err"], out["l_err"] = float(np.median(mp)), float(np.median(ll))
        # 90% intervals: m_p from its marginal, l by the delta method (docs/design.md#physical-read-out).
        l_hat = est[:, 1]
        sd_m = np.sqrt(C[:, 0, 0])
        sd_l = np.sqrt(np.maximum(C[:, 1, 1] - 2 * l_hat * C[:, 0, 1] + l_hat**2 * C[:, 0, 0], 0)) / np.abs(th[:, 0])
        out["mp_cover90"] = float(np.mean(np.abs(est[:, 0] - batch.params[:, 0]) <= 1.645 * sd_m))
        out["l_cover90"] = float(np.mean(np.abs(l_hat - batch.params[:, 1]) <= 1.645 * sd_l))
    else:
        out["mp_err"] = out["l_err"] = out["mp_cover90"] = out["l_cover90"] = math.nan
    return out


def evaluate_least_squares(kind: str, batch: TaskBatch, cfg: TrainConfig, n: int = 20) -> dict:
    """Median m_p and l errors of ``nominal-ls`` or ``inverse-ls`` after ``n``
    transitions; for ``nominal-ls`` also the prediction error of the fitted
    nominal model (NLL with the per-component residual variance of the
    context as its noise, the best a point estimate can claim)."""
    est = np.full((len(batch), 2), np.nan)
    nll_next, nll_rest, sq = [], [], []
    nominal = physalpaca.NominalModel(cfg.m_c, cfg.g, cfg.l_est, cfg.dt)
    for k in range(len(batch)):
        if kind == "nominal-ls":
            fit = physalpaca.NominalLeastSquares(cfg.m_c, cfg.g, cfg.l_est, cfg.dt)
        else:
            fit = physalpaca.InverseLeastSquares(cfg.m_c, cfg.g, cfg.dt)
        s, f = batch.states[k], batch.forces[k]
        for t in range(n):
            fit.update(s[t], float(f[t]), s[t + 1])
        try:
            est[k] = fit.estimate()
        except physalpaca.PhysalpacaError:
            continue
        if kind == "nominal-ls":
            theta = fit.theta()
            pred = np.array([(lambda A, c: A @ theta + c)(*nominal.features(s[t], float(f[t])))
                             for t in range(len(f))])
            r = (s[1:] - s[:-1]) - pred
            var = np.maximum(r[:n].var(axis=0), 1e-12)
            nll = 0.5 * ((r[n:] ** 2 / var).sum(1) + np.log(var).sum() + 4 * math.log(2 * math.pi))
            nll_next.append(nll[0])
            nll_rest.append(nll.mean())
            sq.append(r[n:] ** 2)
    mp, ll = _relative_errors(est, batch)
    out = {"mp_err": float(np.nanmedian(mp)), "l_err": float(np.nanmedian(ll))}
    if kind == "nominal-ls":
        out.update(nll_next=float(np.mean(nll_next)), nll_rest=float(np.mean(nll_rest)),
                   rmse=np.sqrt(np.concatenate(sq).mean(axis=0)))
    else:
        out.update(nll_next=math.nan, nll_rest=math.nan, rmse=np.full(4, np.nan))
    return out


def main(argv=None) -> int:
    """``python -m physalpaca_train.evaluate FILE…``: a markdown table of the
    held-out metrics of weights files (and the baselines of their scenarios)."""
    import argparse

    from . import export

    p = argparse.ArgumentParser(prog="python -m physalpaca_train.evaluate")
    p.add_argument("weights", nargs="+")
    p.add_argument("--n", type=int, default=20)
    p.add_argument("--tasks", type=int, default=200)
    args = p.parse_args(argv)
    print(f"held-out tasks: {args.tasks}, read-out after n = {args.n} transitions; NLL in nats per transition\n")
    print("| model | scenario | m_p error | l error | next-step NLL | NLL n..T | RMSE Δx Δv Δθ Δω |")
    print("|---|---|---:|---:|---:|---:|---|")
    scenarios = {}
    fmt = lambda x: "—" if math.isnan(x) else f"{100 * x:.1f}%"  # noqa: E731
    for path in args.weights:
        model = export.load(path)
        cfg = model.cfg
        batch = heldout_tasks(cfg, args.tasks)
        scenarios[cfg.scenario] = (cfg, batch)
        r = evaluate_model(model, batch, args.n)
        rmse = " ".join(f"{x:.2e}" for x in r["rmse"])
        print(f"| {path} ({cfg.variant}) | {cfg.scenario} | {fmt(r['mp_err'])} | {fmt(r['l_err'])} | "
              f"{r['nll_next']:.2f} | {r['nll_rest']:.2f} | {rmse} |")
    for scenario, (cfg, batch) in scenarios.items():
        for kind in BASELINES:
            r = evaluate_least_squares(kind, batch, cfg, args.n)
            nll = "—" if math.isnan(r["nll_next"]) else f"{r['nll_next']:.2f}"
            rest = "—" if math.isnan(r["nll_rest"]) else f"{r['nll_rest']:.2f}"
            rmse = " ".join(f"{x:.2e}" for x in r["rmse"]) if kind == "nominal-ls" else "—"
            print(f"| {kind} | {scenario} | {fmt(r['mp_err'])} | {fmt(r['l_err'])} | {nll} | {rest} | {rmse} |")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
