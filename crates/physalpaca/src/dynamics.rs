//! The true cart-pole plant (`docs/design.md#true-dynamics`, report eq. 2), integrated by RK4.
//!
//! With `D = m_c + m_p sin²θ` and the optional unmodelled effects, viscous
//! cart friction `b_c`, pivot damping `b_p` and Coulomb cart friction `μ`
//! (smoothed as `μ·tanh(v / v_μ)`, [`COULOMB_SPEED`]):
//!
//! ```text
//! ẍ = (F − b_c v − μ tanh(v/v_μ) + m_p g sinθ cosθ + m_p l ω² sinθ + b_p ω cosθ / l) / D
//! θ̈ = −(ẍ cosθ + g sinθ) / l − b_p ω / (m_p l²)
//! ```
//!
//! The force is held constant over a step (zero-order hold); each step of
//! length `dt` is `substeps` classic RK4 steps. [`LaggedActuator`] puts a
//! first-order actuator lag between the commanded and the applied force.

use crate::scalar::{check_all_finite, check_finite};
use crate::{Error, Real, Result, State};

/// Physical parameters of a cart-pole. Built only through the checked
/// constructors, so every value is physical.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartPoleParams<T> {
    cart_mass: T,
    pole_mass: T,
    pole_length: T,
    gravity: T,
    cart_friction: T,
    pivot_damping: T,
    coulomb_friction: T,
}

/// The speed `v_μ` (m/s) below which Coulomb friction is smoothed:
/// `μ·tanh(v / v_μ)` in place of `μ·sign(v)`, so that the vector field stays
/// smooth for RK4 (a stopped cart holds still instead of chattering).
pub const COULOMB_SPEED: f64 = 0.01;

fn positive<T: Real>(x: T, argument: &'static str) -> Result<T> {
    if x.finite() && x > T::zero() {
        Ok(x)
    } else {
        Err(Error::InvalidArgument { argument, expected: "finite and > 0" })
    }
}

fn non_negative<T: Real>(x: T, argument: &'static str) -> Result<T> {
    if x.finite() && x >= T::zero() {
        Ok(x)
    } else {
        Err(Error::InvalidArgument { argument, expected: "finite and >= 0" })
    }
}

impl<T: Real> CartPoleParams<T> {
    /// A pole of mass `pole_mass` (kg) and length `pole_length` (m) on the
    /// default cart: `m_c = 1` kg, `g = 9.81` m/s², no friction or damping.
    pub fn new(pole_mass: T, pole_length: T) -> Result<Self> {
        Ok(Self {
            cart_mass: T::one(),
            pole_mass: positive(pole_mass, "pole_mass")?,
            pole_length: positive(pole_length, "pole_length")?,
            gravity: T::lit(9.81),
            cart_friction: T::zero(),
            pivot_damping: T::zero(),
            coulomb_friction: T::zero(),
        })
    }

    /// The same parameters with another cart mass (kg, > 0).
    pub fn with_cart_mass(self, cart_mass: T) -> Result<Self> {
        Ok(Self { cart_mass: positive(cart_mass, "cart_mass")?, ..self })
    }

    /// The same parameters with another gravity (m/s², ≥ 0).
    pub fn with_gravity(self, gravity: T) -> Result<Self> {
        Ok(Self { gravity: non_negative(gravity, "gravity")?, ..self })
    }

    /// The same parameters with viscous cart friction `b_c` (N·s/m) and pivot
    /// damping `b_p` (N·m·s/rad), both ≥ 0.
    pub fn with_damping(self, cart_friction: T, pivot_damping: T) -> Result<Self> {
        Ok(Self {
            cart_friction: non_negative(cart_friction, "cart_friction")?,
            pivot_damping: non_negative(pivot_damping, "pivot_damping")?,
            ..self
        })
    }

    /// The same parameters with Coulomb cart friction of magnitude
    /// `coulomb_friction` (N, ≥ 0), smoothed below [`COULOMB_SPEED`].
    pub fn with_coulomb_friction(self, coulomb_friction: T) -> Result<Self> {
        Ok(Self { coulomb_friction: non_negative(coulomb_friction, "coulomb_friction")?, ..self })
    }

