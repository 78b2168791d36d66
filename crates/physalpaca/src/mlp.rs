//! Inference of the feature network (docs/weights.md): input
//! `z = [v, sin θ, cos θ, ω, F]`, standardized, two hidden layers with the
//! trained activation, a linear output reshaped row-major to
//! `Φ_net ∈ R^{4 × N_PHI}`.
//!
//! The model's weights stay `f32` wherever they live (flash, a loaded
//! file). On the portable kernels, `f32` reads them there and `f64` keeps
//! one copy converted to `f64` when it is built ([`Converted`], 103 kB),
//! because converting every weight on every step doubled the network's
//! cost with SSE2. With `std`, both also keep a transposed `f32` copy
//! (51 kB) for the dispatched kernels (`crate::simd`), where converting
//! eight weights is one instruction and halves the memory traffic. The arithmetic is the same either way (every `f32`
//! weight is exactly representable in `f64`). No allocation: activations
//! live on the stack.

use nalgebra::SMatrix;

use crate::simd::{Isa, Kernel, KernelPath};
use crate::weights::{Activation, HIDDEN, INPUT, Layer, N_PHI};
use crate::{Real, State};

/// Φ_net: the 4 × N_PHI learned feature matrix.
pub type NetFeatures<T> = SMatrix<T, 4, N_PHI>;

/// The network input `[v, sin θ, cos θ, ω, F]` (translation-invariant and
/// angle-periodic).
#[inline]
pub fn network_input<T: Real>(s: &State<T>, force: T) -> [T; INPUT] {
    let (sin, cos) = s[2].sin_cos();
    network_input_from(s, force, sin, cos)
}

/// [`network_input`] with `sin θ`, `cos θ` already computed.
#[inline]
pub(crate) fn network_input_from<T: Real>(s: &State<T>, force: T, sin: T, cos: T) -> [T; INPUT] {
    [s[1], sin, cos, s[3], force]
}

/// A stored weight as the kernel reads it in `T`: an `f32` (converted as it
/// is read) or a `T` already.
trait Weight<T>: Copy {
    fn get(self) -> T;
}

impl<T: Real> Weight<T> for f32 {
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn get(self) -> T {
        T::lit(f64::from(self))
    }
}

impl Weight<f64> for f64 {
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn get(self) -> f64 {
        self
    }
}

/// The most partial sums per row of [`dense`]: one AVX-512 register of
/// `f32`.
const MAX_LANES: usize = 16;

/// `W x + b` for a row-major weight matrix `W` (OUT × IN), in `T`. Each
/// row's dot product keeps one register's worth of partial sums (a
/// vectorizable reduction, summed pairwise at the end; the order of the
/// additions is the only difference from the textbook loop), and `ROWS`
/// rows are computed together so that their independent sums hide the
/// latency of the additions.
#[allow(clippy::inline_always)]
#[inline(always)]
fn dense<I: Isa, T: Real, W: Weight<T>, const IN: usize, const OUT: usize, const ROWS: usize>(
    weight: &[W],
    bias: &[W],
    x: &[T; IN],
) -> [T; OUT] {
    const { assert!(OUT.is_multiple_of(ROWS)) };
    let weight = &weight[..IN * OUT];
    let bias = &bias[..OUT];
    // A power of two, at most MAX_LANES.
    let lanes = I::WIDTH / size_of::<T>();
    let full = IN / lanes * lanes;
    let mut y = [T::zero(); OUT];
    // Rows i0, i0 + OUT/ROWS, …: their outputs are not adjacent, so the
    // compiler vectorizes along each row (contiguous weights) rather than
    // across rows (gathered weights).
    let stride = OUT / ROWS;
    for i0 in 0..stride {
        let rows: [&[W]; ROWS] = core::array::from_fn(|r| &weight[(i0 + r * stride) * IN..(i0 + r * stride + 1) * IN]);
        let mut acc = [[T::zero(); MAX_LANES]; ROWS];
        for j0 in (0..full).step_by(lanes) {
            for (a, row) in acc.iter_mut().zip(&rows) {
                for l in 0..lanes {
                    a[l] = I::madd(row[j0 + l].get(), x[j0 + l], a[l]);
                }
            }
        }
        for (r, (a, row)) in acc.iter_mut().zip(&rows).enumerate() {
            // Pairwise: (a0 + a1) + (a2 + a3) for four lanes.
            let mut n = lanes;
            while n > 1 {
                n /= 2;
                for l in 0..n {
                    a[l] = a[2 * l] + a[2 * l + 1];
                }
            }
            let mut sum = a[0];
            for j in full..IN {
                sum = I::madd(row[j].get(), x[j], sum);
            }
            y[i0 + r * stride] = bias[i0 + r * stride].get() + sum;
        }
    }
    y
}

