//! The estimator: network features, nominal model and posterior composed
//! for one variant (`docs/design.md#variants`), one Bayesian update per observed transition.
//!
//! ```text
//! alpaca         Φ = Φ_net              b = 0                       θ = θ_net
//! residual       Φ = Φ_net              b = Φ_nom θ_guess + φ_nom   θ = θ_net
//! adaptive(-orth) Φ = [Φ_nom, Φ_net]    b = φ_nom                   θ = [θ_nom; θ_net]
//! ```
//!
//! For the adaptive variants the first two entries of θ are `[m_p, m_p·l]`,
//! read out as the pole's mass and length with uncertainty
//! ([`Estimator::physical`]).
//!
//! ```
//! use physalpaca::{OnlineEstimator, State, estimator::Estimator};
//! # if physalpaca::weights::BUILTIN.contains(&"adaptive") {
//! let mut est = Estimator::<f64, _, _>::pretrained("adaptive")?;
//! let step = est.update(&State::new(0.0, 0.0, 0.5, 0.0), 1.0, &State::new(0.0, 0.06, 0.49, -0.3))?;
//! assert!(step.log_likelihood.is_finite());
//! let pole = est.physical().expect("adaptive has a physical block")?;
//! assert!(pole.pole_mass_std > 0.0);
//! # }
//! # Ok::<(), physalpaca::Error>(())
//! ```

use nalgebra::{Matrix4, SMatrix, SVector, Vector2, Vector4};

pub use crate::changepoint::Step;
use crate::changepoint::{ChangeConfig, RunLengthPosterior};
use crate::mlp::{Mlp, NetFeatures, NetScalar, NetStore, network_input};
use crate::nominal::NominalModel;
use crate::online::OnlineEstimator;
use crate::physical::PhysicalEstimate;
use crate::posterior::{NoiseModel, Posterior, Prediction};
use crate::scalar::{check_all_finite, check_finite};
use crate::simd::KernelPath;
use crate::weights::{
    BUILTIN, HIDDEN, INPUT, Layer, Model, N_PHI, NoiseShape, PhysicalFloor, RunNoise, SHAPE_KNOTS, TrainedNoise,
    Variant,
};
use crate::{Error, Real, Result, State};

/// N of the stacked variants: `[m_p, m_p·l]` and the N_PHI network weights.
pub const N_STACKED: usize = N_PHI + 2;

/// The belief, sized by the variant at compile time, with at most `K`
/// run-length hypotheses (K = 1: the plain posterior).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(bound = ""))]
enum Belief<T: Real, const K: usize> {
    Net(RunLengthPosterior<T, N_PHI, K>),
    Stacked(RunLengthPosterior<T, N_STACKED, K>),
}

/// The saved state of an [`Estimator`] (module `state`, feature `serde`):
/// its whole belief and the header that ties it to the model.
/// `Serialize` and `Deserialize`, for any serde format;
/// [`Estimator::set_state`] takes it back.
///
/// ```
/// use physalpaca::{ChangeDetectingEstimator, OnlineEstimator, State};
/// // K = 4: a doctest runs on a thread with a small stack.
/// let mut est = ChangeDetectingEstimator::<f64, 4>::pretrained("adaptive")?;
/// est.update(&State::new(0.0, 0.0, 0.5, 0.0), 1.0, &State::new(0.0, 0.06, 0.49, -0.3))?;
/// let json = serde_json::to_string(&est.state()).expect("a state serializes");
/// let mut restored = ChangeDetectingEstimator::<f64, 4>::pretrained("adaptive")?;
/// restored.set_state(serde_json::from_str(&json).expect("and deserializes"))?;
/// assert_eq!(restored.count(), 1);
/// // A state of another model is refused, and the estimator is unchanged.
/// let mut other = ChangeDetectingEstimator::<f64, 4>::pretrained("adaptive-orth")?;
/// let err = other.set_state(est.state()).unwrap_err();
/// assert!(err.to_string().contains("another model"), "{err}");
/// assert_eq!(other.count(), 0);
/// # Ok::<(), physalpaca::Error>(())
/// ```
#[cfg(feature = "serde")]
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(bound = "")]
pub struct EstimatorState<T: Real, const K: usize> {
    header: crate::state::Header,
    belief: Belief<T, K>,
}

