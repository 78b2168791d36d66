//! The control law: energy-based swing-up, a discrete LQR balance about
//! upright, hysteresis between them, a saturated force, and gains that
//! follow the identifier's estimate.

use core::fmt;

use nalgebra::{Matrix4, RowVector4, Vector4};
use physalpaca::physical::PhysicalEstimate;
use physalpaca::{Error, Real, Result, State};

use crate::identify::Identifier;
use crate::lqr::{Discrete, contraction, dlqr, upright_discrete};
use crate::{check_state, check_transition, upright_error};

/// Which law is acting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Mode {
    /// Energy pumping toward the upright energy.
    SwingUp,
    /// LQR about upright.
    Balance,
}

impl Mode {
    /// `"swing-up"` or `"balance"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::SwingUp => "swing-up",
            Self::Balance => "balance",
        }
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The controller's settings. [`Config::default`] is what the benchmark
/// and the Python `Controller` use.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Config<T> {
    /// Force saturation `F_max` (N): every command is clipped to `±F_max`.
    pub force_limit: T,
    /// Control period (s); the balance gains are designed for it.
    pub dt: T,
    /// Cart mass `m_c` (kg), known.
    pub cart_mass: T,
    /// Gravity `g` (m/s²), known.
    pub gravity: T,
    /// The guess used until (and unless) the identifier has an estimate:
    /// `(m_p, l)`.
    pub nominal: (T, T),
    /// LQR state weights `diag(Q)` on `[x, v, φ, ω]`.
    pub q: [T; 4],
    /// LQR force weight `R`.
    pub r: T,
    /// The cart position seen by the balance law is clipped to `±x_clip`
    /// (m), so a cart far from the origin cannot saturate the catch.
    pub x_clip: T,
    /// Swing-up → balance when `|φ| < enter_angle` (rad) ...
    pub enter_angle: T,
    /// ... and `|ω| < enter_rate` (rad/s).
    pub enter_rate: T,
    /// Balance → swing-up when `|φ| > exit_angle` (rad); larger than
    /// `enter_angle`, which is the hysteresis.
    pub exit_angle: T,
    /// Swing-up gain `k_e`: force `k_e·F_max·(1 − Ẽ)` toward the upright
    /// energy (`Ẽ` the centre-of-mass-frame energy normalized so that
    /// upright at rest is 1; see [`Controller`]), saturated.
    pub swing_gain: T,
    /// Cart centering during swing-up: force `−m_c (k_x x + k_v v)` added.
    pub swing_centering: (T, T),
    /// Cautious gains: design over the 90% box of the estimate (see
    /// [`Controller`]); `false` designs for the point estimate alone.
    pub cautious: bool,
    /// Relative change of the estimate that always triggers a redesign
    /// (the floor under "moved by more than its uncertainty", for point
    /// estimates without one).
    pub redesign_tolerance: T,
    /// Estimates are clamped to these bounds of `m_p` (kg) before use.
    pub mass_bounds: (T, T),
    /// Estimates are clamped to these bounds of `l` (m) before use.
    pub length_bounds: (T, T),
}

impl<T: Real> Default for Config<T> {
    fn default() -> Self {
        Self {
            force_limit: T::lit(10.0),
            dt: T::lit(0.05),
            cart_mass: T::one(),
            gravity: T::lit(9.81),
            nominal: (T::lit(0.3), T::lit(1.0)),
            q: [T::lit(1.0), T::lit(1.0), T::lit(20.0), T::lit(2.0)],
            r: T::lit(0.2),
            x_clip: T::lit(1.0),
            enter_angle: T::lit(0.4),
            enter_rate: T::lit(3.0),
            exit_angle: T::lit(0.9),
            swing_gain: T::lit(4.0),
            swing_centering: (T::lit(0.3), T::lit(0.5)),
            cautious: true,
            redesign_tolerance: T::lit(0.02),
            mass_bounds: (T::lit(0.02), T::lit(3.0)),
            length_bounds: (T::lit(0.1), T::lit(4.0)),
        }
    }
}

impl<T: Real> Config<T> {
    /// The same settings with another force limit (N, finite and > 0).
    pub fn with_force_limit(self, force_limit: T) -> Result<Self> {
        let c = Self { force_limit, ..self };
        c.check()?;
        Ok(c)
    }

