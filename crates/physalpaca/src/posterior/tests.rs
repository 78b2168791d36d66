//! The posterior against direct computations: batch information form,
//! Kalman update, multivariate normal density, symmetry and refusals.

use super::*;
use crate::excitation::Rng;
use nalgebra::{DMatrix, DVector, Matrix4, SMatrix, SVector, Vector4};

fn random_matrix<const R: usize, const C: usize>(rng: &mut Rng, scale: f64) -> SMatrix<f64, R, C> {
    SMatrix::from_fn(|_, _| scale * rng.normal())
}

fn random_spd<const N: usize>(rng: &mut Rng, jitter: f64) -> SMatrix<f64, N, N> {
    let a: SMatrix<f64, N, N> = random_matrix(rng, 1.0);
    a * a.transpose() / N as f64 + SMatrix::identity() * jitter
}

const N: usize = 5;

struct Data {
    mu0: SVector<f64, N>,
    p0: SMatrix<f64, N, N>,
    noise: Matrix4<f64>,
    obs: Vec<(SMatrix<f64, 4, N>, Vector4<f64>, Vector4<f64>)>,
}

fn data(seed: u64, n: usize) -> Data {
    let mut rng = Rng::new(seed);
    let mu0 = random_matrix(&mut rng, 1.0);
    let p0 = random_spd(&mut rng, 0.1);
    let noise = random_spd(&mut rng, 0.01);
    let theta: SVector<f64, N> = random_matrix(&mut rng, 1.0);
    let obs = (0..n)
        .map(|_| {
            let phi: SMatrix<f64, 4, N> = random_matrix(&mut rng, 1.0);
            let b: Vector4<f64> = random_matrix(&mut rng, 1.0);
            let eps: Vector4<f64> = random_matrix(&mut rng, 0.1);
            (phi, b, phi * theta + b + eps)
        })
        .collect();
    Data { mu0, p0, noise, obs }
}

/// The batch information form of `docs/design.md#4-posterior-update`, in f64 with dynamic matrices.
fn batch(d: &Data, n: usize) -> (DVector<f64>, DMatrix<f64>) {
    let p0_inv = DMatrix::from_column_slice(N, N, d.p0.as_slice()).try_inverse().unwrap();
    let noise_inv = DMatrix::from_column_slice(4, 4, d.noise.as_slice()).try_inverse().unwrap();
    let mut info = p0_inv.clone();
    let mut eta = &p0_inv * DVector::from_column_slice(d.mu0.as_slice());
    for (phi, b, y) in &d.obs[..n] {
        let phi = DMatrix::from_column_slice(4, N, phi.as_slice());
        let r = DVector::from_column_slice((y - b).as_slice());
        info += phi.transpose() * &noise_inv * &phi;
        eta += phi.transpose() * &noise_inv * r;
    }
    let cov = info.try_inverse().unwrap();
    (&cov * eta, cov)
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}

#[test]
fn recursive_equals_batch_in_f64() {
    let d = data(1, 50);
    let mut post = Posterior::new(d.mu0, d.p0, d.noise).unwrap();
    for n in 1..=d.obs.len() {
        let (phi, b, y) = &d.obs[n - 1];
        post.update(phi, b, y).unwrap();
        if [1, 2, 5, 20, 50].contains(&n) {
            let (mean, cov) = batch(&d, n);
            assert!(rel_err(post.mean().as_slice(), mean.as_slice()) < 1e-9, "mean after {n}");
            assert!(rel_err(post.cov().as_slice(), cov.as_slice()) < 1e-9, "cov after {n}");
        }
    }
    assert_eq!(post.count(), 50);
}

