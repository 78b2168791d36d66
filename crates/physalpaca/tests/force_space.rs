//! The force-space estimator: recovery, the noise default against data,
//! the posterior against the batch conjugate formula, the D = 2 Student-t
//! against its closed form, the errors-in-variables correction, change
//! detection, the read-out under mass on the cart, and refusals.

use nalgebra::{Matrix2, SMatrix, SVector};
use physalpaca::changepoint::ChangeConfig;
use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::excitation::{MultiSine, Rng, random_state};
use physalpaca::force_space::{CART_WINDOW, FORCE_NOISE_COV, ForceSpaceEstimator, PoleRow, Smoothing};
use physalpaca::nominal::NominalModel;
use physalpaca::posterior::NoiseModel;
use physalpaca::{ForceEstimator, State};

/// Observed transitions `(seen_k, F_k, seen_{k+1})` of `steps` steps of
/// `params` under a random multisine, each state observed with noise `sigma`.
fn rollout(params: CartPoleParams<f64>, steps: usize, sigma: f64, rng: &mut Rng) -> Vec<(State<f64>, f64, State<f64>)> {
    let plant = CartPole::new(params, 0.05, 4).unwrap();
    let force = MultiSine::standard(rng);
    let mut s: State<f64> = random_state(rng);
    let mut seen = s + State::from_fn(|_, _| sigma * rng.normal());
    let mut out = Vec::with_capacity(steps);
    for k in 0..steps {
        let f = force.at(k as f64 * 0.05);
        let (next, next_seen) = plant.step_noisy(&s, f, sigma, rng).unwrap();
        out.push((seen, f, next_seen));
        (s, seen) = (next, next_seen);
    }
    out
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn recovers_pole_and_friction_on_clean_data() {
    let mut rng = Rng::new(3);
    for (m, l, bc, bp) in [(0.15, 0.7, 0.0, 0.0), (0.4, 1.3, 0.8, 0.04), (0.3, 0.9, 0.3, 0.01)] {
        let params = CartPoleParams::new(m, l).unwrap().with_damping(bc, bp).unwrap();
        let mut est = ForceSpaceEstimator::<f64, 1>::standard().unwrap();
        for (s, f, n) in rollout(params, 100, 0.0, &mut rng) {
            est.update(&s, f, &n).unwrap();
        }
        let pole = est.physical().unwrap();
        let fr = est.friction().unwrap();
        assert!(rel(pole.pole_mass, m) < 0.01, "m_p {} against {m}", pole.pole_mass);
        assert!(rel(pole.pole_length, l) < 0.005, "l {} against {l}", pole.pole_length);
        assert!((fr.cart_friction - bc).abs() < 0.03, "b_c {} against {bc}", fr.cart_friction);
        assert!((fr.pivot_damping - bp).abs() < 0.005, "b_p {} against {bp}", fr.pivot_damping);
        let (lo, hi) = pole.pole_length_interval;
        assert!(lo < pole.pole_length && pole.pole_length < hi);
    }
}

#[test]
fn default_noise_matches_the_rows_residuals_at_sigma_1e_3() {
    // E[r rᵀ] of the raw rows' residual at the true θ over the training ranges.
    let mut rng = Rng::new(5);
    let est = ForceSpaceEstimator::<f64, 1>::standard().unwrap();
    let mut second = Matrix2::<f64>::zeros();
    let mut n = 0.0;
    for _ in 0..200 {
        let (m, l) = (rng.uniform_in(0.1, 0.5), rng.uniform_in(0.5, 1.5));
        let theta = SVector::<f64, 6>::from([m, m * l, 0.0, l, 0.0, 0.0]);
        for (s, f, nx) in rollout(CartPoleParams::new(m, l).unwrap(), 60, 1e-3, &mut rng) {
            let (phi, y) = est.rows(&s, f, &nx).unwrap();
            let r = y - phi * theta;
            second += r * r.transpose();
            n += 1.0;
        }
    }
    second /= n;
    for (i, &stated) in [FORCE_NOISE_COV[0], FORCE_NOISE_COV[3]].iter().enumerate() {
        let ratio = second[(i, i)] / stated;
        // Measured (seed 5): 1.23× and 1.28× the stated values; the sensor noise on
        // x and θ and the remaining O(dt²) error of the rows make the rest.
        assert!((0.8..1.5).contains(&ratio), "row {i}: measured {:.3e}, stated {stated:.3e}", second[(i, i)]);
    }
    // The cross term is small against the variances, as stated.
    let corr = second[(0, 1)] / (second[(0, 0)] * second[(1, 1)]).sqrt();
    assert!(corr.abs() < 0.3, "correlation {corr}");
}

#[test]
fn known_noise_posterior_is_the_batch_conjugate_formula() {
    let mut rng = Rng::new(9);
    let model = NominalModel::new(1.0, 9.81, 1.0, 0.05).unwrap();
    let (mean0, cov0) = ForceSpaceEstimator::<f64, 1>::standard_prior().unwrap();
    let noise = Matrix2::new(2e-3, 3e-4, 3e-4, 1e-3);
    let mut est = ForceSpaceEstimator::<f64, 1>::new(model, mean0, cov0, noise, ChangeConfig::default()).unwrap();
    est.set_smoothing(Smoothing::None);
    let params = CartPoleParams::new(0.25, 1.1).unwrap().with_damping(0.4, 0.02).unwrap();
    let inv_noise = noise.try_inverse().unwrap();
    let mut precision = cov0.try_inverse().unwrap();
    let mut info = precision * mean0;
    for (s, f, n) in rollout(params, 40, 1e-3, &mut rng) {
        let (phi, y) = est.rows(&s, f, &n).unwrap();
        precision += phi.transpose() * inv_noise * phi;
        info += phi.transpose() * inv_noise * y;
        est.update(&s, f, &n).unwrap();
    }
    let cov = precision.try_inverse().unwrap();
    let mean = cov * info;
    let (mut m, mut c) = ([0.0; 6], [0.0; 36]);
    est.posterior_into(&mut m, &mut c).unwrap();
    let (m, c) = (SVector::<f64, 6>::from(m), SMatrix::<f64, 6, 6>::from_column_slice(&c));
    let dm = (m - mean).component_div(&cov.diagonal().map(f64::sqrt)).amax();
    let dc = (c - cov).amax() / cov.amax();
    assert!(dm < 1e-10 && dc < 1e-10, "mean {dm:e} (in posterior sds), cov {dc:e}");
}

#[test]
fn scaled_noise_log_density_is_the_two_dimensional_student_t() {
    // One update from the prior: the log-predictive is t₂ₐ(y; Φμ, (b/a)S).
    let mut rng = Rng::new(2);
    let (a, b) = (3.0, 0.7);
    let mut est = ForceSpaceEstimator::<f64, 1>::standard().unwrap();
    est.set_smoothing(Smoothing::None);
    est.set_noise_model(NoiseModel::Scaled { shape: a, rate: b, discount: 1.0 }).unwrap();
    est.set_process_noise(0.0).unwrap();
    let params = CartPoleParams::new(0.3, 0.8).unwrap();
    let (s, f, n) = rollout(params, 1, 1e-3, &mut rng)[0];
    let (phi, y) = est.rows(&s, f, &n).unwrap();
    let (mean0, cov0) = ForceSpaceEstimator::<f64, 1>::standard_prior().unwrap();
    let scale = (phi * cov0 * phi.transpose() + Matrix2::from_row_slice(&FORCE_NOISE_COV)) * (b / a);
    let e = y - phi * mean0;
    let nu = 2.0 * a;
    let maha = (e.transpose() * scale.try_inverse().unwrap() * e)[0];
    // d = 2: Γ((ν+2)/2) / Γ(ν/2) = ν/2.
    let direct = (nu / 2.0).ln()
        - (nu * std::f64::consts::PI).ln()
        - 0.5 * scale.determinant().ln()
        - f64::midpoint(nu, 2.0) * (maha / nu).ln_1p();
    let step = est.update(&s, f, &n).unwrap();
    assert!((step.log_likelihood - direct).abs() < 1e-10, "{} against {direct}", step.log_likelihood);
    assert!((step.dof - nu).abs() < 1e-12, "the predictive's ν = 2a: {}", step.dof);
    // a += D/2 = 1 per 2-dimensional observation (no discount here).
    let (s2, f2, n2) = rollout(params, 1, 1e-3, &mut rng)[0];
    assert!((est.update(&s2, f2, &n2).unwrap().dof - (nu + 2.0)).abs() < 1e-12);
}

/// `Smoothing::Integral`: the absorbed cart row is the sum of the raw cart
/// rows of the last `CART_WINDOW` transitions (the binomial filter's until
/// that many are held), the pole row the binomial filter's; a reset starts
/// the window again.
#[test]
fn integral_sums_the_cart_row_and_filters_the_pole_row() {
    let mut rng = Rng::new(8);
    let data = rollout(CartPoleParams::new(0.3, 0.9).unwrap(), 40, 1e-3, &mut rng);
    let mut est = ForceSpaceEstimator::<f64, 4>::standard().unwrap();
    est.set_smoothing(Smoothing::Integral);
    for pass in 0..2 {
        let mut raw: Vec<(nalgebra::SMatrix<f64, 2, 6>, nalgebra::Vector2<f64>)> = Vec::new();
        for (k, (s, f, n)) in data.iter().enumerate() {
            raw.push(est.rows(s, *f, n).unwrap());
            est.update(s, *f, n).unwrap();
            let binomial = |i: usize| match k {
                0 => raw[0].1[i],
                1 => 0.5 * (raw[0].1[i] + raw[1].1[i]),
                _ => 0.25 * raw[k - 2].1[i] + 0.5 * raw[k - 1].1[i] + 0.25 * raw[k].1[i],
            };
            let cart: f64 =
                if k + 1 < CART_WINDOW { binomial(0) } else { raw[k + 1 - CART_WINDOW..].iter().map(|r| r.1[0]).sum() };
            let pole = binomial(1);
            let got = est.observed();
            assert!((got[0] - cart).abs() < 1e-9 * cart.abs().max(1.0), "pass {pass} step {k}: {} vs {cart}", got[0]);
            assert!((got[1] - pole).abs() < 1e-12 * pole.abs().max(1.0), "pass {pass} step {k}");
        }
        est.reset();
    }
}

#[test]
fn smoothing_removes_most_of_the_attenuation_bias_at_sigma_1e_2() {
    let mut rng = Rng::new(21);
    let (mut raw, mut smooth, mut integral, mut white) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..24 {
        let (m, l) = (rng.uniform_in(0.1, 0.5), rng.uniform_in(0.5, 1.5));
        let data = rollout(CartPoleParams::new(m, l).unwrap(), 100, 1e-2, &mut rng);
        for (smoothing, out) in [
            (Smoothing::None, &mut raw),
            (Smoothing::Binomial, &mut smooth),
            (Smoothing::Integral, &mut integral),
            (Smoothing::Whiten, &mut white),
        ] {
            let mut est = ForceSpaceEstimator::<f64, 1>::standard().unwrap();
            est.set_smoothing(smoothing);
            for (s, f, n) in &data {
                est.update(s, *f, n).unwrap();
            }
            out.push(est.physical().unwrap().pole_mass / m - 1.0);
        }
    }
    let (raw, smooth, integral, white) = (median(raw), median(smooth), median(integral), median(white));
    // Attenuation: the raw rows read m_p low.
    assert!(raw < -0.02, "raw median signed m_p error {raw}");
    assert!(smooth.abs() < raw.abs() / 2.0, "smoothed {smooth} against raw {raw}");
    assert!(integral.abs() < raw.abs() / 2.0, "integral {integral} against raw {raw}");
    assert!(white.abs() < raw.abs() / 2.0, "whitened {white} against raw {raw}");
}

/// `Smoothing::Whiten` makes the rows' noise white and the intervals of the
/// right width: over 40 runs of 400 steps at σ = 1e-3 (K = 1, no process
/// noise, so that only the rows' noise model sets the width), the
/// standardized one-step residuals of both rows have a lag-1 correlation
/// within 0.03 of 0 (the raw rows' is about −0.5; restarted every 8
/// transitions, as under change detection, the whitened rows left −0.07),
/// and the error of `l` and `m_p·l` over the posterior's sd has an rms in
/// [0.7, 1.3] (1.05 and 0.75 when this was written), where the integral
/// filter's pole row stays correlated (lag-1 about +0.3).
#[test]
fn whitened_rows_are_white_and_their_intervals_have_the_right_width() {
    let mut rng = Rng::new(41);
    let runs: Vec<_> = (0..40)
        .map(|_| {
            let (m, l) = (rng.uniform_in(0.1, 0.5), rng.uniform_in(0.5, 1.5));
            ((m, l), rollout(CartPoleParams::new(m, l).unwrap(), 400, 1e-3, &mut rng))
        })
        .collect();
    for smoothing in [Smoothing::Whiten, Smoothing::Integral] {
        let (mut z2, mut lag, mut sq) = ([0.0; 2], [0.0; 2], [0.0; 2]);
        for ((m, l), data) in &runs {
            let mut est = ForceSpaceEstimator::<f64, 1>::standard().unwrap();
            est.set_smoothing(smoothing);
            est.set_process_noise(0.0).unwrap();
            let mut last: Option<[f64; 2]> = None;
            for (k, (s, f, n)) in data.iter().enumerate() {
                let step = est.update(s, *f, n).unwrap();
                let r = est.observed() - step.prediction.mean;
                let e = [0, 1].map(|i| r[i] / step.prediction.cov[(i, i)].sqrt());
                if k >= 20 {
                    if let Some(p) = last {
                        for i in 0..2 {
                            lag[i] += e[i] * p[i];
                            sq[i] += e[i] * e[i];
                        }
                    }
                    last = Some(e);
                }
            }
            let (mean, cov) = est.belief().map_hypothesis();
            let s = est.belief().noise_scale();
            for (i, (j, truth)) in [(1, m * l), (3, *l)].into_iter().enumerate() {
                z2[i] += (mean[j] - truth).powi(2) / (s * cov[(j, j)]);
            }
        }
        let corr = [0, 1].map(|i| lag[i] / sq[i]);
        let z = z2.map(|x| (x / runs.len() as f64).sqrt());
        if smoothing == Smoothing::Whiten {
            assert!(corr.iter().all(|c| c.abs() < 0.03), "lag-1 correlation of the whitened rows {corr:?}");
            assert!(z.iter().all(|z| (0.7..1.3).contains(z)), "rms z of m_p·l, l {z:?}");
        } else {
            assert!(corr[1] > 0.2, "lag-1 correlation of the integral filter's pole row {corr:?}");
        }
    }
}

#[test]
fn detects_a_switch_and_stays_quiet_without_one() {
    let mut rng = Rng::new(33);
    let mut est = ForceSpaceEstimator::<f64, 16>::standard().unwrap();
    let before = CartPoleParams::new(0.2, 0.7).unwrap();
    let after = CartPoleParams::new(0.4, 1.2).unwrap();
    let mut alarms = Vec::new();
    let mut k = 0;
    for params in [before, after] {
        for (s, f, n) in rollout(params, 300, 1e-3, &mut rng) {
            if est.update(&s, f, &n).unwrap().change_detected {
                alarms.push(k);
            }
            k += 1;
        }
    }
    // The switch is at 300; the rollouts also restart from a new state there.
    assert!(alarms.iter().any(|&a| (300..=305).contains(&a)), "alarms {alarms:?}");
    assert!(alarms.iter().filter(|&&a| !(300..=305).contains(&a)).count() == 0, "false alarms {alarms:?}");
    let pole = est.physical().unwrap();
    assert!(rel(pole.pole_mass, 0.4) < 0.03 && rel(pole.pole_length, 1.2) < 0.01, "{pole:?}");
}

#[test]
fn mass_on_the_cart_does_not_bias_the_pole_read_out() {
    // A cart 0.15 kg heavier than the estimator's 1 kg: the cart row's
    // coefficient of a absorbs it, m_p = (m_p·l)/l does not.
    let mut rng = Rng::new(8);
    let params = CartPoleParams::new(0.3, 1.0).unwrap().with_cart_mass(1.15).unwrap();
    let mut est = ForceSpaceEstimator::<f64, 1>::standard().unwrap();
    for (s, f, n) in rollout(params, 200, 1e-3, &mut rng) {
        est.update(&s, f, &n).unwrap();
    }
    let (mut m, mut c) = ([0.0; 6], [0.0; 36]);
    est.posterior_into(&mut m, &mut c).unwrap();
    assert!((m[0] - 0.45).abs() < 0.03, "the coefficient of a: {}", m[0]);
    let pole = est.physical().unwrap();
    assert!(rel(pole.pole_mass, 0.3) < 0.02 && rel(pole.pole_length, 1.0) < 0.01, "{pole:?}");
}

#[test]
fn refused_input_changes_nothing() {
    let mut rng = Rng::new(1);
    let mut est = ForceSpaceEstimator::<f64, 4>::standard().unwrap();
    for (s, f, n) in rollout(CartPoleParams::new(0.3, 1.0).unwrap(), 5, 1e-3, &mut rng) {
        est.update(&s, f, &n).unwrap();
    }
    let before = est.clone();
    let ok = State::new(0.0, 0.0, 0.1, 0.0);
    assert!(est.update(&State::new(f64::NAN, 0.0, 0.0, 0.0), 1.0, &ok).is_err());
    assert!(est.update(&ok, f64::INFINITY, &ok).is_err());
    assert!(est.update(&ok, 0.0, &State::new(0.0, 1e300, 0.0, 0.0)).is_err());
    assert!(est.set_forgetting(0.0).is_err() && est.set_process_noise(-1.0).is_err());
    assert!(est.set_noise_model(NoiseModel::Scaled { shape: 0.5, rate: 1.0, discount: 1.0 }).is_err());
    assert_eq!(est, before);
    let bad_prior = ForceSpaceEstimator::<f64, 1>::new(
        NominalModel::new(1.0, 9.81, 1.0, 0.05).unwrap(),
        SVector::zeros(),
        -SMatrix::identity(),
        Matrix2::identity(),
        ChangeConfig::default(),
    );
    assert!(bad_prior.unwrap_err().to_string().contains("prior_cov"));
    assert!(ForceSpaceEstimator::<f64, 1>::standard().unwrap().physical().is_ok());
}

#[test]
fn f32_tracks_f64() {
    let mut rng = Rng::new(4);
    let params = CartPoleParams::new(0.35, 0.9).unwrap().with_damping(0.2, 0.01).unwrap();
    let mut e64 = ForceSpaceEstimator::<f64, 16>::standard().unwrap();
    let mut e32 = ForceSpaceEstimator::<f32, 16>::standard().unwrap();
    for (s, f, n) in rollout(params, 300, 1e-3, &mut rng) {
        e64.update(&s, f, &n).unwrap();
        e32.update(&s.cast(), f as f32, &n.cast()).unwrap();
    }
    let (p64, p32) = (e64.physical().unwrap(), e32.physical().unwrap());
    assert!(rel(f64::from(p32.pole_mass), p64.pole_mass) < 2e-3, "{} / {}", p32.pole_mass, p64.pole_mass);
    assert!(rel(f64::from(p32.pole_length), p64.pole_length) < 1e-3);
}

/// The l and m_p errors (the larger of the two) of K = 1 after 300
/// noise-free transitions, on slow runs and on fast spins (|ω| > 8 rad/s):
/// < 0.02% with the pole row's quadrature (measured ≤ 0.008%), against up
/// to 0.35% in the midpoint form. (The quadrature with the coupling `c` left
/// at 0, a constant ẍ over the step, leaves up to 0.08%.)
#[test]
fn rows_stay_exact_on_fast_spins() {
    // [slow, fast] × [quadrature, midpoint]
    let mut errs = [[Vec::new(), Vec::new()], [Vec::new(), Vec::new()]];
    for seed in 0..30 {
        let mut rng = Rng::new(100 + seed);
        let (m, l) = (rng.uniform_in(0.1, 0.5), rng.uniform_in(0.5, 1.5));
        let data = rollout(CartPoleParams::new(m, l).unwrap(), 300, 0.0, &mut rng);
        let fast = data.iter().any(|d| d.0[3].abs() > 8.0);
        for (j, form) in [PoleRow::Quadrature, PoleRow::Midpoint].into_iter().enumerate() {
            let mut est = ForceSpaceEstimator::<f64, 1>::standard().unwrap();
            est.set_smoothing(Smoothing::None);
            est.set_pole_row(form);
            // The rows alone: no random walk that would follow their local error.
            est.set_process_noise(0.0).unwrap();
            for (s, f, n) in &data {
                est.update(s, *f, n).unwrap();
            }
            let p = est.physical().unwrap();
            errs[usize::from(fast)][j].push(rel(p.pole_length, l).max(rel(p.pole_mass, m)));
        }
    }
    for (name, e) in ["slow", "fast"].iter().zip(&errs) {
        let worst = |v: &Vec<f64>| v.iter().fold(0.0f64, |a, &b| a.max(b));
        let (quadrature, midpoint) = (worst(&e[0]), worst(&e[1]));
        assert!(e[0].len() >= 8 && quadrature < 2e-4, "{name}: {} runs, worst {quadrature}", e[0].len());
        // The midpoint form's O((ω·dt)²) error is what the quadrature removes.
        assert!(midpoint > 5.0 * quadrature && midpoint < 5e-3, "{name}: midpoint {midpoint}, quadrature {quadrature}");
    }
}

#[cfg(feature = "serde")]
#[test]
fn state_round_trips_and_refuses_what_it_did_not_write() {
    let mut rng = Rng::new(6);
    let mut est = ForceSpaceEstimator::<f64, 16>::standard().unwrap();
    let data = rollout(CartPoleParams::new(0.3, 1.0).unwrap(), 40, 1e-3, &mut rng);
    for (s, f, n) in &data[..30] {
        est.update(s, *f, n).unwrap();
    }
    let mut buf = vec![0u8; est.state_len()];
    let len = est.save_state(&mut buf).unwrap();
    assert_eq!(len, buf.len());
    let mut back = ForceSpaceEstimator::<f64, 16>::from_state(&buf).unwrap();
    assert_eq!(back, est);
    // The restored filter history continues exactly.
    for (s, f, n) in &data[30..] {
        assert_eq!(back.update(s, *f, n).unwrap(), est.update(s, *f, n).unwrap());
    }
    // The pole row's form is part of the state.
    let mut midpoint = est.clone();
    midpoint.set_pole_row(PoleRow::Midpoint);
    let mut other = vec![0u8; midpoint.state_len()];
    midpoint.save_state(&mut other).unwrap();
    assert_eq!(ForceSpaceEstimator::<f64, 16>::from_state(&other).unwrap().pole_row(), PoleRow::Midpoint);
    assert_ne!(other, buf);
    let mut corrupt = buf.clone();
    corrupt[len / 2] ^= 0x40;
    assert!(ForceSpaceEstimator::<f64, 16>::from_state(&corrupt).is_err());
    assert!(ForceSpaceEstimator::<f64, 4>::from_state(&buf).is_err());
    assert!(ForceSpaceEstimator::<f32, 16>::from_state(&buf).is_err());
    assert!(ForceSpaceEstimator::<f64, 16>::from_state(&buf[..len - 1]).is_err());
}

/// Noise-free data repeated, 10⁵ steps: the noise scale falls as far as the
/// rows' own error lets it (the quadrature rows leave about 1e-10 of Σ_ε)
/// without collapsing: it overflowed after 18 774 steps before
/// `posterior::SCALE_FLOOR` bounded the random walk in the belief's units.
/// The estimate stays on the truth.
#[test]
fn noise_free_data_for_long_does_not_collapse_the_scale() {
    let mut rng = Rng::new(1);
    let data = rollout(CartPoleParams::new(0.3, 0.8).unwrap(), 1000, 0.0, &mut rng);
    let mut est = ForceSpaceEstimator::<f64, 1>::standard().unwrap();
    let mut last = None;
    for i in 0..100_000 {
        let (s, f, n) = &data[i % data.len()];
        last = Some(est.update(s, *f, n).unwrap_or_else(|e| panic!("step {i}: {e}")));
    }
    let scale = last.unwrap().noise_scale;
    assert!(scale > 1e-14 && scale < 1e-3, "noise scale {scale:e}");
    let pole = est.physical().unwrap();
    assert!(rel(pole.pole_mass, 0.3) < 1e-3 && rel(pole.pole_length, 0.8) < 1e-3, "{pole:?}");
}

/// The plugged-in noise scale against a direct computation: per step
/// `(a, b) ← δ(a, b)`, `ŝ = b/a`, the Kalman update with noise `ŝ·Σ_ε`, the
/// Student-t log density with 2a degrees of freedom and scale
/// `S = ΦPΦᵀ + ŝΣ_ε`, then `a += 1`, `b += ŝ·eᵀS⁻¹e/2`.
#[test]
fn plugged_in_scale_is_the_direct_recursion() {
    let mut rng = Rng::new(12);
    let (a0, b0, delta) = (2.0, 2.0, 0.95);
    let mut est = ForceSpaceEstimator::<f64, 1>::standard().unwrap();
    est.set_smoothing(Smoothing::None);
    est.set_process_noise(0.0).unwrap();
    est.set_noise_model(NoiseModel::PlugIn { shape: a0, rate: b0, discount: delta }).unwrap();
    let noise = Matrix2::from_row_slice(&FORCE_NOISE_COV);
    let (mut mean, mut cov) = ForceSpaceEstimator::<f64, 1>::standard_prior().unwrap();
    let (mut a, mut b) = (a0, b0);
    let params = CartPoleParams::new(0.35, 1.2).unwrap().with_damping(0.3, 0.01).unwrap();
    for (s, f, n) in rollout(params, 60, 1e-2, &mut rng) {
        let (phi, y) = est.rows(&s, f, &n).unwrap();
        (a, b) = (a * delta, b * delta);
        let point = b / a;
        let big_s = phi * cov * phi.transpose() + noise * point;
        let s_inv = big_s.try_inverse().unwrap();
        let e = y - phi * mean;
        let maha = (e.transpose() * s_inv * e)[0];
        let nu = 2.0 * a;
        let direct = (nu / 2.0).ln()
            - (nu * std::f64::consts::PI).ln()
            - 0.5 * big_s.determinant().ln()
            - f64::midpoint(nu, 2.0) * (maha / nu).ln_1p();
        let gain = cov * phi.transpose() * s_inv;
        mean += gain * e;
        cov -= gain * phi * cov;
        (a, b) = (a + 1.0, b + 0.5 * point * maha);
        let step = est.update(&s, f, &n).unwrap();
        assert!(
            (step.log_likelihood - direct).abs() < 1e-9 * direct.abs().max(1.0),
            "{} / {direct}",
            step.log_likelihood
        );
        np_close(&step.prediction.cov, &(big_s * (a - 1.0) / (a - 2.0)), 1e-9);
        assert!((step.noise_scale - b / (a - 1.0)).abs() < 1e-9 * step.noise_scale);
    }
    let (mut m, mut c) = ([0.0; 6], [0.0; 36]);
    est.posterior_into(&mut m, &mut c).unwrap();
    np_close(&SMatrix::<f64, 6, 1>::from(m), &mean, 1e-9);
    // θ's covariance is P itself: no factor E[s].
    np_close(&SMatrix::<f64, 6, 6>::from_column_slice(&c), &cov, 1e-9);
}

fn np_close<const R: usize, const C: usize>(got: &SMatrix<f64, R, C>, want: &SMatrix<f64, R, C>, tol: f64) {
    let err = (got - want).amax() / want.amax();
    assert!(err < tol, "relative difference {err:e}");
}

#[test]
fn predicts_the_next_state_and_its_linearized_spread() {
    use physalpaca::force_space::predict_state;
    let truth = CartPoleParams::new(0.3, 0.9).unwrap().with_damping(0.4, 0.02).unwrap();
    let plant = CartPole::new(truth, 0.05, 4).unwrap();
    let mut rng = Rng::new(31);
    let mut est = ForceSpaceEstimator::<f64>::standard().unwrap();
    for (s, f, n) in rollout(truth, 150, 1e-3, &mut rng) {
        est.update(&s, f, &n).unwrap();
    }
    let s = State::new(0.2, -0.5, 2.0, 3.0);
    let (mean, cov) = est.predict(&s, 4.0).unwrap();
    let want = plant.step(&s, 4.0).unwrap();
    // After 150 transitions the plant at the mean is the plant, to the read-out's accuracy.
    assert!((mean - want).amax() < 2e-3, "{mean} vs {want}");
    assert!(cov.symmetric_eigenvalues().min() > -1e-15 && cov.trace() > 0.0);
    // The linearization against Monte Carlo over θ ~ N(mean, cov), on a
    // belief wide enough to see (the prior shrunk 100×).
    let (theta, p) = ForceSpaceEstimator::<f64>::standard_prior().unwrap();
    let p = p * 1e-2;
    let model = NominalModel::new(1.0, 9.81, 1.0, 0.05).unwrap();
    let (m, c) = predict_state(&model, &theta, &p, &s, 4.0, 4).unwrap();
    let l = p.cholesky().unwrap().l();
    let draws: Vec<State<f64>> = (0..4000)
        .map(|_| {
            let th = theta + l * SVector::<f64, 6>::from_fn(|_, _| rng.normal());
            predict_state(&model, &th, &SMatrix::zeros(), &s, 4.0, 4).unwrap().0
        })
        .collect();
    let avg = draws.iter().sum::<State<f64>>() / draws.len() as f64;
    let emp = draws.iter().map(|d| (d - avg) * (d - avg).transpose()).sum::<nalgebra::Matrix4<f64>>()
        / (draws.len() - 1) as f64;
    assert!((avg - m).amax() < 0.05 * c.diagonal().map(f64::sqrt).amax() + 1e-6, "mean {avg} vs {m}");
    for i in 0..4 {
        assert!(rel(emp[(i, i)], c[(i, i)]) < 0.15, "var {i}: Monte Carlo {} vs {}", emp[(i, i)], c[(i, i)]);
    }
    // A θ that names no plant is refused.
    let mut bad = theta;
    bad[3] = -1.0;
    assert_eq!(predict_state(&model, &bad, &p, &s, 4.0, 4).unwrap_err(), physalpaca::Error::InsufficientExcitation);
}

#[test]
fn coulomb_friction_has_its_column_and_does_not_bias_the_pole() {
    // The cart row's last column is the step average of sgn v for a linear v:
    // exactly ±1 without a reversal, (|v'| − |v|)/(v' − v) across one.
    let est = ForceSpaceEstimator::<f64, 1>::standard().unwrap();
    let col =
        |v0: f64, v1: f64| est.rows(&State::new(0.0, v0, 1.0, 0.0), 0.0, &State::new(0.0, v1, 1.0, 0.0)).unwrap().0;
    assert_eq!((col(0.3, 0.5)[(0, 5)], col(-0.3, -0.1)[(0, 5)], col(0.2, 0.2)[(0, 5)]), (1.0, -1.0, 1.0));
    assert!((col(-0.1, 0.3)[(0, 5)] - 0.5).abs() < 1e-15, "a quarter of the step below zero: mean sign 1/2");
    assert_eq!(col(0.0, 0.0)[(0, 5)].to_bits(), 0.0f64.to_bits());
    assert_eq!(col(-0.1, 0.3)[(1, 5)].to_bits(), 0.0f64.to_bits(), "the pole row has no Coulomb term");
    // On a cart with 0.6 N of Coulomb friction: μ_c is read, m_p and l stay unbiased.
    let mut rng = Rng::new(44);
    let (m, l) = (0.3, 0.9);
    let params =
        CartPoleParams::new(m, l).unwrap().with_damping(0.3, 0.01).unwrap().with_coulomb_friction(0.6).unwrap();
    let mut est = ForceSpaceEstimator::<f64, 16>::standard().unwrap();
    let mut alarms = 0;
    for (s, f, n) in rollout(params, 400, 1e-3, &mut rng) {
        alarms += usize::from(est.update(&s, f, &n).unwrap().change_detected);
    }
    let pole = est.physical().unwrap();
    let (mut mean, mut cov) = ([0.0; 6], [0.0; 36]);
    est.posterior_into(&mut mean, &mut cov).unwrap();
    assert!(rel(pole.pole_mass, m) < 0.02 && rel(pole.pole_length, l) < 0.01, "{pole}");
    assert!((mean[5] - 0.6).abs() < 0.05, "μ_c = {}", mean[5]);
    assert!(alarms <= 2, "{alarms} alarm onsets in 400 steps");
}
