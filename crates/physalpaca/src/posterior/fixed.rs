//! [`Posterior`]: the belief at a compile-time dimension `N`, on the stack
//! (what the estimators and embedded code use).

use nalgebra::{SMatrix, SVector};

use super::{NoiseModel, Prediction, Scale, Update, check_forgetting, check_spd, kernel, q_slice, student_log_density};
use crate::scalar::check_all_finite;
use crate::simd::{self, Isa, Kernel, KernelPath};
use crate::{Error, Real, Result};

/// The smallest point scale `ŝ = b/a` that turns absolute process noise
/// into the belief's units (`Q/ŝ`). Without a floor, data so clean that
/// the random walk dominates the predictive drive ŝ to zero geometrically:
/// each step's whitened residual is then measured against a `Q/ŝ` that
/// grows as ŝ shrinks (on a noise-free trajectory repeated, the force-space
/// estimator reached ŝ = 1e-312 and overflowed after 18 774 steps; now
/// `tests/force_space.rs` runs 10⁵ such steps). 1e-6 of Σ_ε is a sensor a
/// thousand times quieter than the one Σ_ε states; above it nothing changes.
/// The plug-in form's `ŝ` (its step noise `ŝ·Σ_ε`) has the same floor:
/// there a young hypothesis, whose own predictive `ΦPΦᵀ` dominates `S`,
/// adds about `ŝ·eᵀ(ΦPΦᵀ)⁻¹e` to `b`, so ŝ = 0 attracts on data without
/// sensor noise (`adaptive-orth` with K = 16 went non-finite after 298
/// steps of a clean rollout; `tests/plugin_floor.rs` now runs such data).
pub const SCALE_FLOOR: f64 = 1e-6;

/// `ŝ = b/a`, floored at [`SCALE_FLOOR`]: the scale that turns absolute
/// process noise into the belief's units, and the plug-in form's scale.
fn floored_point<T: Real>(scale: Scale<T>) -> T {
    let (point, floor) = (scale.point(), T::lit(SCALE_FLOOR));
    if point > floor { point } else { floor }
}

/// The belief `N(μ, P)` over θ ∈ R^N from observations of dimension `D`
/// (default 4, the state increment), with its prior, its noise model
/// (known, or scaled by an unknown `s` with the statistics `(a, b)`: then
/// `θ | s ~ N(μ, s·P)`), forgetting and process noise.
///
/// `Copy`, and cloned by `memcpy`: a field-wise clone of the fixed-size
/// matrices makes the compiler unroll thousands of element copies.
///
/// With the feature `serde` it is `Serialize` and `Deserialize`; the latter
/// refuses a belief that breaks the rules the constructor and the updates
/// keep.
#[derive(Debug, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(remote = "Self", bound = ""))]
pub struct Posterior<T: Real, const N: usize, const D: usize = 4> {
    prior_mean: SVector<T, N>,
    prior_cov: SMatrix<T, N, N>,
    noise_cov: SMatrix<T, D, D>,
    forgetting: T,
    noise_model: NoiseModel<T>,
    /// The diagonal of Q (absolute units of θ², per step); `has_q` skips it.
    process_noise: SVector<T, N>,
    has_q: bool,
    /// Q in the units of the noise scale (`θ | s ~ N(μ, s·(P + Q))`)
    /// instead of absolute ones.
    q_scaled: bool,
    mean: SVector<T, N>,
    cov: SMatrix<T, N, N>,
    scale: Scale<T>,
    count: u64,
}

// A memcpy on purpose: the derived clone is field-wise (see the type's docs).
#[allow(clippy::expl_impl_clone_on_copy)]
impl<T: Real, const N: usize, const D: usize> Clone for Posterior<T, N, D> {
    fn clone(&self) -> Self {
        *self
    }
}

#[cfg(feature = "serde")]
validated_serde!([T: Real, const N: usize, const D: usize] Posterior<T, N, D>);