#[test]
fn recursive_equals_batch_in_f32() {
    let d = data(2, 50);
    let cast = |m: &[f64]| m.iter().map(|&x| x as f32).collect::<Vec<_>>();
    let mut post = Posterior::<f32, N>::new(
        SVector::from_column_slice(&cast(d.mu0.as_slice())),
        SMatrix::from_column_slice(&cast(d.p0.as_slice())),
        Matrix4::from_column_slice(&cast(d.noise.as_slice())),
    )
    .unwrap();
    for (phi, b, y) in &d.obs {
        post.update(
            &SMatrix::from_column_slice(&cast(phi.as_slice())),
            &Vector4::from_column_slice(&cast(b.as_slice())),
            &Vector4::from_column_slice(&cast(y.as_slice())),
        )
        .unwrap();
    }
    let (mean, cov) = batch(&d, d.obs.len());
    let widen = |m: &[f32]| m.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
    assert!(rel_err(&widen(post.mean().as_slice()), mean.as_slice()) < 1e-3);
    assert!(rel_err(&widen(post.cov().as_slice()), cov.as_slice()) < 1e-3);
}

#[test]
fn log_likelihood_is_the_multivariate_normal_density() {
    let d = data(3, 10);
    let mut post = Posterior::new(d.mu0, d.p0, d.noise).unwrap();
    for (phi, b, y) in &d.obs {
        // Direct evaluation: −½ rᵀS⁻¹r − ½ log det S − 2 log 2π.
        let s = phi * post.cov() * phi.transpose() + d.noise;
        let r = y - phi * post.mean() - b;
        let direct = -0.5 * (r.transpose() * s.try_inverse().unwrap() * r)[0]
            - 0.5 * s.determinant().ln()
            - 2.0 * (2.0 * core::f64::consts::PI).ln();
        let ll = post.log_likelihood(phi, b, y).unwrap();
        assert!((ll - direct).abs() < 1e-10 * direct.abs().max(1.0), "{ll} vs {direct}");
        let upd = post.update(phi, b, y).unwrap();
        assert!((upd.log_likelihood - direct).abs() < 1e-10 * direct.abs().max(1.0));
    }
}

#[test]
fn forgetting_inflates_the_covariance_before_each_update() {
    let d = data(4, 3);
    let lambda = 0.9;
    let mut a = Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_forgetting(lambda).unwrap();
    let mut b = Posterior::new(d.mu0, d.p0 / lambda, d.noise).unwrap();
    let (phi, bb, y) = &d.obs[0];
    assert!((a.predict(phi, bb).unwrap().cov - b.predict(phi, bb).unwrap().cov).amax() < 1e-12);
    a.update(phi, bb, y).unwrap();
    b.update(phi, bb, y).unwrap();
    assert!((a.mean() - b.mean()).amax() < 1e-12);
    assert!((a.cov() - b.cov()).amax() < 1e-12);
    // Without new information, forgetting makes the belief grow again.
    let before = a.cov().trace();
    a.update(&SMatrix::zeros(), &Vector4::zeros(), &Vector4::zeros()).unwrap();
    assert!((a.cov().trace() - before / lambda).abs() < 1e-12 * before);
    assert!(Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_forgetting(0.0).is_err());
    assert!(Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_forgetting(1.5).is_err());
}

#[test]
fn covariance_stays_exactly_symmetric() {
    let d = data(8, 2000);
    let mut plain = Posterior::new(d.mu0, d.p0, d.noise).unwrap();
    let mut forgetting = Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_forgetting(0.95).unwrap();
    let cast = |m: &[f64]| m.iter().map(|&x| x as f32).collect::<Vec<_>>();
    let mut single = Posterior::<f32, N>::new(
        SVector::from_column_slice(&cast(d.mu0.as_slice())),
        SMatrix::from_column_slice(&cast(d.p0.as_slice())),
        Matrix4::from_column_slice(&cast(d.noise.as_slice())),
    )
    .unwrap()
    .with_forgetting(0.99)
    .unwrap();
    for (phi, b, y) in &d.obs {
        plain.update(phi, b, y).unwrap();
        forgetting.update(phi, b, y).unwrap();
        let f = |m: &[f64]| SMatrix::<f32, 4, N>::from_column_slice(&cast(m));
        single
            .update(
                &f(phi.as_slice()),
                &Vector4::from_column_slice(&cast(b.as_slice())),
                &Vector4::from_column_slice(&cast(y.as_slice())),
            )
            .unwrap();
    }
    let bits = |m: &SMatrix<f64, N, N>| m.map(f64::to_bits);
    assert_eq!(bits(plain.cov()), bits(&plain.cov().transpose()));
    assert_eq!(bits(forgetting.cov()), bits(&forgetting.cov().transpose()));
    assert_eq!(single.cov().map(f32::to_bits), single.cov().transpose().map(f32::to_bits));
}

