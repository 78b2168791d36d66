//! The weights loader against docs/weights.md: valid files load and run;
//! every kind of malformed or hostile file is refused with a message, never
//! a panic.

use nalgebra::SMatrix;
use physalpaca::OnlineEstimator;
use physalpaca::State;
use physalpaca::estimator::Estimator;
use physalpaca::excitation::Rng;
use physalpaca::weights::{self, HIDDEN, INPUT, N_PHI, Variant};
use serde_json::{Value, json};

/// The estimator's posterior mean and covariance.
fn belief<S: AsRef<[f32]>, M: AsRef<str>>(est: &Estimator<f64, S, M>) -> (Vec<f64>, Vec<f64>) {
    let p = est.dim();
    let (mut mean, mut cov) = (vec![0.0; p], vec![0.0; p * p]);
    est.posterior_into(&mut mean, &mut cov).unwrap();
    (mean, cov)
}

fn metadata(variant: &str) -> Value {
    json!({
        "format_version": 1, "variant": variant, "dt": 0.05, "m_c": 1.0, "g": 9.81, "l_est": 1.0,
        "layer_sizes": [5, 64, 64, 128], "n_phi": 32, "activation": "tanh", "input_scaling": "standardize",
        "nominal_prior": {"mean": [0.3, 0.3], "cov": [[0.0133, 0.0133], [0.0133, 0.0219]]},
        "training_ranges": {"pole_mass": [0.1, 0.5], "pole_length": [0.5, 1.5], "cart_friction": [0, 0], "pivot_damping": [0, 0]},
        "scenario": "clean", "noise_std": 0.001, "lambda_param": 1.0, "lambda_orth": 0.0, "iters": 10, "seed": 0,
        "command": "physalpaca-train fit --variant x --out y"
    })
}

/// Random tensors of the contract's shapes (a valid, untrained model).
fn tensors(variant: &str, seed: u64) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let mut rng = Rng::new(seed);
    let p = Variant::from_name(variant).unwrap().dim();
    let mut rand = |n: usize, s: f64| (0..n).map(|_| (s * rng.normal()) as f32).collect::<Vec<_>>();
    let mut t = vec![
        ("layers.0.weight".into(), vec![HIDDEN, INPUT], rand(HIDDEN * INPUT, 0.4)),
        ("layers.0.bias".into(), vec![HIDDEN], rand(HIDDEN, 0.1)),
        ("layers.1.weight".into(), vec![HIDDEN, HIDDEN], rand(HIDDEN * HIDDEN, 0.12)),
        ("layers.1.bias".into(), vec![HIDDEN], rand(HIDDEN, 0.1)),
        ("layers.2.weight".into(), vec![4 * N_PHI, HIDDEN], rand(4 * N_PHI * HIDDEN, 0.01)),
        ("layers.2.bias".into(), vec![4 * N_PHI], rand(4 * N_PHI, 0.01)),
        ("input_mean".into(), vec![INPUT], vec![0.0; INPUT]),
        ("input_std".into(), vec![INPUT], vec![1.0, 0.7, 0.7, 2.0, 5.0]),
        ("prior_mean".into(), vec![p], rand(p, 0.1)),
    ];
    let mut cov = vec![0.0f32; p * p];
    for i in 0..p {
        cov[i * p + i] = 0.5;
    }
    if p == 2 + N_PHI {
        cov[0] = 0.0133;
        cov[1] = 0.0133;
        cov[p] = 0.0133;
        cov[p + 1] = 0.0219;
    }
    t.push(("prior_cov".into(), vec![p, p], cov));
    let mut noise = vec![0.0f32; 16];
    for (i, v) in [1e-5, 1e-3, 1e-5, 1e-2].into_iter().enumerate() {
        noise[i * 5] = v;
    }
    t.push(("noise_cov".into(), vec![4, 4], noise));
    if variant == "residual" {
        t.push(("theta_guess".into(), vec![2], vec![0.3, 0.3]));
    }
    t
}

