//! Saving and restoring an estimator mid-run (feature `serde`).
//!
//! An estimator's *state* is its whole belief: the posterior, or the
//! run-length belief with every hypothesis and its noise-scale statistics,
//! the prior it restarts from, the settings (hazard, window, threshold,
//! forgetting, noise model, process noise) and the counters of the alarm.
//! The weights are not part of it: a state is restored into an estimator
//! built from the same model, and one from another model, format version,
//! scalar type, dimension or bound K is refused with an error that says
//! which ([`crate::StateError`]); the estimator is then unchanged.
//!
//! Two forms of the same content:
//!
//! * **serde** (any format, e.g. JSON): `est.state()` is `Serialize`, and
//!   `est.set_state(state)` takes the `Deserialize`d value back
//!   ([`crate::estimator::EstimatorState`],
//!   [`crate::nominal_estimator::NominalState`]).
//! * **bytes** without allocation:
//!   [`OnlineEstimator::save_state`](crate::OnlineEstimator::save_state)
//!   writes postcard into a caller's buffer, followed by a CRC-32C of
//!   everything before it;
//!   [`OnlineEstimator::restore_state`](crate::OnlineEstimator::restore_state)
//!   checks the leading bytes, the checksum, the header and that no bytes
//!   are left over, and only then replaces the belief.
//!
//! A save is deterministic and a restore is exact (postcard stores the
//! floats' bits): an estimator restored at step t continues bit for bit as
//! the one that was saved.
//!
//! ```
//! use physalpaca::{ChangeDetectingEstimator, OnlineEstimator, State};
//! // K = 4: a doctest runs on a thread with a small stack.
//! let mut est = ChangeDetectingEstimator::<f64, 4>::pretrained("adaptive")?;
//! est.update(&State::new(0.0, 0.0, 0.5, 0.0), 1.0, &State::new(0.0, 0.06, 0.49, -0.3))?;
//! let mut buf = vec![0u8; est.state_len()];
//! let n = est.save_state(&mut buf)?;
//! let mut restored = ChangeDetectingEstimator::<f64, 4>::pretrained("adaptive")?;
//! restored.restore_state(&buf[..n])?;
//! assert_eq!(restored.count(), 1);
//! buf[n / 2] ^= 1; // one flipped bit is caught by the checksum
//! assert!(restored.restore_state(&buf[..n]).is_err());
//! # Ok::<(), physalpaca::Error>(())
//! ```

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::{Error, Result, StateError};

/// The format version this build writes and reads. 2: the force-space
/// estimator's state holds its pole-row form (`force_space::PoleRow`). 3:
/// it also holds the whitening filter's state (`force_space::Smoothing::Whiten`),
/// and every posterior whether its process noise is in the units of the
/// noise scale. 4: the whitening filter also holds the regressors' noise
/// covariances of `force_space::Smoothing::Compensated`. States of earlier
/// versions are refused as [`StateError::Version`].
pub const VERSION: u16 = 4;

/// The leading bytes of every saved state.
const MAGIC: [u8; 4] = *b"PHAP";

/// Bytes of the trailing checksum.
const CHECKSUM_LEN: usize = 4;

// Slice-by-16 tables (16 kB and 32 kB of rodata): a restore checksums every
// byte of the state, and byte-wise tables made that most of its cost.
const CRC32: crc::Crc<u32, crc::Table<16>> = crc::Crc::<u32, crc::Table<16>>::new(&crc::CRC_32_ISCSI);
const CRC64: crc::Crc<u64, crc::Table<16>> = crc::Crc::<u64, crc::Table<16>>::new(&crc::CRC_64_XZ);

/// Which kind of estimator a state belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Kind {
    /// [`crate::estimator::Estimator`]: a trained model.
    Trained,
    /// [`crate::nominal_estimator::NominalEstimator`]: the nominal block alone.
    Nominal,
    /// [`crate::lsq::InverseLeastSquares`].
    InverseLs,
    /// [`crate::lsq::NominalLeastSquares`].
    NominalLs,
    /// [`crate::force_space::ForceSpaceEstimator`].
    ForceSpace,
}

/// What identifies the estimator a state belongs to; written before the
/// belief and checked before it is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    magic: [u8; 4],
    /// The format version ([`VERSION`]).
    pub version: u16,
    /// The kind of estimator.
    pub kind: Kind,
    /// [`Fingerprint`] of the model: its weights and metadata, or the
    /// nominal model's constants.
    pub fingerprint: u64,
    /// Bytes per scalar: 4 (f32) or 8 (f64).
    pub scalar_bytes: u8,
    /// The number of parameters N.
    pub dim: u32,
    /// The bound K on the run-length hypotheses.
    pub max_hypotheses: u32,
}

impl Header {
    /// The header of an estimator of this build.
    pub(crate) fn new(kind: Kind, fingerprint: u64, scalar_bytes: usize, dim: usize, max_hypotheses: usize) -> Self {
        Self {
            magic: MAGIC,
            version: VERSION,
            kind,
            fingerprint,
            scalar_bytes: scalar_bytes as u8,
            dim: dim as u32,
            max_hypotheses: max_hypotheses as u32,
        }
    }

