//! The math of one step over column-major slices of run-time dimension `p`,
//! shared by [`Posterior`] (compile-time `N`, stack storage) and
//! `DynPosterior` (heap storage, for the Python bindings): one
//! implementation, two ways to hold the numbers.

use super::{Prediction, Update, gaussian_log_density, half_log_det};
use crate::scalar::check_all_finite;
use crate::simd::{Isa, MAX_ROWS, Portable};
use crate::{Error, Real, Result};
use nalgebra::{Matrix4, Vector4};

/// The model `y = Φθ + b + ε` at one input, borrowed.
pub(crate) struct Features<'a, T> {
    /// Φ, 4 × p column-major: `phi[k + 4j] = Φ[k, j]`.
    pub(crate) phi: &'a [T],
    pub(crate) b: &'a Vector4<T>,
}

/// The belief a prediction is made from, borrowed: `N(μ, P)` of side
/// `p = mean.len()` (column-major P), the time update `P ← P/λ + Q` (the
/// inflation `1/λ` and the diagonal of Q, empty for none) and Σ_ε.
#[derive(Clone, Copy)]
pub(crate) struct Moments<'a, T> {
    pub(crate) mean: &'a [T],
    pub(crate) cov: &'a [T],
    pub(crate) inflate: T,
    pub(crate) q: &'a [T],
    pub(crate) noise: &'a Matrix4<T>,
}

/// What [`prepare`] decided, for [`commit`] and for a density other than
/// the Gaussian one.
pub(crate) struct Prepared<T: Real> {
    /// The Gaussian prediction and log density.
    pub(crate) update: Update<T>,
    /// The whitened innovation `z = L⁻¹ r`.
    pub(crate) z: Vector4<T>,
    /// `ln |L|`, half the log determinant of the predictive covariance.
    pub(crate) half_log_det: T,
}

pub(crate) fn check<T: Real>(f: &Features<'_, T>) -> Result<()> {
    if !f.phi.iter().all(|x| x.finite()) {
        return Err(Error::NonFinite { argument: "Phi" });
    }
    check_all_finite(f.b, "b")
}

/// The four columns of a p × 4 column-major scratch.
fn columns<T>(c: &mut [T], p: usize) -> [&mut [T]; 4] {
    let (c0, rest) = c[..4 * p].split_at_mut(p);
    let (c1, rest) = rest.split_at_mut(p);
    let (c2, c3) = rest.split_at_mut(p);
    [c0, c1, c2, c3]
}

