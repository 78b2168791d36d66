//! The contract every online estimator keeps: one trait, implemented by the
//! trained-model [`Estimator`](crate::estimator::Estimator) and by the
//! nominal block alone
//! ([`NominalEstimator`](crate::nominal_estimator::NominalEstimator)).
//!
//! Code that runs an estimator — an evaluation loop, a controller, the
//! Python bindings — is written once against [`OnlineEstimator`], and works
//! for every variant and every bound `K` on the run-length hypotheses. The
//! trait is object safe, so `&mut dyn OnlineEstimator<f64, State = State<f64>,
//! Input = f64>` ([`DynCartPoleEstimator`]) holds any of them.
//!
//! The plant's state and input are associated types, so a plant other than
//! the cart-pole brings its own. The observation `y = s' − s` is 4-dimensional
//! for every estimator today (the posterior's kernel is 4 × N); the
//! force-space model generalizes it.
//!
//! ```
//! use physalpaca::{OnlineEstimator, State};
//! use physalpaca::estimator::Estimator;
//! use physalpaca::nominal_estimator::NominalEstimator;
//!
//! /// Absorbs one transition with any estimator and returns its log density.
//! fn absorb(est: &mut dyn OnlineEstimator<f64, State = State<f64>, Input = f64>) -> physalpaca::Result<f64> {
//!     let step = est.update(&State::new(0.0, 0.0, 0.5, 0.0), 1.0, &State::new(0.0, 0.06, 0.49, -0.3))?;
//!     Ok(step.log_likelihood)
//! }
//! let mut trained = Estimator::<f64, _, _>::pretrained("adaptive")?;
//! let mut nominal = NominalEstimator::<f64, 16>::standard()?;
//! assert!(absorb(&mut trained)?.is_finite() && absorb(&mut nominal)?.is_finite());
//! assert_eq!((trained.count(), nominal.count()), (1, 1));
//! assert_eq!((trained.name(), nominal.name()), ("adaptive", "nominal-ls"));
//! # Ok::<(), physalpaca::Error>(())
//! ```

use core::fmt;

use nalgebra::{Matrix4, Vector4};

use crate::changepoint::{ChangeConfig, Step};
use crate::physical::PhysicalEstimate;
use crate::posterior::{NoiseModel, Prediction};
use crate::simd::KernelPath;
use crate::weights::{NoiseShape, PhysicalFloor};
use crate::{Error, Real, Result, State};

/// An online estimator: one Bayesian update per observed transition of a
/// plant, a predictive density before each, and a read-out of the belief.
///
/// Every method that can refuse its input returns `Err` and leaves the
/// estimator unchanged.
pub trait OnlineEstimator<T: Real> {
    /// The plant's state (the cart-pole: [`State<T>`], `[x, v, θ, ω]`).
    type State;
    /// The plant's input (the cart-pole: the force on the cart, `T`).
    type Input: Copy;

    /// The variant's or baseline's name (`"adaptive"`, `"nominal-ls"`, …).
    fn name(&self) -> &str;
    /// Writes the model's metadata, a JSON object (`docs/weights.md`).
    fn write_metadata(&self, out: &mut dyn fmt::Write) -> fmt::Result;
    /// The number of regression parameters `N` (the length of θ).
    fn dim(&self) -> usize;
    /// The time step (s) the model describes.
    fn dt(&self) -> T;
    /// The bound `K` on run-length hypotheses (1: no change detection).
    fn max_hypotheses(&self) -> usize;
    /// Transitions absorbed since the prior.
    fn count(&self) -> u64;

