//! The update of K beliefs at once, stored as a structure of arrays: entry
//! `(i, j)` of every hypothesis' `P` side by side (`[T; K]`), so that each
//! operation of [`kernel`](super::kernel) becomes one loop over the
//! hypotheses, which fills whole vector registers on every path with no
//! remainder rows, strided copies or horizontal sums. This is how
//! `crate::changepoint::RunLengthPosterior` updates its K > 1 hypotheses;
//! they share Φ, b and y.
//!
//! **The same numbers.** Each lane goes through exactly the operations of
//! [`kernel::prepare`](super::kernel::prepare) and
//! [`kernel::commit`](super::kernel::commit), in the same order (every sum
//! over j in order, the same multiply-adds): only which hypothesis a vector
//! lane holds differs. So a hypothesis gets the bits that the plain
//! [`Posterior`](super::Posterior) on the same path would give it
//! (`changepoint` tests check this on every path).
//!
//! **Storage.** `cov[j][i][h]` is `P_h(i, j)`. Only the lower triangle
//! (`i ≥ j`) is kept: the commit writes it, and the product `P Φᵀ` reads
//! `P(i, j)` for `i < j` from `(j, i)`. The kernel keeps `P` exactly
//! symmetric (see `kernel::commit`), so the two entries were equal bits
//! anyway; the mirror copy was the strided half of the old commit.
//!
//! **Work.** Lanes are processed in blocks of [`block`] hypotheses (two
//! vector registers), and only the blocks that hold a live hypothesis are
//! touched; the lanes after the last live one in its block are computed and
//! ignored.

use super::kernel::{self, Features, Prepared};
use super::{HoldsPrediction, gaussian_log_density, half_log_det};
use crate::simd::{Isa, MAX_ROWS};
use crate::{Error, Real};
use nalgebra::SVector;

/// K lanes of one entry.
pub(crate) type Lanes<T, const K: usize> = [T; K];

/// Hypotheses handled together: two vector registers' worth
/// ([`Isa::rows`]), halved until it divides K.
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn block<I: Isa, T, const K: usize>() -> usize {
    let mut g = I::rows::<T>();
    while g > 1 && !K.is_multiple_of(g) {
        g /= 2;
    }
    g
}

/// Runs `$run!(G, h)` for the block of `$g` lanes from `$h0` ([`block`])
/// with the block size as a constant `G` (16, 8, 4 or 2; otherwise lane by
/// lane with `G` = 1): with a run-time block size LLVM compiled the lane
/// loops to scalar code.
macro_rules! per_block {
    ($g:expr, $h0:expr, $run:ident) => {
        match $g {
            16 => $run!(16, $h0),
            8 => $run!(8, $h0),
            4 => $run!(4, $h0),
            2 => $run!(2, $h0),
            g => {
                for h in $h0..$h0 + g {
                    $run!(1, h);
                }
            }
        }
    };
}

/// The K beliefs, borrowed: means `mean[i][h]`, lower triangles
/// `cov[j][i][h]` (i ≥ j), the time update (inflation `1/λ`, the diagonal of
/// Q per lane or none) and each lane's Σ_ε, `noise[k][l][h]`.
pub(crate) struct LaneMoments<'a, T, const N: usize, const K: usize, const D: usize> {
    pub(crate) mean: &'a [Lanes<T, K>; N],
    pub(crate) cov: &'a [[Lanes<T, K>; N]; N],
    pub(crate) inflate: T,
    pub(crate) q: Option<&'a [Lanes<T, K>; N]>,
    pub(crate) noise: &'a [[Lanes<T, K>; D]; D],
}

/// Why a lane's update failed, in the order `kernel::prepare` checks.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Failure {
    None,
    Predict,
    Indefinite,
    Update,
}

impl Failure {
    /// The error `kernel::prepare` returns for it (`None` for no failure).
    pub(crate) fn error(self) -> Option<Error> {
        match self {
            Self::None => None,
            Self::Predict => Some(kernel::PREDICT_FAILED),
            Self::Indefinite => Some(kernel::INDEFINITE),
            Self::Update => Some(kernel::UPDATE_FAILED),
        }
    }
}