/// A safetensors file from parts; `dtype` ("F32" or "F64") is the type the
/// values are written in.
fn encode(tensors: &[(String, Vec<usize>, Vec<f32>)], meta: &Value, dtype: &str) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    let mut data = Vec::new();
    for (name, shape, values) in tensors {
        let begin = data.len();
        for v in values {
            if dtype == "F64" {
                data.extend_from_slice(&f64::from(*v).to_le_bytes());
            } else {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
        header.insert(name.clone(), json!({"dtype": dtype, "shape": shape, "data_offsets": [begin, data.len()]}));
    }
    header.insert("__metadata__".into(), json!({"physalpaca": meta.to_string()}));
    let header = Value::Object(header).to_string();
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&data);
    out
}

fn valid(variant: &str) -> Vec<u8> {
    encode(&tensors(variant, 1), &metadata(variant), "F32")
}

fn refused(bytes: &[u8], needle: &str) {
    match weights::from_bytes(bytes) {
        Ok(_) => panic!("accepted a file that should be refused for `{needle}`"),
        Err(e) => assert!(e.to_string().contains(needle), "message `{e}` does not mention `{needle}`"),
    }
}

#[test]
fn valid_files_load_and_run_for_every_variant() {
    for v in Variant::ALL {
        let model = weights::from_bytes(&valid(v.name())).unwrap();
        assert_eq!(model.variant, v);
        let mut est = Estimator::<f64, _, _>::new(model).unwrap();
        assert_eq!(est.dim(), v.dim());
        let s = State::new(0.0, 0.1, 0.5, -0.2);
        let step = est.update(&s, 1.0, &State::new(0.005, 0.15, 0.49, -0.4)).unwrap();
        assert!(step.log_likelihood.is_finite());
        assert_eq!(est.count(), 1);
        assert_eq!(est.physical().is_some(), v.is_adaptive());
        let mut phi = vec![0.0; 4 * v.dim()];
        let b = est.features_into(&s, 1.0, &mut phi).unwrap();
        // y's predictive mean is Φμ + b with the current posterior mean.
        let pred = est.predict(&s, 1.0).unwrap();
        let (mu, _) = belief(&est);
        for i in 0..4 {
            let m: f64 = (0..v.dim()).map(|j| phi[i + 4 * j] * mu[j]).sum::<f64>() + b[i];
            assert!((m - pred.mean[i]).abs() < 1e-12);
        }
    }
}

#[test]
fn refuses_wrong_structure() {
    let v = "adaptive";
    let t = tensors(v, 2);
    let m = metadata(v);
    // Wrong variant for the tensors: alpaca expects N = 32, not 34.
    let mut other = m.clone();
    other["variant"] = json!("alpaca");
    refused(&encode(&t, &other, "F32"), "prior_mean");
    let mut unknown = m.clone();
    unknown["variant"] = json!("maml");
    refused(&encode(&t, &unknown, "F32"), "unknown variant");
    refused(&encode(&t, &m, "F64"), "dtype F64");
    let mut wrong_shape = t.clone();
    wrong_shape[4].1 = vec![64, 128];
    refused(&encode(&wrong_shape, &m, "F32"), "layers.2.weight");
    let mut extra = t.clone();
    extra.push(("theta_guess".into(), vec![2], vec![0.0, 0.0]));
    refused(&encode(&extra, &m, "F32"), "unexpected tensor `theta_guess`");
    refused(&encode(&t[1..], &m, "F32"), "`layers.0.weight` is missing");
    let mut nan = t.clone();
    nan[3].2[7] = f32::NAN;
    refused(&encode(&nan, &m, "F32"), "non-finite");
    let mut zero_std = t.clone();
    zero_std[7].2[2] = 0.0;
    refused(&encode(&zero_std, &m, "F32"), "input_std");
}

