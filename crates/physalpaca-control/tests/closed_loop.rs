//! The closed loop in CI: a few short poles that the fixed controller (its
//! nominal guess is l = 1 m) cannot swing up, and that the adaptive
//! controllers swing up, balance, and keep up through a pole change.

use physalpaca::dynamics::CartPoleParams;
use physalpaca::estimator::Estimator;
use physalpaca::excitation::Rng;
use physalpaca::lsq::InverseLeastSquares;
use physalpaca::{OnlineEstimator, PretrainedForce, State};
use physalpaca_control::episode::{self, Coverage, Outcome, Scenario};
use physalpaca_control::{Bayesian, Config, Controller, Fixed, Force, Identifier, Mode, upright_error};

/// Short poles (before → after a change at 10 s of ≥ 30% in both).
const POLES: [((f64, f64), (f64, f64)); 3] =
    [((0.28, 0.57), (0.40, 0.40)), ((0.45, 0.62), (0.30, 0.42)), ((0.40, 0.55), (0.28, 0.75))];

fn scenario(i: usize) -> Scenario<f64> {
    let ((m, l), (m2, l2)) = POLES[i];
    Scenario::protocol(
        CartPoleParams::new(m, l).unwrap(),
        CartPoleParams::new(m2, l2).unwrap(),
        1e-3,
        State::new(0.0, 0.0, 0.05, 0.0),
    )
}

fn run<I: Identifier<f64>>(c: &mut Controller<f64, I>, i: usize) -> Outcome {
    c.reset();
    episode::run(c, &scenario(i), &mut Rng::new(i as u64), |s| {
        assert!(s.force.abs() <= 10.0, "force {} beyond the limit", s.force);
    })
    .unwrap()
}

#[test]
fn adaptive_controllers_succeed_where_the_fixed_one_fails() {
    let cfg = Config::default();
    let mut fixed = Controller::new(Fixed, cfg).unwrap();
    let mut detecting =
        Controller::new(Bayesian(Estimator::<f64, _, _, 16>::pretrained("adaptive").unwrap()), cfg).unwrap();
    let mut plain = Controller::new(Bayesian(Estimator::<f64, _, _>::pretrained("adaptive").unwrap()), cfg).unwrap();
    let mut ls = Controller::new(InverseLeastSquares::new(1.0, 9.81, 0.05).unwrap(), cfg).unwrap();
    let force = |name| Controller::new(Force(PretrainedForce::<f64, 16>::by_name(name).unwrap()), cfg).unwrap();
    let (mut physics, mut learned) = (force("force-physics"), force("force-learned"));
    for i in 0..POLES.len() {
        let f = run(&mut fixed, i);
        assert!(!f.success, "pole {i}: the fixed controller was expected to fail: {f:?}");
        for (name, o) in [
            ("K = 16", run(&mut detecting, i)),
            ("K = 1", run(&mut plain, i)),
            ("inverse-ls", run(&mut ls, i)),
            ("force-physics K = 16", run(&mut physics, i)),
            ("force-learned K = 16", run(&mut learned, i)),
        ] {
            assert!(o.success, "pole {i}, {name}: {o:?}");
            let up = o.time_to_upright.expect("up before the change");
            assert!(up < 8.0, "pole {i}, {name}: upright only at {up} s");
            assert!(o.force_rms > 0.5 && o.force_rms < 10.0, "pole {i}, {name}: force RMS {}", o.force_rms);
            assert_eq!(o.refused, 0, "pole {i}, {name}: refused transitions");
        }
    }
}

#[test]
fn balance_holds_near_upright_and_saturates() {
    let cfg = Config::default();
    let plant = physalpaca::dynamics::CartPole::new(CartPoleParams::new(0.3, 1.0).unwrap(), 0.05, 4).unwrap();
    let mut c = Controller::new(Fixed, cfg).unwrap();
    let mut s = State::new(0.0, 0.0, core::f64::consts::PI + 0.15, 0.0);
    for _ in 0..200 {
        let f = c.act(&s).unwrap();
        assert_eq!(c.mode(), Mode::Balance);
        assert!(f.abs() <= 10.0);
        let next = plant.step(&s, f).unwrap();
        c.observe(&s, f, &next).unwrap();
        s = next;
    }
    assert!(upright_error(s[2]).abs() < 1e-3 && s[0].abs() < 0.05, "not settled: {s}");
    // Far from upright: swing-up, and the force saturates at the limit.
    let cfg = cfg.with_force_limit(2.0).unwrap();
    let mut c = Controller::new(Fixed, cfg).unwrap();
    assert!((c.act(&State::new(0.0, 0.0, 0.0, 0.0)).unwrap().abs() - 2.0).abs() < 1e-12, "not saturated");
    assert_eq!(c.mode(), Mode::SwingUp);
}