    /// Writes the full Φ (4 × N, column-major) at `state`, `input` into
    /// `phi` and returns the offset b.
    fn features_into(&self, state: &Self::State, input: Self::Input, phi: &mut [T]) -> Result<Vector4<T>>;
    /// The predictive distribution of the increment `s' − s` at `state`,
    /// `input` (the mixture over run lengths when K > 1).
    fn predict(&self, state: &Self::State, input: Self::Input) -> Result<Prediction<T>>;
    /// Absorbs the observed transition `state —input→ next_state`. Returns
    /// the prediction made before it and the change-detection read-out.
    fn update(&mut self, state: &Self::State, input: Self::Input, next_state: &Self::State) -> Result<Step<T>>;
    /// The 90% interval `(5%, 95%)` of each component of the last update's
    /// increment under the prediction made before it: the quantiles of the
    /// mixture over run lengths itself, not `mean ± 1.645·sqrt(cov)` of its
    /// moments ([`RunLengthPosterior::prediction_interval90`](crate::changepoint::RunLengthPosterior::prediction_interval90)).
    /// `None` before the first update since the estimator was built, reset
    /// or restored.
    fn prediction_interval90(&self) -> Option<[(T, T); 4]>;

    /// The physical parameters with uncertainty, for an estimator with a
    /// physical block (`None` otherwise, whose θ has no physical meaning).
    fn physical(&self) -> Option<Result<PhysicalEstimate<T>>>;
    /// The physical parameters with uncertainty, or an error that says why
    /// there are none: the plainer form of [`Self::physical`].
    ///
    /// ```
    /// use physalpaca::{OnlineEstimator, PretrainedEstimator};
    /// let adaptive = PretrainedEstimator::<f64>::pretrained("adaptive")?;
    /// println!("{}", adaptive.physical_estimate()?); // m_p = 0.300 kg [0.110, 0.490], l = 1.000 m [0.491, 1.509]
    /// let alpaca = PretrainedEstimator::<f64>::pretrained("alpaca")?;
    /// assert!(alpaca.physical_estimate().unwrap_err().to_string().contains("physical block"));
    /// # Ok::<(), physalpaca::Error>(())
    /// ```
    fn physical_estimate(&self) -> Result<PhysicalEstimate<T>> {
        self.physical().unwrap_or(Err(crate::Error::InvalidArgument {
            argument: "estimator",
            expected: "a variant with a physical block (adaptive, adaptive-orth, adaptive-friction, nominal-ls)",
        }))
    }
    /// Prior mean of θ (length N).
    fn prior_mean(&self) -> &[T];
    /// Prior covariance of θ (N × N, column-major).
    fn prior_cov(&self) -> &[T];
    /// Writes the belief over θ (the posterior for K = 1, the moment-matched
    /// mixture over run lengths otherwise) into `mean` (N) and `cov` (N × N,
    /// column-major).
    fn posterior_into(&self, mean: &mut [T], cov: &mut [T]) -> Result<()>;
    /// The observation noise covariance Σ_ε.
    fn noise_cov(&self) -> &Matrix4<T>;

    /// The change-detection settings.
    fn change_config(&self) -> ChangeConfig<T>;
    /// `P(run length ≤ window)` now (0 for K = 1).
    fn change_prob(&self) -> T;
    /// The forgetting factor λ ∈ (0, 1] (1 = none).
    fn forgetting(&self) -> T;
    /// Sets the forgetting factor λ ∈ (0, 1] (`P ← P/λ` before each update),
    /// the classic alternative to change detection.
    fn set_forgetting(&mut self, forgetting: T) -> Result<()>;
    /// The observation-noise model (known, or an unknown scale).
    fn noise_model(&self) -> NoiseModel<T>;
    /// Sets the observation-noise model of every hypothesis; the scale
    /// statistics restart from its prior, the belief over θ is kept.
    fn set_noise_model(&mut self, noise_model: NoiseModel<T>) -> Result<()>;
    /// Sets the process noise `Q = q·diag(P₀)`: per step, every parameter's
    /// variance grows by the fraction `q ≥ 0` of its prior variance (a
    /// random walk on θ in θ's own units; 0 = none).
    fn set_process_noise(&mut self, q: T) -> Result<()>;
    /// Returns to the prior.
    fn reset(&mut self);

