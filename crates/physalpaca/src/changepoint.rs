//! Bounded Bayesian online changepoint detection over the posterior
//! (`docs/design.md#6-change-detection`; Adams & MacKay 2007, as MOCA uses it with ALPaCA).
//!
//! A belief over the run length r (steps since the last change); each
//! hypothesis keeps its own posterior `(μ_r, P_r)`, started from the prior
//! at its changepoint. Per observation, in log space:
//!
//! ```text
//! ℓ_r            = log N(y; Φμ_r + b, S_r)                 (before updating)
//! grow:   log b'(r+1) = log(1−h) + ℓ_r + log b(r)
//! change: log b'(0)   = log h + logsumexp_r(ℓ_r + log b(r))
//! normalize; update each grown hypothesis with (Φ, b, y); the new r = 0
//! hypothesis is the prior updated with (Φ, b, y)
//! ```
//!
//! At most `K` hypotheses live at once (a compile-time bound, so memory and
//! per-step work are fixed): when a step would make `K + 1`, the least
//! probable *grown* hypothesis is dropped — never the fresh one. `K = 1`
//! leaves no room for a second hypothesis and is exactly the plain
//! [`Posterior`] (bit for bit).
//!
//! With a constant hazard the normalized `P(r = 0)` equals `h` at every step
//! whatever the data, so it carries no signal. The detector reports
//! `change_prob = P(r ≤ w)` for a small window `w` instead, and the MAP run
//! length.

use nalgebra::{RealField, SMatrix, SVector};

use crate::physical::{Component, PhysicalEstimate};
use crate::posterior::kernel::{self, Features, Moments};
use crate::posterior::lanes::{self, LaneMoments, Lanes};
use crate::posterior::{HoldsPrediction, NoiseModel, Posterior, Prediction, Scale, q_slice};
use crate::scalar::check_all_finite;
use crate::simd::{self, Isa, Kernel, KernelPath};
use crate::{Error, Real, Result};

/// Settings of the detector.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ChangeConfig<T> {
    /// Constant hazard `h ∈ (0, 1)`: prior probability of a change per step.
    pub hazard: T,
    /// `change_prob = P(r ≤ window)`.
    pub window: u64,
    /// `change_detected = change_prob > threshold`.
    pub threshold: T,
}

impl<T: Real> Default for ChangeConfig<T> {
    /// `h = 0.01`, `w = 3`, threshold 0.9 (on a synthetic stream: median
    /// delay 0 steps for a 5σ switch, 0.05 false alarms per 1000 steps;
    /// `tests/changepoint_stats.rs`; on the cart-pole, the detector sweep
    /// of `docs/calibration.md`).
    fn default() -> Self {
        Self { hazard: T::lit(0.01), window: 3, threshold: T::lit(0.9) }
    }
}

impl<T: Real> ChangeConfig<T> {
    /// Refuses a hazard or threshold outside its range.
    pub fn check(&self) -> Result<()> {
        if !(self.hazard.finite() && self.hazard > T::zero() && self.hazard < T::one()) {
            return Err(Error::InvalidArgument { argument: "hazard", expected: "in (0, 1)" });
        }
        if !(self.threshold.finite() && self.threshold >= T::zero() && self.threshold <= T::one()) {
            return Err(Error::InvalidArgument { argument: "threshold", expected: "in [0, 1]" });
        }
        Ok(())
    }
}

/// One run-length hypothesis as a saved state holds it (the belief keeps
/// the means and covariances of all K as a structure of arrays).
#[derive(Debug, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(bound = ""))]
struct Hypothesis<T: Real, const N: usize> {
    mean: SVector<T, N>,
    cov: SMatrix<T, N, N>,
    /// Its own noise-scale statistics (unused when the noise is known).
    scale: Scale<T>,
    run_length: u64,
    log_weight: T,
}

/// What a hypothesis carries besides its belief over θ.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Meta<T> {
    /// Its own noise-scale statistics (unused when the noise is known).
    scale: Scale<T>,
    run_length: u64,
    log_weight: T,
}

/// Each live hypothesis' prediction of the last observation, per
/// component of it: what [`RunLengthPosterior::prediction_interval90`]
/// needs, kept by the update (not part of the belief: neither compared,
/// saved nor restored).
#[derive(Debug, Clone, Copy)]
struct LastPrediction<T, const K: usize, const D: usize> {
    /// The hypotheses' weights before the observation (normalized).
    weight: [T; K],
    /// `mean[k][h]`: component k of hypothesis h's predictive mean.
    mean: [Lanes<T, K>; D],
    /// `var[k][h]`: its predictive variance (the diagonal of its covariance).
    var: [Lanes<T, K>; D],
    /// Its degrees of freedom (`∞`: Gaussian).
    dof: [T; K],
    /// How many hypotheses it holds; 0 before the first update since the
    /// belief was built, reset, restored or set.
    count: usize,
}

impl<T: Real, const K: usize, const D: usize> LastPrediction<T, K, D> {
    fn none() -> Self {
        Self {
            weight: [T::zero(); K],
            mean: [[T::zero(); K]; D],
            var: [[T::zero(); K]; D],
            dof: [T::zero(); K],
            count: 0,
        }
    }

    /// Records hypothesis h's prediction.
    fn set(&mut self, h: usize, weight: T, prediction: &Prediction<T, D>, dof: T) {
        self.weight[h] = weight;
        for k in 0..D {
            self.mean[k][h] = prediction.mean[k];
            self.var[k][h] = prediction.cov[(k, k)];
        }
        self.dof[h] = dof;
    }
}

/// What one update reports: [`RunLengthPosterior::update`], and so every
/// estimator's [`crate::OnlineEstimator::update`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step<T: Real, const D: usize = 4> {
    /// The moment-matched mixture prediction of this observation, made
    /// before it.
    pub prediction: Prediction<T, D>,
    /// `log Σ_r b(r) N(y; hypothesis r)`: the mixture's log density of `y`.
    pub log_likelihood: T,
    /// `P(r ≤ window)` after the update.
    pub change_prob: T,
    /// The most probable run length after the update.
    pub run_length: u64,
    /// An alarm onset: the first step of an excursion of `change_prob` above
    /// the threshold that is at least `window + 1` steps after the previous
    /// onset (an excursion that starts sooner fires when that gap is
    /// reached, if it is still above); one event per excursion, not every
    /// step it stays above.
    pub change_detected: bool,
    /// The estimated noise scale `E[s]` after the update (`Σ = s·Σ_ε`; the
    /// mixture over run lengths; 1 when the noise is known).
    pub noise_scale: T,
    /// Degrees of freedom of the Student-t predictive (of the most probable
    /// hypothesis when K > 1); infinite when the noise is known (Gaussian).
    pub dof: T,
}

/// The run-length belief with at most `K` hypotheses over θ ∈ R^N.
///
/// `Copy`, and cloned by `memcpy` (a field-wise clone of K fixed-size
/// covariances is thousands of unrolled element copies for the compiler).
///
/// The K hypotheses' means and covariances are stored as a structure of
/// arrays (entry `(i, j)` of all K side by side), so that one step updates
/// them together in full vector registers (`crate::posterior::lanes`),
/// with the same numbers as K separate [`Posterior`]s.
///
/// With the feature `serde` it is `Serialize` and `Deserialize`; the latter
/// refuses a belief that breaks the rules an update keeps (`crate::state`).
#[derive(Debug, Copy)]
pub struct RunLengthPosterior<T: Real, const N: usize, const K: usize, const D: usize = 4> {
    prior: Posterior<T, N, D>,
    config: ChangeConfig<T>,
    /// All K slots; slots at and after `active` are not part of the belief
    /// (their numbers are meaningless).
    hyps: [Meta<T>; K],
    /// `means[i][h]`: entry i of hypothesis h's mean.
    means: [Lanes<T, K>; N],
    /// `covs[j][i][h]` = `P_h(i, j)`: for K = 1 the whole column-major P
    /// (the plain posterior's layout), for K > 1 its lower triangle
    /// (`i ≥ j`) only.
    covs: [[Lanes<T, K>; N]; N],
    active: usize,
    /// `W` (N × D) of every hypothesis, `scratch[k][i][h]`.
    scratch: [[Lanes<T, K>; N]; D],
    fresh_scratch: SMatrix<T, N, D>,
    /// The per-step buffers of the K > 1 update.
    work: Work<T, N, K, D>,
    /// Observations since the start (or reset): the run length of "no
    /// change at all".
    steps: u64,
    /// Steps since the last alarm onset (`u64::MAX`: none yet), and whether
    /// `change_prob` has been at or below the threshold since.
    since_onset: u64,
    armed: bool,
    /// The last update's per-hypothesis predictions, for their intervals.
    last: LastPrediction<T, K, D>,
}

// A memcpy on purpose: the derived clone is field-wise (see the type's docs).
#[allow(clippy::expl_impl_clone_on_copy)]
impl<T: Real, const N: usize> Clone for Hypothesis<T, N> {
    fn clone(&self) -> Self {
        *self
    }
}

#[allow(clippy::expl_impl_clone_on_copy)]
impl<T: Real, const N: usize, const K: usize, const D: usize> Clone for RunLengthPosterior<T, N, K, D> {
    fn clone(&self) -> Self {
        *self
    }
}

/// Equal beliefs (the scratch space is not part of the state).
impl<T: Real, const N: usize, const K: usize, const D: usize> PartialEq for RunLengthPosterior<T, N, K, D> {
    fn eq(&self, other: &Self) -> bool {
        self.prior == other.prior
            && self.config == other.config
            && self.active == other.active
            && self.steps == other.steps
            && self.since_onset == other.since_onset
            && self.armed == other.armed
            && self.hyps[..self.active] == other.hyps[..other.active]
            && (0..self.active)
                .all(|h| self.lane_mean(h) == other.lane_mean(h) && self.lane_cov(h) == other.lane_cov(h))
    }
}

/// The largest step of `RunLengthPosterior::compensate_score` (crate-private), in the
/// hypothesis' standard deviations along the shift. The errors-in-variables
/// bias a row adds is a small share of what it tells (over the
/// calibration's 1000-row runs the compensation moves the mean by about half
/// a standard deviation in all), so a larger step means first order no
/// longer holds: a young hypothesis whose `P` is still the prior's, or one
/// whose scale a change has inflated. Without a limit one of the
/// calibration's 40 switch runs diverged (`train/tests/test_calibration.py`);
/// with a limit of 1 the K = 16 mixture's young hypotheses moved `l` by up
/// to a prior standard deviation a step, and the mixture mean's median error
/// in `l` after 1000 transitions at σ = 1e-2 was 0.69–0.74%, against
/// 0.13–0.16% at this limit (`train/scripts/force_mixture_errors.py`).
pub const MAX_COMPENSATION_SD: f64 = 0.1;