impl<T: Real, const N: usize, const D: usize> Posterior<T, N, D> {
    /// Checks a restored posterior.
    #[cfg(feature = "serde")]
    fn check_state(&mut self) -> Result<()> {
        use crate::state::invalid;
        check_all_finite(&self.prior_mean, "prior_mean").map_err(|_| invalid("prior_mean"))?;
        let (mut c, mut scratch) = (self.prior_cov, self.prior_cov);
        check_spd(c.as_mut_slice(), N, scratch.as_mut_slice(), "prior_cov")
            .map_err(|_| invalid("prior_cov: symmetric positive definite"))?;
        let (mut c, mut scratch) = (self.noise_cov, self.noise_cov);
        check_spd(c.as_mut_slice(), D, scratch.as_mut_slice(), "noise_cov")
            .map_err(|_| invalid("noise_cov: symmetric positive definite"))?;
        check_forgetting(self.forgetting).map_err(|_| invalid("forgetting: in (0, 1]"))?;
        self.noise_model.check().map_err(|_| invalid("noise model"))?;
        let q_ok = self.process_noise.iter().all(|x| x.finite() && *x >= T::zero());
        if !q_ok || self.has_q != self.process_noise.iter().any(|x| *x > T::zero()) {
            return Err(invalid("process noise: finite and >= 0"));
        }
        super::check_belief(self.mean.as_slice(), self.cov.as_slice(), "the posterior mean and covariance")?;
        self.scale.check_state()
    }

