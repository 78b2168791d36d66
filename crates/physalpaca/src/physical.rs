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
use crate::weights::PhysicalFloor;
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

/// The pole's mass and length with delta-method standard deviations and
/// 90% intervals (`docs/design.md#physical-read-out`).
///
/// The standard deviations are those of the moment-matched belief. The
/// intervals are the belief's own 5% and 95% quantiles: for one Gaussian
/// they are `mean ± 1.645·std`; for a Student-t belief (an unknown noise
/// scale) they use its quantile; for a mixture over run lengths they are the
/// quantiles of the mixture itself, which a moment-matched `± 1.645·std`
/// would widen by the spread of improbable hypotheses.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct PhysicalEstimate<T> {
    /// Mean of `m_p` (kg).
    pub pole_mass: T,
    /// `l = θ₁/θ₀` at the mean (m).
    pub pole_length: T,
    /// Standard deviation of `m_p` (kg), exact under the Gaussian belief.
    pub pole_mass_std: T,
    /// Delta-method standard deviation of `l` (m).
    pub pole_length_std: T,
    /// The 90% interval of `m_p` (kg), `(low, high)`.
    pub pole_mass_interval: (T, T),
    /// The 90% interval of `l` (m), `(low, high)` (delta method per hypothesis).
    pub pole_length_interval: (T, T),
    /// The median of `m_p` (kg): the belief's own 50% quantile, the point
    /// estimate that goes with the intervals. For one Gaussian or Student-t
    /// belief it is the mean; for a mixture over run lengths it is the
    /// mixture's median, which the improbable hypotheses (a fresh one near
    /// the prior, given the hazard's weight at every step) do not pull as
    /// they pull the mean.
    pub pole_mass_median: T,
    /// The median of `l` (m), as [`pole_mass_median`](Self::pole_mass_median)
    /// (the delta method per hypothesis).
    pub pole_length_median: T,
}

/// One hypothesis' belief over `θ_nom = [m_p, m_p·l]`, an input of
/// [`PhysicalEstimate::from_mixture`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Component<T> {
    /// Weight (need not be normalized; ≥ 0).
    pub weight: T,
    /// Mean of `[m_p, m_p·l]`.
    pub mean: Vector2<T>,
    /// Covariance of `[m_p, m_p·l]`.
    pub cov: Matrix2<T>,
    /// Degrees of freedom of a Student-t belief; `∞` for a Gaussian.
    pub dof: T,
}

