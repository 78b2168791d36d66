//! The Bayesian form of the `nominal-ls` baseline: the nominal physics
//! block alone (`docs/design.md#bayesian-nominal-ls`, `Φ = Φ_nom`, `b = φ_nom`, `θ = θ_nom =
//! [m_p, m_p·l]`), with a prior and a stated noise model, so that it can run
//! with change detection (`docs/design.md#6-change-detection`) and with forgetting like every other
//! variant.
//!
//! `nominal-ls` itself is least squares with no prior and no noise model;
//! change detection needs a predictive density, so this estimator states
//! both:
//!
//! * **prior**: the physical prior of the training ranges
//!   ([`prior_from_ranges`], `m_p ∈ [0.1, 0.5] kg`, `l ∈ [0.5, 1.5] m`), the
//!   same one the adaptive variants use for their physical block;
//! * **noise**: `ε ~ N(0, Σ_ε)` with a full 4 × 4 `Σ_ε` that covers the
//!   nominal model's own error (Euler step, `D ≈ m_c`), not only the sensor
//!   noise: [`NOMINAL_NOISE_COV`], the second moment of the residual
//!   `y − Φ_nom θ_true − φ_nom` over the training distribution.
//!
//! As the prior widens this posterior mean tends to the least-squares fit
//! weighted by `Σ_ε⁻¹`. The residual is heavy-tailed (fast spins are far
//! off the Euler step), which a Gaussian cannot express; with change
//! detection that shows up as false alarms (`docs/switch.md`).
//!
//! ```
//! use physalpaca::{OnlineEstimator, State, nominal_estimator::NominalEstimator};
//! // K = 16 run-length hypotheses, default change-detection settings.
//! let mut est = NominalEstimator::<f64, 16>::standard()?;
//! let step = est.update(&State::new(0.0, 0.0, 0.5, 0.0), 1.0, &State::new(0.0, 0.06, 0.49, -0.3))?;
//! assert!(step.log_likelihood.is_finite());
//! let pole = est.physical().expect("the nominal block is physical")?;
//! assert!(pole.pole_mass_std > 0.0);
//! # Ok::<(), physalpaca::Error>(())
//! ```

use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};

use crate::changepoint::Step;
use crate::changepoint::{ChangeConfig, RunLengthPosterior};
use crate::nominal::NominalModel;
use crate::online::OnlineEstimator;
use crate::physical::{PhysicalEstimate, prior_from_ranges};
use crate::posterior::{NoiseModel, Posterior, Prediction};
use crate::scalar::check_all_finite;
use crate::{Error, Real, Result, State};

/// Default `Σ_ε` of [`NominalEstimator`] (row-major 4 × 4, SI units of the
/// increment `[Δx, Δv, Δθ, Δω]`): `E[r rᵀ]` of the nominal model's residual
/// `r = y − Φ_nom θ_true − φ_nom` at the true parameters, over 500 tasks ×
/// 100 transitions of the `clean` scenario (`docs/design.md#defaults-and-ranges`: training ranges,
/// `dt = 0.05`, `m_c = 1`, `l_est = 1`, sensor noise σ = 1e-3, |F| ≤ 10 N).
/// Printed by `python -m physalpaca_train.nominal_noise` (seed 0);
/// `train/tests/test_nominal_noise.py` recomputes it on other tasks and
/// checks it.
pub const NOMINAL_NOISE_COV: [f64; 16] = [
    3.10e-05, -2.11e-04, -3.89e-05, 1.66e-04, //
    -2.11e-04, 4.07e-03, 2.92e-04, -4.68e-03, //
    -3.89e-05, 2.92e-04, 1.41e-04, -1.45e-04, //
    1.66e-04, -4.68e-03, -1.45e-04, 2.64e-02,
];

/// The nominal block alone as a Bayesian estimator, with at most `K`
/// run-length hypotheses of change detection (K = 1, the default: the plain
/// posterior).
#[derive(Debug, Clone, PartialEq)]
pub struct NominalEstimator<T: Real, const K: usize = 1> {
    nominal: NominalModel<T>,
    belief: RunLengthPosterior<T, 2, K>,
}

impl<T: Real, const K: usize> NominalEstimator<T, K> {
    /// The defaults of `docs/design.md#defaults-and-ranges`: [`NominalModel::standard`], the prior of
    /// the training ranges, [`NOMINAL_NOISE_COV`] and
    /// [`ChangeConfig::default`].
    pub fn standard() -> Result<Self> {
        let (mean, cov) = Self::standard_prior()?;
        Self::new(NominalModel::standard(), mean, cov, Self::default_noise_cov(), ChangeConfig::default())
    }

