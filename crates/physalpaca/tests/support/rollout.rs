// Simulated transitions for the integration tests (`tests/kernel_paths.rs`,
// `tests/plugin_floor.rs`), included by `#[path]`.

use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::excitation::{MultiSine, Rng, random_state};
use physalpaca::{Real, State};

/// `n` transitions `(state, force, next)` of a pole of mass `m_p` and
/// length `l` under a multisine (dt = 0.05, 4 substeps), from a random
/// state, with Gaussian sensor noise of standard deviation `sigma` on each
/// observed next state (none drawn for `sigma = 0`).
pub fn multisine<T: Real>(m_p: f64, l: f64, n: usize, sigma: f64, seed: u64) -> Vec<(State<T>, T, State<T>)> {
    let c = T::lit;
    let mut rng = Rng::new(seed);
    let plant = CartPole::new(CartPoleParams::new(c(m_p), c(l)).unwrap(), c(0.05), 4).unwrap();
    let force = MultiSine::standard(&mut rng);
    let mut s = random_state::<T>(&mut rng);
    (0..n)
        .map(|k| {
            let f: T = force.at(k as f64 * 0.05);
            let next = plant.step(&s, f).unwrap();
            let observed = if sigma > 0.0 { next + State::from_fn(|_, _| c(sigma * rng.normal())) } else { next };
            let t = (s, f, observed);
            s = next;
            t
        })
        .collect()
}
