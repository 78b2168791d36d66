//! The weights file of `docs/weights.md`, read and checked.
//!
//! The safetensors framing (header length, JSON header, offsets that tile
//! the data exactly, overflow-checked sizes) is the `safetensors` crate's.
//! On top of it this module keeps the project's own contract: a header cap
//! read from the first 8 bytes before anything is parsed, the exact tensor
//! set of the variant, dtype, shapes, finiteness and every metadata key.
//!
//! Only `alloc` and `serde_json`/`safetensors` are needed, because two
//! places use it: the crate's loader ([`super::from_bytes`]) and `build.rs`,
//! which turns the shipped files into `static` arrays so that `no_std`
//! users need no allocator and no file. One parser, one set of checks.

use alloc::format;
use alloc::string::{String, ToString};
use alloc::vec::Vec;

use safetensors::{Dtype, SafeTensors};
use serde_json::{Map, Value};

use super::{
    Activation, FORMAT_VERSION, HIDDEN, INPUT, Layer, Model, N_PHI, NoiseShape, PhysicalFloor, RunNoise, SHAPE_KNOTS,
    TrainedNoise, Variant,
};

/// Largest header accepted (bytes).
pub const MAX_HEADER_BYTES: usize = 1 << 20;

/// Metadata keys every file has.
const META_KEYS: [&str; 19] = [
    "format_version",
    "variant",
    "dt",
    "m_c",
    "g",
    "l_est",
    "layer_sizes",
    "n_phi",
    "activation",
    "input_scaling",
    "nominal_prior",
    "training_ranges",
    "scenario",
    "noise_std",
    "lambda_param",
    "lambda_orth",
    "iters",
    "seed",
    "command",
];

/// Metadata keys a file may have: the first two recorded by distributed
/// training, the others by a recipe that leaves the defaults
/// (`docs/weights.md`).
const OPTIONAL_META_KEYS: [&str; 8] = [
    "world_size",
    "effective_batch_tasks",
    "noise_model",
    "scale_prior",
    "task_options",
    "noise_shape",
    "physical_floor",
    "run_noise_model",
];

/// The integer-valued optional keys.
const OPTIONAL_COUNTS: [&str; 2] = ["world_size", "effective_batch_tasks"];

/// The keys `task_options` may hold, each a number or a pair of numbers.
const TASK_OPTIONS: [&str; 7] = [
    "horizon",
    "max_context",
    "noise_std_range",
    "friction_zero_prob",
    "initial_speed",
    "initial_speed_share",
    "force_amplitude_range",
];

/// The scenarios a model may have been trained on.
const SCENARIOS: [&str; 3] = ["clean", "noisy", "friction"];

/// The checked scalar metadata the numerics need.
#[derive(Debug, Clone, PartialEq)]
struct Meta {
    variant: Variant,
    activation: Activation,
    dt: f64,
    m_c: f64,
    g: f64,
    l_est: f64,
    noise: TrainedNoise,
    run_noise: RunNoise,
    noise_shape: Option<NoiseShape>,
    physical_floor: Option<PhysicalFloor>,
}

/// The exact tensor set of a variant with shapes.
pub fn expected_tensors(variant: Variant) -> Vec<(&'static str, Vec<usize>)> {
    let p = variant.dim();
    let mut t = alloc::vec![
        ("layers.0.weight", alloc::vec![HIDDEN, INPUT]),
        ("layers.0.bias", alloc::vec![HIDDEN]),
        ("layers.1.weight", alloc::vec![HIDDEN, HIDDEN]),
        ("layers.1.bias", alloc::vec![HIDDEN]),
        ("layers.2.weight", alloc::vec![4 * N_PHI, HIDDEN]),
        ("layers.2.bias", alloc::vec![4 * N_PHI]),
        ("input_mean", alloc::vec![INPUT]),
        ("input_std", alloc::vec![INPUT]),
        ("prior_mean", alloc::vec![p]),
        ("prior_cov", alloc::vec![p, p]),
        ("noise_cov", alloc::vec![4, 4]),
    ];
    if variant.has_theta_guess() {
        t.push(("theta_guess", alloc::vec![2]));
    }
    t
}

fn shape_str(s: &[usize]) -> String {
    let inner: Vec<String> = s.iter().map(ToString::to_string).collect();
    if s.len() == 1 { format!("({},)", inner[0]) } else { format!("({})", inner.join(", ")) }
}

