//! Runs the estimator for a number of steps, for a profiler (valgrind's
//! callgrind counts instructions reproducibly):
//!
//! ```sh
//! cargo build --release -p physalpaca-benches --example step_loop
//! valgrind --tool=callgrind target/release/examples/step_loop adaptive 1 f64 2000
//! ```
//!
//! Arguments: variant, K (1, 4, 16, 32), scalar (f32 with K = 1 or 16, f64), steps. With
//! `STEP_LOOP_NOISE=scaled` in the environment the estimator runs with an
//! unknown noise scale (`NoiseModel::scaled()`), with `STEP_LOOP_NOISE=plugin`
//! with that scale plugged into the θ update (`NoiseModel::plug_in()`), otherwise with the known
//! noise of the model. `STEP_LOOP_KERNELS=portable` (or `avx2`, `avx512`)
//! forces a kernel path; valgrind hides AVX-512 from the program, so
//! under callgrind the default is the AVX2 path. `STEP_LOOP_SHAPE=none`
//! turns the model's noise shape off (Σ_ε at every state).
//! `STEP_LOOP_FORGETTING=0.99` and `STEP_LOOP_Q=1e-5` set a forgetting
//! factor and a relative process noise.

use physalpaca::NetScalar;
use physalpaca::OnlineEstimator;
use physalpaca::estimator::Estimator;
use physalpaca::posterior::NoiseModel;
use physalpaca::weights::Variant;
use physalpaca_benches::peer::Peer;
use physalpaca_benches::{OwnedModel, model, trajectory};

fn run<T: NetScalar, const K: usize>(m: OwnedModel, steps: usize) -> f64 {
    let data = trajectory::<T>(1000, 1);
    let mut est = Estimator::<T, Vec<f32>, String, K>::new(m).expect("valid model");
    if let Ok(name) = std::env::var("STEP_LOOP_KERNELS") {
        let path = physalpaca::simd::KernelPath::from_name(&name).expect("STEP_LOOP_KERNELS: a kernel path name");
        est.set_kernel_path(path).expect("a supported kernel path");
    }
    match std::env::var("STEP_LOOP_NOISE").as_deref() {
        Ok("scaled") => est.set_noise_model(NoiseModel::scaled()).expect("valid noise model"),
        Ok("plugin") => est.set_noise_model(NoiseModel::plug_in()).expect("valid noise model"),
        Ok(other) => panic!("STEP_LOOP_NOISE: scaled or plugin, not {other:?}"),
        Err(_) => {}
    }
    if std::env::var("STEP_LOOP_SHAPE").is_ok_and(|v| v == "none") {
        est.set_noise_shape(None).expect("None is always accepted");
    }
    if let Ok(v) = std::env::var("STEP_LOOP_FORGETTING") {
        est.set_forgetting(T::lit(v.parse().expect("STEP_LOOP_FORGETTING: a number"))).expect("valid forgetting");
    }
    if let Ok(v) = std::env::var("STEP_LOOP_Q") {
        est.set_process_noise(T::lit(v.parse().expect("STEP_LOOP_Q: a number"))).expect("valid process noise");
    }
    let mut acc = 0.0;
    for k in 0..steps {
        let t = &data[k % data.len()];
        acc += est.update(&t.state, t.force, &t.next_state).expect("step").log_likelihood.widen();
    }
    acc
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |i: usize, default: &str| args.get(i).cloned().unwrap_or_else(|| default.to_owned());
    let name = arg(1, "adaptive");
    let k: usize = arg(2, "1").parse().expect("K");
    let scalar = arg(3, "f64");
    let steps: usize = arg(4, "2000").parse().expect("steps");
    if name == "peer" {
        let data = trajectory::<f64>(1000, 1);
        let mut p = Peer::new(&model(Variant::Adaptive).0);
        let acc: f64 = (0..steps)
            .map(|k| {
                let t = &data[k % data.len()];
                p.update(&t.state, t.force, &t.next_state).expect("step").log_likelihood
            })
            .sum();
        println!("peer: {steps} steps, sum of log likelihoods {acc}");
        return;
    }
    let variant = Variant::from_name(&name).expect("a variant name or `peer`");
    let m = model(variant).0;
    let acc = match (k, scalar.as_str()) {
        (1, "f64") => run::<f64, 1>(m, steps),
        (1, "f32") => run::<f32, 1>(m, steps),
        (4, "f64") => run::<f64, 4>(m, steps),
        (16, "f64") => run::<f64, 16>(m, steps),
        (16, "f32") => run::<f32, 16>(m, steps),
        (32, "f64") => run::<f64, 32>(m, steps),
        _ => panic!("K in 1, 4, 16, 32 (f64), or K = 1, 16 with f32"),
    };
    println!("{name} K={k} {scalar}: {steps} steps, sum of log likelihoods {acc}");
}
