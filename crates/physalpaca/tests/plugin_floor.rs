//! The plug-in noise form on data without sensor noise: its point scale
//! `ŝ` is floored at `posterior::SCALE_FLOOR`, so that a young hypothesis,
//! whose own predictive dominates, cannot drive it to zero. Without the
//! floor the shipped `adaptive-orth` (plug-in by default) went non-finite
//! after 298 steps of a clean rollout with K = 16.

use physalpaca::excitation::{MultiSine, Rng, random_state};
use physalpaca::posterior::NoiseModel;
use physalpaca::{OnlineEstimator, State};

type Est<const K: usize> = physalpaca::PretrainedEstimator<f64, K>;

/// `n` transitions of a pole under a multisine, without sensor noise.
fn clean(n: usize, seed: u64) -> Vec<(State<f64>, f64, State<f64>)> {
    let mut rng = Rng::new(seed);
    let params = physalpaca::dynamics::CartPoleParams::new(0.3, 0.8).unwrap();
    let plant = physalpaca::dynamics::CartPole::new(params, 0.05, 4).unwrap();
    let force = MultiSine::standard(&mut rng);
    let mut s = random_state::<f64>(&mut rng);
    (0..n)
        .map(|k| {
            let f: f64 = force.at(k as f64 * 0.05);
            let next = plant.step(&s, f).unwrap();
            let t = (s, f, next);
            s = next;
            t
        })
        .collect()
}

#[test]
fn the_plug_in_form_runs_noise_free_data_with_change_detection() {
    for name in ["adaptive-orth", "adaptive-friction", "alpaca", "adaptive", "residual"] {
        for seed in [1, 2, 3] {
            let mut est = Est::<16>::pretrained(name).unwrap();
            est.set_noise_model(NoiseModel::plug_in()).unwrap();
            for (k, (s, f, next)) in clean(2000, seed).iter().enumerate() {
                let step = est.update(s, *f, next).unwrap_or_else(|e| panic!("{name}, seed {seed}, step {k}: {e}"));
                assert!(step.log_likelihood.is_finite() && step.noise_scale > 0.0, "{name} {seed} {k}");
                assert!(step.prediction.cov.iter().all(|x| x.is_finite()), "{name} {seed} {k}");
            }
        }
    }
}