#[test]
fn refused_inputs_leave_the_posterior_unchanged() {
    let d = data(5, 2);
    let mut post = Posterior::new(d.mu0, d.p0, d.noise).unwrap();
    let (phi, b, y) = d.obs[0];
    post.update(&phi, &b, &y).unwrap();
    let before = post;
    let mut bad_phi = phi;
    bad_phi[(2, 3)] = f64::NAN;
    assert_eq!(post.update(&bad_phi, &b, &y).unwrap_err(), Error::NonFinite { argument: "Phi" });
    let mut bad_y = y;
    bad_y[0] = f64::INFINITY;
    assert_eq!(post.update(&phi, &b, &bad_y).unwrap_err(), Error::NonFinite { argument: "y" });
    assert_eq!(post.update(&phi, &(b * f64::NAN), &y).unwrap_err(), Error::NonFinite { argument: "b" });
    // Finite but overflowing features.
    assert!(post.update(&(phi * 1e300), &b, &y).is_err());
    assert!(post.set_forgetting(f64::NAN).is_err());
    assert_eq!(post, before);
    post.reset();
    assert_eq!(post.mean(), &d.mu0);
    assert_eq!(post.count(), 0);
}

#[test]
fn run_time_dimension_is_the_same_math() {
    let d = data(7, 30);
    let mut fixed = Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_forgetting(0.97).unwrap();
    let mut dynamic = DynPosterior::new(d.mu0.as_slice(), d.p0.as_slice(), d.noise).unwrap();
    dynamic.set_forgetting(0.97).unwrap();
    for (phi, b, y) in &d.obs {
        let a = fixed.update(phi, b, y).unwrap();
        let c = dynamic.update(phi.as_slice(), b, y).unwrap();
        assert_eq!(a, c);
    }
    assert_eq!(fixed.mean().as_slice(), dynamic.view().mean);
    assert_eq!(fixed.cov().as_slice(), dynamic.view().cov);
    let before = dynamic.clone();
    assert_eq!(
        dynamic.update(&[0.0; 3], &Vector4::zeros(), &Vector4::zeros()).unwrap_err(),
        Error::LengthMismatch { argument: "Phi", expected: 4 * N, got: 3 }
    );
    assert_eq!(dynamic, before);
    assert!(DynPosterior::new(&[0.0; 2], &[1.0, 0.0, 0.0], Matrix4::identity()).is_err());
    assert!(DynPosterior::<f64>::new(&[], &[], Matrix4::identity()).is_err());
}

#[test]
fn refuses_invalid_priors() {
    let d = data(6, 0);
    let mut asym = d.p0;
    asym[(0, 1)] += 0.5;
    assert_eq!(
        Posterior::new(d.mu0, asym, d.noise).unwrap_err(),
        Error::InvalidArgument { argument: "prior_cov", expected: "a symmetric matrix" }
    );
    assert_eq!(Posterior::new(d.mu0, -d.p0, d.noise).unwrap_err(), Error::NotPositiveDefinite { matrix: "prior_cov" });
    assert_eq!(
        Posterior::new(d.mu0, d.p0, Matrix4::zeros()).unwrap_err(),
        Error::NotPositiveDefinite { matrix: "noise_cov" }
    );
    let mut nan_mean = d.mu0;
    nan_mean[0] = f64::NAN;
    assert_eq!(Posterior::new(nan_mean, d.p0, d.noise).unwrap_err(), Error::NonFinite { argument: "prior_mean" });
}

