//! # physalpaca-control
//!
//! Swing-up and balance of a cart-pole whose pole is identified online by
//! the `physalpaca` estimators: an energy-based swing-up, a discrete LQR
//! balance about upright (θ = π; θ = 0 hangs down, as in the core), with
//! gains designed from the current estimate of `(m_p, l)` and redesigned
//! when it moves or when a change is detected.
//!
//! * [`lqr`]: linearization about upright, exact discretization, Riccati.
//! * [`identify`]: where the estimate comes from ([`identify::Fixed`],
//!   `inverse-ls`, any [`physalpaca::OnlineEstimator`] via
//!   [`identify::Bayesian`], any [`physalpaca::ForceEstimator`] via
//!   [`identify::Force`]).
//! * [`controller`]: the law, the mode switch and the gain refresh.
//! * [`episode`]: one closed-loop run of the benchmark with its metrics.
//!
//! The crate depends on `physalpaca` with default features off and is
//! `#![no_std]` without its `std` feature; no step allocates.
//!
//! ```
//! use physalpaca::{State, dynamics::{CartPole, CartPoleParams}, estimator::Estimator};
//! use physalpaca_control::{Config, Controller, identify::Bayesian};
//!
//! let plant = CartPole::new(CartPoleParams::new(0.2, 0.7)?, 0.05, 4)?;
//! let estimator = Estimator::<f64, _, _, 16>::pretrained("adaptive")?;
//! let mut controller = Controller::new(Bayesian(estimator), Config::default())?;
//! let mut s = State::new(0.0, 0.0, 0.05, 0.0);
//! for _ in 0..300 {
//!     let force = controller.act(&s)?;
//!     let next = plant.step(&s, force)?;
//!     controller.observe(&s, force, &next)?;
//!     s = next;
//! }
//! assert!(physalpaca_control::upright_error(s[2]).abs() < 0.2, "not up after 15 s: θ = {}", s[2]);
//! # Ok::<(), physalpaca::Error>(())
//! ```
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod controller;
pub mod episode;
pub mod identify;
pub mod lqr;

#[cfg(feature = "serde")]
pub use controller::ControllerState;
pub use controller::{Config, Controller, Mode};
pub use identify::{Bayesian, Fixed, Force, Identifier};

use physalpaca::{Error, Real, Result, State};

/// `φ = θ − π` wrapped to `[−π, π)`: the angle from upright (0 is upright).
pub fn upright_error<T: Real>(theta: T) -> T {
    let two_pi = T::two_pi();
    let a = theta - T::pi();
    a - two_pi * ((a + T::pi()) / two_pi).floor()
}

pub(crate) fn check_state<T: Real>(s: &State<T>, argument: &'static str) -> Result<()> {
    if s.iter().all(|x| x.finite()) { Ok(()) } else { Err(Error::NonFinite { argument }) }
}

pub(crate) fn check_transition<T: Real>(s: &State<T>, force: T, next: &State<T>) -> Result<()> {
    check_state(s, "state")?;
    if !force.finite() {
        return Err(Error::NonFinite { argument: "force" });
    }
    check_state(next, "next_state")
}

/// The README's Rust snippets, compiled and run as doc tests (this crate
/// depends on everything they use).
#[cfg(doctest)]
#[doc = include_str!("../../../README.md")]
pub struct ReadmeDoctests;

/// `docs/state.md`'s Rust snippet, run as a doc test (it needs the core's
/// feature `serde`, which this crate's own `serde` feature turns on).
#[cfg(all(doctest, feature = "serde"))]
#[doc = include_str!("../../../docs/state.md")]
pub struct StateDocDoctests;