fn num(m: &Map<String, Value>, key: &str) -> Result<f64, String> {
    match m.get(key).and_then(Value::as_f64) {
        Some(x) if x.is_finite() => Ok(x),
        _ => Err(format!("metadata `{key}` must be a finite number")),
    }
}

fn positive(m: &Map<String, Value>, key: &str) -> Result<f64, String> {
    let x = num(m, key)?;
    if x > 0.0 { Ok(x) } else { Err(format!("metadata `{key}` must be > 0, got {x}")) }
}

fn non_negative(m: &Map<String, Value>, key: &str) -> Result<f64, String> {
    let x = num(m, key)?;
    if x >= 0.0 { Ok(x) } else { Err(format!("metadata `{key}` must be >= 0, got {x}")) }
}

fn text<'a>(m: &'a Map<String, Value>, key: &str) -> Result<&'a str, String> {
    m.get(key).and_then(Value::as_str).ok_or_else(|| format!("metadata `{key}` must be a string"))
}

fn finite_list(v: &Value, len: usize, what: &str) -> Result<Vec<f64>, String> {
    let a = v
        .as_array()
        .filter(|a| a.len() == len)
        .ok_or_else(|| format!("metadata `{what}` must be a list of {len} numbers"))?;
    a.iter()
        .map(|x| {
            x.as_f64().filter(|x| x.is_finite()).ok_or_else(|| format!("metadata `{what}` must hold finite numbers"))
        })
        .collect()
}

fn check_meta(m: &Map<String, Value>) -> Result<Meta, String> {
    for key in m.keys() {
        if !META_KEYS.contains(&key.as_str()) && !OPTIONAL_META_KEYS.contains(&key.as_str()) {
            return Err(format!("unknown metadata key `{key}`"));
        }
    }
    for key in META_KEYS {
        if !m.contains_key(key) {
            return Err(format!("metadata key `{key}` is missing"));
        }
    }
    for key in OPTIONAL_COUNTS {
        if m.get(key).is_some_and(|v| v.as_u64().is_none_or(|n| n == 0)) {
            return Err(format!("metadata `{key}` must be an integer >= 1"));
        }
    }
    match m["format_version"].as_u64() {
        Some(FORMAT_VERSION) => {}
        _ => return Err(format!("format_version must be {FORMAT_VERSION}, got {}", m["format_version"])),
    }
    let variant: Variant = text(m, "variant")?.parse().map_err(|e| format!("{e}"))?;
    let sizes: Option<Vec<u64>> = m["layer_sizes"].as_array().map(|a| a.iter().filter_map(Value::as_u64).collect());
    let expected_sizes = [INPUT as u64, HIDDEN as u64, HIDDEN as u64, 4 * N_PHI as u64];
    if sizes.as_deref() != Some(&expected_sizes[..]) {
        return Err(format!("layer_sizes must be {expected_sizes:?} (compiled dimensions), got {}", m["layer_sizes"]));
    }
    if m["n_phi"].as_u64() != Some(N_PHI as u64) {
        return Err(format!("n_phi must be {N_PHI} (compiled dimension), got {}", m["n_phi"]));
    }
    let activation: Activation = text(m, "activation")?.parse().map_err(|e| format!("{e}"))?;
    if text(m, "input_scaling")? != "standardize" {
        return Err("input_scaling must be `standardize`".into());
    }
    let prior = m["nominal_prior"].as_object().ok_or("metadata `nominal_prior` must be an object")?;
    finite_list(prior.get("mean").unwrap_or(&Value::Null), 2, "nominal_prior.mean")?;
    let cov = prior
        .get("cov")
        .and_then(Value::as_array)
        .filter(|c| c.len() == 2)
        .ok_or("metadata `nominal_prior.cov` must be 2 x 2")?;
    for row in cov {
        finite_list(row, 2, "nominal_prior.cov")?;
    }
    let ranges = m["training_ranges"].as_object().ok_or("metadata `training_ranges` must be an object")?;
    for key in ["pole_mass", "pole_length", "cart_friction", "pivot_damping"] {
        let r = finite_list(ranges.get(key).unwrap_or(&Value::Null), 2, key)?;
        if r[0] > r[1] {
            return Err(format!("training range `{key}` is empty: {r:?}"));
        }
    }
    if ranges.len() != 4 {
        return Err("training_ranges must have exactly pole_mass, pole_length, cart_friction, pivot_damping".into());
    }
    let scenario = text(m, "scenario")?;
    if !SCENARIOS.contains(&scenario) {
        return Err(format!("unknown scenario `{scenario}` (expected one of {})", SCENARIOS.join(", ")));
    }
    non_negative(m, "noise_std")?;
    non_negative(m, "lambda_param")?;
    non_negative(m, "lambda_orth")?;
    if m["iters"].as_u64().is_none() || m["seed"].as_u64().is_none() {
        return Err("metadata `iters` and `seed` must be non-negative integers".into());
    }
    text(m, "command")?;
    let noise = check_noise(m)?;
    let run_noise = check_run_noise(m, noise)?;
    if let Some(t) = m.get("task_options") {
        let t = t.as_object().ok_or("metadata `task_options` must be an object")?;
        for (key, v) in t {
            if !TASK_OPTIONS.contains(&key.as_str()) {
                return Err(format!("unknown task option `{key}` (expected one of {})", TASK_OPTIONS.join(", ")));
            }
            let ok = v.as_f64().is_some_and(f64::is_finite) || finite_list(v, 2, key).is_ok();
            if !ok {
                return Err(format!("task option `{key}` must be a finite number or a pair of them"));
            }
        }
    }
    let noise_shape = check_shape(m)?;
    let physical_floor = check_floor(m, variant)?;
    Ok(Meta {
        noise,
        run_noise,
        noise_shape,
        physical_floor,
        variant,
        activation,
        dt: positive(m, "dt")?,
        m_c: positive(m, "m_c")?,
        g: non_negative(m, "g")?,
        l_est: positive(m, "l_est")?,
    })
}