    /// Coulomb cart friction `μ` (N).
    pub fn coulomb_friction(&self) -> T {
        self.coulomb_friction
    }

    /// Cart mass `m_c` (kg).
    pub fn cart_mass(&self) -> T {
        self.cart_mass
    }
    /// Pole (tip) mass `m_p` (kg).
    pub fn pole_mass(&self) -> T {
        self.pole_mass
    }
    /// Pole length `l` (m).
    pub fn pole_length(&self) -> T {
        self.pole_length
    }
    /// Gravity `g` (m/s²).
    pub fn gravity(&self) -> T {
        self.gravity
    }
    /// Viscous cart friction `b_c` (N·s/m).
    pub fn cart_friction(&self) -> T {
        self.cart_friction
    }
    /// Pivot damping `b_p` (N·m·s/rad).
    pub fn pivot_damping(&self) -> T {
        self.pivot_damping
    }

    /// The continuous-time vector field `ṡ = f(s, F)`.
    ///
    /// No checks: the caller guarantees finite inputs.
    #[inline]
    pub fn derivative(&self, s: &State<T>, force: T) -> State<T> {
        let (v, theta, omega) = (s[1], s[2], s[3]);
        let (m_c, m_p, l, g) = (self.cart_mass, self.pole_mass, self.pole_length, self.gravity);
        let (sin, cos) = theta.sin_cos();
        let d = m_c + m_p * sin * sin;
        let coulomb = if self.coulomb_friction > T::zero() {
            self.coulomb_friction * (v / T::lit(COULOMB_SPEED)).tanh()
        } else {
            T::zero()
        };
        let acc = (force - self.cart_friction * v - coulomb
            + m_p * g * sin * cos
            + m_p * l * omega * omega * sin
            + self.pivot_damping * omega * cos / l)
            / d;
        let alpha = -(acc * cos + g * sin) / l - self.pivot_damping * omega / (m_p * l * l);
        State::new(v, acc, omega, alpha)
    }

    /// Total mechanical energy `E = ½(m_c+m_p)v² + m_p l v ω cosθ + ½ m_p l² ω² − m_p g l cosθ`
    /// (J); conserved without force and damping.
    pub fn energy(&self, s: &State<T>) -> T {
        let (v, theta, omega) = (s[1], s[2], s[3]);
        let (m_c, m_p, l, g) = (self.cart_mass, self.pole_mass, self.pole_length, self.gravity);
        let half = T::lit(0.5);
        half * (m_c + m_p) * v * v + m_p * l * v * omega * theta.cos() + half * m_p * l * l * omega * omega
            - m_p * g * l * theta.cos()
    }

    /// Horizontal momentum `(m_c+m_p)v + m_p l ω cosθ` (kg·m/s); conserved
    /// without force, friction and damping.
    pub fn horizontal_momentum(&self, s: &State<T>) -> T {
        (self.cart_mass + self.pole_mass) * s[1] + self.pole_mass * self.pole_length * s[3] * s[2].cos()
    }

    /// Period (s) of small oscillations about θ = 0:
    /// `2π·sqrt(l·m_c / ((m_c+m_p)·g))`.
    pub fn small_oscillation_period(&self) -> T {
        T::two_pi() * (self.pole_length * self.cart_mass / ((self.cart_mass + self.pole_mass) * self.gravity)).sqrt()
    }
}

/// A discrete-time cart-pole simulator: parameters, step `dt` and RK4
/// sub-steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartPole<T> {
    params: CartPoleParams<T>,
    dt: T,
    substeps: u32,
}

impl<T: Real> CartPole<T> {
    /// A simulator with step `dt` (s, > 0) made of `substeps` (≥ 1) RK4 steps.
    pub fn new(params: CartPoleParams<T>, dt: T, substeps: u32) -> Result<Self> {
        let dt = positive(dt, "dt")?;
        if substeps == 0 {
            return Err(Error::InvalidArgument { argument: "substeps", expected: ">= 1" });
        }
        Ok(Self { params, dt, substeps })
    }