    /// Refuses settings outside their ranges, naming the field.
    pub fn check(&self) -> Result<()> {
        let positive = |x: T, argument: &'static str| {
            if x.finite() && x > T::zero() {
                Ok(())
            } else {
                Err(Error::InvalidArgument { argument, expected: "finite and > 0" })
            }
        };
        let non_negative = |x: T, argument: &'static str| {
            if x.finite() && x >= T::zero() {
                Ok(())
            } else {
                Err(Error::InvalidArgument { argument, expected: "finite and >= 0" })
            }
        };
        positive(self.force_limit, "force_limit")?;
        positive(self.dt, "dt")?;
        positive(self.cart_mass, "cart_mass")?;
        non_negative(self.gravity, "gravity")?;
        positive(self.nominal.0, "pole_mass")?;
        positive(self.nominal.1, "pole_length")?;
        for q in self.q {
            positive(q, "q")?;
        }
        positive(self.r, "r")?;
        positive(self.x_clip, "x_clip")?;
        positive(self.enter_angle, "enter_angle")?;
        positive(self.enter_rate, "enter_rate")?;
        if !(self.exit_angle.finite() && self.exit_angle > self.enter_angle) {
            return Err(Error::InvalidArgument { argument: "exit_angle", expected: "finite and > enter_angle" });
        }
        non_negative(self.swing_gain, "swing_gain")?;
        non_negative(self.swing_centering.0, "swing_centering")?;
        non_negative(self.swing_centering.1, "swing_centering")?;
        non_negative(self.redesign_tolerance, "redesign_tolerance")?;
        for (lo, hi, argument) in [
            (self.mass_bounds.0, self.mass_bounds.1, "mass_bounds"),
            (self.length_bounds.0, self.length_bounds.1, "length_bounds"),
        ] {
            if !(lo.finite() && hi.finite() && lo > T::zero() && hi > lo) {
                return Err(Error::InvalidArgument { argument, expected: "finite with 0 < low < high" });
            }
        }
        Ok(())
    }
}

/// What a [`Controller`] holds besides its identifier
/// ([`Controller::state`]; feature `serde`).
#[cfg(feature = "serde")]
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(bound = "")]
pub struct ControllerState<T: Real> {
    config: Config<T>,
    mode: Mode,
    current: PhysicalEstimate<T>,
    gain: [T; 4],
    design: PhysicalEstimate<T>,
    redesigns: u64,
    failed_redesigns: u64,
    onset: bool,
}

/// The estimate a design was made for.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Basis<T> {
    estimate: PhysicalEstimate<T>,
}

/// Swing-up and balance of a cart-pole whose pole is identified online.
///
/// * **Swing-up** (energy shaping): the energy of the cart-pole in the
///   frame of its centre of mass, `E = E_total − p²/(2(m_c + m_p))` with `p`
///   the horizontal momentum, is conserved while no force acts and reads
///   `E = ½ m_p l² ω² (1 − μ cos²θ) − m_p g l cos θ`, `μ = m_p/(m_c + m_p)`.
///   Normalized, `Ẽ = E/(m_p g l)` is −1 hanging at rest and 1 upright at
///   rest, and a force changes it as `dE/dt = −μ l ω cos θ · F`. So
///   `F = −k_e F_max (1 − Ẽ) sgn(ω cos θ)`, saturated, pumps energy in below
///   the upright energy and out above it; full force far from it is the
///   fastest pumping the limit allows. A weak cart centering is added. The
///   law uses the estimate of both `m_p` (through μ) and `l`. (Two simpler
///   forms were tried first: the pole's own energy `½ m_p l² ω² − m_p g l cos θ`
///   swings by ±40% within a swing for heavy poles, as the cart takes and
///   returns energy, so pumping on it stalls; and commanding a cart
///   acceleration through the inverse cart equation saturates the force on
///   its `m_p l ω² sin θ` term and then pumps the wrong way.)
/// * **Balance**: `F = −K [clip(x), v, φ, ω]` with `φ = wrap(θ − π)` and
///   the discrete LQR gain `K` of [`crate::lqr`].
/// * **Hysteresis**: balance is entered when `|φ| < enter_angle` and
///   `|ω| < enter_rate`, left when `|φ| > exit_angle`.
/// * **Saturation**: every command is clipped to `±force_limit`.
/// * **The estimate the law uses** is the identifier's median with its 90%
///   interval ([`PhysicalEstimate::pole_mass_median`],
///   [`PhysicalEstimate::pole_mass_interval`]): under a run-length mixture
///   the mean and the moment-matched standard deviation are pulled toward
///   the prior by the fresh hypotheses the hazard keeps weighting, so they
///   overstate the doubt by orders of magnitude (for one Gaussian or
///   Student-t belief median and mean are the same).
/// * **Gains follow the estimate**: after each observed transition the gains
///   are recomputed when the identifier reports a change onset, or when its
///   median has moved from the one the gains were designed for by more
///   than the larger of its 90% interval's half-width and
///   `redesign_tolerance` (relative) in `m_p` or `l`, or when that interval
///   has narrowed to half its width.
/// * **Cautious gains** (`cautious`): the design considers five models, the
///   median and the four corners of the 90% box in `(m_p, l)` (each end
///   kept within half the median of it). Each of the five LQR gains is
///   scored on all five models by [`contraction`] (→ spectral radius of
///   `A − BK`), and the gain with the best worst case is kept: a gain that
///   is optimal for one model but destabilizes another model the data still
///   allow loses to one that holds all of them. For a point estimate (an
///   empty box) this is the plain LQR design.
///
/// Every method works on the stack; no step allocates.
#[derive(Debug, Clone)]
pub struct Controller<T: Real, I> {
    config: Config<T>,
    identifier: I,
    mode: Mode,
    /// The estimate in use (clamped), or the nominal guess.
    current: PhysicalEstimate<T>,
    gain: RowVector4<T>,
    basis: Basis<T>,
    redesigns: u64,
    failed_redesigns: u64,
    onset: bool,
}

