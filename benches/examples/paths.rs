//! Every kernel path side by side, interleaved: on a shared machine whose
//! speed drifts, rounds that alternate the paths (portable, avx2, avx512,
//! the nalgebra peer, portable, …) compare them under the same load.
//! Prints the median time per step of each over the rounds, and its ratio
//! to the portable path and to the peer, as a markdown table.
//!
//! ```sh
//! cargo run --release -p physalpaca-benches --example paths [ROUNDS]
//! ```
//!
//! Each round times 200 steps of each estimator, cycling through 1000
//! transitions of a simulated pole (the benches' `trajectory`). For
//! K > 1 the estimators first run 200 steps, so that every hypothesis is
//! live. Criterion (`cargo bench -p physalpaca-benches`) gives the
//! absolute numbers; this gives ratios that hold under drifting load.

use std::hint::black_box;
use std::time::Instant;

use physalpaca::estimator::Estimator;
use physalpaca::simd::KernelPath;
use physalpaca::weights::Variant;
use physalpaca::{NetScalar, OnlineEstimator};
use physalpaca_benches::peer::Peer;
use physalpaca_benches::{OwnedModel, Transition, model, trajectory};

const BLOCK: usize = 200;

/// Multiply-adds one `adaptive` f64 step needs, counted from the
/// algorithm (not from what a path executes): the network
/// 5·64 + 64·64 + 64·128; `P Φᵀ` 34·34·4; `Φμ` and the lower triangle of
/// `Φ P Φᵀ` 14·34; `W = c L⁻ᵀ` 6·34 and `μ + W z` 4·34; the downdate's
/// lower triangle 595·4.
const STEP_MULTIPLY_ADDS: f64 = (320 + 4096 + 8192 + 4624 + 476 + 204 + 136 + 2380) as f64;

/// The f64 fused multiply-add peak of one core on `path`, in multiply-adds
/// per µs, with the clock and the units × lanes it assumes: the clock
/// /proc/cpuinfo states, times 2 FMA units of the path's f64 lanes (8 on
/// AVX-512, 4 on AVX2), except AVX-512 on AMD's Zen 4 (family 25), which
/// runs a 512-bit FMA as two 256-bit halves: 1 unit of 8 lanes. Still an
/// assumption: some Xeons have one AVX-512 unit, and the clock under
/// AVX-512 load is lower.
fn fma_peak_per_us(path: KernelPath) -> Option<(f64, f64, f64, f64)> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let field =
        |name: &str| info.lines().find(|l| l.starts_with(name)).and_then(|l| l.split(':').nth(1)).map(str::trim);
    let zen4 = field("vendor_id") == Some("AuthenticAMD") && field("cpu family") == Some("25");
    let (units, lanes) = match path {
        KernelPath::Avx512 if zen4 => (1.0, 8.0),
        KernelPath::Avx512 => (2.0, 8.0),
        KernelPath::Avx2 => (2.0, 4.0),
        KernelPath::Portable => return None,
    };
    let mhz: f64 = field("cpu MHz")?.parse().ok()?;
    Some((mhz, units, lanes, mhz * units * lanes))
}

/// Something that steps: an estimator on one path, or the peer.
trait Stepper {
    fn step(&mut self, t: usize) -> f64;
}

struct Est<T: NetScalar, const K: usize> {
    est: Estimator<T, Vec<f32>, String, K>,
    data: Vec<Transition<T>>,
}

impl<T: NetScalar, const K: usize> Est<T, K> {
    fn boxed(m: &OwnedModel, path: KernelPath) -> Box<dyn Stepper> {
        let mut est = Estimator::<T, Vec<f32>, String, K>::new(m.clone()).expect("valid model");
        est.set_kernel_path(path).expect("a supported path");
        let mut s = Self { est, data: trajectory::<T>(1000, 1) };
        if K > 1 {
            for t in 0..BLOCK {
                s.step(t);
            }
        }
        Box::new(s)
    }
}

impl<T: NetScalar, const K: usize> Stepper for Est<T, K> {
    fn step(&mut self, t: usize) -> f64 {
        let d = &self.data[t % self.data.len()];
        let s = self.est.update(black_box(&d.state), black_box(d.force), black_box(&d.next_state)).expect("step");
        physalpaca::Real::widen(s.log_likelihood)
    }
}

