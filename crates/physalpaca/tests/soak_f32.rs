//! 10⁶ posterior updates with random features in f32: the covariance stays
//! symmetric and positive definite (`docs/design.md#4-posterior-update`), and close to the same
//! stream run in f64.

use nalgebra::{Matrix4, SMatrix, SVector, Vector4};
use physalpaca::excitation::Rng;
use physalpaca::posterior::Posterior;

const N: usize = 10;
const UPDATES: usize = 1_000_000;

#[test]
fn covariance_stays_symmetric_positive_definite_in_f32() {
    let mut rng = Rng::new(2024);
    let noise = Matrix4::from_diagonal(&Vector4::new(1e-2, 4e-2, 1e-3, 1e-1));
    let theta: SVector<f64, N> = SVector::from_fn(|_, _| rng.normal());
    let mut p32 = Posterior::<f32, N>::new(SVector::zeros(), SMatrix::identity(), noise.cast()).unwrap();
    let mut p64 = Posterior::<f64, N>::new(SVector::zeros(), SMatrix::identity(), noise).unwrap();
    for _ in 0..UPDATES {
        // Features over four decades of scale, as a cart-pole's are.
        let scale = 10f64.powf(rng.uniform_in(-2.0, 2.0));
        let phi: SMatrix<f64, 4, N> = SMatrix::from_fn(|_, _| scale * rng.normal());
        let b: Vector4<f64> = Vector4::from_fn(|_, _| rng.normal());
        let eps: Vector4<f64> = Vector4::from_fn(|i, _| noise[(i, i)].sqrt() * rng.normal());
        let y = phi * theta + b + eps;
        p32.update(&phi.cast(), &b.cast(), &y.cast()).unwrap();
        p64.update(&phi, &b, &y).unwrap();
    }
    let cov = p32.cov();
    let asymmetry = (cov - cov.transpose()).amax() / cov.amax();
    let chol = cov.cholesky();
    let cov64: SMatrix<f64, N, N> = cov.cast();
    let rel_to_f64 = (cov64 - p64.cov()).amax() / p64.cov().amax();
    let mean_rel = (p32.mean().cast::<f64>() - p64.mean()).amax() / p64.mean().amax();
    eprintln!(
        "f32 soak, {UPDATES} updates, N = {N}: relative asymmetry {asymmetry:e}, Cholesky {}, \
         max|N| {:e}, covariance vs f64 {rel_to_f64:e}, mean vs f64 {mean_rel:e}",
        if chol.is_some() { "ok" } else { "FAILED" },
        cov.amax()
    );
    assert!(asymmetry < 1e-5, "relative asymmetry {asymmetry:e}");
    assert!(chol.is_some(), "covariance is no longer positive definite");
    assert!(rel_to_f64 < 0.05, "f32 covariance drifted from f64 by {rel_to_f64:e}");
    assert!(mean_rel < 1e-3, "f32 mean drifted from f64 by {mean_rel:e}");
}
