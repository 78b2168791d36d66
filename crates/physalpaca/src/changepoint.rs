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

use nalgebra::{Matrix4, RealField, SMatrix, SVector, Vector4};

use crate::posterior::kernel::{self, Features, Moments};
use crate::posterior::{Posterior, Prediction};
use crate::scalar::check_all_finite;
use crate::{Error, Real, Result};

/// Settings of the detector.
#[derive(Debug, Clone, Copy, PartialEq)]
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
    /// `tests/changepoint_stats.rs`).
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

/// One run-length hypothesis.
#[derive(Debug, Copy, PartialEq)]
struct Hypothesis<T: Real, const N: usize> {
    mean: SVector<T, N>,
    cov: SMatrix<T, N, N>,
    run_length: u64,
    log_weight: T,
}

/// What one update reports: [`RunLengthPosterior::update`], and so every
/// estimator's [`crate::OnlineEstimator::update`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step<T: Real> {
    /// The moment-matched mixture prediction of this observation, made
    /// before it.
    pub prediction: Prediction<T>,
    /// `log Σ_r b(r) N(y; hypothesis r)`: the mixture's log density of `y`.
    pub log_likelihood: T,
    /// `P(r ≤ window)` after the update.
    pub change_prob: T,
    /// The most probable run length after the update.
    pub run_length: u64,
    /// `change_prob > threshold`.
    pub change_detected: bool,
}

/// The run-length belief with at most `K` hypotheses over θ ∈ R^N.
///
/// `Copy`, and cloned by `memcpy` (a field-wise clone of K fixed-size
/// covariances is thousands of unrolled element copies for the compiler).
#[derive(Debug, Copy)]
pub struct RunLengthPosterior<T: Real, const N: usize, const K: usize> {
    prior: Posterior<T, N>,
    config: ChangeConfig<T>,
    hyps: [Hypothesis<T, N>; K],
    active: usize,
    /// One `W` (N × 4) per hypothesis plus one for the fresh one.
    scratch: [SMatrix<T, N, 4>; K],
    fresh_scratch: SMatrix<T, N, 4>,
    /// Observations since the start (or reset): the run length of "no
    /// change at all".
    steps: u64,
}

// A memcpy on purpose: the derived clone is field-wise (see the type's docs).
#[allow(clippy::expl_impl_clone_on_copy)]
impl<T: Real, const N: usize> Clone for Hypothesis<T, N> {
    fn clone(&self) -> Self {
        *self
    }
}

#[allow(clippy::expl_impl_clone_on_copy)]
impl<T: Real, const N: usize, const K: usize> Clone for RunLengthPosterior<T, N, K> {
    fn clone(&self) -> Self {
        *self
    }
}

/// Equal beliefs (the scratch space is not part of the state).
impl<T: Real, const N: usize, const K: usize> PartialEq for RunLengthPosterior<T, N, K> {
    fn eq(&self, other: &Self) -> bool {
        self.prior == other.prior
            && self.config == other.config
            && self.active == other.active
            && self.steps == other.steps
            && self.hyps[..self.active] == other.hyps[..other.active]
    }
}

fn log_sum_exp<T: Real>(values: impl Iterator<Item = T> + Clone) -> T {
    let max = values.clone().fold(T::min_value().unwrap_or(T::lit(-1e300)), RealField::max);
    if !max.finite() {
        return max;
    }
    max + values.fold(T::zero(), |acc, x| acc + (x - max).exp()).ln()
}

