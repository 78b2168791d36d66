"""Shared fixtures: small models of every variant with non-trivial priors."""

import numpy as np
import pytest
import torch

from physalpaca_train.config import TrainConfig
from physalpaca_train.data import input_statistics
from physalpaca_train.model import PhysModel
from physalpaca_train.variants import VARIANTS

torch.set_num_threads(1)


def make_model(variant: str, seed: int = 0, scenario: str = "clean") -> PhysModel:
    """A freshly initialized model whose prior has off-diagonal structure and
    whose noise differs per component, so that tests see every term."""
    cfg = TrainConfig(variant=variant, scenario=scenario, seed=seed, input_stats_tasks=32)
    mean, std = input_statistics(cfg, seed)
    torch.manual_seed(seed)
    model = PhysModel(cfg, mean, std)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        model.mu_net.copy_(0.1 * torch.randn(cfg.n_phi, generator=g, dtype=torch.float64))
        model.prior_chol.copy_(0.05 * torch.randn(cfg.n_phi, cfg.n_phi, generator=g, dtype=torch.float64))
        model.log_noise_var.copy_(torch.log(torch.tensor([1e-6, 4e-4, 2e-5, 1e-3], dtype=torch.float64)))
    return model


@pytest.fixture(params=VARIANTS)
def model(request) -> PhysModel:
    return make_model(request.param)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
