//! Helpers shared by the bench targets.

use physalpaca::OnlineEstimator;
use physalpaca::simd::KernelPath;
use std::time::Duration;

use criterion::{BatchSize, Criterion};
use physalpaca::NetScalar;
use physalpaca::estimator::Estimator;
use physalpaca::weights::Variant;
use physalpaca_benches::{OwnedModel, Transition, model, trajectory};
use std::hint::black_box;

/// Transitions the stateful benches cycle through.
pub const N: usize = 1000;

pub type Est<T, const K: usize> = Estimator<T, Vec<f32>, String, K>;

pub fn adaptive() -> OwnedModel {
    let (m, shipped) = model(Variant::Adaptive);
    eprintln!("adaptive model: {}", if shipped { "shipped weights" } else { "random weights (none shipped yet)" });
    m
}

/// Steps `est` through `data` cyclically, one transition per iteration,
/// on the kernel path `KernelPath::auto()` picks.
#[allow(dead_code)] // not every bench target uses every helper
pub fn bench_estimator<T: NetScalar, const K: usize>(
    c: &mut Criterion,
    name: &str,
    model: OwnedModel,
    data: &[Transition<T>],
) {
    bench_estimator_on::<T, K>(c, name, model, data, KernelPath::auto());
}

/// [`bench_estimator`] once per kernel path this CPU supports, named
/// `{name}/{path}` (portable, avx2, avx512): the paths side by side.
pub fn bench_paths<T: NetScalar, const K: usize>(
    c: &mut Criterion,
    name: &str,
    model: &OwnedModel,
    data: &[Transition<T>],
) {
    for path in KernelPath::supported() {
        bench_estimator_on::<T, K>(c, &format!("{name}/{path}"), model.clone(), data, path);
    }
}

fn bench_estimator_on<T: NetScalar, const K: usize>(
    c: &mut Criterion,
    name: &str,
    model: OwnedModel,
    data: &[Transition<T>],
    path: KernelPath,
) {
    let mut est = Est::<T, K>::new(model).expect("valid model");
    est.set_kernel_path(path).expect("a supported path");
    let mut k = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            let t = &data[k % data.len()];
            k += 1;
            black_box(est.update(black_box(&t.state), black_box(t.force), black_box(&t.next_state)).expect("step"))
        });
    });
}

/// The cost of step `n + 1` exactly: a fresh copy of an estimator that has
/// taken `n` steps makes one more (the copy is not timed); on the path
/// `KernelPath::auto()` picks.
pub fn after<const K: usize>(c: &mut Criterion, name: &str, n: usize) {
    let data = trajectory::<f64>(n + 1, 2);
    let mut est = Est::<f64, K>::new(adaptive()).expect("valid model");
    for t in &data[..n] {
        est.update(&t.state, t.force, &t.next_state).expect("step");
    }
    let next = data[n];
    c.bench_function(name, |b| {
        b.iter_batched_ref(
            || est.clone(),
            |e| black_box(e.update(black_box(&next.state), black_box(next.force), black_box(&next.next_state))),
            BatchSize::SmallInput,
        );
    });
}

/// The long run of [`after`]: `cargo test --benches` runs each bench once
/// to check that it works, and there a short run stands in for it.
pub fn long_run() -> usize {
    if std::env::args().any(|a| a == "--bench") { 100_000 } else { 100 }
}

/// Short runs: the per-step numbers are stable within a few seconds.
pub fn config() -> Criterion {
    Criterion::default().warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3))
}
