//! What the force-space read-out costs beside its step (issue #13): one
//! K = 16 `ForceSpaceEstimator` over a noisy 1000-transition run, timing in
//! turn the update alone, then each read-out that `run` and the controller
//! make after it (the physical estimate with its medians and 90% intervals,
//! the friction medians, the one-step prediction's 90% intervals, the
//! next state with its covariance):
//!
//! ```sh
//! cargo run --release -p physalpaca-benches --example force_readout [rounds]
//! ```
//!
//! Prints the median ns per step over the rounds for each part.

use std::hint::black_box;
use std::time::Instant;

use physalpaca::excitation::{Rng, add_noise};
use physalpaca::force_space::{ForceEstimator, ForceSpaceEstimator};
use physalpaca_benches::{Transition, trajectory};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// ns per step of `part` after each update, minus nothing: the caller
/// subtracts the update-only pass.
fn pass(data: &[Transition<f64>], part: usize) -> f64 {
    let mut est = ForceSpaceEstimator::<f64, 16>::standard().expect("defaults");
    let mut acc = 0.0;
    let t0 = Instant::now();
    for t in data {
        acc += est.update(&t.state, t.force, &t.next_state).expect("step").log_likelihood;
        match part {
            1 => acc += est.physical().map_or(0.0, |e| e.pole_mass_median + e.pole_mass_interval.0),
            2 => acc += est.friction().map_or(0.0, |f| f.cart_friction),
            3 => acc += est.prediction_interval90().map_or(0.0, |i| i[0].0),
            4 => acc += est.predict(&t.next_state, t.force).map_or(0.0, |(s, _)| s[0]),
            _ => {}
        }
    }
    black_box(acc);
    t0.elapsed().as_secs_f64() * 1e9 / data.len() as f64
}

fn main() {
    let rounds: usize = std::env::args().nth(1).map_or(15, |a| a.parse().expect("rounds: a count"));
    let mut rng = Rng::new(7);
    let data: Vec<Transition<f64>> = trajectory::<f64>(1000, 3)
        .into_iter()
        .map(|t| Transition {
            state: add_noise(&t.state, 1e-3, &mut rng),
            force: t.force,
            next_state: add_noise(&t.next_state, 1e-3, &mut rng),
        })
        .collect();
    let names = ["update", "+ physical()", "+ friction()", "+ prediction_interval90()", "+ predict()"];
    let mut times = vec![Vec::new(); names.len()];
    for _ in 0..rounds {
        for (part, t) in times.iter_mut().enumerate() {
            t.push(pass(&data, part));
        }
    }
    let base = median(times[0].clone());
    println!("K = 16 force-physics, 1000 noisy transitions (σ = 1e-3), median of {rounds} rounds:");
    for (name, t) in names.iter().zip(times) {
        let m = median(t);
        println!("  {name:28} {:8.0} ns/step ({:+.0} ns over the update)", m, m - base);
    }
}
