//! Bayesian linear regression over θ ∈ R^P with 4 × P features (`docs/design.md#4-posterior-update`).
//!
//! The model is `y = Φ θ + b + ε`, `ε ~ N(0, Σ_ε)`, `θ ~ N(μ, P)`. One
//! observation updates the belief by the Kalman measurement update with a
//! static state:
//!
//! ```text
//! r = y − Φμ − b                 innovation
//! S = Φ P Φᵀ + Σ_ε = L Lᵀ        4 × 4, Cholesky-factored
//! W = P Φᵀ L⁻ᵀ                   P × 4
//! μ ← μ + W L⁻¹ r
//! P ← P − W Wᵀ
//! ```
//!
//! ## Update form
//!
//! `P − W Wᵀ` equals the textbook `P − G S Gᵀ` (with `G = P Φᵀ S⁻¹`) but is
//! a *symmetric rank-4 downdate*: entry `(i, j)` and entry `(j, i)` are
//! the same expression with the factors of each product swapped, and IEEE
//! multiplication commutes exactly, so the stored covariance (symmetrized
//! exactly when it is set) stays exactly symmetric by construction. This keeps P symmetric positive definite through 10⁶
//! updates in `f32` (a test checks it with a Cholesky factorization at the
//! end), at a fraction of the cost of the Joseph form.
//!
//! ## Forgetting
//!
//! With a forgetting factor `λ ∈ (0, 1]` the covariance is inflated,
//! `P ← P/λ`, as the time update before each observation; [`Posterior::predict`]
//! includes that inflation, so a prediction is always the predictive density
//! of the *next* observation. `λ = 1` is exact Bayesian regression.

use nalgebra::{Cholesky, Matrix4, SMatrix, SVector, Vector4};

use crate::scalar::check_all_finite;
use crate::{Error, Real, Result};

/// A predictive distribution `N(mean, cov)` of the 4-dimensional increment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction<T: Real> {
    /// Predictive mean `Φμ + b`.
    pub mean: Vector4<T>,
    /// Predictive covariance `S = Φ P Φᵀ + Σ_ε`.
    pub cov: Matrix4<T>,
}

impl<T: Real> Prediction<T> {
    /// Log density of `y` under this prediction (with the `log 2π` term).
    pub fn log_density(&self, y: &Vector4<T>) -> Result<T> {
        check_all_finite(y, "y")?;
        let chol = Cholesky::new(self.cov).ok_or(Error::Indefinite { matrix: "predictive covariance" })?;
        let z = chol
            .l()
            .solve_lower_triangular(&(y - self.mean))
            .ok_or(Error::NumericalFailure { during: "log density" })?;
        Ok(gaussian_log_density(&chol.l(), &z))
    }
}

/// `log N` from the Cholesky factor `L` of the covariance and the whitened
/// residual `z = L⁻¹ r`.
fn gaussian_log_density<T: Real>(l: &Matrix4<T>, z: &Vector4<T>) -> T {
    // log det L: one logarithm of the product of the diagonal, unless that
    // product leaves the normal range (then one per entry).
    let prod = l[(0, 0)] * l[(1, 1)] * l[(2, 2)] * l[(3, 3)];
    let half_log_det = if prod > T::lit(1e-30) && prod < T::lit(1e30) {
        prod.ln()
    } else {
        (0..4).fold(T::zero(), |acc, i| acc + l[(i, i)].ln())
    };
    -(z.norm_squared() * T::lit(0.5)) - half_log_det - T::lit(2.0 * LN_2PI)
}

/// `ln 2π`.
const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// What one [`Posterior::update`] returns: the prediction made *before* the
/// observation and the observation's log density under it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Update<T: Real> {
    /// The predictive distribution before this observation.
    pub prediction: Prediction<T>,
    /// `log N(y; prediction)`: what change detection scores.
    pub log_likelihood: T,
}

/// The Gaussian belief `N(μ, P)` over θ ∈ R^P, with its prior and noise.
///
/// `Copy`, and cloned by `memcpy`: a field-wise clone of the fixed-size
/// matrices makes the compiler unroll thousands of element copies.
#[derive(Debug, Copy, PartialEq)]
pub struct Posterior<T: Real, const P: usize> {
    prior_mean: SVector<T, P>,
    prior_cov: SMatrix<T, P, P>,
    noise_cov: Matrix4<T>,
    forgetting: T,
    mean: SVector<T, P>,
    cov: SMatrix<T, P, P>,
    count: u64,
}

