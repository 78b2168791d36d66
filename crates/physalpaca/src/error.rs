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
    /// A matrix passed in that must be symmetric positive definite is not
    /// (its Cholesky factorization failed).
    NotPositiveDefinite {
        /// Which matrix (the argument's name).
        matrix: &'static str,
    },
    /// A matrix the computation formed from accepted inputs lost positive
    /// definiteness (rounding or ill conditioning, e.g. the innovation
    /// covariance of a posterior far outside its data).
    Indefinite {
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
            Self::Indefinite { matrix } => {
                write!(f, "`{matrix}` is not symmetric positive definite (formed during the computation)")
            }
            Self::NumericalFailure { during } => write!(f, "non-finite result during {during}"),
            Self::InsufficientExcitation => {
                f.write_str("the observations so far do not determine the estimate (not enough excitation)")
            }
        }
    }
}

impl core::error::Error for Error {}

/// The three kinds of refusal a caller handles differently; every
/// [`Error`] variant has exactly one ([`Error::kind`]). The Python bindings
/// map their exception classes from this, never from message text.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// The caller passed something the call does not accept: fix the input.
    InvalidInput,
    /// Accepted input, but the arithmetic failed (divergence, overflow,
    /// loss of definiteness).
    Numerical,
    /// The data so far do not determine the answer: observe more.
    InsufficientData,
}

impl Error {
    /// Which kind of refusal this is.
    pub fn kind(&self) -> ErrorKind {
        match self {
            Self::NonFinite { .. }
            | Self::InvalidArgument { .. }
            | Self::LengthMismatch { .. }
            | Self::NotPositiveDefinite { .. } => ErrorKind::InvalidInput,
            Self::NumericalFailure { .. } | Self::Indefinite { .. } => ErrorKind::Numerical,
            Self::InsufficientExcitation => ErrorKind::InsufficientData,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Error, ErrorKind};

    #[test]
    fn every_variant_has_its_kind() {
        let cases = [
            (Error::NonFinite { argument: "a" }, ErrorKind::InvalidInput),
            (Error::InvalidArgument { argument: "a", expected: "b" }, ErrorKind::InvalidInput),
            (Error::LengthMismatch { argument: "a", expected: 1, got: 2 }, ErrorKind::InvalidInput),
            (Error::NotPositiveDefinite { matrix: "prior_cov" }, ErrorKind::InvalidInput),
            (Error::Indefinite { matrix: "innovation covariance" }, ErrorKind::Numerical),
            (Error::NumericalFailure { during: "x" }, ErrorKind::Numerical),
            (Error::InsufficientExcitation, ErrorKind::InsufficientData),
        ];
        for (e, kind) in cases {
            assert_eq!(e.kind(), kind, "{e}");
        }
    }
}
