//! The force-space estimator with a learned basis: with a basis whose
//! columns are zero it is the physics-only estimator; the loader refuses
//! files off the contract; a refused update changes nothing; f32 follows f64.

use std::collections::HashMap;

use physalpaca::changepoint::ChangeConfig;
use physalpaca::dynamics::{CartPole, CartPoleParams, LaggedActuator};
use physalpaca::excitation::{MultiSine, Rng, random_state};
use physalpaca::force_basis::{BASIS_FORMAT, ForceBasis, LearnedForceEstimator};
use physalpaca::force_space::{ForceSpaceEstimator, PoleRow, Smoothing};
use physalpaca::nominal::NominalModel;
use physalpaca::{ForceEstimator, State};
use safetensors::tensor::{Dtype, TensorView};

/// A basis file from `(name, shape, values)` and the metadata `format`.
fn file(tensors: &[(&str, Vec<usize>, Vec<f32>)], format: &str) -> Vec<u8> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(n, s, v)| ((*n).to_string(), s.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let views: Vec<(String, TensorView<'_>)> =
        bytes.iter().map(|(n, s, b)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), b).unwrap())).collect();
    let meta = HashMap::from([("format".to_string(), format.to_string())]);
    safetensors::serialize(views, Some(meta.into_iter().collect())).unwrap()
}

/// The tensors of a basis: random hidden layers, and an output layer
/// scaled by `out` (0: every learned column is zero).
fn tensors(out: f32, rng: &mut Rng) -> Vec<(&'static str, Vec<usize>, Vec<f32>)> {
    let mut r = |n: usize, s: f32| (0..n).map(|_| s * rng.normal() as f32).collect::<Vec<f32>>();
    let mut cov = vec![0.0f32; 64];
    for i in 0..8 {
        cov[i * 9] = 0.01;
    }
    vec![
        ("layers.0.weight", vec![32, 8], r(256, 0.3)),
        ("layers.0.bias", vec![32], r(32, 0.1)),
        ("layers.1.weight", vec![32, 32], r(1024, 0.2)),
        ("layers.1.bias", vec![32], r(32, 0.1)),
        ("layers.2.weight", vec![16, 32], r(512, out)),
        ("layers.2.bias", vec![16], r(16, out)),
        ("input_mean", vec![8], vec![0.0; 8]),
        ("input_std", vec![8], vec![1.0, 1.0, 1.0, 3.0, 5.0, 5.0, 5.0, 5.0]),
        ("prior_mean", vec![8], vec![0.0; 8]),
        ("prior_cov", vec![8, 8], cov),
        ("noise_var", vec![2], vec![1.39e-3, 1.20e-3]),
    ]
}

fn transitions(steps: usize, tau: f64, rng: &mut Rng) -> Vec<(State<f64>, f64, State<f64>)> {
    let plant = CartPole::new(CartPoleParams::new(0.3, 0.9).unwrap(), 0.05, 4).unwrap();
    let mut motor = LaggedActuator::new(tau).unwrap();
    let force = MultiSine::standard(rng);
    let mut s: State<f64> = random_state(rng);
    (0..steps)
        .map(|k| {
            let f = force.at(k as f64 * 0.05);
            let next = motor.step(&plant, &s, f).unwrap();
            let seen = (s + State::from_fn(|_, _| 1e-3 * rng.normal()), next);
            s = next;
            (seen.0, f, seen.1 + State::from_fn(|_, _| 1e-3 * rng.normal()))
        })
        .collect()
}

fn cart() -> NominalModel<f64> {
    NominalModel::new(1.0, 9.81, 1.0, 0.05).unwrap()
}