/// Predictive mean and covariance with the covariance inflated by
/// `inflate = 1/λ`; writes `c = (P/λ) Φᵀ` (p × 4 column-major) into `c` and
/// also returns `max_i P_ii`, which bounds every `|P_ij|` of the positive
/// definite P (for [`prepare`]'s overflow bound).
// Inlined so that a compile-time N (Posterior, RunLengthPosterior) gives
// the loops known trip counts.
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn predict<I: Isa, T: Real>(
    m: Moments<'_, T>,
    f: &Features<'_, T>,
    c: &mut [T],
) -> Result<(Prediction<T>, T)> {
    let Moments { mean, cov, inflate, q, noise } = m;
    let p = mean.len();
    // Rows of c held in registers at a time (a constant per path).
    let lanes = I::rows::<T>();
    let phi = &f.phi[..4 * p];
    let cov = &cov[..p * p];
    let mut cols = columns(c, p);
    // c = P Φᵀ, `lanes` rows of c at a time held in registers, reading
    // columns of P (P is symmetric, so column j of P is row j); every
    // entry sums over j in order.
    let full = p / lanes * lanes;
    let phi4 = phi.as_chunks::<4>().0;
    for b in 0..p / lanes {
        let i0 = b * lanes;
        let mut acc = [[T::zero(); MAX_ROWS]; 4];
        // Column j of P with row j of Φᵀ; the slice bounds are the same
        // for every column, so their check leaves the loop.
        for (col, fj) in cov.chunks_exact(p).zip(phi4) {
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
        let mut acc = [T::zero(); 4];
        for j in 0..p {
            let v = cov[p * j + i];
            for (a, &f) in acc.iter_mut().zip(&phi[4 * j..4 * j + 4]) {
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
                col[i] = I::madd(q[i], phi[4 * i + k], col[i]);
            }
        }
        cov_max += q.iter().fold(T::zero(), |m, &x| if x > m { x } else { m });
    }
    // Φμ + b and the lower triangle of Φ c: fourteen independent sums,
    // each over j in order.
    let [c0, c1, c2, c3] = cols;
    let (c0, c1, c2, c3) = (&c0[..p], &c1[..p], &c2[..p], &c3[..p]);
    let mut pred = *f.b;
    let mut s = [T::zero(); 10];
    for j in 0..p {
        let fj = [phi[4 * j], phi[4 * j + 1], phi[4 * j + 2], phi[4 * j + 3]];
        for k in 0..4 {
            pred[k] = I::madd(fj[k], mean[j], pred[k]);
        }
        let cj = [c0[j], c1[j], c2[j], c3[j]];
        s[0] = I::madd(fj[0], cj[0], s[0]);
        s[1] = I::madd(fj[1], cj[0], s[1]);
        s[2] = I::madd(fj[1], cj[1], s[2]);
        s[3] = I::madd(fj[2], cj[0], s[3]);
        s[4] = I::madd(fj[2], cj[1], s[4]);
        s[5] = I::madd(fj[2], cj[2], s[5]);
        s[6] = I::madd(fj[3], cj[0], s[6]);
        s[7] = I::madd(fj[3], cj[1], s[7]);
        s[8] = I::madd(fj[3], cj[2], s[8]);
        s[9] = I::madd(fj[3], cj[3], s[9]);
    }
    let mut cov_y = *noise;
    let mut n = 0;
    for k in 0..4 {
        for l in 0..=k {
            cov_y[(k, l)] += s[n];
            n += 1;
        }
    }
    // The lower triangle was accumulated; mirror it (noise is symmetric).
    for k in 0..4 {
        for l in 0..k {
            cov_y[(l, k)] = cov_y[(k, l)];
        }
    }
    if !(pred.iter().all(|x| x.finite()) && cov_y.iter().all(|x| x.finite())) {
        return Err(Error::NumericalFailure { during: "predict" });
    }
    Ok((Prediction { mean: pred, cov: cov_y }, cov_max))
}

/// The lower Cholesky factor of a symmetric 4 × 4 matrix (its lower
/// triangle is read) in closed form, or `None` if it is not
/// numerically positive definite.
pub(crate) fn cholesky4<T: Real>(s: &Matrix4<T>) -> Option<Matrix4<T>> {
    let pos = |d: T| if d > T::zero() && d.finite() { Some(d.sqrt()) } else { None };
    let l00 = pos(s[(0, 0)])?;
    let (l10, l20, l30) = (s[(1, 0)] / l00, s[(2, 0)] / l00, s[(3, 0)] / l00);
    let l11 = pos(s[(1, 1)] - l10 * l10)?;
    let l21 = (s[(2, 1)] - l20 * l10) / l11;
    let l31 = (s[(3, 1)] - l30 * l10) / l11;
    let l22 = pos(s[(2, 2)] - l20 * l20 - l21 * l21)?;
    let l32 = (s[(3, 2)] - l30 * l20 - l31 * l21) / l22;
    let l33 = pos(s[(3, 3)] - l30 * l30 - l31 * l31 - l32 * l32)?;
    let z = T::zero();
    #[rustfmt::skip]
    let l = Matrix4::new(
        l00, z, z, z,
        l10, l11, z, z,
        l20, l21, l22, z,
        l30, l31, l32, l33,
    );
    Some(l)
}

/// `L⁻¹ r` for a lower triangular 4 × 4 `L` with the reciprocals of
/// its diagonal `inv`.
fn forward4<T: Real>(l: &Matrix4<T>, inv: &[T; 4], r: &Vector4<T>) -> Vector4<T> {
    let z0 = r[0] * inv[0];
    let z1 = (r[1] - l[(1, 0)] * z0) * inv[1];
    let z2 = (r[2] - l[(2, 0)] * z0 - l[(2, 1)] * z1) * inv[2];
    let z3 = (r[3] - l[(3, 0)] * z0 - l[(3, 1)] * z1 - l[(3, 2)] * z2) * inv[3];
    Vector4::new(z0, z1, z2, z3)
}

/// One measurement update in place (after the time update `P/λ + Q`); on
/// error nothing is written. `c` is scratch of length `4p`. Only
/// `DynPosterior` (feature `alloc`) calls it.
#[allow(clippy::too_many_arguments)]
#[cfg(feature = "alloc")]
#[allow(clippy::inline_always)]
#[inline(always)]
pub(super) fn update<I: Isa, T: Real>(
    mean: &mut [T],
    cov: &mut [T],
    inflate: T,
    q: &[T],
    noise: &Matrix4<T>,
    f: &Features<'_, T>,
    y: &Vector4<T>,
    c: &mut [T],
) -> Result<Prepared<T>> {
    let prepared = prepare::<I, T>(Moments { mean, cov, inflate, q, noise }, f, y, c)?;
    commit::<I, T>(mean, cov, inflate, q, c, &prepared.z);
    Ok(prepared)
}

/// Everything of an update that can fail, without writing the belief:
/// leaves `W = (P/λ + Q) Φᵀ L⁻ᵀ` (p × 4) in `c` and returns the prediction,
/// the log likelihood and the whitened innovation `z = L⁻¹ r` for
/// [`commit`].
// Inlined so that a compile-time N (Posterior, RunLengthPosterior) gives
// the loops known trip counts.
#[allow(clippy::inline_always)]
#[inline(always)]
pub(crate) fn prepare<I: Isa, T: Real>(
    m: Moments<'_, T>,
    f: &Features<'_, T>,
    y: &Vector4<T>,
    c: &mut [T],
) -> Result<Prepared<T>> {
    let Moments { mean, cov, inflate, q, .. } = m;
    let p = mean.len();
    let fail = Error::NumericalFailure { during: "posterior update" };
    let (prediction, cov_max) = predict::<I, T>(m, f, c)?;
    let l = cholesky4(&prediction.cov).ok_or(Error::Indefinite { matrix: "innovation covariance" })?;
    let inv = [l[(0, 0)].recip(), l[(1, 1)].recip(), l[(2, 2)].recip(), l[(3, 3)].recip()];
    let z = forward4(&l, &inv, &(y - prediction.mean));
    // Columns of c become columns of W = c L⁻ᵀ: the 4 × 4 forward
    // substitution of every row at once, in place. On the same pass,
    // everything that could make the commit fail: a non-positive new
    // diagonal, a non-finite new mean, and (with the bound below) an
    // overflow in the off-diagonal entries.
    let [c0, c1, c2, c3] = columns(c, p);
    let (c0, c1, c2, c3) = (&mut c0[..p], &mut c1[..p], &mut c2[..p], &mut c3[..p]);
    let (mean, cov) = (&mean[..p], &cov[..p * p]);
    let mut w_max = T::zero();
    let mut ok = true;
    for i in 0..p {
        // `c − l·w` as `(−l)·w + c`: the same bits on the portable path.
        let w0 = c0[i] * inv[0];
        let w1 = I::madd(-l[(1, 0)], w0, c1[i]) * inv[1];
        let w2 = I::madd(-l[(2, 1)], w1, I::madd(-l[(2, 0)], w0, c2[i])) * inv[2];
        let w3 = I::madd(-l[(3, 2)], w2, I::madd(-l[(3, 1)], w1, I::madd(-l[(3, 0)], w0, c3[i]))) * inv[3];
        (c0[i], c1[i], c2[i], c3[i]) = (w0, w1, w2, w3);
        for w in [w0, w1, w2, w3] {
            // One max instruction (`w_max` stays in its register).
            let a = w.abs();
            w_max = if w_max > a { w_max } else { a };
        }
        let mut d = I::madd(-w3, w3, I::madd(-w2, w2, I::madd(-w1, w1, I::madd(-w0, w0, cov[i + p * i] * inflate))));
        if !q.is_empty() {
            d += q[i];
        }
        let m = madd4::<I, T>(mean[i], [w0, w1, w2, w3], [z[0], z[1], z[2], z[3]]);
        ok &= d > T::zero() && m.finite();
    }
    let bound = cov_max * inflate + T::lit(4.0) * w_max * w_max;
    let half_log_det = half_log_det(&l);
    let log_likelihood = gaussian_log_density(z.norm_squared(), half_log_det);
    if !(ok && bound.finite() && z.iter().all(|x| x.finite()) && log_likelihood.finite()) {
        return Err(fail);
    }
    Ok(Prepared { update: Update { prediction, log_likelihood }, z, half_log_det })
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
pub(crate) fn commit<I: Isa, T: Real>(mean: &mut [T], cov: &mut [T], inflate: T, q: &[T], c: &[T], z: &Vector4<T>) {
    let p = mean.len();
    let (w0, rest) = c[..4 * p].split_at(p);
    let (w1, rest) = rest.split_at(p);
    let (w2, w3) = rest.split_at(p);
    let cov = &mut cov[..p * p];
    for i in 0..p {
        mean[i] = madd4::<I, T>(mean[i], [w0[i], w1[i], w2[i], w3[i]], [z[0], z[1], z[2], z[3]]);
    }
    // x·1 = x exactly: without forgetting the multiplication is skipped.
    let scaled = inflate != T::one();
    // Wide vectors compute each whole column, contiguous, instead of its
    // lower part and a strided copy of the upper: entry (i, j) is then the
    // expression of (j, i) with each product's factors swapped (exact,
    // fused or not), so P stays exactly symmetric either way.
    let wide = I::WIDTH > Portable::WIDTH;
    for j in 0..p {
        let neg = [-w0[j], -w1[j], -w2[j], -w3[j]];
        let (done, rest) = cov.split_at_mut(p * j);
        let col = &mut rest[..p];
        let start = if wide { 0 } else { j };
        // Rows start.. of this column, every slice of the same length.
        let (x, a, b, c, d) = (&mut col[start..], &w0[start..p], &w1[start..p], &w2[start..p], &w3[start..p]);
        if scaled {
            for i in 0..x.len() {
                x[i] = madd4::<I, T>(x[i] * inflate, [a[i], b[i], c[i], d[i]], neg);
            }
        } else {
            for i in 0..x.len() {
                x[i] = madd4::<I, T>(x[i], [a[i], b[i], c[i], d[i]], neg);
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

/// `x + a₀b₀ + a₁b₁ + a₂b₂ + a₃b₃`, summed left to right (`x − a·w` is
/// `x + a·(−w)`, the same bits).
#[allow(clippy::inline_always)]
#[inline(always)]
fn madd4<I: Isa, T: Real>(x: T, a: [T; 4], b: [T; 4]) -> T {
    I::madd(a[3], b[3], I::madd(a[2], b[2], I::madd(a[1], b[1], I::madd(a[0], b[0], x))))
}
