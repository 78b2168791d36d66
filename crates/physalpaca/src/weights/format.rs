//! The weights file format of `docs/weights.md`, parsed and checked.
//!
//! Self-contained (only `alloc` and `serde_json`), because two places use
//! it: the crate's `std` loader for user files, and `build.rs`, which turns
//! the shipped files into `static` arrays so that `no_std` users need no
//! allocator and no file. One parser, one set of checks.

use alloc::collections::BTreeMap;
use alloc::format;
use alloc::string::{String, ToString};
use alloc::vec::Vec;

use serde_json::{Map, Value};

include!("dims.rs");

/// Largest header accepted (bytes).
pub const MAX_HEADER_BYTES: usize = 1 << 20;
/// The variants a file may hold.
pub const VARIANTS: [&str; 4] = ["alpaca", "residual", "adaptive", "adaptive-orth"];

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

/// The checked scalar metadata the numerics need.
#[derive(Debug, Clone, PartialEq)]
pub struct Meta {
    /// One of [`VARIANTS`].
    pub variant: String,
    /// Step (s).
    pub dt: f64,
    /// Cart mass (kg).
    pub m_c: f64,
    /// Gravity (m/s²).
    pub g: f64,
    /// Length guess of the nominal model (m).
    pub l_est: f64,
    /// `tanh` or `relu`.
    pub activation: String,
}

/// A parsed, checked file: tensors by name (row-major f32) and metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct Parsed {
    /// Tensor name → row-major values; shapes are those of the contract.
    pub tensors: BTreeMap<String, Vec<f32>>,
    /// The numerics' metadata.
    pub meta: Meta,
    /// The metadata JSON object as stored.
    pub meta_json: String,
}

/// Number of regression parameters for a variant.
pub fn dim_of(variant: &str) -> usize {
    if variant.starts_with("adaptive") { 2 + N_PHI } else { N_PHI }
}

/// The exact tensor set of a variant with shapes.
pub fn expected_tensors(variant: &str) -> Vec<(&'static str, Vec<usize>)> {
    let p = dim_of(variant);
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
    if variant == "residual" {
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
        if !META_KEYS.contains(&key.as_str()) {
            return Err(format!("unknown metadata key `{key}`"));
        }
    }
    for key in META_KEYS {
        if !m.contains_key(key) {
            return Err(format!("metadata key `{key}` is missing"));
        }
    }
    match m["format_version"].as_u64() {
        Some(FORMAT_VERSION) => {}
        _ => return Err(format!("format_version must be {FORMAT_VERSION}, got {}", m["format_version"])),
    }
    let variant = text(m, "variant")?;
    if !VARIANTS.contains(&variant) {
        return Err(format!("unknown variant `{variant}` (expected one of {})", VARIANTS.join(", ")));
    }
    let sizes: Option<Vec<u64>> = m["layer_sizes"].as_array().map(|a| a.iter().filter_map(Value::as_u64).collect());
    let expected_sizes = [INPUT as u64, HIDDEN as u64, HIDDEN as u64, 4 * N_PHI as u64];
    if sizes.as_deref() != Some(&expected_sizes[..]) {
        return Err(format!("layer_sizes must be {expected_sizes:?} (compiled dimensions), got {}", m["layer_sizes"]));
    }
    if m["n_phi"].as_u64() != Some(N_PHI as u64) {
        return Err(format!("n_phi must be {N_PHI} (compiled dimension), got {}", m["n_phi"]));
    }
    let activation = text(m, "activation")?;
    if !matches!(activation, "tanh" | "relu") {
        return Err(format!("unknown activation `{activation}` (expected tanh or relu)"));
    }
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
    if !matches!(scenario, "clean" | "noisy" | "friction") {
        return Err(format!("unknown scenario `{scenario}`"));
    }
    non_negative(m, "noise_std")?;
    non_negative(m, "lambda_param")?;
    non_negative(m, "lambda_orth")?;
    if m["iters"].as_u64().is_none() || m["seed"].as_u64().is_none() {
        return Err("metadata `iters` and `seed` must be non-negative integers".into());
    }
    text(m, "command")?;
    Ok(Meta {
        variant: variant.into(),
        dt: positive(m, "dt")?,
        m_c: positive(m, "m_c")?,
        g: non_negative(m, "g")?,
        l_est: positive(m, "l_est")?,
        activation: activation.into(),
    })
}