#[cfg(feature = "serde")]
impl<T: Real, const K: usize> EstimatorState<T, K> {
    /// What the state belongs to.
    pub fn header(&self) -> &crate::state::Header {
        &self.header
    }
}

/// Calls the same method on whichever belief the variant has.
macro_rules! on_belief {
    ($belief:expr, $p:ident => $body:expr) => {
        match $belief {
            Belief::Net($p) => $body,
            Belief::Stacked($p) => $body,
        }
    };
}

/// An online estimator for one trained [`Model`]; `S`, `M` are the model's
/// tensor and metadata storage (`&'static [f32]`, `&'static str` for the
/// shipped models); `K` bounds the run-length hypotheses of change
/// detection (1, the default, is the plain posterior).
#[derive(Debug, Clone)]
pub struct Estimator<T: NetScalar, S, M, const K: usize = 1> {
    model: Model<S, M>,
    nominal: NominalModel<T>,
    theta_guess: Vector2<T>,
    input_mean: [T; INPUT],
    input_inv_std: [T; INPUT],
    /// The network as the arithmetic reads it ([`NetScalar::Store`]).
    net: T::Store,
    belief: Belief<T, K>,
    /// The kernels the step runs on ([`KernelPath::auto`] unless set).
    path: KernelPath,
    /// The state-dependent noise (the model's unless set; `None`: Σ_ε).
    noise_shape: Option<NoiseShape>,
    /// The systematic error of the physical read-out (the model's unless
    /// set; `None`: the belief's spread alone).
    physical_floor: Option<PhysicalFloor>,
    /// The model's fingerprint without its metadata, computed once
    /// (feature `serde`; [`Model::fingerprint`] adds the metadata).
    #[cfg(feature = "serde")]
    tensor_fingerprint: u64,
}

/// Refuses a physical floor out of range, or on a variant without a
/// physical block.
fn check_floor(variant: Variant, floor: &PhysicalFloor) -> Result<()> {
    floor.check().map_err(|expected| Error::InvalidArgument { argument: "physical_floor", expected })?;
    if !variant.is_adaptive() {
        return Err(Error::InvalidArgument {
            argument: "physical_floor",
            expected: "None: this variant has no physical block",
        });
    }
    Ok(())
}

fn check_len(s: &[f32], expected: usize, argument: &'static str, shape: &'static str) -> Result<()> {
    if s.len() != expected {
        return Err(Error::InvalidArgument { argument, expected: shape });
    }
    if !s.iter().all(|x| x.is_finite()) {
        return Err(Error::NonFinite { argument });
    }
    Ok(())
}

/// The noise covariance `D Σ_ε D` at pole speed `omega`, `D = diag(√g_i)`,
/// `ln g_i` interpolated linearly in `|ω|` between the knots and flat
/// beyond the last (`docs/design.md#noise-shape`).
pub fn shaped_noise<T: Real>(shape: &NoiseShape, noise: &Matrix4<T>, omega: T) -> Matrix4<T> {
    let w = omega.widen().abs();
    let k = &shape.knots;
    // The segment [k[j], k[j+1]] holding w, and the weight of its right end.
    let (j, t) = match k.iter().rposition(|&x| x <= w) {
        Some(j) if j + 1 < SHAPE_KNOTS => (j, (w - k[j]) / (k[j + 1] - k[j])),
        _ => (SHAPE_KNOTS - 2, 1.0),
    };
    let d: [T; 4] = core::array::from_fn(|i| {
        let lg = shape.log_gain[i][j] * (1.0 - t) + shape.log_gain[i][j + 1] * t;
        T::lit(0.5 * lg).exp()
    });
    Matrix4::from_fn(|r, c| noise[(r, c)] * d[r] * d[c])
}

fn to_t<T: Real>(x: f32) -> T {
    T::lit(f64::from(x))
}

/// The run-length belief at the prior `N(mean, cov)` (row-major N × N, f32).
fn run_length_belief<T: Real, const N: usize, const K: usize>(
    mean: &[f32],
    cov: &[f32],
    noise: Matrix4<T>,
    config: ChangeConfig<T>,
) -> Result<RunLengthPosterior<T, N, K>> {
    let prior =
        Posterior::new(SVector::from_fn(|i, _| to_t(mean[i])), SMatrix::from_fn(|i, j| to_t(cov[i * N + j])), noise)?;
    RunLengthPosterior::new(prior, config)
}