/// The data of [`data`] with the noise `scale` times larger than Σ_ε says.
fn scaled_data(seed: u64, n: usize, scale: f64) -> Data {
    let mut d = data(seed, n);
    let mut rng = Rng::new(seed ^ 0xA5A5);
    let l = d.noise.cholesky().unwrap().l();
    let truth: SVector<f64, N> = random_matrix(&mut rng, 1.0);
    for (phi, b, y) in &mut d.obs {
        let eps: Vector4<f64> = l * random_matrix::<4, 1>(&mut rng, scale.sqrt());
        *y = *phi * truth + *b + eps;
    }
    d
}

/// The batch Normal-Inverse-Gamma posterior after `n` observations (no
/// discount): `(μ, P, a, b)` of `θ | s ~ N(μ, s·P)`, `s ~ InvGamma(a, b)`,
/// and the log marginal likelihood of the `n` observations.
fn batch_nig(d: &Data, n: usize, a0: f64, b0: f64) -> (DVector<f64>, DMatrix<f64>, f64, f64, f64) {
    let p0 = DMatrix::from_column_slice(N, N, d.p0.as_slice());
    let p0_inv = p0.clone().try_inverse().unwrap();
    let noise = DMatrix::from_column_slice(4, 4, d.noise.as_slice());
    let noise_inv = noise.clone().try_inverse().unwrap();
    let mu0 = DVector::from_column_slice(d.mu0.as_slice());
    let mut info = p0_inv.clone();
    let mut eta = &p0_inv * &mu0;
    let mut quad = 0.0;
    for (phi, b, y) in &d.obs[..n] {
        let phi = DMatrix::from_column_slice(4, N, phi.as_slice());
        let r = DVector::from_column_slice((y - b).as_slice());
        info += phi.transpose() * &noise_inv * &phi;
        eta += phi.transpose() * &noise_inv * &r;
        quad += (r.transpose() * &noise_inv * &r)[0];
    }
    let cov = info.clone().try_inverse().unwrap();
    let mean = &cov * &eta;
    let a = a0 + 2.0 * n as f64;
    let b = b0 + 0.5 * (quad + (mu0.transpose() * &p0_inv * &mu0)[0] - (mean.transpose() * &info * &mean)[0]);
    let lgamma = libm::lgamma;
    let log_ml = -2.0 * n as f64 * (2.0 * core::f64::consts::PI).ln() - 0.5 * n as f64 * noise.determinant().ln()
        + 0.5 * (cov.determinant().ln() - p0.determinant().ln())
        + a0 * b0.ln()
        - a * b.ln()
        + lgamma(a)
        - lgamma(a0);
    (mean, cov, a, b, log_ml)
}

#[test]
fn unknown_noise_scale_recursion_equals_the_batch_conjugate_posterior() {
    let d = scaled_data(11, 60, 9.0);
    let (a0, b0) = (2.0, 2.0);
    let model = NoiseModel::Scaled { shape: a0, rate: b0, discount: 1.0 };
    let mut post = Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_noise_model(model).unwrap();
    let mut sum_ll = 0.0;
    for n in 1..=d.obs.len() {
        let (phi, b, y) = &d.obs[n - 1];
        sum_ll += post.update(phi, b, y).unwrap().log_likelihood;
        if [1, 3, 10, 60].contains(&n) {
            let (mean, cov, a, bb, log_ml) = batch_nig(&d, n, a0, b0);
            assert!(rel_err(post.mean().as_slice(), mean.as_slice()) < 1e-10, "mean after {n}");
            assert!(rel_err(post.cov().as_slice(), cov.as_slice()) < 1e-10, "P after {n}");
            let s = post.scale();
            assert!((s.shape - a).abs() < 1e-12 * a, "a after {n}: {} vs {a}", s.shape);
            assert!((s.rate - bb).abs() < 1e-10 * bb, "b after {n}: {} vs {bb}", s.rate);
            // The chain rule: the sum of one-step Student-t log densities is
            // the log marginal likelihood of the batch.
            assert!((sum_ll - log_ml).abs() < 1e-8 * log_ml.abs().max(1.0), "evidence after {n}: {sum_ll} vs {log_ml}");
        }
    }
    // The scale was learned: 9× the stated noise.
    let s = post.scale();
    assert!((s.mean() - 9.0).abs() < 3.0, "E[s] = {}", s.mean());
}

