//! Zero heap allocations on the per-step path: a counting global allocator
//! around a simulator step, a nominal-feature evaluation, a posterior
//! update and the least-squares baselines, `inverse-ls` in both forms (f32
//! and f64). `harness = false`, so no test thread allocates while we count.
#![allow(unsafe_code)]

use physalpaca::OnlineEstimator;

use nalgebra::{SMatrix, SVector, Vector4};
use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::estimator::Estimator;
use physalpaca::lsq::{InverseLeastSquares, NominalLeastSquares};
use physalpaca::nominal::NominalModel;
use physalpaca::nominal_estimator::NominalEstimator;
use physalpaca::posterior::Posterior;
use physalpaca::weights::{Model, Variant};
use physalpaca::{NetScalar, Real, State};

#[path = "support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations;

fn count<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = allocations();
    let r = f();
    (r, allocations() - before)
}

const N: usize = 18;

fn run<T: NetScalar>(name: &str) -> usize {
    let c = T::lit;
    let sim = CartPole::new(CartPoleParams::new(c(0.3), c(0.9)).unwrap(), c(0.05), 4).unwrap();
    let model = NominalModel::new(c(1.0), c(9.81), c(1.0), c(0.05)).unwrap();
    let mut post =
        Posterior::<T, N>::new(SVector::zeros(), SMatrix::identity(), Matrix4Ext::scaled_identity(c(1e-4))).unwrap();
    let mut nls = NominalLeastSquares::new(model);
    let mut ils = InverseLeastSquares::new(c(1.0), c(9.81), c(0.05)).unwrap();
    let mut fls = InverseLeastSquares::with_friction(c(1.0), c(9.81), c(0.05)).unwrap();
    let mut s = State::new(c(0.0), c(0.1), c(2.0), c(0.5));
    let mut total = 0;
    for k in 0..1000 {
        let f = c(3.0 * (0.1 * f64::from(k as u32)).sin());
        let (next, n_sim) = count(|| sim.step(&s, f).unwrap());
        let ((a, b), n_feat) = count(|| model.features(&s, f).unwrap());
        let mut phi = SMatrix::<T, 4, N>::zeros();
        phi.fixed_view_mut::<4, 2>(0, 0).copy_from(&a);
        for i in 0..4 {
            for j in 2..N {
                phi[(i, j)] = c(((i * N + j + k) as f64 * 0.37).sin() * 0.1);
            }
        }
        let y = next - s;
        let (_, n_post) = count(|| post.update(&phi, &b, &y).unwrap());
        let (_, n_pred) = count(|| post.predict(&phi, &b).unwrap());
        let (_, n_ls) = count(|| {
            nls.update(&s, f, &next).unwrap();
            ils.update(&s, f, &next).unwrap();
            fls.update(&s, f, &next).unwrap();
            (nls.estimate(), ils.estimate(), fls.estimate(), fls.friction())
        });
        total += n_sim + n_feat + n_post + n_pred + n_ls;
        s = next;
    }
    println!("{name}: {total} allocations in 1000 steps");
    total
}

/// `Matrix4::from_diagonal_element` under a name that reads in the call.
trait Matrix4Ext<T> {
    fn scaled_identity(x: T) -> Self;
}
impl<T: Real> Matrix4Ext<T> for nalgebra::Matrix4<T> {
    fn scaled_identity(x: T) -> Self {
        Self::from_diagonal_element(x)
    }
}

/// Allocations counted over the `step` calls of a 200-transition rollout
/// (`step(state, force, next_state)`; the simulation is not counted).
fn count_rollout<T: Real>(mut step: impl FnMut(&State<T>, T, &State<T>)) -> usize {
    let c = T::lit;
    let sim = CartPole::new(CartPoleParams::new(c(0.3), c(0.9)).unwrap(), c(0.05), 4).unwrap();
    let mut s = State::new(c(0.0), c(0.1), c(2.0), c(0.5));
    let mut total = 0;
    for k in 0..200u32 {
        let f = c(3.0 * (0.1 * f64::from(k)).sin());
        let next = sim.step(&s, f).unwrap();
        total += count(|| step(&s, f, &next)).1;
        s = next;
    }
    total
}

fn run_estimator<T: NetScalar>(variant: Variant) -> usize {
    let mut est = Estimator::<T, _, _>::new(Model::untrained(variant, 9)).unwrap();
    let total = count_rollout(|s, f, next| {
        est.update(s, f, next).unwrap();
        est.physical().map(Result::unwrap);
        est.predict(next, f).unwrap();
    });
    println!("estimator {} ({}): {total} allocations in 200 steps", variant.name(), core::any::type_name::<T>());
    total
}

fn run_nominal<T: Real, const K: usize>() -> usize {
    let mut est = NominalEstimator::<T, K>::standard().unwrap();
    let total = count_rollout(|s, f, next| {
        est.update(s, f, next).unwrap();
        est.physical().map(Result::unwrap);
        est.predict(next, f).unwrap();
    });
    println!("nominal estimator K = {K} ({}): {total} allocations in 200 steps", core::any::type_name::<T>());
    total
}

/// Saving into a caller's buffer and restoring from it allocate nothing
/// (feature `serde`).
#[cfg(feature = "serde")]
fn run_state() -> usize {
    let mut est = Estimator::<f64, _, _, 4>::new(Model::untrained(Variant::Adaptive, 9)).unwrap();
    let mut buf = vec![0u8; 1 << 20];
    count_rollout(|s, f, next| {
        est.update(s, f, next).unwrap();
        let n = est.save_state(&mut buf).unwrap();
        est.restore_state(&buf[..n]).unwrap();
    })
}

fn main() {
    // Sanity: the counter sees a real allocation.
    let (_, n) = count(|| std::hint::black_box(vec![1u8; 16]));
    assert!(n >= 1, "the counting allocator does not count");
    let _ = Vector4::<f64>::zeros();
    let a = run::<f64>("f64");
    let b = run::<f32>("f32");
    assert_eq!(a + b, 0, "the per-step path allocated");
    let e: usize =
        Variant::ALL.into_iter().map(run_estimator::<f64>).sum::<usize>() + run_estimator::<f32>(Variant::Adaptive);
    assert_eq!(e, 0, "the estimator step allocated");
    let nominal = run_nominal::<f64, 1>() + run_nominal::<f64, 16>() + run_nominal::<f32, 4>();
    assert_eq!(nominal, 0, "the nominal estimator step allocated");
    #[cfg(feature = "serde")]
    {
        let n = run_state();
        println!("save_state + restore_state, K = 4 (f64): {n} allocations in 200 steps");
        assert_eq!(n, 0, "saving or restoring allocated");
    }
    println!("alloc_free: ok");
}