/// The largest of `values` (the scalar's lowest value for none), the
/// shift of [`log_sum_exp`] and [`normalized`].
fn max_of<T: Real>(values: impl Iterator<Item = T>) -> T {
    values.fold(T::min_value().unwrap_or(T::lit(-1e300)), RealField::max)
}

/// `ln Σ exp(x_i)`, shifted by the largest term (which it returns when
/// that is not finite).
fn log_sum_exp<T: Real>(values: impl Iterator<Item = T> + Clone) -> T {
    let max = max_of(values.clone());
    if !max.finite() {
        return max;
    }
    max + values.fold(T::zero(), |acc, x| acc + crate::scalar::exp_nonpositive(x - max)).ln()
}

/// `ln Σ exp(x_i)` over `x` (at most K values) and each term's share
/// `exp(x_i) / Σ exp(x_j)` (zero after `x.len()`), with one `exp` per term:
/// the terms of the sum are the unnormalized weights. (Two passes, the sum
/// and then `exp(x_i − ln Σ)`, were 2.5% of a K = 32 step.)
fn normalized<T: Real, const K: usize>(x: &[T]) -> ([T; K], T) {
    let max = max_of(x.iter().copied());
    let mut w = [T::zero(); K];
    let mut sum = T::zero();
    for (wi, &xi) in w.iter_mut().zip(x) {
        *wi = crate::scalar::exp_nonpositive(xi - max);
        sum += *wi;
    }
    if !max.finite() {
        return (w, max);
    }
    for wi in &mut w[..x.len()] {
        *wi /= sum;
    }
    (w, max + sum.ln())
}

impl<T: Real, const N: usize, const K: usize, const D: usize> RunLengthPosterior<T, N, K, D> {
    /// A detector whose every hypothesis starts from `prior` (its mean,
    /// covariance, noise and forgetting factor).
    pub fn new(prior: Posterior<T, N, D>, config: ChangeConfig<T>) -> Result<Self> {
        if K == 0 {
            return Err(Error::InvalidArgument { argument: "K", expected: ">= 1" });
        }
        config.check()?;
        let first = Meta { scale: prior.noise_model().prior_scale(), run_length: 0, log_weight: T::zero() };
        let (m0, p0) = (prior.prior_mean(), prior.prior_cov());
        Ok(Self {
            hyps: [first; K],
            means: core::array::from_fn(|i| [m0[i]; K]),
            covs: core::array::from_fn(|j| core::array::from_fn(|i| [p0[(i, j)]; K])),
            active: 1,
            scratch: [[[T::zero(); K]; N]; D],
            fresh_scratch: SMatrix::zeros(),
            work: Work::new(),
            steps: 0,
            since_onset: u64::MAX,
            armed: true,
            last: LastPrediction::none(),
            prior,
            config,
        })
    }

    /// Checks a restored belief (the prior is checked by its own
    /// `Deserialize`), and clears the slots that are not part of it.
    #[cfg(feature = "serde")]
    fn check_state(&mut self) -> Result<()> {
        use crate::state::invalid;
        self.config.check().map_err(|_| invalid("change-detection settings"))?;
        if !(1..=K).contains(&self.active) {
            return Err(invalid("the number of live hypotheses: in 1..=K"));
        }
        // Each slot's mean and covariance were checked as they were decoded
        // (`persist::Slots`), before the interleaved storage dropped the
        // upper triangle.
        for h in &self.hyps[..self.active] {
            h.scale.check_state()?;
            if h.run_length > self.steps {
                return Err(invalid("a run length longer than the run"));
            }
            if h.log_weight.widen().is_nan() || h.log_weight.widen() == f64::INFINITY {
                return Err(invalid("a hypothesis' log weight"));
            }
        }
        let first = self.hypothesis(0);
        for j in self.active..K {
            self.set_hypothesis(j, &first);
        }
        Ok(())
    }

    /// Hypothesis `h`'s mean.
    fn lane_mean(&self, h: usize) -> SVector<T, N> {
        SVector::from_fn(|i, _| self.means[i][h])
    }

    /// Entry `(i, j)` of hypothesis `h`'s `P`.
    fn cov_at(&self, i: usize, j: usize, h: usize) -> T {
        if i >= j { self.covs[j][i][h] } else { self.covs[i][j][h] }
    }

    /// Hypothesis `h`'s `P`.
    fn lane_cov(&self, h: usize) -> SMatrix<T, N, N> {
        SMatrix::from_fn(|i, j| self.cov_at(i, j, h))
    }

    /// Slot `h` as one hypothesis.
    #[cfg(feature = "serde")]
    fn hypothesis(&self, h: usize) -> Hypothesis<T, N> {
        let Meta { scale, run_length, log_weight } = self.hyps[h];
        Hypothesis { mean: self.lane_mean(h), cov: self.lane_cov(h), scale, run_length, log_weight }
    }

    /// Writes the belief of slot `h` (its whole `P`, both triangles).
    fn set_lane(&mut self, h: usize, mean: &SVector<T, N>, cov: &SMatrix<T, N, N>) {
        for i in 0..N {
            self.means[i][h] = mean[i];
            for j in 0..N {
                self.covs[j][i][h] = cov[(i, j)];
            }
        }
    }

    /// Writes slot `h`.
    fn set_hypothesis(&mut self, h: usize, hyp: &Hypothesis<T, N>) {
        self.set_lane(h, &hyp.mean, &hyp.cov);
        self.hyps[h] = Meta { scale: hyp.scale, run_length: hyp.run_length, log_weight: hyp.log_weight };
    }

    /// The settings.
    pub fn config(&self) -> &ChangeConfig<T> {
        &self.config
    }
    /// The number of live hypotheses (≤ K): the per-step work is
    /// proportional to it, and it never exceeds K however long the run.
    pub fn active(&self) -> usize {
        self.active
    }
    /// The prior every hypothesis starts from.
    pub fn prior(&self) -> &Posterior<T, N, D> {
        &self.prior
    }
    /// Observations absorbed since the start (or the last reset).
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// Sets the forgetting factor of every hypothesis (`(0, 1]`, 1 = none).
    pub fn set_forgetting(&mut self, forgetting: T) -> Result<()> {
        self.prior.set_forgetting(forgetting)
    }

    /// Sets the noise model of every hypothesis; their scale statistics
    /// restart from its prior.
    pub fn set_noise_model(&mut self, noise_model: NoiseModel<T>) -> Result<()> {
        self.prior.set_noise_model(noise_model)?;
        for h in &mut self.hyps {
            h.scale = noise_model.prior_scale();
        }
        Ok(())
    }

    /// Sets the process noise `Q = diag(q)` of every hypothesis
    /// ([`Posterior::set_process_noise`]).
    pub fn set_process_noise(&mut self, q: SVector<T, N>) -> Result<()> {
        self.prior.set_process_noise(q)
    }

    /// Puts Q in the units of the noise scale (`true`) or in absolute ones
    /// ([`Posterior::set_process_noise_scaled`]).
    pub fn set_process_noise_scaled(&mut self, scaled: bool) {
        self.prior.set_process_noise_scaled(scaled);
    }

    /// Sets the process noise `Q = q·diag(P₀)`: per step, every parameter's
    /// variance grows by the fraction `q ≥ 0` of its prior variance.
    pub fn set_relative_process_noise(&mut self, q: T) -> Result<()> {
        if !(q.finite() && q >= T::zero()) {
            return Err(Error::InvalidArgument { argument: "process_noise", expected: "finite and >= 0" });
        }
        let diag = self.prior.prior_cov().diagonal() * q;
        self.prior.set_process_noise(diag)
    }

    /// `E[s]` under each hypothesis' statistics (1 when the noise is
    /// known): the factor from `P` to the covariance of θ.
    fn cov_factor(&self, j: usize) -> T {
        self.prior.cov_factor(self.hyps[j].scale)
    }

    /// The mixture's estimate of the noise scale `E[s]`.
    pub fn noise_scale(&self) -> T {
        if self.prior.noise_model() == NoiseModel::Known {
            return T::one();
        }
        self.noise_scale_with(&self.weights())
    }

    /// [`Self::noise_scale`] with the normalized weights `w` given.
    fn noise_scale_with(&self, w: &[T; K]) -> T {
        if self.prior.noise_model() == NoiseModel::Known {
            return T::one();
        }
        (0..self.active).fold(T::zero(), |acc, j| acc + w[j] * self.prior.noise_scale_of(self.hyps[j].scale))
    }

    /// Normalized weights of the live hypotheses.
    fn weights(&self) -> [T; K] {
        self.weights_and_norm().0
    }

    /// Normalized weights of the live hypotheses and the log of the sum
    /// of their unnormalized weights (one pass of `exp` for both; the
    /// update needs both, and `exp` is a large share of a K = 16 step).
    fn weights_and_norm(&self) -> ([T; K], T) {
        let log_w: [T; K] = core::array::from_fn(|j| self.hyps[j].log_weight);
        normalized(&log_w[..self.active])
    }

    /// `P(r ≤ window)`, the probability that a change happened within the
    /// last `window` steps (the hypothesis of no change since the start is
    /// not a change, however short the run so far).
    pub fn change_prob(&self) -> T {
        self.change_prob_with(&self.weights())
    }

    /// [`Self::change_prob`] with the normalized weights `w` given.
    fn change_prob_with(&self, w: &[T; K]) -> T {
        (0..self.active)
            .filter(|&j| self.hyps[j].run_length <= self.config.window && self.hyps[j].run_length < self.steps)
            .fold(T::zero(), |acc, j| acc + w[j])
    }

    /// The most probable run length.
    pub fn map_run_length(&self) -> u64 {
        self.hyps[self.map_index()].run_length
    }

    /// The slot of the most probable hypothesis (the first of equals).
    fn map_index(&self) -> usize {
        (1..self.active).fold(0, |best, j| if self.hyps[j].log_weight > self.hyps[best].log_weight { j } else { best })
    }

    /// The mixture mean of θ (the mean of [`Self::mixture`], without the
    /// covariance).
    fn mixture_mean(&self) -> SVector<T, N> {
        let w = self.weights();
        let mut mean = SVector::<T, N>::zeros();
        for j in 0..self.active {
            mean += self.lane_mean(j) * w[j];
        }
        mean
    }

