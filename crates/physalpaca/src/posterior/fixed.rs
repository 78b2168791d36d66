//! [`Posterior`]: the belief at a compile-time dimension `N`, on the stack
//! (what the estimators and embedded code use).

use nalgebra::{Matrix4, SMatrix, SVector, Vector4};

use super::{Prediction, Update, check_forgetting, check_spd, kernel};
use crate::scalar::check_all_finite;
use crate::{Real, Result};

/// The Gaussian belief `N(μ, P)` over θ ∈ R^N, with its prior and noise.
///
/// `Copy`, and cloned by `memcpy`: a field-wise clone of the fixed-size
/// matrices makes the compiler unroll thousands of element copies.
#[derive(Debug, Copy, PartialEq)]
pub struct Posterior<T: Real, const N: usize> {
    prior_mean: SVector<T, N>,
    prior_cov: SMatrix<T, N, N>,
    noise_cov: Matrix4<T>,
    forgetting: T,
    mean: SVector<T, N>,
    cov: SMatrix<T, N, N>,
    count: u64,
}

// A memcpy on purpose: the derived clone is field-wise (see the type's docs).
#[allow(clippy::expl_impl_clone_on_copy)]
impl<T: Real, const N: usize> Clone for Posterior<T, N> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T: Real, const N: usize> Posterior<T, N> {
    /// A posterior equal to the prior `N(prior_mean, prior_cov)` with noise
    /// covariance `noise_cov`; both covariances must be finite, symmetric and
    /// positive definite (they are stored exactly symmetrized).
    pub fn new(prior_mean: SVector<T, N>, mut prior_cov: SMatrix<T, N, N>, mut noise_cov: Matrix4<T>) -> Result<Self> {
        check_all_finite(&prior_mean, "prior_mean")?;
        let mut scratch = prior_cov;
        check_spd(prior_cov.as_mut_slice(), N, scratch.as_mut_slice(), "prior_cov")?;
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
    pub fn mean(&self) -> &SVector<T, N> {
        &self.mean
    }
    /// The posterior covariance P (exactly symmetric).
    pub fn cov(&self) -> &SMatrix<T, N, N> {
        &self.cov
    }
    /// The prior mean μ₀.
    pub fn prior_mean(&self) -> &SVector<T, N> {
        &self.prior_mean
    }
    /// The prior covariance P₀.
    pub fn prior_cov(&self) -> &SMatrix<T, N, N> {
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
    pub fn predict(&self, phi: &SMatrix<T, 4, N>, b: &Vector4<T>) -> Result<Prediction<T>> {
        let f = kernel::Features { phi: phi.as_slice(), b };
        kernel::check(&f)?;
        let mut c = SMatrix::<T, N, 4>::zeros();
        let m = kernel::Moments {
            mean: self.mean.as_slice(),
            cov: self.cov.as_slice(),
            inflate: self.forgetting.recip(),
            noise: &self.noise_cov,
        };
        kernel::predict(m, &f, c.as_mut_slice()).map(|(prediction, _)| prediction)
    }

    /// Log density of `y` under [`Self::predict`]`(Φ, b)`.
    pub fn log_likelihood(&self, phi: &SMatrix<T, 4, N>, b: &Vector4<T>, y: &Vector4<T>) -> Result<T> {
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
    pub fn update(&mut self, phi: &SMatrix<T, 4, N>, b: &Vector4<T>, y: &Vector4<T>) -> Result<Update<T>> {
        let f = kernel::Features { phi: phi.as_slice(), b };
        kernel::check(&f)?;
        check_all_finite(y, "y")?;
        let mut c = SMatrix::<T, N, 4>::zeros();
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
