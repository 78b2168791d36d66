//! The math of one step over column-major slices of run-time dimension `p`,
//! shared by [`Posterior`] (compile-time `N`, stack storage) and
//! `DynPosterior` (heap storage, for the Python bindings): one
//! implementation, two ways to hold the numbers.

use super::{Prediction, Update, gaussian_log_density, half_log_det};
use crate::scalar::{all_finite, check_all_finite};
use crate::simd::{Isa, MAX_ROWS, Portable};
use crate::{Error, Real, Result};
use nalgebra::{SMatrix, SVector};

/// The model `y = Φθ + b + ε` at one input, borrowed, for an observation
/// of dimension `D` (4: the state increment; 2: the force-space rows).
pub(crate) struct Features<'a, T, const D: usize> {
    /// Φ, D × p column-major: `phi[k + D·j] = Φ[k, j]`.
    pub(crate) phi: &'a [T],
    pub(crate) b: &'a SVector<T, D>,
}

/// The belief a prediction is made from, borrowed: `N(μ, P)` of side
/// `p = mean.len()` (column-major P), the time update `P ← P/λ + Q` (the
/// inflation `1/λ` and the diagonal of Q, empty for none) and Σ_ε.
#[derive(Clone, Copy)]
pub(crate) struct Moments<'a, T, const D: usize> {
    pub(crate) mean: &'a [T],
    pub(crate) cov: &'a [T],
    pub(crate) inflate: T,
    pub(crate) q: &'a [T],
    pub(crate) noise: &'a SMatrix<T, D, D>,
}

/// Column `k` of `W = c L⁻ᵀ` in place from the `M = k` finished ones:
/// `x_i ← (x_i − Σ_{m<k} L[k, m] W[i, m]) / L[k, k]`, summed over `m` in
/// order (`inv` is `1 / L[k, k]`).
#[allow(clippy::inline_always)]
#[inline(always)]
fn w_column<I: Isa, T: Real, const M: usize, const D: usize>(
    done: [&&mut [T]; M],
    l: &SMatrix<T, D, D>,
    k: usize,
    x: &mut [T],
    inv: T,
) {
    let p = x.len();
    let mut prev: [&[T]; M] = [&[]; M];
    let mut neg = [T::zero(); M];
    for m in 0..M {
        prev[m] = &done[m][..p];
        neg[m] = -l[(k, m)];
    }
    for i in 0..p {
        let mut v = x[i];
        for m in 0..M {
            v = I::madd(neg[m], prev[m][i], v);
        }
        x[i] = v * inv;
    }
}

/// What [`prepare`] decided, for [`commit`] and for a density other than
/// the Gaussian one.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Prepared<T: Real, const D: usize> {
    /// The Gaussian prediction and log density.
    pub(crate) update: Update<T, D>,
    /// The whitened innovation `z = L⁻¹ r`.
    pub(crate) z: SVector<T, D>,
    /// `ln |L|`, half the log determinant of the predictive covariance.
    pub(crate) half_log_det: T,
}

impl<T: Real, const D: usize> Prepared<T, D> {
    /// All zeros (a buffer's content before a step writes it).
    pub(crate) fn zeros() -> Self {
        Self {
            update: Update { prediction: Prediction::zeros(), log_likelihood: T::zero() },
            z: SVector::zeros(),
            half_log_det: T::zero(),
        }
    }
}

impl<T: Real, const D: usize> super::HoldsPrediction<T, D> for Prepared<T, D> {
    fn prediction(&self) -> &Prediction<T, D> {
        &self.update.prediction
    }
    fn prediction_mut(&mut self) -> &mut Prediction<T, D> {
        &mut self.update.prediction
    }
}

/// The errors of [`predict`] and [`prepare`], in the order they are
/// checked; `posterior::lanes` reports the same ones for each lane.
pub(crate) const PREDICT_FAILED: Error = Error::NumericalFailure { during: "predict" };
pub(crate) const INDEFINITE: Error = Error::Indefinite { matrix: "innovation covariance" };
pub(crate) const UPDATE_FAILED: Error = Error::NumericalFailure { during: "posterior update" };

pub(crate) fn check<T: Real, const D: usize>(f: &Features<'_, T, D>) -> Result<()> {
    if !all_finite(f.phi) {
        return Err(Error::NonFinite { argument: "Phi" });
    }
    check_all_finite(f.b, "b")
}

