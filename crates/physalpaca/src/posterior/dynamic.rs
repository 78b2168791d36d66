//! [`DynPosterior`]: the same belief and the same kernel at a run-time
//! dimension, on the heap (for the Python bindings).

use nalgebra::{Matrix4, Vector4};

use super::{Prediction, Update, check_forgetting, check_spd, kernel};
use crate::scalar::check_all_finite;
use crate::simd::{self, Isa, Kernel, KernelPath};
use crate::{Error, Real, Result};

/// [`Posterior`](super::Posterior) with the dimension chosen at run time (heap storage, the
/// same math): for the Python bindings, where `N` is whatever the user
/// passes. Embedded code uses [`Posterior`](super::Posterior).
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

/// The numbers of a [`DynPosterior`], borrowed; matrices are column-major
/// with side `dim`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View<'a, T> {
    /// The number of parameters N.
    pub dim: usize,
    /// The posterior mean μ.
    pub mean: &'a [T],
    /// The posterior covariance P (exactly symmetric).
    pub cov: &'a [T],
    /// The prior mean μ₀.
    pub prior_mean: &'a [T],
    /// The prior covariance P₀.
    pub prior_cov: &'a [T],
    /// The observation noise covariance Σ_ε.
    pub noise_cov: &'a Matrix4<T>,
    /// The forgetting factor λ.
    pub forgetting: T,
    /// Observations absorbed since the prior.
    pub count: u64,
}

impl<T: Real> DynPosterior<T> {
    /// As [`Posterior::new`](super::Posterior::new); `prior_cov` is column-major (or row-major: it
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
    /// The belief's numbers, borrowed.
    pub fn view(&self) -> View<'_, T> {
        View {
            dim: self.dim,
            mean: &self.mean,
            cov: &self.cov,
            prior_mean: &self.prior_mean,
            prior_cov: &self.prior_cov,
            noise_cov: &self.noise_cov,
            forgetting: self.forgetting,
            count: self.count,
        }
    }
    /// Replaces the belief by `N(mean, cov)` (length N and N × N
    /// column-major; `cov` symmetric positive definite) with `count`
    /// observations absorbed: a belief injected, or one restored from what
    /// [`Self::view`] showed (bit for bit). On error nothing changes.
    pub fn set_belief(&mut self, mean: &[T], cov: &[T], count: u64) -> Result<()> {
        if mean.len() != self.dim {
            return Err(Error::LengthMismatch { argument: "mean", expected: self.dim, got: mean.len() });
        }
        if cov.len() != self.dim * self.dim {
            return Err(Error::LengthMismatch { argument: "cov", expected: self.dim * self.dim, got: cov.len() });
        }
        if !mean.iter().all(|x| x.finite()) {
            return Err(Error::NonFinite { argument: "mean" });
        }
        let mut c = cov.to_vec();
        let mut scratch = c.clone();
        check_spd(&mut c, self.dim, &mut scratch, "cov")?;
        self.mean.copy_from_slice(mean);
        self.cov = c;
        self.count = count;
        Ok(())
    }

    /// Returns to the prior (forgetting and noise are kept).
    pub fn reset(&mut self) {
        self.mean.copy_from_slice(&self.prior_mean);
        self.cov.copy_from_slice(&self.prior_cov);
        self.count = 0;
    }

    fn features<'a>(&self, phi: &'a [T], b: &'a Vector4<T>) -> Result<kernel::Features<'a, T, 4>> {
        if phi.len() != 4 * self.dim {
            return Err(Error::LengthMismatch { argument: "Phi", expected: 4 * self.dim, got: phi.len() });
        }
        let f = kernel::Features { phi, b };
        kernel::check(&f)?;
        Ok(f)
    }

    /// As [`Posterior::predict`](super::Posterior::predict); `phi` is 4 × N column-major.
    pub fn predict(&self, phi: &[T], b: &Vector4<T>) -> Result<Prediction<T>> {
        let f = self.features(phi, b)?;
        let mut c = alloc::vec![T::zero(); 4 * self.dim];
        let m = kernel::Moments {
            mean: &self.mean,
            cov: &self.cov,
            inflate: self.forgetting.recip(),
            q: &[],
            noise: &self.noise_cov,
        };
        simd::dispatch(KernelPath::auto(), PredictOp { m, f: &f, c: &mut c }).map(|(p, _)| p)
    }

    /// As [`Posterior::log_likelihood`](super::Posterior::log_likelihood).
    pub fn log_likelihood(&self, phi: &[T], b: &Vector4<T>, y: &Vector4<T>) -> Result<T> {
        self.predict(phi, b)?.log_density(y)
    }

    /// As [`Posterior::update`](super::Posterior::update); `phi` is 4 × N column-major. On any error
    /// the posterior is unchanged.
    pub fn update(&mut self, phi: &[T], b: &Vector4<T>, y: &Vector4<T>) -> Result<Update<T>> {
        let f = self.features(phi, b)?;
        check_all_finite(y, "y")?;
        let inflate = self.forgetting.recip();
        let op = UpdateOp {
            mean: &mut self.mean,
            cov: &mut self.cov,
            inflate,
            noise: &self.noise_cov,
            f: &f,
            y,
            c: &mut self.scratch,
        };
        let upd = simd::dispatch(KernelPath::auto(), op)?.update;
        self.count += 1;
        Ok(upd)
    }
}

/// [`DynPosterior::predict`] as a [`Kernel`], on the auto-detected path
/// (as [`super::Posterior`]).
struct PredictOp<'a, T: Real> {
    m: kernel::Moments<'a, T, 4>,
    f: &'a kernel::Features<'a, T, 4>,
    c: &'a mut [T],
}

impl<T: Real> Kernel for PredictOp<'_, T> {
    type Output = Result<(Prediction<T>, T)>;
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn run<I: Isa>(self) -> Self::Output {
        kernel::predict::<I, T, 4>(self.m, self.f, self.c)
    }
}

/// [`DynPosterior::update`] as a [`Kernel`].
struct UpdateOp<'a, T: Real> {
    mean: &'a mut [T],
    cov: &'a mut [T],
    inflate: T,
    noise: &'a Matrix4<T>,
    f: &'a kernel::Features<'a, T, 4>,
    y: &'a Vector4<T>,
    c: &'a mut [T],
}

impl<T: Real> Kernel for UpdateOp<'_, T> {
    type Output = Result<kernel::Prepared<T, 4>>;
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn run<I: Isa>(self) -> Self::Output {
        kernel::update::<I, T, 4>(self.mean, self.cov, self.inflate, &[], self.noise, self.f, self.y, self.c)
    }
}
