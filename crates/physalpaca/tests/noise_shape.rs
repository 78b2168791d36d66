//! The state-dependent noise (`docs/design.md#noise-shape`): the
//! interpolation of the gains, the posterior fed a per-step noise, the
//! estimator's use of its shape, and refusals that change nothing.

use nalgebra::{Matrix4, SMatrix, Vector4};
use physalpaca::changepoint::{ChangeConfig, RunLengthPosterior};
use physalpaca::estimator::{Estimator, shaped_noise};
use physalpaca::posterior::{NoiseModel, Posterior};
use physalpaca::simd::KernelPath;
use physalpaca::weights::NoiseShape;
use physalpaca::{OnlineEstimator, State};

const KNOTS: [f64; 8] = [0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0];

fn shape() -> NoiseShape {
    let rising = [0.0, 0.2, 0.8, 1.5, 2.5, 3.5, 4.5, 5.0];
    NoiseShape { knots: KNOTS, log_gain: [[0.1; 8], rising, [-0.2; 8], rising.map(|g| 0.5 * g)] }
}

fn sigma() -> Matrix4<f64> {
    let a = Matrix4::new(2.0, 0.3, 0.1, 0.0, 0.0, 1.5, 0.2, 0.1, 0.0, 0.0, 1.0, 0.3, 0.0, 0.0, 0.0, 3.0);
    a * a.transpose() * 1e-6
}

#[test]
fn gains_interpolate_in_log_between_the_knots_and_stay_flat_beyond() {
    let s = shape();
    let n = sigma();
    let gain = |omega: f64, i: usize| shaped_noise(&s, &n, omega)[(i, i)] / n[(i, i)];
    // At a knot, the knot's gain; halfway, the geometric mean; |ω| counts.
    for (j, &k) in KNOTS.iter().enumerate() {
        assert!((gain(k, 1) / s.log_gain[1][j].exp() - 1.0).abs() < 1e-12, "knot {k}");
        assert!((gain(-k, 1) / s.log_gain[1][j].exp() - 1.0).abs() < 1e-12, "knot -{k}");
    }
    let mid = (0.5 * (s.log_gain[1][2] + s.log_gain[1][3])).exp();
    assert!((gain(5.0, 1) / mid - 1.0).abs() < 1e-12);
    assert!((gain(40.0, 1) / s.log_gain[1][7].exp() - 1.0).abs() < 1e-12);
    assert!((gain(3.0, 0) / 0.1f64.exp() - 1.0).abs() < 1e-12 && (gain(3.0, 2) / (-0.2f64).exp() - 1.0).abs() < 1e-12);
    // D Σ D: the correlations of Σ_ε are kept.
    let m = shaped_noise(&s, &n, 9.0);
    for r in 0..4 {
        for c in 0..4 {
            let corr = |x: &Matrix4<f64>| x[(r, c)] / (x[(r, r)] * x[(c, c)]).sqrt();
            assert!((corr(&m) - corr(&n)).abs() < 1e-12, "({r}, {c})");
        }
    }
}

/// A stream of (Φ, b, y) from a fixed θ, for the posterior tests.
fn stream(n: usize) -> Vec<(SMatrix<f64, 4, 6>, Vector4<f64>, Vector4<f64>)> {
    let mut rng = physalpaca::excitation::Rng::new(11);
    let theta = SMatrix::<f64, 6, 1>::from_fn(|i, _| 0.1 * i as f64 - 0.2);
    (0..n)
        .map(|_| {
            let phi = SMatrix::<f64, 4, 6>::from_fn(|_, _| rng.uniform_in(-1.0, 1.0));
            let b = Vector4::from_fn(|_, _| rng.uniform_in(-0.1, 0.1));
            let y = phi * theta + b + Vector4::from_fn(|_, _| 1e-3 * rng.normal());
            (phi, b, y)
        })
        .collect()
}