impl<T: NetScalar, const K: usize> Estimator<T, &'static [f32], &'static str, K> {
    /// The shipped model `name` (one of [`BUILTIN`]), embedded in the crate,
    /// with the default change-detection settings. An unknown name is
    /// refused with an error that lists the valid ones; `"nominal-ls"` is
    /// not a trained model (use [`crate::Pretrained::by_name`], which takes
    /// every name Python's `Estimator.pretrained` takes).
    pub fn pretrained(name: &str) -> Result<Self> {
        Self::pretrained_with(name, ChangeConfig::default())
    }

    /// As [`Self::pretrained`] with the given change-detection settings.
    ///
    /// ```
    /// use physalpaca::{ChangeDetectingEstimator, changepoint::ChangeConfig};
    /// let config = ChangeConfig { hazard: 0.005, ..ChangeConfig::default() };
    /// let est = ChangeDetectingEstimator::<f64>::pretrained_with("adaptive", config)?;
    /// # use physalpaca::OnlineEstimator;
    /// assert_eq!((est.max_hypotheses(), est.change_config().hazard), (16, 0.005));
    /// let err = ChangeDetectingEstimator::<f64>::pretrained_with("adaptiv", config).unwrap_err();
    /// assert!(err.to_string().contains("\"adaptive\"") && err.to_string().contains("nominal-ls"));
    /// # Ok::<(), physalpaca::Error>(())
    /// ```
    pub fn pretrained_with(name: &str, config: ChangeConfig<T>) -> Result<Self> {
        let model = crate::weights::builtin(name)
            .ok_or(Error::InvalidArgument { argument: "name", expected: crate::weights::BUILTIN_EXPECTED })?;
        Self::with_change_detection(model, config)
    }
}

/// A shipped model's estimator, without change detection (`K = 1`) unless
/// `K` is given: `PretrainedEstimator::<f64>::pretrained("adaptive")`.
pub type PretrainedEstimator<T, const K: usize = 1> = Estimator<T, &'static [f32], &'static str, K>;

/// A shipped model's estimator with change detection over `K` run-length
/// hypotheses (16 unless given), the default of the examples.
pub type ChangeDetectingEstimator<T, const K: usize = 16> = Estimator<T, &'static [f32], &'static str, K>;

/// The estimator of a model loaded at run time (`weights::from_file`,
/// `weights::from_bytes`; feature `alloc`).
#[cfg(feature = "alloc")]
pub type LoadedEstimator<T, const K: usize = 1> = Estimator<T, alloc::vec::Vec<f32>, alloc::string::String, K>;

impl<T: NetScalar, S: AsRef<[f32]>, M, const K: usize> Estimator<T, S, M, K> {
    /// An estimator at the model's prior, with the default change-detection
    /// settings ([`ChangeConfig::default`]; irrelevant for K = 1). Checks
    /// every length, value and the definiteness of the prior and noise
    /// covariances.
    pub fn new(model: Model<S, M>) -> Result<Self> {
        Self::with_change_detection(model, ChangeConfig::default())
    }

