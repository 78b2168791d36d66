//! # physalpaca
//!
//! Online identification of a cart-pole whose pole mass `m_p` and length `l`
//! are unknown: a physics model that is affine in `θ_nom = [m_p, m_p·l]`,
//! stacked with a meta-learned feature basis, adapted by one Bayesian
//! linear-regression update per time step, with bounded change detection
//! for plants that change mid-run. The definitions live in the
//! project's design document, `docs/design.md`; this crate is their reference implementation.
//!
//! Data flow, one module per idea:
//! [`dynamics`] (true plant, RK4) → [`nominal`] (affine physics features) →
//! [`mlp`] (network features, from [`weights`]) → [`posterior`] (Bayesian
//! update) → [`changepoint`] (run-length belief) → [`physical`] (read-out of
//! `m_p`, `l`), composed per variant by [`estimator`]; with [`lsq`] as the
//! classical baselines, [`nominal_estimator`] as the
//! Bayesian form of `nominal-ls` and [`excitation`] as the shared,
//! reproducible source of test signals and noise.
//!
//! ## Conventions
//!
//! * State `s = [x, v, θ, ω]` ([`State`]): cart position (m), cart velocity
//!   (m/s), pole angle (rad, **θ = 0 hangs straight down**), angular velocity
//!   (rad/s). Input `u = F`, the horizontal force on the cart (N).
//! * The regression target is the increment `y = s_{t+1} − s_t`.
//!
//! ## Generic parameters
//!
//! * `T` is the scalar, `f32` or `f64` ([`Real`]); `f32` is what a
//!   microcontroller runs.
//! * `N` is the number of regression parameters θ (columns of the 4 × N
//!   feature matrix Φ); it is a compile-time constant, so no step allocates.
//!   `P` always means a covariance of θ (`θ ~ N(μ, P)`), never a dimension.
//! * `K` bounds the run-length hypotheses of change detection (1: none).
//!
//! ## Example
//!
//! Simulate a pole, then identify it with the exact inverse-dynamics
//! least-squares baseline:
//!
//! ```
//! use physalpaca::{dynamics::{CartPole, CartPoleParams}, lsq::InverseLeastSquares, State};
//!
//! let plant = CartPole::new(CartPoleParams::new(0.3, 0.9)?, 0.05, 4)?;
//! let mut ls = InverseLeastSquares::new(1.0, 9.81, 0.05)?;
//! let mut s = State::new(0.0, 0.0, 1.0, 0.0);
//! for k in 0..40 {
//!     let force = 5.0 * (0.7 * f64::from(k)).sin();
//!     let next = plant.step(&s, force)?;
//!     ls.update(&s, force, &next)?;
//!     s = next;
//! }
//! let est = ls.estimate()?;
//! assert!((est.pole_mass - 0.3).abs() < 0.03 && (est.pole_length - 0.9).abs() < 0.03);
//! # Ok::<(), physalpaca::Error>(())
//! ```
//!
//! ## Features
//!
//! * `std` (default): the weights-file loader (`weights::from_bytes`,
//!   `weights::from_file`) and the run-time choice of kernel paths
//!   ([`simd`]: AVX2 or AVX-512 with FMA where the CPU has them) need it; the shipped models are compiled in as
//!   `static` data and need nothing. With `--no-default-features` the crate
//!   is `#![no_std]` and needs no allocator at all.
//! * `alloc`: `posterior::DynPosterior` (run-time dimension, for Python).
//! * `serde`: save and restore an estimator's belief mid-run (module `state`):
//!   serde for every estimator's state, and a checksummed byte form in a
//!   caller's buffer (postcard) that needs no allocator.
//! * `rayon`: module `fleet`, many independent estimators on all cores.
#![cfg_attr(not(feature = "std"), no_std)]
#![deny(missing_docs)]
#![deny(unsafe_code)]
#![allow(non_snake_case)]

#[cfg(feature = "alloc")]
extern crate alloc;

