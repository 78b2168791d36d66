//! Zero heap allocations per control step: a counting global allocator
//! around `act`, `observe` (estimator update and, when due, the gains'
//! refresh) and a forced cautious redesign, for the meta-learned estimator
//! with and without change detection and for `inverse-ls`, in f64 and f32.
//! `harness = false`, so no test thread allocates while we count.
#![allow(unsafe_code, missing_docs)]

use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::estimator::Estimator;
use physalpaca::lsq::InverseLeastSquares;
use physalpaca::{NetScalar, State};
use physalpaca_control::{Bayesian, Config, Controller, Identifier};

#[path = "../../physalpaca/tests/support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations;

/// Allocations during 200 closed-loop steps (with a forced redesign every 20).
fn count<T: NetScalar, I: Identifier<T>>(mut c: Controller<T, I>) -> usize {
    let plant = CartPole::new(CartPoleParams::new(T::lit(0.3), T::lit(0.7)).unwrap(), T::lit(0.05), 4).unwrap();
    let mut s = State::new(T::lit(0.0), T::lit(0.0), T::lit(0.05), T::lit(0.0));
    let before = allocations();
    let mut redesigns = 0u32;
    for k in 0..200 {
        let f = c.act(&s).unwrap();
        let next = plant.step(&s, f).unwrap();
        c.observe(&s, f, &next).unwrap();
        if k % 20 == 0 {
            redesigns += u32::from(c.redesign());
        }
        s = next;
    }
    assert!(redesigns > 0);
    allocations() - before
}

fn main() {
    let counts = [
        (
            "adaptive K=1 f64",
            count(
                Controller::new(Bayesian(Estimator::<f64, _, _>::pretrained("adaptive").unwrap()), Config::default())
                    .unwrap(),
            ),
        ),
        (
            "adaptive K=16 f64",
            count(
                Controller::new(
                    Bayesian(Estimator::<f64, _, _, 16>::pretrained("adaptive").unwrap()),
                    Config::default(),
                )
                .unwrap(),
            ),
        ),
        (
            "adaptive K=4 f32",
            count(
                Controller::new(
                    Bayesian(Estimator::<f32, _, _, 4>::pretrained("adaptive").unwrap()),
                    Config::default(),
                )
                .unwrap(),
            ),
        ),
        (
            "inverse-ls f64",
            count(Controller::new(InverseLeastSquares::new(1.0, 9.81, 0.05).unwrap(), Config::default()).unwrap()),
        ),
    ];
    for (name, n) in counts {
        println!("{name}: {n} allocations in 200 control steps");
        assert_eq!(n, 0, "{name} allocated");
    }
    println!("alloc_free: ok");
}
