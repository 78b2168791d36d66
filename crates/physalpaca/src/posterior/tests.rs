//! The posterior against direct computations: batch information form,
//! Kalman update, multivariate normal density, symmetry and refusals.

use super::*;
use crate::excitation::Rng;
use nalgebra::{DMatrix, DVector, SMatrix, SVector};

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