    /// The plant's parameters.
    pub fn params(&self) -> &CartPoleParams<T> {
        &self.params
    }
    /// The step length (s).
    pub fn dt(&self) -> T {
        self.dt
    }
    /// RK4 sub-steps per `dt`.
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// Advances `state` by `dt` under the constant `force`.
    ///
    /// Refuses non-finite inputs and reports a diverged integration as
    /// [`Error::NumericalFailure`] instead of returning NaN.
    ///
    /// ```
    /// use physalpaca::{State, dynamics::{CartPole, CartPoleParams}};
    /// let sim = CartPole::new(CartPoleParams::new(0.2, 1.0)?, 0.05, 1)?;
    /// let s = sim.step(&State::new(0.0, 0.0, 0.0, 0.0), 1.0)?;
    /// assert!(s[1] > 0.0); // pushed to the right, the cart moves right
    /// assert!(sim.step(&s, f64::NAN).is_err());
    /// # Ok::<(), physalpaca::Error>(())
    /// ```
    pub fn step(&self, state: &State<T>, force: T) -> Result<State<T>> {
        check_all_finite(state, "state")?;
        check_finite(force, "force")?;
        let next = self.step_unchecked(state, force);
        check_all_finite(&next, "next_state").map_err(|_| Error::NumericalFailure { during: "simulation step" })?;
        Ok(next)
    }

    /// Advances `state` by `dt` as [`Self::step`] does, and returns the new
    /// state together with a sensor's reading of it: i.i.d. Gaussian noise
    /// of standard deviation `noise_std` (≥ 0) on every component
    /// ([`crate::excitation::add_noise`]). Returns `(true, observed)`.
    ///
    /// ```
    /// use physalpaca::{State, dynamics::{CartPole, CartPoleParams}, excitation::Rng};
    /// let sim = CartPole::new(CartPoleParams::new(0.2, 1.0)?, 0.05, 4)?;
    /// let mut rng = Rng::new(7);
    /// let (next, seen) = sim.step_noisy(&State::new(0.0, 0.0, 0.1, 0.0), 1.0, 1e-2, &mut rng)?;
    /// assert_eq!(next, sim.step(&State::new(0.0, 0.0, 0.1, 0.0), 1.0)?);
    /// assert!((seen - next).amax() < 0.1 && seen != next);
    /// assert!(sim.step_noisy(&next, 0.0, -1.0, &mut rng).is_err());
    /// # Ok::<(), physalpaca::Error>(())
    /// ```
    pub fn step_noisy(
        &self,
        state: &State<T>,
        force: T,
        noise_std: T,
        rng: &mut crate::excitation::Rng,
    ) -> Result<(State<T>, State<T>)> {
        let noise_std = non_negative(noise_std, "noise_std")?;
        let next = self.step(state, force)?;
        Ok((next, crate::excitation::add_noise(&next, noise_std, rng)))
    }

    /// RK4 over `dt` without checks (inputs assumed finite).
    #[inline]
    fn step_unchecked(&self, state: &State<T>, force: T) -> State<T> {
        self.integrate(state, |_| force)
    }

    /// RK4 over `dt` under the force `force(t)`, `t ∈ [0, dt]` the time
    /// since the step began, without checks.
    #[inline]
    fn integrate(&self, state: &State<T>, force: impl Fn(T) -> T) -> State<T> {
        let h = self.dt / T::lit(f64::from(self.substeps));
        let half = T::lit(0.5);
        let sixth = h / T::lit(6.0);
        let p = &self.params;
        let mut s = *state;
        let mut t = T::zero();
        for _ in 0..self.substeps {
            let (f0, f_half, f1) = (force(t), force(t + half * h), force(t + h));
            let k1 = p.derivative(&s, f0);
            let k2 = p.derivative(&(s + k1 * (half * h)), f_half);
            let k3 = p.derivative(&(s + k2 * (half * h)), f_half);
            let k4 = p.derivative(&(s + k3 * h), f1);
            s += (k1 + (k2 + k3) * T::lit(2.0) + k4) * sixth;
            t += h;
        }
        s
    }