/// The first failure among the lanes `..live`, as `kernel::prepare` on
/// the hypotheses in order would have returned it.
pub(crate) fn first_error(fail: &[Failure], live: usize) -> Option<Error> {
    fail[..live].iter().find_map(|f| f.error())
}

/// `c[k][i] = Σ_j P(i, j) Φ(k, j)` (j in order) for the blocks that hold
/// a live lane, `g` lanes of four rows in registers.
#[allow(clippy::inline_always)]
#[inline(always)]
fn product<I: Isa, T: Real, const N: usize, const K: usize, const D: usize>(
    cov: &[[Lanes<T, K>; N]; N],
    phi_rows: &[[T; D]],
    c: &mut [[Lanes<T, K>; N]; D],
    live: usize,
) {
    let g = block::<I, T, K>();
    let blocks = live.div_ceil(g);
    for blk in 0..blocks {
        let h0 = blk * g;
        for i in 0..N {
            let mut acc = [[T::zero(); MAX_ROWS]; D];
            // j ≤ i: the lower triangle's row i; j > i: its column i.
            for j in 0..=i {
                madd_lanes::<I, T, D>(&mut acc, &cov[j][i][h0..h0 + g], &phi_rows[j]);
            }
            for j in i + 1..N {
                madd_lanes::<I, T, D>(&mut acc, &cov[i][j][h0..h0 + g], &phi_rows[j]);
            }
            for (ck, a) in c.iter_mut().zip(&acc) {
                ck[i][h0..h0 + g].copy_from_slice(&a[..g]);
            }
        }
    }
}

/// [`kernel::predict`] for every lane: writes `c = (P/λ + Q) Φᵀ` into
/// `c[k][i][h]` and each lane's prediction into `preds[h]` (every entry of
/// every lane), and returns the bound `max_i P_ii (+ max q)` of each
/// lane's entries and whether it failed.
#[allow(clippy::inline_always, clippy::needless_range_loop)]
#[inline(always)]
pub(crate) fn predict<I: Isa, T: Real, const N: usize, const K: usize, const D: usize, P>(
    m: &LaneMoments<'_, T, N, K, D>,
    f: &Features<'_, T, D>,
    c: &mut [[Lanes<T, K>; N]; D],
    live: usize,
    preds: &mut [P; K],
) -> (Lanes<T, K>, [Failure; K])
where
    P: HoldsPrediction<T, D>,
{
    let phi = &f.phi[..D * N];
    let phi_rows = phi.as_chunks::<D>().0;
    let (cov, mean) = (m.cov, m.mean);
    product::<I, T, N, K, D>(cov, phi_rows, c, live);
    let mut cov_max = [T::zero(); K];
    for i in 0..N {
        row_barrier();
        for h in 0..K {
            let d = cov[i][i][h].abs();
            cov_max[h] = if d > cov_max[h] { d } else { cov_max[h] };
        }
    }
    if m.inflate != T::one() {
        for ck in c.iter_mut() {
            for row in ck.iter_mut() {
                row_barrier();
                for x in row {
                    *x *= m.inflate;
                }
            }
        }
    }
    if let Some(q) = m.q {
        for (k, ck) in c.iter_mut().enumerate() {
            for i in 0..N {
                row_barrier();
                let fk = phi[D * i + k];
                for h in 0..K {
                    ck[i][h] = I::madd(q[i][h], fk, ck[i][h]);
                }
            }
        }
        let mut q_max = [T::zero(); K];
        for qi in q {
            row_barrier();
            for h in 0..K {
                q_max[h] = if qi[h] > q_max[h] { qi[h] } else { q_max[h] };
            }
        }
        for h in 0..K {
            cov_max[h] += q_max[h];
        }
    }
    // Φμ + b and the lower triangle of Φ c, each a sum over j in order,
    // for the blocks that hold a live lane: a block's sums in registers
    // across a pass over j (lane by lane over all K they ran as scalars,
    // 16% of the K = 32 step).
    let g = block::<I, T, K>();
    let mut pred = [[T::zero(); K]; D];
    let mut s = [[[T::zero(); K]; D]; D];
    for blk in 0..live.div_ceil(g) {
        let h0 = blk * g;
        macro_rules! run {
            ($g:literal, $h:expr) => {
                mean_sums::<I, T, N, K, D, $g>(phi_rows, mean, f.b, $h, &mut pred)
            };
        }
        per_block!(g, h0, run);
        lower_sums_block::<I, T, N, K, D>(phi_rows, c, g, h0, &mut s);
    }
    let mut fail = [Failure::None; K];
    for h in 0..K {
        let p = preds[h].prediction_mut();
        for k in 0..D {
            p.mean[k] = pred[k][h];
            for l in 0..D {
                p.cov[(k, l)] = m.noise[k][l][h];
            }
            for l in 0..=k {
                p.cov[(k, l)] += s[k][l][h];
            }
        }
        for k in 0..D {
            for l in 0..k {
                p.cov[(l, k)] = p.cov[(k, l)];
            }
        }
        if !(p.mean.iter().all(|x| x.finite()) && p.cov.iter().all(|x| x.finite())) {
            fail[h] = Failure::Predict;
        }
    }
    (cov_max, fail)
}

