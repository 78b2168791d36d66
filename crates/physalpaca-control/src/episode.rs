//! One closed-loop run of the benchmark (`docs/control.md`): a simulated
//! cart-pole, a sensor with Gaussian noise, a controller, and the metrics,
//! computed on the fly (nothing is stored, nothing allocates).
//!
//! Each step the controller acts on the *measured* state, the plant moves,
//! and the controller observes the measured transition. The pole may change
//! at a given step. Success means `|wrap(θ − π)| < success_angle` at every
//! step of the last `success_window` seconds (true state).

use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::excitation::{Rng, add_noise};
use physalpaca::{Real, Result, State};

use crate::controller::{Controller, Mode};
use crate::identify::Identifier;
use crate::upright_error;

/// What a run simulates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scenario<T> {
    /// The plant before the change.
    pub before: CartPoleParams<T>,
    /// The plant from step `change_step` on.
    pub after: CartPoleParams<T>,
    /// The step at which the pole changes (`steps` or more: never).
    pub change_step: u32,
    /// Steps of the run.
    pub steps: u32,
    /// Step length (s).
    pub dt: T,
    /// RK4 sub-steps per step.
    pub substeps: u32,
    /// Sensor noise σ on every component.
    pub noise_std: T,
    /// The true initial state.
    pub initial: State<T>,
    /// `|φ|` below which the pole counts as up (rad).
    pub success_angle: T,
    /// Length of the final window that must be up (s).
    pub success_window: T,
}

impl<T: Real> Scenario<T> {
    /// The protocol for a pole change `before → after`: 20 s at
    /// dt = 0.05 (400 steps, 4 RK4 sub-steps), change at 10 s, success
    /// `|θ − π| < 0.2` rad over the last 5 s.
    pub fn protocol(before: CartPoleParams<T>, after: CartPoleParams<T>, noise_std: T, initial: State<T>) -> Self {
        Self {
            before,
            after,
            change_step: 200,
            steps: 400,
            dt: T::lit(0.05),
            substeps: 4,
            noise_std,
            initial,
            success_angle: T::lit(0.2),
            success_window: T::lit(5.0),
        }
    }
}

/// One step of a run, for traces and figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample<T> {
    /// Step index (time `k·dt`).
    pub step: u32,
    /// The true state at the start of the step.
    pub state: State<T>,
    /// The force applied over the step.
    pub force: T,
    /// The mode that chose it.
    pub mode: Mode,
    /// The controller's estimate after observing the step.
    pub estimate: physalpaca::physical::PhysicalEstimate<T>,
    /// Whether the gains were recomputed after observing the step.
    pub redesigned: bool,
    /// Whether the identifier reported a change onset on this step.
    pub change_detected: bool,
    /// The true parameters during the step.
    pub params: CartPoleParams<T>,
}

/// The metrics of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Up over the whole final window.
    pub success: bool,
    /// The first time (s) from which the pole stays up until the change
    /// (`None`: not up at the change).
    pub time_to_upright: Option<f64>,
    /// How long after the change (s) the pole is up for good (0: it never
    /// fell; `None`: not up at the end).
    pub recovery: Option<f64>,
    /// Root mean square of the force over the run (N).
    pub force_rms: f64,
    /// Transitions the identifier refused (the run goes on without them).
    pub refused: u32,
    /// Gain recomputations during the run.
    pub redesigns: u64,
    /// Change-detection onsets before the change (false alarms).
    pub alarms_before: u32,
    /// Change-detection onsets from the change on.
    pub alarms_after: u32,
}