    /// The default prior of `[m_p, m_p·l]`: [`prior_from_ranges`] of the
    /// training ranges `m_p ∈ [0.1, 0.5] kg`, `l ∈ [0.5, 1.5] m`.
    pub fn standard_prior() -> Result<(Vector2<T>, Matrix2<T>)> {
        prior_from_ranges(T::lit(0.1), T::lit(0.5), T::lit(0.5), T::lit(1.5))
    }

    /// [`NOMINAL_NOISE_COV`] in `T`.
    pub fn default_noise_cov() -> Matrix4<T> {
        Matrix4::from_row_slice(&NOMINAL_NOISE_COV.map(T::lit))
    }

    /// An estimator with the given nominal model, prior `N(prior_mean,
    /// prior_cov)` of `[m_p, m_p·l]`, noise covariance and change-detection
    /// settings. Checks that both covariances are symmetric positive
    /// definite and every value finite.
    pub fn new(
        nominal: NominalModel<T>,
        prior_mean: Vector2<T>,
        prior_cov: Matrix2<T>,
        noise_cov: Matrix4<T>,
        config: ChangeConfig<T>,
    ) -> Result<Self> {
        let prior = Posterior::new(prior_mean, prior_cov, noise_cov)?;
        Ok(Self { nominal, belief: RunLengthPosterior::new(prior, config)? })
    }

    /// The nominal model (`m_c`, `g`, `l_est`, `dt`).
    pub fn nominal(&self) -> &NominalModel<T> {
        &self.nominal
    }
}

/// The saved state of a [`NominalEstimator`] (module `state`, feature
/// `serde`): its whole belief and the header that ties it to the nominal
/// model; `Serialize` and `Deserialize`.
#[cfg(feature = "serde")]
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(bound = "")]
pub struct NominalState<T: Real, const K: usize> {
    header: crate::state::Header,
    belief: RunLengthPosterior<T, 2, K>,
}

#[cfg(feature = "serde")]
impl<T: Real, const K: usize> NominalEstimator<T, K> {
    fn state_header(&self) -> crate::state::Header {
        let n = &self.nominal;
        let mut f = crate::state::Fingerprint::new();
        f.bytes(NAME.as_bytes()).f64s(&[n.cart_mass().widen(), n.gravity().widen(), n.l_est().widen(), n.dt().widen()]);
        crate::state::Header::new(crate::state::Kind::Nominal, f.finish(), size_of::<T>(), 2, K)
    }

    /// The whole belief, for any serde format ([`NominalState`]).
    pub fn state(&self) -> NominalState<T, K> {
        NominalState { header: self.state_header(), belief: self.belief }
    }

    /// Restores a belief [`Self::state`] returned; one of another nominal
    /// model, version, scalar type or K is refused, and then nothing changes.
    pub fn set_state(&mut self, state: NominalState<T, K>) -> Result<()> {
        state.header.check(&self.state_header())?;
        self.replace_belief(state.belief)
    }

    #[allow(clippy::unnecessary_wraps)] // the signature `online_state_methods!` calls
    fn replace_belief(&mut self, belief: RunLengthPosterior<T, 2, K>) -> Result<()> {
        self.belief = belief;
        Ok(())
    }
}

/// The name under which the nominal block alone is offered.
pub const NAME: &str = "nominal-ls";

impl<T: Real, const K: usize> OnlineEstimator<T> for NominalEstimator<T, K> {
    type State = State<T>;
    type Input = T;

    fn name(&self) -> &str {
        NAME
    }
    fn write_metadata(&self, out: &mut dyn core::fmt::Write) -> core::fmt::Result {
        let m = &self.nominal;
        write!(
            out,
            r#"{{"variant": "{NAME}", "dt": {:?}, "m_c": {:?}, "g": {:?}, "l_est": {:?}, "noise": "stated: full 4 x 4 covariance of the nominal model's residual (NOMINAL_NOISE_COV by default)", "prior": "N(prior_mean, prior_cov) of [m_p, m_p*l] (the training ranges by default)"}}"#,
            m.dt().widen(),
            m.cart_mass().widen(),
            m.gravity().widen(),
            m.l_est().widen()
        )
    }
    /// 2: θ = `[m_p, m_p·l]`.
    fn dim(&self) -> usize {
        2
    }
    fn dt(&self) -> T {
        self.nominal.dt()
    }
    fn max_hypotheses(&self) -> usize {
        K
    }
    fn count(&self) -> u64 {
        self.belief.steps()
    }

