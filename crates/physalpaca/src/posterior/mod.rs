//! Bayesian linear regression over θ ∈ R^N with D × N features
//! (`docs/design.md#4-posterior-update`): `D = 4`, the state increment, for
//! every state-space model, `D = 2` for the force-space rows
//! (`crate::force_space`).
//!
//! The model is `y = Φ θ + b + ε`, `ε ~ N(0, Σ_ε)`, `θ ~ N(μ, P)`. One
//! observation updates the belief by the Kalman measurement update with a
//! static state:
//!
//! ```text
//! r = y − Φμ − b                 innovation
//! S = Φ P Φᵀ + Σ_ε = L Lᵀ        D × D, Cholesky-factored
//! W = P Φᵀ L⁻ᵀ                   N × D
//! μ ← μ + W L⁻¹ r
//! P ← P − W Wᵀ
//! ```
//!
//! ## Update form
//!
//! `P − W Wᵀ` equals the textbook `P − G S Gᵀ` (with `G = P Φᵀ S⁻¹`) but is
//! a *symmetric rank-D downdate*: entry `(i, j)` and entry `(j, i)` are
//! the same expression with the factors of each product swapped, and IEEE
//! multiplication commutes exactly, so the stored covariance (symmetrized
//! exactly when it is set) stays exactly symmetric by construction. This keeps P symmetric positive definite through 10⁶
//! updates in `f32` (a test checks it with a Cholesky factorization at the
//! end), at a fraction of the cost of the Joseph form.
//!
//! ## Forgetting
//!
//! With a forgetting factor `λ ∈ (0, 1]` the covariance is inflated,
//! `P ← P/λ`, as the time update before each observation; [`Posterior::predict`]
//! includes that inflation, so a prediction is always the predictive density
//! of the *next* observation. `λ = 1` is exact Bayesian regression.

#[cfg(feature = "alloc")]
mod dynamic;
mod fixed;
pub(crate) mod kernel;
pub(crate) mod lanes;
#[cfg(test)]
mod tests;

#[cfg(feature = "alloc")]
pub use dynamic::{DynPosterior, View};
pub use fixed::{Posterior, SCALE_FLOOR};

use nalgebra::{Cholesky, SMatrix, SVector};

use crate::scalar::check_all_finite;
use crate::{Error, Real, Result};

/// A predictive distribution `N(mean, cov)` of the `D`-dimensional
/// observation (by default the 4-dimensional increment).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction<T: Real, const D: usize = 4> {
    /// Predictive mean `Φμ + b`.
    pub mean: SVector<T, D>,
    /// Predictive covariance `S = Φ P Φᵀ + Σ_ε`.
    pub cov: SMatrix<T, D, D>,
}

/// An entry of a buffer that holds a prediction (a prediction, or a
/// prepared update), so that the lane kernels write predictions in place
/// (`posterior::lanes::predict`) and the mixture reads them there.
pub(crate) trait HoldsPrediction<T: Real, const D: usize> {
    fn prediction(&self) -> &Prediction<T, D>;
    fn prediction_mut(&mut self) -> &mut Prediction<T, D>;
}

impl<T: Real, const D: usize> HoldsPrediction<T, D> for Prediction<T, D> {
    fn prediction(&self) -> &Self {
        self
    }
    fn prediction_mut(&mut self) -> &mut Self {
        self
    }
}

impl<T: Real, const D: usize> Prediction<T, D> {
    /// An all-zero prediction (a placeholder before the first step).
    pub(crate) fn zeros() -> Self {
        Self { mean: SVector::zeros(), cov: SMatrix::zeros() }
    }

    /// Log density of `y` under this prediction (with the `log 2π` term).
    pub fn log_density(&self, y: &SVector<T, D>) -> Result<T> {
        check_all_finite(y, "y")?;
        let chol = Cholesky::new(self.cov).ok_or(Error::Indefinite { matrix: "predictive covariance" })?;
        let z = chol
            .l()
            .solve_lower_triangular(&(y - self.mean))
            .ok_or(Error::NumericalFailure { during: "log density" })?;
        Ok(gaussian_log_density::<T, D>(z.norm_squared(), half_log_det(&chol.l())))
    }
}