/// `log t_ν(r; 0, Λ)` of a 4-dimensional Student-t, evaluated directly.
fn student_t_direct(r: &Vector4<f64>, shape: &Matrix4<f64>, nu: f64) -> f64 {
    let q = (r.transpose() * shape.try_inverse().unwrap() * r)[0];
    libm::lgamma(0.5 * (nu + 4.0))
        - libm::lgamma(0.5 * nu)
        - 2.0 * (nu * core::f64::consts::PI).ln()
        - 0.5 * shape.determinant().ln()
        - 0.5 * (nu + 4.0) * (q / nu).ln_1p()
}

#[test]
fn unknown_noise_scale_predictive_is_the_student_t() {
    let d = scaled_data(12, 12, 4.0);
    let model = NoiseModel::Scaled { shape: 2.5, rate: 1.5, discount: 0.9 };
    let mut post = Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_noise_model(model).unwrap();
    for (phi, b, y) in &d.obs {
        let s = post.scale().discounted(0.9);
        let nu = 2.0 * s.shape;
        let shape = (phi * post.cov() * phi.transpose() + d.noise) * (s.rate / s.shape);
        let r = y - phi * post.mean() - b;
        let direct = student_t_direct(&r, &shape, nu);
        let pred = post.predict(phi, b).unwrap();
        // The reported covariance is the t's: shape · ν / (ν − 2).
        assert!((pred.cov - shape * (nu / (nu - 2.0))).amax() < 1e-12 * shape.amax());
        let ll = post.log_likelihood(phi, b, y).unwrap();
        assert!((ll - direct).abs() < 1e-10 * direct.abs().max(1.0), "{ll} vs {direct}");
        let upd = post.update(phi, b, y).unwrap();
        assert!((upd.log_likelihood - direct).abs() < 1e-10 * direct.abs().max(1.0));
    }
}

#[test]
#[allow(clippy::float_cmp)] // bit for bit on purpose
fn known_noise_is_unchanged_and_process_noise_is_the_random_walk_filter() {
    let d = data(13, 20);
    let mut plain = Posterior::new(d.mu0, d.p0, d.noise).unwrap();
    let mut explicit = plain.with_noise_model(NoiseModel::Known).unwrap().with_process_noise(SVector::zeros()).unwrap();
    let q = SVector::<f64, N>::from_fn(|i, _| 1e-3 * (i + 1) as f64);
    let mut walk = plain.with_process_noise(q).unwrap();
    let (mut mean, mut cov) = (d.mu0, d.p0);
    for (phi, b, y) in &d.obs {
        assert_eq!(plain.update(phi, b, y).unwrap(), explicit.update(phi, b, y).unwrap());
        // A Kalman filter with a random-walk state: P ← P + Q, then update.
        let p = cov + SMatrix::from_diagonal(&q);
        let s = phi * p * phi.transpose() + d.noise;
        let gain = p * phi.transpose() * s.try_inverse().unwrap();
        mean += gain * (y - phi * mean - b);
        cov = p - gain * s * gain.transpose();
        walk.update(phi, b, y).unwrap();
        assert!(rel_err(walk.mean().as_slice(), mean.as_slice()) < 1e-9);
        assert!(rel_err(walk.cov().as_slice(), cov.as_slice()) < 1e-9);
    }
    assert_eq!(plain.mean(), explicit.mean());
    assert!(plain.with_process_noise(SVector::from_element(-1.0)).is_err());
    let bad = NoiseModel::Scaled { shape: 1.0, rate: 1.0, discount: 1.0 };
    assert_eq!(
        plain.with_noise_model(bad).unwrap_err(),
        Error::InvalidArgument { argument: "scale_shape", expected: "finite and > 1" }
    );
}