/// `pred[k][h] = b_k + Σ_j Φ(k, j) μ_h[j]` (j in order) for the `G` lanes
/// from `h0`, the D sums in registers; `G` a constant, as in
/// [`lower_sums`].
#[allow(clippy::inline_always)]
#[inline(always)]
fn mean_sums<I: Isa, T: Real, const N: usize, const K: usize, const D: usize, const G: usize>(
    phi_rows: &[[T; D]],
    mean: &[Lanes<T, K>; N],
    b: &SVector<T, D>,
    h0: usize,
    pred: &mut [Lanes<T, K>; D],
) {
    let mut acc = [[T::zero(); G]; D];
    for (a, &bk) in acc.iter_mut().zip(b.iter()) {
        *a = [bk; G];
    }
    for (fj, mj) in phi_rows.iter().zip(mean) {
        row_barrier();
        let x = take::<T, K, G>(mj, h0);
        for (a, &fk) in acc.iter_mut().zip(fj) {
            for h in 0..G {
                a[h] = I::madd(fk, x[h], a[h]);
            }
        }
    }
    for (pk, a) in pred.iter_mut().zip(&acc) {
        pk[h0..h0 + G].copy_from_slice(a);
    }
}

/// `s[k][l][h] = Σ_j Φ(k, j) c[l][j][h]` (j in order) for the `G` lanes
/// from `h0` and the rows k of the lower triangle that pass `PASS` takes
/// (0: the first and the last, 1: the others; for D = 4 five sums each,
/// 10 or 20 registers), the sums in registers. `G` is a constant so that
/// the lane loops compile to whole vectors (with a run-time block size
/// they compiled to scalar code).
#[allow(clippy::inline_always)]
#[inline(always)]
fn lower_sums<I: Isa, T: Real, const N: usize, const K: usize, const D: usize, const G: usize, const PASS: usize>(
    phi_rows: &[[T; D]],
    c: &[[Lanes<T, K>; N]; D],
    h0: usize,
    s: &mut [[Lanes<T, K>; D]; D],
) {
    let (pairs, n) = const { pass_pairs::<D, PASS>() };
    let mut acc = [[T::zero(); G]; MAX_PAIRS];
    for (j, fj) in phi_rows.iter().enumerate().take(N) {
        row_barrier();
        for (a, &(k, l)) in acc.iter_mut().zip(&pairs).take(n) {
            let x = take::<T, K, G>(&c[l][j], h0);
            for h in 0..G {
                a[h] = I::madd(fj[k], x[h], a[h]);
            }
        }
    }
    for (a, &(k, l)) in acc.iter().zip(&pairs).take(n) {
        s[k][l][h0..h0 + G].copy_from_slice(a);
    }
}

