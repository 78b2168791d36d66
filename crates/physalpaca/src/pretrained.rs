//! Every estimator Python's `Estimator.pretrained(name)` offers, by name,
//! in one type: the shipped trained models and `"nominal-ls"`, the Bayesian
//! nominal block ([`NominalEstimator::standard`]).
//!
//! ```
//! use physalpaca::{OnlineEstimator, Pretrained, State};
//! for name in Pretrained::<f64>::names() {
//!     let mut est = Pretrained::<f64>::by_name(name)?;
//!     est.update(&State::new(0.0, 0.0, 0.5, 0.0), 1.0, &State::new(0.0, 0.06, 0.49, -0.3))?;
//!     assert_eq!(est.count(), 1);
//!     assert!(name.starts_with(est.name())); // the variant: "adaptive-friction" is an `adaptive` model
//! }
//! assert_eq!(Pretrained::<f64>::names().last(), Some("nominal-ls"));
//! let err = Pretrained::<f64>::by_name("nominal").unwrap_err().to_string();
//! assert!(err.contains("\"adaptive\"") && err.contains("nominal-ls"), "{err}");
//! # Ok::<(), physalpaca::Error>(())
//! ```
//!
//! The force-space estimators (`crate::force_space`), whose observation is
//! two rows of inverse dynamics rather than the state increment, come by
//! name from [`PretrainedForce`]: `"force-physics"` and the shipped learned
//! bases (`"force-learned"`).

use core::fmt;

use nalgebra::{Matrix4, Vector4};

use nalgebra::Vector2;

use crate::changepoint::{ChangeConfig, Step};
use crate::estimator::PretrainedEstimator;
use crate::force_basis::LearnedForceEstimator;
use crate::force_space::{FORCE_ROWS, ForceEstimator, ForceSpaceEstimator, PHYSICS_NAME, Smoothing};
use crate::nominal::NominalModel;
use crate::nominal_estimator::{NAME as NOMINAL_NAME, NominalEstimator};
use crate::online::OnlineEstimator;
use crate::physical::FrictionParams;
use crate::physical::PhysicalEstimate;
use crate::posterior::{NoiseModel, Prediction};
use crate::simd::KernelPath;
use crate::weights::BUILTIN;
use crate::{NetScalar, Real, Result, State};

/// A shipped trained model or the nominal block, with at most `K`
/// run-length hypotheses (1, the default: no change detection).
///
/// Both variants are held inline, not boxed: the type must work without an
/// allocator, so it is as large as the trained estimator.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum Pretrained<T: NetScalar, const K: usize = 1> {
    /// A shipped trained model ([`BUILTIN`]).
    Trained(PretrainedEstimator<T, K>),
    /// The Bayesian nominal block, `"nominal-ls"`.
    Nominal(NominalEstimator<T, K>),
}

impl<T: NetScalar, const K: usize> Pretrained<T, K> {
    /// Every name [`Self::by_name`] takes: [`BUILTIN`], then `"nominal-ls"`.
    pub fn names() -> impl Iterator<Item = &'static str> {
        BUILTIN.iter().copied().chain(core::iter::once(NOMINAL_NAME))
    }

    /// The estimator `name` with the default change-detection settings.
    pub fn by_name(name: &str) -> Result<Self> {
        Self::by_name_with(name, ChangeConfig::default())
    }

    /// The estimator `name` with the given change-detection settings; an
    /// unknown name is refused with an error that lists the valid ones.
    pub fn by_name_with(name: &str, config: ChangeConfig<T>) -> Result<Self> {
        if name == NOMINAL_NAME {
            let (mean, cov) = NominalEstimator::<T, K>::standard_prior()?;
            let noise = NominalEstimator::<T, K>::default_noise_cov();
            return Ok(Self::Nominal(NominalEstimator::new(NominalModel::standard(), mean, cov, noise, config)?));
        }
        PretrainedEstimator::<T, K>::pretrained_with(name, config).map(Self::Trained)
    }
}