    /// Moment-matched mixture mean and covariance of θ.
    pub fn mixture(&self) -> (SVector<T, N>, SMatrix<T, N, N>) {
        let w = self.weights();
        let mean = self.mixture_mean();
        let mut cov = SMatrix::<T, N, N>::zeros();
        for j in 0..self.active {
            let d = self.lane_mean(j) - mean;
            cov += (self.lane_cov(j) * self.cov_factor(j) + d * d.transpose()) * w[j];
        }
        (mean, cov)
    }

    /// Mixture mean and covariance of the first two entries of θ (the
    /// physical block of the adaptive variants), without the full N × N
    /// mixture.
    pub fn mixture_head(&self) -> (nalgebra::Vector2<T>, nalgebra::Matrix2<T>) {
        let w = self.weights();
        let mut mean = nalgebra::Vector2::zeros();
        for j in 0..self.active {
            mean += nalgebra::Vector2::new(self.means[0][j], self.means[1][j]) * w[j];
        }
        let mut cov = nalgebra::Matrix2::zeros();
        for j in 0..self.active {
            let d = nalgebra::Vector2::new(self.means[0][j], self.means[1][j]) - mean;
            let c = nalgebra::Matrix2::new(
                self.cov_at(0, 0, j),
                self.cov_at(0, 1, j),
                self.cov_at(1, 0, j),
                self.cov_at(1, 1, j),
            );
            cov += (c * self.cov_factor(j) + d * d.transpose()) * w[j];
        }
        (mean, cov)
    }

    /// The physical read-out of the first two entries of θ (the physical
    /// block of the adaptive variants): the moment-matched mixture's means
    /// and standard deviations, and the 90% intervals of the mixture itself,
    /// each hypothesis a Student-t with `2a` degrees of freedom under an
    /// unknown noise scale ([`PhysicalEstimate::from_mixture`]).
    pub fn physical_head(&self) -> Result<PhysicalEstimate<T>> {
        self.physical_pair(0, 1)
    }

    /// [`Self::physical_head`] of the entries `first` and `second` of θ,
    /// read as `[m_p, m_p·l]` (`crate::force_space` reads `[l, m_p·l]` this
    /// way and swaps the two outputs). Both indices must be below N.
    pub(crate) fn physical_pair(&self, first: usize, second: usize) -> Result<PhysicalEstimate<T>> {
        let (i, k) = (first, second);
        let w = self.weights();
        let mut comps = [Component {
            weight: T::zero(),
            mean: nalgebra::Vector2::zeros(),
            cov: nalgebra::Matrix2::zeros(),
            dof: T::lit(f64::INFINITY),
        }; K];
        for (j, c) in comps.iter_mut().enumerate().take(self.active) {
            let f = self.cov_factor(j);
            c.weight = w[j];
            c.mean = nalgebra::Vector2::new(self.means[i][j], self.means[k][j]);
            c.cov = nalgebra::Matrix2::new(
                self.cov_at(i, i, j),
                self.cov_at(i, k, j),
                self.cov_at(k, i, j),
                self.cov_at(k, k, j),
            ) * f;
            c.dof = self.dof(self.hyps[j].scale);
        }
        PhysicalEstimate::from_mixture(&comps[..self.active])
    }

    /// The median, under the mixture over the hypotheses, of a scalar
    /// function `g` of the entries `at` of θ: each hypothesis' `g` by its
    /// delta method at its mean (`value_grad` gives `g` and its gradient
    /// there), a Student-t of `2a` degrees of freedom under an unknown noise
    /// scale, matched at its 90% quantiles as the physical read-out's
    /// ([`PhysicalEstimate::from_mixture`]). One hypothesis: `g` at its
    /// mean, bit for bit. Every index in `at` must be below N.
    pub(crate) fn mixture_median_of<const M: usize>(
        &self,
        at: [usize; M],
        value_grad: impl Fn(&[T; M]) -> (T, [T; M]),
    ) -> T {
        let w = self.weights();
        let comp = |j: usize| {
            let x = at.map(|i| self.means[i][j]);
            let (g, grad) = value_grad(&x);
            let mut var = T::zero();
            for (a, &ia) in at.iter().enumerate() {
                for (b, &ib) in at.iter().enumerate() {
                    var += grad[a] * grad[b] * self.cov_at(ia, ib, j);
                }
            }
            (w[j], g, var * self.cov_factor(j), self.dof(self.hyps[j].scale))
        };
        crate::physical::mixture_median(self.active, comp)
    }

