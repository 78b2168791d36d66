//! Trained models: the weights contract of `docs/weights.md`, the shipped
//! models, and (with `alloc`) a loader for files.
//!
//! A [`Model`] is plain data: the network's layers, input scaling, prior,
//! noise and the metadata the numerics need. Its tensors are any
//! `S: AsRef<[f32]>` — `&'static [f32]` for the shipped models, which
//! `build.rs` compiles into `static` arrays from `weights/*.safetensors`
//! (so a `no_std` build without an allocator has them too, no file and no
//! parsing at run time), or `Vec<f32>` for a file loaded with
//! `from_bytes` (feature `alloc`) or `from_file` (feature `std`).
//!
//! The loader checks every tensor's dtype and shape against the compiled
//! dimensions ([`HIDDEN`], [`N_PHI`]) and every metadata key, and refuses
//! anything else with a message that says what was wrong. It never panics
//! and never allocates more than the header (at most 1 MiB) plus the
//! tensors.

include!("dims.rs");

mod contract;
#[cfg(feature = "alloc")]
pub(crate) mod format;
mod source;

pub use contract::{
    Activation, Layer, Model, NoiseShape, PhysicalFloor, RunNoise, SHAPE_KNOTS, TrainedNoise, UnknownName, Variant,
};
pub use source::write_static_model;

impl<S: AsRef<[f32]>, M: AsRef<str>> Model<S, M> {
    /// A 64-bit fingerprint of everything the model is: its variant,
    /// activation, constants, every tensor (by its bits) and its metadata.
    /// A saved estimator state carries it, so that it is restored only into
    /// an estimator of the same model (module `state`).
    #[cfg(feature = "serde")]
    pub fn fingerprint(&self) -> u64 {
        fingerprint_with_metadata(self.tensor_fingerprint(), self.metadata.as_ref())
    }

    /// A copy that owns its tensors and metadata.
    #[cfg(feature = "alloc")]
    pub fn to_owned_model(&self) -> Model<alloc::vec::Vec<f32>, alloc::string::String> {
        let own = |s: &S| s.as_ref().to_vec();
        let layer = |l: &Layer<S>| Layer { weight: own(&l.weight), bias: own(&l.bias) };
        Model {
            variant: self.variant,
            activation: self.activation,
            dt: self.dt,
            m_c: self.m_c,
            g: self.g,
            l_est: self.l_est,
            layers: [layer(&self.layers[0]), layer(&self.layers[1]), layer(&self.layers[2])],
            input_mean: self.input_mean,
            input_std: self.input_std,
            prior_mean: own(&self.prior_mean),
            prior_cov: own(&self.prior_cov),
            noise_cov: self.noise_cov,
            theta_guess: self.theta_guess,
            noise: self.noise,
            run_noise: self.run_noise,
            noise_shape: self.noise_shape,
            physical_floor: self.physical_floor,
            metadata: alloc::string::String::from(self.metadata.as_ref()),
        }
    }
}

#[cfg(feature = "serde")]
impl<S: AsRef<[f32]>, M> Model<S, M> {
    /// The fingerprint of everything but the metadata (what an estimator
    /// computes once, when it is built).
    pub(crate) fn tensor_fingerprint(&self) -> u64 {
        let mut f = crate::state::Fingerprint::new();
        f.bytes(self.variant.name().as_bytes()).bytes(self.activation.name().as_bytes());
        f.f64s(&[self.dt, self.m_c, self.g, self.l_est]);
        for layer in &self.layers {
            f.f32s(layer.weight.as_ref()).f32s(layer.bias.as_ref());
        }
        f.f32s(&self.input_mean).f32s(&self.input_std).f32s(self.prior_mean.as_ref()).f32s(self.prior_cov.as_ref());
        f.f32s(&self.noise_cov).f32s(&self.theta_guess);
        f.finish()
    }
}

/// [`Model::fingerprint`] from the tensors' fingerprint and the metadata.
#[cfg(feature = "serde")]
pub(crate) fn fingerprint_with_metadata(tensors: u64, metadata: &str) -> u64 {
    let mut f = crate::state::Fingerprint::new();
    f.bytes(&tensors.to_le_bytes()).bytes(metadata.as_bytes());
    f.finish()
}