/// The fitted state-dependent noise: `noise_shape` {`knots`: 8 numbers,
/// `log_gain`: 4 lists of 8, and optionally `command`, the command that
/// fitted it}, checked by [`NoiseShape::check`].
fn check_shape(m: &Map<String, Value>) -> Result<Option<NoiseShape>, String> {
    let Some(v) = m.get("noise_shape") else { return Ok(None) };
    let o = v.as_object().ok_or("metadata `noise_shape` must be an object {knots, log_gain, command}")?;
    for key in o.keys() {
        if !["knots", "log_gain", "command"].contains(&key.as_str()) {
            return Err(format!("unknown key `{key}` in metadata `noise_shape` (expected knots, log_gain, command)"));
        }
    }
    if o.get("command").is_some_and(|c| !c.is_string()) {
        return Err("metadata `noise_shape.command` must be a string".into());
    }
    let list = |v: Option<&Value>, what: &str| -> Result<[f64; SHAPE_KNOTS], String> {
        let v = v.ok_or_else(|| format!("metadata `noise_shape` needs `{what}`"))?;
        let x = finite_list(v, SHAPE_KNOTS, what)?;
        Ok(core::array::from_fn(|i| x[i]))
    };
    let knots = list(o.get("knots"), "noise_shape.knots")?;
    let rows = o
        .get("log_gain")
        .ok_or("metadata `noise_shape` needs `log_gain`")?
        .as_array()
        .filter(|a| a.len() == 4)
        .ok_or("metadata `noise_shape.log_gain` must be 4 lists (one per output row)")?;
    let mut log_gain = [[0.0; SHAPE_KNOTS]; 4];
    for (row, v) in log_gain.iter_mut().zip(rows) {
        *row = list(Some(v), "noise_shape.log_gain")?;
    }
    let shape = NoiseShape { knots, log_gain };
    shape.check().map_err(|e| format!("metadata {e}"))?;
    Ok(Some(shape))
}

/// The fitted systematic error of the physical read-out: `physical_floor`
/// {`relative_std`: 2 numbers, and optionally `command`}, checked by
/// [`PhysicalFloor::check`]; only a variant with a physical block has one.
fn check_floor(m: &Map<String, Value>, variant: Variant) -> Result<Option<PhysicalFloor>, String> {
    let Some(v) = m.get("physical_floor") else { return Ok(None) };
    if !variant.is_adaptive() {
        return Err(format!("metadata `physical_floor`: variant `{}` has no physical block", variant.name()));
    }
    let o = v.as_object().ok_or("metadata `physical_floor` must be an object {relative_std, command}")?;
    for key in o.keys() {
        if !["relative_std", "command"].contains(&key.as_str()) {
            return Err(format!("unknown key `{key}` in metadata `physical_floor` (expected relative_std, command)"));
        }
    }
    if o.get("command").is_some_and(|c| !c.is_string()) {
        return Err("metadata `physical_floor.command` must be a string".into());
    }
    let x = finite_list(
        o.get("relative_std").ok_or("metadata `physical_floor` needs `relative_std`")?,
        2,
        "physical_floor.relative_std",
    )?;
    let floor = PhysicalFloor { relative_std: [x[0], x[1]] };
    floor.check().map_err(|e| format!("metadata {e}"))?;
    Ok(Some(floor))
}

