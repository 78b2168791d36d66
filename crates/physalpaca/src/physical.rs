//! Physical read-out of the nominal block θ_nom = [m_p, m_p·l] (`docs/design.md#physical-read-out`).
//!
//! `m_p = θ₀`, `l = θ₁ / θ₀`. The standard deviation of `l` comes from the
//! delta method (first-order propagation of the Gaussian belief through the
//! ratio): `var l ≈ ∇ᵀ C ∇`, `∇ = [−θ₁/θ₀², 1/θ₀]`.
//!
//! The delta method is reliable only while the belief on `m_p` is tight: a
//! test checks it against Monte Carlo sampling to within 5% where the
//! relative standard deviation of `m_p` is below 10%. Beyond that the ratio
//! of Gaussians is skewed and heavy-tailed, and the reported standard
//! deviation and interval of `l` understate the uncertainty; read
//! [`PhysicalEstimate::pole_mass_relative_std`] before trusting them.

use nalgebra::{Matrix2, Vector2};

use crate::scalar::check_all_finite;
use crate::{Error, Real, Result};

/// The standard normal quantile for a two-sided 90% interval.
pub const Z90: f64 = 1.644_853_626_951_472_2;

/// A point estimate of the pole, without uncertainty (least squares).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoleParams<T> {
    /// Pole mass `m_p` (kg).
    pub pole_mass: T,
    /// Pole length `l` (m).
    pub pole_length: T,
}

/// A point estimate of the viscous friction the nominal model leaves out
/// (`inverse-ls` with friction regressors; `docs/design.md#classical-baselines`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionParams<T> {
    /// Viscous cart friction `b_c` (N·s/m).
    pub cart_friction: T,
    /// Pivot damping `b_p` (N·m·s/rad).
    pub pivot_damping: T,
}

/// The pole's mass and length with delta-method standard deviations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicalEstimate<T> {
    /// Mean of `m_p` (kg).
    pub pole_mass: T,
    /// `l = θ₁/θ₀` at the mean (m).
    pub pole_length: T,
    /// Standard deviation of `m_p` (kg), exact under the Gaussian belief.
    pub pole_mass_std: T,
    /// Delta-method standard deviation of `l` (m).
    pub pole_length_std: T,
}

impl<T: Real> PhysicalEstimate<T> {
    /// The read-out from the mean and covariance of `[m_p, m_p·l]`.
    ///
    /// A non-positive `m_p` is returned as it is (it says the belief cannot
    /// be trusted yet); `m_p = 0` exactly has no length and is an error.
    ///
    /// ```
    /// use nalgebra::{Matrix2, Vector2};
    /// use physalpaca::physical::PhysicalEstimate;
    /// let est = PhysicalEstimate::from_nominal(&Vector2::new(0.2f64, 0.16), &Matrix2::new(1e-4, 0.0, 0.0, 1e-4))?;
    /// assert!((est.pole_length - 0.8).abs() < 1e-12);
    /// assert!((est.pole_mass_std - 0.01).abs() < 1e-12);
    /// # Ok::<(), physalpaca::Error>(())
    /// ```
    pub fn from_nominal(mean: &Vector2<T>, cov: &Matrix2<T>) -> Result<Self> {
        check_all_finite(mean, "mean")?;
        check_all_finite(cov, "cov")?;
        let (t0, t1) = (mean[0], mean[1]);
        let grad = Vector2::new(-t1 / (t0 * t0), T::one() / t0);
        let var_l = (grad.transpose() * cov * grad)[0];
        let est = Self {
            pole_mass: t0,
            pole_length: t1 / t0,
            pole_mass_std: cov[(0, 0)].max(T::zero()).sqrt(),
            pole_length_std: var_l.max(T::zero()).sqrt(),
        };
        if [est.pole_mass, est.pole_length, est.pole_mass_std, est.pole_length_std].iter().all(|x| x.finite()) {
            Ok(est)
        } else {
            Err(Error::NumericalFailure { during: "physical read-out" })
        }
    }

    /// `std(m_p) / |m_p|`: above 0.1 the delta method for `l` is unreliable.
    pub fn pole_mass_relative_std(&self) -> T {
        self.pole_mass_std / self.pole_mass.abs()
    }

    /// The 90% interval of `m_p` (kg).
    pub fn pole_mass_interval90(&self) -> (T, T) {
        let h = T::lit(Z90) * self.pole_mass_std;
        (self.pole_mass - h, self.pole_mass + h)
    }

    /// The delta-method 90% interval of `l` (m).
    pub fn pole_length_interval90(&self) -> (T, T) {
        let h = T::lit(Z90) * self.pole_length_std;
        (self.pole_length - h, self.pole_length + h)
    }
}