    /// Simulates from `state0` under `forces`, writing `forces.len() + 1`
    /// states (the first is `state0`) into `out`.
    ///
    /// `out` must have length `forces.len() + 1`. On error `out` may hold a
    /// partial rollout; the simulator itself holds no state.
    pub fn rollout(&self, state0: &State<T>, forces: &[T], out: &mut [State<T>]) -> Result<()> {
        if out.len() != forces.len() + 1 {
            return Err(Error::LengthMismatch { argument: "out", expected: forces.len() + 1, got: out.len() });
        }
        check_all_finite(state0, "state0")?;
        if !forces.iter().all(|f| f.finite()) {
            return Err(Error::NonFinite { argument: "forces" });
        }
        out[0] = *state0;
        for (k, &f) in forces.iter().enumerate() {
            let next = self.step_unchecked(&out[k], f);
            check_all_finite(&next, "next_state").map_err(|_| Error::NumericalFailure { during: "rollout" })?;
            out[k + 1] = next;
        }
        Ok(())
    }
}

/// A first-order actuator lag between the commanded force `u` and the
/// force `a` the cart feels: `τ ȧ = u − a`, solved exactly within each step
/// under a command held over the step (`a(t) = u + (a₀ − u) e^{−t/τ}`), and
/// integrated with the plant by RK4. An unmodelled effect for the
/// estimators, which see only `u`. `τ = 0` applies the command directly.
///
/// ```
/// use physalpaca::{State, dynamics::{CartPole, CartPoleParams, LaggedActuator}};
/// let sim = CartPole::new(CartPoleParams::new(0.2, 1.0)?, 0.05, 4)?;
/// let mut motor = LaggedActuator::new(0.1)?; // at rest: applies 0 N
/// let s = motor.step(&sim, &State::new(0.0, 0.0, 0.0, 0.0), 10.0)?;
/// assert!(motor.applied() > 3.9 && motor.applied() < 4.0); // 10·(1 − e^{−0.5})
/// assert!(s[1] < sim.step(&State::new(0.0, 0.0, 0.0, 0.0), 10.0)?[1]);
/// # Ok::<(), physalpaca::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaggedActuator<T> {
    tau: T,
    applied: T,
}

impl<T: Real> LaggedActuator<T> {
    /// An actuator with time constant `tau` (s, ≥ 0), at rest (applying 0 N).
    pub fn new(tau: T) -> Result<Self> {
        Ok(Self { tau: non_negative(tau, "tau")?, applied: T::zero() })
    }

    /// The time constant τ (s).
    pub fn tau(&self) -> T {
        self.tau
    }

    /// The force applied at the end of the last step (N).
    pub fn applied(&self) -> T {
        self.applied
    }