    /// The live hypotheses: each one's run length, mean and `P` (under an
    /// unknown noise scale the covariance of θ is `E[s]·P`), in slot order.
    /// Each is copied out of the belief's interleaved storage.
    pub fn hypotheses(&self) -> impl Iterator<Item = (u64, SVector<T, N>, SMatrix<T, N, N>)> + '_ {
        (0..self.active).map(|j| (self.hyps[j].run_length, self.lane_mean(j), self.lane_cov(j)))
    }

    /// The mean of the most probable hypothesis (the first of equals),
    /// without its `P`.
    pub fn map_mean(&self) -> SVector<T, N> {
        self.lane_mean(self.map_index())
    }

    /// Removes an expected score from every live hypothesis: the mean
    /// `μ ← μ − ŝ·P·β`, with `ŝ` the hypothesis' own noise-scale estimate
    /// (`b/a` under an unknown scale, whose `P` is in its units; 1 when the
    /// noise is known or plugged in), after an update whose score
    /// `ΦᵀΣ⁻¹(y − Φθ)` has the expectation `s·β` at the true θ: the
    /// bias-compensated least squares of errors in variables
    /// (`crate::force_space::Smoothing::Compensated`). The covariances and
    /// weights are unchanged.
    ///
    /// First order holds where the rows dominate the belief and the scale is
    /// the noise's. A hypothesis whose shift would be more than
    /// [`MAX_COMPENSATION_SD`] of its own standard deviations in one step
    /// (`ŝ·βᵀPβ` > its square: a young hypothesis with the prior's `P`, or
    /// one whose scale a change has inflated, where the shift would feed the
    /// residuals that inflate the scale) gets that much, in the same
    /// direction; a shift that is not finite is not made.
    pub(crate) fn compensate_score(&mut self, beta: &SVector<T, N>) {
        let cap = T::lit(MAX_COMPENSATION_SD);
        for h in 0..self.active {
            let factor = self.prior.bias_factor(self.hyps[h].scale);
            let shift: [T; N] =
                core::array::from_fn(|i| (0..N).fold(T::zero(), |acc, j| acc + self.cov_at(i, j, h) * beta[j]));
            // The shift's size in the hypothesis' sd: (f·Pβ)ᵀ(f·P)⁻¹(f·Pβ) = f·βᵀPβ.
            let size2 = factor * shift.iter().zip(beta.iter()).fold(T::zero(), |acc, (d, b)| acc + *d * *b);
            if !(size2.finite() && size2 >= T::zero()) {
                continue;
            }
            let limit = if size2 > cap * cap { cap / size2.sqrt() } else { T::one() };
            for (i, d) in shift.into_iter().enumerate() {
                self.means[i][h] -= factor * limit * d;
            }
        }
    }

    /// The mean and `P` of the most probable hypothesis (for K = 1, the
    /// plain posterior's; under an unknown noise scale the covariance of θ
    /// is `E[s]·P`).
    pub fn map_hypothesis(&self) -> (SVector<T, N>, SMatrix<T, N, N>) {
        let j = self.map_index();
        (self.lane_mean(j), self.lane_cov(j))
    }

    /// Writes the belief over θ into `mean` (N) and `cov` (N × N,
    /// column-major): the plain posterior for K = 1, the moment-matched
    /// mixture over run lengths otherwise.
    pub fn posterior_into(&self, mean: &mut [T], cov: &mut [T]) -> Result<()> {
        if mean.len() != N {
            return Err(Error::LengthMismatch { argument: "mean", expected: N, got: mean.len() });
        }
        if cov.len() != N * N {
            return Err(Error::LengthMismatch { argument: "cov", expected: N * N, got: cov.len() });
        }
        if K == 1 {
            let (m, c) = self.map_hypothesis();
            mean.copy_from_slice(m.as_slice());
            cov.copy_from_slice(c.as_slice());
            let factor = self.cov_factor(0);
            if factor != T::one() {
                for x in cov.iter_mut() {
                    *x *= factor;
                }
            }
        } else {
            let (m, c) = self.mixture();
            mean.copy_from_slice(m.as_slice());
            cov.copy_from_slice(c.as_slice());
        }
        Ok(())
    }

    /// Replaces the belief by one hypothesis `θ ~ N(mean, cov)` (N and
    /// N × N column-major, `cov` symmetric positive definite), the
    /// noise-scale statistics at their prior, the run length the whole run;
    /// the count, settings and prior are kept. Under an unknown noise scale
    /// `cov` is the covariance of θ, as [`Self::posterior_into`] reports it.
    /// On error nothing changes.
    pub fn set_belief(&mut self, mean: &[T], cov: &[T]) -> Result<()> {
        if mean.len() != N {
            return Err(Error::LengthMismatch { argument: "mean", expected: N, got: mean.len() });
        }
        if cov.len() != N * N {
            return Err(Error::LengthMismatch { argument: "cov", expected: N * N, got: cov.len() });
        }
        let mean = SVector::<T, N>::from_column_slice(mean);
        check_all_finite(&mean, "mean")?;
        let mut cov = SMatrix::<T, N, N>::from_column_slice(cov);
        let mut scratch = cov;
        crate::posterior::check_spd(cov.as_mut_slice(), N, scratch.as_mut_slice(), "cov")?;
        let scale = self.prior.noise_model().prior_scale();
        let hyp = Hypothesis {
            mean,
            cov: cov / self.prior.cov_factor(scale),
            scale,
            run_length: self.steps,
            log_weight: T::zero(),
        };
        self.set_hypothesis(0, &hyp);
        self.active = 1;
        self.last.count = 0;
        Ok(())
    }

    /// Returns to a single hypothesis at the prior.
    pub fn reset(&mut self) {
        let hyp = Hypothesis {
            mean: *self.prior.prior_mean(),
            cov: *self.prior.prior_cov(),
            scale: self.prior.noise_model().prior_scale(),
            run_length: 0,
            log_weight: T::zero(),
        };
        self.set_hypothesis(0, &hyp);
        self.active = 1;
        self.steps = 0;
        self.since_onset = u64::MAX;
        self.armed = true;
        self.last.count = 0;
    }

    /// The 90% interval `(5%, 95%)` of each component of the last
    /// observation under the prediction that the last update made of it
    /// (`Step::prediction` is that prediction's mean and covariance): the
    /// quantiles of the mixture over the run-length hypotheses itself, each
    /// a Gaussian or, under an unknown noise scale, a Student-t matched at
    /// its 90% quantiles ([`PhysicalEstimate::from_mixture`]'s rule). With
    /// one hypothesis it is that prediction's own interval, `mean ±
    /// t₉₅(ν)·sqrt(scale)` (`mean ± 1.645·sqrt(cov)` when the noise is known).
    ///
    /// A moment-matched `mean ± 1.645·sqrt(cov)` of a mixture is wider than
    /// its 90% interval whenever improbable hypotheses predict far from the
    /// probable ones (young hypotheses that have seen few observations).
    /// `None` before the first update since the belief was built, reset,
    /// restored or set.
    pub fn prediction_interval90(&self) -> Option<[(T, T); D]> {
        let last = &self.last;
        if last.count == 0 {
            return None;
        }
        Some(core::array::from_fn(|k| {
            crate::physical::mixture_interval90(last.count, |h| {
                (last.weight[h], last.mean[k][h], last.var[k][h], last.dof[h])
            })
        }))
    }

    fn inflate(&self) -> T {
        self.prior.forgetting().recip()
    }

    /// The mixture prediction of the next observation at `(Φ, b)`, on
    /// the fastest kernel path ([`KernelPath::auto`]).
    pub fn predict(&self, phi: &SMatrix<T, D, N>, b: &SVector<T, D>) -> Result<Prediction<T, D>> {
        self.predict_on(KernelPath::auto(), phi, b)
    }

    /// [`Self::predict`] on kernel path `path` (an unsupported path runs
    /// the portable kernels).
    pub fn predict_on(&self, path: KernelPath, phi: &SMatrix<T, D, N>, b: &SVector<T, D>) -> Result<Prediction<T, D>> {
        self.predict_noise_on(path, phi, b, None)
    }

    /// [`Self::predict_on`] with this step's noise covariance `noise` in
    /// place of the prior's Σ_ε (a state-dependent noise,
    /// `docs/design.md#noise-shape`); `noise` must be finite and positive
    /// definite.
    pub fn predict_with_noise_on(
        &self,
        path: KernelPath,
        phi: &SMatrix<T, D, N>,
        b: &SVector<T, D>,
        noise: &SMatrix<T, D, D>,
    ) -> Result<Prediction<T, D>> {
        check_noise(noise)?;
        self.predict_noise_on(path, phi, b, Some(noise))
    }

    /// [`Self::predict_on`] with `noise` unchecked (`None`: the prior's
    /// Σ_ε), for a caller whose noise is positive definite by construction
    /// (the estimator's noise shape, `D Σ_ε D` with `D > 0`).
    pub(crate) fn predict_noise_on(
        &self,
        path: KernelPath,
        phi: &SMatrix<T, D, N>,
        b: &SVector<T, D>,
        noise: Option<&SMatrix<T, D, D>>,
    ) -> Result<Prediction<T, D>> {
        simd::dispatch(path, PredictOp { post: self, phi, b, noise })
    }

    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn predict_isa<I: Isa>(
        &self,
        phi: &SMatrix<T, D, N>,
        b: &SVector<T, D>,
        noise: Option<&SMatrix<T, D, D>>,
    ) -> Result<Prediction<T, D>> {
        let f = Features { phi: phi.as_slice(), b };
        kernel::check(&f)?;
        let noise = noise.unwrap_or(self.prior.noise_cov());
        let w = self.weights();
        if K == 1 {
            let (scale, q) = self.prior.time_update(self.hyps[0].scale);
            let plugged = self.prior.step_noise(scale, noise);
            let m = Moments {
                mean: self.means.as_flattened(),
                cov: self.covs.as_flattened().as_flattened(),
                inflate: self.inflate(),
                q: q_slice(q.as_ref()),
                noise: plugged.as_ref().unwrap_or(noise),
            };
            let mut c = SMatrix::<T, N, D>::zeros();
            let mut pred = kernel::predict::<I, T, D>(m, &f, c.as_mut_slice())?.0;
            pred.cov *= self.prior.pred_factor(scale);
            return Ok(pred);
        }
        // Not the update's path (`&self`): the buffers are this call's own.
        let mut step = Work::new();
        step.time_update(&self.prior, &self.hyps[..self.active], noise);
        let m = step.moments(&self.means, &self.covs, self.inflate());
        let mut c = [[[T::zero(); K]; N]; D];
        let mut preds = [Prediction::zeros(); K];
        let (_, fail) = lanes::predict::<I, T, N, K, D, _>(&m, &f, &mut c, self.active, &mut preds);
        if let Some(e) = lanes::first_error(&fail, self.active) {
            return Err(e);
        }
        for (p, scale) in preds.iter_mut().zip(&step.scales).take(self.active) {
            p.cov *= self.prior.pred_factor(*scale);
        }
        Ok(Self::moment_match(&preds[..self.active], &w[..self.active]))
    }

    fn moment_match<P: HoldsPrediction<T, D>>(preds: &[P], w: &[T]) -> Prediction<T, D> {
        if preds.len() == 1 {
            return *preds[0].prediction();
        }
        let mut mean = SVector::zeros();
        for (p, &wi) in preds.iter().zip(w) {
            mean += p.prediction().mean * wi;
        }
        let mut cov = SMatrix::zeros();
        for (p, &wi) in preds.iter().zip(w) {
            let p = p.prediction();
            let d = p.mean - mean;
            cov += (p.cov + d * d.transpose()) * wi;
        }
        Prediction { mean, cov }
    }

    /// The degrees of freedom of a prediction from time-updated statistics.
    fn dof(&self, scale: Scale<T>) -> T {
        dof_of(&self.prior, scale)
    }

    /// The alarm onset for the new `change_prob`, and the detector's
    /// bookkeeping for the next step.
    fn onset(&mut self, change_prob: T) -> bool {
        let above = change_prob > self.config.threshold;
        self.since_onset = self.since_onset.saturating_add(1);
        let fire = above && self.armed && self.since_onset > self.config.window;
        if fire {
            // One onset per excursion above the threshold.
            self.since_onset = 0;
            self.armed = false;
        } else if !above {
            self.armed = true;
        }
        // Above but within `window` steps of the previous onset: stay armed,
        // so the excursion fires once the refractory steps have passed.
        fire
    }

    /// [`Self::update`] for K = 1: one hypothesis of weight 1, so the
    /// mixture is the hypothesis, its log weight stays 0 and the evidence is
    /// its log likelihood (the general path computes the same numbers). It
    /// runs the plain posterior's kernels on the one slot, whose storage is
    /// the plain posterior's column-major layout.
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn update_single<I: Isa>(
        &mut self,
        f: &Features<'_, T, D>,
        inflate: T,
        noise: &SMatrix<T, D, D>,
        y: &SVector<T, D>,
    ) -> Result<Step<T, D>> {
        let (scale, q) = self.prior.time_update(self.hyps[0].scale);
        let qs = q_slice(q.as_ref());
        let scratch = self.scratch.as_flattened_mut().as_flattened_mut();
        let plugged = self.prior.step_noise(scale, noise);
        let noise = plugged.as_ref().unwrap_or(noise);
        let (mean, cov) = (self.means.as_flattened_mut(), self.covs.as_flattened_mut().as_flattened_mut());
        let m = Moments { mean, cov, inflate, q: qs, noise };
        let prepared = kernel::prepare::<I, T, D>(m, f, y, scratch)?;
        let (upd, new_scale) = self.prior.observe(&prepared, scale);
        if !(upd.log_likelihood.finite() && new_scale.rate.finite()) {
            return Err(kernel::UPDATE_FAILED);
        }
        kernel::commit::<I, T, D>(mean, cov, inflate, qs, scratch, &prepared.z);
        self.last.set(0, T::one(), &upd.prediction, self.dof(scale));
        self.last.count = 1;
        let h = &mut self.hyps[0];
        h.scale = new_scale;
        h.run_length = h.run_length.saturating_add(1);
        self.steps += 1;
        Ok(Step {
            prediction: upd.prediction,
            log_likelihood: upd.log_likelihood,
            change_prob: T::zero(),
            run_length: h.run_length,
            change_detected: false,
            noise_scale: self.prior.noise_scale_of(new_scale),
            dof: self.dof(scale),
        })
    }

    /// Puts the fresh hypothesis into slot `slot` for the commit: the
    /// prior's belief, its `W`, whitened innovation and process noise in
    /// the slot's lanes, so that the commit of all lanes turns it into the
    /// prior updated with this observation (the bits of `kernel::commit`
    /// on the prior).
    fn place_fresh(&mut self, slot: usize, log_weight: T, fresh: &Fresh<T, N, D>) {
        // Borrowed, not copied (a copy of the prior's P was a 9 kB memmove
        // per step at N = 34, f64).
        let (m0, p0) = (self.prior.prior_mean(), self.prior.prior_cov().as_slice());
        for (j, (mean, col)) in self.means.iter_mut().zip(&mut self.covs).enumerate() {
            mean[slot] = m0[j];
            for (x, &p) in col[j..].iter_mut().zip(&p0[N * j + j..N * (j + 1)]) {
                x[slot] = p;
            }
        }
        for (k, scratch) in self.scratch.iter_mut().enumerate() {
            for (x, &w) in scratch.iter_mut().zip(self.fresh_scratch.column(k).iter()) {
                x[slot] = w;
            }
        }
        let w = &mut self.work;
        for k in 0..D {
            w.z[k][slot] = fresh.z[k];
        }
        if let (true, Some(fq)) = (w.has_q, fresh.q.as_ref()) {
            for i in 0..N {
                w.q[i][slot] = fq[i];
            }
        }
        self.hyps[slot] = Meta { scale: fresh.scale, run_length: 0, log_weight };
    }

    /// Phase 1 of [`Self::update`] for the live hypotheses: predictions,
    /// log densities and updates into `self.work`, nothing written but the
    /// scratch and the work buffers.
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn prepare_grown<I: Isa>(
        &mut self,
        f: &Features<'_, T, D>,
        y: &SVector<T, D>,
        noise: &SMatrix<T, D, D>,
    ) -> Result<()> {
        let inflate = self.inflate();
        let (live, w) = (self.active, &mut self.work);
        w.time_update(&self.prior, &self.hyps[..live], noise);
        let m =
            LaneMoments { mean: &self.means, cov: &self.covs, inflate, q: w.has_q.then_some(&w.q), noise: &w.noise };
        let fail = lanes::prepare::<I, T, N, K, D>(&m, f, y, &mut self.scratch, live, &mut w.prepared);
        if let Some(e) = lanes::first_error(&fail, live) {
            return Err(e);
        }
        for j in 0..live {
            let (upd, new_scale) = self.prior.observe(&w.prepared[j], w.scales[j]);
            w.prepared[j].update = upd;
            w.dofs[j] = dof_of(&self.prior, w.scales[j]);
            for k in 0..D {
                w.z[k][j] = w.prepared[j].z[k];
            }
            w.observed[j] = new_scale;
        }
        Ok(())
    }

    /// Phase 2's arithmetic: the lanes `..live` absorb the observation
    /// (`W` in the scratch, `z` and Q in the work buffers).
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn commit_lanes<I: Isa>(&mut self, inflate: T, live: usize) {
        let w = &self.work;
        let q = w.has_q.then_some(&w.q);
        lanes::commit::<I, T, N, K, D>(&mut self.means, &mut self.covs, inflate, q, &self.scratch, &w.z, live);
    }

    /// The fresh hypothesis of this step, nothing written but its scratch.
    /// It starts from the prior over θ and from the current estimate of the
    /// noise scale (not from the prior's), so that a change of the plant is
    /// not mistaken for a change of the noise.
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn prepare_fresh<I: Isa>(
        &mut self,
        f: &Features<'_, T, D>,
        y: &SVector<T, D>,
        inflate: T,
        noise: &SMatrix<T, D, D>,
        w_before: &[T; K],
    ) -> Result<Fresh<T, N, D>> {
        let fresh_prior = match self.prior.noise_model() {
            NoiseModel::Known => self.prior.noise_model().prior_scale(),
            NoiseModel::Scaled { shape, .. } | NoiseModel::PlugIn { shape, .. } => {
                let point = (0..self.active).fold(T::zero(), |acc, j| acc + w_before[j] * self.hyps[j].scale.point());
                Scale { shape, rate: shape * point }
            }
        };
        let (fresh_scale, fresh_q) = self.prior.time_update(fresh_prior);
        let plugged = self.prior.step_noise(fresh_scale, noise);
        let prior = Moments {
            mean: self.prior.prior_mean().as_slice(),
            cov: self.prior.prior_cov().as_slice(),
            inflate,
            q: q_slice(fresh_q.as_ref()),
            noise: plugged.as_ref().unwrap_or(noise),
        };
        let prepared = kernel::prepare::<I, T, D>(prior, f, y, self.fresh_scratch.as_mut_slice())?;
        Ok(Fresh { scale: self.prior.observe(&prepared, fresh_scale).1, q: fresh_q, z: prepared.z })
    }

    /// Absorbs one observation `y` at features `(Φ, b)`, on the fastest
    /// kernel path ([`KernelPath::auto`]). On any error the belief is
    /// unchanged.
    pub fn update(&mut self, phi: &SMatrix<T, D, N>, b: &SVector<T, D>, y: &SVector<T, D>) -> Result<Step<T, D>> {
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
    ) -> Result<Step<T, D>> {
        self.update_noise_on(path, phi, b, y, None)
    }

    /// [`Self::update_on`] with this step's noise covariance `noise` in
    /// place of the prior's Σ_ε (a state-dependent noise,
    /// `docs/design.md#noise-shape`); `noise` must be finite and positive
    /// definite. On any error the belief is unchanged.
    pub fn update_with_noise_on(
        &mut self,
        path: KernelPath,
        phi: &SMatrix<T, D, N>,
        b: &SVector<T, D>,
        y: &SVector<T, D>,
        noise: &SMatrix<T, D, D>,
    ) -> Result<Step<T, D>> {
        check_noise(noise)?;
        self.update_noise_on(path, phi, b, y, Some(noise))
    }

    /// [`Self::update_on`] with `noise` unchecked (`None`: the prior's
    /// Σ_ε), for a caller whose noise is positive definite by construction
    /// (the estimator's noise shape, `D Σ_ε D` with `D > 0`).
    pub(crate) fn update_noise_on(
        &mut self,
        path: KernelPath,
        phi: &SMatrix<T, D, N>,
        b: &SVector<T, D>,
        y: &SVector<T, D>,
        noise: Option<&SMatrix<T, D, D>>,
    ) -> Result<Step<T, D>> {
        simd::dispatch(path, UpdateOp { post: self, phi, b, y, noise })
    }

    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn update_isa<I: Isa>(
        &mut self,
        phi: &SMatrix<T, D, N>,
        b: &SVector<T, D>,
        y: &SVector<T, D>,
        noise: Option<&SMatrix<T, D, D>>,
    ) -> Result<Step<T, D>> {
        let f = Features { phi: phi.as_slice(), b };
        kernel::check(&f)?;
        check_all_finite(y, "y")?;
        let inflate = self.inflate();
        let noise = *noise.unwrap_or(self.prior.noise_cov());
        if K == 1 {
            return self.update_single::<I>(&f, inflate, &noise, y);
        }
        let (w_before, old_norm) = self.weights_and_norm();
        // Phase 1, nothing written but the scratch: every hypothesis'
        // prediction and update.
        self.prepare_grown::<I>(&f, y, &noise)?;
        let dof = self.work.dofs[self.map_index()];
        let prediction = Self::moment_match(&self.work.prepared[..self.active], &w_before[..self.active]);
        let log_w: [T; K] = core::array::from_fn(|j| self.hyps[j].log_weight);
        let ll: [T; K] = core::array::from_fn(|j| self.work.prepared[j].update.log_likelihood);
        let joint = |j: usize| ll[j] + log_w[j];
        let evidence = log_sum_exp((0..self.active).map(joint));
        let log_likelihood = evidence - old_norm;
        if !(log_likelihood.finite() && self.work.observed[..self.active].iter().all(|s| s.rate.finite())) {
            return Err(Error::NumericalFailure { during: "run-length update" });
        }
        let record = |last: &mut LastPrediction<T, K, D>, work: &Work<T, N, K, D>, active: usize| {
            for j in 0..active {
                last.set(j, w_before[j], &work.prepared[j].update.prediction, work.dofs[j]);
            }
            last.count = active;
        };
        // The very first observation: a change before any data is the same
        // hypothesis as no change, so no second one is spawned.
        if self.steps == 0 {
            self.steps += 1;
            self.commit_lanes::<I>(inflate, 1);
            record(&mut self.last, &self.work, self.active);
            let h = &mut self.hyps[0];
            h.scale = self.work.observed[0];
            h.run_length = h.run_length.saturating_add(1);
            let w = self.weights();
            let change_prob = self.change_prob_with(&w);
            let change_detected = self.onset(change_prob);
            return Ok(Step {
                prediction,
                log_likelihood,
                change_prob,
                run_length: self.hyps[0].run_length,
                change_detected,
                noise_scale: self.noise_scale_with(&w),
                dof,
            });
        }
        let fresh = self.prepare_fresh::<I>(&f, y, inflate, &noise, &w_before)?;
        let log_h = self.config.hazard.ln();
        let log_1mh = (T::one() - self.config.hazard).ln();
        let mut grown = [T::zero(); K];
        for (j, g) in grown.iter_mut().enumerate().take(self.active) {
            *g = log_1mh + joint(j);
        }
        let fresh_weight = log_h + evidence;
        if !(fresh_weight.finite() && fresh.scale.rate.finite() && grown[..self.active].iter().all(|x| x.finite())) {
            return Err(Error::NumericalFailure { during: "run-length update" });
        }
        // Phase 2: commit. The fresh hypothesis takes a free slot, or the
        // slot of the least probable grown one (which is then not updated).
        record(&mut self.last, &self.work, self.active);
        self.steps += 1;
        for j in 0..self.active {
            let h = &mut self.hyps[j];
            h.scale = self.work.observed[j];
            h.run_length = h.run_length.saturating_add(1);
            h.log_weight = grown[j];
        }
        let slot = if self.active < K {
            self.active += 1;
            self.active - 1
        } else {
            (1..K).fold(0, |best, j| if grown[j] < grown[best] { j } else { best })
        };
        self.place_fresh(slot, fresh_weight, &fresh);
        self.commit_lanes::<I>(inflate, self.active);
        // Renormalize in log space so the weights cannot drift to ±∞; the
        // same pass gives the normalized weights.
        let (w, norm) = self.weights_and_norm();
        for h in &mut self.hyps[..self.active] {
            h.log_weight -= norm;
        }
        let change_prob = self.change_prob_with(&w);
        let change_detected = self.onset(change_prob);
        Ok(Step {
            prediction,
            log_likelihood,
            change_prob,
            run_length: self.map_run_length(),
            change_detected,
            noise_scale: self.noise_scale_with(&w),
            dof,
        })
    }
}