/// Mean and covariance of `θ_nom = [m_p, m_p·l]` when `m_p` and `l` are
/// independent and uniform on `[m_lo, m_hi]` and `[l_lo, l_hi]`: the
/// physical prior of the nominal block (`docs/design.md#physical-prior`), e.g. from the training
/// ranges `m_p ∈ [0.1, 0.5]`, `l ∈ [0.5, 1.5]`.
pub fn prior_from_ranges<T: Real>(m_lo: T, m_hi: T, l_lo: T, l_hi: T) -> Result<(Vector2<T>, Matrix2<T>)> {
    if !(m_lo.finite() && m_hi.finite() && m_lo > T::zero() && m_hi > m_lo) {
        return Err(Error::InvalidArgument { argument: "pole mass range", expected: "finite with 0 < low < high" });
    }
    if !(l_lo.finite() && l_hi.finite() && l_lo > T::zero() && l_hi > l_lo) {
        return Err(Error::InvalidArgument { argument: "pole length range", expected: "finite with 0 < low < high" });
    }
    let twelfth = T::lit(1.0 / 12.0);
    let half = T::lit(0.5);
    let (em, vm) = (half * (m_lo + m_hi), (m_hi - m_lo) * (m_hi - m_lo) * twelfth);
    let (el, vl) = (half * (l_lo + l_hi), (l_hi - l_lo) * (l_hi - l_lo) * twelfth);
    let (em2, el2) = (vm + em * em, vl + el * el);
    let mean = Vector2::new(em, em * el);
    let c01 = em2 * el - em * em * el;
    let cov = Matrix2::new(vm, c01, c01, em2 * el2 - em * em * el * el);
    Ok((mean, cov))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::excitation::Rng;

    /// Monte Carlo standard deviation of `θ₁/θ₀` under `N(mean, cov)`.
    fn monte_carlo_length_std(mean: &Vector2<f64>, cov: &Matrix2<f64>, n: usize, rng: &mut Rng) -> f64 {
        let l = cov.cholesky().unwrap().l();
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let th = mean + l * Vector2::new(rng.normal(), rng.normal());
            let r = th[1] / th[0];
            s += r;
            s2 += r * r;
        }
        let m = s / n as f64;
        (s2 / n as f64 - m * m).sqrt()
    }

    #[test]
    fn delta_method_matches_monte_carlo_when_mass_is_well_determined() {
        let mut rng = Rng::new(11);
        let mut checked = 0;
        for (m_p, l, rel_m, rel_ml, rho) in [
            (0.3f64, 1.0f64, 0.02f64, 0.03f64, 0.5f64),
            (0.1, 0.5, 0.05, 0.04, -0.3),
            (0.5, 1.5, 0.08, 0.05, 0.8),
            (0.2, 0.8, 0.09, 0.09, 0.0),
        ] {
            let mean = Vector2::new(m_p, m_p * l);
            let (s0, s1) = (rel_m * m_p, rel_ml * m_p * l);
            let cov = Matrix2::new(s0 * s0, rho * s0 * s1, rho * s0 * s1, s1 * s1);
            let est = PhysicalEstimate::from_nominal(&mean, &cov).unwrap();
            assert!(est.pole_mass_relative_std() < 0.1);
            assert!((est.pole_mass_std - s0).abs() < 1e-15);
            let mc = monte_carlo_length_std(&mean, &cov, 400_000, &mut rng);
            let ratio = est.pole_length_std / mc;
            assert!((ratio - 1.0).abs() < 0.05, "delta {} vs Monte Carlo {mc}", est.pole_length_std);
            let (lo, hi) = est.pole_length_interval90();
            assert!((hi - lo - 2.0 * Z90 * est.pole_length_std).abs() < 1e-12 && lo < l && l < hi);
            checked += 1;
        }
        assert_eq!(checked, 4);
    }

    #[test]
    fn delta_method_understates_a_loose_mass_belief() {
        // Documented limit: with a 30% relative std of m_p the ratio is heavy-tailed.
        let mut rng = Rng::new(12);
        let mean = Vector2::new(0.3, 0.3);
        let cov = Matrix2::new(0.09 * 0.09, 0.0, 0.0, 0.01 * 0.01);
        let est = PhysicalEstimate::from_nominal(&mean, &cov).unwrap();
        let mc = monte_carlo_length_std(&mean, &cov, 400_000, &mut rng);
        assert!(est.pole_length_std < 0.9 * mc, "delta {} vs Monte Carlo {mc}", est.pole_length_std);
    }

    #[test]
    fn prior_from_ranges_matches_sampled_moments() {
        let (mean, cov) = prior_from_ranges(0.1, 0.5, 0.5, 1.5).unwrap();
        let mut rng = Rng::new(13);
        let n = 400_000;
        let samples: Vec<Vector2<f64>> = (0..n)
            .map(|_| {
                let (m, l) = (rng.uniform_in(0.1, 0.5), rng.uniform_in(0.5, 1.5));
                Vector2::new(m, m * l)
            })
            .collect();
        let m: Vector2<f64> = samples.iter().sum::<Vector2<f64>>() / f64::from(n);
        let c: Matrix2<f64> =
            samples.iter().map(|x| (x - m) * (x - m).transpose()).sum::<Matrix2<f64>>() / f64::from(n);
        assert!((m - mean).amax() < 1e-3, "{m} vs {mean}");
        assert!((c - cov).amax() < 1e-3 * cov.amax() * 5.0, "{c} vs {cov}");
        assert!(prior_from_ranges(0.5, 0.1, 0.5, 1.5).is_err());
        assert!(prior_from_ranges(0.1, 0.5, 0.0, f64::NAN).is_err());
    }

    #[test]
    fn refuses_non_finite_and_zero_mass() {
        assert!(PhysicalEstimate::from_nominal(&Vector2::new(f64::NAN, 0.1), &Matrix2::identity()).is_err());
        assert!(PhysicalEstimate::from_nominal(&Vector2::new(0.0, 0.1), &Matrix2::identity()).is_err());
    }
}