impl<T: Real, I: Identifier<T>> Controller<T, I> {
    /// A controller with the given identifier and settings; designs its
    /// first gains for the identifier's estimate or, without one, for the
    /// nominal guess.
    pub fn new(identifier: I, config: Config<T>) -> Result<Self> {
        config.check()?;
        let nominal = nominal_estimate(&config);
        let current = identifier.estimate().map_or(nominal, |e| clamp(&config, e));
        let gain = design(&config, &current)?;
        Ok(Self {
            config,
            identifier,
            mode: Mode::SwingUp,
            current,
            gain,
            basis: Basis { estimate: current },
            redesigns: 0,
            failed_redesigns: 0,
            onset: false,
        })
    }

    /// The settings.
    pub fn config(&self) -> &Config<T> {
        &self.config
    }
    /// The identifier.
    pub fn identifier(&self) -> &I {
        &self.identifier
    }
    /// The identifier, to restore its own state (e.g.
    /// `physalpaca::OnlineEstimator::restore_state`) beside
    /// [`Self::set_state`].
    pub fn identifier_mut(&mut self) -> &mut I {
        &mut self.identifier
    }

    /// Everything but the identifier (feature `serde`): settings, mode,
    /// estimate in use, gain and its design estimate, counters. Saved with
    /// the identifier's own state, it lets a restarted controller continue
    /// exactly where it stopped.
    #[cfg(feature = "serde")]
    pub fn state(&self) -> ControllerState<T> {
        ControllerState {
            config: self.config,
            mode: self.mode,
            current: self.current,
            gain: [self.gain[0], self.gain[1], self.gain[2], self.gain[3]],
            design: self.basis.estimate,
            redesigns: self.redesigns,
            failed_redesigns: self.failed_redesigns,
            onset: self.onset,
        }
    }

    /// Restores what [`Self::state`] returned; settings out of range or a
    /// non-finite gain or estimate are refused, and then nothing changes.
    #[cfg(feature = "serde")]
    pub fn set_state(&mut self, state: ControllerState<T>) -> Result<()> {
        let invalid = |what| Error::State(physalpaca::StateError::Invalid { what });
        state.config.check().map_err(|_| invalid("controller settings"))?;
        if !state.gain.iter().all(|k| k.finite()) {
            return Err(invalid("controller gain"));
        }
        for e in [state.current, state.design] {
            // What an identifier's estimate must be to be used, with spreads
            // that are not negative.
            if crate::identify::plausible(e).is_none() || e.pole_mass_std < T::zero() || e.pole_length_std < T::zero() {
                return Err(invalid("controller estimate"));
            }
        }
        self.config = state.config;
        self.mode = state.mode;
        self.current = state.current;
        self.gain = RowVector4::from(state.gain);
        self.basis = Basis { estimate: state.design };
        self.redesigns = state.redesigns;
        self.failed_redesigns = state.failed_redesigns;
        self.onset = state.onset;
        Ok(())
    }
    /// The law acting now (as decided by the last [`Self::act`]).
    pub fn mode(&self) -> Mode {
        self.mode
    }
    /// The pole estimate in use: the identifier's (every figure clamped to
    /// the configured bounds) or the nominal guess with zero spread. The law
    /// reads its median and 90% interval.
    pub fn estimate(&self) -> PhysicalEstimate<T> {
        self.current
    }
    /// The balance gain `K` (`F = −K z`).
    pub fn gain(&self) -> RowVector4<T> {
        self.gain
    }
    /// The estimate the current gain was designed for.
    pub fn design_estimate(&self) -> PhysicalEstimate<T> {
        self.basis.estimate
    }
    /// Gain recomputations since construction or reset (the first design
    /// not counted).
    pub fn redesigns(&self) -> u64 {
        self.redesigns
    }
    /// Whether the last observed transition was a change-detection onset.
    pub fn change_detected(&self) -> bool {
        self.onset
    }
    /// Recomputations whose Riccati iteration failed (the previous gain was
    /// kept).
    pub fn failed_redesigns(&self) -> u64 {
        self.failed_redesigns
    }