/// Refuses a non-finite, asymmetric or not positive definite square matrix
/// (column-major slice of side `n`) and symmetrizes it exactly in place.
/// Asymmetry is tolerated up to 1e4·ε relative to the largest entry.
/// `scratch` (same length) receives a Cholesky factor.
pub(crate) fn check_spd<T: Real>(m: &mut [T], n: usize, scratch: &mut [T], argument: &'static str) -> Result<()> {
    if !m.iter().all(|x| x.finite()) {
        return Err(Error::NonFinite { argument });
    }
    let scale = m.iter().fold(T::zero(), |acc, x| acc.max(x.abs()));
    let tol = T::default_epsilon() * T::lit(1e4) * scale;
    for j in 0..n {
        for i in 0..j {
            if (m[i + n * j] - m[j + n * i]).abs() > tol {
                return Err(Error::InvalidArgument { argument, expected: "a symmetric matrix" });
            }
        }
    }
    for j in 0..n {
        for i in 0..j {
            let avg = (m[i + n * j] + m[j + n * i]) * T::lit(0.5);
            m[i + n * j] = avg;
            m[j + n * i] = avg;
        }
    }
    scratch.copy_from_slice(m);
    if cholesky_in_place(scratch, n) { Ok(()) } else { Err(Error::NotPositiveDefinite { matrix: argument }) }
}

/// Lower Cholesky factor of the column-major `n × n` matrix `a`, in place;
/// `false` if `a` is not (numerically) positive definite.
fn cholesky_in_place<T: Real>(a: &mut [T], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j + n * j];
        for k in 0..j {
            d -= a[j + n * k] * a[j + n * k];
        }
        if !(d > T::zero() && d.finite()) {
            return false;
        }
        let d = d.sqrt();
        a[j + n * j] = d;
        for i in j + 1..n {
            let mut x = a[i + n * j];
            for k in 0..j {
                x -= a[i + n * k] * a[j + n * k];
            }
            a[i + n * j] = x / d;
        }
    }
    true
}

pub(crate) fn check_forgetting<T: Real>(forgetting: T) -> Result<T> {
    if forgetting.finite() && forgetting > T::zero() && forgetting <= T::one() {
        Ok(forgetting)
    } else {
        Err(Error::InvalidArgument { argument: "forgetting", expected: "in (0, 1]" })
    }
}

/// The math of one step over column-major slices of run-time dimension `p`,
/// shared by [`Posterior`] (compile-time `P`, stack storage) and
/// `DynPosterior` (heap storage, for the Python bindings): one
/// implementation, two ways to hold the numbers.
pub(crate) mod kernel {
    use super::{Prediction, Update, gaussian_log_density};
    use crate::scalar::check_all_finite;
    use crate::{Error, Real, Result};
    use nalgebra::{Matrix4, Vector4};