/// The most outputs [`dense_columns`] computes together: eight AVX-512
/// registers of `f32` accumulators.
const MAX_BLOCK: usize = 128;

/// `W x + b` with `W` stored transposed (`wt[j]` is column j of W): each
/// output is `b_i + w_i0 x_0 + w_i1 x_1 + …` summed in that order,
/// eight registers of accumulators at a time ([`Isa::NET_BLOCK`] `f64`,
/// twice as many `f32`), so the loop over outputs vectorizes with `x_j`
/// broadcast (a row-major layout makes the compiler gather across rows).
#[allow(clippy::inline_always)]
#[inline(always)]
fn dense_columns<I: Isa, T: Real, W: Weight<T>, const IN: usize, const OUT: usize>(
    wt: &[[W; OUT]; IN],
    bias: &[W; OUT],
    x: &[T; IN],
) -> [T; OUT] {
    let block = I::NET_BLOCK * size_of::<f64>() / size_of::<T>();
    let block = if block > OUT { OUT } else { block };
    debug_assert!(OUT.is_multiple_of(block) && block <= MAX_BLOCK);
    let mut y: [T; OUT] = core::array::from_fn(|i| bias[i].get());
    for o in (0..OUT).step_by(block) {
        let mut acc = [T::zero(); MAX_BLOCK];
        acc[..block].copy_from_slice(&y[o..o + block]);
        // Two inputs per iteration (the same additions in the same order;
        // half the loop overhead).
        let (pairs, rest) = wt.as_chunks::<2>();
        let (xpairs, xrest) = x.as_chunks::<2>();
        for ([c0, c1], &[x0, x1]) in pairs.iter().zip(xpairs) {
            let (w0, w1) = (&c0[o..o + block], &c1[o..o + block]);
            for t in 0..block {
                acc[t] = I::madd(w0[t].get(), x0, acc[t]);
                acc[t] = I::madd(w1[t].get(), x1, acc[t]);
            }
        }
        for (col, &xj) in rest.iter().zip(xrest) {
            let w = &col[o..o + block];
            for t in 0..block {
                acc[t] = I::madd(w[t].get(), xj, acc[t]);
            }
        }
        y[o..o + block].copy_from_slice(&acc[..block]);
    }
    y
}

/// The hidden activation over a whole layer (one pass, so that `tanh`
/// vectorizes).
#[allow(clippy::inline_always)]
#[inline(always)]
fn activate<T: Real, const N: usize>(y: &mut [T; N], act: Activation, tanh: impl Fn(T) -> T) {
    match act {
        Activation::Tanh => y.iter_mut().for_each(|v| *v = tanh(*v)),
        Activation::Relu => y.iter_mut().for_each(|v| *v = v.max(T::zero())),
    }
}

/// Evaluates the polynomial with coefficients `c` (highest degree first)
/// at `x` by Horner's rule.
#[allow(clippy::inline_always)]
#[inline(always)]
fn horner<const N: usize>(x: f64, c: [f64; N]) -> f64 {
    c[1..].iter().fold(c[0], |acc, &k| acc * x + k)
}