/// The most entries of a lower triangle one [`lower_sums`] pass takes.
const MAX_PAIRS: usize = 6;

/// The entries `(k, l)`, `l ≤ k`, of the rows k that pass `PASS` of
/// [`lower_sums`] takes, and their number: pass 0 the first and the last
/// row, pass 1 the others (for D = 4, five each).
const fn pass_pairs<const D: usize, const PASS: usize>() -> ([(usize, usize); MAX_PAIRS], usize) {
    let mut out = [(0, 0); MAX_PAIRS];
    let mut n = 0;
    let mut k = 0;
    while k < D {
        if (k == 0 || k + 1 == D) == (PASS == 0) {
            let mut l = 0;
            while l <= k {
                assert!(n < MAX_PAIRS, "D too large for lower_sums");
                out[n] = (k, l);
                n += 1;
                l += 1;
            }
        }
        k += 1;
    }
    (out, n)
}

/// [`lower_sums`] for the block size `g` ([`block`]), both passes.
#[allow(clippy::inline_always)]
#[inline(always)]
fn lower_sums_block<I: Isa, T: Real, const N: usize, const K: usize, const D: usize>(
    phi_rows: &[[T; D]],
    c: &[[Lanes<T, K>; N]; D],
    g: usize,
    h0: usize,
    s: &mut [[Lanes<T, K>; D]; D],
) {
    macro_rules! run {
        ($g:literal, $h:expr) => {{
            lower_sums::<I, T, N, K, D, $g, 0>(phi_rows, c, $h, s);
            lower_sums::<I, T, N, K, D, $g, 1>(phi_rows, c, $h, s);
        }};
    }
    per_block!(g, h0, run);
}

/// Marks the top of a loop over rows whose body is a loop over the lanes
/// of a block. Without it LLVM unrolls the lane loop (its trip count is a
/// constant) and then vectorizes the *row* loop with gathers and scatters
/// (stride K), which made the AVX-512 K = 16 step 2.6× slower than the
/// AVX2 one; the barrier (an empty `black_box`, no instruction) keeps the
/// row loop scalar, so that the lanes fill the vectors.
#[allow(clippy::inline_always)]
#[inline(always)]
fn row_barrier() {
    core::hint::black_box(());
}

/// `acc[k][l] += v[l]·f[k]` for the lanes of one block.
#[allow(clippy::inline_always)]
#[inline(always)]
fn madd_lanes<I: Isa, T: Real, const D: usize>(acc: &mut [[T; MAX_ROWS]; D], v: &[T], f: &[T; D]) {
    for (a, &fk) in acc.iter_mut().zip(f) {
        for (a, &x) in a.iter_mut().zip(v) {
            *a = I::madd(x, fk, *a);
        }
    }
}

