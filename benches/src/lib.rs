//! Shared inputs of the criterion benches (`benches/step.rs`) and the
//! straightforward nalgebra peer the estimator is measured against.
//!
//! Timing does not depend on the weights' values, so the benches use the
//! shipped `adaptive` model when it exists and an untrained model of the
//! compiled sizes otherwise ([`model`]).
#![allow(non_snake_case)]

pub mod peer;

use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::excitation::{MultiSine, Rng};
use physalpaca::weights::{self, Activation, HIDDEN, INPUT, Layer, Model, N_PHI, Variant};
use physalpaca::{Real, State};

/// An owned model, whatever its source.
pub type OwnedModel = Model<Vec<f32>, String>;

/// An untrained model of the compiled sizes: random weights, a diagonal
/// prior and noise (as `crates/physalpaca/tests/alloc_free.rs` builds it).
pub fn random_model(variant: Variant) -> OwnedModel {
    let mut rng = Rng::new(9);
    let mut rand = |n: usize, s: f64| (0..n).map(|_| (s * rng.normal()) as f32).collect::<Vec<f32>>();
    let p = variant.dim();
    let mut prior_cov = vec![0.0f32; p * p];
    for i in 0..p {
        prior_cov[i * p + i] = 0.1;
    }
    let mut noise_cov = [0.0f32; 16];
    for i in 0..4 {
        noise_cov[i * 5] = 1e-3;
    }
    Model {
        variant,
        activation: Activation::Tanh,
        dt: 0.05,
        m_c: 1.0,
        g: 9.81,
        l_est: 1.0,
        layers: [
            Layer { weight: rand(HIDDEN * INPUT, 0.3), bias: rand(HIDDEN, 0.1) },
            Layer { weight: rand(HIDDEN * HIDDEN, 0.1), bias: rand(HIDDEN, 0.1) },
            Layer { weight: rand(4 * N_PHI * HIDDEN, 0.01), bias: rand(4 * N_PHI, 0.01) },
        ],
        input_mean: [0.0; INPUT],
        input_std: [1.0; INPUT],
        prior_mean: vec![0.1; p],
        prior_cov,
        noise_cov,
        theta_guess: [0.3, 0.3],
        metadata: String::new(),
    }
}

/// The shipped model of `variant` if the build embedded one, else
/// [`random_model`]; the flag says which.
pub fn model(variant: Variant) -> (OwnedModel, bool) {
    match weights::builtin(variant.name()) {
        Some(m) => (m.to_owned_model(), true),
        None => (random_model(variant), false),
    }
}

/// A transition `state —force→ next_state`.
#[derive(Debug, Clone, Copy)]
pub struct Transition<T: Real> {
    /// s
    pub state: State<T>,
    /// F
    pub force: T,
    /// s'
    pub next_state: State<T>,
}

/// `n` transitions of a simulated pole (`m_p = 0.3`, `l = 0.8`, dt = 0.05,
/// 4 RK4 sub-steps) under the protocol's multisine force, from a random
/// start.
///
/// # Panics
///
/// Only if the simulator refuses its own constants or diverges.
pub fn trajectory<T: Real>(n: usize, seed: u64) -> Vec<Transition<T>> {
    let c = T::lit;
    let mut rng = Rng::new(seed);
    let plant = CartPole::new(CartPoleParams::new(c(0.3), c(0.8)).expect("valid"), c(0.05), 4).expect("valid");
    let force = MultiSine::standard(&mut rng);
    let mut s = physalpaca::excitation::random_state::<T>(&mut rng);
    (0..n)
        .map(|k| {
            let f: T = force.at(k as f64 * 0.05);
            let next = plant.step(&s, f).expect("finite");
            let t = Transition { state: s, force: f, next_state: next };
            s = next;
            t
        })
        .collect()
}