/// `exp(t)` for `−745 < t ≤ 0` as `2ⁿ·u/d` (Cephes' `exp` in its Padé form
/// `exp(r) = (Q + rP)/(Q − rP)`, `n = round(t / ln 2)`, `r = t − n ln 2`):
/// returns `(2ⁿ, u, d)`, so that a caller can fold the division into its
/// own. `t` must be at least −1022 ln 2 (2ⁿ normal); only IEEE `+ − × ÷` and
/// bit operations.
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn exp_pade_parts(t: f64) -> (f64, f64, f64) {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 · 2⁵²: adding it rounds to an integer
    let nm = t * core::f64::consts::LOG2_E + MAGIC;
    let n = nm - MAGIC;
    let r = t - n * 6.931_457_519_531_25e-1 - n * 1.428_606_820_309_417_2e-6;
    let rr = r * r;
    let px = r * horner(rr, [1.261_771_930_748_105_9e-4, 3.029_944_077_074_419_6e-2, 9.999_999_999_999_999e-1]);
    let qx = horner(rr, [3.001_985_051_386_644_5e-6, 2.524_483_403_496_841e-3, 2.272_655_482_081_550_3e-1, 2.0]);
    // 2ⁿ for −1022 ≤ n ≤ 0, from the low bits of nm (n in two's complement, 2⁵¹ + n).
    let scale = f64::from_bits(nm.to_bits().wrapping_add(1023) << 52);
    (scale, qx + px, qx - px)
}

/// `exp(t)` for `t ≤ 0` ([`exp_pade_parts`]): within a few units in the
/// last place of libm's, several times faster, and the same bits on every
/// platform. Below −700 (where `exp` is under 1e-304) it is 0, and NaN stays
/// NaN. For positive `t` it is not `exp`.
#[inline]
pub(crate) fn exp_nonpositive(t: f64) -> f64 {
    let (scale, u, d) = exp_pade_parts(t.max(-700.0));
    let e = scale * (u / d);
    if t >= -700.0 {
        e
    } else if t.is_nan() {
        t
    } else {
        0.0
    }
}

/// `tanh(x)` in `f64`, branch-free (a layer of them vectorizes), to within
/// a few units in the last place of libm's: the rational approximation of
/// Cephes' `tanh` for `|x| < 0.625`; above, `(1 − e)/(1 + e)` with
/// `e = exp(−2|x|)` from Cephes' `exp` ([`exp_pade_parts`]),
/// folded so that one division serves both branches. ±1 for `|x| ≥ 20`, NaN for
/// NaN. Only IEEE `+ − × ÷` and bit operations: the same bits on every
/// platform.
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn tanh_f64(x: f64) -> f64 {
    let a = x.abs();
    // |x| < 0.625: |x| + |x| z P(z) / Q(z), z = x².
    let z = a * a;
    let p = horner(z, [-9.643_991_794_250_523e-1, -9.928_772_310_019_186e1, -1.614_687_684_417_084_5e3]);
    let q = horner(z, [1.0, 1.128_116_784_916_329_3e2, 2.235_488_390_601_004_6e3, 4.844_063_053_251_255e3]);
    let (small_num, small_den) = (a * z * p, q);
    // |x| ≥ 0.625: e = exp(−2a) = 2ⁿ u/d, so (1 − e)/(1 + e) = (d − s·u)/(d + s·u).
    let (scale, u, d) = exp_pade_parts(-2.0 * a.min(20.0));
    let (large_num, large_den) = (d - scale * u, d + scale * u);
    let small = a < 0.625;
    let (num, den, add) = if small { (small_num, small_den, a) } else { (large_num, large_den, 0.0) };
    let y = add + num / den;
    let y = if x.is_nan() { x } else { y };
    y.copysign(x)
}

/// The network as borrowed `f32` slices whose lengths were checked (built
/// by [`crate::estimator::Estimator`]); public only for [`NetStore`].
#[doc(hidden)]
#[derive(Debug, Clone)]
pub struct Mlp<'a> {
    /// The three layers.
    pub layers: [Layer<&'a [f32]>; 3],
    /// The hidden activation.
    pub activation: Activation,
}