/// Runs `scenario` with `controller` from its current state (call
/// [`Controller::reset`] first for a fresh start), drawing sensor noise
/// from `rng`, and calls `trace` once per step.
///
/// Errors only if the simulation itself fails; a refused observation is
/// counted in [`Outcome::refused`].
pub fn run<T: Real, I: Identifier<T>>(
    controller: &mut Controller<T, I>,
    scenario: &Scenario<T>,
    rng: &mut Rng,
    mut trace: impl FnMut(&Sample<T>),
) -> Result<Outcome> {
    let sc = scenario;
    let plants = [CartPole::new(sc.before, sc.dt, sc.substeps)?, CartPole::new(sc.after, sc.dt, sc.substeps)?];
    let dt = sc.dt.widen();
    let window_start = sc.steps.saturating_sub(nalgebra::ComplexField::round(sc.success_window.widen() / dt) as u32);
    let mut state = sc.initial;
    let mut measured = add_noise(&state, sc.noise_std, rng);
    // The last step (state index) at which the pole was down, before the
    // change and overall.
    let mut last_down_before: Option<u32> = None;
    let mut last_down: Option<u32> = None;
    let mut force_sq = 0.0;
    let mut refused = 0;
    let (mut alarms_before, mut alarms_after) = (0, 0);
    let redesigns0 = controller.redesigns();
    let is_down = |s: &State<T>| !(upright_error(s[2]).abs() < sc.success_angle);
    for k in 0..sc.steps {
        if is_down(&state) {
            last_down = Some(k);
            if k <= sc.change_step {
                last_down_before = Some(k);
            }
        }
        let plant = &plants[usize::from(k >= sc.change_step)];
        let force = controller.act(&measured).unwrap_or_else(|_| T::zero());
        let mode = controller.mode();
        let next = plant.step(&state, force)?;
        let next_measured = add_noise(&next, sc.noise_std, rng);
        let (redesigned, refused_now) =
            if let Ok(r) = controller.observe(&measured, force, &next_measured) { (r, false) } else { (false, true) };
        refused += u32::from(refused_now);
        if controller.change_detected() && !refused_now {
            if k < sc.change_step {
                alarms_before += 1;
            } else {
                alarms_after += 1;
            }
        }
        trace(&Sample {
            step: k,
            state,
            force,
            mode,
            estimate: controller.estimate(),
            redesigned,
            change_detected: controller.change_detected() && !refused_now,
            params: *plant.params(),
        });
        force_sq += force.widen() * force.widen();
        state = next;
        measured = next_measured;
    }
    if is_down(&state) {
        last_down = Some(sc.steps);
        if sc.steps <= sc.change_step {
            last_down_before = Some(sc.steps);
        }
    }
    let success = last_down.is_none_or(|k| k < window_start);
    let up_at_change = last_down_before.is_none_or(|k| k < sc.change_step);
    let time_to_upright = up_at_change.then(|| last_down_before.map_or(0.0, |k| f64::from(k + 1) * dt));
    let recovery = (last_down != Some(sc.steps))
        .then(|| last_down.map_or(0.0, |k| f64::from(k.saturating_add(1).saturating_sub(sc.change_step)) * dt));
    Ok(Outcome {
        success,
        time_to_upright,
        recovery,
        force_rms: nalgebra::ComplexField::sqrt(force_sq / f64::from(sc.steps.max(1))),
        refused,
        redesigns: controller.redesigns() - redesigns0,
        alarms_before,
        alarms_after,
    })
}

/// How often the true pole lies inside the estimate's 90% intervals over
/// the steps a run spent balancing, counted apart before and after the
/// pole change: the closed-loop check of the intervals (`docs/control.md`,
/// "Interval coverage while balancing"). Feed it every [`Sample`] of one or
/// more runs (the `trace` callback of [`run`]); swing-up steps are skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Coverage {
    /// Balancing steps, `[before, after]` the change.
    pub steps: [u64; 2],
    /// Of those, the steps with the true `m_p` inside its interval.
    pub pole_mass: [u64; 2],
    /// Of those, the steps with the true `l` inside its interval.
    pub pole_length: [u64; 2],
    /// Whether any counted interval had a width (a point estimate has
    /// none, and its "coverage" says nothing).
    pub has_width: bool,
}

