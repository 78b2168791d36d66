//! The one error type of the crate: small, `Copy`, and without allocation.

use core::fmt;

/// Why a call was refused. Every refusal leaves the object it was made on
/// unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Error {
    /// An input (state, force, observation, feature) holds NaN or ±∞.
    NonFinite {
        /// The argument that held the non-finite value.
        argument: &'static str,
    },
    /// A parameter is outside the values it may take.
    InvalidArgument {
        /// The argument that was refused.
        argument: &'static str,
        /// What it was expected to be.
        expected: &'static str,
    },
    /// A slice had the wrong length.
    LengthMismatch {
        /// The argument that was refused.
        argument: &'static str,
        /// The length it was expected to have.
        expected: usize,
        /// The length it had.
        got: usize,
    },
    /// A matrix that must be symmetric positive definite is not (its
    /// Cholesky factorization failed).
    NotPositiveDefinite {
        /// Which matrix.
        matrix: &'static str,
    },
    /// The computation produced a non-finite value from finite inputs
    /// (a simulation that diverged, an overflow).
    NumericalFailure {
        /// Where it happened.
        during: &'static str,
    },
    /// The data seen so far do not determine the estimate (too few or not
    /// exciting enough observations).
    InsufficientExcitation,
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::NonFinite { argument } => write!(f, "`{argument}` must be finite (got NaN or infinity)"),
            Self::InvalidArgument { argument, expected } => write!(f, "`{argument}` must be {expected}"),
            Self::LengthMismatch { argument, expected, got } => {
                write!(f, "`{argument}` must have length {expected}, got {got}")
            }
            Self::NotPositiveDefinite { matrix } => write!(f, "`{matrix}` is not symmetric positive definite"),
            Self::NumericalFailure { during } => write!(f, "non-finite result during {during}"),
            Self::InsufficientExcitation => {
                f.write_str("the observations so far do not determine the estimate (not enough excitation)")
            }
        }
    }
}

impl core::error::Error for Error {}