/// Forwards a trait method to whichever estimator is held.
macro_rules! forward {
    ($self:expr, $e:ident => $body:expr) => {
        match $self {
            Pretrained::Trained($e) => $body,
            Pretrained::Nominal($e) => $body,
        }
    };
}

impl<T: NetScalar, const K: usize> OnlineEstimator<T> for Pretrained<T, K> {
    type State = State<T>;
    type Input = T;

    fn name(&self) -> &str {
        forward!(self, e => e.name())
    }
    fn write_metadata(&self, out: &mut dyn fmt::Write) -> fmt::Result {
        forward!(self, e => e.write_metadata(out))
    }
    fn dim(&self) -> usize {
        forward!(self, e => e.dim())
    }
    fn dt(&self) -> T {
        forward!(self, e => e.dt())
    }
    fn max_hypotheses(&self) -> usize {
        K
    }
    fn count(&self) -> u64 {
        forward!(self, e => e.count())
    }
    fn features_into(&self, state: &State<T>, input: T, phi: &mut [T]) -> Result<Vector4<T>> {
        forward!(self, e => e.features_into(state, input, phi))
    }
    fn predict(&self, state: &State<T>, input: T) -> Result<Prediction<T>> {
        forward!(self, e => e.predict(state, input))
    }
    fn update(&mut self, state: &State<T>, input: T, next_state: &State<T>) -> Result<Step<T>> {
        forward!(self, e => e.update(state, input, next_state))
    }
    fn prediction_interval90(&self) -> Option<[(T, T); 4]> {
        forward!(self, e => e.prediction_interval90())
    }
    fn physical(&self) -> Option<Result<PhysicalEstimate<T>>> {
        forward!(self, e => e.physical())
    }
    fn prior_mean(&self) -> &[T] {
        forward!(self, e => e.prior_mean())
    }
    fn prior_cov(&self) -> &[T] {
        forward!(self, e => e.prior_cov())
    }
    fn posterior_into(&self, mean: &mut [T], cov: &mut [T]) -> Result<()> {
        forward!(self, e => e.posterior_into(mean, cov))
    }
    fn noise_cov(&self) -> &Matrix4<T> {
        forward!(self, e => e.noise_cov())
    }
    fn change_config(&self) -> ChangeConfig<T> {
        forward!(self, e => e.change_config())
    }
    fn change_prob(&self) -> T {
        forward!(self, e => e.change_prob())
    }
    fn forgetting(&self) -> T {
        forward!(self, e => e.forgetting())
    }
    fn set_forgetting(&mut self, forgetting: T) -> Result<()> {
        forward!(self, e => e.set_forgetting(forgetting))
    }
    fn noise_model(&self) -> NoiseModel<T> {
        forward!(self, e => e.noise_model())
    }
    fn set_noise_model(&mut self, noise_model: NoiseModel<T>) -> Result<()> {
        forward!(self, e => e.set_noise_model(noise_model))
    }
    fn set_process_noise(&mut self, q: T) -> Result<()> {
        forward!(self, e => e.set_process_noise(q))
    }
    fn reset(&mut self) {
        forward!(self, e => e.reset());
    }
    fn set_posterior(&mut self, mean: &[T], cov: &[T]) -> Result<()> {
        forward!(self, e => e.set_posterior(mean, cov))
    }
    fn kernel_path(&self) -> crate::simd::KernelPath {
        forward!(self, e => e.kernel_path())
    }
    fn set_kernel_path(&mut self, path: crate::simd::KernelPath) -> Result<()> {
        forward!(self, e => e.set_kernel_path(path))
    }
    fn noise_shape(&self) -> Option<crate::weights::NoiseShape> {
        forward!(self, e => e.noise_shape())
    }
    fn set_noise_shape(&mut self, shape: Option<crate::weights::NoiseShape>) -> Result<()> {
        forward!(self, e => e.set_noise_shape(shape))
    }
    fn physical_floor(&self) -> Option<crate::weights::PhysicalFloor> {
        forward!(self, e => e.physical_floor())
    }
    fn set_physical_floor(&mut self, floor: Option<crate::weights::PhysicalFloor>) -> Result<()> {
        forward!(self, e => e.set_physical_floor(floor))
    }
    #[cfg(feature = "serde")]
    fn state_len(&self) -> usize {
        forward!(self, e => e.state_len())
    }
    #[cfg(feature = "serde")]
    fn save_state(&self, buf: &mut [u8]) -> Result<usize> {
        forward!(self, e => e.save_state(buf))
    }
    #[cfg(feature = "serde")]
    fn restore_state(&mut self, bytes: &[u8]) -> Result<()> {
        forward!(self, e => e.restore_state(bytes))
    }
}