    /// A posterior equal to the prior `N(prior_mean, prior_cov)` with noise
    /// covariance `noise_cov`; both covariances must be finite, symmetric and
    /// positive definite (they are stored exactly symmetrized).
    pub fn new(
        prior_mean: SVector<T, N>,
        mut prior_cov: SMatrix<T, N, N>,
        mut noise_cov: SMatrix<T, D, D>,
    ) -> Result<Self> {
        check_all_finite(&prior_mean, "prior_mean")?;
        let mut scratch = prior_cov;
        check_spd(prior_cov.as_mut_slice(), N, scratch.as_mut_slice(), "prior_cov")?;
        let mut scratch4 = noise_cov;
        check_spd(noise_cov.as_mut_slice(), D, scratch4.as_mut_slice(), "noise_cov")?;
        let noise_model = NoiseModel::Known;
        Ok(Self {
            prior_mean,
            prior_cov,
            noise_cov,
            forgetting: T::one(),
            noise_model,
            process_noise: SVector::zeros(),
            has_q: false,
            q_scaled: false,
            mean: prior_mean,
            cov: prior_cov,
            scale: noise_model.prior_scale(),
            count: 0,
        })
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

    /// The same posterior with the noise model `noise_model`.
    pub fn with_noise_model(mut self, noise_model: NoiseModel<T>) -> Result<Self> {
        self.set_noise_model(noise_model)?;
        Ok(self)
    }

    /// Sets the noise model; the scale statistics restart from its prior
    /// (the belief over θ is kept).
    pub fn set_noise_model(&mut self, noise_model: NoiseModel<T>) -> Result<()> {
        noise_model.check()?;
        self.noise_model = noise_model;
        self.scale = noise_model.prior_scale();
        Ok(())
    }

    /// The noise model.
    pub fn noise_model(&self) -> NoiseModel<T> {
        self.noise_model
    }

    /// The scale statistics `(a, b)` now (meaningful for
    /// [`NoiseModel::Scaled`]).
    pub fn scale(&self) -> Scale<T> {
        self.scale
    }

    /// The same posterior with process noise `Q = diag(q)`: `P ← P/λ + Q`
    /// before each observation, a random walk on θ in θ's own (absolute)
    /// units, also under an unknown noise scale.
    pub fn with_process_noise(mut self, q: SVector<T, N>) -> Result<Self> {
        self.set_process_noise(q)?;
        Ok(self)
    }

    /// Sets the process noise `Q = diag(q)` (every entry finite and ≥ 0; all
    /// zero: none).
    pub fn set_process_noise(&mut self, q: SVector<T, N>) -> Result<()> {
        if !q.iter().all(|x| x.finite() && *x >= T::zero()) {
            return Err(Error::InvalidArgument { argument: "process_noise", expected: "finite and >= 0" });
        }
        self.process_noise = q;
        self.has_q = q.iter().any(|x| *x > T::zero());
        Ok(())
    }

    /// The diagonal of the process noise Q.
    pub fn process_noise(&self) -> &SVector<T, N> {
        &self.process_noise
    }

    /// Whether Q is in the units of the noise scale under an unknown scale
    /// ([`Self::set_process_noise_scaled`]).
    pub fn process_noise_scaled(&self) -> bool {
        self.q_scaled
    }

    /// `false` (the default): Q in θ's absolute units, the same random walk
    /// whatever the noise scale. `true`: Q in the units of the noise scale,
    /// `θ | s ~ N(μ, s·(P + Q))` (the conjugate random walk), so that its
    /// absolute size grows with the estimated scale: for a model error that
    /// grows with the sensor noise, such as the errors-in-variables
    /// attenuation of the force-space rows. The same as absolute units
    /// when the noise is known or plugged in.
    pub fn set_process_noise_scaled(&mut self, scaled: bool) {
        self.q_scaled = scaled;
    }

    /// The time update before an observation from statistics `scale`: the
    /// discounted statistics and the process noise in the belief's units
    /// (`Q/ŝ` under an unknown scale, since `θ | s ~ N(μ, s·P)`, with ŝ
    /// floored at [`SCALE_FLOOR`]; `Q` itself when it is in the scale's
    /// units).
    pub(crate) fn time_update(&self, scale: Scale<T>) -> (Scale<T>, Option<SVector<T, N>>) {
        let scale = scale.discounted(self.noise_model.discount());
        let q = match self.noise_model {
            _ if !self.has_q => None,
            NoiseModel::Scaled { .. } if self.q_scaled => Some(self.process_noise),
            NoiseModel::Scaled { .. } => Some(self.process_noise / floored_point(scale)),
            NoiseModel::Known | NoiseModel::PlugIn { .. } => Some(self.process_noise),
        };
        (scale, q)
    }

    /// This step's noise covariance for the kernel from `noise` and the
    /// time-updated statistics: `ŝ·noise` when the scale is plugged in,
    /// `None` (use `noise` as it is) otherwise.
    pub(crate) fn step_noise(&self, scale: Scale<T>, noise: &SMatrix<T, D, D>) -> Option<SMatrix<T, D, D>> {
        match self.noise_model {
            NoiseModel::PlugIn { .. } => Some(noise * floored_point(scale)),
            _ => None,
        }
    }

    /// The prediction and density of an observation under the noise model,
    /// from the kernel's Gaussian ones: with an unknown scale the Student-t
    /// with `2a` degrees of freedom, covariance `E[s]·S`, and the updated
    /// statistics.
    pub(crate) fn observe(&self, prepared: &kernel::Prepared<T, D>, scale: Scale<T>) -> (Update<T, D>, Scale<T>) {
        match self.noise_model {
            NoiseModel::Known => (prepared.update, scale),
            NoiseModel::Scaled { .. } => {
                let z2 = prepared.z.norm_squared();
                let mut prediction = prepared.update.prediction;
                prediction.cov *= scale.mean();
                let log_likelihood = student_log_density::<T, D>(z2, prepared.half_log_det, scale);
                (Update { prediction, log_likelihood }, scale.observed::<D>(z2))
            }
            NoiseModel::PlugIn { .. } => {
                // The kernel whitened with S = ΦPΦᵀ + ŝΣ_ε; the statistics
                // and the t density take S/ŝ (the conjugate form's scale).
                let point = floored_point(scale);
                let z2 = prepared.z.norm_squared() * point;
                let half_log_det = prepared.half_log_det - T::lit(D as f64 * 0.5) * point.ln();
                let mut prediction = prepared.update.prediction;
                prediction.cov *= self.pred_factor(scale);
                let log_likelihood = student_log_density::<T, D>(z2, half_log_det, scale);
                (Update { prediction, log_likelihood }, scale.observed::<D>(z2))
            }
        }
    }

    /// The factor from `P` to the covariance of θ (`E[s]` under the
    /// conjugate unknown scale, 1 when the noise is known or plugged in).
    pub(crate) fn cov_factor(&self, scale: Scale<T>) -> T {
        match self.noise_model {
            NoiseModel::Known | NoiseModel::PlugIn { .. } => T::one(),
            NoiseModel::Scaled { .. } => scale.mean(),
        }
    }

    /// The factor from an expected score per unit noise scale to the bias
    /// of the mean in `P`'s units: the point scale `b/a` under the
    /// conjugate unknown scale (whose `P` is in the scale's units), 1 when
    /// the noise is known (taken as it is) or plugged in (whose `P` holds ŝ).
    pub(crate) fn bias_factor(&self, scale: Scale<T>) -> T {
        match self.noise_model {
            NoiseModel::Known | NoiseModel::PlugIn { .. } => T::one(),
            NoiseModel::Scaled { .. } => scale.point(),
        }
    }

    /// The estimated noise scale `E[s]` (1 when the noise is known).
    pub(crate) fn noise_scale_of(&self, scale: Scale<T>) -> T {
        if self.noise_model.learns_scale() { scale.mean() } else { T::one() }
    }

    /// The factor from the kernel's predictive covariance to the noise
    /// model's: `E[s]` (conjugate), `ν/(ν − 2) = a/(a − 1)` (plugged in,
    /// whose kernel covariance already holds ŝ), 1 (known).
    pub(crate) fn pred_factor(&self, scale: Scale<T>) -> T {
        match self.noise_model {
            NoiseModel::Known => T::one(),
            NoiseModel::Scaled { .. } => scale.mean(),
            NoiseModel::PlugIn { .. } => scale.shape / (scale.shape - T::one()),
        }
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
    pub fn noise_cov(&self) -> &SMatrix<T, D, D> {
        &self.noise_cov
    }
    /// Observations absorbed since the prior.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Returns to the prior (forgetting, noise model and process noise are
    /// kept; the scale statistics restart).
    pub fn reset(&mut self) {
        self.mean = self.prior_mean;
        self.cov = self.prior_cov;
        self.scale = self.noise_model.prior_scale();
        self.count = 0;
    }

    /// The predictive distribution of the next observation at features
    /// `(Φ, b)`: mean `Φμ + b`, covariance `Φ (P/λ + Q) Φᵀ + Σ_ε` (times
    /// `E[s]` under an unknown noise scale, where it is a Student-t).
    /// On the fastest kernel path ([`KernelPath::auto`]).
    pub fn predict(&self, phi: &SMatrix<T, D, N>, b: &SVector<T, D>) -> Result<Prediction<T, D>> {
        self.predict_on(KernelPath::auto(), phi, b)
    }

    /// [`Self::predict`] on kernel path `path` (an unsupported path runs
    /// the portable kernels).
    pub fn predict_on(&self, path: KernelPath, phi: &SMatrix<T, D, N>, b: &SVector<T, D>) -> Result<Prediction<T, D>> {
        simd::dispatch(path, PredictOp { post: self, phi, b })
    }

    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn predict_isa<I: Isa>(&self, phi: &SMatrix<T, D, N>, b: &SVector<T, D>) -> Result<Prediction<T, D>> {
        let f = kernel::Features { phi: phi.as_slice(), b };
        kernel::check(&f)?;
        let mut c = SMatrix::<T, N, D>::zeros();
        let (scale, q) = self.time_update(self.scale);
        let plugged = self.step_noise(scale, &self.noise_cov);
        let m = kernel::Moments {
            mean: self.mean.as_slice(),
            cov: self.cov.as_slice(),
            inflate: self.forgetting.recip(),
            q: q_slice(q.as_ref()),
            noise: plugged.as_ref().unwrap_or(&self.noise_cov),
        };
        let (mut prediction, _) = kernel::predict::<I, T, D>(m, &f, c.as_mut_slice())?;
        prediction.cov *= self.pred_factor(scale);
        Ok(prediction)
    }

    /// Log density of `y` under [`Self::predict`]`(Φ, b)` (the Student-t
    /// under an unknown noise scale). Nothing changes.
    pub fn log_likelihood(&self, phi: &SMatrix<T, D, N>, b: &SVector<T, D>, y: &SVector<T, D>) -> Result<T> {
        let mut copy = *self;
        copy.update(phi, b, y).map(|u| u.log_likelihood)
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
    pub fn update(&mut self, phi: &SMatrix<T, D, N>, b: &SVector<T, D>, y: &SVector<T, D>) -> Result<Update<T, D>> {
        self.update_on(KernelPath::auto(), phi, b, y)
    }

    /// [`Self::update`] on kernel path `path` (an unsupported path runs
    /// the portable kernels).
    pub fn update_on(
        &mut self,
        path: KernelPath,
        phi: &SMatrix<T, D, N>,
        b: &SVector<T, D>,
        y: &SVector<T, D>,
    ) -> Result<Update<T, D>> {
        simd::dispatch(path, UpdateOp { post: self, phi, b, y })
    }

    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn update_isa<I: Isa>(
        &mut self,
        phi: &SMatrix<T, D, N>,
        b: &SVector<T, D>,
        y: &SVector<T, D>,
    ) -> Result<Update<T, D>> {
        let f = kernel::Features { phi: phi.as_slice(), b };
        kernel::check(&f)?;
        check_all_finite(y, "y")?;
        let mut c = SMatrix::<T, N, D>::zeros();
        let inflate = self.forgetting.recip();
        let (scale, q) = self.time_update(self.scale);
        let qs = q_slice(q.as_ref());
        let plugged = self.step_noise(scale, &self.noise_cov);
        let m = kernel::Moments {
            mean: self.mean.as_slice(),
            cov: self.cov.as_slice(),
            inflate,
            q: qs,
            noise: plugged.as_ref().unwrap_or(&self.noise_cov),
        };
        let prepared = kernel::prepare::<I, T, D>(m, &f, y, c.as_mut_slice())?;
        let (upd, scale) = self.observe(&prepared, scale);
        if !(upd.log_likelihood.finite() && scale.rate.finite()) {
            return Err(kernel::UPDATE_FAILED);
        }
        kernel::commit::<I, T, D>(
            self.mean.as_mut_slice(),
            self.cov.as_mut_slice(),
            inflate,
            qs,
            c.as_slice(),
            &prepared.z,
        );
        self.scale = scale;
        self.count += 1;
        Ok(upd)
    }
}

/// [`Posterior::update_on`] as a [`Kernel`].
struct UpdateOp<'a, T: Real, const N: usize, const D: usize> {
    post: &'a mut Posterior<T, N, D>,
    phi: &'a SMatrix<T, D, N>,
    b: &'a SVector<T, D>,
    y: &'a SVector<T, D>,
}

impl<T: Real, const N: usize, const D: usize> Kernel for UpdateOp<'_, T, N, D> {
    type Output = Result<Update<T, D>>;
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn run<I: Isa>(self) -> Self::Output {
        self.post.update_isa::<I>(self.phi, self.b, self.y)
    }
}

/// [`Posterior::predict_on`] as a [`Kernel`].
struct PredictOp<'a, T: Real, const N: usize, const D: usize> {
    post: &'a Posterior<T, N, D>,
    phi: &'a SMatrix<T, D, N>,
    b: &'a SVector<T, D>,
}

impl<T: Real, const N: usize, const D: usize> Kernel for PredictOp<'_, T, N, D> {
    type Output = Result<Prediction<T, D>>;
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn run<I: Isa>(self) -> Self::Output {
        self.post.predict_isa::<I>(self.phi, self.b)
    }
}
