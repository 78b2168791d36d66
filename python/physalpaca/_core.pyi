"""Type stubs of the compiled extension (hand-written; checked by mypy.stubtest)."""

from os import PathLike
from typing import Any, Dict, List, Literal, Optional, Tuple, TypedDict, Union, final

import numpy as np
from numpy.typing import ArrayLike, NDArray
from typing_extensions import Unpack, disjoint_base

__all__ = [
    "CartPole",
    "InverseLeastSquares",
    "LeastSquares",
    "NominalLeastSquares",
    "NominalModel",
    "Posterior",
    "simulate_batch",
    "__version__",
    "PhysalpacaError",
    "InvalidInputError",
    "NumericalError",
    "InsufficientDataError",
    "WeightsError",
    "Estimator",
    "Update",
]

__version__: str

_Array = NDArray[np.float64]

class _EstimatorOptions(TypedDict, total=False):
    """The keyword options of `Estimator.pretrained`, `from_file` and `nominal`."""

    max_hypotheses: int  # 1 (no change detection), 4, 16 or 32
    hazard: float  # change detection: prior probability of a change per step
    window: int  # change_prob = P(run length <= window)
    threshold: float  # an alarm onset when change_prob crosses it
    forgetting: float  # λ in (0, 1], P ← P/λ before each update
    noise: Literal["known", "scaled"]  # "scaled": unknown noise scale, Student-t predictive
    scale_shape: float  # prior shape a0 of the noise scale (noise="scaled")
    scale_rate: float  # prior rate b0 (noise="scaled")
    scale_discount: float  # discount of (a, b) per step (noise="scaled")
    process_noise: float  # per-step variance growth, a fraction of the prior variance

class PhysalpacaError(ValueError):
    """Base class of every error physalpaca raises."""

class InvalidInputError(PhysalpacaError):
    """An argument was refused: wrong shape, non-finite or non-physical."""

class NumericalError(PhysalpacaError):
    """A computation failed on finite input (divergence, overflow, loss of definiteness)."""

class InsufficientDataError(PhysalpacaError):
    """The observations so far do not determine the estimate."""

class WeightsError(PhysalpacaError):
    """A weights file or model was refused (see docs/weights.md)."""

@final
class CartPole:
    def __new__(
        cls,
        pole_mass: float,
        pole_length: float,
        cart_mass: float = 1.0,
        gravity: float = 9.81,
        cart_friction: float = 0.0,
        pivot_damping: float = 0.0,
        dt: float = 0.05,
        substeps: int = 1,
    ) -> CartPole: ...
    def step(self, state: ArrayLike, force: float) -> _Array: ...
    def rollout(self, state0: ArrayLike, forces: ArrayLike) -> _Array: ...
    def energy(self, state: ArrayLike) -> float: ...
    @property
    def pole_mass(self) -> float: ...
    @property
    def pole_length(self) -> float: ...
    @property
    def cart_mass(self) -> float: ...
    @property
    def gravity(self) -> float: ...
    @property
    def cart_friction(self) -> float: ...
    @property
    def pivot_damping(self) -> float: ...
    @property
    def dt(self) -> float: ...
    @property
    def substeps(self) -> int: ...

def simulate_batch(
    params: ArrayLike,
    states0: ArrayLike,
    forces: ArrayLike,
    *,
    dt: float = 0.05,
    substeps: int = 1,
    cart_mass: float = 1.0,
    gravity: float = 9.81,
    noise_std: float = 0.0,
    seed: int = 0,
) -> _Array: ...

@final
class NominalModel:
    def __new__(cls, cart_mass: float = 1.0, gravity: float = 9.81, l_est: float = 1.0, dt: float = 0.05) -> NominalModel: ...
    def features(self, state: ArrayLike, force: float) -> Tuple[_Array, _Array]: ...
    @property
    def cart_mass(self) -> float: ...
    @property
    def gravity(self) -> float: ...
    @property
    def l_est(self) -> float: ...
    @property
    def dt(self) -> float: ...

@disjoint_base
class LeastSquares:
    """The shared interface of the least-squares baselines."""

    def update(self, state: ArrayLike, force: float, next_state: ArrayLike) -> None: ...
    def theta(self) -> _Array: ...
    def estimate(self) -> _Array: ...
    def reset(self) -> None: ...
    @property
    def count(self) -> int: ...