#[test]
fn refuses_wrong_metadata() {
    let v = "residual";
    let t = tensors(v, 3);
    for (key, value, needle) in [
        ("format_version", json!(2), "format_version"),
        ("n_phi", json!(16), "n_phi"),
        ("layer_sizes", json!([5, 32, 32, 128]), "layer_sizes"),
        ("activation", json!("gelu"), "activation"),
        ("dt", json!(-0.05), "dt"),
        ("dt", json!("fast"), "dt"),
        ("scenario", json!("windy"), "scenario"),
        ("input_scaling", json!("none"), "input_scaling"),
        ("seed", json!(-1), "seed"),
    ] {
        let mut m = metadata(v);
        m[key] = value;
        refused(&encode(&t, &m, "F32"), needle);
    }
    let mut extra = metadata(v);
    extra["learning_rate"] = json!(0.001);
    refused(&encode(&t, &extra, "F32"), "unknown metadata key `learning_rate`");
    let mut missing = metadata(v);
    missing.as_object_mut().unwrap().remove("command");
    refused(&encode(&t, &missing, "F32"), "`command` is missing");
}

#[test]
fn the_recorded_likelihood_is_the_estimators_noise_model() {
    use physalpaca::posterior::NoiseModel;
    use physalpaca::weights::TrainedNoise;
    let v = "adaptive";
    let t = tensors(v, 4);
    let known = weights::from_bytes(&valid(v)).unwrap();
    assert_eq!(known.noise, TrainedNoise::Known);
    assert_eq!(Estimator::<f64, _, _>::new(known).unwrap().noise_model(), NoiseModel::Known);
    let mut m = metadata(v);
    m["noise_model"] = json!("scaled");
    m["scale_prior"] = json!({"shape": 3.0, "rate": 2.5, "discount": 0.9});
    m["task_options"] = json!({"noise_std_range": [0.001, 0.01], "friction_zero_prob": 0.25, "horizon": 80});
    let scaled = weights::from_bytes(&encode(&t, &m, "F32")).unwrap();
    assert_eq!(scaled.noise, TrainedNoise::Scaled { shape: 3.0, rate: 2.5, discount: 0.9 });
    let est = Estimator::<f32, _, _>::new(scaled).unwrap();
    assert_eq!(est.noise_model(), NoiseModel::Scaled { shape: 3.0f32, rate: 2.5, discount: 0.9 });
    for (key, value, needle) in [
        ("noise_model", json!("laplace"), "unknown noise_model"),
        ("noise_model", json!(1), "`noise_model` must be a string"),
        ("scale_prior", json!({"shape": 1.0, "rate": 2.0, "discount": 0.9}), "shape > 1"),
        ("scale_prior", json!({"shape": 2.0, "rate": 2.0, "discount": 1.5}), "discount <= 1"),
        ("scale_prior", json!({"shape": 2.0, "rate": 2.0}), "{shape, rate, discount}"),
        ("task_options", json!({"wind": 3}), "unknown task option `wind`"),
        ("task_options", json!({"initial_speed": [3, "fast"]}), "task option `initial_speed`"),
        ("task_options", json!([1, 2]), "`task_options` must be an object"),
    ] {
        let mut bad = m.clone();
        bad[key] = value;
        refused(&encode(&t, &bad, "F32"), needle);
    }
    let mut orphan = metadata(v);
    orphan["scale_prior"] = json!({"shape": 3.0, "rate": 2.5, "discount": 0.9});
    refused(&encode(&t, &orphan, "F32"), "applies only with noise_model `scaled`");
    let mut bare = metadata(v);
    bare["noise_model"] = json!("scaled");
    refused(&encode(&t, &bare, "F32"), "needs `scale_prior`");
}