    /// As [`Self::new`] with the given change-detection settings.
    pub fn with_change_detection(model: Model<S, M>, config: ChangeConfig<T>) -> Result<Self> {
        let p = model.variant.dim();
        let l = &model.layers;
        check_len(l[0].weight.as_ref(), HIDDEN * INPUT, "layers.0.weight", "64 x 5 values")?;
        check_len(l[0].bias.as_ref(), HIDDEN, "layers.0.bias", "64 values")?;
        check_len(l[1].weight.as_ref(), HIDDEN * HIDDEN, "layers.1.weight", "64 x 64 values")?;
        check_len(l[1].bias.as_ref(), HIDDEN, "layers.1.bias", "64 values")?;
        check_len(l[2].weight.as_ref(), 4 * N_PHI * HIDDEN, "layers.2.weight", "128 x 64 values")?;
        check_len(l[2].bias.as_ref(), 4 * N_PHI, "layers.2.bias", "128 values")?;
        check_len(model.prior_mean.as_ref(), p, "prior_mean", "N values (variant dimension)")?;
        check_len(model.prior_cov.as_ref(), p * p, "prior_cov", "N x N values (variant dimension)")?;
        check_len(&model.input_mean, INPUT, "input_mean", "5 values")?;
        check_len(&model.noise_cov, 16, "noise_cov", "4 x 4 values")?;
        check_len(&model.theta_guess, 2, "theta_guess", "2 values")?;
        if !model.input_std.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(Error::InvalidArgument { argument: "input_std", expected: "finite and > 0" });
        }
        if let Some(shape) = &model.noise_shape {
            shape.check().map_err(|expected| Error::InvalidArgument { argument: "noise_shape", expected })?;
        }
        if let Some(floor) = &model.physical_floor {
            check_floor(model.variant, floor)?;
        }
        let nominal = NominalModel::new(T::lit(model.m_c), T::lit(model.g), T::lit(model.l_est), T::lit(model.dt))?;
        let noise = Matrix4::from_row_slice(&model.noise_cov.map(to_t::<T>));
        let mean = model.prior_mean.as_ref();
        let cov = model.prior_cov.as_ref();
        let mut belief = if model.variant.is_adaptive() {
            Belief::Stacked(run_length_belief(mean, cov, noise, config)?)
        } else {
            Belief::Net(run_length_belief(mean, cov, noise, config)?)
        };
        // The noise model the file was meta-trained with is the default, its
        // scale plugged in where the file says so (`run_noise_model`).
        if let TrainedNoise::Scaled { shape, rate, discount } = model.noise {
            let (shape, rate, discount) = (T::lit(shape), T::lit(rate), T::lit(discount));
            let recorded = match model.run_noise {
                RunNoise::AsTrained => NoiseModel::Scaled { shape, rate, discount },
                RunNoise::PlugIn => NoiseModel::PlugIn { shape, rate, discount },
            };
            on_belief!(&mut belief, p => p.set_noise_model(recorded))?;
        }
        let net = T::Store::new(&Self::borrow_mlp(&model));
        Ok(Self {
            #[cfg(feature = "serde")]
            tensor_fingerprint: model.tensor_fingerprint(),
            net,
            nominal,
            theta_guess: Vector2::new(to_t(model.theta_guess[0]), to_t(model.theta_guess[1])),
            input_mean: model.input_mean.map(to_t),
            input_inv_std: model.input_std.map(|s| T::one() / to_t::<T>(s)),
            belief,
            path: KernelPath::auto(),
            noise_shape: model.noise_shape,
            physical_floor: model.physical_floor,
            model,
        })
    }

    fn borrow_mlp(model: &Model<S, M>) -> Mlp<'_> {
        fn borrow<S: AsRef<[f32]>>(x: &Layer<S>) -> Layer<&[f32]> {
            Layer { weight: x.weight.as_ref(), bias: x.bias.as_ref() }
        }
        let l = &model.layers;
        Mlp { layers: [borrow(&l[0]), borrow(&l[1]), borrow(&l[2])], activation: model.activation }
    }

    /// The trained model.
    pub fn model(&self) -> &Model<S, M> {
        &self.model
    }
    /// The variant.
    pub fn variant(&self) -> Variant {
        self.model.variant
    }
    /// Φ_net at state `s` and force `force` (no checks).
    fn net_features(&self, s: &State<T>, force: T) -> NetFeatures<T> {
        let raw = network_input(s, force);
        let mut z = [T::zero(); INPUT];
        for i in 0..INPUT {
            z[i] = (raw[i] - self.input_mean[i]) * self.input_inv_std[i];
        }
        self.net.features(&Self::borrow_mlp(&self.model), &z, self.path)
    }

    /// Φ_net at `state`, `force`: the network's features alone.
    pub fn network_features(&self, state: &State<T>, force: T) -> Result<NetFeatures<T>> {
        check_all_finite(state, "state")?;
        check_finite(force, "force")?;
        Ok(self.net_features(state, force))
    }

    /// b of the network-only variants.
    fn net_offset(&self, a: &SMatrix<T, 4, 2>, b: &Vector4<T>) -> Vector4<T> {
        if self.model.variant == Variant::Residual { a * self.theta_guess + b } else { Vector4::zeros() }
    }

    /// This step's noise covariance under the noise shape (`None`: Σ_ε),
    /// positive definite whenever Σ_ε is (the constructor checked it).
    fn step_noise(&self, state: &State<T>) -> Option<Matrix4<T>> {
        let noise = on_belief!(&self.belief, p => p.prior().noise_cov());
        self.noise_shape.as_ref().map(|shape| shaped_noise(shape, noise, state[3]))
    }

    fn stacked(a: &SMatrix<T, 4, 2>, net: &NetFeatures<T>) -> SMatrix<T, 4, N_STACKED> {
        let mut phi = SMatrix::<T, 4, N_STACKED>::zeros();
        phi.fixed_view_mut::<4, 2>(0, 0).copy_from(a);
        phi.fixed_view_mut::<4, N_PHI>(0, 2).copy_from(net);
        phi
    }
}