/// The names [`PretrainedForce::by_name`] takes, as its error lists them.
pub const FORCE_EXPECTED: &str = "\"force-physics\" or \"force-learned\"";

/// A force-space estimator by name, with at most `K` run-length hypotheses:
/// `"force-physics"` ([`ForceSpaceEstimator::standard`]) or a shipped
/// learned basis ([`LearnedForceEstimator::standard`] with
/// `ForceBasis::builtin`: the learned ones need the feature `alloc` to
/// read their basis).
///
/// ```
/// use physalpaca::{ForceEstimator, State};
/// use physalpaca::pretrained::PretrainedForce;
/// for name in PretrainedForce::<f64, 16>::names() {
///     let mut est = PretrainedForce::<f64, 16>::by_name(name)?;
///     est.update(&State::new(0.0, 0.0, 0.5, 0.0), 1.0, &State::new(0.0, 0.06, 0.49, -0.3))?;
///     assert_eq!((est.name(), est.count(), est.max_hypotheses()), (name, 1, 16));
/// }
/// let err = PretrainedForce::<f64>::by_name("adaptive").unwrap_err().to_string();
/// assert!(err.contains("force-physics") && err.contains("force-learned"), "{err}");
/// # Ok::<(), physalpaca::Error>(())
/// ```
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum PretrainedForce<T: Real, const K: usize = 1> {
    /// The physics block alone, `"force-physics"`.
    Physics(ForceSpaceEstimator<T, K>),
    /// The physics block with a learned residual-force basis.
    Learned(LearnedForceEstimator<T, K>),
}

impl<T: Real, const K: usize> PretrainedForce<T, K> {
    /// Every name [`Self::by_name`] takes: `"force-physics"`, then the
    /// shipped bases ([`crate::force_basis::BUILTIN_BASES`]).
    pub fn names() -> impl Iterator<Item = &'static str> {
        core::iter::once(PHYSICS_NAME).chain(crate::force_basis::BUILTIN_BASES.iter().map(|(n, _)| *n))
    }

    /// The estimator `name` with its default change-detection settings
    /// ([`ForceSpaceEstimator::default_change_config`] for `"force-physics"`,
    /// [`ChangeConfig::default`] with a learned basis).
    pub fn by_name(name: &str) -> Result<Self> {
        let config = if name == PHYSICS_NAME {
            ForceSpaceEstimator::<T, K>::default_change_config()
        } else {
            ChangeConfig::default()
        };
        Self::by_name_with(name, config)
    }

    /// The estimator `name` with the given change-detection settings; an
    /// unknown name is refused with an error that lists the valid ones.
    pub fn by_name_with(name: &str, config: ChangeConfig<T>) -> Result<Self> {
        let unknown = crate::Error::InvalidArgument { argument: "name", expected: FORCE_EXPECTED };
        if name == PHYSICS_NAME {
            return ForceSpaceEstimator::standard_with(config).map(Self::Physics);
        }
        if !crate::force_basis::BUILTIN_BASES.iter().any(|(n, _)| *n == name) {
            return Err(unknown);
        }
        #[cfg(feature = "alloc")]
        {
            let basis = crate::force_basis::ForceBasis::builtin(name).map_err(|_| crate::Error::InvalidArgument {
                argument: "name",
                expected: "a shipped basis that reads back (this build's copy is corrupt)",
            })?;
            LearnedForceEstimator::standard_with(basis, config).map(Self::Learned)
        }
        #[cfg(not(feature = "alloc"))]
        Err(crate::Error::InvalidArgument {
            argument: "name",
            expected: "\"force-physics\": reading a learned basis needs the feature `alloc`",
        })
    }
}

