//! The plug-in noise form on data without sensor noise: its point scale
//! `ŝ` is floored at `posterior::SCALE_FLOOR`, so that a young hypothesis,
//! whose own predictive dominates, cannot drive it to zero. Without the
//! floor the shipped `adaptive-orth` (plug-in by default) went non-finite
//! after 298 steps of a clean rollout with K = 16.

use physalpaca::posterior::NoiseModel;
use physalpaca::{OnlineEstimator, State};

#[path = "support/rollout.rs"]
mod rollout;

type Est<const K: usize> = physalpaca::PretrainedEstimator<f64, K>;

/// `n` transitions of a pole under a multisine, without sensor noise.
fn clean(n: usize, seed: u64) -> Vec<(State<f64>, f64, State<f64>)> {
    rollout::multisine(0.3, 0.8, n, 0.0, seed)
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