    /// The model `y = Φθ + b + ε` at one input, borrowed.
    pub(crate) struct Features<'a, T> {
        /// Φ, 4 × p column-major: `phi[k + 4j] = Φ[k, j]`.
        pub(crate) phi: &'a [T],
        pub(crate) b: &'a Vector4<T>,
    }

    pub(crate) fn check<T: Real>(f: &Features<'_, T>) -> Result<()> {
        if !f.phi.iter().all(|x| x.finite()) {
            return Err(Error::NonFinite { argument: "Phi" });
        }
        check_all_finite(f.b, "b")
    }

    /// Elements handled per step of the inner loops: two SSE registers of
    /// `f64`, one of `f32`.
    const LANES: usize = 4;

    /// The four columns of a p × 4 column-major scratch.
    fn columns<T>(c: &mut [T], p: usize) -> [&mut [T]; 4] {
        let (c0, rest) = c[..4 * p].split_at_mut(p);
        let (c1, rest) = rest.split_at_mut(p);
        let (c2, c3) = rest.split_at_mut(p);
        [c0, c1, c2, c3]
    }

    /// [`predict`], also returning `max |P_ij|` (read on the same pass).
    // Inlined so that a compile-time P (Posterior, RunLengthPosterior) gives
    // the loops known trip counts (callgrind: 6% of the adaptive step).
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn predict_with_max<T: Real>(
        mean: &[T],
        cov: &[T],
        inflate: T,
        noise: &Matrix4<T>,
        f: &Features<'_, T>,
        c: &mut [T],
    ) -> Result<(Prediction<T>, T)> {
        let p = mean.len();
        let phi = &f.phi[..4 * p];
        let cov = &cov[..p * p];
        let mut cols = columns(c, p);
        // c = P Φᵀ, LANES rows of c at a time held in registers, reading
        // columns of P (P is symmetric, so column j of P is row j); every
        // entry sums over j in order. The same pass finds max |P_ij|.
        let mut mx = [T::zero(); LANES];
        let full = p / LANES * LANES;
        let phi4 = phi.as_chunks::<4>().0;
        for b in 0..p / LANES {
            let i0 = b * LANES;
            let mut acc = [[T::zero(); LANES]; 4];
            // Column j of P with row j of Φᵀ; the slice bounds are the same
            // for every column, so their check leaves the loop.
            for (col, fj) in cov.chunks_exact(p).zip(phi4) {
                let v = &col[i0..i0 + LANES];
                for (a, &f) in acc.iter_mut().zip(fj) {
                    for l in 0..LANES {
                        a[l] += v[l] * f;
                    }
                }
                for l in 0..LANES {
                    // Written so that it maps onto one max instruction
                    // (`mx` stays in its register).
                    let a = v[l].abs();
                    mx[l] = if mx[l] > a { mx[l] } else { a };
                }
            }
            for (col, a) in cols.iter_mut().zip(&acc) {
                col[i0..i0 + LANES].copy_from_slice(a);
            }
        }
        for i in full..p {
            let mut acc = [T::zero(); 4];
            for j in 0..p {
                let v = cov[p * j + i];
                for (a, &f) in acc.iter_mut().zip(&phi[4 * j..4 * j + 4]) {
                    *a += v * f;
                }
                let a = v.abs();
                if a > mx[0] {
                    mx[0] = a;
                }
            }
            for (col, a) in cols.iter_mut().zip(acc) {
                col[i] = a;
            }
        }
        let cov_max = mx.iter().fold(T::zero(), |m, &x| if x > m { x } else { m });
        if inflate != T::one() {
            for col in &mut cols {
                for x in col.iter_mut() {
                    *x *= inflate;
                }
            }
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
                pred[k] += fj[k] * mean[j];
            }
            let cj = [c0[j], c1[j], c2[j], c3[j]];
            s[0] += fj[0] * cj[0];
            s[1] += fj[1] * cj[0];
            s[2] += fj[1] * cj[1];
            s[3] += fj[2] * cj[0];
            s[4] += fj[2] * cj[1];
            s[5] += fj[2] * cj[2];
            s[6] += fj[3] * cj[0];
            s[7] += fj[3] * cj[1];
            s[8] += fj[3] * cj[2];
            s[9] += fj[3] * cj[3];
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

    /// Predictive mean and covariance with the covariance inflated by
    /// `inflate = 1/λ`; writes `c = (P/λ) Φᵀ` (p × 4 column-major) into `c`.
    pub(crate) fn predict<T: Real>(
        mean: &[T],
        cov: &[T],
        inflate: T,
        noise: &Matrix4<T>,
        f: &Features<'_, T>,
        c: &mut [T],
    ) -> Result<Prediction<T>> {
        predict_with_max(mean, cov, inflate, noise, f, c).map(|(pred, _)| pred)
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

    /// One measurement update in place; on error nothing is written.
    /// `c` is scratch of length `4p`.
    pub(super) fn update<T: Real>(
        mean: &mut [T],
        cov: &mut [T],
        inflate: T,
        noise: &Matrix4<T>,
        f: &Features<'_, T>,
        y: &Vector4<T>,
        c: &mut [T],
    ) -> Result<Update<T>> {
        let (upd, z) = prepare(mean, cov, inflate, noise, f, y, c)?;
        commit(mean, cov, inflate, c, &z);
        Ok(upd)
    }

    /// Everything of an update that can fail, without writing the belief:
    /// leaves `W = (P/λ) Φᵀ L⁻ᵀ` (p × 4) in `c` and returns the prediction,
    /// the log likelihood and the whitened innovation `z = L⁻¹ r` for
    /// [`commit`].
    // Inlined so that a compile-time P (Posterior, RunLengthPosterior) gives
    // the loops known trip counts (callgrind: 6% of the adaptive step).
    #[allow(clippy::inline_always)]
    #[inline(always)]
    pub(crate) fn prepare<T: Real>(
        mean: &[T],
        cov: &[T],
        inflate: T,
        noise: &Matrix4<T>,
        f: &Features<'_, T>,
        y: &Vector4<T>,
        c: &mut [T],
    ) -> Result<(Update<T>, Vector4<T>)> {
        let p = mean.len();
        let fail = Error::NumericalFailure { during: "posterior update" };
        let (prediction, cov_max) = predict_with_max(mean, cov, inflate, noise, f, c)?;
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
            let w0 = c0[i] * inv[0];
            let w1 = (c1[i] - l[(1, 0)] * w0) * inv[1];
            let w2 = (c2[i] - l[(2, 0)] * w0 - l[(2, 1)] * w1) * inv[2];
            let w3 = (c3[i] - l[(3, 0)] * w0 - l[(3, 1)] * w1 - l[(3, 2)] * w2) * inv[3];
            (c0[i], c1[i], c2[i], c3[i]) = (w0, w1, w2, w3);
            for w in [w0, w1, w2, w3] {
                // One max instruction (`w_max` stays in its register).
                let a = w.abs();
                w_max = if w_max > a { w_max } else { a };
            }
            let d = cov[i + p * i] * inflate - w0 * w0 - w1 * w1 - w2 * w2 - w3 * w3;
            let m = mean[i] + w0 * z[0] + w1 * z[1] + w2 * z[2] + w3 * z[3];
            ok &= d > T::zero() && m.finite();
        }
        let bound = cov_max * inflate + T::lit(4.0) * w_max * w_max;
        let log_likelihood = gaussian_log_density(&l, &z);
        if !(ok && bound.finite() && z.iter().all(|x| x.finite()) && log_likelihood.finite()) {
            return Err(fail);
        }
        Ok((Update { prediction, log_likelihood }, z))
    }

    /// Writes the update [`prepare`] decided: `μ ← μ + W z`,
    /// `P ← P/λ − W Wᵀ`. Only the lower triangle is computed, each column
    /// one contiguous, vectorizable loop; the upper triangle is then copied
    /// from it. The copied entry `(i, j)` equals what its own expression
    /// would give — the expression of `(j, i)` with the factors of each
    /// product swapped, and IEEE products commute exactly — so this is the
    /// full downdate at half the arithmetic, and a symmetric P stays exactly
    /// symmetric.
    // Inlined so that a compile-time P (Posterior, RunLengthPosterior) gives
    // the loops known trip counts (callgrind: 6% of the adaptive step).
    #[allow(clippy::inline_always)]
    #[inline(always)]
    pub(crate) fn commit<T: Real>(mean: &mut [T], cov: &mut [T], inflate: T, c: &[T], z: &Vector4<T>) {
        let p = mean.len();
        let (w0, rest) = c[..4 * p].split_at(p);
        let (w1, rest) = rest.split_at(p);
        let (w2, w3) = rest.split_at(p);
        let cov = &mut cov[..p * p];
        for i in 0..p {
            mean[i] = mean[i] + w0[i] * z[0] + w1[i] * z[1] + w2[i] * z[2] + w3[i] * z[3];
        }
        // x·1 = x exactly: without forgetting the multiplication is skipped.
        let scaled = inflate != T::one();
        for j in 0..p {
            let wj = [w0[j], w1[j], w2[j], w3[j]];
            let (done, rest) = cov.split_at_mut(p * j);
            let col = &mut rest[..p];
            // Rows j.. of this column, every slice of the same length.
            let (x, a, b, c, d) = (&mut col[j..], &w0[j..], &w1[j..], &w2[j..], &w3[j..]);
            let n = x.len();
            let (a, b, c, d) = (&a[..n], &b[..n], &c[..n], &d[..n]);
            if scaled {
                for i in 0..n {
                    x[i] = x[i] * inflate - a[i] * wj[0] - b[i] * wj[1] - c[i] * wj[2] - d[i] * wj[3];
                }
            } else {
                for i in 0..n {
                    x[i] = x[i] - a[i] * wj[0] - b[i] * wj[1] - c[i] * wj[2] - d[i] * wj[3];
                }
            }
            // Rows above the diagonal: row j of the finished columns.
            for (x, finished) in col[..j].iter_mut().zip(done.chunks_exact(p)) {
                *x = finished[j];
            }
        }
    }
}