/// A scalar the network runs in: [`Real`] plus how an estimator holds the
/// network's weights for it. `f32` reads the model's `f32` weights where
/// they live; `f64` keeps a copy converted once. Implemented for `f32` and
/// `f64`; generic code that builds an [`crate::estimator::Estimator`] bounds
/// its scalar by this trait.
pub trait NetScalar: Real {
    /// The network as the arithmetic of this scalar reads it.
    #[doc(hidden)]
    type Store: NetStore<Self>;
}

/// `f32` without `std` (no dispatched kernels): the model's weights are
/// read where they live, no copy.
#[cfg(not(feature = "std"))]
impl NetScalar for f32 {
    type Store = ();
}

/// `f32` with `std`: the portable kernels read the model's weights where
/// they live (the same bits as a `no_std` build); the dispatched ones a
/// transposed copy (51 kB).
#[cfg(feature = "std")]
impl NetScalar for f32 {
    type Store = Converted<f32>;
}

#[cfg(not(feature = "std"))]
impl NetScalar for f64 {
    type Store = Converted<f64>;
}

#[cfg(feature = "std")]
impl NetScalar for f64 {
    type Store = Net64;
}

/// How an estimator holds the network for the scalar `T` (see
/// [`NetScalar`]): an implementation detail, public only because
/// [`NetScalar`] names it.
#[doc(hidden)]
pub trait NetStore<T>: Clone + core::fmt::Debug + Send + Sync + 'static {
    /// Built once from the model's checked `f32` layers.
    fn new(net: &Mlp<'_>) -> Self;
    /// Φ_net at the already standardized input `z` on instruction set
    /// `I`; `net` is the same network this store was built from.
    /// Implementations are `#[inline(always)]` (see `simd::Kernel`).
    fn features_isa<I: Isa>(&self, net: &Mlp<'_>, z: &[T; INPUT]) -> NetFeatures<T>;

    /// Φ_net on kernel path `path`.
    #[inline]
    fn features(&self, net: &Mlp<'_>, z: &[T; INPUT], path: KernelPath) -> NetFeatures<T>
    where
        T: Real,
    {
        crate::simd::dispatch(path, FeaturesOp { store: self, net, z, _t: core::marker::PhantomData })
    }
}

/// [`NetStore::features`] as a [`Kernel`].
struct FeaturesOp<'a, 'n, T, S> {
    store: &'a S,
    net: &'a Mlp<'n>,
    z: &'a [T; INPUT],
    _t: core::marker::PhantomData<T>,
}

impl<T, S: NetStore<T>> Kernel for FeaturesOp<'_, '_, T, S> {
    type Output = NetFeatures<T>;
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn run<I: Isa>(self) -> Self::Output {
        self.store.features_isa::<I>(self.net, self.z)
    }
}

/// `exp(t)` in `f32` for `−18 ≤ t ≤ 0` (Cephes' `expf`: `2ⁿ·p(r)`,
/// `n = round(t / ln 2)`, `r = t − n ln 2` in two parts, a degree-7
/// polynomial): only IEEE `+ − ×` and bit operations, unfused, so the same
/// bits on every path and platform.
#[allow(clippy::inline_always)]
#[inline(always)]
fn exp_f32_small(t: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2²³: adding it rounds to an integer
    let nm = t * core::f32::consts::LOG2_E + MAGIC;
    let n = nm - MAGIC;
    let r = t - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 1.666_666_5e-1)
        * r
        + 5e-1;
    let e = p * (r * r) + r + 1.0;
    // 2ⁿ for −26 ≤ n ≤ 0, from the low bits of nm (2²² + n).
    f32::from_bits(nm.to_bits().wrapping_add(127) << 23) * e
}

/// `tanh(x)` in `f32`, branch-free (a layer of them vectorizes in 16-lane
/// registers), within 1 unit in the last place of the correctly rounded
/// value: Cephes' `tanhf` polynomial for `|x| < 0.625`; above,
/// `(1 − e)/(1 + e)` with `e = exp(−2|x|)` ([`exp_f32_small`]). ±1 for
/// `|x| ≥ 9` (where tanh rounds to 1), NaN for NaN. Only IEEE operations,
/// unfused: the same bits on every path and platform. (Until this form,
/// the `f32` network computed [`tanh_f64`] and rounded it: twice the
/// vectors, and an `f64` division per eight values.)
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    let z = a * a;
    let p = (((-5.704_988_7e-3 * z + 2.063_909e-2) * z - 5.373_971_6e-2) * z + 1.333_144_2e-1) * z - 3.333_328e-1;
    let small = a * z * p + a;
    let e = exp_f32_small(-2.0 * a.min(9.0));
    let large = (1.0 - e) / (1.0 + e);
    let y = if a < 0.625 { small } else { large };
    let y = if x.is_nan() { x } else { y };
    y.copysign(x)
}