/// The three state methods of `OnlineEstimator` (feature `serde`), for an
/// estimator with a `belief` field, `state_header()` and `replace_belief`.
macro_rules! online_state_methods {
    () => {
        #[cfg(feature = "serde")]
        fn state_len(&self) -> usize {
            crate::state::encoded_len(&self.state_header(), &self.belief)
        }
        #[cfg(feature = "serde")]
        fn save_state(&self, buf: &mut [u8]) -> Result<usize> {
            crate::state::encode(&self.state_header(), &self.belief, buf)
        }
        #[cfg(feature = "serde")]
        fn restore_state(&mut self, bytes: &[u8]) -> Result<()> {
            let belief = crate::state::decode(bytes, &self.state_header())?;
            self.replace_belief(belief)
        }
    };
}

/// `state_len`, `save_state` and `from_state` of a value saved whole (its
/// constants with its statistics: the least-squares baselines, the
/// force-space estimator), under a header of kind `$kind`, dimension `$dim`
/// and bound `$max_hypotheses` (0 where there is none).
#[cfg(feature = "serde")]
macro_rules! whole_state_methods {
    ($kind:ident, $dim:expr) => {
        whole_state_methods!($kind, $dim, 0);
    };
    ($kind:ident, $dim:expr, $max_hypotheses:expr) => {
        fn header() -> crate::state::Header {
            crate::state::Header::new(crate::state::Kind::$kind, 0, size_of::<T>(), $dim, $max_hypotheses)
        }
        /// The exact length of [`Self::save_state`]'s bytes.
        pub fn state_len(&self) -> usize {
            crate::state::encoded_len(&Self::header(), self)
        }
        /// Writes the whole fit (constants, form and statistics) into
        /// `buf`, checksummed (module `state`); returns the bytes written.
        pub fn save_state(&self, buf: &mut [u8]) -> Result<usize> {
            crate::state::encode(&Self::header(), self, buf)
        }
        /// The fit [`Self::save_state`] wrote; anything else is refused.
        pub fn from_state(bytes: &[u8]) -> Result<Self> {
            crate::state::decode(bytes, &Self::header())
        }
    };
}

/// `Serialize` and a `Deserialize` that refuses what `check_state(&mut
/// self) -> Result<()>` refuses, for a type that derives both with
/// `serde(remote = "Self")` (module `state`).
#[cfg(feature = "serde")]
macro_rules! validated_serde {
    ([$($g:tt)*] $ty:ty) => {
        impl<$($g)*> serde::Serialize for $ty {
            fn serialize<S: serde::Serializer>(&self, s: S) -> core::result::Result<S::Ok, S::Error> {
                <$ty>::serialize(self, s)
            }
        }
        impl<'de, $($g)*> serde::Deserialize<'de> for $ty {
            /// Refuses a value that no constructor and updates produce.
            fn deserialize<De: serde::Deserializer<'de>>(d: De) -> core::result::Result<Self, De::Error> {
                let mut v = <$ty>::deserialize(d)?;
                v.check_state().map_err(serde::de::Error::custom)?;
                Ok(v)
            }
        }
    };
}

pub mod changepoint;
mod display;
pub mod dynamics;
mod error;
pub mod estimator;
pub mod excitation;
#[cfg(feature = "rayon")]
pub mod fleet;
pub mod force_basis;
pub mod force_space;
pub mod lsq;
pub mod mlp;
pub mod nominal;
pub mod nominal_estimator;
pub mod online;
pub mod physical;
pub mod posterior;
pub mod pretrained;
mod scalar;
pub mod simd;
#[cfg(feature = "serde")]
pub mod state;
pub mod weights;

pub use error::{Error, ErrorKind, StateError};
#[cfg(feature = "alloc")]
pub use estimator::LoadedEstimator;
pub use estimator::{ChangeDetectingEstimator, PretrainedEstimator};
pub use force_space::ForceEstimator;
pub use mlp::NetScalar;
pub use online::{DynCartPoleEstimator, OnlineEstimator};
pub use pretrained::{Pretrained, PretrainedForce};
pub use scalar::Real;

/// The cart-pole state `[x, v, θ, ω]` in SI units (θ = 0 hangs down).
pub type State<T> = nalgebra::SVector<T, 4>;

/// Result type of every fallible function of the crate.
pub type Result<T> = core::result::Result<T, Error>;

/// The crate README's Rust snippets (the page crates.io shows), compiled and
/// run as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
