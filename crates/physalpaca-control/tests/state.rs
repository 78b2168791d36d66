//! A controller saved mid-episode (its own state through serde_json, its
//! estimator's through the checksummed bytes) and restored into a fresh one
//! commands the same forces, bit for bit, as the one that kept running.

use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::estimator::Estimator;
use physalpaca::{ChangeDetectingEstimator, OnlineEstimator, State};
use physalpaca_control::{Bayesian, Config, Controller, ControllerState};

type Adaptive = Controller<f64, Bayesian<ChangeDetectingEstimator<f64>>>;

fn fresh() -> Adaptive {
    Controller::new(Bayesian(Estimator::pretrained("adaptive").unwrap()), Config::default()).unwrap()
}

/// `n` closed-loop steps from `s`; returns the forces and the last state.
fn steps(c: &mut Adaptive, plant: &CartPole<f64>, mut s: State<f64>, n: usize) -> (Vec<u64>, State<f64>) {
    let mut forces = Vec::with_capacity(n);
    for _ in 0..n {
        let f = c.act(&s).unwrap();
        let next = plant.step(&s, f).unwrap();
        c.observe(&s, f, &next).unwrap();
        forces.push(f.to_bits());
        s = next;
    }
    (forces, s)
}

#[test]
fn a_restored_controller_continues_bit_for_bit() {
    std::thread::Builder::new()
        .stack_size(256 << 20)
        .spawn(|| {
            let plant = CartPole::new(CartPoleParams::new(0.3, 0.6).unwrap(), 0.05, 4).unwrap();
            let mut a = fresh();
            let (_, s) = steps(&mut a, &plant, State::new(0.0, 0.0, 0.05, 0.0), 150);
            let json = serde_json::to_string(&a.state()).unwrap();
            let est = &a.identifier().0;
            let mut bytes = vec![0u8; est.state_len()];
            est.save_state(&mut bytes).unwrap();

            let mut b = fresh();
            b.set_state(serde_json::from_str::<ControllerState<f64>>(&json).unwrap()).unwrap();
            b.identifier_mut().0.restore_state(&bytes).unwrap();
            assert_eq!((b.mode(), b.redesigns()), (a.mode(), a.redesigns()));
            let (fa, _) = steps(&mut a, &plant, s, 150);
            let (fb, _) = steps(&mut b, &plant, s, 150);
            assert_eq!(fa, fb);

            // Settings out of range are refused, and nothing changes.
            let before = b.state();
            let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
            v["config"]["force_limit"] = (-1.0).into();
            let state: ControllerState<f64> = serde_json::from_value(v).unwrap();
            assert!(b.set_state(state).unwrap_err().to_string().contains("controller settings"));
            assert_eq!(b.state(), before);
            // So is an estimate the design cannot use (a zero median length).
            let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
            v["design"]["pole_length_median"] = 0.0.into();
            let state: ControllerState<f64> = serde_json::from_value(v).unwrap();
            assert!(b.set_state(state).unwrap_err().to_string().contains("controller estimate"));
            assert_eq!(b.state(), before);
        })
        .unwrap()
        .join()
        .unwrap();
}