// A memcpy on purpose: the derived clone is field-wise (see the type's docs).
#[allow(clippy::expl_impl_clone_on_copy)]
impl<T: Real, const P: usize> Clone for Posterior<T, P> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T: Real, const P: usize> Posterior<T, P> {
    /// A posterior equal to the prior `N(prior_mean, prior_cov)` with noise
    /// covariance `noise_cov`; both covariances must be finite, symmetric and
    /// positive definite (they are stored exactly symmetrized).
    pub fn new(prior_mean: SVector<T, P>, mut prior_cov: SMatrix<T, P, P>, mut noise_cov: Matrix4<T>) -> Result<Self> {
        check_all_finite(&prior_mean, "prior_mean")?;
        let mut scratch = prior_cov;
        check_spd(prior_cov.as_mut_slice(), P, scratch.as_mut_slice(), "prior_cov")?;
        let mut scratch4 = noise_cov;
        check_spd(noise_cov.as_mut_slice(), 4, scratch4.as_mut_slice(), "noise_cov")?;
        Ok(Self { prior_mean, prior_cov, noise_cov, forgetting: T::one(), mean: prior_mean, cov: prior_cov, count: 0 })
    }

    /// The same posterior with forgetting factor `forgetting ∈ (0, 1]`
    /// (1 = none).
    pub fn with_forgetting(mut self, forgetting: T) -> Result<Self> {
        self.set_forgetting(forgetting)?;
        Ok(self)
    }

    /// Sets the forgetting factor `forgetting ∈ (0, 1]` (1 = none).
    pub fn set_forgetting(&mut self, forgetting: T) -> Result<()> {
        self.forgetting = check_forgetting(forgetting)?;
        Ok(())
    }

    /// The forgetting factor λ.
    pub fn forgetting(&self) -> T {
        self.forgetting
    }
    /// The posterior mean μ.
    pub fn mean(&self) -> &SVector<T, P> {
        &self.mean
    }
    /// The posterior covariance P (exactly symmetric).
    pub fn cov(&self) -> &SMatrix<T, P, P> {
        &self.cov
    }
    /// The prior mean μ₀.
    pub fn prior_mean(&self) -> &SVector<T, P> {
        &self.prior_mean
    }
    /// The prior covariance P₀.
    pub fn prior_cov(&self) -> &SMatrix<T, P, P> {
        &self.prior_cov
    }
    /// The observation noise covariance Σ_ε.
    pub fn noise_cov(&self) -> &Matrix4<T> {
        &self.noise_cov
    }
    /// Observations absorbed since the prior.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Returns to the prior (forgetting and noise are kept).
    pub fn reset(&mut self) {
        self.mean = self.prior_mean;
        self.cov = self.prior_cov;
        self.count = 0;
    }

