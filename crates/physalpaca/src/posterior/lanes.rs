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
    // Φμ + b and the lower triangle of Φ c, each a sum over j in order.
    let mut pred = [[T::zero(); K]; D];
    for (k, pk) in pred.iter_mut().enumerate() {
        *pk = [f.b[k]; K];
        for (fj, mj) in phi_rows.iter().zip(mean) {
            for h in 0..K {
                pk[h] = I::madd(fj[k], mj[h], pk[h]);
            }
        }
    }
    let mut s = [[[T::zero(); K]; D]; D];
    for k in 0..D {
        for l in 0..=k {
            let skl = &mut s[k][l];
            for (fj, cj) in phi_rows.iter().zip(&c[l]) {
                for h in 0..K {
                    skl[h] = I::madd(fj[k], cj[h], skl[h]);
                }
            }
        }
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
    let blocks = live.div_ceil(g);
    let mut w_max = [T::zero(); K];
    let mut ok = [true; K];
    for blk in 0..blocks {
        let lanes = blk * g..(blk + 1) * g;
        let (inv, z): ([&[T]; D], [&[T]; D]) =
            (core::array::from_fn(|k| &inv[k][lanes.clone()]), core::array::from_fn(|k| &z[k][lanes.clone()]));
        let (w_max, ok) = (&mut w_max[lanes.clone()], &mut ok[lanes.clone()]);
        for i in 0..N {
            row_barrier();
            let mut wk = [[T::zero(); MAX_ROWS]; D];
            for k in 0..D {
                let x = &mut wk[k][..g];
                x.copy_from_slice(&w[k][i][lanes.clone()]);
                for j in 0..k {
                    let (done, rest) = wk.split_at_mut(k);
                    let x = &mut rest[0][..g];
                    for ((x, &a), &b) in x.iter_mut().zip(&lneg[k][j][lanes.clone()]).zip(&done[j][..g]) {
                        *x = I::madd(a, b, *x);
                    }
                }
                for (x, &v) in wk[k][..g].iter_mut().zip(inv[k]) {
                    *x *= v;
                }
            }
            for k in 0..D {
                w[k][i][lanes.clone()].copy_from_slice(&wk[k][..g]);
            }
            for wk in &wk {
                for (m, &x) in w_max.iter_mut().zip(&wk[..g]) {
                    let a = x.abs();
                    *m = if *m > a { *m } else { a };
                }
            }
            let mut d = [T::zero(); MAX_ROWS];
            for (d, &p) in d[..g].iter_mut().zip(&m.cov[i][i][lanes.clone()]) {
                *d = p * m.inflate;
            }
            for wk in &wk {
                for (d, &x) in d[..g].iter_mut().zip(&wk[..g]) {
                    *d = I::madd(-x, x, *d);
                }
            }
            if let Some(q) = m.q {
                for (d, &q) in d[..g].iter_mut().zip(&q[i][lanes.clone()]) {
                    *d += q;
                }
            }
            let mut mi = [T::zero(); MAX_ROWS];
            mi[..g].copy_from_slice(&m.mean[i][lanes.clone()]);
            for (wk, zk) in wk.iter().zip(&z) {
                for ((mi, &x), &zk) in mi[..g].iter_mut().zip(&wk[..g]).zip(*zk) {
                    *mi = I::madd(x, zk, *mi);
                }
            }
            for ((ok, &d), &mi) in ok.iter_mut().zip(&d[..g]).zip(&mi[..g]) {
                *ok &= d > T::zero() && mi.finite();
            }
        }
    }
    (w_max, ok)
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
    let blocks = live.div_ceil(g);
    let scaled = inflate != T::one();
    for blk in 0..blocks {
        let lanes = blk * g..(blk + 1) * g;
        let h0 = lanes.start;
        for i in 0..N {
            row_barrier();
            let mut acc = [T::zero(); MAX_ROWS];
            acc[..g].copy_from_slice(&mean[i][lanes.clone()]);
            for k in 0..D {
                for ((x, &a), &b) in acc[..g].iter_mut().zip(&w[k][i][lanes.clone()]).zip(&z[k][lanes.clone()]) {
                    *x = I::madd(a, b, *x);
                }
            }
            mean[i][lanes.clone()].copy_from_slice(&acc[..g]);
        }
        for j in 0..N {
            let mut neg = [[T::zero(); MAX_ROWS]; D];
            for k in 0..D {
                for (n, &x) in neg[k][..g].iter_mut().zip(&w[k][j][lanes.clone()]) {
                    *n = -x;
                }
            }
            let col = &mut cov[j];
            for i in j..N {
                row_barrier();
                // In registers: stored once (the compiler cannot tell that
                // the belief and W do not overlap, and would store after
                // every multiply-add).
                let mut acc = [T::zero(); MAX_ROWS];
                acc[..g].copy_from_slice(&col[i][lanes.clone()]);
                if scaled {
                    for x in &mut acc[..g] {
                        *x *= inflate;
                    }
                }
                for (k, neg) in neg.iter().enumerate() {
                    for ((x, &a), &b) in acc[..g].iter_mut().zip(&w[k][i][lanes.clone()]).zip(&neg[..g]) {
                        *x = I::madd(a, b, *x);
                    }
                }
                col[i][lanes.clone()].copy_from_slice(&acc[..g]);
            }
            if let Some(q) = q {
                for l in 0..g {
                    col[j][h0 + l] += q[j][h0 + l];
                }
            }
        }
    }
}
