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
use physalpaca::weights::{self, Model, Variant};
use physalpaca::{Real, State};

/// An owned model, whatever its source.
pub type OwnedModel = Model<Vec<f32>, String>;

/// An untrained model of the compiled sizes ([`Model::untrained`], seed 9).
pub fn random_model(variant: Variant) -> OwnedModel {
    Model::untrained(variant, 9)
}

/// The shipped model of `variant` if the build embedded one, else
/// [`random_model`]; the flag says which. Its likelihood is set to Σ_ε
/// known, whatever the file records (the shipped models run an unknown
/// noise scale by default): the step the nalgebra [`peer::Peer`] computes
/// and the recorded tables timed. A bench that times the scaled step sets
/// `NoiseModel::scaled()` itself (`step_loop`'s `STEP_LOOP_NOISE=scaled`).
pub fn model(variant: Variant) -> (OwnedModel, bool) {
    let (mut m, shipped) = match weights::builtin(variant.name()) {
        Some(m) => (m.to_owned_model(), true),
        None => (random_model(variant), false),
    };
    m.noise = weights::TrainedNoise::Known;
    m.run_noise = weights::RunNoise::AsTrained;
    (m, shipped)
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