/// `ln |L|` of a lower triangular D × D Cholesky factor: one logarithm of
/// the product of the diagonal, unless that product leaves the normal range
/// (then one per entry).
fn half_log_det<T: Real, const D: usize>(l: &SMatrix<T, D, D>) -> T {
    let prod = (1..D).fold(l[(0, 0)], |p, i| p * l[(i, i)]);
    if prod > T::lit(1e-30) && prod < T::lit(1e30) {
        prod.ln()
    } else {
        (0..D).fold(T::zero(), |acc, i| acc + l[(i, i)].ln())
    }
}

/// `log N(r; 0, S)` from `zᵀz` (`z = L⁻¹ r`, `S = L Lᵀ`) and `ln |L|`.
fn gaussian_log_density<T: Real, const D: usize>(z2: T, half_log_det: T) -> T {
    -(z2 * T::lit(0.5)) - half_log_det - T::lit(D as f64 * 0.5 * LN_2PI)
}

/// `log t(r; 0, (b/a)·S, ν = 2a)`, the D-dimensional Student-t of the
/// Normal-Inverse-Gamma predictive (D even), from `zᵀz`, `ln |L|` and the
/// scale statistics `(a, b)`. With `h = D/2` the Gamma functions cancel to
/// `Γ(a + h)/Γ(a) = a (a + 1) ⋯ (a + h − 1)`:
///
/// ```text
/// log p = Σ_{k<h} ln(a + k) − h ln(2π b) − ln|L| − (a + h) ln(1 + zᵀz / (2b))
/// ```
pub(crate) fn student_log_density<T: Real, const D: usize>(z2: T, half_log_det: T, scale: Scale<T>) -> T {
    const { assert!(D.is_multiple_of(2), "the closed-form Student-t needs an even observation dimension") };
    let Scale { shape: a, rate: b } = scale;
    let h = D / 2;
    let mut log_gamma_ratio = a.ln();
    for k in 1..h {
        log_gamma_ratio += (a + T::lit(k as f64)).ln();
    }
    log_gamma_ratio
        - T::lit(h as f64) * (T::two_pi() * b).ln()
        - half_log_det
        - (a + T::lit(h as f64)) * (z2 / (T::lit(2.0) * b)).ln_1p()
}

/// The diagonal of Q for the kernel: empty when there is none, so the
/// path without process noise is the plain update.
pub(crate) fn q_slice<T: Real, const N: usize>(q: Option<&nalgebra::SVector<T, N>>) -> &[T] {
    q.map_or(&[], |q| q.as_slice())
}

/// How the observation noise is modelled.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum NoiseModel<T> {
    /// `ε ~ N(0, Σ_ε)`: the trained (or stated) covariance, known.
    Known,
    /// `ε ~ N(0, s·Σ_ε)` with an unknown scale, the Normal-Inverse-Gamma
    /// conjugate: `s ~ InvGamma(a, b)` and `θ | s ~ N(μ, s·P)`, starting
    /// from `(shape, rate)`; `(a, b)` are discounted by `discount` per step
    /// so that `s` can track (1: no discount). The predictive is a
    /// Student-t with `2a` degrees of freedom.
    Scaled {
        /// Prior shape `a₀ > 1` (so that the predictive covariance exists).
        shape: T,
        /// Prior rate `b₀ > 0`; `b₀/a₀` is the prior point scale.
        rate: T,
        /// Discount `δ ∈ (0, 1]` of `(a, b)` per step, with `δ·a₀ > 1`.
        discount: T,
    },
    /// The unknown scale learned as in [`NoiseModel::Scaled`], but plugged
    /// into the θ update instead of scaling the prior: `θ ~ N(μ, P)` in
    /// θ's own units, each step's noise `ŝ·Σ_ε` with the point scale
    /// `ŝ = b/a`, so the prior of θ stays the prior whatever the noise
    /// (under the conjugate form a 100× noisier sensor widens it 100×). The
    /// predictive is a Student-t with `2a` degrees of freedom and scale
    /// `Φ P Φᵀ + ŝ·Σ_ε`; the statistics update as in `Scaled`, with
    /// `zᵀz` measured against that scale divided by ŝ.
    PlugIn {
        /// Prior shape `a₀ > 1`.
        shape: T,
        /// Prior rate `b₀ > 0`.
        rate: T,
        /// Discount `δ ∈ (0, 1]` per step, with `δ·a₀ > 1`.
        discount: T,
    },
}