/// Forwards a force-space method to whichever estimator is held.
macro_rules! forward_force {
    ($self:expr, $e:ident => $body:expr) => {
        match $self {
            PretrainedForce::Physics($e) => $body,
            PretrainedForce::Learned($e) => $body,
        }
    };
}

impl<T: Real, const K: usize> ForceEstimator<T> for PretrainedForce<T, K> {
    fn name(&self) -> &str {
        forward_force!(self, e => e.name())
    }
    fn dim(&self) -> usize {
        forward_force!(self, e => e.dim())
    }
    fn max_hypotheses(&self) -> usize {
        K
    }
    fn count(&self) -> u64 {
        forward_force!(self, e => e.count())
    }
    fn update(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<Step<T, FORCE_ROWS>> {
        forward_force!(self, e => e.update(state, force, next_state))
    }
    fn observed(&self) -> Vector2<T> {
        forward_force!(self, e => e.observed())
    }
    fn prediction_interval90(&self) -> Option<[(T, T); FORCE_ROWS]> {
        forward_force!(self, e => e.prediction_interval90())
    }
    fn physical(&self) -> Result<PhysicalEstimate<T>> {
        forward_force!(self, e => e.physical())
    }
    fn friction(&self) -> Result<FrictionParams<T>> {
        forward_force!(self, e => e.friction())
    }
    fn predict(&self, state: &State<T>, force: T) -> Result<(State<T>, Matrix4<T>)> {
        forward_force!(self, e => e.predict(state, force))
    }
    fn posterior_into(&self, mean: &mut [T], cov: &mut [T]) -> Result<()> {
        forward_force!(self, e => e.posterior_into(mean, cov))
    }
    fn change_prob(&self) -> T {
        forward_force!(self, e => e.change_prob())
    }
    fn smoothing(&self) -> Smoothing {
        forward_force!(self, e => e.smoothing())
    }
    fn pole_row(&self) -> crate::force_space::PoleRow {
        forward_force!(self, e => e.pole_row())
    }
    fn set_pole_row(&mut self, pole_row: crate::force_space::PoleRow) {
        forward_force!(self, e => e.set_pole_row(pole_row));
    }
    fn set_smoothing(&mut self, smoothing: Smoothing) {
        forward_force!(self, e => e.set_smoothing(smoothing));
    }
    fn noise_model(&self) -> NoiseModel<T> {
        forward_force!(self, e => e.noise_model())
    }
    fn set_noise_model(&mut self, noise_model: NoiseModel<T>) -> Result<()> {
        forward_force!(self, e => e.set_noise_model(noise_model))
    }
    fn set_forgetting(&mut self, forgetting: T) -> Result<()> {
        forward_force!(self, e => e.set_forgetting(forgetting))
    }
    fn set_process_noise(&mut self, q: T) -> Result<()> {
        forward_force!(self, e => e.set_process_noise(q))
    }
    fn process_noise_scaled(&self) -> bool {
        forward_force!(self, e => e.process_noise_scaled())
    }
    fn set_process_noise_scaled(&mut self, scaled: bool) {
        forward_force!(self, e => e.set_process_noise_scaled(scaled));
    }
    fn kernel_path(&self) -> KernelPath {
        forward_force!(self, e => e.kernel_path())
    }
    fn set_kernel_path(&mut self, path: KernelPath) -> Result<()> {
        forward_force!(self, e => e.set_kernel_path(path))
    }
    fn reset(&mut self) {
        forward_force!(self, e => e.reset());
    }
}