    /// Advances `state` by one step of `sim` under the command `command`,
    /// with the checks of [`CartPole::step`]. On error nothing changes.
    pub fn step(&mut self, sim: &CartPole<T>, state: &State<T>, command: T) -> Result<State<T>> {
        if self.tau == T::zero() {
            let next = sim.step(state, command)?;
            self.applied = command;
            return Ok(next);
        }
        check_all_finite(state, "state")?;
        check_finite(command, "command")?;
        let (a0, tau) = (self.applied, self.tau);
        let applied = |t: T| command + (a0 - command) * (-t / tau).exp();
        let next = sim.integrate(state, applied);
        check_all_finite(&next, "next_state").map_err(|_| Error::NumericalFailure { during: "simulation step" })?;
        self.applied = applied(sim.dt);
        Ok(next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn swing_params() -> [CartPoleParams<f64>; 4] {
        [
            CartPoleParams::new(0.1, 0.5).unwrap(),
            CartPoleParams::new(0.3, 1.0).unwrap(),
            CartPoleParams::new(0.5, 1.5).unwrap(),
            // Out of the training ranges: a light long pole on a heavier cart.
            CartPoleParams::new(0.05, 2.0).unwrap().with_cart_mass(1.5).unwrap(),
        ]
    }

    /// Large swings: near the top, and over the top.
    const SWINGS: [[f64; 4]; 3] = [[0.0, 0.0, 3.0, 0.0], [0.0, 0.5, 1.0, 4.0], [0.2, -1.0, -2.0, 7.0]];

    /// For every parameter set (with the given damping) and every large
    /// swing: the parameters and the 10 s unforced trajectory at dt = 0.005
    /// (2001 states, one RK4 sub-step).
    fn swings(damping: (f64, f64)) -> Vec<(CartPoleParams<f64>, Vec<State<f64>>)> {
        let mut out = Vec::new();
        for p in swing_params() {
            let p = p.with_damping(damping.0, damping.1).unwrap();
            let sim = CartPole::new(p, 0.005, 1).unwrap();
            for s0 in SWINGS {
                let mut traj = vec![State::from(s0); 2001];
                sim.rollout(&State::from(s0), &[0.0; 2000], &mut traj).unwrap();
                out.push((p, traj));
            }
        }
        out
    }

    /// The energy scale `max(|E₀|, m_p g l)`, since E itself may pass through 0.
    fn energy_scale(p: &CartPoleParams<f64>, e0: f64) -> f64 {
        e0.abs().max(p.pole_mass() * p.gravity() * p.pole_length())
    }

    #[test]
    fn energy_is_conserved_without_force_or_damping() {
        let mut worst: f64 = 0.0;
        for (p, traj) in swings((0.0, 0.0)) {
            let e0 = p.energy(&traj[0]);
            let scale = energy_scale(&p, e0);
            worst = traj.iter().fold(worst, |w, s| w.max((p.energy(s) - e0).abs() / scale));
        }
        eprintln!("energy: worst relative drift over 10 s at dt = 0.005: {worst:e}");
        assert!(worst < 1e-6, "relative energy drift {worst:e}");
    }

    #[test]
    fn damping_only_removes_energy() {
        for (p, traj) in swings((0.5, 0.02)) {
            let energy: Vec<f64> = traj.iter().map(|s| p.energy(s)).collect();
            let scale = energy_scale(&p, energy[0]);
            for w in energy.windows(2) {
                // Allow the undamped integration error step to step.
                assert!(w[1] <= w[0] + 1e-6 * scale, "energy rose from {} to {}", w[0], w[1]);
            }
            let (first, last) = (energy[0], energy[energy.len() - 1]);
            assert!(last < first - 1e-3 * scale, "damping removed no energy: {first} -> {last}");
        }
    }

    #[test]
    fn horizontal_momentum_is_conserved() {
        let mut worst: f64 = 0.0;
        for (p, traj) in swings((0.0, 0.0)) {
            let m0 = p.horizontal_momentum(&traj[0]);
            let scale = (p.pole_mass() * p.pole_length() * traj[0][3]).abs().max(1.0);
            worst = worst.max((p.horizontal_momentum(&traj[traj.len() - 1]) - m0).abs() / scale);
        }
        // The invariant is not linear in the state, so RK4 keeps it only to
        // its truncation error (measured: at most 3.5e-8 here).
        eprintln!("momentum: worst relative drift over 10 s at dt = 0.005: {worst:e}");
        assert!(worst < 1e-7, "momentum drift {worst:e}");
    }

    /// End point after 2 s from a 1 rad swing under a varying force.
    fn end_point(p: CartPoleParams<f64>, dt: f64, substeps: u32) -> State<f64> {
        let sim = CartPole::new(p, dt, substeps).unwrap();
        let mut s = State::new(0.0, 0.0, 1.0, 0.0);
        // Piecewise-constant force on a 0.04 s grid, identical for every dt.
        let steps = (2.0 / dt).round() as usize;
        let per_block = (0.04 / dt).round() as usize;
        for k in 0..steps {
            let block = (k / per_block) as f64;
            s = sim.step(&s, 3.0 * (0.9 * block).sin()).unwrap();
        }
        s
    }

    /// Least-squares slope of log(end-point error) over log(dt).
    fn convergence_slope(p: CartPoleParams<f64>) -> f64 {
        let reference = end_point(p, 0.005, 64);
        let dts: [f64; 4] = [0.04, 0.02, 0.01, 0.005];
        let pts: Vec<(f64, f64)> =
            dts.iter().map(|&dt| (dt.ln(), (end_point(p, dt, 1) - reference).norm().ln())).collect();
        let n = pts.len() as f64;
        let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
        pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>() / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>()
    }

    #[test]
    fn rk4_converges_with_fourth_order() {
        for (m_p, l) in [(0.4, 0.8), (0.2, 1.0), (0.3, 1.5)] {
            let p = CartPoleParams::new(m_p, l).unwrap().with_damping(0.3, 0.01).unwrap();
            let slope = convergence_slope(p);
            eprintln!("RK4 order: m_p={m_p}, l={l}: fitted slope {slope:.3}");
            assert!((3.5..=5.0).contains(&slope), "m_p={m_p}, l={l}: convergence slope {slope}");
        }
    }

    #[test]
    fn small_oscillations_have_the_linearized_period() {
        for p in swing_params() {
            let dt = 0.001;
            let sim = CartPole::new(p, dt, 1).unwrap();
            // Zero total momentum, so the cart does not drift; tiny amplitude.
            let mut s = State::new(0.0, 0.0, 1e-4, 0.0);
            let mut crossings = Vec::new();
            let mut t = 0.0;
            while crossings.len() < 11 {
                let next = sim.step(&s, 0.0).unwrap();
                if s[2] > 0.0 && next[2] <= 0.0 {
                    // Linear interpolation of the downward zero crossing.
                    crossings.push(t + dt * s[2] / (s[2] - next[2]));
                }
                s = next;
                t += dt;
            }
            let period = (crossings[10] - crossings[0]) / 10.0;
            let expected = p.small_oscillation_period();
            eprintln!("small oscillations: period {period:.5} s vs {expected:.5} s ({:+.2e})", period / expected - 1.0);
            assert!((period / expected - 1.0).abs() < 5e-3, "period {period} vs {expected}");
        }
    }

    #[test]
    fn refuses_non_physical_parameters() {
        assert!(CartPoleParams::new(0.0, 1.0).is_err());
        assert!(CartPoleParams::new(0.2, -1.0).is_err());
        assert!(CartPoleParams::new(f64::NAN, 1.0).is_err());
        assert!(CartPoleParams::new(0.2, f64::INFINITY).is_err());
        let p = CartPoleParams::new(0.2, 1.0).unwrap();
        assert_eq!(
            p.with_damping(-0.1, 0.0),
            Err(Error::InvalidArgument { argument: "cart_friction", expected: "finite and >= 0" })
        );
        assert!(p.with_damping(0.0, f64::NAN).is_err());
        assert!(p.with_cart_mass(0.0).is_err());
        assert!(p.with_gravity(-9.81).is_err());
        assert!(CartPole::new(p, 0.0, 1).is_err());
        assert!(CartPole::new(p, 0.05, 0).is_err());
    }

    #[test]
    fn refuses_non_finite_inputs() {
        let sim = CartPole::new(CartPoleParams::new(0.2, 1.0).unwrap(), 0.05, 1).unwrap();
        let s = State::new(0.0, 0.0, 0.1, 0.0);
        assert_eq!(sim.step(&s, f64::NAN), Err(Error::NonFinite { argument: "force" }));
        assert_eq!(
            sim.step(&State::new(0.0, f64::INFINITY, 0.0, 0.0), 0.0),
            Err(Error::NonFinite { argument: "state" })
        );
        let mut out = [State::zeros(); 3];
        assert!(matches!(sim.rollout(&s, &[0.0; 3], &mut out), Err(Error::LengthMismatch { .. })));
        assert_eq!(sim.rollout(&s, &[0.0, f64::NAN], &mut out), Err(Error::NonFinite { argument: "forces" }));
        // Finite but absurd: the integration overflows and says so.
        assert!(matches!(sim.step(&State::new(0.0, 0.0, 0.0, 1e200), 0.0), Err(Error::NumericalFailure { .. })));
    }

    #[test]
    fn rollout_matches_repeated_steps() {
        let sim = CartPole::new(CartPoleParams::new(0.2, 1.0).unwrap(), 0.05, 2).unwrap();
        let forces = [1.0, -2.0, 0.5, 3.0];
        let mut out = [State::zeros(); 5];
        let s0 = State::new(0.1, 0.0, 0.5, -0.2);
        sim.rollout(&s0, &forces, &mut out).unwrap();
        let mut s = s0;
        for (k, &f) in forces.iter().enumerate() {
            s = sim.step(&s, f).unwrap();
            assert_eq!(out[k + 1], s);
        }
    }

    /// A cart with a negligible pole (its reaction is below 1e-5 N here).
    fn bare_cart(coulomb: f64) -> CartPole<f64> {
        let p = CartPoleParams::new(1e-6, 1.0).unwrap().with_coulomb_friction(coulomb).unwrap();
        CartPole::new(p, 0.05, 4).unwrap()
    }

    #[test]
    fn coulomb_friction_decelerates_at_mu_over_m_and_then_holds_the_cart() {
        let sim = bare_cart(0.5);
        let mut s = State::new(0.0, 1.0, 0.0, 0.0);
        for k in 1..=60 {
            s = sim.step(&s, 0.0).unwrap();
            let t = f64::from(k) * 0.05;
            if t <= 1.9 {
                // v = v₀ − μ t / m_c while |v| ≫ v_μ.
                assert!((s[1] - (1.0 - 0.5 * t)).abs() < 1e-4, "t = {t}: v = {}", s[1]);
            }
        }
        assert!(s[1].abs() < 1e-6, "the cart should be at rest, v = {}", s[1]);
        // 1 m/s for 2 s at a constant deceleration: 1 m.
        assert!((s[0] - 1.0).abs() < 2e-3, "x = {}", s[0]);
        // Below the friction level a push only creeps, at the speed where the
        // smoothed friction balances it (v_μ·artanh(F/μ)); beyond it, the cart goes.
        let still = State::new(0.0, 0.0, 0.0, 0.0);
        let creep = (0..10).fold(still, |s, _| sim.step(&s, 0.4).unwrap())[1];
        assert!((creep / (COULOMB_SPEED * 0.8f64.atanh()) - 1.0).abs() < 0.05, "creep {creep}");
        let going = sim.step(&still, 1.5).unwrap()[1];
        assert!((going - 0.05).abs() < 4e-3, "going {going}");
        assert_eq!(
            CartPoleParams::new(0.2, 1.0).unwrap().with_coulomb_friction(-1.0),
            Err(Error::InvalidArgument { argument: "coulomb_friction", expected: "finite and >= 0" })
        );
    }

    #[test]
    fn coulomb_friction_only_removes_energy() {
        let p = CartPoleParams::new(0.3, 0.8).unwrap().with_coulomb_friction(0.8).unwrap();
        let sim = CartPole::new(p, 0.05, 8).unwrap();
        let mut s = State::new(0.0, 1.5, 2.5, 1.0);
        let mut e = p.energy(&s);
        for _ in 0..200 {
            s = sim.step(&s, 0.0).unwrap();
            let e1 = p.energy(&s);
            assert!(e1 <= e + 1e-9, "energy rose from {e} to {e1}");
            e = e1;
        }
        assert!(e < p.energy(&State::new(0.0, 1.5, 2.5, 1.0)) - 0.5);
    }

    #[test]
    fn lagged_actuator_follows_the_first_order_response() {
        // Under a constant command u on a bare cart: a(t) = u (1 − e^{−t/τ})
        // and v(t) = u (t − τ (1 − e^{−t/τ})) / m_c.
        let (tau, u) = (0.1, 4.0);
        let sim = bare_cart(0.0);
        let mut motor = LaggedActuator::new(tau).unwrap();
        let mut s = State::zeros();
        for k in 1..=20 {
            s = motor.step(&sim, &s, u).unwrap();
            let t = f64::from(k) * 0.05;
            let decay = (-t / tau).exp();
            assert!((motor.applied() - u * (1.0 - decay)).abs() < 1e-12);
            assert!((s[1] - u * (t - tau * (1.0 - decay))).abs() < 1e-5, "t = {t}: v = {}", s[1]);
        }
        // τ = 0 is the plain simulator, bit for bit.
        let mut direct = LaggedActuator::new(0.0).unwrap();
        let s0 = State::new(0.1, 0.2, 0.5, -0.3);
        assert_eq!(direct.step(&sim, &s0, 2.5).unwrap(), sim.step(&s0, 2.5).unwrap());
        assert_eq!(direct.applied().to_bits(), 2.5f64.to_bits());
        // Refusals leave the actuator unchanged.
        assert_eq!(
            LaggedActuator::new(-0.1),
            Err(Error::InvalidArgument { argument: "tau", expected: "finite and >= 0" })
        );
        let before = motor;
        assert_eq!(motor.step(&sim, &s, f64::NAN), Err(Error::NonFinite { argument: "command" }));
        assert_eq!(motor, before);
    }
}