/// Φ_net in `f32` from the model's own row-major weights, where they are
/// (the portable `f32` kernels).
#[allow(clippy::inline_always)]
#[inline(always)]
fn features_in_place<I: Isa>(net: &Mlp<'_>, z: &[f32; INPUT]) -> NetFeatures<f32> {
    let [l0, l1, l2] = &net.layers;
    let mut h1: [f32; HIDDEN] = dense::<I, _, _, INPUT, HIDDEN, 4>(l0.weight, l0.bias, z);
    activate(&mut h1, net.activation, tanh_f32);
    let mut h2: [f32; HIDDEN] = dense::<I, _, _, HIDDEN, HIDDEN, 4>(l1.weight, l1.bias, &h1);
    activate(&mut h2, net.activation, tanh_f32);
    let out: [f32; 4 * N_PHI] = dense::<I, _, _, HIDDEN, { 4 * N_PHI }, 4>(l2.weight, l2.bias, &h2);
    NetFeatures::from_fn(|i, j| out[i * N_PHI + j])
}

/// `f32` without `std`: the model's own weights are read where they are.
#[cfg(not(feature = "std"))]
impl NetStore<f32> for () {
    fn new(_: &Mlp<'_>) -> Self {}

    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn features_isa<I: Isa>(&self, net: &Mlp<'_>, z: &[f32; INPUT]) -> NetFeatures<f32> {
        features_in_place::<I>(net, z)
    }
}

/// `f32` with `std`: the portable path reads the model's weights in place,
/// the dispatched paths the transposed copy.
#[cfg(feature = "std")]
impl NetStore<f32> for Converted<f32> {
    fn new(net: &Mlp<'_>) -> Self {
        Converted::convert(net)
    }

    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn features_isa<I: Isa>(&self, net: &Mlp<'_>, z: &[f32; INPUT]) -> NetFeatures<f32> {
        if I::WIDTH > crate::simd::Portable::WIDTH {
            self.columns::<I, f32>(z, tanh_f32)
        } else {
            features_in_place::<I>(net, z)
        }
    }
}

/// The network's weights converted to `T` once, each layer transposed
/// for [`dense_columns`]. The output layer's columns are stored in the
/// column-major order of Φ_net, so its output is Φ_net without a
/// transposition.
#[doc(hidden)]
#[derive(Copy)]
pub struct Converted<T> {
    activation: Activation,
    w0: [[T; HIDDEN]; INPUT],
    b0: [T; HIDDEN],
    w1: [[T; HIDDEN]; HIDDEN],
    b1: [T; HIDDEN],
    w2: [[T; 4 * N_PHI]; HIDDEN],
    b2: [T; 4 * N_PHI],
}

// A memcpy on purpose: a derived clone would be field-wise.
#[allow(clippy::expl_impl_clone_on_copy)]
impl<T: Copy> Clone for Converted<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> core::fmt::Debug for Converted<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Converted").field("activation", &self.activation).finish_non_exhaustive()
    }
}

/// `wt[j][i] = W[row(i), j]` of a row-major OUT × IN `f32` layer.
fn transposed<T: Real, const IN: usize, const OUT: usize>(w: &[f32], row: impl Fn(usize) -> usize) -> [[T; OUT]; IN] {
    core::array::from_fn(|j| core::array::from_fn(|i| T::lit(f64::from(w[row(i) * IN + j]))))
}