#[test]
fn a_recorded_plug_in_form_is_the_default_and_only_on_a_learned_scale() {
    use physalpaca::posterior::NoiseModel;
    use physalpaca::weights::RunNoise;
    let v = "adaptive";
    let t = tensors(v, 5);
    let mut m = metadata(v);
    m["noise_model"] = json!("scaled");
    m["scale_prior"] = json!({"shape": 3.0, "rate": 2.5, "discount": 0.9});
    let as_trained = weights::from_bytes(&encode(&t, &m, "F32")).unwrap();
    assert_eq!(as_trained.run_noise, RunNoise::AsTrained);
    m["run_noise_model"] = json!({"model": "plugin", "command": "physalpaca-train noise-form --weights x",
                                  "log_score": {"scaled": 3.1, "plugin": 3.2}});
    let plug = weights::from_bytes(&encode(&t, &m, "F32")).unwrap();
    assert_eq!(plug.run_noise, RunNoise::PlugIn);
    let est = Estimator::<f64, _, _>::new(plug.clone()).unwrap();
    assert_eq!(est.noise_model(), NoiseModel::PlugIn { shape: 3.0, rate: 2.5, discount: 0.9 });
    // The compiled-in form carries it too.
    let mut src = String::new();
    weights::write_static_model(&plug, "plug", &mut src).unwrap();
    assert!(src.contains("run_noise: ::physalpaca::weights::RunNoise::PlugIn"), "{src:.200}");
    for (value, needle) in [
        (json!("plugin"), "must be an object"),
        (json!({"model": "laplace"}), "unknown run_noise_model.model `laplace` (expected scaled or plugin)"),
        (json!({"model": 3}), "needs `model`"),
        (json!({"command": "x"}), "needs `model`"),
        (json!({"model": "plugin", "command": 1}), "`run_noise_model.command` must be a string"),
        (json!({"model": "plugin", "log_score": 1}), "`run_noise_model.log_score` must be an object"),
        (json!({"model": "plugin", "wind": 1}), "unknown key `wind` in metadata `run_noise_model`"),
    ] {
        let mut bad = m.clone();
        bad["run_noise_model"] = value;
        refused(&encode(&t, &bad, "F32"), needle);
    }
    // A file trained with known noise has no scale to plug in.
    let mut known = metadata(v);
    known["run_noise_model"] = json!({"model": "plugin"});
    refused(&encode(&t, &known, "F32"), "`run_noise_model` needs noise_model `scaled`");
    // The conjugate form, recorded as chosen, is the trained one.
    m["run_noise_model"] = json!({"model": "scaled"});
    assert_eq!(weights::from_bytes(&encode(&t, &m, "F32")).unwrap().run_noise, RunNoise::AsTrained);
}

#[test]
fn refuses_truncated_and_hostile_files() {
    let good = valid("alpaca");
    // Every prefix of the file is refused, none panics.
    for cut in (0..good.len()).step_by(97).chain([good.len() - 1]) {
        assert!(weights::from_bytes(&good[..cut]).is_err(), "prefix of {cut} bytes accepted");
    }
    refused(&good[..5], "truncated");
    // A header length that claims the whole address space.
    let mut huge = good.clone();
    huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    refused(&huge, "not a safetensors file");
    refused(&huge, "exceeds the limit");
    let mut not_json = good.clone();
    not_json[8] = b'x';
    refused(&not_json, "not a safetensors file");
    let mut long = good.clone();
    long[..8].copy_from_slice(&((1u64 << 20) - 1).to_le_bytes());
    refused(&long, "truncated");
    // Not JSON, not an object, deeply nested.
    for header in ["{not json", "[1, 2, 3]", &"[".repeat(100_000)] {
        let mut f = (header.len() as u64).to_le_bytes().to_vec();
        f.extend_from_slice(header.as_bytes());
        assert!(weights::from_bytes(&f).is_err());
    }
    // Trailing bytes after the last tensor.
    let mut trailing = good.clone();
    trailing.extend_from_slice(&[0; 4]);
    refused(&trailing, "file not fully covered");
}

#[test]
fn refuses_bad_offsets() {
    let t = tensors("alpaca", 4);
    let m = metadata("alpaca");
    let good = encode(&t, &m, "F32");
    let header_len = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&good[8..8 + header_len]).unwrap();
    let data = good[8 + header_len..].to_vec();
    let rewrite = |f: &dyn Fn(&mut Value)| {
        let mut h = header.clone();
        f(&mut h);
        let s = h.to_string();
        let mut out = (s.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(s.as_bytes());
        out.extend_from_slice(&data);
        out
    };
    let bias_end = header["layers.0.bias"]["data_offsets"][1].as_u64().unwrap();
    refused(&rewrite(&|h| h["layers.0.bias"]["data_offsets"] = json!([bias_end, bias_end - 4])), "invalid offset");
    refused(&rewrite(&|h| h["layers.0.bias"]["data_offsets"] = json!([0, 256])), "invalid offset");
    refused(&rewrite(&|h| h["noise_cov"]["data_offsets"] = json!([u64::MAX - 63, u64::MAX])), "invalid offset");
    refused(&rewrite(&|h| h["layers.0.bias"]["shape"] = json!([-64])), "malformed safetensors file");
}

