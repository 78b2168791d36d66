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

/// Partial sums per row: one SIMD register of `f32` (two of `f64`).
const LANES: usize = 4;

/// `act(W x + b)` for a row-major `f32` weight matrix `W` (OUT × IN), in
/// `T`. Each row's dot product keeps `LANES` partial sums (a vectorizable
/// reduction; the order of the additions is the only difference from the
/// textbook loop), and several rows are computed together so that their
/// independent sums hide the latency of the additions: 8 in `f64`, where
/// converting each weight to `f64` lengthens the loop, 4 in `f32` (measured
/// with `cargo bench -p physalpaca-benches -- network`).
#[inline]
fn dense<T: Real, const IN: usize, const OUT: usize>(
    layer: &Layer<&[f32]>,
    x: &[T; IN],
    act: Option<Activation>,
) -> [T; OUT] {
    if size_of::<T>() == 8 {
        dense_rows::<T, IN, OUT, 8>(layer, x, act)
    } else {
        dense_rows::<T, IN, OUT, 4>(layer, x, act)
    }
}

#[inline]
fn dense_rows<T: Real, const IN: usize, const OUT: usize, const ROWS: usize>(
    layer: &Layer<&[f32]>,
    x: &[T; IN],
    act: Option<Activation>,
) -> [T; OUT] {
    const { assert!(OUT.is_multiple_of(ROWS)) };
    let weight = &layer.weight[..IN * OUT];
    let bias = &layer.bias[..OUT];
    let full = IN / LANES * LANES;
    let mut y = [T::zero(); OUT];
    for i0 in (0..OUT).step_by(ROWS) {
        let rows: [&[f32]; ROWS] = core::array::from_fn(|r| &weight[(i0 + r) * IN..(i0 + r + 1) * IN]);
        let mut acc = [[T::zero(); LANES]; ROWS];
        for j0 in (0..full).step_by(LANES) {
            for (a, row) in acc.iter_mut().zip(&rows) {
                for l in 0..LANES {
                    a[l] += to_t::<T>(row[j0 + l]) * x[j0 + l];
                }
            }
        }
        for (r, (a, row)) in acc.iter().zip(&rows).enumerate() {
            let mut sum = (a[0] + a[1]) + (a[2] + a[3]);
            for j in full..IN {
                sum += to_t::<T>(row[j]) * x[j];
            }
            let pre = to_t::<T>(bias[i0 + r]) + sum;
            y[i0 + r] = match act {
                Some(Activation::Tanh) => pre.tanh(),
                Some(Activation::Relu) => pre.max(T::zero()),
                None => pre,
            };
        }
    }
    y
}

#[inline]
fn to_t<T: Real>(w: f32) -> T {
    T::lit(f64::from(w))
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