#[test]
fn hysteresis_between_swing_up_and_balance() {
    let mut c = Controller::new(Fixed, Config::default()).unwrap();
    let pi = core::f64::consts::PI;
    c.act(&State::new(0.0, 0.0, pi + 0.6, 0.0)).unwrap();
    assert_eq!(c.mode(), Mode::SwingUp, "0.6 rad is outside the entry angle");
    c.act(&State::new(0.0, 0.0, pi + 0.3, 0.0)).unwrap();
    assert_eq!(c.mode(), Mode::Balance);
    c.act(&State::new(0.0, 0.0, pi + 0.6, 0.0)).unwrap();
    assert_eq!(c.mode(), Mode::Balance, "0.6 rad is inside the exit angle");
    c.act(&State::new(0.0, 0.0, pi - 1.0, 0.0)).unwrap();
    assert_eq!(c.mode(), Mode::SwingUp);
    // Upright after whole turns counts too.
    c.act(&State::new(0.0, 0.0, pi + 4.0 * pi + 0.1, 0.0)).unwrap();
    assert_eq!(c.mode(), Mode::Balance);
}

#[test]
fn refused_input_changes_nothing() {
    let mut c =
        Controller::new(Bayesian(Estimator::<f64, _, _, 4>::pretrained("adaptive").unwrap()), Config::default())
            .unwrap();
    let s = State::new(0.0, 0.0, 0.1, 0.0);
    c.act(&s).unwrap();
    let before = (c.mode(), c.estimate(), c.gain(), c.redesigns());
    assert!(c.act(&State::new(0.0, f64::NAN, 0.1, 0.0)).is_err());
    assert!(c.observe(&s, f64::INFINITY, &s).is_err());
    assert!(c.observe(&s, 0.0, &State::new(f64::NAN, 0.0, 0.0, 0.0)).is_err());
    assert_eq!(before, (c.mode(), c.estimate(), c.gain(), c.redesigns()));
    assert_eq!(c.identifier().0.count(), 0);
    assert!(Config::<f64>::default().with_force_limit(0.0).is_err());
    let bad = Config { exit_angle: 0.1, ..Config::<f64>::default() };
    assert_eq!(
        Controller::new(Fixed, bad).err(),
        Some(physalpaca::Error::InvalidArgument { argument: "exit_angle", expected: "finite and > enter_angle" })
    );
}

#[test]
fn gains_follow_the_estimate_and_are_cautious_when_it_is_wide() {
    let cfg = Config::default();
    let mut c = Controller::new(Bayesian(Estimator::<f64, _, _>::pretrained("adaptive").unwrap()), cfg).unwrap();
    // At the prior the design is over a wide box.
    let prior = c.design_estimate();
    assert!(prior.pole_mass_std > 0.05, "{prior:?}");
    let plant = physalpaca::dynamics::CartPole::new(CartPoleParams::new(0.15, 0.6).unwrap(), 0.05, 4).unwrap();
    let mut s = State::new(0.0, 0.0, 0.05, 0.0);
    for _ in 0..100 {
        let f = c.act(&s).unwrap();
        let next = plant.step(&s, f).unwrap();
        c.observe(&s, f, &next).unwrap();
        s = next;
    }
    assert!(c.redesigns() >= 1);
    let d = c.design_estimate();
    assert!((d.pole_mass - 0.15).abs() < 0.05 && (d.pole_length - 0.6).abs() < 0.15, "{d:?}");
    // The gain differs from the nominal design (l = 1 m): a shorter pole needs less angle gain.
    let nominal = Controller::new(Fixed, cfg).unwrap().gain();
    assert!((c.gain() - nominal).amax() > 0.05 * nominal.amax(), "{} vs {}", c.gain(), nominal);
}

/// An identifier that reports what the test sets.
struct Stub(physalpaca::physical::PhysicalEstimate<f64>);

impl Identifier<f64> for Stub {
    #[allow(clippy::unnecessary_literal_bound)] // the trait's signature
    fn name(&self) -> &str {
        "stub"
    }
    fn observe(&mut self, _: &State<f64>, _: f64, _: &State<f64>) -> physalpaca::Result<bool> {
        Ok(false)
    }
    fn estimate(&self) -> Option<physalpaca::physical::PhysicalEstimate<f64>> {
        Some(self.0)
    }
    fn reset(&mut self) {}
}

/// A belief with median `(m, l)` and 90% half-widths `(hm, hl)`; its mean is
/// `(m, l)` shifted by `shift` and its std `std` (a run-length mixture's
/// mean and moment-matched std can sit far from its median and interval).
fn belief(
    m: f64,
    l: f64,
    hm: f64,
    hl: f64,
    shift: (f64, f64),
    std: (f64, f64),
) -> physalpaca::physical::PhysicalEstimate<f64> {
    physalpaca::physical::PhysicalEstimate {
        pole_mass: m + shift.0,
        pole_length: l + shift.1,
        pole_mass_std: std.0,
        pole_length_std: std.1,
        pole_mass_interval: (m - hm, m + hm),
        pole_length_interval: (l - hl, l + hl),
        pole_mass_median: m,
        pole_length_median: l,
    }
}