#[cfg(feature = "serde")]
impl<T: NetScalar, S: AsRef<[f32]>, M: AsRef<str>, const K: usize> Estimator<T, S, M, K> {
    fn state_header(&self) -> crate::state::Header {
        let dim = self.model.variant.dim();
        let fingerprint =
            crate::weights::fingerprint_with_metadata(self.tensor_fingerprint, self.model.metadata.as_ref());
        crate::state::Header::new(crate::state::Kind::Trained, fingerprint, size_of::<T>(), dim, K)
    }

    /// The whole belief, for any serde format ([`EstimatorState`]).
    pub fn state(&self) -> EstimatorState<T, K> {
        EstimatorState { header: self.state_header(), belief: self.belief.clone() }
    }

    /// Restores a belief [`Self::state`] returned. A state of another
    /// model, format version, scalar type or bound K is refused, and then
    /// nothing changes.
    pub fn set_state(&mut self, state: EstimatorState<T, K>) -> Result<()> {
        state.header.check(&self.state_header())?;
        self.replace_belief(state.belief)
    }

    fn replace_belief(&mut self, belief: Belief<T, K>) -> Result<()> {
        if core::mem::discriminant(&belief) != core::mem::discriminant(&self.belief) {
            return Err(Error::State(crate::StateError::Kind));
        }
        self.belief = belief;
        Ok(())
    }
}

impl<T: NetScalar, S: AsRef<[f32]>, M: AsRef<str>, const K: usize> OnlineEstimator<T> for Estimator<T, S, M, K> {
    type State = State<T>;
    type Input = T;

    fn name(&self) -> &str {
        self.model.variant.name()
    }
    fn write_metadata(&self, out: &mut dyn core::fmt::Write) -> core::fmt::Result {
        out.write_str(self.model.metadata.as_ref())
    }
    fn dim(&self) -> usize {
        self.model.variant.dim()
    }
    fn dt(&self) -> T {
        self.nominal.dt()
    }
    fn max_hypotheses(&self) -> usize {
        K
    }
    fn count(&self) -> u64 {
        on_belief!(&self.belief, p => p.steps())
    }

    fn features_into(&self, state: &State<T>, force: T, phi: &mut [T]) -> Result<Vector4<T>> {
        let p = self.dim();
        if phi.len() != 4 * p {
            return Err(Error::LengthMismatch { argument: "phi", expected: 4 * p, got: phi.len() });
        }
        let net = self.network_features(state, force)?;
        let (a, b) = self.nominal.features_unchecked(state, force);
        match self.belief {
            Belief::Net(_) => {
                phi.copy_from_slice(net.as_slice());
                Ok(self.net_offset(&a, &b))
            }
            Belief::Stacked(_) => {
                phi[..8].copy_from_slice(a.as_slice());
                phi[8..].copy_from_slice(net.as_slice());
                Ok(b)
            }
        }
    }

    fn predict(&self, state: &State<T>, force: T) -> Result<Prediction<T>> {
        let net = self.network_features(state, force)?;
        let (a, b) = self.nominal.features_unchecked(state, force);
        let noise = self.step_noise(state);
        match &self.belief {
            Belief::Net(p) => p.predict_noise_on(self.path, &net, &self.net_offset(&a, &b), noise.as_ref()),
            Belief::Stacked(p) => p.predict_noise_on(self.path, &Self::stacked(&a, &net), &b, noise.as_ref()),
        }
    }