/// Refuses a per-step noise covariance that is not finite or not
/// positive definite.
fn check_noise<T: Real, const D: usize>(noise: &SMatrix<T, D, D>) -> Result<()> {
    check_all_finite(noise, "noise")?;
    kernel::cholesky(noise).map(|_| ()).ok_or(Error::NotPositiveDefinite { matrix: "noise" })
}

/// [`RunLengthPosterior::update_on`] as a [`Kernel`].
struct UpdateOp<'a, T: Real, const N: usize, const K: usize, const D: usize> {
    post: &'a mut RunLengthPosterior<T, N, K, D>,
    phi: &'a SMatrix<T, D, N>,
    b: &'a SVector<T, D>,
    y: &'a SVector<T, D>,
    /// This step's noise covariance; `None`: the prior's Σ_ε.
    noise: Option<&'a SMatrix<T, D, D>>,
}

impl<T: Real, const N: usize, const K: usize, const D: usize> Kernel for UpdateOp<'_, T, N, K, D> {
    type Output = Result<Step<T, D>>;
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn run<I: Isa>(self) -> Self::Output {
        self.post.update_isa::<I>(self.phi, self.b, self.y, self.noise)
    }
}

/// [`RunLengthPosterior::predict_on`] as a [`Kernel`].
struct PredictOp<'a, T: Real, const N: usize, const K: usize, const D: usize> {
    post: &'a RunLengthPosterior<T, N, K, D>,
    phi: &'a SMatrix<T, D, N>,
    b: &'a SVector<T, D>,
    noise: Option<&'a SMatrix<T, D, D>>,
}

impl<T: Real, const N: usize, const K: usize, const D: usize> Kernel for PredictOp<'_, T, N, K, D> {
    type Output = Result<Prediction<T, D>>;
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn run<I: Isa>(self) -> Self::Output {
        self.post.predict_isa::<I>(self.phi, self.b, self.noise)
    }
}

/// The degrees of freedom of a prediction from time-updated statistics.
fn dof_of<T: Real, const N: usize, const D: usize>(prior: &Posterior<T, N, D>, scale: Scale<T>) -> T {
    match prior.noise_model() {
        NoiseModel::Known => T::lit(f64::INFINITY),
        NoiseModel::Scaled { .. } | NoiseModel::PlugIn { .. } => T::lit(2.0) * scale.shape,
    }
}

