//! Inference of the feature network (docs/weights.md): input
//! `z = [v, sin θ, cos θ, ω, F]`, standardized, two hidden layers with the
//! trained activation, a linear output reshaped row-major to
//! `Φ_net ∈ R^{4 × N_PHI}`.
//!
//! The weights stay `f32` wherever they live (flash, a loaded file); the
//! arithmetic runs in `T`. No allocation: activations live on the stack.

use nalgebra::SMatrix;

use crate::weights::{Activation, HIDDEN, INPUT, Layer, N_PHI};
use crate::{Real, State};

/// Φ_net: the 4 × N_PHI learned feature matrix.
pub type NetFeatures<T> = SMatrix<T, 4, N_PHI>;

/// The network input `[v, sin θ, cos θ, ω, F]` (translation-invariant and
/// angle-periodic).
#[inline]
pub fn network_input<T: Real>(s: &State<T>, force: T) -> [T; INPUT] {
    let (sin, cos) = s[2].sin_cos();
    [s[1], sin, cos, s[3], force]
}

#[inline]
fn dense<T: Real, const IN: usize, const OUT: usize>(
    layer: &Layer<&[f32]>,
    x: &[T; IN],
    act: Option<Activation>,
) -> [T; OUT] {
    let mut y = [T::zero(); OUT];
    for (i, yi) in y.iter_mut().enumerate() {
        let row = &layer.weight[i * IN..(i + 1) * IN];
        let mut acc = T::lit(f64::from(layer.bias[i]));
        for (w, xj) in row.iter().zip(x) {
            acc += T::lit(f64::from(*w)) * *xj;
        }
        *yi = match act {
            Some(Activation::Tanh) => acc.tanh(),
            Some(Activation::Relu) => acc.max(T::zero()),
            None => acc,
        };
    }
    y
}

/// The network as borrowed `f32` slices whose lengths were checked (built
/// by [`crate::estimator::Estimator`]).
#[derive(Debug, Clone)]
pub(crate) struct Mlp<'a> {
    pub layers: [Layer<&'a [f32]>; 3],
    pub activation: Activation,
}

impl Mlp<'_> {
    /// Φ_net at the already standardized input `z`.
    pub(crate) fn features<T: Real>(&self, z: &[T; INPUT]) -> NetFeatures<T> {
        let act = Some(self.activation);
        let h1: [T; HIDDEN] = dense(&self.layers[0], z, act);
        let h2: [T; HIDDEN] = dense(&self.layers[1], &h1, act);
        let out: [T; 4 * N_PHI] = dense(&self.layers[2], &h2, None);
        NetFeatures::from_fn(|i, j| out[i * N_PHI + j])
    }
}
