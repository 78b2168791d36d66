"""physalpaca: online identification of a cart-pole with a Bayesian update per step.

The numerics live in the Rust core; this package is its Python face. All arrays
returned are float64 numpy arrays; inputs accept anything convertible to float64.

>>> import numpy as np, physalpaca
>>> plant = physalpaca.CartPole(pole_mass=0.3, pole_length=0.9, dt=0.05, substeps=4)
>>> states = plant.rollout([0.0, 0.0, 1.0, 0.0], 5.0 * np.sin(0.7 * np.arange(40)))
>>> ls = physalpaca.InverseLeastSquares(dt=0.05)
>>> for k in range(40):
...     ls.update(states[k], 5.0 * np.sin(0.7 * k), states[k + 1])
>>> np.round(ls.estimate(), 2).tolist()
[0.3, 0.9]
"""

from ._core import (
    CartPole,
    Controller,
    Estimator,
    ForceSpaceEstimator,
    InsufficientDataError,
    InvalidInputError,
    InverseLeastSquares,
    LeastSquares,
    NominalLeastSquares,
    NominalModel,
    NumericalError,
    PhysalpacaError,
    Posterior,
    StateError,
    Update,
    WeightsError,
    __version__,
    kernel_paths,
    simulate_batch,
)

__all__ = [
    "CartPole",
    "Controller",
    "Estimator",
    "ForceSpaceEstimator",
    "InsufficientDataError",
    "InvalidInputError",
    "InverseLeastSquares",
    "LeastSquares",
    "NominalLeastSquares",
    "NominalModel",
    "NumericalError",
    "PhysalpacaError",
    "Posterior",
    "StateError",
    "Update",
    "WeightsError",
    "__version__",
    "kernel_paths",
    "simulate_batch",
]