    /// Φ_nom (4 × 2, column-major) into `phi`; returns φ_nom.
    fn features_into(&self, state: &State<T>, force: T, phi: &mut [T]) -> Result<Vector4<T>> {
        if phi.len() != 8 {
            return Err(Error::LengthMismatch { argument: "phi", expected: 8, got: phi.len() });
        }
        let (a, b) = self.nominal.features(state, force)?;
        phi.copy_from_slice(a.as_slice());
        Ok(b)
    }
    fn predict(&self, state: &State<T>, force: T) -> Result<Prediction<T>> {
        let (a, b) = self.nominal.features(state, force)?;
        self.belief.predict(&a, &b)
    }
    fn update(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<Step<T>> {
        check_all_finite(next_state, "next_state")?;
        let (a, b) = self.nominal.features(state, force)?;
        self.belief.update(&a, &b, &(next_state - state))
    }
    fn prediction_interval90(&self) -> Option<[(T, T); 4]> {
        self.belief.prediction_interval90()
    }

    /// The pole's mass and length with delta-method uncertainty (from the
    /// moment-matched mixture over run lengths when K > 1); always `Some`.
    fn physical(&self) -> Option<Result<PhysicalEstimate<T>>> {
        Some(self.belief.physical_head())
    }
    fn prior_mean(&self) -> &[T] {
        self.belief.prior().prior_mean().as_slice()
    }
    fn prior_cov(&self) -> &[T] {
        self.belief.prior().prior_cov().as_slice()
    }
    fn posterior_into(&self, mean: &mut [T], cov: &mut [T]) -> Result<()> {
        self.belief.posterior_into(mean, cov)
    }
    fn noise_cov(&self) -> &Matrix4<T> {
        self.belief.prior().noise_cov()
    }

    fn change_config(&self) -> ChangeConfig<T> {
        *self.belief.config()
    }
    fn change_prob(&self) -> T {
        if K == 1 { T::zero() } else { self.belief.change_prob() }
    }
    fn forgetting(&self) -> T {
        self.belief.prior().forgetting()
    }
    fn set_forgetting(&mut self, forgetting: T) -> Result<()> {
        self.belief.set_forgetting(forgetting)
    }
    fn noise_model(&self) -> NoiseModel<T> {
        self.belief.prior().noise_model()
    }
    fn set_noise_model(&mut self, noise_model: NoiseModel<T>) -> Result<()> {
        self.belief.set_noise_model(noise_model)
    }
    fn set_process_noise(&mut self, q: T) -> Result<()> {
        self.belief.set_relative_process_noise(q)
    }
    fn reset(&mut self) {
        self.belief.reset();
    }
    fn set_posterior(&mut self, mean: &[T], cov: &[T]) -> Result<()> {
        self.belief.set_belief(mean, cov)
    }
    online_state_methods!();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{CartPole, CartPoleParams};
    use crate::excitation::{MultiSine, Rng, random_state};

    /// One rollout of `n` transitions with sensor noise σ = 1e-3, parameters
    /// switching from `first` to `second` after `change` transitions.
    fn rollout(seed: u64, n: usize, change: usize, first: (f64, f64), second: (f64, f64)) -> Vec<(State<f64>, f64)> {
        let mut rng = Rng::new(seed);
        let force = MultiSine::standard(&mut rng);
        let plants = [first, second].map(|(m, l)| CartPole::new(CartPoleParams::new(m, l).unwrap(), 0.05, 4).unwrap());
        let mut s = random_state(&mut rng);
        let mut out = Vec::with_capacity(n + 1);
        for k in 0..=n {
            let f = force.at(0.05 * k as f64);
            out.push((s + State::from_fn(|_, _| 1e-3 * rng.normal()), f));
            s = plants[usize::from(k >= change)].step(&s, f).unwrap();
        }
        out
    }

    #[test]
    #[allow(clippy::float_cmp)] // bit for bit on purpose
    fn k1_is_the_plain_posterior_over_the_nominal_block() {
        let data = rollout(3, 40, usize::MAX, (0.3, 0.9), (0.3, 0.9));
        let mut est = NominalEstimator::<f64, 1>::standard().unwrap();
        let (m0, c0) = prior_from_ranges(0.1, 0.5, 0.5, 1.5).unwrap();
        let mut post = Posterior::new(m0, c0, NominalEstimator::<f64>::default_noise_cov()).unwrap();
        let model = NominalModel::<f64>::standard();
        for w in data.windows(2) {
            let (s, f) = w[0];
            let step = est.update(&s, f, &w[1].0).unwrap();
            let (a, b) = model.features(&s, f).unwrap();
            let ll = post.update(&a, &b, &(w[1].0 - s)).unwrap().log_likelihood;
            assert_eq!(step.log_likelihood, ll);
        }
        let mut mean = [0.0; 2];
        let mut cov = [0.0; 4];
        est.posterior_into(&mut mean, &mut cov).unwrap();
        assert_eq!(&mean, post.mean().as_slice());
        assert_eq!(&cov, post.cov().as_slice());
        assert_eq!(est.count(), 40);
    }

    #[test]
    fn detection_restarts_the_nominal_estimate_after_a_change() {
        // The nominal block is biased (Euler step, D ≈ m_c) even without a
        // change, so the reference is not the truth but an oracle restart: a
        // fresh estimator that sees only the transitions after the change.
        // The run-length mixture should land near it; the plain posterior,
        // which averages both regimes, should not. 50 seeds, change after
        // 100 of 200 transitions, (0.2 kg, 0.8 m) → (0.45 kg, 1.3 m).
        let (n, change) = (200, 100);
        let mut ratios = Vec::new();
        let mut false_alarms = 0;
        for seed in 11..61 {
            let data = rollout(seed, n, change, (0.2, 0.8), (0.45, 1.3));
            let mut plain = NominalEstimator::<f64, 1>::standard().unwrap();
            let mut cpd = NominalEstimator::<f64, 16>::standard().unwrap();
            let mut oracle = NominalEstimator::<f64, 1>::standard().unwrap();
            for (k, w) in data.windows(2).enumerate() {
                let (s, f) = w[0];
                plain.update(&s, f, &w[1].0).unwrap();
                let step = cpd.update(&s, f, &w[1].0).unwrap();
                false_alarms += usize::from(k < change && step.change_detected);
                if k >= change {
                    oracle.update(&s, f, &w[1].0).unwrap();
                }
            }
            let (p, c, o) =
                (plain.belief.mixture_head().0, cpd.belief.mixture_head().0, oracle.belief.mixture_head().0);
            ratios.push((c - o).norm() / (p - o).norm());
        }
        ratios.sort_by(f64::total_cmp);
        // Measured: median 0.08, 90th percentile 0.72, no false alarm in
        // 5000 transitions before the change.
        assert!(ratios[25] < 0.25 && ratios[45] < 0.95, "distance to the oracle, detection / plain: {ratios:?}");
        assert!(false_alarms < 5, "{false_alarms} false alarms in 5000 transitions");
    }

    #[test]
    fn refused_calls_change_nothing() {
        let mut est = NominalEstimator::<f64, 4>::standard().unwrap();
        let s = State::new(0.0, 0.1, 0.5, 0.2);
        est.update(&s, 1.0, &State::new(0.0, 0.15, 0.51, 0.1)).unwrap();
        let before = est.clone();
        assert!(est.update(&s, f64::NAN, &s).is_err());
        assert!(est.update(&s, 1.0, &State::new(0.0, f64::INFINITY, 0.0, 0.0)).is_err());
        assert!(est.set_forgetting(1.5).is_err());
        assert!(est.features_into(&s, 1.0, &mut [0.0; 7]).is_err());
        assert_eq!(est, before);
        let bad = Matrix4::from_diagonal(&Vector4::new(1.0, -1.0, 1.0, 1.0));
        let (m, c) = prior_from_ranges(0.1, 0.5, 0.5, 1.5).unwrap();
        assert!(NominalEstimator::<f64>::new(NominalModel::standard(), m, c, bad, ChangeConfig::default()).is_err());
    }

    #[test]
    fn default_noise_is_symmetric_positive_definite_in_f32_and_f64() {
        let s = NominalEstimator::<f64>::default_noise_cov();
        assert_eq!(s, s.transpose());
        assert!(s.cholesky().is_some());
        assert!(NominalEstimator::<f32, 16>::standard().is_ok());
    }
}
