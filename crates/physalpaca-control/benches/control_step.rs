//! One control step: the estimator's update, the gains' refresh when due and
//! the law, for the meta-learned estimator with change detection (K = 16)
//! and without (K = 1); and the worst case, a step whose refresh runs the
//! cautious design (five Riccati iterations, each gain scored on five models).
//!
//! `cargo bench -p physalpaca-control --bench control_step`
//!
//! Besides criterion's estimates it prints the slowest of 2000 timed
//! worst-case steps, to set against a 1 kHz loop's 1 ms.

#![allow(missing_docs)] // criterion_group! generates an undocumented `pub fn`

use std::hint::black_box;
use std::time::Instant;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use physalpaca::State;
use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::estimator::Estimator;
use physalpaca_control::{Bayesian, Config, Controller, Identifier};

type Ctl<const K: usize> = Controller<f64, Bayesian<Estimator<f64, &'static [f32], &'static str, K>>>;

/// A controller 120 steps into a closed-loop run, and the measured
/// transition that comes next.
fn warmed<const K: usize>() -> (Ctl<K>, State<f64>, f64, State<f64>) {
    let plant = CartPole::new(CartPoleParams::new(0.25, 0.8).unwrap(), 0.05, 4).unwrap();
    let est = Estimator::<f64, _, _, K>::pretrained("adaptive").unwrap();
    let mut c = Controller::new(Bayesian(est), Config::default()).unwrap();
    let mut s = State::new(0.0, 0.0, 0.05, 0.0);
    for _ in 0..120 {
        let f = c.act(&s).unwrap();
        let next = plant.step(&s, f).unwrap();
        c.observe(&s, f, &next).unwrap();
        s = next;
    }
    let f = c.act(&s).unwrap();
    let next = plant.step(&s, f).unwrap();
    (c, s, f, next)
}

fn step<const K: usize, I: Identifier<f64>>(
    c: &mut Controller<f64, I>,
    s: &State<f64>,
    f: f64,
    next: &State<f64>,
    redesign: bool,
) {
    black_box(c.observe(black_box(s), black_box(f), black_box(next)).unwrap());
    if redesign {
        black_box(c.redesign());
    }
    black_box(c.act(black_box(next)).unwrap());
}

fn bench_k<const K: usize>(cr: &mut Criterion) {
    let (c0, s, f, next) = warmed::<K>();
    cr.bench_function(&format!("control step/K={K}/update + law"), |b| {
        b.iter_batched_ref(|| c0.clone(), |c| step::<K, _>(c, &s, f, &next, false), BatchSize::LargeInput);
    });
    cr.bench_function(&format!("control step/K={K}/update + cautious redesign + law (worst case)"), |b| {
        b.iter_batched_ref(|| c0.clone(), |c| step::<K, _>(c, &s, f, &next, true), BatchSize::LargeInput);
    });
    let mut worst = 0.0f64;
    let mut c = c0.clone();
    for _ in 0..2000 {
        let t = Instant::now();
        step::<K, _>(&mut c, &s, f, &next, true);
        worst = worst.max(t.elapsed().as_secs_f64());
    }
    println!("control step/K={K}: slowest of 2000 worst-case steps {:.1} µs (1 kHz budget: 1000 µs)", worst * 1e6);
}

fn redesign_alone(cr: &mut Criterion) {
    let (c0, ..) = warmed::<1>();
    cr.bench_function("control step/cautious redesign alone", |b| {
        b.iter_batched_ref(|| c0.clone(), |c| black_box(c.redesign()), BatchSize::SmallInput);
    });
}

fn benches(c: &mut Criterion) {
    bench_k::<1>(c);
    bench_k::<16>(c);
    redesign_alone(c);
}

criterion_group!(control, benches);
criterion_main!(control);