#[test]
fn a_per_step_noise_is_the_same_as_a_prior_with_that_noise() {
    for noise_model in [NoiseModel::Known, NoiseModel::scaled()] {
        for path in KernelPath::supported() {
            let build = |noise: Matrix4<f64>| {
                let prior = Posterior::<f64, 6>::new(
                    SMatrix::<f64, 6, 1>::zeros(),
                    SMatrix::<f64, 6, 6>::identity() * 0.5,
                    noise,
                )
                .unwrap()
                .with_noise_model(noise_model)
                .unwrap();
                RunLengthPosterior::<f64, 6, 4>::new(prior, ChangeConfig::default()).unwrap()
            };
            let (base, big) = (sigma(), sigma() * 4.0);
            let mut given = build(base);
            let mut stated = build(big);
            for (phi, b, y) in stream(60) {
                let p1 = given.predict_with_noise_on(path, &phi, &b, &big).unwrap();
                let p2 = stated.predict_on(path, &phi, &b).unwrap();
                assert_eq!(p1, p2);
                let s1 = given.update_with_noise_on(path, &phi, &b, &y, &big).unwrap();
                let s2 = stated.update_on(path, &phi, &b, &y).unwrap();
                assert_eq!(s1, s2, "{noise_model:?} on {path:?}");
            }
            // A bad noise is refused and changes nothing.
            let (phi, b, y) = stream(1)[0];
            let before = given;
            let mut nan = big;
            nan[(2, 2)] = f64::NAN;
            let err = given.update_with_noise_on(path, &phi, &b, &y, &nan).unwrap_err();
            assert!(err.to_string().contains("noise"), "{err}");
            let err = given.update_with_noise_on(path, &phi, &b, &y, &(-big)).unwrap_err();
            assert!(err.to_string().contains("noise"), "{err}");
            assert!(given.predict_with_noise_on(path, &phi, &b, &(-big)).is_err());
            assert_eq!(given, before);
        }
    }
}

#[test]
fn the_estimator_adds_the_shaped_noise_to_its_prediction() {
    let mut plain = Estimator::<f64, _, _>::pretrained("adaptive").unwrap();
    plain.set_noise_model(NoiseModel::Known).unwrap();
    plain.set_noise_shape(None).unwrap();
    let mut shaped = plain.clone();
    shaped.set_noise_shape(Some(shape())).unwrap();
    assert_eq!(shaped.noise_shape(), Some(shape()));
    let sigma = *plain.noise_cov();
    for omega in [0.0, 3.0, -7.5, 20.0] {
        let s = State::new(0.1, -0.4, 0.6, omega);
        let (p, q) = (plain.predict(&s, 2.0).unwrap(), shaped.predict(&s, 2.0).unwrap());
        assert_eq!(p.mean, q.mean);
        let added = shaped_noise(&shape(), &sigma, omega) - sigma;
        let diff = (q.cov - p.cov - added).abs().max();
        assert!(diff <= 1e-12 * q.cov.abs().max(), "ω = {omega}: {diff:e}");
    }
    // A zero shape is Σ_ε itself, bit for bit, over a run.
    let mut zero = plain.clone();
    zero.set_noise_shape(Some(NoiseShape { knots: KNOTS, log_gain: [[0.0; 8]; 4] })).unwrap();
    let params = physalpaca::dynamics::CartPoleParams::new(0.3, 0.8).unwrap();
    let plant = physalpaca::dynamics::CartPole::new(params, 0.05, 4).unwrap();
    let mut x = State::new(0.0, 0.0, 0.4, 0.0);
    for k in 0..40 {
        let u = 4.0 * (0.3 * f64::from(k)).sin();
        let next = plant.step(&x, u).unwrap();
        assert_eq!(plain.update(&x, u, &next).unwrap(), zero.update(&x, u, &next).unwrap());
        shaped.update(&x, u, &next).unwrap();
        x = next;
    }
    // A refused shape leaves the shape and the belief as they were.
    let before = shaped.clone();
    let mut bad = shape();
    bad.knots[3] = bad.knots[2];
    let err = shaped.set_noise_shape(Some(bad)).unwrap_err();
    assert!(err.to_string().contains("noise_shape"), "{err}");
    assert_eq!(shaped.noise_shape(), before.noise_shape());
    let belief = |e: &Estimator<f64, &'static [f32], &'static str>| {
        let p = e.dim();
        let (mut mean, mut cov) = (vec![0.0; p], vec![0.0; p * p]);
        e.posterior_into(&mut mean, &mut cov).unwrap();
        (mean, cov, e.count())
    };
    assert_eq!(belief(&shaped), belief(&before));
}

#[test]
fn the_nominal_estimator_takes_no_shape() {
    let mut est = physalpaca::nominal_estimator::NominalEstimator::<f64>::standard().unwrap();
    assert_eq!(est.noise_shape(), None);
    est.set_noise_shape(None).unwrap();
    let err = est.set_noise_shape(Some(shape())).unwrap_err();
    assert!(err.to_string().contains("noise_shape"), "{err}");
}