    /// The predictive distribution `N(Φμ + b, Φ (P/λ) Φᵀ + Σ_ε)` of the next
    /// observation at features `(Φ, b)`.
    pub fn predict(&self, phi: &SMatrix<T, 4, P>, b: &Vector4<T>) -> Result<Prediction<T>> {
        let f = kernel::Features { phi: phi.as_slice(), b };
        kernel::check(&f)?;
        let mut c = SMatrix::<T, P, 4>::zeros();
        kernel::predict(
            self.mean.as_slice(),
            self.cov.as_slice(),
            self.forgetting.recip(),
            &self.noise_cov,
            &f,
            c.as_mut_slice(),
        )
    }

    /// Log density of `y` under [`Self::predict`]`(Φ, b)`.
    pub fn log_likelihood(&self, phi: &SMatrix<T, 4, P>, b: &Vector4<T>, y: &Vector4<T>) -> Result<T> {
        self.predict(phi, b)?.log_density(y)
    }

    /// Absorbs one observation `y` at features `(Φ, b)`.
    ///
    /// Returns the prediction made before the observation and its log
    /// likelihood. On any error the posterior is unchanged.
    ///
    /// ```
    /// use nalgebra::{Matrix4, SMatrix, Vector1, Vector4};
    /// use physalpaca::posterior::Posterior;
    /// // One parameter observed directly in the first output.
    /// let mut post = Posterior::<f64, 1>::new(Vector1::new(0.0), SMatrix::identity(), Matrix4::identity())?;
    /// let phi = SMatrix::<f64, 4, 1>::new(1.0, 0.0, 0.0, 0.0);
    /// let upd = post.update(&phi, &Vector4::zeros(), &Vector4::new(2.0, 0.0, 0.0, 0.0))?;
    /// assert_eq!(upd.prediction.mean[0], 0.0); // predicted from the prior
    /// assert!((post.mean()[0] - 1.0).abs() < 1e-15 && (post.cov()[(0, 0)] - 0.5).abs() < 1e-15);
    /// # Ok::<(), physalpaca::Error>(())
    /// ```
    pub fn update(&mut self, phi: &SMatrix<T, 4, P>, b: &Vector4<T>, y: &Vector4<T>) -> Result<Update<T>> {
        let f = kernel::Features { phi: phi.as_slice(), b };
        kernel::check(&f)?;
        check_all_finite(y, "y")?;
        let mut c = SMatrix::<T, P, 4>::zeros();
        let inflate = self.forgetting.recip();
        let upd = kernel::update(
            self.mean.as_mut_slice(),
            self.cov.as_mut_slice(),
            inflate,
            &self.noise_cov,
            &f,
            y,
            c.as_mut_slice(),
        )?;
        self.count += 1;
        Ok(upd)
    }
}

/// [`Posterior`] with the dimension chosen at run time (heap storage, the
/// same math): for the Python bindings, where `P` is whatever the user
/// passes. Embedded code uses [`Posterior`].
#[cfg(feature = "alloc")]
#[derive(Debug, Clone, PartialEq)]
pub struct DynPosterior<T: Real> {
    dim: usize,
    prior_mean: alloc::vec::Vec<T>,
    prior_cov: alloc::vec::Vec<T>,
    noise_cov: Matrix4<T>,
    forgetting: T,
    mean: alloc::vec::Vec<T>,
    cov: alloc::vec::Vec<T>,
    scratch: alloc::vec::Vec<T>,
    count: u64,
}

#[cfg(feature = "alloc")]
impl<T: Real> DynPosterior<T> {
    /// As [`Posterior::new`]; `prior_cov` is column-major (or row-major: it
    /// must be symmetric) with side `prior_mean.len()`, which must be ≥ 1.
    pub fn new(prior_mean: &[T], prior_cov: &[T], mut noise_cov: Matrix4<T>) -> Result<Self> {
        use alloc::vec::Vec;
        let dim = prior_mean.len();
        if dim == 0 {
            return Err(Error::InvalidArgument { argument: "prior_mean", expected: "at least one parameter" });
        }
        if prior_cov.len() != dim * dim {
            return Err(Error::LengthMismatch { argument: "prior_cov", expected: dim * dim, got: prior_cov.len() });
        }
        if !prior_mean.iter().all(|x| x.finite()) {
            return Err(Error::NonFinite { argument: "prior_mean" });
        }
        let mut cov: Vec<T> = prior_cov.to_vec();
        let mut scratch = cov.clone();
        check_spd(&mut cov, dim, &mut scratch, "prior_cov")?;
        let mut scratch4 = noise_cov;
        check_spd(noise_cov.as_mut_slice(), 4, scratch4.as_mut_slice(), "noise_cov")?;
        scratch.truncate(4 * dim);
        scratch.resize(4 * dim, T::zero());
        Ok(Self {
            dim,
            prior_mean: prior_mean.to_vec(),
            prior_cov: cov.clone(),
            noise_cov,
            forgetting: T::one(),
            mean: prior_mean.to_vec(),
            cov,
            scratch,
            count: 0,
        })
    }

