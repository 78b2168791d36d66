// The weights contract as types (`docs/weights.md`): the variants, the
// activation and the model as plain data. Shared by the crate and by
// `build.rs` (through `#[path]`), so the shipped models are labelled by the
// same enum the loader uses. Depends on nothing but `core`.

use core::fmt;

use super::{INPUT, N_PHI};

/// The trained variants of the one linear-Gaussian model
/// (`docs/design.md#variants`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Variant {
    /// Network features only, `b = 0`.
    Alpaca,
    /// Network features over the nominal model at a fixed guess (eq. 6).
    Residual,
    /// Nominal and network features stacked, both adapted (eq. 7).
    Adaptive,
    /// As [`Variant::Adaptive`], trained with the orthogonality term (eq. 8).
    AdaptiveOrth,
}

impl Variant {
    /// Every variant, in the order of the variant table (`docs/design.md#variants`).
    pub const ALL: [Self; 4] = [Self::Alpaca, Self::Residual, Self::Adaptive, Self::AdaptiveOrth];

    /// The name used in files and on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Alpaca => "alpaca",
            Self::Residual => "residual",
            Self::Adaptive => "adaptive",
            Self::AdaptiveOrth => "adaptive-orth",
        }
    }

    /// The variant called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }

    /// `true` if θ holds the physical block `[m_p, m_p·l]` first.
    pub const fn is_adaptive(self) -> bool {
        matches!(self, Self::Adaptive | Self::AdaptiveOrth)
    }

    /// `true` if the file carries `theta_guess` (the nominal guess of
    /// `residual`).
    pub const fn has_theta_guess(self) -> bool {
        matches!(self, Self::Residual)
    }

    /// The number of regression parameters `N` (the length of θ).
    pub const fn dim(self) -> usize {
        if self.is_adaptive() { 2 + N_PHI } else { N_PHI }
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not one of [`Variant::ALL`] (or of [`Activation::ALL`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownName {
    /// What the name was looked up as (`"variant"`, `"activation"`).
    pub what: &'static str,
    /// The valid names, comma separated.
    pub expected: &'static str,
}

impl fmt::Display for UnknownName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "unknown {} (expected one of {})", self.what, self.expected)
    }
}

impl core::error::Error for UnknownName {}

impl core::str::FromStr for Variant {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        Self::from_name(s).ok_or(UnknownName { what: "variant", expected: "alpaca, residual, adaptive, adaptive-orth" })
    }
}

/// Hidden-layer activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Activation {
    /// `tanh`.
    Tanh,
    /// `max(0, x)`.
    Relu,
}

impl Activation {
    /// Every activation.
    pub const ALL: [Self; 2] = [Self::Tanh, Self::Relu];

    /// The name used in files.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Tanh => "tanh",
            Self::Relu => "relu",
        }
    }
}

impl core::str::FromStr for Activation {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        Self::ALL.into_iter().find(|a| a.name() == s).ok_or(UnknownName { what: "activation", expected: "tanh, relu" })
    }
}

/// The likelihood a model was meta-trained with: the metadata's optional
/// `noise_model` and `scale_prior` keys. An estimator built from the model
/// runs with the same noise model unless told otherwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrainedNoise {
    /// Σ_ε known (no `noise_model` key, or `"known"`).
    Known,
    /// An unknown scale `s ~ InvGamma(shape, rate)`, discounted per step.
    Scaled {
        /// `a₀`.
        shape: f64,
        /// `b₀`.
        rate: f64,
        /// `δ`.
        discount: f64,
    },
}

/// How an estimator built from a model runs a learned noise scale by
/// default: the metadata's optional `run_noise_model` key, chosen after
/// training by `physalpaca-train noise-form` on tuning runs
/// (`docs/weights.md`). Only a model trained with
/// [`TrainedNoise::Scaled`] may plug its scale in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RunNoise {
    /// The likelihood the model was trained with (no `run_noise_model` key,
    /// or its `model` `"scaled"`).
    #[default]
    AsTrained,
    /// The trained scale prior, plugged into the θ update
    /// ([`crate::posterior::NoiseModel::PlugIn`]; `"plugin"`).
    PlugIn,
}

impl RunNoise {
    /// The variant's identifier, for the generated code of a compiled-in
    /// model (`build.rs`, [`super::write_static_model`]).
    pub(crate) const fn ident(self) -> &'static str {
        match self {
            Self::AsTrained => "AsTrained",
            Self::PlugIn => "PlugIn",
        }
    }
}

/// Knots of a [`NoiseShape`].
pub const SHAPE_KNOTS: usize = 8;

/// A state-dependent one-step noise, the metadata's optional `noise_shape`
/// key (`docs/design.md#noise-shape`): the noise covariance at a state with
/// pole speed ω is `D Σ_ε D`, `D = diag(√g_i(|ω|))`, where `ln g_i` is
/// piecewise linear in `|ω|` between the knots and flat beyond the last one.
/// Fitted offline to a trained model's one-step errors (`physalpaca-train
/// noise-shape`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseShape {
    /// `|ω|` at the knots (rad/s): 0 first, then strictly increasing.
    pub knots: [f64; SHAPE_KNOTS],
    /// `ln g_i` at the knots, one row per output row `[Δx, Δv, Δθ, Δω]`.
    pub log_gain: [[f64; SHAPE_KNOTS]; 4],
}