/// The recorded likelihood: `noise_model` (`known`, `scaled`) and, for
/// `scaled` only, `scale_prior` {`shape` > 1, `rate` > 0, `discount` in (0, 1]}.
fn check_noise(m: &Map<String, Value>) -> Result<TrainedNoise, String> {
    let model = match m.get("noise_model") {
        None => "known",
        Some(v) => v.as_str().ok_or("metadata `noise_model` must be a string")?,
    };
    match (model, m.get("scale_prior")) {
        ("known", None) => Ok(TrainedNoise::Known),
        ("known", Some(_)) => Err("metadata `scale_prior` applies only with noise_model `scaled`".into()),
        ("scaled", Some(p)) => {
            let p = p
                .as_object()
                .filter(|p| p.len() == 3)
                .ok_or("metadata `scale_prior` must be {shape, rate, discount}")?;
            let (shape, rate, discount) = (num(p, "shape")?, num(p, "rate")?, num(p, "discount")?);
            if !(shape > 1.0 && rate > 0.0 && discount > 0.0 && discount <= 1.0) {
                return Err(format!(
                    "metadata `scale_prior` needs shape > 1, rate > 0 and 0 < discount <= 1, got {shape}, {rate}, {discount}"
                ));
            }
            Ok(TrainedNoise::Scaled { shape, rate, discount })
        }
        ("scaled", None) => Err("metadata `noise_model` `scaled` needs `scale_prior`".into()),
        (other, _) => Err(format!("unknown noise_model `{other}` (expected one of known, scaled)")),
    }
}

/// The run-time form of a learned scale: `run_noise_model`
/// {`model`: `"scaled"` or `"plugin"`, `command`, `log_score`}, only on a
/// model trained with `noise_model` `scaled`.
fn check_run_noise(m: &Map<String, Value>, noise: TrainedNoise) -> Result<RunNoise, String> {
    let Some(v) = m.get("run_noise_model") else { return Ok(RunNoise::AsTrained) };
    let o = v.as_object().ok_or("metadata `run_noise_model` must be an object {model, command, log_score}")?;
    for key in o.keys() {
        if !["model", "command", "log_score"].contains(&key.as_str()) {
            return Err(format!(
                "unknown key `{key}` in metadata `run_noise_model` (expected model, command, log_score)"
            ));
        }
    }
    if o.get("command").is_some_and(|c| !c.is_string()) {
        return Err("metadata `run_noise_model.command` must be a string".into());
    }
    if o.get("log_score").is_some_and(|s| !s.is_object()) {
        return Err("metadata `run_noise_model.log_score` must be an object".into());
    }
    let form = match o.get("model").and_then(Value::as_str) {
        Some("scaled") => RunNoise::AsTrained,
        Some("plugin") => RunNoise::PlugIn,
        Some(other) => return Err(format!("unknown run_noise_model.model `{other}` (expected scaled or plugin)")),
        None => return Err("metadata `run_noise_model` needs `model` (a string: scaled or plugin)".into()),
    };
    if !matches!(noise, TrainedNoise::Scaled { .. }) {
        return Err("metadata `run_noise_model` needs noise_model `scaled` (a learned scale to run)".into());
    }
    Ok(form)
}

/// The header cap and the first look at a file, before the framing is
/// parsed: what a file that is not safetensors at all is told.
pub(crate) fn check_prefix(bytes: &[u8]) -> Result<(), String> {
    let Some(len8) = bytes.first_chunk::<8>() else {
        return Err(format!(
            "truncated file: {} bytes, a safetensors file starts with an 8-byte header length",
            bytes.len()
        ));
    };
    let header_len = u64::from_le_bytes(*len8);
    if header_len > MAX_HEADER_BYTES as u64 {
        return Err(format!(
            "not a safetensors file: its first 8 bytes give a header length of {header_len} bytes, which exceeds the \
             limit of {MAX_HEADER_BYTES} bytes"
        ));
    }
    let header_len = header_len as usize;
    if 8 + header_len > bytes.len() {
        return Err(format!("truncated file: header of {header_len} bytes but only {} follow", bytes.len() - 8));
    }
    if bytes.get(8) != Some(&b'{') {
        return Err("not a safetensors file: the header is not a JSON object".into());
    }
    Ok(())
}

