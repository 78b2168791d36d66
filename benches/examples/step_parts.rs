//! Where a K = 1 step's time goes: the `adaptive` estimator's network
//! alone (`Estimator::network_features`), the plain posterior's update
//! alone (`Posterior<T, 34, 4>::update_on`, random Φ and y), and the whole
//! step (`update`), in f32 and f64 on the auto-detected kernel path, five
//! timed rounds each after a warm-up, interleaved:
//!
//! ```sh
//! taskset -c 1 cargo run --release -p physalpaca-benches --example step_parts
//! STEPS=2000 valgrind --tool=callgrind target/release/examples/step_parts
//! ```
//!
//! `STEPS` sets the steps per round (200 000). Under valgrind the AVX2
//! path runs (valgrind hides AVX-512) and the instruction count is exact.
//! The network and the posterior overlap little in a step, so their sum
//! comes close to the step; what is left is the physical block, the noise
//! shape, `sin`/`cos` and the bookkeeping.

use nalgebra::{SMatrix, SVector};
use physalpaca::estimator::Estimator;
use physalpaca::posterior::Posterior;
use physalpaca::simd::KernelPath;
use physalpaca::weights::Variant;
use physalpaca::{NetScalar, OnlineEstimator};
use physalpaca_benches::{model, trajectory};
use std::time::Instant;

fn per_step(steps: usize, mut step: impl FnMut(usize) -> f64) -> (f64, f64) {
    let t0 = Instant::now();
    let acc = (0..steps).map(&mut step).sum();
    (t0.elapsed().as_secs_f64() * 1e6 / steps as f64, acc)
}

fn go<T: NetScalar + nalgebra::Scalar + From<f32>>(name: &str, steps: usize) {
    let mut rng = 12345u64;
    let mut rnd = || {
        rng = rng.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        ((rng >> 33) as f64 / (1u64 << 31) as f64 - 0.5) as f32
    };
    let data: Vec<(SMatrix<T, 4, 34>, SVector<T, 4>)> =
        (0..1000).map(|_| (SMatrix::from_fn(|_, _| T::from(rnd())), SVector::from_fn(|_, _| T::from(rnd())))).collect();
    let b = SVector::<T, 4>::zeros();
    let prior = SMatrix::<T, 34, 34>::identity();
    let noise = SMatrix::<T, 4, 4>::identity() * T::from(0.01f32);
    let path = KernelPath::auto();
    let run = trajectory::<T>(1000, 1);
    let mut est = Estimator::<T, Vec<f32>, String, 1>::new(model(Variant::Adaptive).0).expect("a valid model");
    for round in 0..6 {
        let (net, a) = per_step(steps, |k| {
            let t = &run[k % run.len()];
            est.network_features(&t.state, t.force).expect("finite features")[(1, 3)].widen()
        });
        let mut post = Posterior::<T, 34, 4>::new(SVector::zeros(), prior, noise).expect("a valid prior");
        let (posterior, b_) = per_step(steps, |k| {
            if k % 20_000 == 0 {
                post.reset();
            }
            let (phi, y) = &data[k % data.len()];
            post.update_on(path, phi, &b, y).expect("a finite step").log_likelihood.widen()
        });
        let (step, c) = per_step(steps, |k| {
            let t = &run[k % run.len()];
            est.update(&t.state, t.force, &t.next_state).expect("a finite step").log_likelihood.widen()
        });
        if round > 0 {
            println!(
                "{name} on {path}: network {net:.3} µs, posterior update {posterior:.3} µs, whole step {step:.3} µs \
                 (checksums {a:.6e} {b_:.6e} {c:.6e})"
            );
        }
    }
}

fn main() {
    let steps = std::env::var("STEPS").map_or(200_000, |v| v.parse().expect("STEPS: a number of steps"));
    go::<f32>("f32", steps);
    go::<f64>("f64", steps);
}