    /// Replaces the belief by `θ ~ N(mean, cov)` (N and N × N
    /// column-major; `cov` symmetric positive definite), e.g. the posterior
    /// of a previous run: one hypothesis, the noise-scale statistics at
    /// their prior, the count and settings kept. On error nothing changes.
    fn set_posterior(&mut self, mean: &[T], cov: &[T]) -> Result<()>;

    /// The kernels the step runs on (`crate::simd`): the fastest the CPU
    /// supports unless [`set_kernel_path`](Self::set_kernel_path) chose
    /// another. An estimator without dispatched kernels (`nominal-ls`)
    /// reports [`KernelPath::Portable`].
    fn kernel_path(&self) -> KernelPath {
        KernelPath::Portable
    }
    /// Runs the step on `path` from now on. A path this CPU does not
    /// support is refused, and then nothing changes. The paths differ by
    /// rounding only; an estimator without dispatched kernels accepts any
    /// supported path and stays portable.
    fn set_kernel_path(&mut self, path: KernelPath) -> Result<()> {
        path.checked("path").map(|_| ())
    }

    /// The state-dependent noise the step uses (`docs/design.md#noise-shape`):
    /// the model's fitted shape unless [`set_noise_shape`](Self::set_noise_shape)
    /// chose otherwise; `None` when the noise is Σ_ε at every state.
    fn noise_shape(&self) -> Option<NoiseShape> {
        None
    }
    /// Uses `shape` from the next step on (`None`: Σ_ε at every state). A
    /// shape that fails [`NoiseShape::check`] is refused, and then nothing
    /// changes; an estimator without a trained model (`nominal-ls`) takes
    /// only `None`.
    fn set_noise_shape(&mut self, shape: Option<NoiseShape>) -> Result<()> {
        match shape {
            None => Ok(()),
            Some(_) => Err(Error::InvalidArgument {
                argument: "noise_shape",
                expected: "None: this estimator has no trained model to fit a noise shape to",
            }),
        }
    }

    /// The systematic error the physical read-out adds to the belief's
    /// spread (`docs/design.md#physical-read-out`): the model's fitted
    /// floor unless [`set_physical_floor`](Self::set_physical_floor) chose
    /// otherwise; `None` when the read-out is the belief's alone.
    fn physical_floor(&self) -> Option<PhysicalFloor> {
        None
    }
    /// Uses `floor` in [`physical`](Self::physical) from now on (`None`:
    /// the belief's spread alone). A floor that fails
    /// [`PhysicalFloor::check`] is refused, and then nothing changes; an
    /// estimator without a trained physical block takes only `None`.
    fn set_physical_floor(&mut self, floor: Option<PhysicalFloor>) -> Result<()> {
        match floor {
            None => Ok(()),
            Some(_) => Err(Error::InvalidArgument {
                argument: "physical_floor",
                expected: "None: this estimator has no trained physical block to fit a floor to",
            }),
        }
    }

    /// The exact number of bytes [`save_state`](Self::save_state) writes now.
    #[cfg(feature = "serde")]
    fn state_len(&self) -> usize {
        0
    }
    /// Writes the whole belief, with a header that ties it to this model
    /// and a checksum, into `buf` (no allocation; `crate::state`); returns
    /// the bytes written. A buffer shorter than
    /// [`state_len`](Self::state_len) is refused.
    #[cfg(feature = "serde")]
    fn save_state(&self, buf: &mut [u8]) -> Result<usize> {
        let _ = buf;
        Err(crate::Error::State(crate::StateError::Unsupported))
    }
    /// Restores a belief that [`save_state`](Self::save_state) wrote, from
    /// exactly its bytes. A state of another model, format version, scalar
    /// type, dimension or K, a corrupt one, or leftover bytes are refused,
    /// and then nothing changes.
    #[cfg(feature = "serde")]
    fn restore_state(&mut self, bytes: &[u8]) -> Result<()> {
        let _ = bytes;
        Err(crate::Error::State(crate::StateError::Unsupported))
    }
}

/// Any estimator of the cart-pole, as a trait object.
pub type DynCartPoleEstimator<T> = dyn OnlineEstimator<T, State = State<T>, Input = T>;
