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
    /// A saved state was refused (`state`): corrupt, truncated, of another
    /// model, format version, scalar type or size.
    State(StateError),
}

/// Why a saved state was refused; the estimator it was offered to is
/// unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum StateError {
    /// Too few bytes to be a state (`got`), or the buffer to save into is
    /// too small (`needed` bytes).
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// The checksum does not match: the bytes were changed or cut.
    Checksum,
    /// The bytes do not start like a physalpaca state.
    NotAState,
    /// A state of another format version.
    Version {
        /// The state's version.
        found: u16,
        /// The version this build reads.
        expected: u16,
    },
    /// A state of another model (the fingerprint of its weights and
    /// metadata differs).
    Model {
        /// The state's fingerprint.
        found: u64,
        /// This estimator's.
        expected: u64,
    },
    /// A state of another kind of estimator (e.g. a nominal estimator's
    /// state offered to a trained one).
    Kind,
    /// A state of another scalar type (bytes per scalar: 4 for f32, 8 for f64).
    Scalar {
        /// The state's.
        found: u8,
        /// This estimator's.
        expected: u8,
    },
    /// A state of another number of parameters N.
    Dimension {
        /// The state's.
        found: u32,
        /// This estimator's.
        expected: u32,
    },
    /// A state of another bound K on the run-length hypotheses.
    Hypotheses {
        /// The state's.
        found: u32,
        /// This estimator's.
        expected: u32,
    },
    /// The checksum matched but the content is not a valid belief (a value
    /// out of its range, an undecodable field); `what` says which, where the
    /// decoder could tell.
    Invalid {
        /// The field or rule that failed.
        what: &'static str,
    },
    /// Bytes were left over after the state.
    TrailingBytes {
        /// How many.
        count: usize,
    },
    /// This estimator cannot be saved.
    Unsupported,
}

impl fmt::Display for StateError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Truncated { needed, got } => write!(f, "truncated: {needed} bytes needed, got {got}"),
            Self::Checksum => f.write_str("checksum mismatch: the bytes were changed or cut"),
            Self::NotAState => f.write_str("not a physalpaca state (wrong leading bytes)"),
            Self::Version { found, expected } => {
                write!(f, "state format version {found}, this build reads version {expected}")
            }
            Self::Model { found, expected } => write!(
                f,
                "the state belongs to another model (fingerprint {found:016x}, this estimator's is {expected:016x})"
            ),
            Self::Kind => f.write_str("the state belongs to another kind of estimator"),
            Self::Scalar { found, expected } => {
                write!(f, "the state has {found}-byte scalars, this estimator {expected}-byte ones")
            }
            Self::Dimension { found, expected } => {
                write!(f, "the state has N = {found} parameters, this estimator N = {expected}")
            }
            Self::Hypotheses { found, expected } => {
                write!(f, "the state has max_hypotheses = {found}, this estimator {expected}")
            }
            Self::Invalid { what } => write!(f, "invalid content: {what}"),
            Self::TrailingBytes { count } => write!(f, "{count} bytes left over after the state"),
            Self::Unsupported => f.write_str("this estimator cannot be saved"),
        }
    }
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
            Self::State(reason) => write!(f, "`state` refused: {reason}"),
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
    /// A saved state was refused: corrupt, or of another estimator.
    InvalidState,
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
            Self::State(_) => ErrorKind::InvalidState,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Error, ErrorKind, StateError};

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
            (Error::State(StateError::Checksum), ErrorKind::InvalidState),
        ];
        for (e, kind) in cases {
            assert_eq!(e.kind(), kind, "{e}");
        }
    }
}