struct PeerStep {
    peer: Peer,
    data: Vec<Transition<f64>>,
}

impl Stepper for PeerStep {
    fn step(&mut self, t: usize) -> f64 {
        let d = &self.data[t % self.data.len()];
        self.peer
            .update(black_box(&d.state), black_box(d.force), black_box(&d.next_state))
            .expect("step")
            .log_likelihood
    }
}

/// Builds one stepper on one path.
type Make = fn(&OwnedModel, KernelPath) -> Box<dyn Stepper>;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let rounds: usize = std::env::args().nth(1).map_or(30, |a| a.parse().expect("ROUNDS, a number"));
    let m = model(Variant::Adaptive).0;
    let paths: Vec<KernelPath> = KernelPath::supported().collect();
    let configs: [(&str, Make); 6] = [
        ("adaptive, K = 1, f64", Est::<f64, 1>::boxed),
        ("adaptive, K = 1, f32", Est::<f32, 1>::boxed),
        ("adaptive, K = 4, f64", Est::<f64, 4>::boxed),
        ("adaptive, K = 16, f64", Est::<f64, 16>::boxed),
        ("adaptive, K = 16, f32", Est::<f32, 16>::boxed),
        ("adaptive, K = 32, f64", Est::<f64, 32>::boxed),
    ];
    let mut peer = PeerStep { peer: Peer::new(&m), data: trajectory::<f64>(1000, 1) };
    println!("| step | {} | peer (nalgebra) |", paths.iter().map(|p| p.name()).collect::<Vec<_>>().join(" | "));
    println!("|---|{}---:|", "---:|".repeat(paths.len()));
    let mut peer_k1 = 0.0;
    let mut fastest_k1 = (KernelPath::Portable, f64::NAN);
    let mut sink = 0.0;
    for (ci, (name, make)) in configs.iter().enumerate() {
        let mut steppers: Vec<Box<dyn Stepper>> = paths.iter().map(|&p| make(&m, p)).collect();
        let with_peer = ci == 0;
        let mut times = vec![Vec::new(); steppers.len() + usize::from(with_peer)];
        let mut t0 = 0;
        for _ in 0..rounds {
            for (i, s) in steppers.iter_mut().enumerate() {
                let start = Instant::now();
                for k in 0..BLOCK {
                    sink += s.step(t0 + k);
                }
                times[i].push(start.elapsed().as_secs_f64() * 1e6 / BLOCK as f64);
            }
            if with_peer {
                let start = Instant::now();
                for k in 0..BLOCK {
                    sink += peer.step(t0 + k);
                }
                times[steppers.len()].push(start.elapsed().as_secs_f64() * 1e6 / BLOCK as f64);
            }
            t0 += BLOCK;
        }
        let med: Vec<f64> = times.into_iter().map(median).collect();
        if with_peer {
            peer_k1 = med[paths.len()];
        }
        let cells: Vec<String> = med[..paths.len()]
            .iter()
            .map(|&t| {
                let vs_peer =
                    if with_peer { format!(", {:.1}× faster than the peer", peer_k1 / t) } else { String::new() };
                format!("{t:.2} µs ({:.2}× portable{vs_peer})", med[0] / t)
            })
            .collect();
        let peer_cell = if with_peer { format!("{peer_k1:.2} µs") } else { "–".to_string() };
        println!("| {name} | {} | {peer_cell} |", cells.join(" | "));
        if ci == 0 {
            fastest_k1 = (paths[paths.len() - 1], med[paths.len() - 1]);
        }
    }
    let (path, t) = fastest_k1;
    if let Some((mhz, units, lanes, peak)) = fma_peak_per_us(path) {
        println!(
            "\nThe K = 1 f64 step on {path} does {STEP_MULTIPLY_ADDS:.0} multiply-adds in {t:.2} µs: {:.0} per µs, \
             {:.1}% of one core's f64 FMA peak ({peak:.0} per µs: {mhz:.0} MHz × {units:.0} unit{} × {lanes:.0} lanes).",
            STEP_MULTIPLY_ADDS / t,
            100.0 * STEP_MULTIPLY_ADDS / t / peak,
            if units > 1.0 { "s" } else { "" }
        );
    }
    eprintln!("({rounds} rounds of {BLOCK} steps; checksum {sink:.3e})");
}