impl Coverage {
    /// Counts one step of a run whose pole changes at `change_step`.
    pub fn add<T: Real>(&mut self, s: &Sample<T>, change_step: u32) {
        if s.mode != Mode::Balance {
            return;
        }
        let e = &s.estimate;
        let inside = |x: T, (lo, hi): (T, T)| u64::from(lo <= x && x <= hi);
        let h = usize::from(s.step >= change_step);
        self.steps[h] += 1;
        self.pole_mass[h] += inside(s.params.pole_mass(), e.pole_mass_interval);
        self.pole_length[h] += inside(s.params.pole_length(), e.pole_length_interval);
        self.has_width |=
            e.pole_mass_interval.0 < e.pole_mass_interval.1 || e.pole_length_interval.0 < e.pole_length_interval.1;
    }

    /// The fractions `(m_p, l)` of the balancing steps before (`after =
    /// false`) or after the change with the truth inside, or `None` where no
    /// step was counted.
    #[must_use]
    pub fn fractions(&self, after: bool) -> Option<(f64, f64)> {
        let h = usize::from(after);
        let n = self.steps[h];
        (n > 0).then(|| (self.pole_mass[h] as f64 / n as f64, self.pole_length[h] as f64 / n as f64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use physalpaca::physical::PhysicalEstimate;

    fn sample(step: u32, mode: Mode, mass: (f64, f64), length: (f64, f64)) -> Sample<f64> {
        let (m, l) = (0.5 * (mass.0 + mass.1), 0.5 * (length.0 + length.1));
        Sample {
            step,
            state: State::new(0.0, 0.0, core::f64::consts::PI, 0.0),
            force: 0.0,
            mode,
            estimate: PhysicalEstimate {
                pole_mass: m,
                pole_length: l,
                pole_mass_std: 0.0,
                pole_length_std: 0.0,
                pole_mass_interval: mass,
                pole_length_interval: length,
                pole_mass_median: m,
                pole_length_median: l,
            },
            redesigned: false,
            change_detected: false,
            params: CartPoleParams::new(0.3, 0.8).unwrap(),
        }
    }

    #[test]
    fn coverage_counts_balancing_steps_apart_before_and_after_the_change() {
        let mut c = Coverage::default();
        // Swing-up steps are not counted, inside or not.
        c.add(&sample(0, Mode::SwingUp, (0.2, 0.4), (0.7, 0.9)), 10);
        c.add(&sample(1, Mode::SwingUp, (0.4, 0.5), (0.9, 1.0)), 10);
        assert_eq!(c, Coverage::default());
        // Before the change: both inside; m_p outside; l outside; the
        // bounds themselves count as inside.
        c.add(&sample(2, Mode::Balance, (0.2, 0.4), (0.7, 0.9)), 10);
        c.add(&sample(3, Mode::Balance, (0.31, 0.4), (0.7, 0.9)), 10);
        c.add(&sample(4, Mode::Balance, (0.2, 0.4), (0.81, 0.9)), 10);
        c.add(&sample(5, Mode::Balance, (0.3, 0.3), (0.8, 0.8)), 10);
        // From the change step on: one step, l inside only.
        c.add(&sample(10, Mode::Balance, (0.1, 0.2), (0.5, 1.5)), 10);
        assert_eq!(c.steps, [4, 1]);
        assert_eq!(c.pole_mass, [3, 0]);
        assert_eq!(c.pole_length, [3, 1]);
        assert!(c.has_width);
        assert_eq!(c.fractions(false), Some((0.75, 0.75)));
        assert_eq!(c.fractions(true), Some((0.0, 1.0)));
        // A point estimate has no width.
        let mut p = Coverage::default();
        p.add(&sample(2, Mode::Balance, (0.3, 0.3), (0.8, 0.8)), 10);
        assert!(!p.has_width);
        assert_eq!(Coverage::default().fractions(false), None);
    }
}