/// The `D` columns of a p × D column-major scratch (each of length `p`).
fn columns<T, const D: usize>(c: &mut [T], p: usize) -> [&mut [T]; D] {
    let mut out: [&mut [T]; D] = core::array::from_fn(|_| -> &mut [T] { &mut [] });
    let mut rest = &mut c[..D * p];
    for slot in &mut out {
        let (col, tail) = core::mem::take(&mut rest).split_at_mut(p);
        *slot = col;
        rest = tail;
    }
    out
}

/// Predictive mean and covariance with the covariance inflated by
/// `inflate = 1/λ`; writes `c = (P/λ) Φᵀ` (p × D column-major) into `c` and
/// also returns `max_i P_ii`, which bounds every `|P_ij|` of the positive
/// definite P (for [`prepare`]'s overflow bound).
// Inlined so that a compile-time N (Posterior, RunLengthPosterior) gives
// the loops known trip counts.
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn predict<I: Isa, T: Real, const D: usize>(
    m: Moments<'_, T, D>,
    f: &Features<'_, T, D>,
    c: &mut [T],
) -> Result<(Prediction<T, D>, T)> {
    let Moments { mean, cov, inflate, q, noise } = m;
    let p = mean.len();
    // Rows of c held in registers at a time (a constant per path).
    let lanes = I::rows::<T>();
    let phi = &f.phi[..D * p];
    let cov = &cov[..p * p];
    let mut cols = columns::<T, D>(c, p);
    // c = P Φᵀ, `lanes` rows of c at a time held in registers, reading
    // columns of P (P is symmetric, so column j of P is row j); every
    // entry sums over j in order.
    let full = p / lanes * lanes;
    let phi_rows = phi.as_chunks::<D>().0;
    for b in 0..p / lanes {
        let i0 = b * lanes;
        let mut acc = [[T::zero(); MAX_ROWS]; D];
        // Column j of P with row j of Φᵀ; the slice bounds are the same
        // for every column, so their check leaves the loop.
        for (col, fj) in cov.chunks_exact(p).zip(phi_rows) {
            let v = &col[i0..i0 + lanes];
            for (a, &f) in acc.iter_mut().zip(fj) {
                for l in 0..lanes {
                    a[l] = I::madd(v[l], f, a[l]);
                }
            }
        }
        for (col, a) in cols.iter_mut().zip(&acc) {
            col[i0..i0 + lanes].copy_from_slice(&a[..lanes]);
        }
    }
    for i in full..p {
        let mut acc = [T::zero(); D];
        for (j, fj) in phi_rows.iter().enumerate() {
            let v = cov[p * j + i];
            for (a, &f) in acc.iter_mut().zip(fj) {
                *a = I::madd(v, f, *a);
            }
        }
        for (col, a) in cols.iter_mut().zip(acc) {
            col[i] = a;
        }
    }
    // |P_ij| ≤ √(P_ii P_jj) ≤ max_i P_ii for a positive definite P (every
    // update keeps the diagonal positive; a restored belief is checked).
    let mut cov_max = (0..p).fold(T::zero(), |m, i| {
        let d = cov[i + p * i].abs();
        if d > m { d } else { m }
    });
    if inflate != T::one() {
        for col in &mut cols {
            for x in col.iter_mut() {
                *x *= inflate;
            }
        }
    }
    // Process noise: c += Q Φᵀ, Q diagonal.
    if !q.is_empty() {
        let q = &q[..p];
        for (k, col) in cols.iter_mut().enumerate() {
            for i in 0..p {
                col[i] = I::madd(q[i], phi[D * i + k], col[i]);
            }
        }
        cov_max += q.iter().fold(T::zero(), |m, &x| if x > m { x } else { m });
    }
    // Φμ + b and the lower triangle of Φ c: D(D + 1)/2 independent sums,
    // each over j in order.
    let mut shared: [&[T]; D] = [&[]; D];
    for (k, col) in cols.iter().enumerate() {
        shared[k] = &col[..p];
    }
    let cols = shared;
    // Φμ + b in its own loop: beside the D(D + 1)/2 sums below it does not
    // fit the registers, and a spilled accumulator chains every step
    // through memory.
    let mut pred = *f.b;
    for (fj, &m) in phi_rows.iter().zip(&mean[..p]) {
        for k in 0..D {
            pred[k] = I::madd(fj[k], m, pred[k]);
        }
    }
    let mut s = [[T::zero(); D]; D];
    for (j, fj) in phi_rows.iter().enumerate() {
        let mut cj = [T::zero(); D];
        for k in 0..D {
            cj[k] = cols[k][j];
        }
        for k in 0..D {
            for l in 0..=k {
                s[k][l] = I::madd(fj[k], cj[l], s[k][l]);
            }
        }
    }
    let mut cov_y = *noise;
    for k in 0..D {
        for l in 0..=k {
            cov_y[(k, l)] += s[k][l];
        }
    }
    // The lower triangle was accumulated; mirror it (noise is symmetric).
    for k in 0..D {
        for l in 0..k {
            cov_y[(l, k)] = cov_y[(k, l)];
        }
    }
    if !(all_finite(&pred) && all_finite(&cov_y)) {
        return Err(PREDICT_FAILED);
    }
    Ok((Prediction { mean: pred, cov: cov_y }, cov_max))
}

