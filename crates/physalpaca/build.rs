//! Compiles the shipped models in `weights/*.safetensors` into `static`
//! arrays (`$OUT_DIR/builtin.rs`), checked by the same parser the loader
//! uses and labelled by the same `Variant` enum, so `Estimator::pretrained`
//! needs no file, no parsing and no allocator at run time.

extern crate alloc;

include!("src/weights/dims.rs");

#[path = "src/weights/contract.rs"]
#[allow(dead_code)]
mod contract;
#[path = "src/weights/format.rs"]
#[allow(dead_code)]
mod format;

#[allow(unused_imports)] // `format` reads them through `super`
use contract::{
    Activation, FloorExpr, Layer, Model, NoiseShape, PhysicalFloor, RunNoise, SHAPE_KNOTS, ShapeExpr, TrainedNoise,
    Variant,
};

use std::fmt::Write as _;
use std::path::Path;

fn array(out: &mut String, ident: &str, values: &[f32]) {
    write!(out, "static {ident}: [f32; {}] = [", values.len()).unwrap();
    for v in values {
        write!(out, "{v:?},").unwrap();
    }
    out.push_str("];\n");
}

/// The Rust path of a variant, from the enum itself (no fallback).
fn variant_path(v: Variant) -> &'static str {
    match v {
        Variant::Alpaca => "Variant::Alpaca",
        Variant::Residual => "Variant::Residual",
        Variant::Adaptive => "Variant::Adaptive",
        Variant::AdaptiveOrth => "Variant::AdaptiveOrth",
    }
}

fn activation_path(a: Activation) -> &'static str {
    match a {
        Activation::Tanh => "Activation::Tanh",
        Activation::Relu => "Activation::Relu",
    }
}

/// The Rust expression of a recorded likelihood.
fn noise_path(n: TrainedNoise) -> String {
    match n {
        TrainedNoise::Known => "TrainedNoise::Known".into(),
        TrainedNoise::Scaled { shape, rate, discount } => {
            format!("TrainedNoise::Scaled {{ shape: {shape:?}, rate: {rate:?}, discount: {discount:?} }}")
        }
    }
}

fn main() {
    println!("cargo:rerun-if-changed=weights");
    println!("cargo:rerun-if-changed=src/weights/format.rs");
    println!("cargo:rerun-if-changed=src/weights/contract.rs");
    println!("cargo:rerun-if-changed=src/weights/dims.rs");
    let dir = Path::new("weights");
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    let mut out = String::new();
    let mut names = Vec::new();
    let mut arms = String::new();
    for path in &files {
        println!("cargo:rerun-if-changed={}", path.display());
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
        let m: Model<Vec<f32>, String> =
            format::parse(&bytes).unwrap_or_else(|e| panic!("shipped model {} is refused: {e}", path.display()));
        let id = name.to_uppercase().replace('-', "_");
        let mut layers = String::new();
        for (i, Layer { weight, bias }) in m.layers.iter().enumerate() {
            array(&mut out, &format!("{id}_W{i}"), weight);
            array(&mut out, &format!("{id}_B{i}"), bias);
            write!(layers, "Layer {{ weight: &{id}_W{i}, bias: &{id}_B{i} }},").unwrap();
        }
        array(&mut out, &format!("{id}_PRIOR_MEAN"), &m.prior_mean);
        array(&mut out, &format!("{id}_PRIOR_COV"), &m.prior_cov);
        writeln!(
            arms,
            "        {name:?} => Some(Model {{ variant: {}, activation: {}, \
             dt: {:?}, m_c: {:?}, g: {:?}, l_est: {:?}, layers: [{layers}], \
             input_mean: {:?}, input_std: {:?}, prior_mean: &{id}_PRIOR_MEAN, prior_cov: &{id}_PRIOR_COV, \
             noise_cov: {:?}, theta_guess: {:?}, noise: {}, run_noise: RunNoise::{}, noise_shape: {}, physical_floor: {}, \
             metadata: {:?} }}),",
            variant_path(m.variant),
            activation_path(m.activation),
            m.dt,
            m.m_c,
            m.g,
            m.l_est,
            m.input_mean,
            m.input_std,
            m.noise_cov,
            m.theta_guess,
            noise_path(m.noise),
            m.run_noise.ident(),
            ShapeExpr(&m.noise_shape, "NoiseShape"),
            FloorExpr(&m.physical_floor, "PhysicalFloor"),
            m.metadata
        )
        .unwrap();
        names.push(name);
    }
    write!(
        out,
        "/// Names of the shipped models, usable with [`crate::weights::builtin`].\npub const BUILTIN: &[&str] = &{names:?};\n"
    )
    .unwrap();
    let listed: Vec<String> = names.iter().map(|n| format!("\\\"{n}\\\"")).collect();
    write!(
        out,
        "/// What a model name must be: the shipped names, listed (the text of the error `pretrained` returns).\npub const BUILTIN_EXPECTED: &str = \"one of {} (and \\\"nominal-ls\\\" through `physalpaca::Pretrained`)\";\n",
        listed.join(", ")
    )
    .unwrap();
    write!(
        out,
        "pub(super) fn builtin_model(name: &str) -> Option<Model<&'static [f32], &'static str>> {{\n    match name {{\n{arms}        _ => None,\n    }}\n}}\n"
    )
    .unwrap();
    let dest = Path::new(&std::env::var("OUT_DIR").unwrap()).join("builtin.rs");
    std::fs::write(dest, out).unwrap();
}