impl NoiseShape {
    /// The largest `|ln g|` a shape may hold (a gain within `e^±20`).
    pub const MAX_LOG_GAIN: f64 = 20.0;

    /// Checks the knots (finite, 0 first, strictly increasing) and the log
    /// gains (finite, within ±[`Self::MAX_LOG_GAIN`]); the message says which.
    pub fn check(&self) -> Result<(), &'static str> {
        if self.knots[0] != 0.0 {
            return Err("noise_shape knots: the first knot must be 0");
        }
        if !self.knots.iter().all(|k| k.is_finite()) || !self.knots.windows(2).all(|w| w[0] < w[1]) {
            return Err("noise_shape knots: finite and strictly increasing");
        }
        let ok = |g: &f64| g.is_finite() && g.abs() <= Self::MAX_LOG_GAIN;
        if !self.log_gain.iter().all(|row| row.iter().all(ok)) {
            return Err("noise_shape log_gain: finite and within +-20");
        }
        Ok(())
    }
}

/// The Rust expression of an optional [`NoiseShape`], with the type named
/// by `path` (code generation of the shipped and the firmware models).
#[doc(hidden)]
pub struct ShapeExpr<'a>(pub &'a Option<NoiseShape>, pub &'a str);

impl fmt::Display for ShapeExpr<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            None => f.write_str("None"),
            Some(s) => write!(f, "Some({} {{ knots: {:?}, log_gain: {:?} }})", self.1, s.knots, s.log_gain),
        }
    }
}

/// The systematic error of a model's physical read-out, the metadata's
/// optional `physical_floor` key (`docs/design.md#physical-read-out`): a
/// relative standard deviation of `m_p` and of `l` that no amount of data
/// averages away (the model's bias at the true parameters), fitted offline
/// on long runs of the model's own training tasks (`physalpaca-train
/// physical-floor`). The read-out adds it in quadrature to the belief's
/// spread: `std² + (f·|estimate|)²`, and each side of the 90% interval
/// likewise with `1.645·f·|estimate|`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicalFloor {
    /// `[f_m, f_l]`: the relative standard deviations of `m_p` and `l`.
    pub relative_std: [f64; 2],
}

impl PhysicalFloor {
    /// The largest relative standard deviation a floor may state (50%).
    pub const MAX: f64 = 0.5;

    /// Checks that both entries are finite and in `[0, MAX]`.
    pub fn check(&self) -> Result<(), &'static str> {
        if self.relative_std.iter().all(|f| f.is_finite() && (0.0..=Self::MAX).contains(f)) {
            Ok(())
        } else {
            Err("physical_floor relative_std: two finite numbers in [0, 0.5]")
        }
    }
}

/// The Rust expression of an optional [`PhysicalFloor`], with the type
/// named by `path` (code generation of the shipped and the firmware models).
#[doc(hidden)]
pub struct FloorExpr<'a>(pub &'a Option<PhysicalFloor>, pub &'a str);

impl fmt::Display for FloorExpr<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            None => f.write_str("None"),
            Some(x) => write!(f, "Some({} {{ relative_std: {:?} }})", self.1, x.relative_std),
        }
    }
}

/// One dense layer, `y = W x + b`, `W` row-major (outputs × inputs).
#[derive(Debug, Clone, PartialEq)]
pub struct Layer<S> {
    /// Row-major weight matrix.
    pub weight: S,
    /// Bias vector.
    pub bias: S,
}

/// A trained model as plain data (see `docs/weights.md` for the meaning
/// of each field). [`crate::estimator::Estimator::new`] checks it.
#[derive(Debug, Clone, PartialEq)]
pub struct Model<S, M> {
    /// Which variant the weights were trained as.
    pub variant: Variant,
    /// Hidden-layer activation.
    pub activation: Activation,
    /// Step (s) the model was trained at.
    pub dt: f64,
    /// Cart mass (kg).
    pub m_c: f64,
    /// Gravity (m/s²).
    pub g: f64,
    /// Length guess of the nominal model (m).
    pub l_est: f64,
    /// The layers 5 → HIDDEN → HIDDEN → 4·N_PHI.
    pub layers: [Layer<S>; 3],
    /// Input offset of `[v, sin θ, cos θ, ω, F]`.
    pub input_mean: [f32; INPUT],
    /// Input scale (> 0).
    pub input_std: [f32; INPUT],
    /// Prior mean of θ (length `N`, [`Variant::dim`]).
    pub prior_mean: S,
    /// Prior covariance of θ, row-major `N × N`.
    pub prior_cov: S,
    /// Σ_ε, row-major 4 × 4.
    pub noise_cov: [f32; 16],
    /// `residual` only: the nominal guess `[m_p, m_p·l]` (zeros otherwise).
    pub theta_guess: [f32; 2],
    /// The likelihood of the meta-loss, and so the estimator's default noise model.
    pub noise: TrainedNoise,
    /// Whether the estimator's default plugs the learned scale in instead.
    pub run_noise: RunNoise,
    /// The state-dependent noise fitted to the model, if any (the
    /// estimator's default: [`NoiseShape`]).
    pub noise_shape: Option<NoiseShape>,
    /// The systematic error of the physical read-out fitted to the model,
    /// if any (the estimator's default: [`PhysicalFloor`]).
    pub physical_floor: Option<PhysicalFloor>,
    /// The metadata JSON object as stored in the file.
    pub metadata: M,
}