/// The lower Cholesky factor of a symmetric D × D matrix (its lower
/// triangle is read), column by column with every sum in order, or `None`
/// if it is not numerically positive definite. Inlined: a call per lane
/// of a K > 1 step, and the plain `*` and `−` compile to the same bits
/// under any target features.
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn cholesky<T: Real, const D: usize>(s: &SMatrix<T, D, D>) -> Option<SMatrix<T, D, D>> {
    let mut l = SMatrix::<T, D, D>::zeros();
    for j in 0..D {
        let mut d = s[(j, j)];
        for k in 0..j {
            d -= l[(j, k)] * l[(j, k)];
        }
        if !(d > T::zero() && d.finite()) {
            return None;
        }
        let d = d.sqrt();
        l[(j, j)] = d;
        for i in j + 1..D {
            let mut x = s[(i, j)];
            for k in 0..j {
                x -= l[(i, k)] * l[(j, k)];
            }
            l[(i, j)] = x / d;
        }
    }
    Some(l)
}

/// `L⁻¹ r` for a lower triangular D × D `L` with the reciprocals of
/// its diagonal `inv`.
pub(super) fn forward<T: Real, const D: usize>(l: &SMatrix<T, D, D>, inv: &[T; D], r: &SVector<T, D>) -> SVector<T, D> {
    let mut z = SVector::<T, D>::zeros();
    for k in 0..D {
        let mut x = r[k];
        for m in 0..k {
            x -= l[(k, m)] * z[m];
        }
        z[k] = x * inv[k];
    }
    z
}

/// One measurement update in place (after the time update `P/λ + Q`); on
/// error nothing is written. `c` is scratch of length `D·p`. Only
/// `DynPosterior` (feature `alloc`) calls it.
#[allow(clippy::too_many_arguments)]
#[cfg(feature = "alloc")]
#[allow(clippy::inline_always)]
#[inline(always)]
pub(super) fn update<I: Isa, T: Real, const D: usize>(
    mean: &mut [T],
    cov: &mut [T],
    inflate: T,
    q: &[T],
    noise: &SMatrix<T, D, D>,
    f: &Features<'_, T, D>,
    y: &SVector<T, D>,
    c: &mut [T],
) -> Result<Prepared<T, D>> {
    let prepared = prepare::<I, T, D>(Moments { mean, cov, inflate, q, noise }, f, y, c)?;
    commit::<I, T, D>(mean, cov, inflate, q, c, &prepared.z);
    Ok(prepared)
}

