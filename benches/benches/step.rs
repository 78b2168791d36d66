//! Per-step costs of the core: simulator, nominal features, network,
//! posterior update, the full estimator step of every variant, the step
//! cost early and late in a run, and the straightforward nalgebra peer
//! (`physalpaca_benches::peer`). Change detection is in `change.rs`.
//!
//! `cargo bench -p physalpaca-benches --bench step` (add `-- FILTER` for a
//! subset).

#![allow(missing_docs)] // criterion_group! generates an undocumented `pub fn`

mod common;

use physalpaca::OnlineEstimator;
use physalpaca::simd::KernelPath;
use std::hint::black_box;

use common::{Est, N, adaptive, after, bench_estimator, bench_paths, config, long_run};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{SMatrix, SVector, Vector4};
use physalpaca::NetScalar;
use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::force_basis::{ForceBasis, LearnedForceEstimator};
use physalpaca::force_space::{ForceEstimator, ForceSpaceEstimator};
use physalpaca::nominal::NominalModel;
use physalpaca::posterior::Posterior;
use physalpaca::weights::Variant;
use physalpaca_benches::peer::{self, Peer};
use physalpaca_benches::{Transition, model, trajectory};

fn components(c: &mut Criterion) {
    let data = trajectory::<f64>(N, 1);
    let plant = CartPole::new(CartPoleParams::new(0.3, 0.8).expect("valid"), 0.05, 4).expect("valid");
    let mut k = 0;
    c.bench_function("simulator/step", |b| {
        b.iter(|| {
            let t = &data[k % N];
            k += 1;
            black_box(plant.step(black_box(&t.state), black_box(t.force)).expect("finite"))
        });
    });
    let nominal = NominalModel::<f64>::standard();
    c.bench_function("nominal/features", |b| {
        b.iter(|| {
            let t = &data[k % N];
            k += 1;
            black_box(nominal.features(black_box(&t.state), black_box(t.force)).expect("finite"))
        });
    });
    network::<f64>(c, "network/forward/f64");
    network::<f32>(c, "network/forward/f32");
    posterior::<f64>(c, "posterior/update/P34/f64");
    posterior::<f32>(c, "posterior/update/P34/f32");
}

/// The network alone, once per kernel path (`{name}/{path}`).
fn network<T: NetScalar>(c: &mut Criterion, name: &str) {
    let data = trajectory::<T>(N, 1);
    for path in KernelPath::supported() {
        let mut est = Est::<T, 1>::new(adaptive()).expect("valid model");
        est.set_kernel_path(path).expect("supported");
        let mut k = 0;
        c.bench_function(&format!("{name}/{path}"), |b| {
            b.iter(|| {
                let t = &data[k % N];
                k += 1;
                black_box(est.network_features(black_box(&t.state), black_box(t.force)).expect("finite"))
            });
        });
    }
}

/// The posterior update alone, on the estimator's own features (Φ with the
/// nominal block's zero rows) and prior.
fn posterior<T: NetScalar>(c: &mut Criterion, name: &str) {
    const DIM: usize = peer::N;
    let est = Est::<T, 1>::new(adaptive()).expect("valid model");
    let obs: Vec<(SMatrix<T, 4, DIM>, Vector4<T>, Vector4<T>)> = trajectory::<T>(N, 1)
        .iter()
        .map(|t| {
            let mut phi = SMatrix::<T, 4, DIM>::zeros();
            let b = est.features_into(&t.state, t.force, phi.as_mut_slice()).expect("finite");
            (phi, b, t.next_state - t.state)
        })
        .collect();
    let post = Posterior::<T, DIM>::new(
        SVector::from_column_slice(est.prior_mean()),
        SMatrix::from_column_slice(est.prior_cov()),
        *est.noise_cov(),
    )
    .expect("valid prior");
    for path in KernelPath::supported() {
        let mut post = post;
        let mut k = 0;
        c.bench_function(&format!("{name}/{path}"), |b| {
            b.iter(|| {
                let (phi, bb, y) = &obs[k % N];
                k += 1;
                black_box(post.update_on(path, black_box(phi), black_box(bb), black_box(y)).expect("update"))
            });
        });
    }
}

fn estimator(c: &mut Criterion) {
    let data = trajectory::<f64>(N, 1);
    for variant in Variant::ALL {
        let name = format!("estimator/{}/f64", variant.name());
        bench_estimator::<f64, 1>(c, &name, model(variant).0, &data);
    }
    // The README's step rows: every kernel path side by side.
    bench_paths::<f64, 1>(c, "step/adaptive/f64", &adaptive(), &data);
    bench_paths::<f32, 1>(c, "step/adaptive/f32", &adaptive(), &trajectory::<f32>(N, 1));
    let mut peer = Peer::new(&adaptive());
    let mut k = 0;
    c.bench_function("peer/nalgebra/adaptive/f64", |b| {
        b.iter(|| {
            let t = &data[k % N];
            k += 1;
            black_box(peer.update(black_box(&t.state), black_box(t.force), black_box(&t.next_state)))
        });
    });
}

/// The force-space physics block (no network; N = 5, a 2-row observation)
/// and the same with the learned basis, plain and with change detection, on
/// the fastest kernel path.
fn force_space(c: &mut Criterion) {
    /// Times `update` over the trajectory's transitions, one per iteration.
    fn bench<S>(
        c: &mut Criterion,
        name: &str,
        data: &[Transition<f64>],
        mut update: impl FnMut(&Transition<f64>) -> S,
    ) {
        let mut k = 0;
        c.bench_function(name, |b| {
            b.iter(|| {
                let t = &data[k % N];
                k += 1;
                black_box(update(black_box(t)))
            });
        });
    }
    fn run<const K: usize>(c: &mut Criterion, name: &str, data: &[Transition<f64>]) {
        let mut est = ForceSpaceEstimator::<f64, K>::standard().expect("defaults");
        bench(c, name, data, |t| est.update(&t.state, t.force, &t.next_state).expect("update"));
    }
    fn learned<const K: usize>(c: &mut Criterion, name: &str, data: &[Transition<f64>]) {
        let basis = ForceBasis::builtin("force-learned").expect("shipped");
        let mut est = LearnedForceEstimator::<f64, K>::standard(basis).expect("defaults");
        bench(c, name, data, |t| est.update(&t.state, t.force, &t.next_state).expect("update"));
    }
    let data = trajectory::<f64>(N, 1);
    run::<1>(c, "step/force-physics/f64", &data);
    run::<16>(c, "step/force-physics/K16/f64", &data);
    // With the shipped residual-force basis: N = 14, and the 8 → 32 → 32 → 16 network.
    learned::<1>(c, "step/force-learned/f64", &data);
    learned::<16>(c, "step/force-learned/K16/f64", &data);
}

fn steady_state(c: &mut Criterion) {
    after::<1>(c, "steady/K1/after_10", 10);
    after::<1>(c, "steady/K1/after_100000", long_run());
}

criterion_group! {
    name = benches;
    config = config();
    targets = components, estimator, force_space, steady_state
}
criterion_main!(benches);