    /// Refuses a state whose header is not `expected`, naming the first
    /// difference (the most basic first).
    pub(crate) fn check(&self, expected: &Self) -> Result<()> {
        let refuse = |e| Err(Error::State(e));
        if self.magic != MAGIC {
            return refuse(StateError::NotAState);
        }
        if self.version != expected.version {
            return refuse(StateError::Version { found: self.version, expected: expected.version });
        }
        if self.kind != expected.kind {
            return refuse(StateError::Kind);
        }
        if self.scalar_bytes != expected.scalar_bytes {
            return refuse(StateError::Scalar { found: self.scalar_bytes, expected: expected.scalar_bytes });
        }
        if self.dim != expected.dim {
            return refuse(StateError::Dimension { found: self.dim, expected: expected.dim });
        }
        if self.max_hypotheses != expected.max_hypotheses {
            return refuse(StateError::Hypotheses { found: self.max_hypotheses, expected: expected.max_hypotheses });
        }
        if self.fingerprint != expected.fingerprint {
            return refuse(StateError::Model { found: self.fingerprint, expected: expected.fingerprint });
        }
        Ok(())
    }
}

/// A 64-bit fingerprint (CRC-64/XZ) of the bytes fed to it: what ties a
/// state to its model.
pub struct Fingerprint(crc::Digest<'static, u64, crc::Table<16>>);

impl Fingerprint {
    /// An empty fingerprint.
    pub(crate) fn new() -> Self {
        Self(CRC64.digest())
    }
    /// Feeds bytes.
    pub(crate) fn bytes(&mut self, b: &[u8]) -> &mut Self {
        // A length prefix, so that ("ab", "c") and ("a", "bc") differ.
        self.0.update(&(b.len() as u64).to_le_bytes());
        self.0.update(b);
        self
    }
    /// Feeds `f32` values by their bits (little-endian, in chunks).
    pub(crate) fn f32s(&mut self, values: &[f32]) -> &mut Self {
        self.0.update(&(values.len() as u64).to_le_bytes());
        let mut chunk = [0u8; 256];
        for block in values.chunks(64) {
            for (out, v) in chunk.chunks_exact_mut(4).zip(block) {
                out.copy_from_slice(&v.to_bits().to_le_bytes());
            }
            self.0.update(&chunk[..4 * block.len()]);
        }
        self
    }
    /// Feeds `f64` values by their bits.
    pub(crate) fn f64s(&mut self, values: &[f64]) -> &mut Self {
        self.0.update(&(values.len() as u64).to_le_bytes());
        for v in values {
            self.0.update(&v.to_bits().to_le_bytes());
        }
        self
    }
    /// The fingerprint.
    pub(crate) fn finish(self) -> u64 {
        self.0.finalize()
    }
}

// By value: it is what `map_err` hands over.
#[allow(clippy::needless_pass_by_value)]
fn postcard_error(e: postcard::Error) -> Error {
    let what = match e {
        postcard::Error::DeserializeUnexpectedEnd => "the belief ends early",
        postcard::Error::SerdeDeCustom => "a value out of its range (a covariance, weight, count or setting)",
        postcard::Error::DeserializeBadBool => "a flag that is not 0 or 1",
        postcard::Error::DeserializeBadVarint => "a malformed integer",
        postcard::Error::DeserializeBadEnum => "an unknown enum tag",
        _ => "undecodable bytes",
    };
    Error::State(StateError::Invalid { what })
}

/// The exact number of bytes [`encode`] writes for `(header, belief)`.
pub(crate) fn encoded_len<B: Serialize>(header: &Header, belief: &B) -> usize {
    postcard::serialize_with_flavor(&(header, belief), postcard::ser_flavors::Size::default()).unwrap_or(0)
        + CHECKSUM_LEN
}

/// Writes `(header, belief)` and its checksum into `buf`; returns the
/// bytes written. A buffer too small is refused before anything is written.
pub(crate) fn encode<B: Serialize>(header: &Header, belief: &B, buf: &mut [u8]) -> Result<usize> {
    let needed = encoded_len(header, belief);
    if buf.len() < needed {
        return Err(Error::State(StateError::Truncated { needed, got: buf.len() }));
    }
    let body = postcard::to_slice(&(header, belief), &mut buf[..needed - CHECKSUM_LEN])
        .map_err(|_| Error::NumericalFailure { during: "state encoding" })?
        .len();
    let crc = CRC32.checksum(&buf[..body]);
    buf[body..body + CHECKSUM_LEN].copy_from_slice(&crc.to_le_bytes());
    Ok(body + CHECKSUM_LEN)
}

/// Reads a belief written by [`encode`] for an estimator whose header is
/// `expected`: checks the leading bytes, the checksum, the header, the
/// belief's content and that nothing is left over.
pub(crate) fn decode<B: DeserializeOwned>(bytes: &[u8], expected: &Header) -> Result<B> {
    let min = MAGIC.len() + CHECKSUM_LEN;
    if bytes.len() < min {
        return Err(Error::State(StateError::Truncated { needed: min, got: bytes.len() }));
    }
    if bytes[..MAGIC.len()] != MAGIC {
        return Err(Error::State(StateError::NotAState));
    }
    let (body, crc) = bytes.split_at(bytes.len() - CHECKSUM_LEN);
    if CRC32.checksum(body).to_le_bytes() != crc {
        return Err(Error::State(StateError::Checksum));
    }
    let (header, rest): (Header, &[u8]) = postcard::take_from_bytes(body).map_err(postcard_error)?;
    header.check(expected)?;
    let (belief, rest): (B, &[u8]) = postcard::take_from_bytes(rest).map_err(postcard_error)?;
    if !rest.is_empty() {
        return Err(Error::State(StateError::TrailingBytes { count: rest.len() }));
    }
    Ok(belief)
}

/// The error a `Deserialize` impl reports for a belief that breaks a rule.
pub(crate) fn invalid(what: &'static str) -> Error {
    Error::State(StateError::Invalid { what })
}