#[test]
fn the_design_reads_the_median_and_the_interval_not_the_mean_and_std() {
    use physalpaca::physical::Z90;
    let cfg = Config::default();
    let gain = |e| Controller::new(Stub(e), cfg).unwrap().gain();
    // A K = 1 belief: mean = median, interval = mean ± 1.645 sd.
    let single = gain(belief(0.25, 0.7, Z90 * 0.01, Z90 * 0.02, (0.0, 0.0), (0.01, 0.02)));
    // A mixture with the same median and interval, its mean pulled toward
    // the prior and its std five times the interval's: the same gain.
    let mixture = gain(belief(0.25, 0.7, Z90 * 0.01, Z90 * 0.02, (0.05, 0.3), (0.05, 0.1)));
    assert_eq!(single, mixture);
    // What the mean and std alone would have designed for differs.
    let by_moments = gain(belief(0.30, 1.0, Z90 * 0.05, Z90 * 0.1, (0.0, 0.0), (0.05, 0.1)));
    assert!((by_moments - single).amax() > 0.02 * single.amax(), "{by_moments} vs {single}");
    // The box matters: a 10% interval designs another (cautious) gain than
    // a point at the same median, which is the plain LQR design.
    let point = gain(belief(0.3, 1.0, 0.0, 0.0, (0.05, 0.3), (0.05, 0.1)));
    let boxed = gain(belief(0.3, 1.0, 0.03, 0.1, (0.0, 0.0), (0.0, 0.0)));
    assert!((boxed - point).amax() > 0.01 * point.amax(), "{boxed} vs {point}");
    let plain = |hm, hl| {
        Controller::new(Stub(belief(0.3, 1.0, hm, hl, (0.0, 0.0), (0.0, 0.0))), Config { cautious: false, ..cfg })
            .unwrap()
            .gain()
    };
    assert_eq!(point, plain(0.0, 0.0));
    assert_eq!(plain(0.03, 0.1), point);
}

#[test]
fn a_redesign_is_due_when_the_median_leaves_the_interval_or_it_narrows() {
    let cfg = Config::default();
    let s = State::new(0.0, 0.0, 3.1, 0.0);
    let mut c = Controller::new(Stub(belief(0.25, 0.7, 0.02, 0.05, (0.0, 0.0), (0.0, 0.0))), cfg).unwrap();
    let step = |c: &mut Controller<f64, Stub>, e| {
        c.identifier_mut().0 = e;
        c.observe(&s, 0.0, &s).unwrap()
    };
    // The mean and std move a lot, the median and interval do not: no redesign.
    assert!(!step(&mut c, belief(0.25, 0.7, 0.02, 0.05, (0.1, 0.5), (0.3, 0.9))));
    // The median moves within the half-width (0.02 kg > 2% of 0.25): none.
    assert!(!step(&mut c, belief(0.265, 0.7, 0.02, 0.05, (0.0, 0.0), (0.0, 0.0))));
    // ... and past it: due.
    assert!(step(&mut c, belief(0.275, 0.7, 0.02, 0.05, (0.0, 0.0), (0.0, 0.0))));
    assert!((c.design_estimate().pole_mass_median - 0.275).abs() < 1e-15);
    // The interval of l narrows to less than half its width: due.
    assert!(!step(&mut c, belief(0.275, 0.7, 0.02, 0.03, (0.0, 0.0), (0.0, 0.0))));
    assert!(step(&mut c, belief(0.275, 0.7, 0.02, 0.02, (0.0, 0.0), (0.0, 0.0))));
    assert_eq!(c.redesigns(), 2);
}

/// The closed-loop check of the intervals (`episode::Coverage`): the
/// force-space block, whose physics is exact, keeps the truth inside its
/// 90% intervals through most of the balancing before the change on the
/// short poles; a point estimate has no interval to check.
#[test]
fn force_space_intervals_hold_the_pole_while_balancing() {
    let cfg = Config::default();
    let mut physics =
        Controller::new(Force(PretrainedForce::<f64, 1>::by_name("force-physics").unwrap()), cfg).unwrap();
    let mut ls = Controller::new(InverseLeastSquares::new(1.0, 9.81, 0.05).unwrap(), cfg).unwrap();
    let (mut cov, mut point) = (Coverage::default(), Coverage::default());
    for i in 0..POLES.len() {
        let sc = scenario(i);
        physics.reset();
        episode::run(&mut physics, &sc, &mut Rng::new(i as u64), |s| cov.add(s, sc.change_step)).unwrap();
        ls.reset();
        episode::run(&mut ls, &sc, &mut Rng::new(i as u64), |s| point.add(s, sc.change_step)).unwrap();
    }
    // About 170 balancing steps per pole before the change at 10 s.
    assert!(cov.steps[0] > 300 && cov.steps[1] > 300, "{cov:?}");
    let (m, l) = cov.fractions(false).unwrap();
    assert!(m >= 0.8 && l >= 0.8, "before the change: m_p {m}, l {l} ({cov:?})");
    assert!(cov.has_width && !point.has_width, "{point:?}");
}