/// The buffers of a K > 1 update, as lanes where the kernels read them. Not
/// part of the state: a step writes each entry of the live hypotheses
/// before it reads it (the lanes after `active` hold numbers of no
/// meaning). They live in the posterior, not on the stack, so that no step
/// returns them by value: at K = 32 moving such results (`memmove`) was
/// 3.7% of the step.
#[derive(Debug, Clone, Copy)]
struct Work<T: Real, const N: usize, const K: usize, const D: usize> {
    /// Each hypothesis' time-updated statistics.
    scales: [Scale<T>; K],
    /// The diagonal of Q in the belief's units, `q[i][h]`, if `has_q`.
    q: [Lanes<T, K>; N],
    has_q: bool,
    /// Each hypothesis' noise covariance, `noise[k][l][h]` (every lane).
    noise: [[Lanes<T, K>; D]; D],
    /// Each hypothesis' prepared update; after `observe` its `update` is the
    /// one under the hypothesis' own likelihood (Student-t or Gaussian).
    prepared: [kernel::Prepared<T, D>; K],
    /// Each prediction's degrees of freedom.
    dofs: [T; K],
    /// The whitened innovations, `z[k][h]`, for the commit.
    z: [Lanes<T, K>; D],
    /// Each hypothesis' statistics after this observation.
    observed: [Scale<T>; K],
}

impl<T: Real, const N: usize, const K: usize, const D: usize> Work<T, N, K, D> {
    fn new() -> Self {
        let zero = Scale { shape: T::one(), rate: T::one() };
        Self {
            scales: [zero; K],
            q: [[T::zero(); K]; N],
            has_q: false,
            noise: [[[T::zero(); K]; D]; D],
            prepared: [kernel::Prepared::zeros(); K],
            dofs: [T::zero(); K],
            z: [[T::zero(); K]; D],
            observed: [zero; K],
        }
    }

    /// The time update of the live hypotheses `hyps`: their statistics,
    /// their process noise in the belief's units and their noise
    /// covariances (every lane's starts as `noise`, so that the lanes after
    /// the live ones stay well conditioned; the dead lanes of Q are 0).
    fn time_update(&mut self, prior: &Posterior<T, N, D>, hyps: &[Meta<T>], noise: &SMatrix<T, D, D>) {
        self.noise = core::array::from_fn(|k| core::array::from_fn(|l| [noise[(k, l)]; K]));
        self.has_q = false;
        for (j, h) in hyps.iter().enumerate() {
            let (scale, q) = prior.time_update(h.scale);
            self.scales[j] = scale;
            if let Some(q) = q {
                if !self.has_q {
                    self.q = [[T::zero(); K]; N];
                    self.has_q = true;
                }
                for i in 0..N {
                    self.q[i][j] = q[i];
                }
            }
            if let Some(plugged) = prior.step_noise(scale, noise) {
                for k in 0..D {
                    for l in 0..D {
                        self.noise[k][l][j] = plugged[(k, l)];
                    }
                }
            }
        }
    }

    /// The lanes' moments for the kernels: the beliefs `mean`, `cov` after
    /// this time update and the inflation `1/λ`.
    fn moments<'a>(
        &'a self,
        mean: &'a [Lanes<T, K>; N],
        cov: &'a [[Lanes<T, K>; N]; N],
        inflate: T,
    ) -> LaneMoments<'a, T, N, K, D> {
        LaneMoments { mean, cov, inflate, q: self.has_q.then_some(&self.q), noise: &self.noise }
    }
}

/// The fresh hypothesis of a step, decided before anything is written.
struct Fresh<T: Real, const N: usize, const D: usize> {
    scale: Scale<T>,
    q: Option<SVector<T, N>>,
    z: SVector<T, D>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::excitation::Rng;
    use nalgebra::{Matrix4, Vector4};

    const N: usize = 3;

    fn prior() -> Posterior<f64, N> {
        Posterior::new(SVector::zeros(), SMatrix::identity(), Matrix4::identity() * 0.01).unwrap()
    }

    /// A linear-Gaussian stream whose θ jumps at the given steps.
    fn stream(
        seed: u64,
        n: usize,
        jumps: &[usize],
        jump: f64,
    ) -> Vec<(SMatrix<f64, 4, N>, Vector4<f64>, Vector4<f64>)> {
        stream_with_noise(seed, n, jumps, jump, 1.0)
    }

    /// [`stream`] with noise `noise_scale` times the stated Σ_ε (0.01·I).
    fn stream_with_noise(
        seed: u64,
        n: usize,
        jumps: &[usize],
        jump: f64,
        noise_scale: f64,
    ) -> Vec<(SMatrix<f64, 4, N>, Vector4<f64>, Vector4<f64>)> {
        let mut rng = Rng::new(seed);
        let mut theta: SVector<f64, N> = SVector::from_fn(|_, _| rng.normal());
        let sigma = 0.1 * noise_scale.sqrt();
        (0..n)
            .map(|t| {
                if jumps.contains(&t) {
                    theta += SVector::from_fn(|_, _| jump * rng.normal());
                }
                let phi: SMatrix<f64, 4, N> = SMatrix::from_fn(|_, _| rng.normal());
                let b = Vector4::from_fn(|_, _| rng.normal());
                let y = phi * theta + b + Vector4::from_fn(|_, _| sigma * rng.normal());
                (phi, b, y)
            })
            .collect()
    }

    /// On every kernel path this CPU supports.
    #[test]
    fn one_hypothesis_is_the_plain_posterior_bit_for_bit() {
        for path in KernelPath::supported() {
            let mut plain = prior().with_forgetting(0.98).unwrap();
            let mut rl = RunLengthPosterior::<f64, N, 1>::new(plain, ChangeConfig::default()).unwrap();
            for (phi, b, y) in stream(1, 200, &[100], 3.0) {
                let a = plain.update_on(path, &phi, &b, &y).unwrap();
                let c = rl.update_on(path, &phi, &b, &y).unwrap();
                assert_eq!(a.prediction, c.prediction, "{path}");
                assert_eq!(a.log_likelihood.to_bits(), c.log_likelihood.to_bits(), "{path}");
                assert!(!c.change_detected);
            }
            let (m, c) = rl.map_hypothesis();
            assert_eq!(m, *plain.mean(), "{path}");
            assert_eq!(c, *plain.cov(), "{path}");
        }
    }

    /// Every live hypothesis of a K-slot belief (stored interleaved, updated
    /// by `posterior::lanes`) against the plain posterior updated with the
    /// observations since its changepoint, bit for bit: mean, `P`, and the
    /// prediction each makes of the next observation.
    fn hypotheses_are_plain_posteriors<const M: usize, const K: usize>(
        path: KernelPath,
        noise_model: NoiseModel<f64>,
        q: f64,
        forgetting: f64,
    ) {
        let mut rng = Rng::new(11 + M as u64);
        let mut prior_cov = SMatrix::<f64, M, M>::from_fn(|_, _| 0.3 * rng.normal());
        prior_cov = prior_cov * prior_cov.transpose() + SMatrix::identity();
        let noise = SMatrix::<f64, 4, 4>::from_fn(|i, j| if i == j { 0.01 } else { 0.002 });
        let mut plain = Posterior::new(SVector::from_fn(|_, _| rng.normal()), prior_cov, noise)
            .unwrap()
            .with_forgetting(forgetting)
            .unwrap()
            .with_noise_model(noise_model)
            .unwrap();
        plain.set_process_noise(SVector::repeat(q)).unwrap();
        let mut rl = RunLengthPosterior::<f64, M, K>::new(plain, ChangeConfig::default()).unwrap();
        let mut theta = SVector::<f64, M>::from_fn(|_, _| rng.normal());
        // Under an unknown scale a fresh hypothesis' statistics start from
        // the mixture's estimate; they reach μ and P only through Q/ŝ, so
        // that case runs without Q.
        assert!(noise_model == NoiseModel::Known || q == 0.0);
        let mut data = Vec::new();
        for t in 0..3 * K + 5 {
            if t % 7 == 6 {
                theta += SVector::from_fn(|_, _| 2.0 * rng.normal());
            }
            let phi = SMatrix::<f64, 4, M>::from_fn(|_, _| rng.normal());
            let b = Vector4::from_fn(|_, _| rng.normal());
            let y = phi * theta + b + Vector4::from_fn(|_, _| 0.1 * rng.normal());
            data.push((phi, b, y));
            rl.update_on(path, &phi, &b, &y).unwrap();
            let next = SMatrix::<f64, 4, M>::from_fn(|_, _| rng.normal());
            let mut seen = 0;
            for (j, (run_length, mean, cov)) in rl.hypotheses().enumerate() {
                // The hypothesis of no change has seen every observation;
                // one started at a change has seen run_length + 1.
                let n = if run_length == rl.steps() { data.len() } else { run_length as usize + 1 };
                let mut reference = plain;
                for (phi, b, y) in &data[data.len() - n..] {
                    reference.update_on(path, phi, b, y).unwrap();
                }
                let what = format!("{path}, K = {K}, M = {M}, step {t}, slot {j}, run length {run_length}");
                assert_eq!(mean, *reference.mean(), "{what}");
                assert_eq!(cov, *reference.cov(), "{what}");
                if noise_model == NoiseModel::Known {
                    let a = reference.predict_on(path, &next, &b).unwrap();
                    let single = {
                        let mut one = RunLengthPosterior::<f64, M, 1>::new(plain, ChangeConfig::default()).unwrap();
                        one.set_belief(mean.as_slice(), cov.as_slice()).unwrap();
                        one.predict_on(path, &next, &b).unwrap()
                    };
                    assert_eq!(a, single, "{what}");
                }
                seen += 1;
            }
            assert_eq!(seen, rl.active());
        }
        // The K-slot prediction (the lanes' `predict`) stays finite.
        assert!(rl.predict_on(path, &data[0].0, &data[0].1).unwrap().cov.iter().all(|x| x.is_finite()));
    }