/// [`kernel::prepare`] for every lane: leaves `W = (P/λ + Q) Φᵀ L⁻ᵀ` in `w`
/// (`w[k][i][h]`), each lane's prepared update in `out` and returns each
/// lane's failure (a failed lane's `out` is meaningless). Nothing but `w`
/// and `out` is written. `out` is the caller's, not a returned array: at
/// K = 32 the by-value results of this and of [`predict`] were moved with
/// `memmove`, 3.7% of the step.
#[allow(clippy::inline_always, clippy::needless_range_loop)]
#[inline(always)]
pub(crate) fn prepare<I: Isa, T: Real, const N: usize, const K: usize, const D: usize>(
    m: &LaneMoments<'_, T, N, K, D>,
    f: &Features<'_, T, D>,
    y: &SVector<T, D>,
    w: &mut [[Lanes<T, K>; N]; D],
    live: usize,
    out: &mut [Prepared<T, D>; K],
) -> [Failure; K] {
    let (cov_max, mut fail) = predict::<I, T, N, K, D, _>(m, f, w, live, out);
    let preds = |h: usize| &out[h].update.prediction;
    // The D × D factors, per lane (the scalar kernel's own functions).
    let mut lneg = [[[T::zero(); K]; D]; D];
    let mut inv = [[T::one(); K]; D];
    let mut z = [[T::zero(); K]; D];
    let mut hld = [T::zero(); K];
    for h in 0..live {
        if fail[h] != Failure::None {
            continue;
        }
        let Some(l) = kernel::cholesky(&preds(h).cov) else {
            fail[h] = Failure::Indefinite;
            continue;
        };
        let mut inv_h = [T::zero(); D];
        for (k, x) in inv_h.iter_mut().enumerate() {
            *x = l[(k, k)].recip();
        }
        let zh = kernel::forward(&l, &inv_h, &(y - preds(h).mean));
        for k in 0..D {
            inv[k][h] = inv_h[k];
            z[k][h] = zh[k];
            for j in 0..k {
                lneg[k][j][h] = -l[(k, j)];
            }
        }
        hld[h] = half_log_det(&l);
    }
    let (w_max, ok) = whiten::<I, T, N, K, D>(m, w, &lneg, &inv, &z, live);
    for h in 0..live {
        if fail[h] != Failure::None {
            continue;
        }
        let zh = SVector::<T, D>::from_fn(|k, _| z[k][h]);
        let bound = cov_max[h] * m.inflate + T::lit(D as f64) * w_max[h] * w_max[h];
        let log_likelihood = gaussian_log_density::<T, D>(zh.norm_squared(), hld[h]);
        if !(ok[h] && bound.finite() && zh.iter().all(|x| x.finite()) && log_likelihood.finite()) {
            fail[h] = Failure::Update;
            continue;
        }
        let o = &mut out[h];
        o.update.log_likelihood = log_likelihood;
        o.z = zh;
        o.half_log_det = hld[h];
    }
    fail
}

/// Columns of `c` (in `w`) become columns of `W = c L⁻ᵀ`, for the blocks
/// that hold a live lane, with the commit's checks: each lane's
/// `max |W_ik|`, and whether its new diagonal stays positive and its new
/// mean finite.
#[allow(clippy::inline_always)]
#[inline(always)]
fn whiten<I: Isa, T: Real, const N: usize, const K: usize, const D: usize>(
    m: &LaneMoments<'_, T, N, K, D>,
    w: &mut [[Lanes<T, K>; N]; D],
    lneg: &[[Lanes<T, K>; D]; D],
    inv: &[Lanes<T, K>; D],
    z: &[Lanes<T, K>; D],
    live: usize,
) -> (Lanes<T, K>, [bool; K]) {
    let g = block::<I, T, K>();
    let mut w_max = [T::zero(); K];
    let mut ok = [true; K];
    for blk in 0..live.div_ceil(g) {
        let h0 = blk * g;
        macro_rules! run {
            ($g:literal, $h:expr) => {
                whiten_block::<I, T, N, K, D, $g>(m, w, lneg, inv, z, $h, &mut w_max, &mut ok)
            };
        }
        per_block!(g, h0, run);
    }
    (w_max, ok)
}

