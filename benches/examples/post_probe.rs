//! The plain posterior's update alone (`Posterior<T, 34, 4>::update_on`
//! on the auto-detected kernel path), f32 and f64, over 1000 random Φ and
//! y (reset every 20 000 steps), five timed rounds after a warm-up:
//!
//! ```sh
//! cargo run --release -p physalpaca-benches --example post_probe
//! STEPS=2000 valgrind --tool=callgrind target/release/examples/post_probe
//! ```
//!
//! `STEPS` sets the steps per round (200 000). Under valgrind the AVX2
//! path runs (valgrind hides AVX-512) and the instruction count is exact.

use nalgebra::{SMatrix, SVector};
use physalpaca::posterior::Posterior;
use physalpaca::simd::KernelPath;
use std::time::Instant;

fn go<T: physalpaca::Real + nalgebra::Scalar + From<f32>>(name: &str, steps: usize) {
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
    for round in 0..6 {
        let mut post = Posterior::<T, 34, 4>::new(SVector::zeros(), prior, noise).expect("a valid prior");
        let t0 = Instant::now();
        let mut acc = 0.0;
        for k in 0..steps {
            if k % 20_000 == 0 {
                post.reset();
            }
            let (phi, y) = &data[k % data.len()];
            acc += post.update_on(path, phi, &b, y).expect("a finite step").log_likelihood.widen();
        }
        let us = t0.elapsed().as_secs_f64() * 1e6 / steps as f64;
        if round > 0 {
            println!("{name} on {path}: update {us:.3} µs (sum of log likelihoods {acc:.6e})");
        }
    }
}

fn main() {
    let steps = std::env::var("STEPS").map_or(200_000, |v| v.parse().expect("STEPS: a number of steps"));
    go::<f32>("f32", steps);
    go::<f64>("f64", steps);
}