    /// On every kernel path, at block sizes that divide K differently (K = 4,
    /// 5, 6, 16, 32 against blocks of 1 to 16 lanes), with forgetting, process
    /// noise and a non-diagonal Σ_ε, and under an unknown noise scale.
    #[test]
    fn interleaved_hypotheses_are_the_plain_posterior_bit_for_bit() {
        for path in KernelPath::supported() {
            hypotheses_are_plain_posteriors::<3, 4>(path, NoiseModel::Known, 0.0, 1.0);
            hypotheses_are_plain_posteriors::<7, 6>(path, NoiseModel::Known, 1e-3, 0.98);
            hypotheses_are_plain_posteriors::<9, 16>(path, NoiseModel::Known, 1e-3, 0.99);
            hypotheses_are_plain_posteriors::<5, 32>(path, NoiseModel::Known, 0.0, 0.97);
            hypotheses_are_plain_posteriors::<6, 16>(path, NoiseModel::scaled(), 0.0, 1.0);
            // An odd K: blocks of one lane (`lanes::per_block!`'s last arm).
            hypotheses_are_plain_posteriors::<4, 5>(path, NoiseModel::Known, 1e-3, 0.99);
        }
    }

    /// `Φ(x)` by Simpson's rule on `φ` (independent of the crate's
    /// polynomial fit; error below 1e-12 for |x| ≤ 10).
    fn normal_cdf_by_quadrature(x: f64) -> f64 {
        let (n, h) = (4000, x / 4000.0);
        let phi = |t: f64| (-0.5 * t * t).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let inner: f64 = (1..n).map(|i| if i % 2 == 1 { 4.0 } else { 2.0 } * phi(f64::from(i) * h)).sum();
        0.5 + h / 3.0 * (phi(0.0) + inner + phi(x))
    }

    /// With the noise known every hypothesis predicts `N(Φμ_h + b, ΦP_hΦᵀ + Σ_ε)`:
    /// the reported interval's ends are the 5% and 95% points of the mixture
    /// of those under the weights before the observation, computed here
    /// from the hypotheses directly. Around a jump, where young hypotheses
    /// carry weight, it is also narrower than the moment-matched
    /// `mean ± 1.645·sqrt(cov)`.
    #[test]
    fn prediction_interval_is_the_mixtures_own_quantiles() {
        let mut rl = RunLengthPosterior::<f64, N, 8>::new(prior(), ChangeConfig::default()).unwrap();
        assert!(rl.prediction_interval90().is_none());
        let (mut checked, mut narrower) = (0, 0);
        for (t, (phi, b, y)) in stream(3, 120, &[60], 3.0).into_iter().enumerate() {
            let w = rl.weights();
            let preds: Vec<(f64, Vector4<f64>, Matrix4<f64>)> = rl
                .hypotheses()
                .enumerate()
                .map(|(h, (_, mean, cov))| (w[h], phi * mean + b, phi * cov * phi.transpose() + prior().noise_cov()))
                .collect();
            let step = rl.update(&phi, &b, &y).unwrap();
            let interval = rl.prediction_interval90().unwrap();
            for (k, &(lo, hi)) in interval.iter().enumerate() {
                let cdf = |x: f64| -> f64 {
                    preds.iter().map(|(wh, m, c)| wh * normal_cdf_by_quadrature((x - m[k]) / c[(k, k)].sqrt())).sum()
                };
                assert!((cdf(lo) - 0.05).abs() < 1e-6 && (cdf(hi) - 0.95).abs() < 1e-6, "step {t}, row {k}: {lo} {hi}");
                let half = crate::physical::Z90 * step.prediction.cov[(k, k)].sqrt();
                let m = step.prediction.mean[k];
                narrower +=
                    usize::from(preds.len() > 1 && hi - lo < 2.0 * half - 1e-9 && lo > m - half && hi < m + half);
                checked += 1;
            }
        }
        assert_eq!(checked, 480);
        assert!(narrower > 20, "narrower than the moment-matched interval in {narrower} rows");
        rl.reset();
        assert!(rl.prediction_interval90().is_none());
    }

    /// One hypothesis under an unknown noise scale: the Student-t's own
    /// quantiles, `mean ± t₉₅(ν)·sqrt(cov·(ν−2)/ν)`, from the step's
    /// prediction and degrees of freedom; a new belief has none.
    #[test]
    fn one_hypothesis_interval_is_its_student_t_quantile() {
        let mut rl = RunLengthPosterior::<f64, N, 1>::new(
            prior().with_noise_model(NoiseModel::scaled()).unwrap(),
            ChangeConfig::default(),
        )
        .unwrap();
        for (phi, b, y) in stream_with_noise(4, 40, &[], 0.0, 9.0) {
            let step = rl.update(&phi, &b, &y).unwrap();
            assert!(step.dof.is_finite() && step.dof > 2.0);
            for (k, (lo, hi)) in rl.prediction_interval90().unwrap().into_iter().enumerate() {
                let half = crate::physical::t_quantile95(step.dof)
                    * (step.prediction.cov[(k, k)] * (step.dof - 2.0) / step.dof).sqrt();
                let m = step.prediction.mean[k];
                assert!((lo - (m - half)).abs() < 1e-12 * half && (hi - (m + half)).abs() < 1e-12 * half);
            }
        }
        let (mean, cov) = (SVector::<f64, N>::zeros(), SMatrix::<f64, N, N>::identity());
        rl.set_belief(mean.as_slice(), cov.as_slice()).unwrap();
        assert!(rl.prediction_interval90().is_none());
    }

    #[test]
    fn hypotheses_stay_bounded_and_weights_normalized() {
        let mut rl = RunLengthPosterior::<f64, N, 4>::new(prior(), ChangeConfig::default()).unwrap();
        for (k, (phi, b, y)) in stream(2, 500, &[], 0.0).into_iter().enumerate() {
            rl.update(&phi, &b, &y).unwrap();
            assert_eq!(rl.active(), (k + 1).min(4));
            let total: f64 = rl.weights()[..rl.active()].iter().sum();
            assert!((total - 1.0).abs() < 1e-12);
        }
        // The fresh hypothesis always survives pruning: r = 0 is present.
        assert!(rl.hyps[..rl.active()].iter().any(|h| h.run_length == 0));
    }

    #[test]
    fn detects_a_jump_quickly() {
        let mut delays = Vec::new();
        for seed in 0..50 {
            let mut rl = RunLengthPosterior::<f64, N, 8>::new(prior(), ChangeConfig::default()).unwrap();
            let data = stream(100 + seed, 120, &[60], 2.0);
            let mut delay = None;
            for (t, (phi, b, y)) in data.iter().enumerate() {
                let s = rl.update(phi, b, y).unwrap();
                if t >= 60 && s.change_detected && delay.is_none() {
                    delay = Some(t - 60);
                }
            }
            delays.push(delay.unwrap_or(1000));
        }
        delays.sort_unstable();
        assert!(delays[25] <= 3, "median detection delay {} steps", delays[25]);
    }

    #[test]
    fn no_false_alarm_at_the_start_of_a_stationary_stream() {
        let mut alarms = 0;
        let mut steps = 0;
        for seed in 0..20 {
            let mut rl = RunLengthPosterior::<f64, N, 8>::new(prior(), ChangeConfig::default()).unwrap();
            for (phi, b, y) in stream(500 + seed, 300, &[], 0.0) {
                alarms += usize::from(rl.update(&phi, &b, &y).unwrap().change_detected);
                steps += 1;
            }
        }
        assert!(alarms * 1000 < steps, "{alarms} false alarms in {steps} steps");
    }

    #[test]
    #[allow(clippy::float_cmp)] // bit for bit on purpose
    fn one_hypothesis_is_the_plain_posterior_under_an_unknown_noise_scale() {
        for path in KernelPath::supported() {
            one_hypothesis_under_an_unknown_noise_scale_on(path);
        }
    }

    #[allow(clippy::float_cmp)] // bit for bit on purpose
    fn one_hypothesis_under_an_unknown_noise_scale_on(path: KernelPath) {
        let q = SVector::from_element(1e-4);
        let mut plain = prior()
            .with_noise_model(NoiseModel::scaled())
            .unwrap()
            .with_process_noise(q)
            .unwrap()
            .with_forgetting(0.99)
            .unwrap();
        let mut rl = RunLengthPosterior::<f64, N, 1>::new(plain, ChangeConfig::default()).unwrap();
        for (phi, b, y) in stream_with_noise(3, 200, &[100], 2.0, 25.0) {
            let a = plain.update_on(path, &phi, &b, &y).unwrap();
            let c = rl.update_on(path, &phi, &b, &y).unwrap();
            assert_eq!(a.prediction, c.prediction);
            assert_eq!(a.log_likelihood.to_bits(), c.log_likelihood.to_bits());
            assert_eq!(c.noise_scale, plain.scale().mean());
            assert!((c.dof - 2.0 * (plain.scale().shape - 2.0)).abs() < 1e-12, "dof {}", c.dof);
        }
        assert_eq!(rl.map_hypothesis().0, *plain.mean());
    }

    /// Alarm onsets per 1000 steps on stationary streams whose noise is 25×
    /// what Σ_ε states, and detection delays of jumps in the same noise.
    fn alarms_under_misstated_noise(noise_model: NoiseModel<f64>) -> (f64, usize) {
        let config = ChangeConfig::default();
        let mut onsets = 0;
        let mut steps = 0;
        for seed in 0..10 {
            let prior = prior().with_noise_model(noise_model).unwrap();
            let mut rl = RunLengthPosterior::<f64, N, 8>::new(prior, config).unwrap();
            for (phi, b, y) in stream_with_noise(700 + seed, 300, &[], 2.0, 25.0) {
                onsets += usize::from(rl.update(&phi, &b, &y).unwrap().change_detected);
                steps += 1;
            }
        }
        let mut delays = Vec::new();
        for seed in 0..20 {
            let prior = prior().with_noise_model(noise_model).unwrap();
            let mut rl = RunLengthPosterior::<f64, N, 8>::new(prior, config).unwrap();
            let delay = stream_with_noise(800 + seed, 140, &[80], 2.0, 25.0)
                .iter()
                .enumerate()
                .find(|(t, (phi, b, y))| rl.update(phi, b, y).unwrap().change_detected && *t >= 80)
                .map_or(1000, |(t, _)| t - 80);
            delays.push(delay);
        }
        delays.sort_unstable();
        (1000.0 * onsets as f64 / f64::from(steps), delays[10])
    }

    #[test]
    fn an_unknown_noise_scale_keeps_the_detector_quiet_when_the_noise_is_misstated() {
        let (known, _) = alarms_under_misstated_noise(NoiseModel::Known);
        let (scaled, delay) = alarms_under_misstated_noise(NoiseModel::scaled());
        eprintln!(
            "onsets / 1000 steps with 25x the stated noise: known {known:.1}, scaled {scaled:.1}; median delay {delay}"
        );
        assert!(known > 50.0, "the misstated Gaussian should alarm often: {known}");
        assert!(scaled < 5.0, "the scaled model should stay quiet: {scaled}");
        assert!(delay <= 5, "and still find the jumps: median delay {delay}");
    }