/// [`whiten`] for the `G` lanes from `h0` (a constant `G`: whole vectors).
#[allow(clippy::inline_always, clippy::too_many_arguments)]
#[inline(always)]
fn whiten_block<I: Isa, T: Real, const N: usize, const K: usize, const D: usize, const G: usize>(
    m: &LaneMoments<'_, T, N, K, D>,
    w: &mut [[Lanes<T, K>; N]; D],
    lneg: &[[Lanes<T, K>; D]; D],
    inv: &[Lanes<T, K>; D],
    z: &[Lanes<T, K>; D],
    h0: usize,
    w_max: &mut Lanes<T, K>,
    ok: &mut [bool; K],
) {
    let lanes = h0..h0 + G;
    let mut inv_g = [[T::zero(); G]; D];
    let mut z_g = [[T::zero(); G]; D];
    let mut lneg_g = [[[T::zero(); G]; D]; D];
    for k in 0..D {
        inv_g[k] = take::<T, K, G>(&inv[k], h0);
        z_g[k] = take::<T, K, G>(&z[k], h0);
        for j in 0..k {
            lneg_g[k][j] = take::<T, K, G>(&lneg[k][j], h0);
        }
    }
    let mut wm = take::<T, K, G>(w_max, h0);
    let mut okg = [true; G];
    okg.copy_from_slice(&ok[lanes.clone()]);
    for i in 0..N {
        row_barrier();
        let mut wk = [[T::zero(); G]; D];
        for k in 0..D {
            let mut x = take::<T, K, G>(&w[k][i], h0);
            for j in 0..k {
                for h in 0..G {
                    x[h] = I::madd(lneg_g[k][j][h], wk[j][h], x[h]);
                }
            }
            for h in 0..G {
                x[h] *= inv_g[k][h];
            }
            wk[k] = x;
        }
        for k in 0..D {
            w[k][i][lanes.clone()].copy_from_slice(&wk[k]);
        }
        for wk in &wk {
            for h in 0..G {
                let a = wk[h].abs();
                wm[h] = if wm[h] > a { wm[h] } else { a };
            }
        }
        let mut d = take::<T, K, G>(&m.cov[i][i], h0);
        for x in &mut d {
            *x *= m.inflate;
        }
        for wk in &wk {
            for h in 0..G {
                d[h] = I::madd(-wk[h], wk[h], d[h]);
            }
        }
        if let Some(q) = m.q {
            let q = take::<T, K, G>(&q[i], h0);
            for h in 0..G {
                d[h] += q[h];
            }
        }
        let mut mi = take::<T, K, G>(&m.mean[i], h0);
        for (wk, zk) in wk.iter().zip(&z_g) {
            for h in 0..G {
                mi[h] = I::madd(wk[h], zk[h], mi[h]);
            }
        }
        for h in 0..G {
            okg[h] &= d[h] > T::zero() && mi[h].finite();
        }
    }
    w_max[lanes.clone()].copy_from_slice(&wm);
    ok[lanes].copy_from_slice(&okg);
}

/// [`kernel::commit`] for the lanes `..live`: `μ ← μ + W z`,
/// `P ← P/λ + Q − W Wᵀ` on the lower triangle (the lanes after `live` in
/// its block are written with their own, ignored, numbers).
#[allow(clippy::inline_always, clippy::needless_range_loop)]
#[inline(always)]
pub(crate) fn commit<I: Isa, T: Real, const N: usize, const K: usize, const D: usize>(
    mean: &mut [Lanes<T, K>; N],
    cov: &mut [[Lanes<T, K>; N]; N],
    inflate: T,
    q: Option<&[Lanes<T, K>; N]>,
    w: &[[Lanes<T, K>; N]; D],
    z: &[Lanes<T, K>; D],
    live: usize,
) {
    let g = block::<I, T, K>();
    for blk in 0..live.div_ceil(g) {
        let h0 = blk * g;
        macro_rules! run {
            ($g:literal, $h:expr) => {
                commit_block::<I, T, N, K, D, $g>(mean, cov, inflate, q, w, z, $h)
            };
        }
        per_block!(g, h0, run);
    }
}

/// The `G` lanes from `h0` of `x`, by value.
#[allow(clippy::inline_always)]
#[inline(always)]
fn take<T: Real, const K: usize, const G: usize>(x: &Lanes<T, K>, h0: usize) -> [T; G] {
    let mut out = [T::zero(); G];
    out.copy_from_slice(&x[h0..h0 + G]);
    out
}

/// Row `i` of `W` for the `G` lanes from `h0`.
#[allow(clippy::inline_always)]
#[inline(always)]
fn row_of<T: Real, const N: usize, const K: usize, const D: usize, const G: usize>(
    w: &[[Lanes<T, K>; N]; D],
    i: usize,
    h0: usize,
) -> [[T; G]; D] {
    let mut out = [[T::zero(); G]; D];
    for (o, wk) in out.iter_mut().zip(w) {
        *o = take::<T, K, G>(&wk[i], h0);
    }
    out
}