impl<T: Real> Converted<T> {
    fn convert(net: &Mlp<'_>) -> Self {
        let [l0, l1, l2] = &net.layers;
        // Output r = j·4 + i of the stored output layer is output i·N_PHI + j
        // of the model's: Φ_net[i, j] in column-major order.
        let phi_order = |r: usize| (r % 4) * N_PHI + r / 4;
        let same = |r: usize| r;
        let lit = |x: f32| T::lit(f64::from(x));
        Self {
            activation: net.activation,
            w0: transposed::<T, INPUT, HIDDEN>(l0.weight, same),
            b0: core::array::from_fn(|i| lit(l0.bias[i])),
            w1: transposed::<T, HIDDEN, HIDDEN>(l1.weight, same),
            b1: core::array::from_fn(|i| lit(l1.bias[i])),
            w2: transposed::<T, HIDDEN, { 4 * N_PHI }>(l2.weight, phi_order),
            b2: core::array::from_fn(|r| lit(l2.bias[phi_order(r)])),
        }
    }

    /// Φ_net from the transposed copy.
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn columns<I: Isa, U: Real>(&self, z: &[U; INPUT], tanh: impl Fn(U) -> U + Copy) -> NetFeatures<U>
    where
        T: Weight<U>,
    {
        let mut h1 = dense_columns::<I, U, T, INPUT, HIDDEN>(&self.w0, &self.b0, z);
        activate(&mut h1, self.activation, tanh);
        let mut h2 = dense_columns::<I, U, T, HIDDEN, HIDDEN>(&self.w1, &self.b1, &h1);
        activate(&mut h2, self.activation, tanh);
        NetFeatures::from_column_slice(&dense_columns::<I, U, T, HIDDEN, { 4 * N_PHI }>(&self.w2, &self.b2, &h2))
    }
}

impl NetStore<f64> for Converted<f64> {
    fn new(net: &Mlp<'_>) -> Self {
        Self::convert(net)
    }

    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn features_isa<I: Isa>(&self, _: &Mlp<'_>, z: &[f64; INPUT]) -> NetFeatures<f64> {
        self.columns::<I, f64>(z, tanh_f64)
    }
}

/// `f64` with `std`: the portable path reads the `f64` copy; the
/// dispatched paths the transposed `f32` copy, widened as it is read
/// (exact, so the same numbers at half the memory traffic).
#[cfg(feature = "std")]
#[doc(hidden)]
#[derive(Clone, Debug)]
pub struct Net64 {
    wide: Converted<f64>,
    narrow: Converted<f32>,
}