#[test]
fn zero_columns_are_the_physics_only_estimator() {
    // In both forms of the pole row and both filters: the learned
    // estimator's defaults (midpoint rows and the binomial filter, its
    // basis' training) and the physics-only one's (quadrature, with the
    // coupling from each one's own belief, and the whitened rows, whose
    // noise comes from each one's own belief too, compensated: the learned
    // columns are taken as free of sensor noise), the whitened rows alone
    // and the integral filter.
    for (form, smoothing) in [
        (PoleRow::Midpoint, Smoothing::Binomial),
        (PoleRow::Quadrature, Smoothing::Integral),
        (PoleRow::Quadrature, Smoothing::Whiten),
        (PoleRow::Quadrature, Smoothing::Compensated),
    ] {
        let mut rng = Rng::new(3);
        let basis = ForceBasis::from_bytes(&file(&tensors(0.0, &mut rng), BASIS_FORMAT)).unwrap();
        let mut learned = LearnedForceEstimator::<f64, 4>::new(cart(), basis.clone(), ChangeConfig::default()).unwrap();
        let (mean, cov) = ForceSpaceEstimator::<f64, 4>::standard_prior().unwrap();
        let mut plain =
            ForceSpaceEstimator::<f64, 4>::new(cart(), mean, cov, basis.noise_cov(), ChangeConfig::default()).unwrap();
        assert_eq!((learned.pole_row(), plain.pole_row()), (PoleRow::Midpoint, PoleRow::Quadrature));
        assert_eq!((learned.smoothing(), plain.smoothing()), (Smoothing::Binomial, Smoothing::Compensated));
        learned.set_pole_row(form);
        plain.set_pole_row(form);
        learned.set_smoothing(smoothing);
        plain.set_smoothing(smoothing);
        for (s, f, n) in transitions(150, 0.1, &mut rng) {
            let (a, b) = (learned.update(&s, f, &n).unwrap(), plain.update(&s, f, &n).unwrap());
            assert!((a.log_likelihood - b.log_likelihood).abs() < 1e-9 * b.log_likelihood.abs().max(1.0));
            assert_eq!(a.change_detected, b.change_detected);
        }
        let (a, b) = (learned.physical().unwrap(), plain.physical().unwrap());
        assert!((a.pole_mass - b.pole_mass).abs() < 1e-10 && (a.pole_length - b.pole_length).abs() < 1e-10);
        assert!((a.pole_mass_std - b.pole_mass_std).abs() < 1e-10);
    }
}

#[test]
fn learned_columns_change_the_fit_and_f32_follows_f64() {
    let mut rng = Rng::new(4);
    let basis = ForceBasis::from_bytes(&file(&tensors(0.5, &mut rng), BASIS_FORMAT)).unwrap();
    let mut wide = LearnedForceEstimator::<f64>::standard(basis.clone()).unwrap();
    let mut narrow = LearnedForceEstimator::<f32>::standard(basis).unwrap();
    let mut plain = ForceSpaceEstimator::<f64>::standard().unwrap();
    for (s, f, n) in transitions(200, 0.1, &mut rng) {
        wide.update(&s, f, &n).unwrap();
        plain.update(&s, f, &n).unwrap();
        narrow.update(&s.cast(), f as f32, &n.cast()).unwrap();
    }
    let (w, p, n) = (wide.physical().unwrap(), plain.physical().unwrap(), narrow.physical().unwrap());
    assert!((w.pole_mass - p.pole_mass).abs() > 1e-4, "the learned columns had no effect");
    assert!((f64::from(n.pole_mass) / w.pole_mass - 1.0).abs() < 1e-3);
    assert!((f64::from(n.pole_length) / w.pole_length - 1.0).abs() < 1e-3);
    // A refused update leaves the estimator as it was.
    let before = wide.clone();
    assert!(wide.update(&State::new(0.0, f64::NAN, 0.0, 0.0), 1.0, &State::zeros()).is_err());
    assert_eq!(wide, before);
    // Reset: back to the prior, the force history at rest.
    wide.reset();
    assert_eq!(wide.count(), 0);
}

