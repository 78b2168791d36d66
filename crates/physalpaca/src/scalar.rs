//! The scalar type: `f32` or `f64`.

use nalgebra::RealField;

/// A floating-point scalar the crate computes in: `f32` or `f64`.
///
/// All transcendental functions go through `libm` (nalgebra's `libm-force`)
/// or the crate's own IEEE-only forms (`exp_nonpositive`, the network's
/// `tanh`), so a firmware build and the Python wheel compute the same bits.
pub trait Real: RealField + Copy + Persist {
    /// A literal from an `f64` constant (rounding for `f32`).
    fn lit(x: f64) -> Self;
    /// Widens to `f64`.
    fn widen(self) -> f64;
    /// `true` unless NaN or ±∞.
    fn finite(self) -> bool;
    /// `self·b + c` with one rounding (the dispatched kernel paths,
    /// `crate::simd`; one instruction wherever it is called).
    #[cfg(feature = "std")]
    #[doc(hidden)]
    #[must_use]
    fn fused_mul_add(self, b: Self, c: Self) -> Self;
}

/// With the feature `serde`, `Serialize + DeserializeOwned` (so that every
/// estimator's state can be saved, `crate::state`); nothing without it.
#[cfg(feature = "serde")]
pub trait Persist: serde::Serialize + serde::de::DeserializeOwned {}
#[cfg(feature = "serde")]
impl<T: serde::Serialize + serde::de::DeserializeOwned> Persist for T {}
/// With the feature `serde`, `Serialize + DeserializeOwned` (so that every
/// estimator's state can be saved, `crate::state`); nothing without it.
#[cfg(not(feature = "serde"))]
pub trait Persist {}
#[cfg(not(feature = "serde"))]
impl<T> Persist for T {}

impl Real for f32 {
    #[cfg(feature = "std")]
    #[allow(clippy::inline_always)] // see `crate::simd::Kernel`
    #[inline(always)]
    fn fused_mul_add(self, b: Self, c: Self) -> Self {
        self.mul_add(b, c)
    }
    #[inline]
    fn lit(x: f64) -> Self {
        x as f32
    }
    #[inline]
    fn widen(self) -> f64 {
        f64::from(self)
    }
    #[inline]
    fn finite(self) -> bool {
        self.is_finite()
    }
}

impl Real for f64 {
    #[cfg(feature = "std")]
    #[allow(clippy::inline_always)] // see `crate::simd::Kernel`
    #[inline(always)]
    fn fused_mul_add(self, b: Self, c: Self) -> Self {
        self.mul_add(b, c)
    }
    #[inline]
    fn lit(x: f64) -> Self {
        x
    }
    #[inline]
    fn widen(self) -> f64 {
        self
    }
    #[inline]
    fn finite(self) -> bool {
        self.is_finite()
    }
}

/// Refuses a non-finite scalar.
#[inline]
pub(crate) fn check_finite<T: Real>(x: T, argument: &'static str) -> crate::Result<()> {
    if x.finite() { Ok(()) } else { Err(crate::Error::NonFinite { argument }) }
}

/// Whether every value is finite, looking at all of them (no early exit,
/// so that the pass vectorizes: on a hot path the values are finite on
/// every step that succeeds).
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn all_finite<'a, T: Real>(values: impl IntoIterator<Item = &'a T>) -> bool {
    values.into_iter().fold(true, |ok, x| ok & x.finite())
}

/// Refuses a matrix or vector with any non-finite entry.
#[inline]
pub(crate) fn check_all_finite<T: Real, R: nalgebra::Dim, C: nalgebra::Dim, S: nalgebra::RawStorage<T, R, C>>(
    m: &nalgebra::Matrix<T, R, C, S>,
    argument: &'static str,
) -> crate::Result<()> {
    if m.iter().all(|x| x.finite()) { Ok(()) } else { Err(crate::Error::NonFinite { argument }) }
}

/// Wraps an angle to `[-π, π)`.
#[inline]
pub(crate) fn wrap_angle<T: Real>(a: T) -> T {
    let two_pi = T::two_pi();
    a - two_pi * ((a + T::pi()) / two_pi).floor()
}

/// `exp(x)` for `x ≤ 0` in `f64` and rounded once to `T`: the crate's
/// branch-free exponential (within a few ulp of libm's, 0 below −700),
/// for the run-length weights `exp(log w − max)` and the normal density of
/// the read-out's quantiles, where libm's `exp` was the largest single cost
/// of a K = 16 force-space step with its read-out
/// (`cargo run --release -p physalpaca-benches --example force_readout`).
pub(crate) fn exp_nonpositive<T: Real>(x: T) -> T {
    T::lit(crate::mlp::exp_nonpositive(x.widen()))
}