/// Everything of an update that can fail, without writing the belief:
/// leaves `W = (P/λ + Q) Φᵀ L⁻ᵀ` (p × D) in `c` and returns the prediction,
/// the log likelihood and the whitened innovation `z = L⁻¹ r` for
/// [`commit`].
// Inlined so that a compile-time N (Posterior, RunLengthPosterior) gives
// the loops known trip counts.
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn prepare<I: Isa, T: Real, const D: usize>(
    m: Moments<'_, T, D>,
    f: &Features<'_, T, D>,
    y: &SVector<T, D>,
    c: &mut [T],
) -> Result<Prepared<T, D>> {
    let Moments { mean, cov, inflate, q, .. } = m;
    let p = mean.len();
    let fail = UPDATE_FAILED;
    let (prediction, cov_max) = predict::<I, T, D>(m, f, c)?;
    let l = cholesky(&prediction.cov).ok_or(INDEFINITE)?;
    let mut inv = [T::zero(); D];
    for (k, inv) in inv.iter_mut().enumerate() {
        *inv = l[(k, k)].recip();
    }
    let z = forward(&l, &inv, &(y - prediction.mean));
    // Columns of c become columns of W = c L⁻ᵀ: the D × D forward
    // substitution of every row at once, in place. On the same pass,
    // everything that could make the commit fail: a non-positive new
    // diagonal, a non-finite new mean, and (with the bound below) an
    // overflow in the off-diagonal entries.
    let mut cols = columns::<T, D>(c, p);
    let (mean, cov) = (&mean[..p], &cov[..p * p]);
    // Column by column, each a contiguous loop over the rows (it
    // vectorizes; row by row it did not): the same operations per entry
    // in the same order as row by row.
    for k in 0..D {
        let (done, rest) = cols.split_at_mut(k);
        let x = &mut rest[0][..p];
        // A compile-time number of finished columns, so that the loop over
        // them unrolls and the loop over rows has no bounds checks (where
        // the compiler did not unroll the loop over k, as in the plain
        // posterior's update, it ran as scalar code with a check per entry).
        match done {
            [] => w_column::<I, T, 0, D>([], &l, k, x, inv[k]),
            [a] => w_column::<I, T, 1, D>([a], &l, k, x, inv[k]),
            [a, b] => w_column::<I, T, 2, D>([a, b], &l, k, x, inv[k]),
            [a, b, c] => w_column::<I, T, 3, D>([a, b, c], &l, k, x, inv[k]),
            // D > 4 (no caller of the crate): the same sums, counted at run time.
            done => {
                for i in 0..p {
                    let mut v = x[i];
                    for (m, col) in done.iter().enumerate() {
                        v = I::madd(-l[(k, m)], col[i], v);
                    }
                    x[i] = v * inv[k];
                }
            }
        }
    }
    // The checks, `lanes` rows at a time with one accumulator per lane
    // (the maximum is exact in any order), the rest row by row.
    let lanes = I::rows::<T>();
    let mut w_max = [T::zero(); MAX_ROWS];
    let mut ok = [true; MAX_ROWS];
    let zs: [T; D] = z.into();
    let full = p / lanes * lanes;
    for i0 in (0..full).step_by(lanes) {
        for l in 0..lanes {
            check_row::<I, T, D>(&cols, mean, cov, inflate, q, zs, i0 + l, &mut w_max[l], &mut ok[l]);
        }
    }
    for i in full..p {
        check_row::<I, T, D>(&cols, mean, cov, inflate, q, zs, i, &mut w_max[0], &mut ok[0]);
    }
    let w_max = w_max[..lanes].iter().fold(T::zero(), |m, &a| if m > a { m } else { a });
    let ok = ok[..lanes].iter().all(|&o| o);
    // |(W Wᵀ)_ij| ≤ D·max|w|² bounds the downdate's off-diagonal entries.
    let bound = cov_max * inflate + T::lit(D as f64) * w_max * w_max;
    let half_log_det = half_log_det(&l);
    let log_likelihood = gaussian_log_density::<T, D>(z.norm_squared(), half_log_det);
    if !(ok && bound.finite() && z.iter().all(|x| x.finite()) && log_likelihood.finite()) {
        return Err(fail);
    }
    Ok(Prepared { update: Update { prediction, log_likelihood }, z, half_log_det })
}