/// Parses and checks a whole file. Never panics; allocates at most the
/// header length plus the tensor data.
pub fn parse(bytes: &[u8]) -> Result<Parsed, String> {
    if bytes.len() < 8 {
        return Err(format!(
            "truncated file: {} bytes, a safetensors file starts with an 8-byte header length",
            bytes.len()
        ));
    }
    let mut len8 = [0u8; 8];
    len8.copy_from_slice(&bytes[..8]);
    let header_len = u64::from_le_bytes(len8);
    if header_len > MAX_HEADER_BYTES as u64 {
        return Err(format!("header length {header_len} exceeds the limit of {MAX_HEADER_BYTES} bytes"));
    }
    let header_len = header_len as usize;
    if 8 + header_len > bytes.len() {
        return Err(format!("truncated file: header of {header_len} bytes but only {} follow", bytes.len() - 8));
    }
    let header = core::str::from_utf8(&bytes[8..8 + header_len]).map_err(|_| "header is not UTF-8".to_string())?;
    let data = &bytes[8 + header_len..];
    let root: Value = serde_json::from_str(header).map_err(|e| format!("header is not valid JSON: {e}"))?;
    let root = root.as_object().ok_or("header must be a JSON object")?;

    let meta_map = root.get("__metadata__").and_then(Value::as_object).ok_or("header has no `__metadata__` object")?;
    if meta_map.len() != 1 {
        return Err("`__metadata__` must hold exactly one key, `physalpaca`".into());
    }
    let meta_json =
        meta_map.get("physalpaca").and_then(Value::as_str).ok_or("`__metadata__.physalpaca` must be a JSON string")?;
    let meta_value: Value = serde_json::from_str(meta_json).map_err(|e| format!("metadata is not valid JSON: {e}"))?;
    let meta = check_meta(meta_value.as_object().ok_or("metadata must be a JSON object")?)?;

    let expected = expected_tensors(&meta.variant);
    let names: Vec<&String> = root.keys().filter(|k| *k != "__metadata__").collect();
    for name in &names {
        if !expected.iter().any(|(e, _)| e == name) {
            return Err(format!("unexpected tensor `{name}` for variant `{}`", meta.variant));
        }
    }
    let mut spans: Vec<(usize, usize)> = Vec::new();
    let mut tensors = BTreeMap::new();
    for (name, shape) in &expected {
        let t = root.get(*name).and_then(Value::as_object).ok_or_else(|| format!("tensor `{name}` is missing"))?;
        if t.len() != 3 {
            return Err(format!("tensor `{name}` must have exactly dtype, shape and data_offsets"));
        }
        let dtype = t.get("dtype").and_then(Value::as_str).unwrap_or("?");
        if dtype != "F32" {
            return Err(format!("tensor `{name}` has dtype {dtype}, expected F32"));
        }
        let got: Option<Vec<usize>> = t
            .get("shape")
            .and_then(Value::as_array)
            .and_then(|a| a.iter().map(|d| d.as_u64().and_then(|d| usize::try_from(d).ok())).collect());
        let got = got.ok_or_else(|| format!("tensor `{name}` has a malformed shape"))?;
        if &got != shape {
            return Err(format!("tensor `{name}` has shape {}, expected {}", shape_str(&got), shape_str(shape)));
        }
        let offs: Option<Vec<usize>> = t
            .get("data_offsets")
            .and_then(Value::as_array)
            .filter(|a| a.len() == 2)
            .and_then(|a| a.iter().map(|d| d.as_u64().and_then(|d| usize::try_from(d).ok())).collect());
        let offs = offs.ok_or_else(|| format!("tensor `{name}` has malformed data_offsets"))?;
        let (begin, end) = (offs[0], offs[1]);
        let numel: usize = shape.iter().product();
        if end < begin || end - begin != 4 * numel || end > data.len() {
            return Err(format!(
                "tensor `{name}` has data_offsets [{begin}, {end}] that do not fit {numel} f32 values in {} data bytes",
                data.len()
            ));
        }
        let values: Vec<f32> =
            data[begin..end].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        if !values.iter().all(|x| x.is_finite()) {
            return Err(format!("tensor `{name}` holds non-finite values"));
        }
        spans.push((begin, end));
        tensors.insert((*name).to_string(), values);
    }
    spans.sort_unstable();
    let mut at = 0;
    for (begin, end) in spans {
        if begin != at {
            return Err("tensor data overlaps or leaves gaps".into());
        }
        at = end;
    }
    if at != data.len() {
        return Err(format!("{} bytes after the last tensor", data.len() - at));
    }
    if !tensors["input_std"].iter().all(|&s| s > 0.0) {
        return Err("tensor `input_std` must be > 0 everywhere".into());
    }
    Ok(Parsed { tensors, meta, meta_json: meta_json.to_string() })
}