#[cfg(feature = "alloc")]
impl Model<alloc::vec::Vec<f32>, alloc::string::String> {
    /// An untrained model of the compiled sizes for `variant`: random
    /// weights drawn from `seed`, a diagonal prior (variance 0.1) and noise
    /// (variance 1e-3). What the benchmarks time and the tests run where the
    /// weights' values do not matter.
    pub fn untrained(variant: Variant, seed: u64) -> Self {
        use alloc::vec;
        let mut rng = crate::excitation::Rng::new(seed);
        let mut rand = |n: usize, s: f64| (0..n).map(|_| (s * rng.normal()) as f32).collect::<alloc::vec::Vec<f32>>();
        let p = variant.dim();
        let mut prior_cov = vec![0.0f32; p * p];
        for i in 0..p {
            prior_cov[i * p + i] = 0.1;
        }
        let mut noise_cov = [0.0f32; 16];
        for i in 0..4 {
            noise_cov[i * 5] = 1e-3;
        }
        Model {
            variant,
            activation: Activation::Tanh,
            dt: 0.05,
            m_c: 1.0,
            g: 9.81,
            l_est: 1.0,
            layers: [
                Layer { weight: rand(HIDDEN * INPUT, 0.3), bias: rand(HIDDEN, 0.1) },
                Layer { weight: rand(HIDDEN * HIDDEN, 0.1), bias: rand(HIDDEN, 0.1) },
                Layer { weight: rand(4 * N_PHI * HIDDEN, 0.01), bias: rand(4 * N_PHI, 0.01) },
            ],
            input_mean: [0.0; INPUT],
            input_std: [1.0; INPUT],
            prior_mean: vec![0.1; p],
            prior_cov,
            noise_cov,
            theta_guess: [0.3, 0.3],
            noise: TrainedNoise::Known,
            run_noise: RunNoise::AsTrained,
            noise_shape: None,
            physical_floor: None,
            metadata: alloc::format!(r#"{{"variant": "{}", "untrained": true, "seed": {seed}}}"#, variant.name()),
        }
    }
}

/// Generated by `build.rs` from `weights/*.safetensors`.
#[allow(clippy::all, clippy::pedantic, unused_imports)]
mod shipped {
    use super::{Activation, Layer, Model, NoiseShape, PhysicalFloor, RunNoise, TrainedNoise, Variant};
    include!(concat!(env!("OUT_DIR"), "/builtin.rs"));
}
use shipped::builtin_model;
pub use shipped::{BUILTIN, BUILTIN_EXPECTED};

/// A shipped model by name (see [`BUILTIN`]), embedded at compile time.
pub fn builtin(name: &str) -> Option<Model<&'static [f32], &'static str>> {
    builtin_model(name)
}

/// Why a weights file was refused.
#[cfg(feature = "alloc")]
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoadError {
    message: alloc::string::String,
}

#[cfg(feature = "alloc")]
impl core::fmt::Display for LoadError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "weights refused: {}", self.message)
    }
}

#[cfg(feature = "alloc")]
impl core::error::Error for LoadError {}

#[cfg(feature = "alloc")]
pub(crate) fn refuse(message: impl Into<alloc::string::String>) -> LoadError {
    LoadError { message: message.into() }
}

/// Largest file `from_file` (feature `std`) reads: far above any model of the compiled
/// size, far below anything that could hurt.
pub const MAX_FILE_BYTES: u64 = 16 << 20;

/// Largest JSON header the loader reads (1 MiB): it never allocates more
/// than this plus the tensors.
#[cfg(feature = "alloc")]
pub use format::MAX_HEADER_BYTES;

/// Parses and checks a weights file held in memory (needs `alloc`).
#[cfg(feature = "alloc")]
pub fn from_bytes(bytes: &[u8]) -> Result<Model<alloc::vec::Vec<f32>, alloc::string::String>, LoadError> {
    format::parse(bytes).map_err(refuse)
}

/// Reads, parses and checks a weights file (at most [`MAX_FILE_BYTES`];
/// needs `std`).
#[cfg(feature = "std")]
pub fn from_file(
    path: impl AsRef<std::path::Path>,
) -> Result<Model<std::vec::Vec<f32>, std::string::String>, LoadError> {
    from_bytes(&read_file(path)?)
}

/// The bytes of a weights file, refused past [`MAX_FILE_BYTES`] (what
/// [`from_file`] parses; for a caller that keeps the bytes too).
#[cfg(feature = "std")]
pub fn read_file(path: impl AsRef<std::path::Path>) -> Result<std::vec::Vec<u8>, LoadError> {
    use std::io::Read;
    let path = path.as_ref();
    let file = std::fs::File::open(path).map_err(|e| refuse(std::format!("cannot open {}: {e}", path.display())))?;
    let mut bytes = std::vec::Vec::new();
    file.take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| refuse(std::format!("cannot read {}: {e}", path.display())))?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(refuse(std::format!("{} is larger than {MAX_FILE_BYTES} bytes", path.display())));
    }
    Ok(bytes)
}