    /// Sets the forgetting factor `forgetting ∈ (0, 1]` (1 = none).
    pub fn set_forgetting(&mut self, forgetting: T) -> Result<()> {
        self.forgetting = check_forgetting(forgetting)?;
        Ok(())
    }
    /// The number of parameters P.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// The forgetting factor λ.
    pub fn forgetting(&self) -> T {
        self.forgetting
    }
    /// The posterior mean μ.
    pub fn mean(&self) -> &[T] {
        &self.mean
    }
    /// The posterior covariance P, column-major (exactly symmetric).
    pub fn cov(&self) -> &[T] {
        &self.cov
    }
    /// The prior mean μ₀.
    pub fn prior_mean(&self) -> &[T] {
        &self.prior_mean
    }
    /// The prior covariance P₀, column-major.
    pub fn prior_cov(&self) -> &[T] {
        &self.prior_cov
    }
    /// The observation noise covariance Σ_ε.
    pub fn noise_cov(&self) -> &Matrix4<T> {
        &self.noise_cov
    }
    /// Observations absorbed since the prior.
    pub fn count(&self) -> u64 {
        self.count
    }
    /// Returns to the prior (forgetting and noise are kept).
    pub fn reset(&mut self) {
        self.mean.copy_from_slice(&self.prior_mean);
        self.cov.copy_from_slice(&self.prior_cov);
        self.count = 0;
    }

    fn features<'a>(&self, phi: &'a [T], b: &'a Vector4<T>) -> Result<kernel::Features<'a, T>> {
        if phi.len() != 4 * self.dim {
            return Err(Error::LengthMismatch { argument: "Phi", expected: 4 * self.dim, got: phi.len() });
        }
        let f = kernel::Features { phi, b };
        kernel::check(&f)?;
        Ok(f)
    }

    /// As [`Posterior::predict`]; `phi` is 4 × P column-major.
    pub fn predict(&self, phi: &[T], b: &Vector4<T>) -> Result<Prediction<T>> {
        let f = self.features(phi, b)?;
        let mut c = alloc::vec![T::zero(); 4 * self.dim];
        kernel::predict(&self.mean, &self.cov, self.forgetting.recip(), &self.noise_cov, &f, &mut c)
    }

    /// As [`Posterior::log_likelihood`].
    pub fn log_likelihood(&self, phi: &[T], b: &Vector4<T>, y: &Vector4<T>) -> Result<T> {
        self.predict(phi, b)?.log_density(y)
    }

