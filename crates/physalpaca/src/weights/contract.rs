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
    /// The metadata JSON object as stored in the file.
    pub metadata: M,
}