/// [`prepare`]'s checks of row `i` of `W` (in `cols`): folds `|w|` into
/// `w_max`, and clears `ok` if the new diagonal entry is not positive or
/// the new mean not finite.
#[allow(clippy::inline_always, clippy::too_many_arguments)]
#[inline(always)]
fn check_row<I: Isa, T: Real, const D: usize>(
    cols: &[&mut [T]; D],
    mean: &[T],
    cov: &[T],
    inflate: T,
    q: &[T],
    z: [T; D],
    i: usize,
    w_max: &mut T,
    ok: &mut bool,
) {
    let p = mean.len();
    let mut w = [T::zero(); D];
    for (w, col) in w.iter_mut().zip(cols) {
        *w = col[i];
    }
    for &w in &w {
        let a = w.abs();
        *w_max = if *w_max > a { *w_max } else { a };
    }
    let mut d = cov[i + p * i] * inflate;
    for &w in &w {
        d = I::madd(-w, w, d);
    }
    if !q.is_empty() {
        d += q[i];
    }
    let m = madd_n::<I, T, D>(mean[i], w, z);
    *ok &= d > T::zero() && m.finite();
}

/// Writes the update [`prepare`] decided: `μ ← μ + W z`,
/// `P ← P/λ + Q − W Wᵀ`. Only the lower triangle is computed, each column
/// one contiguous, vectorizable loop; the upper triangle is then copied
/// from it. The copied entry `(i, j)` equals what its own expression
/// would give — the expression of `(j, i)` with the factors of each
/// product swapped, and IEEE products commute exactly — so this is the
/// full downdate at half the arithmetic, and a symmetric P stays exactly
/// symmetric.
// Inlined so that a compile-time N (Posterior, RunLengthPosterior) gives
// the loops known trip counts.
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn commit<I: Isa, T: Real, const D: usize>(
    mean: &mut [T],
    cov: &mut [T],
    inflate: T,
    q: &[T],
    c: &[T],
    z: &SVector<T, D>,
) {
    let p = mean.len();
    let mut w: [&[T]; D] = [&[]; D];
    for (k, w) in w.iter_mut().enumerate() {
        *w = &c[k * p..(k + 1) * p];
    }
    let cov = &mut cov[..p * p];
    let zs: [T; D] = (*z).into();
    for i in 0..p {
        let mut acc = mean[i];
        for k in 0..D {
            acc = I::madd(w[k][i], zs[k], acc);
        }
        mean[i] = acc;
    }
    // x·1 = x exactly: without forgetting the multiplication is skipped.
    let scaled = inflate != T::one();
    // Wide vectors compute each whole column, contiguous, instead of its
    // lower part and a strided copy of the upper: entry (i, j) is then the
    // expression of (j, i) with each product's factors swapped (exact,
    // fused or not), so P stays exactly symmetric either way.
    let wide = I::WIDTH > Portable::WIDTH;
    for j in 0..p {
        let mut neg = [T::zero(); D];
        for k in 0..D {
            neg[k] = -w[k][j];
        }
        let (done, rest) = cov.split_at_mut(p * j);
        let col = &mut rest[..p];
        let start = if wide { 0 } else { j };
        // Rows start.. of this column, every slice of the same length.
        let x = &mut col[start..];
        let n = x.len();
        let mut ws: [&[T]; D] = [&[]; D];
        for k in 0..D {
            ws[k] = &w[k][start..start + n];
        }
        // Each entry `x + w₀(−w₀ⱼ) + w₁(−w₁ⱼ) + …`, summed left to right.
        if scaled {
            for i in 0..n {
                let mut acc = x[i] * inflate;
                for k in 0..D {
                    acc = I::madd(ws[k][i], neg[k], acc);
                }
                x[i] = acc;
            }
        } else {
            for i in 0..n {
                let mut acc = x[i];
                for k in 0..D {
                    acc = I::madd(ws[k][i], neg[k], acc);
                }
                x[i] = acc;
            }
        }
        // Process noise on the diagonal, after the downdate (the order
        // [`prepare`] checked it in).
        if !q.is_empty() {
            col[j] += q[j];
        }
        if !wide {
            // Rows above the diagonal: row j of the finished columns.
            for (x, finished) in col[..j].iter_mut().zip(done.chunks_exact(p)) {
                *x = finished[j];
            }
        }
    }
}

/// `x + a₀b₀ + a₁b₁ + … + a_{D−1}b_{D−1}`, summed left to right (`x − a·w`
/// is `x + a·(−w)`, the same bits).
#[allow(clippy::inline_always)]
#[inline(always)]
fn madd_n<I: Isa, T: Real, const D: usize>(x: T, a: [T; D], b: [T; D]) -> T {
    let mut acc = x;
    for k in 0..D {
        acc = I::madd(a[k], b[k], acc);
    }
    acc
}