#[test]
fn estimator_refuses_a_model_whose_prior_is_not_positive_definite() {
    let mut t = tensors("alpaca", 5);
    let cov = &mut t.iter_mut().find(|x| x.0 == "prior_cov").unwrap().2;
    cov[0] = -1.0;
    let model = weights::from_bytes(&encode(&t, &metadata("alpaca"), "F32")).unwrap();
    assert!(Estimator::<f64, _, _>::new(model).is_err());
}

#[test]
fn estimator_refuses_bad_input_and_stays_unchanged() {
    let mut est = Estimator::<f64, _, _>::new(weights::from_bytes(&valid("adaptive")).unwrap()).unwrap();
    let s = State::new(0.0, 0.1, 0.5, -0.2);
    est.update(&s, 1.0, &State::new(0.005, 0.15, 0.49, -0.4)).unwrap();
    let (mean, cov) = belief(&est);
    assert!(est.update(&s, f64::NAN, &s).is_err());
    assert!(est.update(&State::new(f64::INFINITY, 0.0, 0.0, 0.0), 1.0, &s).is_err());
    assert!(est.update(&s, 1.0, &State::new(0.0, f64::NAN, 0.0, 0.0)).is_err());
    assert!(est.update(&s, 1e300, &State::new(0.0, 1e300, 0.0, 0.0)).is_err());
    assert_eq!(belief(&est), (mean, cov));
    assert_eq!(est.count(), 1);
    let _: SMatrix<f64, 4, N_PHI> = est.network_features(&s, 1.0).unwrap();
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]
    /// Random corruption of a valid file: refused or accepted, never a panic.
    #[test]
    fn corrupted_files_never_panic(flips in proptest::collection::vec((0usize..60_000, proptest::num::u8::ANY), 1..8)) {
        let mut f = valid("adaptive-orth");
        for (at, byte) in flips {
            let at = at % f.len();
            f[at] = byte;
        }
        if let Ok(model) = weights::from_bytes(&f) {
            let _ = Estimator::<f64, _, _>::new(model);
        }
    }
}

#[test]
fn the_fitted_noise_shape_is_the_estimators_default() {
    use physalpaca::weights::NoiseShape;
    let v = "adaptive";
    let t = tensors(v, 5);
    let plain = weights::from_bytes(&valid(v)).unwrap();
    assert_eq!(plain.noise_shape, None);
    assert_eq!(Estimator::<f64, _, _>::new(plain).unwrap().noise_shape(), None);
    let knots = [0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0];
    let row = [0.0, 0.1, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0];
    let mut m = metadata(v);
    m["noise_shape"] =
        json!({"knots": knots, "log_gain": [row, row, row, row], "command": "physalpaca-train noise-shape"});
    let shaped = weights::from_bytes(&encode(&t, &m, "F32")).unwrap();
    let expected = NoiseShape { knots, log_gain: [row; 4] };
    assert_eq!(shaped.noise_shape, Some(expected));
    assert_eq!(Estimator::<f32, _, _>::new(shaped).unwrap().noise_shape(), Some(expected));
    let mut unsorted = knots;
    unsorted.swap(2, 3);
    let huge = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 25.0];
    for (value, needle) in [
        (json!([1, 2]), "`noise_shape` must be an object"),
        (json!({"knots": knots}), "needs `log_gain`"),
        (json!({"knots": knots, "log_gain": [row, row, row]}), "4 lists"),
        (json!({"knots": [0.0, 1.0], "log_gain": [row, row, row, row]}), "list of 8 numbers"),
        (json!({"knots": unsorted, "log_gain": [row, row, row, row]}), "strictly increasing"),
        (
            json!({"knots": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0], "log_gain": [row, row, row, row]}),
            "first knot must be 0",
        ),
        (json!({"knots": knots, "log_gain": [row, row, row, huge]}), "within +-20"),
        (json!({"knots": knots, "log_gain": [row, row, row, row], "bins": 3}), "unknown key `bins`"),
        (
            json!({"knots": knots, "log_gain": [row, row, row, row], "command": 3}),
            "`noise_shape.command` must be a string",
        ),
    ] {
        let mut bad = metadata(v);
        bad["noise_shape"] = value;
        refused(&encode(&t, &bad, "F32"), needle);
    }
}