impl<T: Real> NoiseModel<T> {
    /// `a₀ = b₀ = 2`, `δ = 0.95`: prior point scale 1 (the trained Σ_ε),
    /// and an effective memory of about 20 steps for the scale.
    pub fn scaled() -> Self {
        Self::Scaled { shape: T::lit(2.0), rate: T::lit(2.0), discount: T::lit(0.95) }
    }

    /// Refuses a shape, rate or discount outside its range.
    pub fn check(&self) -> Result<()> {
        if let Self::Scaled { shape, rate, discount } | Self::PlugIn { shape, rate, discount } = *self {
            if !(shape.finite() && shape > T::one()) {
                return Err(Error::InvalidArgument { argument: "scale_shape", expected: "finite and > 1" });
            }
            if !(rate.finite() && rate > T::zero()) {
                return Err(Error::InvalidArgument { argument: "scale_rate", expected: "finite and > 0" });
            }
            if !(discount.finite() && discount > T::zero() && discount <= T::one() && discount * shape > T::one()) {
                return Err(Error::InvalidArgument {
                    argument: "scale_discount",
                    expected: "in (0, 1] with discount * scale_shape > 1",
                });
            }
        }
        Ok(())
    }

    /// The starting statistics (unused for [`NoiseModel::Known`]).
    pub(crate) fn prior_scale(&self) -> Scale<T> {
        match *self {
            Self::Known => Scale { shape: T::one(), rate: T::one() },
            Self::Scaled { shape, rate, .. } | Self::PlugIn { shape, rate, .. } => Scale { shape, rate },
        }
    }

    /// `a₀ = b₀ = 2`, `δ = 0.95`, as [`NoiseModel::scaled`], plugged in.
    pub fn plug_in() -> Self {
        Self::PlugIn { shape: T::lit(2.0), rate: T::lit(2.0), discount: T::lit(0.95) }
    }

    /// Whether the scale is learned (`Scaled` or `PlugIn`).
    pub fn learns_scale(&self) -> bool {
        !matches!(self, Self::Known)
    }

    /// The discount, 1 when the noise is known.
    pub(crate) fn discount(&self) -> T {
        match *self {
            Self::Known => T::one(),
            Self::Scaled { discount, .. } | Self::PlugIn { discount, .. } => discount,
        }
    }
}

/// The noise-scale statistics `(a, b)` of `s ~ InvGamma(a, b)`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Scale<T> {
    /// Shape `a`; the predictive has `2a` degrees of freedom.
    pub shape: T,
    /// Rate `b`.
    pub rate: T,
}

impl<T: Real> Scale<T> {
    /// The point scale `b/a` (the Student-t's scale factor on `S`).
    pub fn point(&self) -> T {
        self.rate / self.shape
    }
    /// `E[s] = b/(a − 1)`: what turns a scale matrix into a covariance.
    pub fn mean(&self) -> T {
        self.rate / (self.shape - T::one())
    }
    /// Refuses statistics that no update produces (for a restored state).
    #[cfg(feature = "serde")]
    pub(crate) fn check_state(&self) -> Result<()> {
        if self.shape.finite() && self.shape > T::zero() && self.rate.finite() && self.rate > T::zero() {
            Ok(())
        } else {
            Err(crate::state::invalid("noise-scale statistics (a, b): finite and > 0"))
        }
    }
    /// The time update: `(a, b) ← δ·(a, b)`.
    pub(crate) fn discounted(self, discount: T) -> Self {
        if discount == T::one() { self } else { Self { shape: self.shape * discount, rate: self.rate * discount } }
    }
    /// The measurement update with `zᵀz = eᵀS⁻¹e` of one D-dimensional
    /// observation: `a += D/2`, `b += zᵀz/2`.
    pub(crate) fn observed<const D: usize>(self, z2: T) -> Self {
        Self { shape: self.shape + T::lit(D as f64 * 0.5), rate: self.rate + z2 * T::lit(0.5) }
    }
}