/// Parses and checks a whole file into a model that owns its tensors.
/// Never panics; allocates at most the header length plus the tensor data.
pub fn parse(bytes: &[u8]) -> Result<Model<Vec<f32>, String>, String> {
    check_prefix(bytes)?;
    let file = SafeTensors::deserialize(bytes).map_err(|e| format!("malformed safetensors file: {e}"))?;

    // The header is read twice (here and inside the crate) so that the
    // metadata keeps its exact text and key set.
    let header_len = u64::from_le_bytes(*bytes.first_chunk::<8>().ok_or("truncated file")?) as usize;
    let root: Value =
        serde_json::from_slice(&bytes[8..8 + header_len]).map_err(|e| format!("header is not valid JSON: {e}"))?;
    let meta_map = root.get("__metadata__").and_then(Value::as_object).ok_or("header has no `__metadata__` object")?;
    if meta_map.len() != 1 {
        return Err("`__metadata__` must hold exactly one key, `physalpaca`".into());
    }
    let meta_json =
        meta_map.get("physalpaca").and_then(Value::as_str).ok_or("`__metadata__.physalpaca` must be a JSON string")?;
    let meta_value: Value = serde_json::from_str(meta_json).map_err(|e| format!("metadata is not valid JSON: {e}"))?;
    let meta = check_meta(meta_value.as_object().ok_or("metadata must be a JSON object")?)?;

    let expected = expected_tensors(meta.variant);
    for name in file.names() {
        if !expected.iter().any(|(e, _)| e == &name) {
            return Err(format!("unexpected tensor `{name}` for variant `{}`", meta.variant));
        }
    }
    let read = |name: &str, shape: &[usize]| -> Result<Vec<f32>, String> {
        let view = file.tensor(name).map_err(|_| format!("tensor `{name}` is missing"))?;
        if view.dtype() != Dtype::F32 {
            return Err(format!("tensor `{name}` has dtype {}, expected F32", view.dtype()));
        }
        if view.shape() != shape {
            return Err(format!(
                "tensor `{name}` has shape {}, expected {}",
                shape_str(view.shape()),
                shape_str(shape)
            ));
        }
        // The buffer has no alignment guarantee: decode byte by byte.
        let values: Vec<f32> =
            view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        if !values.iter().all(|x| x.is_finite()) {
            return Err(format!("tensor `{name}` holds non-finite values"));
        }
        Ok(values)
    };
    let mut tensors: Vec<Vec<f32>> = Vec::with_capacity(expected.len());
    for (name, shape) in &expected {
        tensors.push(read(name, shape)?);
    }
    let mut it = tensors.into_iter();
    let mut next = || it.next().ok_or_else(|| "internal: tensor list".to_string());
    let mut layer = || -> Result<Layer<Vec<f32>>, String> { Ok(Layer { weight: next()?, bias: next()? }) };
    let layers = [layer()?, layer()?, layer()?];
    let input_mean: [f32; INPUT] = next()?.try_into().map_err(|_| "input_mean")?;
    let input_std: [f32; INPUT] = next()?.try_into().map_err(|_| "input_std")?;
    if !input_std.iter().all(|&s| s > 0.0) {
        return Err("tensor `input_std` must be > 0 everywhere".into());
    }
    let prior_mean = next()?;
    let prior_cov = next()?;
    let noise_cov: [f32; 16] = next()?.try_into().map_err(|_| "noise_cov")?;
    let theta_guess: [f32; 2] =
        if meta.variant.has_theta_guess() { next()?.try_into().map_err(|_| "theta_guess")? } else { [0.0; 2] };
    Ok(Model {
        variant: meta.variant,
        activation: meta.activation,
        dt: meta.dt,
        m_c: meta.m_c,
        g: meta.g,
        l_est: meta.l_est,
        layers,
        input_mean,
        input_std,
        prior_mean,
        prior_cov,
        noise_cov,
        theta_guess,
        noise: meta.noise,
        run_noise: meta.run_noise,
        noise_shape: meta.noise_shape,
        physical_floor: meta.physical_floor,
        metadata: meta_json.to_string(),
    })
}