impl<T: Real, const N: usize, const K: usize> RunLengthPosterior<T, N, K> {
    /// A detector whose every hypothesis starts from `prior` (its mean,
    /// covariance, noise and forgetting factor).
    pub fn new(prior: Posterior<T, N>, config: ChangeConfig<T>) -> Result<Self> {
        if K == 0 {
            return Err(Error::InvalidArgument { argument: "K", expected: ">= 1" });
        }
        config.check()?;
        let first =
            Hypothesis { mean: *prior.prior_mean(), cov: *prior.prior_cov(), run_length: 0, log_weight: T::zero() };
        Ok(Self {
            hyps: [first; K],
            active: 1,
            scratch: [SMatrix::zeros(); K],
            fresh_scratch: SMatrix::zeros(),
            steps: 0,
            prior,
            config,
        })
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
    pub fn prior(&self) -> &Posterior<T, N> {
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

    /// Normalized weights of the live hypotheses.
    fn weights(&self) -> [T; K] {
        let norm = log_sum_exp(self.hyps[..self.active].iter().map(|h| h.log_weight));
        let mut w = [T::zero(); K];
        for (wi, h) in w.iter_mut().zip(&self.hyps[..self.active]) {
            *wi = (h.log_weight - norm).exp();
        }
        w
    }

    /// `P(r ≤ window)`, the probability that a change happened within the
    /// last `window` steps (the hypothesis of no change since the start is
    /// not a change, however short the run so far).
    pub fn change_prob(&self) -> T {
        let w = self.weights();
        (0..self.active)
            .filter(|&j| self.hyps[j].run_length <= self.config.window && self.hyps[j].run_length < self.steps)
            .fold(T::zero(), |acc, j| acc + w[j])
    }

    /// The most probable run length.
    pub fn map_run_length(&self) -> u64 {
        let mut best = 0;
        for j in 1..self.active {
            if self.hyps[j].log_weight > self.hyps[best].log_weight {
                best = j;
            }
        }
        self.hyps[best].run_length
    }

    /// Moment-matched mixture mean and covariance of θ.
    pub fn mixture(&self) -> (SVector<T, N>, SMatrix<T, N, N>) {
        let w = self.weights();
        let mut mean = SVector::<T, N>::zeros();
        for j in 0..self.active {
            mean += self.hyps[j].mean * w[j];
        }
        let mut cov = SMatrix::<T, N, N>::zeros();
        for j in 0..self.active {
            let d = self.hyps[j].mean - mean;
            cov += (self.hyps[j].cov + d * d.transpose()) * w[j];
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
            mean += nalgebra::Vector2::new(self.hyps[j].mean[0], self.hyps[j].mean[1]) * w[j];
        }
        let mut cov = nalgebra::Matrix2::zeros();
        for j in 0..self.active {
            let h = &self.hyps[j];
            let d = nalgebra::Vector2::new(h.mean[0], h.mean[1]) - mean;
            let c = nalgebra::Matrix2::new(h.cov[(0, 0)], h.cov[(0, 1)], h.cov[(1, 0)], h.cov[(1, 1)]);
            cov += (c + d * d.transpose()) * w[j];
        }
        (mean, cov)
    }

    /// The mean and covariance of the most probable hypothesis (for K = 1,
    /// the plain posterior's).
    pub fn map_hypothesis(&self) -> (&SVector<T, N>, &SMatrix<T, N, N>) {
        let mut best = 0;
        for j in 1..self.active {
            if self.hyps[j].log_weight > self.hyps[best].log_weight {
                best = j;
            }
        }
        (&self.hyps[best].mean, &self.hyps[best].cov)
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
        } else {
            let (m, c) = self.mixture();
            mean.copy_from_slice(m.as_slice());
            cov.copy_from_slice(c.as_slice());
        }
        Ok(())
    }

    /// Returns to a single hypothesis at the prior.
    pub fn reset(&mut self) {
        self.hyps[0] = Hypothesis {
            mean: *self.prior.prior_mean(),
            cov: *self.prior.prior_cov(),
            run_length: 0,
            log_weight: T::zero(),
        };
        self.active = 1;
        self.steps = 0;
    }

    fn inflate(&self) -> T {
        self.prior.forgetting().recip()
    }

    /// The mixture prediction of the next observation at `(Φ, b)`.
    pub fn predict(&self, phi: &SMatrix<T, 4, N>, b: &Vector4<T>) -> Result<Prediction<T>> {
        let f = Features { phi: phi.as_slice(), b };
        kernel::check(&f)?;
        let w = self.weights();
        let mut c = SMatrix::<T, N, 4>::zeros();
        let mut preds = [Prediction { mean: Vector4::zeros(), cov: Matrix4::zeros() }; K];
        for j in 0..self.active {
            let h = &self.hyps[j];
            let m = Moments {
                mean: h.mean.as_slice(),
                cov: h.cov.as_slice(),
                inflate: self.inflate(),
                noise: self.prior.noise_cov(),
            };
            preds[j] = kernel::predict(m, &f, c.as_mut_slice())?.0;
        }
        Ok(Self::moment_match(&preds[..self.active], &w[..self.active]))
    }

    fn moment_match(preds: &[Prediction<T>], w: &[T]) -> Prediction<T> {
        if preds.len() == 1 {
            return preds[0];
        }
        let mut mean = Vector4::zeros();
        for (p, &wi) in preds.iter().zip(w) {
            mean += p.mean * wi;
        }
        let mut cov = Matrix4::zeros();
        for (p, &wi) in preds.iter().zip(w) {
            let d = p.mean - mean;
            cov += (p.cov + d * d.transpose()) * wi;
        }
        Prediction { mean, cov }
    }

    /// [`Self::update`] for K = 1: one hypothesis of weight 1, so the
    /// mixture is the hypothesis, its log weight stays 0 and the evidence is
    /// its log likelihood (the general path computes the same numbers).
    fn update_single(
        &mut self,
        f: &Features<'_, T>,
        inflate: T,
        noise: &Matrix4<T>,
        y: &Vector4<T>,
    ) -> Result<Step<T>> {
        let h = &mut self.hyps[0];
        let scratch = self.scratch[0].as_mut_slice();
        let m = Moments { mean: h.mean.as_slice(), cov: h.cov.as_slice(), inflate, noise };
        let (upd, z) = kernel::prepare(m, f, y, scratch)?;
        kernel::commit(h.mean.as_mut_slice(), h.cov.as_mut_slice(), inflate, scratch, &z);
        h.run_length = h.run_length.saturating_add(1);
        self.steps += 1;
        Ok(Step {
            prediction: upd.prediction,
            log_likelihood: upd.log_likelihood,
            change_prob: T::zero(),
            run_length: h.run_length,
            change_detected: T::zero() > self.config.threshold,
        })
    }

    /// The fresh hypothesis: the prior, updated in its slot (in place, so no
    /// N × N copy beyond the prior's).
    fn place_fresh(&mut self, slot: usize, log_weight: T, inflate: T, z: &Vector4<T>) {
        let new = &mut self.hyps[slot];
        new.mean = *self.prior.prior_mean();
        new.cov = *self.prior.prior_cov();
        new.run_length = 0;
        new.log_weight = log_weight;
        kernel::commit(new.mean.as_mut_slice(), new.cov.as_mut_slice(), inflate, self.fresh_scratch.as_slice(), z);
    }

    /// Absorbs one observation `y` at features `(Φ, b)`. On any error the
    /// belief is unchanged.
    pub fn update(&mut self, phi: &SMatrix<T, 4, N>, b: &Vector4<T>, y: &Vector4<T>) -> Result<Step<T>> {
        let f = Features { phi: phi.as_slice(), b };
        kernel::check(&f)?;
        check_all_finite(y, "y")?;
        let inflate = self.inflate();
        let noise = *self.prior.noise_cov();
        if K == 1 {
            return self.update_single(&f, inflate, &noise, y);
        }
        let w_before = self.weights();
        // Phase 1, nothing written: every hypothesis' prediction and update.
        let mut preds = [Prediction { mean: Vector4::zeros(), cov: Matrix4::zeros() }; K];
        let mut ll = [T::zero(); K];
        let mut z = [Vector4::zeros(); K];
        for j in 0..self.active {
            let h = &self.hyps[j];
            let m = Moments { mean: h.mean.as_slice(), cov: h.cov.as_slice(), inflate, noise: &noise };
            let (upd, zj) = kernel::prepare(m, &f, y, self.scratch[j].as_mut_slice())?;
            preds[j] = upd.prediction;
            ll[j] = upd.log_likelihood;
            z[j] = zj;
        }
        let prediction = Self::moment_match(&preds[..self.active], &w_before[..self.active]);
        let joint = |j: usize| ll[j] + self.hyps[j].log_weight;
        let evidence = log_sum_exp((0..self.active).map(joint));
        let old_norm = log_sum_exp(self.hyps[..self.active].iter().map(|h| h.log_weight));
        let log_likelihood = evidence - old_norm;
        // The very first observation: a change before any data is the same
        // hypothesis as no change, so no second one is spawned.
        if self.steps == 0 {
            self.steps += 1;
            let h = &mut self.hyps[0];
            kernel::commit(h.mean.as_mut_slice(), h.cov.as_mut_slice(), inflate, self.scratch[0].as_slice(), &z[0]);
            h.run_length = h.run_length.saturating_add(1);
            let change_prob = self.change_prob();
            return Ok(Step {
                prediction,
                log_likelihood,
                change_prob,
                run_length: self.hyps[0].run_length,
                change_detected: change_prob > self.config.threshold,
            });
        }
        let prior = Moments {
            mean: self.prior.prior_mean().as_slice(),
            cov: self.prior.prior_cov().as_slice(),
            inflate,
            noise: &noise,
        };
        let (_, z_fresh) = kernel::prepare(prior, &f, y, self.fresh_scratch.as_mut_slice())?;
        let log_h = self.config.hazard.ln();
        let log_1mh = (T::one() - self.config.hazard).ln();
        let mut grown = [T::zero(); K];
        for (j, g) in grown.iter_mut().enumerate().take(self.active) {
            *g = log_1mh + joint(j);
        }
        let fresh = log_h + evidence;
        if !(fresh.finite() && grown[..self.active].iter().all(|x| x.finite())) {
            return Err(Error::NumericalFailure { during: "run-length update" });
        }
        // Phase 2: commit. The fresh hypothesis takes a free slot, or the
        // slot of the least probable grown one.
        self.steps += 1;
        for j in 0..self.active {
            let h = &mut self.hyps[j];
            kernel::commit(h.mean.as_mut_slice(), h.cov.as_mut_slice(), inflate, self.scratch[j].as_slice(), &z[j]);
            h.run_length = h.run_length.saturating_add(1);
            h.log_weight = grown[j];
        }
        let slot = if self.active < K {
            self.active += 1;
            self.active - 1
        } else {
            (1..K).fold(0, |best, j| if grown[j] < grown[best] { j } else { best })
        };
        self.place_fresh(slot, fresh, inflate, &z_fresh);
        // Renormalize in log space so the weights cannot drift to ±∞.
        let norm = log_sum_exp(self.hyps[..self.active].iter().map(|h| h.log_weight));
        for h in &mut self.hyps[..self.active] {
            h.log_weight -= norm;
        }
        let change_prob = self.change_prob();
        Ok(Step {
            prediction,
            log_likelihood,
            change_prob,
            run_length: self.map_run_length(),
            change_detected: change_prob > self.config.threshold,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::excitation::Rng;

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
        let mut rng = Rng::new(seed);
        let mut theta: SVector<f64, N> = SVector::from_fn(|_, _| rng.normal());
        (0..n)
            .map(|t| {
                if jumps.contains(&t) {
                    theta += SVector::from_fn(|_, _| jump * rng.normal());
                }
                let phi: SMatrix<f64, 4, N> = SMatrix::from_fn(|_, _| rng.normal());
                let b = Vector4::from_fn(|_, _| rng.normal());
                let y = phi * theta + b + Vector4::from_fn(|_, _| 0.1 * rng.normal());
                (phi, b, y)
            })
            .collect()
    }

    #[test]
    fn one_hypothesis_is_the_plain_posterior_bit_for_bit() {
        let mut plain = prior().with_forgetting(0.98).unwrap();
        let mut rl = RunLengthPosterior::<f64, N, 1>::new(plain, ChangeConfig::default()).unwrap();
        for (phi, b, y) in stream(1, 200, &[100], 3.0) {
            let a = plain.update(&phi, &b, &y).unwrap();
            let c = rl.update(&phi, &b, &y).unwrap();
            assert_eq!(a.prediction, c.prediction);
            assert_eq!(a.log_likelihood.to_bits(), c.log_likelihood.to_bits());
            assert!(!c.change_detected);
        }
        let (m, c) = rl.map_hypothesis();
        assert_eq!(m, plain.mean());
        assert_eq!(c, plain.cov());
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
