"""Rust (the wheel) against torch (the trainer) on the shipped models:
features, online posterior and predictive NLL (issue: meta-training).

Needs torch and physalpaca-train; ./test.sh installs both and sets
PHYSALPACA_REQUIRE_TORCH=1, so in CI a missing torch is a failure, not a skip.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

import physalpaca

if os.environ.get("PHYSALPACA_REQUIRE_TORCH") == "1":
    import torch  # noqa: F401
    from physalpaca_train import export, model as tmodel, variants
else:
    torch = pytest.importorskip("torch")
    export = pytest.importorskip("physalpaca_train.export")
    tmodel = pytest.importorskip("physalpaca_train.model")
    variants = pytest.importorskip("physalpaca_train.variants")

NAMES = list(variants.SHIPPED)
# Every kernel path this CPU supports (physalpaca::simd): the parity holds on each.
KERNELS = physalpaca.kernel_paths()


def random_inputs(n: int, seed: int):
    rng = np.random.default_rng(seed)
    states = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-3, 3, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(-8, 8, n)])
    return states, rng.uniform(-10, 10, n)


@pytest.mark.parametrize("kernels", KERNELS)
@pytest.mark.parametrize("name", NAMES)
def test_features_match_torch(name, kernels):
    path = variants.weights_path(name)
    est = physalpaca.Estimator.from_file(path, kernels=kernels)
    net = export.load(path)
    states, forces = random_inputs(1000, 1)
    worst = 0.0
    for s, f in zip(states, forces):
        Phi_r, b_r = est.features(s, f)
        Phi_t, b_t = tmodel.features_numpy(net, s, f)
        scale = np.maximum(np.abs(Phi_t), 1e-3 * np.abs(Phi_t).max())
        worst = max(worst, float(np.max(np.abs(Phi_r - Phi_t) / scale)))
        np.testing.assert_allclose(b_r, b_t, rtol=1e-5, atol=1e-9)
    assert worst < 1e-5, f"{name}: worst relative feature difference {worst:.2e}"


@pytest.mark.parametrize("kernels", KERNELS)
@pytest.mark.parametrize("name", NAMES)
def test_online_posterior_matches_torch_closed_form(name, kernels):
    path = variants.weights_path(name)
    net = export.load(path)
    rng = np.random.default_rng(2)
    t = np.arange(20) * 0.05
    forces = 8 * np.sin(2 * np.pi * 0.7 * t + 0.3) + 2 * np.sin(2 * np.pi * 1.9 * t)
    states = physalpaca.simulate_batch([[0.25, 0.8]], [[0.1, 0.0, rng.uniform(-3, 3), 0.5]], forces[None], substeps=4, noise_std=1e-3, seed=3)[0]
    for n in (0, 1, 5, 20):
        # The Gaussian closed form: a model that records the scaled likelihood
        # is compared with its noise known (its scaled loss has its own test,
        # train/tests/test_noise_model.py); the torch model states one Σ_ε,
        # so the fitted noise shape is off (tests/test_noise_shape.py).
        est = physalpaca.Estimator.from_file(path, noise="known", noise_shape="none", kernels=kernels)
        if n:
            est.run(states[: n + 1], forces[:n])
        mean_r, cov_r = est.posterior()
        mean_t, cov_t = tmodel.closed_form_posterior(net, states, forces, n)
        assert np.max(np.abs(mean_r - mean_t)) <= 1e-8 * max(1.0, np.max(np.abs(mean_t))), (name, kernels, n)
        assert np.max(np.abs(cov_r - cov_t)) <= 1e-8 * max(1.0, np.max(np.abs(cov_t))), (name, n)
        if n < 20:
            # The predictive NLL of the next transition agrees too.
            m_t, S_t = tmodel.predictive(net, mean_t, cov_t, states[n], forces[n])
            r = states[n + 1] - states[n] - m_t
            nll_t = 0.5 * r @ np.linalg.solve(S_t, r) + 0.5 * np.linalg.slogdet(S_t)[1] + 2 * math.log(2 * math.pi)
            nll_r = -est.update(states[n], forces[n], states[n + 1]).log_likelihood
            assert abs(nll_r - nll_t) <= 1e-6 * max(1.0, abs(nll_t)), (name, n, nll_r, nll_t)