/// `−x`, entry by entry.
#[allow(clippy::inline_always)]
#[inline(always)]
fn negated<T: Real, const D: usize, const G: usize>(mut x: [[T; G]; D]) -> [[T; G]; D] {
    for v in x.as_flattened_mut() {
        *v = -*v;
    }
    x
}

/// One entry of the downdate for `G` lanes: `x/λ + Σ_k wᵢₖ·(−wⱼₖ)`, k in
/// order.
#[allow(clippy::inline_always)]
#[inline(always)]
fn downdated<I: Isa, T: Real, const D: usize, const G: usize>(
    scaled: bool,
    inflate: T,
    x: [T; G],
    wi: &[[T; G]; D],
    neg: &[[T; G]; D],
) -> [T; G] {
    let mut acc = x;
    if scaled {
        for a in &mut acc {
            *a *= inflate;
        }
    }
    for k in 0..D {
        for h in 0..G {
            acc[h] = I::madd(wi[k][h], neg[k][h], acc[h]);
        }
    }
    acc
}

/// [`commit`] for the `G` lanes from `h0` (a constant `G`, so that the
/// lane loops compile to whole vectors and the sums stay in registers).
/// The downdate takes two columns per pass over the rows, so that each
/// row of `W` is loaded once for both (one pass per column was bound by
/// those loads); every entry gets the same operations in the same order
/// as one column at a time.
#[allow(clippy::inline_always, clippy::needless_range_loop)]
#[inline(always)]
fn commit_block<I: Isa, T: Real, const N: usize, const K: usize, const D: usize, const G: usize>(
    mean: &mut [Lanes<T, K>; N],
    cov: &mut [[Lanes<T, K>; N]; N],
    inflate: T,
    q: Option<&[Lanes<T, K>; N]>,
    w: &[[Lanes<T, K>; N]; D],
    z: &[Lanes<T, K>; D],
    h0: usize,
) {
    let lanes = h0..h0 + G;
    let scaled = inflate != T::one();
    for i in 0..N {
        row_barrier();
        let mut acc = take::<T, K, G>(&mean[i], h0);
        for k in 0..D {
            let (a, b) = (take::<T, K, G>(&w[k][i], h0), take::<T, K, G>(&z[k], h0));
            for h in 0..G {
                acc[h] = I::madd(a[h], b[h], acc[h]);
            }
        }
        mean[i][lanes.clone()].copy_from_slice(&acc);
    }
    // Entry (i, j): `P_ij/λ + Σ_k W_ik (−W_jk)`, k in order.
    let mut j = 0;
    while j < N {
        let pair = j + 1 < N;
        let wj = row_of::<T, N, K, D, G>(w, j, h0);
        let neg0 = negated(wj);
        let neg1 = if pair { negated(row_of::<T, N, K, D, G>(w, j + 1, h0)) } else { neg0 };
        let (left, right) = cov.split_at_mut(j + 1);
        let col0 = &mut left[j];
        let mut col1 = right.first_mut().filter(|_| pair);
        // Row j: column j only.
        let x = downdated::<I, T, D, G>(scaled, inflate, take::<T, K, G>(&col0[j], h0), &wj, &neg0);
        col0[j][lanes.clone()].copy_from_slice(&x);
        for i in j + 1..N {
            row_barrier();
            let wi = row_of::<T, N, K, D, G>(w, i, h0);
            let x = downdated::<I, T, D, G>(scaled, inflate, take::<T, K, G>(&col0[i], h0), &wi, &neg0);
            col0[i][lanes.clone()].copy_from_slice(&x);
            if let Some(col1) = col1.as_deref_mut() {
                let x = downdated::<I, T, D, G>(scaled, inflate, take::<T, K, G>(&col1[i], h0), &wi, &neg1);
                col1[i][lanes.clone()].copy_from_slice(&x);
            }
        }
        if let Some(q) = q {
            for h in lanes.clone() {
                col0[j][h] += q[j][h];
            }
            if let Some(col1) = col1 {
                for h in lanes.clone() {
                    col1[j + 1][h] += q[j + 1][h];
                }
            }
        }
        j += 2;
    }
}
