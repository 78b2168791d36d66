//! Change detection on a synthetic linear-Gaussian stream with known
//! switches, over many seeds (`docs/design.md#6-change-detection`; fixed seeds, asserted with margins).

use nalgebra::{Matrix4, SMatrix, SVector, Vector4};
use physalpaca::changepoint::{ChangeConfig, RunLengthPosterior};
use physalpaca::excitation::Rng;
use physalpaca::posterior::Posterior;

const N: usize = 3;
const SIGMA: f64 = 0.1;

fn prior() -> Posterior<f64, N> {
    Posterior::new(SVector::zeros(), SMatrix::identity(), Matrix4::identity() * (SIGMA * SIGMA)).unwrap()
}

struct Stream {
    rng: Rng,
    theta: SVector<f64, N>,
}

impl Stream {
    fn new(seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let theta = SVector::from_fn(|_, _| rng.normal());
        Self { rng, theta }
    }
    /// Moves θ by `size` in a random direction. With N(0, 1) features, each
    /// output then moves by `size` in root mean square: `size = 5σ` is a
    /// switch of 5 predictive standard deviations once the posterior is tight.
    fn switch(&mut self, size: f64) {
        let d: SVector<f64, N> = SVector::from_fn(|_, _| self.rng.normal());
        self.theta += d / d.norm() * size;
    }
    fn next(&mut self) -> (SMatrix<f64, 4, N>, Vector4<f64>, Vector4<f64>) {
        let phi = SMatrix::from_fn(|_, _| self.rng.normal());
        let b = Vector4::from_fn(|_, _| self.rng.normal());
        let y = phi * self.theta + b + Vector4::from_fn(|_, _| SIGMA * self.rng.normal());
        (phi, b, y)
    }
}

fn detector<const K: usize>() -> RunLengthPosterior<f64, N, K> {
    RunLengthPosterior::new(prior(), ChangeConfig::default()).unwrap()
}

#[test]
fn a_five_sigma_switch_is_detected_within_three_steps() {
    let mut delays = Vec::new();
    for seed in 0..200 {
        let mut s = Stream::new(seed);
        let mut d = detector::<16>();
        for _ in 0..100 {
            let (phi, b, y) = s.next();
            d.update(&phi, &b, &y).unwrap();
        }
        s.switch(5.0 * SIGMA);
        let mut delay = 1000;
        for t in 0..50 {
            let (phi, b, y) = s.next();
            if d.update(&phi, &b, &y).unwrap().change_detected {
                delay = t;
                break;
            }
        }
        delays.push(delay);
    }
    delays.sort_unstable();
    let (median, p90) = (delays[100], delays[180]);
    eprintln!("5σ switch, 200 seeds: median delay {median} steps, 90th percentile {p90}");
    assert!(median <= 3, "median detection delay {median} steps");
    assert!(p90 < 50, "90th percentile {p90} steps");
}

/// Alarm onsets (rising edges of `change_detected`) on a stream without a
/// change.
fn false_alarms<const K: usize>(seeds: u64, steps: usize) -> usize {
    let mut onsets = 0;
    for seed in 0..seeds {
        let mut s = Stream::new(10_000 + seed);
        let mut d = detector::<K>();
        let mut was = false;
        for _ in 0..steps {
            let (phi, b, y) = s.next();
            let now = d.update(&phi, &b, &y).unwrap().change_detected;
            onsets += usize::from(now && !was);
            was = now;
        }
    }
    onsets
}

#[test]
fn fewer_than_one_false_alarm_per_thousand_steps() {
    let (seeds, steps) = (50, 2000);
    for (k, alarms) in [(4, false_alarms::<4>(seeds, steps)), (16, false_alarms::<16>(seeds, steps))] {
        let rate = alarms as f64 * 1000.0 / (seeds as usize * steps) as f64;
        eprintln!("K = {k}: {alarms} false alarms in {} steps ({rate:.3} per 1000)", seeds as usize * steps);
        assert!(rate < 1.0, "K = {k}: {rate} false alarms per 1000 steps");
    }
}

#[test]
fn per_step_work_does_not_grow_with_time() {
    // The work of a step is one prediction and update per live hypothesis
    // plus one for the fresh one; the number of live hypotheses is pinned at
    // K from step K on, so step 10 and step 100 000 do the same work.
    let mut s = Stream::new(7);
    let mut d = detector::<8>();
    let mut at = Vec::new();
    for t in 1..=100_000 {
        let (phi, b, y) = s.next();
        d.update(&phi, &b, &y).unwrap();
        if t == 10 || t == 100_000 {
            at.push(d.active());
        }
    }
    assert_eq!(at, vec![8, 8]);
    assert_eq!(d.steps(), 100_000);
}