#[test]
fn the_fitted_physical_floor_widens_the_read_out_and_bad_floors_are_refused() {
    use physalpaca::weights::PhysicalFloor;
    let v = "adaptive";
    let t = tensors(v, 5);
    let plain = weights::from_bytes(&encode(&t, &metadata(v), "F32")).unwrap();
    assert_eq!(plain.physical_floor, None);
    let mut m = metadata(v);
    m["physical_floor"] = json!({"relative_std": [0.02, 0.0125], "command": "physalpaca-train physical-floor"});
    let floored = weights::from_bytes(&encode(&t, &m, "F32")).unwrap();
    let floor = PhysicalFloor { relative_std: [0.02, 0.0125] };
    assert_eq!(floored.physical_floor, Some(floor));
    // The same belief read with and without the floor: widened exactly as
    // `PhysicalEstimate::widened` says, every interval containing the plain one.
    let mut with = Estimator::<f64, _, _>::new(floored).unwrap();
    let mut without = Estimator::<f64, _, _>::new(plain).unwrap();
    assert_eq!(with.physical_floor(), Some(floor));
    let s = State::new(0.0, 0.1, 0.5, -0.2);
    let next = State::new(0.005, 0.15, 0.49, -0.4);
    for _ in 0..3 {
        with.update(&s, 1.0, &next).unwrap();
        without.update(&s, 1.0, &next).unwrap();
    }
    let (a, b) = (with.physical_estimate().unwrap(), without.physical_estimate().unwrap());
    assert_eq!(a, b.widened(&floor));
    assert_eq!((a.pole_mass, a.pole_length), (b.pole_mass, b.pole_length));
    let expected = (b.pole_mass_std.powi(2) + (0.02 * b.pole_mass.abs()).powi(2)).sqrt();
    assert!((a.pole_mass_std - expected).abs() <= 1e-15 * expected);
    assert!(a.pole_mass_interval.0 < b.pole_mass_interval.0 && a.pole_mass_interval.1 > b.pole_mass_interval.1);
    // Turning it off reads the belief alone, bit for bit; a bad one is refused and changes nothing.
    assert!(with.set_physical_floor(Some(PhysicalFloor { relative_std: [0.6, 0.0] })).is_err());
    assert!(with.set_physical_floor(Some(PhysicalFloor { relative_std: [f64::NAN, 0.0] })).is_err());
    assert_eq!(with.physical_floor(), Some(floor));
    with.set_physical_floor(None).unwrap();
    assert_eq!(with.physical_estimate().unwrap(), b);
    // A network-only variant has no physical block to floor.
    let mut alpaca = Estimator::<f64, _, _>::new(weights::from_bytes(&valid("alpaca")).unwrap()).unwrap();
    assert!(alpaca.set_physical_floor(Some(floor)).is_err());
    let mut am = metadata("alpaca");
    am["physical_floor"] = json!({"relative_std": [0.02, 0.01]});
    refused(&encode(&tensors("alpaca", 5), &am, "F32"), "has no physical block");
    for (value, needle) in [
        (json!([0.02, 0.01]), "`physical_floor` must be an object"),
        (json!({"command": "x"}), "needs `relative_std`"),
        (json!({"relative_std": [0.02]}), "list of 2 numbers"),
        (json!({"relative_std": [-0.01, 0.01]}), "in [0, 0.5]"),
        (json!({"relative_std": [0.02, 0.7]}), "in [0, 0.5]"),
        (json!({"relative_std": [0.02, "a"]}), "finite numbers"),
        (json!({"relative_std": [0.02, 0.01], "scale": 1}), "unknown key `scale`"),
        (json!({"relative_std": [0.02, 0.01], "command": 3}), "`physical_floor.command` must be a string"),
    ] {
        let mut bad = metadata(v);
        bad["physical_floor"] = value;
        refused(&encode(&t, &bad, "F32"), needle);
    }
}