    /// As [`Posterior::update`]; `phi` is 4 × P column-major. On any error
    /// the posterior is unchanged.
    pub fn update(&mut self, phi: &[T], b: &Vector4<T>, y: &Vector4<T>) -> Result<Update<T>> {
        let f = self.features(phi, b)?;
        check_all_finite(y, "y")?;
        let inflate = self.forgetting.recip();
        let upd = kernel::update(&mut self.mean, &mut self.cov, inflate, &self.noise_cov, &f, y, &mut self.scratch)?;
        self.count += 1;
        Ok(upd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::excitation::Rng;
    use nalgebra::{DMatrix, DVector};

    fn random_matrix<const R: usize, const C: usize>(rng: &mut Rng, scale: f64) -> SMatrix<f64, R, C> {
        SMatrix::from_fn(|_, _| scale * rng.normal())
    }

    fn random_spd<const N: usize>(rng: &mut Rng, jitter: f64) -> SMatrix<f64, N, N> {
        let a: SMatrix<f64, N, N> = random_matrix(rng, 1.0);
        a * a.transpose() / N as f64 + SMatrix::identity() * jitter
    }

    const P: usize = 5;

    struct Data {
        mu0: SVector<f64, P>,
        p0: SMatrix<f64, P, P>,
        noise: Matrix4<f64>,
        obs: Vec<(SMatrix<f64, 4, P>, Vector4<f64>, Vector4<f64>)>,
    }

    fn data(seed: u64, n: usize) -> Data {
        let mut rng = Rng::new(seed);
        let mu0 = random_matrix(&mut rng, 1.0);
        let p0 = random_spd(&mut rng, 0.1);
        let noise = random_spd(&mut rng, 0.01);
        let theta: SVector<f64, P> = random_matrix(&mut rng, 1.0);
        let obs = (0..n)
            .map(|_| {
                let phi: SMatrix<f64, 4, P> = random_matrix(&mut rng, 1.0);
                let b: Vector4<f64> = random_matrix(&mut rng, 1.0);
                let eps: Vector4<f64> = random_matrix(&mut rng, 0.1);
                (phi, b, phi * theta + b + eps)
            })
            .collect();
        Data { mu0, p0, noise, obs }
    }

    /// The batch information form of `docs/design.md#4-posterior-update`, in f64 with dynamic matrices.
    fn batch(d: &Data, n: usize) -> (DVector<f64>, DMatrix<f64>) {
        let p0_inv = DMatrix::from_column_slice(P, P, d.p0.as_slice()).try_inverse().unwrap();
        let noise_inv = DMatrix::from_column_slice(4, 4, d.noise.as_slice()).try_inverse().unwrap();
        let mut info = p0_inv.clone();
        let mut eta = &p0_inv * DVector::from_column_slice(d.mu0.as_slice());
        for (phi, b, y) in &d.obs[..n] {
            let phi = DMatrix::from_column_slice(4, P, phi.as_slice());
            let r = DVector::from_column_slice((y - b).as_slice());
            info += phi.transpose() * &noise_inv * &phi;
            eta += phi.transpose() * &noise_inv * r;
        }
        let cov = info.try_inverse().unwrap();
        (&cov * eta, cov)
    }

    fn rel_err(a: &[f64], b: &[f64]) -> f64 {
        let scale = b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
    }

    #[test]
    fn recursive_equals_batch_in_f64() {
        let d = data(1, 50);
        let mut post = Posterior::new(d.mu0, d.p0, d.noise).unwrap();
        for n in 1..=d.obs.len() {
            let (phi, b, y) = &d.obs[n - 1];
            post.update(phi, b, y).unwrap();
            if [1, 2, 5, 20, 50].contains(&n) {
                let (mean, cov) = batch(&d, n);
                assert!(rel_err(post.mean().as_slice(), mean.as_slice()) < 1e-9, "mean after {n}");
                assert!(rel_err(post.cov().as_slice(), cov.as_slice()) < 1e-9, "cov after {n}");
            }
        }
        assert_eq!(post.count(), 50);
    }

    #[test]
    fn recursive_equals_batch_in_f32() {
        let d = data(2, 50);
        let cast = |m: &[f64]| m.iter().map(|&x| x as f32).collect::<Vec<_>>();
        let mut post = Posterior::<f32, P>::new(
            SVector::from_column_slice(&cast(d.mu0.as_slice())),
            SMatrix::from_column_slice(&cast(d.p0.as_slice())),
            Matrix4::from_column_slice(&cast(d.noise.as_slice())),
        )
        .unwrap();
        for (phi, b, y) in &d.obs {
            post.update(
                &SMatrix::from_column_slice(&cast(phi.as_slice())),
                &Vector4::from_column_slice(&cast(b.as_slice())),
                &Vector4::from_column_slice(&cast(y.as_slice())),
            )
            .unwrap();
        }
        let (mean, cov) = batch(&d, d.obs.len());
        let widen = |m: &[f32]| m.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
        assert!(rel_err(&widen(post.mean().as_slice()), mean.as_slice()) < 1e-3);
        assert!(rel_err(&widen(post.cov().as_slice()), cov.as_slice()) < 1e-3);
    }

    #[test]
    fn log_likelihood_is_the_multivariate_normal_density() {
        let d = data(3, 10);
        let mut post = Posterior::new(d.mu0, d.p0, d.noise).unwrap();
        for (phi, b, y) in &d.obs {
            // Direct evaluation: −½ rᵀS⁻¹r − ½ log det S − 2 log 2π.
            let s = phi * post.cov() * phi.transpose() + d.noise;
            let r = y - phi * post.mean() - b;
            let direct = -0.5 * (r.transpose() * s.try_inverse().unwrap() * r)[0]
                - 0.5 * s.determinant().ln()
                - 2.0 * (2.0 * core::f64::consts::PI).ln();
            let ll = post.log_likelihood(phi, b, y).unwrap();
            assert!((ll - direct).abs() < 1e-10 * direct.abs().max(1.0), "{ll} vs {direct}");
            let upd = post.update(phi, b, y).unwrap();
            assert!((upd.log_likelihood - direct).abs() < 1e-10 * direct.abs().max(1.0));
        }
    }

    #[test]
    fn forgetting_inflates_the_covariance_before_each_update() {
        let d = data(4, 3);
        let lambda = 0.9;
        let mut a = Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_forgetting(lambda).unwrap();
        let mut b = Posterior::new(d.mu0, d.p0 / lambda, d.noise).unwrap();
        let (phi, bb, y) = &d.obs[0];
        assert!((a.predict(phi, bb).unwrap().cov - b.predict(phi, bb).unwrap().cov).amax() < 1e-12);
        a.update(phi, bb, y).unwrap();
        b.update(phi, bb, y).unwrap();
        assert!((a.mean() - b.mean()).amax() < 1e-12);
        assert!((a.cov() - b.cov()).amax() < 1e-12);
        // Without new information, forgetting makes the belief grow again.
        let before = a.cov().trace();
        a.update(&SMatrix::zeros(), &Vector4::zeros(), &Vector4::zeros()).unwrap();
        assert!((a.cov().trace() - before / lambda).abs() < 1e-12 * before);
        assert!(Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_forgetting(0.0).is_err());
        assert!(Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_forgetting(1.5).is_err());
    }

    #[test]
    fn covariance_stays_exactly_symmetric() {
        let d = data(8, 2000);
        let mut plain = Posterior::new(d.mu0, d.p0, d.noise).unwrap();
        let mut forgetting = Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_forgetting(0.95).unwrap();
        let cast = |m: &[f64]| m.iter().map(|&x| x as f32).collect::<Vec<_>>();
        let mut single = Posterior::<f32, P>::new(
            SVector::from_column_slice(&cast(d.mu0.as_slice())),
            SMatrix::from_column_slice(&cast(d.p0.as_slice())),
            Matrix4::from_column_slice(&cast(d.noise.as_slice())),
        )
        .unwrap()
        .with_forgetting(0.99)
        .unwrap();
        for (phi, b, y) in &d.obs {
            plain.update(phi, b, y).unwrap();
            forgetting.update(phi, b, y).unwrap();
            let f = |m: &[f64]| SMatrix::<f32, 4, P>::from_column_slice(&cast(m));
            single
                .update(
                    &f(phi.as_slice()),
                    &Vector4::from_column_slice(&cast(b.as_slice())),
                    &Vector4::from_column_slice(&cast(y.as_slice())),
                )
                .unwrap();
        }
        let bits = |m: &SMatrix<f64, P, P>| m.map(f64::to_bits);
        assert_eq!(bits(plain.cov()), bits(&plain.cov().transpose()));
        assert_eq!(bits(forgetting.cov()), bits(&forgetting.cov().transpose()));
        assert_eq!(single.cov().map(f32::to_bits), single.cov().transpose().map(f32::to_bits));
    }

    #[test]
    fn refused_inputs_leave_the_posterior_unchanged() {
        let d = data(5, 2);
        let mut post = Posterior::new(d.mu0, d.p0, d.noise).unwrap();
        let (phi, b, y) = d.obs[0];
        post.update(&phi, &b, &y).unwrap();
        let before = post;
        let mut bad_phi = phi;
        bad_phi[(2, 3)] = f64::NAN;
        assert_eq!(post.update(&bad_phi, &b, &y).unwrap_err(), Error::NonFinite { argument: "Phi" });
        let mut bad_y = y;
        bad_y[0] = f64::INFINITY;
        assert_eq!(post.update(&phi, &b, &bad_y).unwrap_err(), Error::NonFinite { argument: "y" });
        assert_eq!(post.update(&phi, &(b * f64::NAN), &y).unwrap_err(), Error::NonFinite { argument: "b" });
        // Finite but overflowing features.
        assert!(post.update(&(phi * 1e300), &b, &y).is_err());
        assert!(post.set_forgetting(f64::NAN).is_err());
        assert_eq!(post, before);
        post.reset();
        assert_eq!(post.mean(), &d.mu0);
        assert_eq!(post.count(), 0);
    }

    #[test]
    fn run_time_dimension_is_the_same_math() {
        let d = data(7, 30);
        let mut fixed = Posterior::new(d.mu0, d.p0, d.noise).unwrap().with_forgetting(0.97).unwrap();
        let mut dynamic = DynPosterior::new(d.mu0.as_slice(), d.p0.as_slice(), d.noise).unwrap();
        dynamic.set_forgetting(0.97).unwrap();
        for (phi, b, y) in &d.obs {
            let a = fixed.update(phi, b, y).unwrap();
            let c = dynamic.update(phi.as_slice(), b, y).unwrap();
            assert_eq!(a, c);
        }
        assert_eq!(fixed.mean().as_slice(), dynamic.mean());
        assert_eq!(fixed.cov().as_slice(), dynamic.cov());
        let before = dynamic.clone();
        assert_eq!(
            dynamic.update(&[0.0; 3], &Vector4::zeros(), &Vector4::zeros()).unwrap_err(),
            Error::LengthMismatch { argument: "Phi", expected: 4 * P, got: 3 }
        );
        assert_eq!(dynamic, before);
        assert!(DynPosterior::new(&[0.0; 2], &[1.0, 0.0, 0.0], Matrix4::identity()).is_err());
        assert!(DynPosterior::<f64>::new(&[], &[], Matrix4::identity()).is_err());
    }

    #[test]
    fn refuses_invalid_priors() {
        let d = data(6, 0);
        let mut asym = d.p0;
        asym[(0, 1)] += 0.5;
        assert_eq!(
            Posterior::new(d.mu0, asym, d.noise).unwrap_err(),
            Error::InvalidArgument { argument: "prior_cov", expected: "a symmetric matrix" }
        );
        assert_eq!(
            Posterior::new(d.mu0, -d.p0, d.noise).unwrap_err(),
            Error::NotPositiveDefinite { matrix: "prior_cov" }
        );
        assert_eq!(
            Posterior::new(d.mu0, d.p0, Matrix4::zeros()).unwrap_err(),
            Error::NotPositiveDefinite { matrix: "noise_cov" }
        );
        let mut nan_mean = d.mu0;
        nan_mean[0] = f64::NAN;
        assert_eq!(Posterior::new(nan_mean, d.p0, d.noise).unwrap_err(), Error::NonFinite { argument: "prior_mean" });
    }
}
