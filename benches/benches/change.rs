//! Change detection: the adaptive step with K = 1, 4, 16, 32 run-length
//! hypotheses, and the K = 16 step cost early and late in a run.
//!
//! `cargo bench -p physalpaca-benches --bench change`

#![allow(missing_docs)] // criterion_group! generates an undocumented `pub fn`

mod common;

use common::{adaptive, after, bench_paths, config, long_run};
use criterion::{Criterion, criterion_group, criterion_main};
use physalpaca_benches::trajectory;

fn change_detection(c: &mut Criterion) {
    let data = trajectory::<f64>(common::N, 1);
    let m = adaptive();
    bench_paths::<f64, 1>(c, "change/K1/f64", &m, &data);
    bench_paths::<f64, 4>(c, "change/K4/f64", &m, &data);
    bench_paths::<f64, 16>(c, "change/K16/f64", &m, &data);
    bench_paths::<f64, 32>(c, "change/K32/f64", &m, &data);
}

fn steady_state(c: &mut Criterion) {
    // After 10 steps 11 hypotheses are live, from step 15 on all 16: the
    // cost grows until then and must stay flat after.
    after::<16>(c, "steady/K16/after_10", 10);
    after::<16>(c, "steady/K16/after_100", 100);
    after::<16>(c, "steady/K16/after_100000", long_run());
}

criterion_group! {
    name = benches;
    config = config();
    targets = change_detection, steady_state
}
criterion_main!(benches);