@final
class NominalLeastSquares(LeastSquares):
    def __new__(
        cls, cart_mass: float = 1.0, gravity: float = 9.81, l_est: float = 1.0, dt: float = 0.05
    ) -> NominalLeastSquares: ...

@final
class InverseLeastSquares(LeastSquares):
    def __new__(
        cls, cart_mass: float = 1.0, gravity: float = 9.81, dt: float = 0.05, *, friction: bool = False
    ) -> InverseLeastSquares: ...
    def friction_estimate(self) -> _Array: ...
    @property
    def friction(self) -> bool: ...

@final
class Posterior:
    def __new__(
        cls, prior_mean: ArrayLike, prior_cov: ArrayLike, noise_cov: ArrayLike, forgetting: float = 1.0
    ) -> Posterior: ...
    def update(self, Phi: ArrayLike, b: ArrayLike, y: ArrayLike) -> float: ...
    def predict(self, Phi: ArrayLike, b: ArrayLike) -> Tuple[_Array, _Array]: ...
    def log_likelihood(self, Phi: ArrayLike, b: ArrayLike, y: ArrayLike) -> float: ...
    def reset(self) -> None: ...
    @property
    def mean(self) -> _Array: ...
    @property
    def cov(self) -> _Array: ...
    @property
    def prior_mean(self) -> _Array: ...
    @property
    def prior_cov(self) -> _Array: ...
    @property
    def noise_cov(self) -> _Array: ...
    @property
    def forgetting(self) -> float: ...
    @property
    def count(self) -> int: ...
    @property
    def dim(self) -> int: ...


@final
class Update:
    @property
    def pred_mean(self) -> _Array: ...
    @property
    def pred_cov(self) -> _Array: ...
    @property
    def log_likelihood(self) -> float: ...
    @property
    def params_mean(self) -> _Array: ...
    @property
    def params_std(self) -> _Array: ...
    @property
    def params_lo(self) -> _Array: ...
    @property
    def params_hi(self) -> _Array: ...
    @property
    def change_prob(self) -> float: ...
    @property
    def run_length(self) -> int: ...
    @property
    def noise_scale(self) -> float: ...
    @property
    def dof(self) -> float: ...
    @property
    def change_detected(self) -> bool: ...

@final
class Estimator:
    @staticmethod
    def pretrained(name: str, **options: Unpack[_EstimatorOptions]) -> Estimator: ...
    @staticmethod
    def from_file(path: Union[str, PathLike[str]], **options: Unpack[_EstimatorOptions]) -> Estimator: ...
    @staticmethod
    def nominal(
        *,
        prior_mean: Optional[ArrayLike] = None,
        prior_cov: Optional[ArrayLike] = None,
        noise_cov: Optional[ArrayLike] = None,
        cart_mass: float = 1.0,
        gravity: float = 9.81,
        l_est: float = 1.0,
        dt: float = 0.05,
        **options: Unpack[_EstimatorOptions],
    ) -> Estimator: ...
    @staticmethod
    def pretrained_names() -> List[str]: ...
    def update(self, state: ArrayLike, force: float, next_state: ArrayLike) -> Update: ...
    def predict(self, state: ArrayLike, force: float) -> Tuple[_Array, _Array]: ...
    def run(self, states: ArrayLike, forces: ArrayLike) -> Dict[str, _Array]: ...
    def features(self, state: ArrayLike, force: float) -> Tuple[_Array, _Array]: ...
    def prior(self) -> Tuple[_Array, _Array]: ...
    def posterior(self) -> Tuple[_Array, _Array]: ...
    def reset(self) -> None: ...
    @property
    def noise_cov(self) -> _Array: ...
    @property
    def variant(self) -> str: ...
    @property
    def dt(self) -> float: ...
    @property
    def dim(self) -> int: ...
    @property
    def count(self) -> int: ...
    @property
    def max_hypotheses(self) -> int: ...
    @property
    def noise(self) -> str: ...
    @property
    def metadata(self) -> Dict[str, Any]: ...