#[test]
fn the_loader_refuses_what_is_off_the_contract() {
    let mut rng = Rng::new(5);
    let good = tensors(0.5, &mut rng);
    assert!(ForceBasis::from_bytes(&file(&good, BASIS_FORMAT)).is_ok());
    let with = |name: &str, shape: Vec<usize>, values: Vec<f32>| {
        let mut t = good.clone();
        let i = t.iter().position(|(n, _, _)| *n == name).unwrap();
        t[i] = (t[i].0, shape, values);
        t
    };
    let mut indefinite = vec![0.0f32; 64];
    indefinite[0] = -1.0;
    let cases = [
        ("format", file(&good, "physalpaca-force-basis/0")),
        ("missing", file(&good[..10], BASIS_FORMAT)),
        ("shape", file(&with("input_mean", vec![7], vec![0.0; 7]), BASIS_FORMAT)),
        ("nan", file(&with("prior_mean", vec![8], vec![f32::NAN; 8]), BASIS_FORMAT)),
        ("std", file(&with("input_std", vec![8], vec![0.0; 8]), BASIS_FORMAT)),
        ("noise", file(&with("noise_var", vec![2], vec![1e-3, -1e-3]), BASIS_FORMAT)),
        ("indefinite", file(&with("prior_cov", vec![8, 8], indefinite), BASIS_FORMAT)),
    ];
    for (what, bytes) in cases {
        let err = ForceBasis::from_bytes(&bytes).expect_err(what);
        assert!(err.to_string().starts_with("weights refused: "), "{what}: {err}");
    }
    let bytes = file(&good, BASIS_FORMAT);
    for cut in [0, 5, 8, 64, bytes.len() - 1] {
        assert!(ForceBasis::from_bytes(&bytes[..cut]).is_err(), "cut at {cut}");
    }
    let mut extra = good.clone();
    extra.push(("bonus", vec![1], vec![0.0]));
    assert!(ForceBasis::from_bytes(&file(&extra, BASIS_FORMAT)).unwrap_err().to_string().contains("bonus"));
}

#[test]
fn by_name_is_the_standard_estimator_with_the_given_detector() {
    use physalpaca::PretrainedForce;
    let config = ChangeConfig { hazard: 0.05, threshold: 0.7, ..ChangeConfig::default() };
    let mut physics = PretrainedForce::<f64, 4>::by_name_with("force-physics", config).unwrap();
    let mut learned = PretrainedForce::<f64, 4>::by_name_with("force-learned", config).unwrap();
    let mut physics_ref = ForceSpaceEstimator::<f64, 4>::standard_with(config).unwrap();
    let mut learned_ref =
        LearnedForceEstimator::<f64, 4>::standard_with(ForceBasis::builtin("force-learned").unwrap(), config).unwrap();
    assert!(matches!(physics, PretrainedForce::Physics(_)) && matches!(learned, PretrainedForce::Learned(_)));
    let mut rng = Rng::new(31);
    for (s, f, n) in transitions(60, 0.1, &mut rng) {
        let (a, b) = (physics.update(&s, f, &n).unwrap(), physics_ref.update(&s, f, &n).unwrap());
        assert_eq!(a.log_likelihood.to_bits(), b.log_likelihood.to_bits());
        assert_eq!(a.change_prob.to_bits(), b.change_prob.to_bits());
        let (a, b) = (learned.update(&s, f, &n).unwrap(), learned_ref.update(&s, f, &n).unwrap());
        assert_eq!(a.log_likelihood.to_bits(), b.log_likelihood.to_bits());
    }
    assert_eq!(physics.physical().unwrap(), physics_ref.physical().unwrap());
    assert_eq!(learned.physical().unwrap(), learned_ref.physical().unwrap());
    assert_eq!((physics.dim(), learned.dim(), learned.max_hypotheses()), (6, 14, 4));
    // The detector settings reach the estimator: another hazard, another density.
    let mut plain = PretrainedForce::<f64, 4>::by_name("force-physics").unwrap();
    let (s, f, n) = transitions(3, 0.0, &mut Rng::new(2))[2];
    let mut other = physics_ref.clone();
    other.reset();
    plain.update(&s, f, &n).unwrap();
    other.update(&s, f, &n).unwrap();
    plain.update(&s, f, &n).unwrap();
    assert_ne!(plain.change_prob().to_bits(), other.update(&s, f, &n).unwrap().change_prob.to_bits());
    for bad in ["adaptive", "force", ""] {
        let err = PretrainedForce::<f64>::by_name(bad).unwrap_err().to_string();
        assert!(err.contains("`name`") && err.contains("\"force-physics\" or \"force-learned\""), "{err}");
    }
    assert_eq!(PretrainedForce::<f64>::names().collect::<Vec<_>>(), ["force-physics", "force-learned"]);
}