    #[test]
    fn an_excursion_within_the_refractory_gap_fires_when_the_gap_is_reached() {
        let mut rl = RunLengthPosterior::<f64, N, 4>::new(prior(), ChangeConfig::default()).unwrap();
        // window 3, threshold 0.9: onsets at least 4 steps apart, one per
        // excursion above the threshold.
        let probs = [0.95, 0.1, 0.95, 0.95, 0.95, 0.95, 0.1, 0.1, 0.1, 0.1, 0.95, 0.1, 0.95];
        let fired: Vec<usize> = probs.iter().enumerate().filter(|&(_, &p)| rl.onset(p)).map(|(t, _)| t).collect();
        assert_eq!(fired, [0, 4, 10]);
    }

    #[test]
    fn change_detected_marks_onsets_only() {
        let config = ChangeConfig::default();
        let mut rl = RunLengthPosterior::<f64, N, 8>::new(prior(), config).unwrap();
        let (mut onsets, mut above_steps, mut rising_edges, mut was_above) = (0, 0, 0, false);
        let mut last_onset: Option<usize> = None;
        for (t, (phi, b, y)) in stream(41, 600, &[100, 250, 400], 3.0).iter().enumerate() {
            let s = rl.update(phi, b, y).unwrap();
            let above = s.change_prob > config.threshold;
            above_steps += usize::from(above);
            rising_edges += usize::from(above && !was_above);
            was_above = above;
            if s.change_detected {
                assert!(above, "an onset is above the threshold");
                assert!(last_onset.is_none_or(|l| t - l > 3), "onsets at {last_onset:?} and {t}");
                onsets += 1;
                last_onset = Some(t);
            }
        }
        assert!(onsets >= 3, "every jump is found: {onsets} onsets");
        assert!(onsets <= rising_edges, "{onsets} onsets for {rising_edges} crossings");
        assert!(above_steps > onsets, "the signal stays above for several steps ({above_steps}), the alarm does not");
    }

    #[test]
    fn refused_input_leaves_the_belief_unchanged() {
        let mut rl = RunLengthPosterior::<f64, N, 4>::new(prior(), ChangeConfig::default()).unwrap();
        let data = stream(3, 5, &[], 0.0);
        for (phi, b, y) in &data {
            rl.update(phi, b, y).unwrap();
        }
        let before = rl;
        let (phi, b, y) = data[0];
        assert!(rl.update(&(phi * f64::NAN), &b, &y).is_err());
        assert!(rl.update(&phi, &b, &(y * f64::INFINITY)).is_err());
        assert!(rl.update(&(phi * 1e300), &b, &y).is_err());
        assert_eq!(rl, before);
        assert!(
            RunLengthPosterior::<f64, N, 4>::new(prior(), ChangeConfig { hazard: 0.0, ..ChangeConfig::default() })
                .is_err()
        );
        assert!(
            RunLengthPosterior::<f64, N, 4>::new(prior(), ChangeConfig { threshold: 2.0, ..ChangeConfig::default() })
                .is_err()
        );
    }
}

/// `Deserialize` for [`RunLengthPosterior`], by hand: the K hypotheses are
/// decoded one at a time straight into the belief being built. A derived
/// impl holds all K as a value, several times over on the way up, which
/// took 2 MB of stack for K = 16 in f64 (4 MB in a debug build).
#[cfg(feature = "serde")]
mod persist {
    use core::fmt;
    use core::marker::PhantomData;

    use serde::de::{self, DeserializeSeed, Deserializer, MapAccess, SeqAccess, Visitor};
    use serde::ser::{Serialize, SerializeStruct, SerializeTuple, Serializer};

    use super::{Hypothesis, RunLengthPosterior};
    use crate::Real;

    const FIELDS: &[&str] = &["prior", "config", "hyps", "active", "steps", "since_onset", "armed"];

    /// The fields in the order of [`FIELDS`].
    #[derive(serde::Deserialize, Clone, Copy)]
    #[serde(field_identifier, rename_all = "snake_case")]
    enum Field {
        Prior,
        Config,
        Hyps,
        Active,
        Steps,
        SinceOnset,
        Armed,
    }

    /// Writes the K slots into the belief in place, one hypothesis at a
    /// time.
    struct Slots<'a, T: Real, const N: usize, const K: usize, const D: usize>(&'a mut RunLengthPosterior<T, N, K, D>);

    impl<'de, T: Real, const N: usize, const K: usize, const D: usize> DeserializeSeed<'de> for Slots<'_, T, N, K, D> {
        type Value = ();
        fn deserialize<De: Deserializer<'de>>(self, d: De) -> Result<(), De::Error> {
            d.deserialize_tuple(K, self)
        }
    }

    impl<'de, T: Real, const N: usize, const K: usize, const D: usize> Visitor<'de> for Slots<'_, T, N, K, D> {
        type Value = ();
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "{K} hypotheses")
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
            for i in 0..K {
                let h: Hypothesis<T, N> =
                    seq.next_element()?.ok_or_else(|| de::Error::invalid_length(i, &"K hypotheses"))?;
                // Every slot as it was encoded, live or not (an update never
                // leaves a slot that breaks these rules): the storage keeps
                // only the lower triangle for K > 1, so the check of the
                // live slots after `active` is known would not see the
                // upper one.
                crate::posterior::check_belief(
                    h.mean.as_slice(),
                    h.cov.as_slice(),
                    "a hypothesis' mean and covariance",
                )
                .map_err(de::Error::custom)?;
                self.0.set_hypothesis(i, &h);
            }
            if seq.next_element::<de::IgnoredAny>()?.is_some() {
                return Err(de::Error::invalid_length(K + 1, &"K hypotheses"));
            }
            Ok(())
        }
    }

    struct BeliefVisitor<T, const N: usize, const K: usize, const D: usize>(PhantomData<T>);

    fn field<'de, A: SeqAccess<'de>, X: serde::Deserialize<'de>>(seq: &mut A, i: usize) -> Result<X, A::Error> {
        seq.next_element()?.ok_or_else(|| de::Error::invalid_length(i, &"a run-length belief"))
    }

    fn start<T: Real, const N: usize, const K: usize, const D: usize, E: de::Error>(
        prior: crate::posterior::Posterior<T, N, D>,
        config: super::ChangeConfig<T>,
    ) -> Result<RunLengthPosterior<T, N, K, D>, E> {
        RunLengthPosterior::new(prior, config).map_err(E::custom)
    }

    fn finish<T: Real, const N: usize, const K: usize, const D: usize, E: de::Error>(
        mut out: RunLengthPosterior<T, N, K, D>,
    ) -> Result<RunLengthPosterior<T, N, K, D>, E> {
        out.check_state().map_err(E::custom)?;
        Ok(out)
    }

    impl<'de, T: Real, const N: usize, const K: usize, const D: usize> Visitor<'de> for BeliefVisitor<T, N, K, D> {
        type Value = RunLengthPosterior<T, N, K, D>;
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("a run-length belief")
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
            let prior = field(&mut seq, 0)?;
            let config = field(&mut seq, 1)?;
            let mut out = start(prior, config)?;
            seq.next_element_seed(Slots(&mut out))?
                .ok_or_else(|| de::Error::invalid_length(2, &"a run-length belief"))?;
            out.active = field(&mut seq, 3)?;
            out.steps = field(&mut seq, 4)?;
            out.since_onset = field(&mut seq, 5)?;
            out.armed = field(&mut seq, 6)?;
            finish(out)
        }

        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
            // Keys may come in any order (a JSON value sorts them), so the
            // belief is built first from a placeholder prior that `prior`
            // and `config` then replace.
            let placeholder = || {
                let prior = crate::posterior::Posterior::new(
                    nalgebra::SVector::zeros(),
                    nalgebra::SMatrix::identity(),
                    nalgebra::SMatrix::identity(),
                );
                prior.and_then(|p| RunLengthPosterior::new(p, super::ChangeConfig::default()))
            };
            let mut out = placeholder().map_err(de::Error::custom)?;
            let mut seen = [false; 7];
            while let Some(key) = map.next_key::<Field>()? {
                let i = key as usize;
                if seen[i] {
                    return Err(de::Error::custom(format_args!("duplicate field `{}`", FIELDS[i])));
                }
                seen[i] = true;
                match key {
                    Field::Prior => out.prior = map.next_value()?,
                    Field::Config => out.config = map.next_value()?,
                    Field::Hyps => map.next_value_seed(Slots(&mut out))?,
                    Field::Active => out.active = map.next_value()?,
                    Field::Steps => out.steps = map.next_value()?,
                    Field::SinceOnset => out.since_onset = map.next_value()?,
                    Field::Armed => out.armed = map.next_value()?,
                }
            }
            if let Some(i) = seen.iter().position(|s| !s) {
                return Err(de::Error::missing_field(FIELDS[i]));
            }
            finish(out)
        }
    }

    /// The K slots, one hypothesis at a time out of the interleaved
    /// storage (the slots after the live ones as copies of the first).
    struct Hyps<'a, T: Real, const N: usize, const K: usize, const D: usize>(&'a RunLengthPosterior<T, N, K, D>);

    impl<T: Real, const N: usize, const K: usize, const D: usize> Serialize for Hyps<'_, T, N, K, D> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            let mut t = s.serialize_tuple(K)?;
            for h in 0..K {
                t.serialize_element(&self.0.hypothesis(if h < self.0.active { h } else { 0 }))?;
            }
            t.end()
        }
    }

    impl<T: Real, const N: usize, const K: usize, const D: usize> Serialize for RunLengthPosterior<T, N, K, D> {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            let mut st = s.serialize_struct("RunLengthPosterior", FIELDS.len())?;
            st.serialize_field(FIELDS[0], &self.prior)?;
            st.serialize_field(FIELDS[1], &self.config)?;
            st.serialize_field(FIELDS[2], &Hyps(self))?;
            st.serialize_field(FIELDS[3], &self.active)?;
            st.serialize_field(FIELDS[4], &self.steps)?;
            st.serialize_field(FIELDS[5], &self.since_onset)?;
            st.serialize_field(FIELDS[6], &self.armed)?;
            st.end()
        }
    }

    impl<'de, T: Real, const N: usize, const K: usize, const D: usize> serde::Deserialize<'de>
        for RunLengthPosterior<T, N, K, D>
    {
        /// Refuses a belief that no sequence of updates produces.
        fn deserialize<De: Deserializer<'de>>(d: De) -> Result<Self, De::Error> {
            d.deserialize_struct("RunLengthPosterior", FIELDS, BeliefVisitor(PhantomData))
        }
    }
}