    /// The force for the measured `state`; updates the mode (hysteresis).
    /// A non-finite state is refused and changes nothing.
    pub fn act(&mut self, state: &State<T>) -> Result<T> {
        check_state(state, "state")?;
        let c = &self.config;
        let phi = upright_error(state[2]);
        let omega = state[3];
        let mode = match self.mode {
            Mode::SwingUp if phi.abs() < c.enter_angle && omega.abs() < c.enter_rate => Mode::Balance,
            Mode::Balance if phi.abs() > c.exit_angle => Mode::SwingUp,
            m => m,
        };
        let force = match mode {
            Mode::Balance => {
                let x = state[0].max(-c.x_clip).min(c.x_clip);
                -(self.gain * Vector4::new(x, state[1], phi, omega))[0]
            }
            Mode::SwingUp => self.swing_up(state),
        };
        if !force.finite() {
            return Err(Error::NumericalFailure { during: "control law" });
        }
        self.mode = mode;
        Ok(force.max(-c.force_limit).min(c.force_limit))
    }

    /// The energy-shaping force (before saturation).
    fn swing_up(&self, s: &State<T>) -> T {
        let c = &self.config;
        let (m, l, g) = (self.current.pole_mass_median, self.current.pole_length_median, c.gravity);
        let (x, v, theta, omega) = (s[0], s[1], s[2], s[3]);
        let cos = theta.cos();
        let mu = m / (c.cart_mass + m);
        let energy = l * omega * omega * (T::one() - mu * cos * cos) / (T::lit(2.0) * g) - cos;
        let pump = omega * cos;
        let direction = if pump.abs() < T::lit(1e-3) {
            // At rest at the bottom nothing breaks the symmetry: kick.
            if energy < T::lit(-0.95) { T::one() } else { T::zero() }
        } else if pump > T::zero() {
            T::one()
        } else {
            -T::one()
        };
        -c.swing_gain * c.force_limit * (T::one() - energy) * direction
            - c.cart_mass * (c.swing_centering.0 * x + c.swing_centering.1 * v)
    }