#[cfg(feature = "std")]
impl NetStore<f64> for Net64 {
    fn new(net: &Mlp<'_>) -> Self {
        Self { wide: Converted::convert(net), narrow: Converted::convert(net) }
    }

    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn features_isa<I: Isa>(&self, _: &Mlp<'_>, z: &[f64; INPUT]) -> NetFeatures<f64> {
        if I::WIDTH > crate::simd::Portable::WIDTH {
            self.narrow.columns::<I, f64>(z, tanh_f64)
        } else {
            self.wide.columns::<I, f64>(z, tanh_f64)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{exp_nonpositive, tanh_f64};

    /// The dispatched f64 network reads the f32 copy widened: the same
    /// bits as the f64 copy, on each dispatched instruction set (called
    /// here without the target features: the same arithmetic, slower).
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    #[test]
    fn the_widened_f32_copy_gives_the_f64_copys_bits() {
        use super::{Converted, INPUT, Layer, Mlp};
        use crate::simd::{Avx2, Avx512};
        use crate::weights::{Model, Variant};
        fn borrow(x: &Layer<alloc::vec::Vec<f32>>) -> Layer<&[f32]> {
            Layer { weight: x.weight.as_slice(), bias: x.bias.as_slice() }
        }
        let model = Model::untrained(Variant::Adaptive, 5);
        let l = &model.layers;
        let net = Mlp { layers: [borrow(&l[0]), borrow(&l[1]), borrow(&l[2])], activation: model.activation };
        let (wide, narrow) = (Converted::<f64>::convert(&net), Converted::<f32>::convert(&net));
        let mut rng = crate::excitation::Rng::new(1);
        for _ in 0..50 {
            let z: [f64; INPUT] = core::array::from_fn(|_| rng.normal());
            let a = wide.columns::<Avx2, f64>(&z, tanh_f64);
            assert_eq!(a, narrow.columns::<Avx2, f64>(&z, tanh_f64));
            let b = wide.columns::<Avx512, f64>(&z, tanh_f64);
            assert_eq!(b, narrow.columns::<Avx512, f64>(&z, tanh_f64));
        }
    }

    /// Within 2 representable values of libm's tanh (itself within 1 ulp
    /// of the truth) over
    /// the whole range, exact at the ends, NaN for NaN.
    #[test]
    fn tanh_matches_libm() {
        let mut worst = 0.0f64;
        let mut x = -25.0;
        while x < 25.0 {
            for v in [x, x * 1e-3, x * 1e-9] {
                let (a, b) = (tanh_f64(v), libm::tanh(v));
                // Distance in representable values (same sign here).
                let d = a.to_bits().abs_diff(b.to_bits());
                worst = worst.max(d as f64);
            }
            x += 0.000_731;
        }
        assert!(worst <= 2.0, "{worst} values apart");
        for v in [0.0, -0.0, 20.0, 1e300, f64::INFINITY, -f64::INFINITY, 1e-310] {
            assert_eq!(tanh_f64(v).to_bits(), libm::tanh(v).to_bits(), "{v}");
        }
        assert!(tanh_f64(f64::NAN).is_nan());
    }

    /// Within 1 representable value of the correctly rounded tanh (libm's
    /// `f64` tanh, rounded) over the whole `f32` range that matters, exact
    /// at 0 and beyond ±9.1 (where tanh rounds to 1), odd, NaN for NaN.
    #[test]
    fn tanh_f32_matches_the_rounded_f64_tanh() {
        use super::tanh_f32;
        let mut worst = 0u32;
        let mut x = -12.0f32;
        while x < 12.0 {
            for v in [x, x * 1e-3, x * 1e-7, x * 0.05] {
                let (a, b) = (tanh_f32(v), libm::tanh(f64::from(v)) as f32);
                worst = worst.max(a.to_bits().abs_diff(b.to_bits()));
                assert_eq!(tanh_f32(-v).to_bits(), (-a).to_bits(), "odd at {v}");
            }
            x += 0.000_173;
        }
        assert!(worst <= 1, "{worst} values apart");
        for v in [0.0f32, -0.0, 9.1, 9.5, 20.0, 1e30, f32::INFINITY, f32::NEG_INFINITY, 1e-40, -1e-40] {
            assert_eq!(tanh_f32(v).to_bits(), (libm::tanh(f64::from(v)) as f32).to_bits(), "{v}");
        }
        assert!(tanh_f32(f32::NAN).is_nan());
    }

    /// Within 2 representable values of libm's exp over [−700, 0]; exactly
    /// 1 at 0 (a settled run-length weight), 0 below −700 and at −∞, NaN
    /// for NaN.
    #[test]
    fn exp_nonpositive_matches_libm() {
        let mut worst = 0u64;
        let mut t = -700.0;
        while t <= 0.0 {
            for v in [t, t * 1e-3, t * 1e-9] {
                worst = worst.max(exp_nonpositive(v).to_bits().abs_diff(libm::exp(v).to_bits()));
            }
            t += 0.013_7;
        }
        assert!(worst <= 2, "{worst} values apart");
        assert_eq!(exp_nonpositive(0.0).to_bits(), 1.0f64.to_bits());
        assert_eq!(exp_nonpositive(-0.0).to_bits(), 1.0f64.to_bits());
        for v in [-700.5, -1e4, f64::NEG_INFINITY] {
            assert_eq!(exp_nonpositive(v).to_bits(), 0.0f64.to_bits(), "{v}");
        }
        assert!(exp_nonpositive(f64::NAN).is_nan());
    }
}
