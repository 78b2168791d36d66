//! One control step: the estimator's update, the gains' refresh when due and
//! the law, for the meta-learned estimator with change detection (K = 16)
//! and without (K = 1), and for the force-space block (`force-physics`,
//! K = 16, what the README's controller examples use); and the worst case, a
//! step whose refresh runs the cautious design (five Riccati iterations,
//! each gain scored on five models).
//!
//! `cargo bench -p physalpaca-control --bench control_step`
//!
//! Besides criterion's estimates it prints the slowest of 2000 timed
//! worst-case steps, to set against a 1 kHz loop's 1 ms.

#![allow(missing_docs)] // criterion_group! generates an undocumented `pub fn`

use std::hint::black_box;
use std::time::Instant;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::estimator::Estimator;
use physalpaca::{PretrainedForce, State};
use physalpaca_control::{Bayesian, Config, Controller, Force, Identifier};

/// A controller 120 steps into a closed-loop run, and the measured
/// transition that comes next.
fn warmed<I: Identifier<f64>>(identifier: I) -> (Controller<f64, I>, State<f64>, f64, State<f64>) {
    let plant = CartPole::new(CartPoleParams::new(0.25, 0.8).unwrap(), 0.05, 4).unwrap();
    let mut c = Controller::new(identifier, Config::default()).unwrap();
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

fn adaptive<const K: usize>() -> Bayesian<Estimator<f64, &'static [f32], &'static str, K>> {
    Bayesian(Estimator::<f64, _, _, K>::pretrained("adaptive").unwrap())
}

fn step<I: Identifier<f64>>(c: &mut Controller<f64, I>, s: &State<f64>, f: f64, next: &State<f64>, redesign: bool) {
    black_box(c.observe(black_box(s), black_box(f), black_box(next)).unwrap());
    if redesign {
        black_box(c.redesign());
    }
    black_box(c.act(black_box(next)).unwrap());
}

fn bench_one<I: Identifier<f64> + Clone>(cr: &mut Criterion, name: &str, identifier: I) {
    let (c0, s, f, next) = warmed(identifier);
    cr.bench_function(&format!("control step/{name}/update + law"), |b| {
        b.iter_batched_ref(|| c0.clone(), |c| step(c, &s, f, &next, false), BatchSize::LargeInput);
    });
    cr.bench_function(&format!("control step/{name}/update + cautious redesign + law (worst case)"), |b| {
        b.iter_batched_ref(|| c0.clone(), |c| step(c, &s, f, &next, true), BatchSize::LargeInput);
    });
    let mut worst = 0.0f64;
    let mut c = c0.clone();
    for _ in 0..2000 {
        let t = Instant::now();
        step(&mut c, &s, f, &next, true);
        worst = worst.max(t.elapsed().as_secs_f64());
    }
    println!("control step/{name}: slowest of 2000 worst-case steps {:.1} µs (1 kHz budget: 1000 µs)", worst * 1e6);
}

fn redesign_alone(cr: &mut Criterion) {
    let (c0, ..) = warmed(adaptive::<1>());
    cr.bench_function("control step/cautious redesign alone", |b| {
        b.iter_batched_ref(|| c0.clone(), |c| black_box(c.redesign()), BatchSize::SmallInput);
    });
}

fn benches(c: &mut Criterion) {
    bench_one(c, "K=1", adaptive::<1>());
    bench_one(c, "K=16", adaptive::<16>());
    bench_one(c, "force-physics K=16", Force(PretrainedForce::<f64, 16>::by_name("force-physics").unwrap()));
    redesign_alone(c);
}

criterion_group!(control, benches);
criterion_main!(control);