    fn update(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<Step<T>> {
        check_all_finite(next_state, "next_state")?;
        let net = self.network_features(state, force)?;
        let (a, b) = self.nominal.features_unchecked(state, force);
        let y = next_state - state;
        let offset = self.net_offset(&a, &b);
        let noise = self.step_noise(state);
        match &mut self.belief {
            Belief::Net(p) => p.update_noise_on(self.path, &net, &offset, &y, noise.as_ref()),
            Belief::Stacked(p) => p.update_noise_on(self.path, &Self::stacked(&a, &net), &b, &y, noise.as_ref()),
        }
    }

    fn prediction_interval90(&self) -> Option<[(T, T); 4]> {
        on_belief!(&self.belief, p => p.prediction_interval90())
    }

    /// The pole's mass and length with delta-method uncertainty, for the
    /// adaptive variants (`None` for the others). With K > 1 it is read from
    /// the moment-matched mixture over run lengths. The physical floor, if
    /// any, is added to the belief's spread ([`PhysicalEstimate::widened`]).
    fn physical(&self) -> Option<Result<PhysicalEstimate<T>>> {
        match &self.belief {
            Belief::Net(_) => None,
            Belief::Stacked(p) => Some(p.physical_head().map(|e| match &self.physical_floor {
                Some(floor) => e.widened(floor),
                None => e,
            })),
        }
    }
    fn prior_mean(&self) -> &[T] {
        on_belief!(&self.belief, p => p.prior().prior_mean().as_slice())
    }
    fn prior_cov(&self) -> &[T] {
        on_belief!(&self.belief, p => p.prior().prior_cov().as_slice())
    }
    fn posterior_into(&self, mean: &mut [T], cov: &mut [T]) -> Result<()> {
        on_belief!(&self.belief, p => p.posterior_into(mean, cov))
    }
    fn noise_cov(&self) -> &Matrix4<T> {
        on_belief!(&self.belief, p => p.prior().noise_cov())
    }

    fn change_config(&self) -> ChangeConfig<T> {
        on_belief!(&self.belief, p => *p.config())
    }
    fn change_prob(&self) -> T {
        if K == 1 { T::zero() } else { on_belief!(&self.belief, p => p.change_prob()) }
    }
    fn forgetting(&self) -> T {
        on_belief!(&self.belief, p => p.prior().forgetting())
    }
    fn set_forgetting(&mut self, forgetting: T) -> Result<()> {
        on_belief!(&mut self.belief, p => p.set_forgetting(forgetting))
    }
    fn noise_model(&self) -> NoiseModel<T> {
        on_belief!(&self.belief, p => p.prior().noise_model())
    }
    fn set_noise_model(&mut self, noise_model: NoiseModel<T>) -> Result<()> {
        on_belief!(&mut self.belief, p => p.set_noise_model(noise_model))
    }
    fn set_process_noise(&mut self, q: T) -> Result<()> {
        on_belief!(&mut self.belief, p => p.set_relative_process_noise(q))
    }
    fn reset(&mut self) {
        on_belief!(&mut self.belief, p => p.reset());
    }
    fn set_posterior(&mut self, mean: &[T], cov: &[T]) -> Result<()> {
        on_belief!(&mut self.belief, p => p.set_belief(mean, cov))
    }
    fn kernel_path(&self) -> KernelPath {
        self.path
    }
    fn noise_shape(&self) -> Option<NoiseShape> {
        self.noise_shape
    }
    fn set_noise_shape(&mut self, shape: Option<NoiseShape>) -> Result<()> {
        if let Some(s) = &shape {
            s.check().map_err(|expected| Error::InvalidArgument { argument: "noise_shape", expected })?;
        }
        self.noise_shape = shape;
        Ok(())
    }
    fn physical_floor(&self) -> Option<PhysicalFloor> {
        self.physical_floor
    }
    fn set_physical_floor(&mut self, floor: Option<PhysicalFloor>) -> Result<()> {
        if let Some(f) = &floor {
            check_floor(self.model.variant, f)?;
        }
        self.physical_floor = floor;
        Ok(())
    }
    fn set_kernel_path(&mut self, path: KernelPath) -> Result<()> {
        self.path = path.checked("path")?;
        Ok(())
    }
    online_state_methods!();
}

/// All names [`Estimator::pretrained`] accepts.
pub fn pretrained_names() -> &'static [&'static str] {
    BUILTIN
}