/// `ln 2π`.
const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// What one [`Posterior::update`] returns: the prediction made *before* the
/// observation and the observation's log density under it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Update<T: Real, const D: usize = 4> {
    /// The predictive distribution before this observation.
    pub prediction: Prediction<T, D>,
    /// `log N(y; prediction)`: what change detection scores.
    pub log_likelihood: T,
}

/// Refuses a non-finite, asymmetric or not positive definite square matrix
/// (column-major slice of side `n`) and symmetrizes it exactly in place.
/// Asymmetry is tolerated up to 1e4·ε relative to the largest entry.
/// `scratch` (same length) receives a Cholesky factor.
pub(crate) fn check_spd<T: Real>(m: &mut [T], n: usize, scratch: &mut [T], argument: &'static str) -> Result<()> {
    if !m.iter().all(|x| x.finite()) {
        return Err(Error::NonFinite { argument });
    }
    let scale = m.iter().fold(T::zero(), |acc, x| acc.max(x.abs()));
    let tol = T::default_epsilon() * T::lit(1e4) * scale;
    for j in 0..n {
        for i in 0..j {
            if (m[i + n * j] - m[j + n * i]).abs() > tol {
                return Err(Error::InvalidArgument { argument, expected: "a symmetric matrix" });
            }
        }
    }
    for j in 0..n {
        for i in 0..j {
            let avg = (m[i + n * j] + m[j + n * i]) * T::lit(0.5);
            m[i + n * j] = avg;
            m[j + n * i] = avg;
        }
    }
    scratch.copy_from_slice(m);
    if cholesky_in_place(scratch, n) { Ok(()) } else { Err(Error::NotPositiveDefinite { matrix: argument }) }
}

/// Lower Cholesky factor of the column-major `n × n` matrix `a`, in place;
/// `false` if `a` is not (numerically) positive definite.
fn cholesky_in_place<T: Real>(a: &mut [T], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j + n * j];
        for k in 0..j {
            d -= a[j + n * k] * a[j + n * k];
        }
        if !(d > T::zero() && d.finite()) {
            return false;
        }
        let d = d.sqrt();
        a[j + n * j] = d;
        for i in j + 1..n {
            let mut x = a[i + n * j];
            for k in 0..j {
                x -= a[i + n * k] * a[j + n * k];
            }
            a[i + n * j] = x / d;
        }
    }
    true
}

/// Refuses a belief `N(mean, cov)` (column-major, side `mean.len()`) that
/// no update produces: a non-finite value, an asymmetric covariance or a
/// non-positive variance (for a restored state).
#[cfg(feature = "serde")]
pub(crate) fn check_belief<T: Real>(mean: &[T], cov: &[T], what: &'static str) -> Result<()> {
    let n = mean.len();
    if !mean.iter().chain(cov).all(|x| x.finite()) {
        return Err(crate::state::invalid(what));
    }
    let scale = cov.iter().fold(T::zero(), |acc, x| acc.max(x.abs()));
    let tol = T::default_epsilon() * T::lit(1e4) * scale;
    for j in 0..n {
        if !(cov[j + n * j] > T::zero()) {
            return Err(crate::state::invalid(what));
        }
        for i in 0..j {
            if (cov[i + n * j] - cov[j + n * i]).abs() > tol {
                return Err(crate::state::invalid(what));
            }
        }
    }
    Ok(())
}

pub(crate) fn check_forgetting<T: Real>(forgetting: T) -> Result<T> {
    if forgetting.finite() && forgetting > T::zero() && forgetting <= T::one() {
        Ok(forgetting)
    } else {
        Err(Error::InvalidArgument { argument: "forgetting", expected: "in (0, 1]" })
    }
}