    /// Feeds the observed transition to the identifier and refreshes the
    /// gains when due. A transition the identifier refuses changes nothing.
    ///
    /// Returns whether the gains were recomputed.
    pub fn observe(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<bool> {
        check_transition(state, force, next_state)?;
        let onset = self.identifier.observe(state, force, next_state)?;
        self.onset = onset;
        if let Some(e) = self.identifier.estimate() {
            self.current = clamp(&self.config, e);
        }
        if onset || self.due() { Ok(self.redesign()) } else { Ok(false) }
    }

    /// Whether the estimate has left the one the gains were designed for:
    /// its median moved by more than the larger of the 90% interval's
    /// half-width and `redesign_tolerance` (relative), or the interval
    /// narrowed to less than half its width at the design.
    fn due(&self) -> bool {
        let (e, b, tol) = (&self.current, &self.basis.estimate, self.config.redesign_tolerance);
        let moved = |now: T, then: T, half: T| (now - then).abs() > half.max(tol * then.abs());
        let halved = |now_half: T, then_half: T, then: T| then_half > tol * then && now_half < T::lit(0.5) * then_half;
        let (hm, hl) = (half_width(e.pole_mass_interval), half_width(e.pole_length_interval));
        let (bm, bl) = (half_width(b.pole_mass_interval), half_width(b.pole_length_interval));
        moved(e.pole_mass_median, b.pole_mass_median, hm)
            || moved(e.pole_length_median, b.pole_length_median, hl)
            || halved(hm, bm, b.pole_mass_median)
            || halved(hl, bl, b.pole_length_median)
    }

    /// Recomputes the gains for the current estimate (also without a
    /// trigger). Returns `false`, keeping the previous gain, if the design
    /// failed.
    pub fn redesign(&mut self) -> bool {
        self.redesigns += 1;
        if let Ok(k) = design(&self.config, &self.current) {
            self.gain = k;
            self.basis = Basis { estimate: self.current };
            true
        } else {
            self.failed_redesigns += 1;
            false
        }
    }

    /// Back to the start: the identifier forgets, swing-up mode, gains for
    /// the nominal guess (or the identifier's prior estimate).
    pub fn reset(&mut self) {
        self.identifier.reset();
        let nominal = nominal_estimate(&self.config);
        self.current = self.identifier.estimate().map_or(nominal, |e| clamp(&self.config, e));
        if let Ok(k) = design(&self.config, &self.current) {
            self.gain = k;
        }
        self.basis = Basis { estimate: self.current };
        self.mode = Mode::SwingUp;
        self.redesigns = 0;
        self.failed_redesigns = 0;
        self.onset = false;
    }
}

fn nominal_estimate<T: Real>(c: &Config<T>) -> PhysicalEstimate<T> {
    PhysicalEstimate {
        pole_mass: c.nominal.0,
        pole_length: c.nominal.1,
        pole_mass_std: T::zero(),
        pole_length_std: T::zero(),
        pole_mass_interval: (c.nominal.0, c.nominal.0),
        pole_length_interval: (c.nominal.1, c.nominal.1),
        pole_mass_median: c.nominal.0,
        pole_length_median: c.nominal.1,
    }
}

/// The estimate with every `m_p` and `l` figure (mean, median, interval
/// ends) clamped to the configured bounds.
fn clamp<T: Real>(c: &Config<T>, e: PhysicalEstimate<T>) -> PhysicalEstimate<T> {
    let m = |x: T| x.max(c.mass_bounds.0).min(c.mass_bounds.1);
    let l = |x: T| x.max(c.length_bounds.0).min(c.length_bounds.1);
    PhysicalEstimate {
        pole_mass: m(e.pole_mass),
        pole_length: l(e.pole_length),
        pole_mass_median: m(e.pole_mass_median),
        pole_length_median: l(e.pole_length_median),
        pole_mass_interval: (m(e.pole_mass_interval.0), m(e.pole_mass_interval.1)),
        pole_length_interval: (l(e.pole_length_interval.0), l(e.pole_length_interval.1)),
        ..e
    }
}

fn half_width<T: Real>((lo, hi): (T, T)) -> T {
    T::lit(0.5) * (hi - lo)
}

/// The corners of the design box: the 90% interval, each end kept within
/// half the median of it (so that a vague estimate does not design for a
/// pole of zero length), and never on the wrong side of the median.
fn box_ends<T: Real>(median: T, (lo, hi): (T, T)) -> (T, T) {
    let half = T::lit(0.5) * median;
    (lo.max(median - half).min(median), hi.min(median + half).max(median))
}

/// The balance gain for `e` under `c` (cautious or plain; see [`Controller`]).
fn design<T: Real>(c: &Config<T>, e: &PhysicalEstimate<T>) -> Result<RowVector4<T>> {
    let q = Matrix4::from_diagonal(&Vector4::from(c.q));
    let model = |m: T, l: T| upright_discrete(c.cart_mass, m, l, c.gravity, c.dt);
    let (m, l) = (e.pole_mass_median, e.pole_length_median);
    let (m_lo, m_hi) = box_ends(m, e.pole_mass_interval);
    let (l_lo, l_hi) = box_ends(l, e.pole_length_interval);
    let center = model(m, l)?;
    if !c.cautious || (m_hi <= m_lo && l_hi <= l_lo) {
        return Ok(dlqr(&center, &q, c.r)?.0);
    }
    let models: [Discrete<T>; 5] =
        [center, model(m_lo, l_lo)?, model(m_lo, l_hi)?, model(m_hi, l_lo)?, model(m_hi, l_hi)?];
    let mut best: Option<(RowVector4<T>, T)> = None;
    for candidate in &models {
        let Ok((k, _)) = dlqr(candidate, &q, c.r) else { continue };
        let worst = models.iter().map(|sys| contraction(sys, &k)).fold(T::zero(), |w, x| if x > w { x } else { w });
        if best.is_none_or(|(_, w)| worst < w) {
            best = Some((k, worst));
        }
    }
    best.map(|(k, _)| k).ok_or(Error::NumericalFailure { during: "discrete Riccati iteration" })
}
