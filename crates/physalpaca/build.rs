//! Compiles the shipped models in `weights/*.safetensors` into `static`
//! arrays (`$OUT_DIR/builtin.rs`), checked by the same parser the `std`
//! loader uses, so `Estimator::pretrained` needs no file, no parsing and no
//! allocator at run time.

extern crate alloc;

#[path = "src/weights/format.rs"]
#[allow(dead_code)]
mod format;

use std::fmt::Write as _;
use std::path::Path;

fn array(out: &mut String, ident: &str, values: &[f32]) {
    write!(out, "static {ident}: [f32; {}] = [", values.len()).unwrap();
    for v in values {
        write!(out, "{v:?},").unwrap();
    }
    out.push_str("];\n");
}

fn main() {
    println!("cargo:rerun-if-changed=weights");
    println!("cargo:rerun-if-changed=src/weights/format.rs");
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
        let parsed =
            format::parse(&bytes).unwrap_or_else(|e| panic!("shipped model {} is refused: {e}", path.display()));
        let id = name.to_uppercase().replace('-', "_");
        let t = &parsed.tensors;
        for (tensor, suffix) in [
            ("layers.0.weight", "W0"),
            ("layers.0.bias", "B0"),
            ("layers.1.weight", "W1"),
            ("layers.1.bias", "B1"),
            ("layers.2.weight", "W2"),
            ("layers.2.bias", "B2"),
            ("prior_mean", "PRIOR_MEAN"),
            ("prior_cov", "PRIOR_COV"),
        ] {
            array(&mut out, &format!("{id}_{suffix}"), &t[tensor]);
        }
        let variant = match parsed.meta.variant.as_str() {
            "alpaca" => "Alpaca",
            "residual" => "Residual",
            "adaptive" => "Adaptive",
            _ => "AdaptiveOrth",
        };
        let activation = if parsed.meta.activation == "relu" { "Relu" } else { "Tanh" };
        let guess = t.get("theta_guess").cloned().unwrap_or_else(|| vec![0.0, 0.0]);
        let m = &parsed.meta;
        writeln!(
            arms,
            "        {name:?} => Some(Model {{ variant: Variant::{variant}, activation: Activation::{activation}, \
             dt: {:?}, m_c: {:?}, g: {:?}, l_est: {:?}, \
             layers: [Layer {{ weight: &{id}_W0, bias: &{id}_B0 }}, Layer {{ weight: &{id}_W1, bias: &{id}_B1 }}, Layer {{ weight: &{id}_W2, bias: &{id}_B2 }}], \
             input_mean: {:?}, input_std: {:?}, prior_mean: &{id}_PRIOR_MEAN, prior_cov: &{id}_PRIOR_COV, \
             noise_cov: {:?}, theta_guess: {:?}, metadata: {:?} }}),",
            m.dt, m.m_c, m.g, m.l_est, t["input_mean"], t["input_std"], t["noise_cov"], guess, parsed.meta_json
        )
        .unwrap();
        names.push(name);
    }
    write!(
        out,
        "/// Names of the shipped models, usable with [`crate::weights::builtin`].\npub const BUILTIN: &[&str] = &{names:?};\n"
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
