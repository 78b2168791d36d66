//! The force-space step with its default rows and filter against the earlier
//! ones, side by side in one process (issue #13: what the quadrature pole row,
//! the integral filter, the whitened rows and their compensation cost):
//!
//! ```sh
//! cargo run --release -p physalpaca-benches --example force_rows [steps] [rounds]
//! ```
//!
//! Each round times `update` over the same noise-free trajectory for the
//! defaults (`PoleRow::Quadrature`, `Smoothing::Compensated`), the whitened
//! rows alone (`Smoothing::Whiten`), the defaults until 66a1329
//! (`Smoothing::Integral`) and the earlier ones
//! (`PoleRow::Midpoint`, `Smoothing::Binomial`), in turn, at K = 1 and
//! K = 16 on the fastest kernel path. Prints the median ns per step over the
//! rounds and the ratios to the earliest.

use std::hint::black_box;
use std::time::Instant;

use physalpaca::force_space::{ForceEstimator, ForceSpaceEstimator, PoleRow, Smoothing};
use physalpaca_benches::{Transition, trajectory};

/// ns per step of one pass over `data` from the prior.
fn pass<const K: usize>(data: &[Transition<f64>], form: PoleRow, smoothing: Smoothing) -> f64 {
    let mut est = ForceSpaceEstimator::<f64, K>::standard().expect("defaults");
    est.set_pole_row(form);
    est.set_smoothing(smoothing);
    let t0 = Instant::now();
    let mut acc = 0.0;
    for t in data {
        acc += est.update(&t.state, t.force, &t.next_state).expect("step").log_likelihood;
    }
    black_box(acc);
    t0.elapsed().as_secs_f64() * 1e9 / data.len() as f64
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn compare<const K: usize>(data: &[Transition<f64>], rounds: usize) {
    let (mut comp, mut white, mut integral, mut old) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..rounds {
        comp.push(pass::<K>(data, PoleRow::Quadrature, Smoothing::Compensated));
        white.push(pass::<K>(data, PoleRow::Quadrature, Smoothing::Whiten));
        integral.push(pass::<K>(data, PoleRow::Quadrature, Smoothing::Integral));
        old.push(pass::<K>(data, PoleRow::Midpoint, Smoothing::Binomial));
    }
    let (c, w, i, o) = (median(comp), median(white), median(integral), median(old));
    println!("| {K} | {c:.0} | {w:.0} | {i:.0} | {o:.0} | {:.2}× | {:.2}× | {:.2}× |", c / w, w / o, i / o);
}

fn main() {
    let mut args = std::env::args().skip(1).map(|a| a.parse::<usize>().expect("a count"));
    let steps = args.next().unwrap_or(5000);
    let rounds = args.next().unwrap_or(15);
    let data = trajectory::<f64>(steps, 1);
    println!(
        "| K | defaults (quadrature, compensated) ns/step | quadrature, whiten | quadrature, integral | earlier (midpoint, binomial) | compensated / whiten | whiten / earlier | integral / earlier |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|");
    compare::<1>(&data, rounds);
    compare::<16>(&data, rounds);
}