/// The one-sided 95% quantile of Student's t with `dof` degrees of freedom
/// (`Z90` at `dof = ∞`), by the Cornish–Fisher expansion in `1/dof` to fourth
/// order: within 3e-4 of the exact quantile for `dof ≥ 4`, 3e-6 for `dof ≥ 10`.
pub fn t_quantile95<T: Real>(dof: T) -> T {
    let z = Z90;
    let (z2, z3) = (z * z, z * z * z);
    let (z5, z7, z9) = (z3 * z2, z3 * z2 * z2, z3 * z3 * z3);
    let g1 = (z3 + z) / 4.0;
    let g2 = (5.0 * z5 + 16.0 * z3 + 3.0 * z) / 96.0;
    let g3 = (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / 384.0;
    let g4 = (79.0 * z9 + 776.0 * z7 + 1482.0 * z5 - 1920.0 * z3 - 945.0 * z) / 92160.0;
    let inv = if dof.finite() { T::one() / dof } else { T::zero() };
    T::lit(z) + inv * (T::lit(g1) + inv * (T::lit(g2) + inv * (T::lit(g3) + inv * T::lit(g4))))
}

/// The standard normal distribution function and density at `x`, from one
/// exponential: `Φ(x) = 1 − φ(x)·(b₁t + … + b₅t⁵)`, `t = 1/(1 + 0.2316419·|x|)`
/// (a classical polynomial fit, absolute error below 7.5e-8 everywhere). The
/// exponential is the crate's branch-free one
/// ([`crate::scalar::exp_nonpositive`]): the quantile solver evaluates this
/// for every component at each of its iterations.
fn normal_cdf_pdf<T: Real>(x: T) -> (T, T) {
    let b = [0.319_381_530, -0.356_563_782, 1.781_477_937, -1.821_255_978, 1.330_274_429];
    let a = x.abs();
    let t = T::one() / (T::one() + T::lit(0.231_641_9) * a);
    let pdf = T::lit(0.398_942_280_401_432_7) * crate::scalar::exp_nonpositive(-T::lit(0.5) * x * x);
    let poly = t * b.iter().rev().fold(T::zero(), |acc, &bi| T::lit(bi) + t * acc);
    let tail = pdf * poly;
    (if x >= T::zero() { T::one() - tail } else { tail }, pdf)
}

/// The standard normal distribution function ([`normal_cdf_pdf`]).
#[cfg(test)]
fn normal_cdf<T: Real>(x: T) -> T {
    normal_cdf_pdf(x).0
}

/// The factor from a component's standard deviation to the σ of the
/// Gaussian with the same 90% quantiles: 1 for a Gaussian (`dof = ∞`), and
/// for a Student-t with `dof = ν > 2` degrees of freedom, whose variance is
/// `scale·ν/(ν−2)`, `t₉₅(ν)·sqrt((ν−2)/ν)/z₉₅`.
fn t_matched_factor<T: Real>(dof: T) -> T {
    if dof.finite() { t_quantile95(dof) / T::lit(Z90) * ((dof - T::lit(2.0)) / dof).sqrt() } else { T::one() }
}

/// The 90% interval `(5%, 95%)` of a mixture of `n` scalar components,
/// `comp(j) = (w_j, μ_j, var_j, ν_j)` (weights normalized, ≥ 0): each a
/// Gaussian of variance `var_j` (`ν_j = ∞`) or a Student-t of variance
/// `var_j` and `ν_j > 2` degrees of freedom, matched at its 90% quantiles
/// as in [`PhysicalEstimate::from_mixture`]. One component gives its own
/// quantiles, `μ ± t₉₅(ν)·sqrt(var·(ν−2)/ν)` (`μ ± 1.645·sqrt(var)` for a
/// Gaussian). No allocation.
pub(crate) fn mixture_interval90<T: Real>(n: usize, comp: impl Fn(usize) -> (T, T, T, T)) -> (T, T) {
    let z = T::lit(Z90);
    let [lo, hi] = mixture_quantiles(n, comp, [(T::lit(0.05), -z), (T::lit(0.95), z)]);
    (lo, hi)
}

/// The median of the mixture of [`mixture_interval90`] (the same components,
/// matched the same way): a component's own mean when there is one. No
/// allocation.
pub(crate) fn mixture_median<T: Real>(n: usize, comp: impl Fn(usize) -> (T, T, T, T)) -> T {
    mixture_quantiles(n, comp, [(T::lit(0.5), T::zero())])[0]
}

/// [`mixture_interval90`] and [`mixture_median`] of the same components,
/// each matched once for the three quantiles: the same numbers, bit for bit.
pub(crate) fn mixture_interval90_median<T: Real>(n: usize, comp: impl Fn(usize) -> (T, T, T, T)) -> ((T, T), T) {
    let z = T::lit(Z90);
    let [lo, hi, median] =
        mixture_quantiles(n, comp, [(T::lit(0.05), -z), (T::lit(0.95), z), (T::lit(0.5), T::zero())]);
    ((lo, hi), median)
}

/// Mixtures of up to this many components are matched into a table on the
/// stack once per read-out; the quantile solver then reads the table at
/// each of its distribution-function evaluations instead of matching every
/// component again (a Student-t quantile, a square root and, for `l`, the
/// delta method per component and evaluation). Larger mixtures are matched
/// on the fly, with the same numbers.
const MATCHED_TABLE: usize = 32;

/// The quantiles `(p, z_p)` of the mixture of `comp`'s components, each
/// matched ([`matched_component`]) once when there are several and they fit
/// a table.
fn mixture_quantiles<T: Real, const Q: usize>(
    n: usize,
    comp: impl Fn(usize) -> (T, T, T, T),
    quantiles: [(T, T); Q],
) -> [T; Q] {
    // One component needs no table: `solve_quantile` reads it once.
    if n > 1 && n <= MATCHED_TABLE {
        let mut table = [Matched { w: T::zero(), mu: T::zero(), sd: T::one(), inv_sd: T::one() }; MATCHED_TABLE];
        for (j, slot) in table.iter_mut().enumerate().take(n) {
            *slot = matched_component(comp(j));
        }
        let table = &table;
        quantiles.map(|(p, z)| mixture_quantile(n, |j| table[j], p, z))
    } else {
        let matched = |j| matched_component(comp(j));
        quantiles.map(|(p, z)| mixture_quantile(n, matched, p, z))
    }
}

/// A mixture component as the quantile solver reads it: a Gaussian of
/// weight `w`, mean `mu` and standard deviation `sd` (> 0), with `1/sd`.
/// A weight of at most 1e-9, which moves the distribution function by less
/// than its own error, is held as 0.
#[derive(Debug, Clone, Copy)]
struct Matched<T> {
    w: T,
    mu: T,
    sd: T,
    inv_sd: T,
}

impl<T: Real> Matched<T> {
    fn new(w: T, mu: T, sd: T) -> Self {
        Self { w: if w > T::lit(1e-9) { w } else { T::zero() }, mu, sd, inv_sd: T::one() / sd }
    }
}

/// `(w, μ, var, ν)` as the Gaussian `(w, μ, σ)` with the component's 90%
/// quantiles (σ kept positive).
fn matched_component<T: Real>((w, mu, var, dof): (T, T, T, T)) -> Matched<T> {
    let tiny = T::default_epsilon();
    Matched::new(w, mu, (var.max(T::zero()).sqrt() * t_matched_factor(dof)).max(tiny * mu.abs() + tiny))
}

/// The `p` quantile of the mixture `Σ w_j N(μ_j, σ_j²)` of `n` components
/// (`comp(j)`, weights normalized): Newton's method on the distribution
/// function, kept inside the bracket that the components' own quantiles
/// give (`z_p` is the standard normal quantile of `p`). No allocation.
fn mixture_quantile<T: Real>(n: usize, comp: impl Fn(usize) -> Matched<T>, p: T, z_p: T) -> T {
    solve_quantile(n, comp, p, z_p).0
}

/// [`mixture_quantile`] and the number of distribution-function evaluations it took.
fn solve_quantile<T: Real>(n: usize, comp: impl Fn(usize) -> Matched<T>, p: T, z_p: T) -> (T, usize) {
    if n == 1 {
        let c = comp(0);
        return (c.mu + z_p * c.sd, 0);
    }
    let (mut lo, mut hi) = (T::lit(f64::INFINITY), T::lit(f64::NEG_INFINITY));
    let (mut q, mut sd_min) = (T::zero(), T::lit(f64::INFINITY));
    let (mut heaviest, mut at_heaviest) = (T::zero(), T::zero());
    for j in 0..n {
        let c = comp(j);
        if c.w == T::zero() {
            continue;
        }
        let qj = c.mu + z_p * c.sd;
        lo = lo.min(qj);
        hi = hi.max(qj);
        q += c.w * qj;
        sd_min = sd_min.min(c.sd);
        if c.w > heaviest {
            (heaviest, at_heaviest) = (c.w, qj);
        }
    }
    // A component with most of the weight (a settled run-length hypothesis)
    // holds the quantile near its own; the weighted average can sit far out
    // in its tails, where its density gives Newton nothing to go on.
    if heaviest >= T::lit(0.5) {
        q = at_heaviest;
    }
    // The distribution function is good to ~1e-7 (`normal_cdf_pdf`), so the
    // quantile is good to ~1e-7 of the narrowest component's σ: stop there.
    let tol = (T::default_epsilon() * T::lit(8.0) * q.abs()).max(T::lit(1e-7) * sd_min);
    let mut evaluations = 0;
    for _ in 0..60 {
        evaluations += 1;
        // Four partial sums, one per component modulo 4, so that the loop
        // runs without a chain of dependent additions (and in vectors
        // where the compiler can); a zero weight adds zero.
        let (mut f, mut dens) = ([T::zero(); 4], [T::zero(); 4]);
        for j in 0..n {
            let c = comp(j);
            let (cdf, pdf) = normal_cdf_pdf((q - c.mu) * c.inv_sd);
            f[j % 4] += c.w * cdf;
            dens[j % 4] += c.w * pdf * c.inv_sd;
        }
        let f = (f[0] + f[1]) + (f[2] + f[3]) - p;
        let dens = (dens[0] + dens[1]) + (dens[2] + dens[3]);
        if f < T::zero() {
            lo = q;
        } else {
            hi = q;
        }
        let newton = q - f / dens;
        let next = if newton > lo && newton < hi { newton } else { T::lit(0.5) * (lo + hi) };
        let done = (next - q).abs() <= tol || hi - lo <= tol;
        q = next;
        if done {
            break;
        }
    }
    (q, evaluations)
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
        let (pole_mass, pole_length) = (t0, t1 / t0);
        let pole_mass_std = cov[(0, 0)].max(T::zero()).sqrt();
        let pole_length_std = var_l.max(T::zero()).sqrt();
        let (hm, hl) = (T::lit(Z90) * pole_mass_std, T::lit(Z90) * pole_length_std);
        Self {
            pole_mass,
            pole_length,
            pole_mass_std,
            pole_length_std,
            pole_mass_interval: (pole_mass - hm, pole_mass + hm),
            pole_length_interval: (pole_length - hl, pole_length + hl),
            pole_mass_median: pole_mass,
            pole_length_median: pole_length,
        }
        .checked()
    }

    /// The read-out with a model's systematic error added
    /// (`docs/design.md#physical-read-out`): with `f = floor.relative_std`,
    /// each standard deviation becomes `√(std² + (f·|x|)²)` and each side
    /// of each 90% interval `√(side² + (1.645·f·|x|)²)`, `x` the median
    /// (the point estimate that goes with the intervals, which lies inside
    /// them; the mean may not under a mixture). A zero floor returns the read-out unchanged, bit for bit;
    /// the widened interval always contains the original one.
    ///
    /// ```
    /// use nalgebra::{Matrix2, Vector2};
    /// use physalpaca::physical::PhysicalEstimate;
    /// use physalpaca::weights::PhysicalFloor;
    /// let est = PhysicalEstimate::from_nominal(&Vector2::new(0.2f64, 0.16), &Matrix2::new(9e-6, 0.0, 0.0, 1e-6))?;
    /// let wide = est.widened(&PhysicalFloor { relative_std: [0.02, 0.0] });
    /// // σ_m = 0.003 and 2% of 0.2 kg = 0.004 add in quadrature to 0.005.
    /// assert!((wide.pole_mass_std - 0.005).abs() < 1e-12);
    /// assert!(wide.pole_mass_interval.0 < est.pole_mass_interval.0);
    /// assert_eq!(wide.pole_length_interval, est.pole_length_interval);
    /// # Ok::<(), physalpaca::Error>(())
    /// ```
    #[must_use]
    pub fn widened(&self, floor: &PhysicalFloor) -> Self {
        let [fm, fl] = floor.relative_std.map(T::lit);
        // `x ± √(side² + h²)`, with h = 0 exactly the old side.
        let widen = |x: T, std: T, (lo, hi): (T, T), f: T| {
            if f == T::zero() {
                return (std, (lo, hi));
            }
            let s = f * x.abs();
            let h = T::lit(Z90) * s;
            let side = |d: T| (d * d + h * h).sqrt();
            ((std * std + s * s).sqrt(), (x - side(x - lo), x + side(hi - x)))
        };
        let (pole_mass_std, pole_mass_interval) =
            widen(self.pole_mass_median, self.pole_mass_std, self.pole_mass_interval, fm);
        let (pole_length_std, pole_length_interval) =
            widen(self.pole_length_median, self.pole_length_std, self.pole_length_interval, fl);
        Self { pole_mass_std, pole_length_std, pole_mass_interval, pole_length_interval, ..*self }
    }

    /// Refuses a read-out with a non-finite number in it.
    fn checked(self) -> Result<Self> {
        let (m, l) = (self.pole_mass_interval, self.pole_length_interval);
        let (a, b) = (self.pole_mass_median, self.pole_length_median);
        if [self.pole_mass, self.pole_length, self.pole_mass_std, self.pole_length_std, m.0, m.1, l.0, l.1, a, b]
            .iter()
            .all(|x| x.finite())
        {
            Ok(self)
        } else {
            Err(Error::NumericalFailure { during: "physical read-out" })
        }
    }

    /// The read-out of a mixture of beliefs (the run-length hypotheses of
    /// change detection; one component for a plain posterior): the point
    /// estimates and standard deviations of [`from_nominal`](Self::from_nominal)
    /// on the moment-matched mixture, and the intervals from the mixture's
    /// own 5% and 95% quantiles, each component a Gaussian or, with finite
    /// `dof`, a Student-t matched at its 90% quantiles, and the medians from
    /// its 50% quantiles. The length uses each component's delta method.
    /// One Gaussian component gives exactly `from_nominal`.
    ///
    /// ```
    /// use nalgebra::{Matrix2, Vector2};
    /// use physalpaca::physical::{Component, PhysicalEstimate};
    /// let tight = Component { weight: 0.97, mean: Vector2::new(0.2f64, 0.16), cov: Matrix2::new(1e-6, 0.0, 0.0, 1e-6), dof: f64::INFINITY };
    /// let stray = Component { weight: 0.03, mean: Vector2::new(0.4, 0.2), cov: Matrix2::new(1e-2, 0.0, 0.0, 1e-2), dof: 8.0 };
    /// let est = PhysicalEstimate::from_mixture(&[tight, stray])?;
    /// let (lo, hi) = est.pole_mass_interval90();
    /// // The improbable hypothesis widens the moment-matched std far more than the interval.
    /// assert!(hi - lo < 2.0 * 1.645 * est.pole_mass_std);
    /// # Ok::<(), physalpaca::Error>(())
    /// ```
    pub fn from_mixture(components: &[Component<T>]) -> Result<Self> {
        let total = components.iter().fold(T::zero(), |acc, c| acc + c.weight);
        if components.is_empty() || !(total.finite() && total > T::zero()) {
            return Err(Error::InvalidArgument {
                argument: "components",
                expected: "at least one, weights >= 0 with a positive finite sum",
            });
        }
        let mut mean = Vector2::zeros();
        for c in components {
            if !(c.weight.finite() && c.weight >= T::zero() && c.dof > T::lit(2.0)) {
                return Err(Error::InvalidArgument { argument: "components", expected: "weights >= 0 and dof > 2" });
            }
            check_all_finite(&c.mean, "mean")?;
            check_all_finite(&c.cov, "cov")?;
            mean += c.mean * (c.weight / total);
        }
        let mut cov = Matrix2::zeros();
        for c in components {
            let d = c.mean - mean;
            cov += (c.cov + d * d.transpose()) * (c.weight / total);
        }
        let mut est = Self::from_nominal(&mean, &cov)?;
        if let [only] = components
            && !only.dof.finite()
        {
            return Ok(est);
        }
        // Each component a Gaussian with the component's 90% quantiles
        // (`mixture_interval90`); the length's variance by its delta method.
        let n = components.len();
        let mass = |j: usize| {
            let c = &components[j];
            (c.weight / total, c.mean[0], c.cov[(0, 0)], c.dof)
        };
        let length = |j: usize| {
            let c = &components[j];
            let (t0, t1) = (c.mean[0], c.mean[1]);
            let grad = Vector2::new(-t1 / (t0 * t0), T::one() / t0);
            (c.weight / total, t1 / t0, (grad.transpose() * c.cov * grad)[0], c.dof)
        };
        (est.pole_mass_interval, est.pole_mass_median) = mixture_interval90_median(n, mass);
        (est.pole_length_interval, est.pole_length_median) = mixture_interval90_median(n, length);
        est.checked()
    }

    /// `std(m_p) / |m_p|`: above 0.1 the delta method for `l` is unreliable.
    pub fn pole_mass_relative_std(&self) -> T {
        self.pole_mass_std / self.pole_mass.abs()
    }

    /// The 90% interval of `m_p` (kg): [`pole_mass_interval`](Self::pole_mass_interval).
    pub fn pole_mass_interval90(&self) -> (T, T) {
        self.pole_mass_interval
    }

    /// The 90% interval of `l` (m): [`pole_length_interval`](Self::pole_length_interval).
    pub fn pole_length_interval90(&self) -> (T, T) {
        self.pole_length_interval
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
    fn t_quantile_matches_tables() {
        // One-sided 95% quantiles of Student's t (standard tables).
        for (dof, exact, tol) in [
            (4.0, 2.131_846_786, 3e-4),
            (5.0, 2.015_048_373, 1e-4),
            (10.0, 1.812_461_123, 3e-6),
            (30.0, 1.697_260_887, 1e-6),
            (100.0, 1.660_234_326, 1e-7),
        ] {
            let t: f64 = t_quantile95(dof);
            assert!((t - exact).abs() < tol, "dof {dof}: {t} vs {exact}");
        }
        assert!((t_quantile95(f64::INFINITY) - Z90).abs() < 1e-15);
    }

    #[test]
    fn normal_cdf_matches_known_values() {
        for (x, p) in [(0.0f64, 0.5), (-1.0, 0.158_655_253_931_457), (Z90, 0.95), (-3.0, 0.001_349_898_031_630)] {
            let c = normal_cdf(x);
            assert!((c - p).abs() < 1.2e-7 * p.max(1.0 - p), "{x}: {c} vs {p}");
        }
    }

    #[test]
    fn one_gaussian_component_is_the_plain_read_out() {
        let mean = Vector2::new(0.3f64, 0.27);
        let cov = Matrix2::new(4e-4, 1e-4, 1e-4, 9e-4);
        let plain = PhysicalEstimate::from_nominal(&mean, &cov).unwrap();
        let one = PhysicalEstimate::from_mixture(&[Component { weight: 2.0, mean, cov, dof: f64::INFINITY }]).unwrap();
        assert_eq!(plain, one);
        let (lo, hi) = plain.pole_mass_interval90();
        assert!((hi - lo - 2.0 * Z90 * 0.02).abs() < 1e-15);
    }

    #[test]
    fn one_student_t_component_uses_its_quantile() {
        let (mean, cov, dof) = (Vector2::new(0.3f64, 0.27), Matrix2::new(4e-4, 0.0, 0.0, 9e-4), 6.0);
        let est = PhysicalEstimate::from_mixture(&[Component { weight: 1.0, mean, cov, dof }]).unwrap();
        let half = t_quantile95(dof) * (4e-4f64 * (dof - 2.0) / dof).sqrt();
        let (lo, hi) = est.pole_mass_interval90();
        assert!((lo - (0.3 - half)).abs() < 1e-14 && (hi - (0.3 + half)).abs() < 1e-14, "{lo} {hi} vs ±{half}");
        // A t with 6 dof matched in variance has a narrower 90% interval than the Gaussian.
        assert!(hi - lo < 2.0 * Z90 * est.pole_mass_std);
    }

    #[test]
    fn mixture_intervals_cover_90_percent_of_the_mixture() {
        // Three Gaussian hypotheses; sampled coverage of the quantile interval
        // is 0.90 (binomial std 0.0005 at this n), each tail 0.05.
        let comps = [
            Component {
                weight: 0.7,
                mean: Vector2::new(0.30f64, 0.27),
                cov: Matrix2::new(1e-4, 2e-5, 2e-5, 4e-4),
                dof: f64::INFINITY,
            },
            Component {
                weight: 0.25,
                mean: Vector2::new(0.36, 0.40),
                cov: Matrix2::new(4e-4, 0.0, 0.0, 9e-4),
                dof: f64::INFINITY,
            },
            Component {
                weight: 0.05,
                mean: Vector2::new(0.15, 0.30),
                cov: Matrix2::new(1e-3, 0.0, 0.0, 1e-3),
                dof: f64::INFINITY,
            },
        ];
        let est = PhysicalEstimate::from_mixture(&comps).unwrap();
        let mut rng = Rng::new(14);
        let n = 400_000;
        let (mut below_m, mut above_m, mut below_l, mut above_l) = (0u32, 0u32, 0u32, 0u32);
        let (mut under_median_m, mut under_median_l) = (0u32, 0u32);
        let (cm, cl) = (est.pole_mass_interval90(), est.pole_length_interval90());
        for _ in 0..n {
            let u = rng.uniform_in(0.0, 1.0);
            let c = if u < 0.7 {
                &comps[0]
            } else if u < 0.95 {
                &comps[1]
            } else {
                &comps[2]
            };
            let m = c.mean[0] + c.cov[(0, 0)].sqrt() * rng.normal();
            // The length of a component is read by its delta method: sample that Gaussian.
            let (t0, t1) = (c.mean[0], c.mean[1]);
            let g = Vector2::new(-t1 / (t0 * t0), 1.0 / t0);
            let l = t1 / t0 + (g.transpose() * c.cov * g)[0].sqrt() * rng.normal();
            below_m += u32::from(m < cm.0);
            above_m += u32::from(m > cm.1);
            below_l += u32::from(l < cl.0);
            above_l += u32::from(l > cl.1);
            under_median_m += u32::from(m < est.pole_mass_median);
            under_median_l += u32::from(l < est.pole_length_median);
        }
        for (name, count) in [("m below", below_m), ("m above", above_m), ("l below", below_l), ("l above", above_l)] {
            let share = f64::from(count) / f64::from(n);
            assert!((share - 0.05).abs() < 0.002, "{name}: {share}");
        }
        // Half of the mixture lies below its median (binomial std 0.0008).
        for (name, count) in [("m median", under_median_m), ("l median", under_median_l)] {
            let share = f64::from(count) / f64::from(n);
            assert!((share - 0.5).abs() < 0.003, "{name}: {share}");
        }
        // The moment-matched ±1.645 std would be wider than the quantile interval here.
        assert!(cm.1 - cm.0 < 2.0 * Z90 * est.pole_mass_std);
    }

    #[test]
    fn mixture_quantile_converges_in_a_few_newton_steps() {
        // Well separated, overlapping and lopsided mixtures alike.
        for comps in [
            [(0.7, 0.30f64, 0.01), (0.25, 0.36, 0.02), (0.05, 0.15, 0.03)],
            [(0.5, 0.30, 0.01), (0.5, 0.30001, 0.01), (0.0, 0.5, 0.1)],
            [(0.999, 0.30, 0.001), (0.0005, 0.9, 0.2), (0.0005, -0.4, 0.2)],
        ] {
            for (p, z) in [(0.05, -Z90), (0.5, 0.0), (0.95, Z90)] {
                let (q, evals) = solve_quantile(3, |j| Matched::new(comps[j].0, comps[j].1, comps[j].2), p, z);
                let f: f64 = comps.iter().map(|&(w, mu, sd)| w * normal_cdf((q - mu) / sd)).sum();
                assert!((f - p).abs() < 1e-6, "F(q) = {f} for p = {p}");
                assert!(evals <= 16, "{evals} evaluations for {comps:?}, p = {p}");
            }
        }
        // What a long run under change detection holds: one settled
        // hypothesis (σ 1e-4 of the value) and fresh ones near the prior,
        // far out in its tails, whose weights pull the weighted mean away.
        let mut comps = [(0.0f64, 0.0f64, 0.0f64); 16];
        comps[0] = (0.95, 0.20, 2e-5);
        for (j, c) in comps.iter_mut().enumerate().skip(1) {
            *c = (0.05 / 15.0, 0.30 - 0.004 * j as f64, 0.02 + 0.002 * j as f64);
        }
        for (p, z) in [(0.05, -Z90), (0.5, 0.0), (0.95, Z90)] {
            let (q, evals) = solve_quantile(16, |j| Matched::new(comps[j].0, comps[j].1, comps[j].2), p, z);
            let f: f64 = comps.iter().map(|&(w, mu, sd)| w * normal_cdf((q - mu) / sd)).sum();
            assert!((f - p).abs() < 1e-6, "F(q) = {f} for p = {p}");
            assert!(evals <= 8, "{evals} evaluations for the settled mixture, p = {p}");
        }
    }

    #[test]
    fn an_improbable_hypothesis_pulls_the_mean_out_of_the_interval_but_not_the_median() {
        // A settled hypothesis and a fresh one near the prior at 3% weight
        // (about what the hazard gives a fresh hypothesis at every step).
        let settled = Component {
            weight: 0.97,
            mean: Vector2::new(0.2f64, 0.16),
            cov: Matrix2::new(1e-6, 0.0, 0.0, 1e-6),
            dof: 30.0,
        };
        let fresh = Component { weight: 0.03, mean: Vector2::new(0.4, 0.3), cov: Matrix2::identity() * 1e-2, dof: 5.0 };
        let est = PhysicalEstimate::from_mixture(&[settled, fresh]).unwrap();
        let ((lo, hi), (llo, lhi)) = (est.pole_mass_interval, est.pole_length_interval);
        // The mean is 0.2 + 0.03·0.2 = 0.206, outside the ±0.0017 interval.
        assert!((est.pole_mass - 0.206).abs() < 1e-12 && est.pole_mass > hi, "{est:?}");
        assert!(lo < est.pole_mass_median && est.pole_mass_median < hi);
        assert!(llo < est.pole_length_median && est.pole_length_median < lhi);
        // The fresh hypothesis, wide as it is, moves the median by well under
        // the settled one's standard deviation (1e-3).
        assert!((est.pole_mass_median - 0.2).abs() < 1e-4, "{}", est.pole_mass_median);
        assert!((est.pole_length_median - 0.8).abs() < 5e-4, "{}", est.pole_length_median);
        // One component: the median is the mean, bit for bit, Gaussian or not.
        for dof in [f64::INFINITY, 7.0] {
            let one = PhysicalEstimate::from_mixture(&[Component { dof, ..settled }]).unwrap();
            assert_eq!((one.pole_mass_median, one.pole_length_median), (one.pole_mass, one.pole_length));
        }
    }

    #[test]
    fn mixture_refuses_bad_components() {
        let ok = Component {
            weight: 1.0,
            mean: Vector2::new(0.3f64, 0.27),
            cov: Matrix2::identity() * 1e-4,
            dof: f64::INFINITY,
        };
        assert!(PhysicalEstimate::<f64>::from_mixture(&[]).is_err());
        assert!(PhysicalEstimate::from_mixture(&[Component { weight: -1.0, ..ok }]).is_err());
        assert!(PhysicalEstimate::from_mixture(&[Component { weight: 0.0, ..ok }]).is_err());
        assert!(PhysicalEstimate::from_mixture(&[ok, Component { dof: 2.0, ..ok }]).is_err());
        assert!(PhysicalEstimate::from_mixture(&[ok, Component { mean: Vector2::new(f64::NAN, 0.0), ..ok }]).is_err());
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

    #[test]
    fn a_floor_adds_in_quadrature_and_only_widens() {
        use crate::weights::PhysicalFloor;
        // A skewed mixture, whose interval is not symmetric about the mean.
        let tight =
            Component { weight: 0.8, mean: Vector2::new(0.3, 0.27), cov: Matrix2::new(4e-6, 0.0, 0.0, 4e-6), dof: 6.0 };
        let stray = Component {
            weight: 0.2,
            mean: Vector2::new(0.36, 0.3),
            cov: Matrix2::new(1e-4, 0.0, 0.0, 1e-4),
            dof: f64::INFINITY,
        };
        let e = PhysicalEstimate::from_mixture(&[tight, stray]).unwrap();
        assert_eq!(e.widened(&PhysicalFloor { relative_std: [0.0, 0.0] }), e);
        let (fm, fl) = (0.02, 0.05);
        let w = e.widened(&PhysicalFloor { relative_std: [fm, fl] });
        assert_eq!((w.pole_mass, w.pole_length), (e.pole_mass, e.pole_length));
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-14 * b.abs();
        // The floor scales with the median, the point estimate of the intervals.
        assert!(e.pole_mass_median < e.pole_mass - 1e-3, "{e:?}");
        assert!(close(w.pole_mass_std.powi(2), e.pole_mass_std.powi(2) + (fm * e.pole_mass_median).powi(2)));
        assert!(close(w.pole_length_std.powi(2), e.pole_length_std.powi(2) + (fl * e.pole_length_median).powi(2)));
        for ((x, (lo, hi)), ((_, (wlo, whi)), f)) in
            [(e.pole_mass_median, e.pole_mass_interval), (e.pole_length_median, e.pole_length_interval)]
                .into_iter()
                .zip(
                    [(w.pole_mass, w.pole_mass_interval), (w.pole_length, w.pole_length_interval)]
                        .into_iter()
                        .zip([fm, fl]),
                )
        {
            let h = Z90 * f * x;
            assert!(wlo < lo && whi > hi);
            assert!(close((x - wlo).powi(2), (x - lo).powi(2) + h * h));
            assert!(close((whi - x).powi(2), (hi - x).powi(2) + h * h));
        }
        // One parameter's floor leaves the other's read-out as it was.
        let only_m = e.widened(&PhysicalFloor { relative_std: [fm, 0.0] });
        assert_eq!((only_m.pole_length_std, only_m.pole_length_interval), (e.pole_length_std, e.pole_length_interval));
    }
}
