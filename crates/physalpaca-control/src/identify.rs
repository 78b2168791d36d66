//! Where the controller's pole estimate comes from: one small trait,
//! [`Identifier`], with the three sources the benchmark compares.
//!
//! * [`Fixed`]: no adaptation, the controller keeps its nominal guess;
//! * `physalpaca::lsq::InverseLeastSquares` (frictionless or with friction
//!   regressors): the classical baseline, a point estimate without
//!   uncertainty and without change detection;
//! * [`Bayesian`]: any `physalpaca::OnlineEstimator` with a physical block
//!   (the meta-learned `adaptive` models, `NominalEstimator`), with its
//!   uncertainty and, for `K > 1`, its change-detection onsets;
//! * [`Force`]: any `physalpaca::ForceEstimator` (the force-space
//!   estimators, `force-physics` and `force-learned`, e.g. from
//!   `physalpaca::PretrainedForce::by_name`), likewise.

use physalpaca::lsq::InverseLeastSquares;
use physalpaca::physical::PhysicalEstimate;
use physalpaca::{ForceEstimator, OnlineEstimator, Real, Result, State};

/// A source of pole estimates that learns from observed transitions.
///
/// Object safe, so `&mut dyn Identifier<T>` (or a box of one) works too.
pub trait Identifier<T: Real> {
    /// A short name for tables (`"fixed"`, `"inverse-ls"`, the estimator's
    /// variant).
    fn name(&self) -> &str;
    /// Absorbs the transition `state —force→ next_state`. Returns `true` on
    /// a change-detection onset (one event per detected change). A refused
    /// transition leaves the identifier unchanged.
    fn observe(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<bool>;
    /// The current estimate of `m_p`, `l` with standard deviations (zero for
    /// a point estimate), or `None` while the data do not determine one
    /// (then the controller keeps its nominal guess).
    fn estimate(&self) -> Option<PhysicalEstimate<T>>;
    /// Forgets everything observed.
    fn reset(&mut self);
}

/// No adaptation: never has an estimate of its own.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Fixed;

impl<T: Real> Identifier<T> for Fixed {
    #[allow(clippy::unnecessary_literal_bound)] // the trait's signature
    fn name(&self) -> &str {
        "fixed"
    }
    fn observe(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<bool> {
        crate::check_transition(state, force, next_state)?;
        Ok(false)
    }
    fn estimate(&self) -> Option<PhysicalEstimate<T>> {
        None
    }
    fn reset(&mut self) {}
}

impl<T: Real> Identifier<T> for InverseLeastSquares<T> {
    fn name(&self) -> &str {
        if self.has_friction() { "inverse-ls (friction)" } else { "inverse-ls" }
    }
    fn observe(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<bool> {
        self.update(state, force, next_state)?;
        Ok(false)
    }
    fn estimate(&self) -> Option<PhysicalEstimate<T>> {
        let p = InverseLeastSquares::estimate(self).ok()?;
        plausible(PhysicalEstimate {
            pole_mass: p.pole_mass,
            pole_length: p.pole_length,
            pole_mass_std: T::zero(),
            pole_length_std: T::zero(),
            pole_mass_interval: (p.pole_mass, p.pole_mass),
            pole_length_interval: (p.pole_length, p.pole_length),
            pole_mass_median: p.pole_mass,
            pole_length_median: p.pole_length,
        })
    }
    fn reset(&mut self) {
        InverseLeastSquares::reset(self);
    }
}

/// An online Bayesian estimator with a physical block, as an identifier.
#[derive(Debug, Clone)]
pub struct Bayesian<E>(pub E);

impl<T: Real, E: OnlineEstimator<T, State = State<T>, Input = T>> Identifier<T> for Bayesian<E> {
    fn name(&self) -> &str {
        self.0.name()
    }
    fn observe(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<bool> {
        Ok(self.0.update(state, force, next_state)?.change_detected)
    }
    fn estimate(&self) -> Option<PhysicalEstimate<T>> {
        plausible(self.0.physical()?.ok()?)
    }
    fn reset(&mut self) {
        self.0.reset();
    }
}

/// A force-space estimator as an identifier: its pole read-out
/// (`m_p = (m_p·l)/l`) with uncertainty, and its change-detection onsets.
///
/// ```
/// use physalpaca::{PretrainedForce, State, dynamics::{CartPole, CartPoleParams}};
/// use physalpaca_control::{Config, Controller, identify::Force};
///
/// let plant = CartPole::new(CartPoleParams::new(0.2, 0.7)?.with_damping(0.3, 0.01)?, 0.05, 4)?;
/// let estimator = PretrainedForce::<f64, 16>::by_name("force-physics")?;
/// let mut controller = Controller::new(Force(estimator), Config::default())?;
/// let mut s = State::new(0.0, 0.0, 0.05, 0.0);
/// for _ in 0..300 {
///     let force = controller.act(&s)?;
///     let next = plant.step(&s, force)?;
///     controller.observe(&s, force, &next)?;
///     s = next;
/// }
/// assert!(physalpaca_control::upright_error(s[2]).abs() < 0.2, "not up after 15 s: θ = {}", s[2]);
/// # Ok::<(), physalpaca::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct Force<E>(pub E);

impl<T: Real, E: ForceEstimator<T>> Identifier<T> for Force<E> {
    fn name(&self) -> &str {
        self.0.name()
    }
    fn observe(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<bool> {
        Ok(self.0.update(state, force, next_state)?.change_detected)
    }
    fn estimate(&self) -> Option<PhysicalEstimate<T>> {
        plausible(self.0.physical().ok()?)
    }
    fn reset(&mut self) {
        self.0.reset();
    }
}

/// An estimate a controller can design for: every figure finite, positive
/// mass and length (mean and median).
pub fn plausible<T: Real>(e: PhysicalEstimate<T>) -> Option<PhysicalEstimate<T>> {
    let ok = [
        e.pole_mass,
        e.pole_length,
        e.pole_mass_std,
        e.pole_length_std,
        e.pole_mass_median,
        e.pole_length_median,
        e.pole_mass_interval.0,
        e.pole_mass_interval.1,
        e.pole_length_interval.0,
        e.pole_length_interval.1,
    ]
    .iter()
    .all(|x| x.finite())
        && e.pole_mass > T::zero()
        && e.pole_length > T::zero()
        && e.pole_mass_median > T::zero()
        && e.pole_length_median > T::zero();
    ok.then_some(e)
}
