//! The force-space estimator (`docs/design.md#force-space`): the exact
//! inverse dynamics of the cart-pole, affine in physical parameters, as a
//! Bayesian regression with a 2-dimensional observation, inside the same
//! posterior and run-length machinery as every other estimator.
//!
//! Per transition `s —F→ s'`, with `a = Δv/dt`, `α = Δω/dt`,
//! `v̄ = (v+v')/2`:
//!
//! ```text
//! cart row:  F − m_c·a                  = m_p·a + (m_p·l)·Δ(ω cos θ)/dt + b_c·v̄ + μ_c·σ_v
//! pole row:  −avg(ẍ cos θ + g sin θ)    = l·α + β·Δθ/dt,       β = b_p / (m_p·l)
//! θ = [m_p, m_p·l, b_c, l, β, μ_c],   σ_v = (|v'| − |v|)/(v' − v)   (sgn v when v' = v)
//! ```
//!
//! Each row is its equation of motion averaged over the step
//! (`docs/design.md#force-space`): `a`, `α` and `Δθ/dt` are the exact
//! averages of `ẍ`, `θ̈` and `ω`; the cart row's moment term is exact
//! (`θ̈ cos θ − ω² sin θ = d(ω cos θ)/dt`, the momentum balance); `σ_v` is
//! the average of `sgn v` over the step when `v` changes linearly (the
//! Coulomb friction `μ_c·sgn v` of the cart, averaged across a reversal).
//! The pole row's left side is a quadrature inside the step: θ(t) the cubic
//! Hermite interpolant of θ and ω at both ends, and `ẍ(t)` what the cart
//! row makes of it, `a + c·(u(t) − avg u)` with `u = d(ω cos θ)/dt` and
//! the coupling `c = −m_p·l/(m_c + m_p)` from the current belief. On
//! noise-free runs the rows leave < 0.01% in `l` and `m_p`, fast spins
//! included (`tests/force_space.rs`). The midpoint form
//! `−(a cos θ̄ + g sin θ̄)·sinc(Δθ/2)`, exact for a constant ω and ẍ, left
//! 0.05–0.3% (up to 3% on fast spins after 1000 steps), a bias no amount
//! of data averages away; the rows of `inverse-ls` (`crate::lsq`) evaluate
//! the equations at the midpoint, off by O((ω·dt)²): 1.5% in `l` on fast
//! spins (|ω| > 8 rad/s). Here the rows get a prior (the training ranges),
//! a noise model (by default the unknown Normal-Inverse-Gamma scale) and
//! change detection.
//!
//! * **Read-out.** `l = θ₃` from the pole row, and `m_p = θ₁/θ₃`, i.e.
//!   `(m_p·l)/l`: the cart row's coefficient of `a`, `θ₀`, also absorbs
//!   mass that moves with the cart (a rod's `m/4`, a cart heavier than
//!   stated), the coefficient of the pole's moment `m_p·l` does not.
//! * **Errors in variables.** The regressors contain the measured
//!   accelerations, whose noise biases a least-squares fit toward zero
//!   (attenuation). [`Smoothing::Binomial`] passes both sides of every row
//!   through the same causal `(1, 2, 1)/4` filter over the last three
//!   transitions. The model is linear in θ, so the filtered rows hold
//!   exactly for a constant θ, and the acceleration noise drops 8×
//!   in variance (its differences telescope: `(n₊₂ + n₊₁ − n − n₋₁)/4dt`
//!   against `(n₊₁ − n)/dt`). [`Smoothing::Integral`] sums the cart row
//!   over the last [`CART_WINDOW`] transitions instead: its noise is the
//!   difference of sensor noise across the step alone, which the sum
//!   telescopes to white noise of two samples.
//! * **The rows' noise** ([`Smoothing::Whiten`]). Either filter leaves
//!   the update taking correlated noise of one fixed size as white, which
//!   over-states the uncertainty where the pendulum moves. The whitened
//!   rows carry the sensor noise ([`SENSOR_NOISE_VAR`] on `v`, `θ`, `ω`)
//!   through both rows at each transition's state; the rows of consecutive
//!   transitions share the readings between them, and the innovations
//!   algorithm makes that moving average white, exactly: the recursive
//!   generalized least squares of the raw rows, restarted every
//!   [`WHITEN_WINDOW`] transitions under change detection (K > 1) and
//!   never with one hypothesis. It keeps the raw rows'
//!   errors-in-variables attenuation (about 0.03% of `l` at σ = 1e-2 under
//!   broadband forces, 0.6 of its standard deviation after 1000 steps).
//! * **The compensated rows** (the default, [`Smoothing::Compensated`]):
//!   the whitened rows with the attenuation's expected score removed from
//!   every hypothesis' mean after each update (bias-compensated least
//!   squares, to first order in the noise); a small process noise, in the
//!   units of the noise scale, covers what first order leaves.
//!
//! ```
//! use physalpaca::dynamics::{CartPole, CartPoleParams};
//! use physalpaca::force_space::{ForceEstimator, ForceSpaceEstimator};
//! use physalpaca::State;
//! let plant = CartPole::new(CartPoleParams::new(0.3, 0.9)?.with_damping(0.5, 0.02)?, 0.05, 4)?;
//! let mut est = ForceSpaceEstimator::<f64, 16>::standard()?;
//! let mut s = State::new(0.0, 0.0, 1.0, 0.0);
//! for k in 0..60 {
//!     let force = 5.0 * (0.7 * f64::from(k)).sin();
//!     let next = plant.step(&s, force)?;
//!     let step = est.update(&s, force, &next)?;
//!     assert!(!step.change_detected);
//!     s = next;
//! }
//! let pole = est.physical()?;
//! assert!((pole.pole_mass - 0.3).abs() < 0.01 && (pole.pole_length - 0.9).abs() < 0.01);
//! assert!((est.friction()?.cart_friction - 0.5).abs() < 0.05);
//! # Ok::<(), physalpaca::Error>(())
//! ```

use nalgebra::{Matrix2, RowVector4, SMatrix, SVector, Vector2};

use crate::changepoint::{ChangeConfig, RunLengthPosterior, Step};
use crate::dynamics::{CartPole, CartPoleParams};
use crate::lsq::check_transition;
use crate::nominal::NominalModel;
use crate::physical::{FrictionParams, PhysicalEstimate, prior_from_ranges};
use crate::posterior::{NoiseModel, Posterior};
use crate::scalar::wrap_angle;
use crate::simd::KernelPath;
use crate::{Error, Real, Result, State};

/// The number of parameters, `θ = [m_p, m_p·l, b_c, l, β, μ_c]`.
pub const FORCE_PARAMS: usize = 6;

/// The observation dimension: the cart row and the pole row.
pub const FORCE_ROWS: usize = 2;

/// The default `Σ_ε` of the two raw rows (row-major 2 × 2, N² and
/// (m/s²)²): what sensor noise of σ = 1e-3 on `v` and `ω` makes of them at
/// the middle of the training ranges. The finite-difference accelerations
/// carry noise of variance `s² = 2σ²/dt²` (8e-4 at dt = 0.05 s), which the
/// rows weigh by their coefficients of `a` and `α` at `m_p = 0.3 kg`,
/// `l = 1 m`, `m_c = 1 kg` and `E[cos² θ̄] = ½`:
///
/// ```text
/// cart:  ((m_c + m_p)² + (m_p l)²/2)·s² = 1.39e-3
/// pole:  (1/2 + l²)·s²                 = 1.20e-3
/// ```
///
/// The cross term averages out over the angle (it changes sign with
/// `cos θ̄`). Under the default unknown noise scale only the shape matters;
/// `tests/force_space.rs` checks it against the rows' residuals on data.
pub const FORCE_NOISE_COV: [f64; 4] = [1.39e-3, 0.0, 0.0, 1.20e-3];

/// The default process noise `q` of [`ForceSpaceEstimator::standard`]
/// (`P ← P + q·diag(P₀)` per step, in the units of the noise scale:
/// `θ | s ~ N(μ, s·(P + Q))`, [`Posterior::set_process_noise_scaled`]).
/// The whitened rows leave the intervals of the right width while θ is
/// constant, but the rows' noise also sits in their regressors, which
/// attenuates the fit by a share that grows with the sensor noise;
/// [`Smoothing::Compensated`] removes most of it, and a random walk in the
/// scale's units, which grows with the noise, covers the rest. The smallest
/// `q` that keeps every parameter coverage ≥ 0.80 at 20 transitions and
/// ≥ 0.85 at 100 and 1000 on tuning runs of their own seed
/// (`train/scripts/force_choose_q.py`: seed 16023, sines+steps at σ = 1e-3,
/// 3e-3, 1e-2 with and without friction, K = 16; the evaluation,
/// `docs/calibration.md`, uses other tasks): 1e-10 with the compensated
/// rows, 3e-9 with [`Smoothing::Whiten`] alone.
pub const DEFAULT_PROCESS_NOISE: f64 = 1e-10;

/// The hazard of the physics block's detector, [`ForceSpaceEstimator::default_change_config`]:
/// chosen by a rule fixed before the run (`train/scripts/force_choose_hazard.py`,
/// on tuning runs of their own seed, not the evaluation's): among the hazards
/// 0.03, 0.01, 0.003, 0.001 and 3e-4 whose K = 16 runs meet the detection
/// targets with a margin, the one whose 36 parameter-coverage cells lie
/// closest to [0.80, 0.95] (ties to the larger). Distances 0.600, 0.400,
/// 0.375, 0.350, 0.350; every hazard met the margins. The window and the
/// threshold are [`ChangeConfig::default`]'s.
pub const FORCE_HAZARD: f64 = 0.001;

/// The transitions the cart row is summed over under [`Smoothing::Integral`].
pub const CART_WINDOW: usize = 8;

/// The raw rows an estimator keeps for its filter: the last
/// `CART_WINDOW − 1` transitions.
pub(crate) const HISTORY: usize = CART_WINDOW - 1;

/// The name of the physics-only force-space estimator, `"force-physics"`.
pub const PHYSICS_NAME: &str = "force-physics";

/// The errors-in-variables correction of the rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Smoothing {
    /// Every transition's rows as they are.
    None,
    /// The causal `(1, 2, 1)/4` filter over the rows of the last three
    /// transitions (the first two steps use `r₀` and `(r₀ + r₁)/2`), with
    /// the noise covariance scaled by what the filter does to the
    /// acceleration noise: 1, 1/4, then 1/8.
    Binomial,
    /// The cart row summed over the last [`CART_WINDOW`] transitions, the
    /// pole row through the binomial filter (both rows through the binomial
    /// filter until `CART_WINDOW` transitions are held). The cart row's noise is the
    /// difference of velocity-sensor noise over the step (`F` is exact), so
    /// the sum telescopes: its noise is that of two samples `CART_WINDOW`
    /// steps apart, as large as one raw row's but white at the frequencies
    /// the pendulum moves at, where the raw or binomial rows' noise is
    /// nearly absent and the update, which takes it as white, over-states
    /// the uncertainty of `m_p·l` (the integral form of the equation of
    /// motion: velocities, not accelerations). The pole row also carries the
    /// angle noise through `g sin θ`, which a sum would accumulate.
    Integral,
    /// The rows whitened by the exact recursive generalized least squares
    /// of their noise: the sensor noise ([`SENSOR_NOISE_VAR`] on each of
    /// `v`, `θ`, `ω`) propagated through both rows at this transition's
    /// states and the most probable hypothesis' θ. A transition's rows
    /// share the sensor noise of its end with the next transition's
    /// start, so their noise is a moving average of order 1 whose
    /// coefficients move with the state; the innovations algorithm turns it
    /// into white noise of the covariance `V_k` the update uses:
    /// `Θ_k = C₁ₖ V_{k−1}⁻¹`, `r̃_k = r_k − Θ_k r̃_{k−1}` (both sides),
    /// `V_k = C₀ₖ − Θ_k V_{k−1} Θ_kᵀ`. With change detection (K > 1) it
    /// restarts every [`WHITEN_WINDOW`] transitions, so that a change of
    /// the plant leaves the rows within that many steps; with one
    /// hypothesis, which assumes no change, it never restarts: the exact
    /// generalized least squares of every row since the start (or reset).
    Whiten,
    /// [`Smoothing::Whiten`], with its errors-in-variables bias compensated
    /// (the default of [`ForceSpaceEstimator`]). The regressors carry the
    /// same sensor noise as the residual, so the score `Φ̃ᵀV⁻¹r̃` of a
    /// whitened row has the expectation `s·β` at the true θ, `β` from the
    /// covariance of the regressors' noise with the residual's (carried
    /// through the whitener's recursion, from the regressors' sensitivities), and
    /// the least-squares mean is pulled toward zero by `s·P·β` per row
    /// (attenuation). After each update every hypothesis' mean moves by
    /// `−ŝ·P·β`, `ŝ` its own noise-scale estimate: the bias-compensated
    /// least squares of the rows, to first order in the noise (the
    /// covariance is the whitened rows'). The columns after the six
    /// physical ones, if any, are taken as free of sensor noise. First
    /// order is not all of it: under the rows' differenced noise it
    /// over-states the bias of `m_p·l` (on a linearized model by about 2×,
    /// `docs/design.md`, "The compensated rows"), and the angle noise's
    /// share in `l` stays, so a smaller process noise still covers what is
    /// left.
    Compensated,
}

impl Smoothing {
    /// Whether the rows are whitened ([`Smoothing::Whiten`] or
    /// [`Smoothing::Compensated`]).
    pub fn whitens(self) -> bool {
        matches!(self, Self::Whiten | Self::Compensated)
    }
}

/// The variance of the sensor noise on each of `v`, `θ`, `ω` that
/// [`Smoothing::Whiten`] propagates through the rows (σ = 1e-3; under the
/// default unknown noise scale only its equal shape over the channels
/// matters).
pub const SENSOR_NOISE_VAR: f64 = 1e-6;

/// The transitions after which [`Smoothing::Whiten`] restarts in a belief
/// with change detection (K > 1; with K = 1 it does not restart).
pub const WHITEN_WINDOW: u8 = 8;

/// The sensitivity of a transition's two row residuals `y − Φθ` to the
/// sensor readings of `v`, `θ`, `ω` at its start and its end (columns in
/// the state's order, `x` zero), at θ (the first six entries of `theta`),
/// cart mass `m_c` and step `dt`, for the pole row of `coupling` ([`Obs::of`]).
/// Both in closed form; the pole row's left side through
/// [`pole_lhs_partials`] (the Hermite interpolant's ω carries the angles
/// over `dt`, and the quadrature's difference quotients carry them times
/// `c·ω/dt`: at fast spins as large as the rest of the row's sensitivity).
pub(crate) fn row_noise_jacobians<T: Real>(
    m_c: T,
    gravity: T,
    dt: T,
    state: &State<T>,
    next_state: &State<T>,
    theta: &[T],
    coupling: Option<T>,
) -> (SMatrix<T, FORCE_ROWS, 4>, SMatrix<T, FORCE_ROWS, 4>) {
    let half = T::lit(0.5);
    let (t0, t1, t2, t3, t4) = (theta[0], theta[1], theta[2], theta[3], theta[4]);
    let (s0, c0) = state[2].sin_cos();
    let (s1, c1) = next_state[2].sin_cos();
    let a = (next_state[1] - state[1]) / dt;
    let mass = m_c + t0;
    // cart: r = F − m_c a − θ₀ a − θ₁ Δ(ω cos θ)/dt − θ₂ v̄ − θ₅ σ_v
    let mut start = SMatrix::<T, FORCE_ROWS, 4>::zeros();
    let mut end = SMatrix::<T, FORCE_ROWS, 4>::zeros();
    start[(0, 1)] = mass / dt - half * t2;
    end[(0, 1)] = -mass / dt - half * t2;
    start[(0, 2)] = -t1 * state[3] * s0 / dt;
    end[(0, 2)] = t1 * next_state[3] * s1 / dt;
    start[(0, 3)] = t1 * c0 / dt;
    end[(0, 3)] = -t1 * c1 / dt;
    // pole: r = P(θ, ω at both ends, a) − θ₃ α − θ₄ Δθ/dt
    let [p_th0, p_th1, p_w0, p_w1, dp_da] = pole_lhs_partials(gravity, dt, state, next_state, a, coupling);
    start[(1, 1)] = -dp_da / dt;
    end[(1, 1)] = dp_da / dt;
    start[(1, 2)] = p_th0 + t4 / dt;
    end[(1, 2)] = p_th1 - t4 / dt;
    start[(1, 3)] = p_w0 + t3 / dt;
    end[(1, 3)] = p_w1 - t3 / dt;
    (start, end)
}

/// The row of `Φ` each physical column lives in (the cart row: `a`,
/// `Δ(ω cos θ)/dt`, `v̄`, `σ_v`; the pole row: `α`, `Δθ/dt`); the other row of
/// that column is zero.
const REGRESSOR_ROW: [usize; FORCE_PARAMS] = [0, 0, 0, 1, 1, 0];

/// One column's sensitivity to the readings at a transition's start and end
/// (of its one nonzero row, [`REGRESSOR_ROW`]; `x` zero).
pub(crate) type ColumnJacobian<T> = (RowVector4<T>, RowVector4<T>);

/// The sensitivities of a transition's regressors `Φ` (the six physical
/// columns) to the sensor readings of `v`, `θ`, `ω` at its start and its
/// end (in the state's order, `x` zero): `cols[k]` those of `Φ[r, k]`, `r =
/// REGRESSOR_ROW[k]`, in closed form. With [`row_noise_jacobians`] they give
/// the covariance between the regressors' noise and the residual's, the
/// errors-in-variables bias [`Smoothing::Compensated`] removes.
pub(crate) fn regressor_noise_jacobians<T: Real>(
    dt: T,
    state: &State<T>,
    next_state: &State<T>,
) -> [ColumnJacobian<T>; FORCE_PARAMS] {
    let (z, half, inv) = (T::zero(), T::lit(0.5), T::one() / dt);
    let (s0, c0) = state[2].sin_cos();
    let (s1, c1) = next_state[2].sin_cos();
    let (v0, v1) = (state[1], next_state[1]);
    let dv = v1 - v0;
    // σ_v = (|v₁| − |v₀|)/(v₁ − v₀): constant without a reversal.
    let (sv0, sv1) = if dv == z {
        (z, z)
    } else {
        let sigma = (v1.abs() - v0.abs()) / dv;
        ((sigma - v0.signum()) / dv, (v1.signum() - sigma) / dv)
    };
    let row = |x, v, th, w| RowVector4::new(x, v, th, w);
    [
        // cart row: a = Δv/dt, Δ(ω cos θ)/dt, v̄; pole row: α = Δω/dt, Δθ/dt; cart row: σ_v
        (row(z, -inv, z, z), row(z, inv, z, z)),
        (row(z, z, state[3] * s0 * inv, -c0 * inv), row(z, z, -next_state[3] * s1 * inv, c1 * inv)),
        (row(z, half, z, z), row(z, half, z, z)),
        (row(z, z, z, -inv), row(z, z, z, inv)),
        (row(z, z, -inv, z), row(z, z, inv, z)),
        (row(z, sv0, z, z), row(z, sv1, z, z)),
    ]
}

/// The filter's state: the raw rows of the last [`HISTORY`] transitions
/// (oldest first, the last `held` of them valid) and the whitener's.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(bound = ""))]
pub(crate) struct RowFilter<T: Real, const N: usize = FORCE_PARAMS> {
    pub(crate) history: [Obs<T, N>; HISTORY],
    pub(crate) held: u8,
    pub(crate) whitener: Whitener<T, N>,
}

impl<T: Real, const N: usize> RowFilter<T, N> {
    pub(crate) fn new() -> Self {
        Self { history: [Obs::zeros(); HISTORY], held: 0, whitener: Whitener::new() }
    }

    /// What an update can leave.
    #[cfg(feature = "serde")]
    pub(crate) fn is_valid(&self) -> bool {
        let finite = self.history.iter().all(|o| o.phi.iter().chain(o.y.iter()).all(|x| x.finite()));
        usize::from(self.held) <= HISTORY && finite && self.whitener.is_valid()
    }
}

/// The state of [`Smoothing::Whiten`]: the last whitened rows, their noise
/// covariance `V` (in units of [`SENSOR_NOISE_VAR`]) and the last
/// transition's sensitivity to the sensor noise at its end; for
/// [`Smoothing::Compensated`] also the covariance `X_k` of each whitened
/// regressor column's noise with the whitened residual's, and the last
/// transition's regressor sensitivities at its end.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(bound = ""))]
pub(crate) struct Whitener<T: Real, const N: usize = FORCE_PARAMS> {
    pub(crate) last: Obs<T, N>,
    pub(crate) var: Matrix2<T>,
    pub(crate) end: SMatrix<T, FORCE_ROWS, 4>,
    pub(crate) count: u8,
    /// `cross[k][(i, j)] = E[δΦ̃ᵢₖ δr̃ⱼ]` of the last whitened rows.
    pub(crate) cross: [Matrix2<T>; FORCE_PARAMS],
    /// `∂Φ[r, k]/∂z₁` of the last transition ([`REGRESSOR_ROW`]).
    pub(crate) cols_end: [RowVector4<T>; FORCE_PARAMS],
}

/// A transition's sensitivities to the sensor noise: of the residual
/// ([`row_noise_jacobians`]) and, for [`Smoothing::Compensated`], of the
/// regressors ([`regressor_noise_jacobians`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct NoiseJacobians<T: Real> {
    pub(crate) start: SMatrix<T, FORCE_ROWS, 4>,
    pub(crate) end: SMatrix<T, FORCE_ROWS, 4>,
    pub(crate) cols: Option<[ColumnJacobian<T>; FORCE_PARAMS]>,
}

/// `Σᵢⱼ aᵢⱼ bᵢⱼ`.
fn frobenius<T: Real>(a: &Matrix2<T>, b: &Matrix2<T>) -> T {
    a.component_mul(b).sum()
}

impl<T: Real, const N: usize> Whitener<T, N> {
    pub(crate) fn new() -> Self {
        Self {
            last: Obs::zeros(),
            var: Matrix2::zeros(),
            end: SMatrix::zeros(),
            count: 0,
            cross: [Matrix2::zeros(); FORCE_PARAMS],
            cols_end: [RowVector4::zeros(); FORCE_PARAMS],
        }
    }

    /// What an update can leave: finite numbers, a count inside the window
    /// and, once running, a symmetric positive definite `V`.
    #[cfg(feature = "serde")]
    pub(crate) fn is_valid(&self) -> bool {
        let v = &self.var;
        let finite = self
            .last
            .phi
            .iter()
            .chain(self.last.y.iter())
            .chain(v.iter())
            .chain(self.end.iter())
            .chain(self.cross.iter().flat_map(|m| m.iter()))
            .chain(self.cols_end.iter().flat_map(|m| m.iter()))
            .all(|x| x.finite());
        let spd = v[(0, 1)] == v[(1, 0)] && v[(0, 0)] > T::zero() && v.determinant() > T::zero();
        finite && self.count < WHITEN_WINDOW && (self.count == 0 || spd)
    }

    /// The whitened rows of `raw` with sensitivities `jac`, their noise
    /// covariance in units of [`SENSOR_NOISE_VAR`], the whitener after them
    /// and, when `jac` has the regressors' sensitivities, the expected score
    /// of the sensor noise in these rows, `βₖ = E[δΦ̃ₖᵀ V⁻¹ δr̃]` per unit
    /// noise scale (the errors-in-variables bias of the update's mean is
    /// `s·P·β`). Restarts (the rows as they are) when `count` is 0 and
    /// whenever the recursion would not be positive definite; with
    /// `windowed`, also every [`WHITEN_WINDOW`] transitions.
    fn whiten(
        &self,
        raw: &Obs<T, N>,
        jac: &NoiseJacobians<T>,
        windowed: bool,
    ) -> (Obs<T, N>, Matrix2<T>, Self, Option<[T; FORCE_PARAMS]>) {
        let (start, end) = (&jac.start, &jac.end);
        let c0 = start * start.transpose() + end * end.transpose();
        let c0 = (c0 + c0.transpose()) * T::lit(0.5);
        // E[δΦₖ δrᵀ] of this transition alone: nonzero in column k's row only.
        let own = |k: usize, (a, b): &ColumnJacobian<T>| {
            let mut x = Matrix2::zeros();
            x.set_row(REGRESSOR_ROW[k], &(a * start.transpose() + b * end.transpose()));
            x
        };
        let finish = |var: &Matrix2<T>, cross: [Matrix2<T>; FORCE_PARAMS]| {
            let inv = var.try_inverse().unwrap_or_else(Matrix2::zeros);
            (cross, core::array::from_fn(|k| frobenius(&inv, &cross[k])))
        };
        let cols_end = jac.cols.map_or([RowVector4::zeros(); FORCE_PARAMS], |c| c.map(|(_, b)| b));
        let restart = |c0: Matrix2<T>| {
            let (cross, beta) = match &jac.cols {
                Some(cols) => {
                    let (cross, beta) = finish(&c0, core::array::from_fn(|k| own(k, &cols[k])));
                    (cross, Some(beta))
                }
                None => ([Matrix2::zeros(); FORCE_PARAMS], None),
            };
            (*raw, c0, Self { last: *raw, var: c0, end: *end, count: 1, cross, cols_end }, beta)
        };
        if self.count == 0 {
            return restart(c0);
        }
        // Cov(r_k, r_{k−1}): the sensor noise at this start is the last end's.
        let c1 = start * self.end.transpose();
        let Some(inv) = self.var.try_inverse() else { return restart(c0) };
        let gain = c1 * inv;
        let var = c0 - gain * c1.transpose();
        let var = (var + var.transpose()) * T::lit(0.5);
        if !(var[(0, 0)] > T::zero() && var.determinant() > T::zero()) {
            return restart(c0);
        }
        let out = Obs { phi: raw.phi - gain * self.last.phi, y: raw.y - gain * self.last.y };
        let count = match self.count + 1 {
            c if c < WHITEN_WINDOW => c,
            _ if windowed => 0,
            // Running on: the count stays inside the window's range.
            _ => WHITEN_WINDOW - 1,
        };
        let (cross, beta) = match &jac.cols {
            Some(cols) => {
                // δΦ̃ₖ = δΦₖ − Θ δΦ̃ₖ₋₁ and δr̃ = δr − Θ δr̃₋₁; the older rows
                // share no reading with this transition's, so only the last
                // transition's end meets this one's start.
                let cross = core::array::from_fn(|k| {
                    let (r, (a, _)) = (REGRESSOR_ROW[k], &cols[k]);
                    let mut x = own(k, &cols[k]) + gain * self.cross[k] * gain.transpose();
                    // E[δΦₖ δr̃₋₁ᵀ] Θᵀ: this start meets the last end.
                    let back = a * self.end.transpose() * gain.transpose();
                    x.set_row(r, &(x.row(r) - back));
                    // Θ E[δΦ̃ₖ₋₁ δrᵀ]: the last end meets this start.
                    x -= gain.column(r) * (self.cols_end[k] * start.transpose());
                    x
                });
                let (cross, beta) = finish(&var, cross);
                (cross, Some(beta))
            }
            None => ([Matrix2::zeros(); FORCE_PARAMS], None),
        };
        (out, var, Self { last: out, var, end: *end, count, cross, cols_end }, beta)
    }
}

/// The form of the pole row's left side, `−avg(ẍ cos θ + g sin θ)` over
/// the step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum PoleRow {
    /// Quadrature inside the step: θ(t) the cubic Hermite interpolant of θ
    /// and ω at both ends, and `ẍ(t)` as the cart row makes it, with the
    /// coupling `−m_p·l/(m_c + m_p)` from the current belief (the default of
    /// [`ForceSpaceEstimator`]; exact to < 0.01% on noise-free runs).
    Quadrature,
    /// `−(a cos θ̄ + g sin θ̄)·sinc(Δθ/2)`: exact for a constant ω and ẍ
    /// over the step, off by O((ω·dt)²) otherwise (the default of
    /// [`LearnedForceEstimator`](crate::force_basis::LearnedForceEstimator),
    /// whose basis was trained on these rows).
    Midpoint,
}

/// One observation: the two rows `y = Φ θ + ε` over `N` columns (the
/// physical six, then any learned ones, `crate::force_basis`).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(bound = ""))]
pub(crate) struct Obs<T: Real, const N: usize = FORCE_PARAMS> {
    pub(crate) phi: SMatrix<T, FORCE_ROWS, N>,
    pub(crate) y: Vector2<T>,
}

impl<T: Real, const N: usize> Obs<T, N> {
    pub(crate) fn zeros() -> Self {
        Self { phi: SMatrix::zeros(), y: Vector2::zeros() }
    }

    /// `Σ wᵢ oᵢ`.
    fn blend(parts: &[(T, &Self)]) -> Self {
        let mut out = Self::zeros();
        for (w, o) in parts {
            out.phi += o.phi * *w;
            out.y += o.y * *w;
        }
        out
    }

    /// What `smoothing` makes of `raw` given the `held` valid rows at the end
    /// of `history` (oldest first): the rows to absorb and the factors on
    /// the noise covariance of the cart and the pole row (`None`: 1).
    pub(crate) fn filtered(
        smoothing: Smoothing,
        held: u8,
        history: &[Self; HISTORY],
        raw: Self,
    ) -> (Self, Option<Vector2<T>>) {
        let (half, quarter, eighth) = (T::lit(0.5), T::lit(0.25), T::lit(0.125));
        let last = &history[HISTORY - 1];
        let (binomial, factor) = match (smoothing, held) {
            (Smoothing::None, _) | (_, 0) => return (raw, None),
            (_, 1) => (Self::blend(&[(half, last), (half, &raw)]), quarter),
            _ => (Self::blend(&[(quarter, &history[HISTORY - 2]), (half, last), (quarter, &raw)]), eighth),
        };
        // Until a whole window is held, the integral filter is the binomial
        // one: partial sums from the first transition would all share its
        // sample's noise, which the update would count again and again.
        if smoothing == Smoothing::Binomial || usize::from(held) < HISTORY {
            return (binomial, Some(Vector2::new(factor, factor)));
        }
        // The cart row summed over the window: its noise stays that of one
        // raw row (it telescopes).
        let mut out = binomial;
        let mut cart_phi = raw.phi.row(0).into_owned();
        let mut cart_y = raw.y[0];
        for o in history {
            cart_phi += o.phi.row(0);
            cart_y += o.y[0];
        }
        out.phi.set_row(0, &cart_phi);
        out.y[0] = cart_y;
        (out, Some(Vector2::new(T::one(), factor)))
    }
}

impl<T: Real> Obs<T> {
    /// The rows of `state —force→ next_state` for a cart of mass
    /// `cart_mass`, gravity `gravity` and step `dt` (finite, unchecked):
    /// the averages over the step of both equations of motion, each term
    /// in a form that is exact, or exact when ω is constant over the step.
    ///
    /// `coupling`: `None` gives the pole row in its midpoint form,
    /// `−(a cos θ̄ + g sin θ̄)·sinc(Δθ/2)` (what the learned basis was
    /// trained on). `Some(c)`, with `c` an estimate of
    /// `−m_p·l/(m_c + m_p)`, gives the pole row by quadrature inside the
    /// step ([`pole_quadrature`]), exact to O(dt⁴) when `c` is right.
    pub(crate) fn of(
        cart_mass: T,
        gravity: T,
        dt: T,
        state: &State<T>,
        force: T,
        next_state: &State<T>,
        coupling: Option<T>,
    ) -> Self {
        let (z, half) = (T::zero(), T::lit(0.5));
        // Averages over the step: of ẍ and θ̈ exactly, of v by the trapezoid.
        let a = (next_state[1] - state[1]) / dt;
        let alpha = (next_state[3] - state[3]) / dt;
        let v = half * (state[1] + next_state[1]);
        let dtheta = wrap_angle(next_state[2] - state[2]);
        let omega = dtheta / dt;
        // m_p l (θ̈ cos θ − ω² sin θ) = m_p l · d(ω cos θ)/dt: exact.
        let (cos0, cos1) = (state[2].cos(), next_state[2].cos());
        let moment = (next_state[3] * cos1 - state[3] * cos0) / dt;
        let pole = pole_lhs(gravity, dt, state, next_state, (dtheta, cos0, cos1), a, coupling);
        let coulomb = mean_sign(state[1], next_state[1]);
        #[rustfmt::skip]
        let phi = SMatrix::<T, FORCE_ROWS, FORCE_PARAMS>::new(
            a, moment, v, z, z, coulomb,
            z, z, z, alpha, omega, z,
        );
        let y = Vector2::new(force - cart_mass * a, pole);
        Self { phi, y }
    }
}

/// The pole row's left side, `−avg(ẍ cos θ + g sin θ)` over the step, in
/// the form of `coupling` ([`Obs::of`]); `angles` are the wrapped Δθ and
/// the cosines of θ at both ends, `a` the cart's mean acceleration.
fn pole_lhs<T: Real>(
    gravity: T,
    dt: T,
    state: &State<T>,
    next_state: &State<T>,
    angles: (T, T, T),
    a: T,
    coupling: Option<T>,
) -> T {
    if let Some(c) = coupling {
        return pole_quadrature(gravity, dt, state, next_state, angles, a, c);
    }
    // The averages of cos θ and sin θ, exact for a constant ω:
    // cos θ̄ · sinc(Δθ/2) and sin θ̄ · sinc(Δθ/2).
    let (half, dtheta) = (T::lit(0.5), angles.0);
    let (sin, cos) = (state[2] + half * dtheta).sin_cos();
    let x = half * dtheta;
    let sinc = if x.abs() < T::lit(1e-4) { T::one() - x * x / T::lit(6.0) } else { x.sin() / x };
    -(a * cos + gravity * sin) * sinc
}

/// The partial derivatives of [`pole_lhs`] in θ at the start and the end,
/// ω at the start and the end, and the cart's mean acceleration `a`, in
/// closed form (forward differentiation of the same arithmetic).
fn pole_lhs_partials<T: Real>(
    gravity: T,
    dt: T,
    state: &State<T>,
    next_state: &State<T>,
    a: T,
    coupling: Option<T>,
) -> [T; 5] {
    let (half, two, three, four, six) = (T::lit(0.5), T::lit(2.0), T::lit(3.0), T::lit(4.0), T::lit(6.0));
    let dtheta = wrap_angle(next_state[2] - state[2]);
    let Some(c) = coupling else {
        // −(a cos θ̄ + g sin θ̄)·S(x), θ̄ = θ₀ + x, x = Δθ/2, S = sinc.
        let x = half * dtheta;
        let (sin, cos) = (state[2] + x).sin_cos();
        let (sinc, dsinc) = if x.abs() < T::lit(1e-4) {
            (T::one() - x * x / six, -x / three)
        } else {
            let (sx, cx) = x.sin_cos();
            (sx / x, (x * cx - sx) / (x * x))
        };
        let (f, df) = (a * cos + gravity * sin, gravity * cos - a * sin);
        // ∂θ̄/∂θ₀ = ∂θ̄/∂θ₁ = ½, ∂x/∂θ₀ = −½, ∂x/∂θ₁ = ½.
        let (p_th0, p_th1) = (-half * (df * sinc - f * dsinc), -half * (df * sinc + f * dsinc));
        return [p_th0, p_th1, T::zero(), T::zero(), -cos * sinc];
    };
    let (th0, w0, w1) = (state[2], state[3], next_state[3]);
    let th1 = th0 + dtheta;
    let (nodes, weights) = gauss_legendre3::<T>();
    // avg cos θ and the partials in (θ₀, θ₁, ω₀, ω₁) of it, avg sin θ and
    // avg(ω² sin θ cos θ).
    let mut mc = T::zero();
    let (mut dmc, mut dms, mut dmw) = ([T::zero(); 4], [T::zero(); 4], [T::zero(); 4]);
    for (s, wt) in nodes.into_iter().zip(weights) {
        let (s2, s3) = (s * s, s * s * s);
        let dth = [two * s3 - three * s2 + T::one(), three * s2 - two * s3, (s3 - two * s2 + s) * dt, (s3 - s2) * dt];
        let theta = dth[0] * th0 + dth[1] * th1 + dth[2] * w0 + dth[3] * w1;
        let k = six * (s2 - s) / dt;
        let dom = [k, -k, three * s2 - four * s + T::one(), three * s2 - two * s];
        let omega = k * (th0 - th1) + dom[2] * w0 + dom[3] * w1;
        let (sin, cos) = theta.sin_cos();
        mc += wt * cos;
        for i in 0..4 {
            dmc[i] -= wt * sin * dth[i];
            dms[i] += wt * cos * dth[i];
            dmw[i] += wt * (two * omega * sin * cos * dom[i] + omega * omega * (cos * cos - sin * sin) * dth[i]);
        }
    }
    let (s0, c0) = th0.sin_cos();
    let (s1, c1) = next_state[2].sin_cos();
    let mu = (w1 * c1 - w0 * c0) / dt;
    let dmu = [w0 * s0 / dt, -w1 * s1 / dt, -c0 / dt, c1 / dt];
    let dmuc = [
        two * w0 * c0 * s0 / dt + dmw[0],
        -two * w1 * c1 * s1 / dt + dmw[1],
        -c0 * c0 / dt + dmw[2],
        c1 * c1 / dt + dmw[3],
    ];
    // P = −(a·mc + c·(muc − mu·mc) + g·ms)
    let part = |i: usize| -(a * dmc[i] + c * (dmuc[i] - dmu[i] * mc - mu * dmc[i]) + gravity * dms[i]);
    [part(0), part(1), part(2), part(3), -mc]
}

/// 3-point Gauss–Legendre on [0, 1]: nodes ½ ∓ ½√(3/5) and ½, weights
/// 5/18, 8/18, 5/18 (the pole row's quadrature and its partials).
fn gauss_legendre3<T: Real>() -> ([T; 3], [T; 3]) {
    let r = T::lit(0.5) * T::lit(0.6).sqrt();
    ([T::lit(0.5) - r, T::lit(0.5), T::lit(0.5) + r], [T::lit(5.0 / 18.0), T::lit(8.0 / 18.0), T::lit(5.0 / 18.0)])
}

/// The pole row's left side, `−avg(ẍ cos θ + g sin θ)` over the step, by
/// quadrature inside it.
///
/// * θ(t) is the cubic Hermite interpolant of θ and ω at both ends (Δθ
///   wrapped); `avg(sin θ)` and `avg(cos θ)` are its 3-point
///   Gauss–Legendre averages.
/// * `ẍ` is not constant over the step: the cart row says
///   `(m_c + m_p)·ẍ = F − m_p·l·u` with `u = d(ω cos θ)/dt` (friction
///   aside), so `ẍ(t) = a + c·(u(t) − avg u)` with `c = −m_p·l/(m_c + m_p)`,
///   and `avg(ẍ cos θ) = a·avg(cos θ) + c·cov(u, cos θ)`.
/// * The covariance by parts, so that it needs no second derivative of the
///   noisy interpolant: `avg(u cos θ) = Δ(ω cos² θ)/dt + avg(ω² sin θ cos θ)`
///   and `avg(u) = Δ(ω cos θ)/dt`.
///
/// `angles` are the wrapped Δθ and the cosines of θ at both ends. On
/// noise-free runs this leaves < 0.01% in `l` and `m_p` where the midpoint
/// form leaves up to 0.35%, a bias no amount of data averages away
/// (`tests/force_space.rs`, `rows_stay_exact_on_fast_spins`).
fn pole_quadrature<T: Real>(
    gravity: T,
    dt: T,
    state: &State<T>,
    next_state: &State<T>,
    angles: (T, T, T),
    a: T,
    c: T,
) -> T {
    let (dtheta, c0, c1) = angles;
    let (th0, w0, w1) = (state[2], state[3], next_state[3]);
    let th1 = th0 + dtheta;
    let (nodes, weights) = gauss_legendre3::<T>();
    let (mut mean_cos, mut mean_sin, mut mean_w2sc) = (T::zero(), T::zero(), T::zero());
    for (s, wt) in nodes.into_iter().zip(weights) {
        let (s2, s3) = (s * s, s * s * s);
        let (two, three) = (T::lit(2.0), T::lit(3.0));
        let theta = (two * s3 - three * s2 + T::one()) * th0
            + (s3 - two * s2 + s) * dt * w0
            + (three * s2 - two * s3) * th1
            + (s3 - s2) * dt * w1;
        let (six, four) = (T::lit(6.0), T::lit(4.0));
        let omega =
            (six * (s2 - s) * (th0 - th1)) / dt + (three * s2 - four * s + T::one()) * w0 + (three * s2 - two * s) * w1;
        let (sin, cos) = theta.sin_cos();
        mean_cos += wt * cos;
        mean_sin += wt * sin;
        mean_w2sc += wt * omega * omega * sin * cos;
    }
    let mean_u = (w1 * c1 - w0 * c0) / dt;
    let mean_u_cos = (w1 * c1 * c1 - w0 * c0 * c0) / dt + mean_w2sc;
    -(a * mean_cos + c * (mean_u_cos - mean_u * mean_cos) + gravity * mean_sin)
}

/// The average of `sgn v` over a step in which `v` goes linearly from `v0`
/// to `v1`: `(|v1| − |v0|)/(v1 − v0)` (exactly ±1 without a reversal), and
/// `sgn v0` when they are equal.
fn mean_sign<T: Real>(v0: T, v1: T) -> T {
    let dv = v1 - v0;
    if dv == T::zero() {
        if v0 > T::zero() {
            T::one()
        } else if v0 < T::zero() {
            -T::one()
        } else {
            T::zero()
        }
    } else {
        (v1.abs() - v0.abs()) / dv
    }
}

/// The physical block in force space, with at most `K` run-length
/// hypotheses of change detection (`K = 1`: the plain posterior).
///
/// No allocation; `f32` or `f64`; every method that can refuse its input
/// returns `Err` and leaves the estimator unchanged.
///
/// With the feature `serde` its whole state saves and restores
/// (`save_state`, `from_state`; the kernel path is not part of it and
/// restores as [`KernelPath::auto`]).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(remote = "Self", bound = ""))]
pub struct ForceSpaceEstimator<T: Real, const K: usize = 1> {
    model: NominalModel<T>,
    smoothing: Smoothing,
    pole_row: PoleRow,
    /// The filter's raw rows and the whitener.
    filter: RowFilter<T>,
    /// The rows `y` the last update absorbed (after the filter).
    observed: Vector2<T>,
    belief: RunLengthPosterior<T, FORCE_PARAMS, K, FORCE_ROWS>,
    #[cfg_attr(feature = "serde", serde(skip, default = "KernelPath::auto"))]
    path: KernelPath,
}

#[cfg(feature = "serde")]
validated_serde!([T: Real, const K: usize] ForceSpaceEstimator<T, K>);

#[cfg(feature = "serde")]
impl<T: Real, const K: usize> ForceSpaceEstimator<T, K> {
    /// Refuses a restored filter history that no update writes (the model
    /// and the belief check themselves).
    fn check_state(&mut self) -> Result<()> {
        if self.filter.is_valid() && self.observed.iter().all(|x| x.finite()) {
            Ok(())
        } else {
            Err(crate::state::invalid("force-space filter history"))
        }
    }

    // state_len, save_state, from_state: the whole estimator (constants,
    // settings, filter history and belief), tied to its K.
    whole_state_methods!(ForceSpace, FORCE_PARAMS, K);
}

impl<T: Real, const K: usize> ForceSpaceEstimator<T, K> {
    /// The defaults: a cart of 1 kg, g = 9.81 m/s², dt = 0.05 s, the prior
    /// of [`Self::standard_prior`], [`FORCE_NOISE_COV`] under an unknown
    /// scale ([`NoiseModel::scaled`]), process noise
    /// [`DEFAULT_PROCESS_NOISE`] in the scale's units, [`Smoothing::Compensated`], [`PoleRow::Quadrature`] and
    /// [`Self::default_change_config`].
    pub fn standard() -> Result<Self> {
        Self::standard_with(Self::default_change_config())
    }

    /// The physics block's detector settings: [`ChangeConfig::default`]
    /// with the hazard [`FORCE_HAZARD`].
    pub fn default_change_config() -> ChangeConfig<T> {
        ChangeConfig { hazard: T::lit(FORCE_HAZARD), ..ChangeConfig::default() }
    }

    /// [`Self::standard`] with the change-detection settings `config`.
    pub fn standard_with(config: ChangeConfig<T>) -> Result<Self> {
        let (mean, cov) = Self::standard_prior()?;
        let mut est = Self::new(
            NominalModel::new(T::one(), T::lit(9.81), T::one(), T::lit(0.05))?,
            mean,
            cov,
            Matrix2::from_row_slice(&FORCE_NOISE_COV.map(T::lit)),
            config,
        )?;
        est.set_noise_model(NoiseModel::scaled())?;
        est.set_process_noise(T::lit(DEFAULT_PROCESS_NOISE))?;
        Ok(est)
    }

    /// The prior of `θ = [m_p, m_p·l, b_c, l, β, μ_c]` when `m_p ~ U[0.1, 0.5]`,
    /// `l ~ U[0.5, 1.5]`, `b_c ~ U[0, 1]`, `β ~ U[0, 1]` and `μ_c ~ U[0, 1]`
    /// are independent (the friction scenario's ranges: `b_p ≤ 0.05` and
    /// `m_p·l ≥ 0.05` give `β ≤ 1`; Coulomb friction up to 1 N): its mean
    /// and covariance.
    pub fn standard_prior() -> Result<(SVector<T, FORCE_PARAMS>, SMatrix<T, FORCE_PARAMS, FORCE_PARAMS>)> {
        force_prior_from_ranges(
            (T::lit(0.1), T::lit(0.5)),
            (T::lit(0.5), T::lit(1.5)),
            (T::zero(), T::one()),
            (T::zero(), T::one()),
            (T::zero(), T::one()),
        )
    }

    /// An estimator for the cart-pole of `model` (its cart mass, gravity and
    /// `dt`; `l_est` is unused), prior `N(prior_mean, prior_cov)` of θ, noise
    /// covariance `noise_cov` of the raw rows (known noise), change-detection
    /// settings `config`, [`Smoothing::Compensated`], [`PoleRow::Quadrature`] and
    /// any process noise in the units of the noise scale.
    pub fn new(
        model: NominalModel<T>,
        prior_mean: SVector<T, FORCE_PARAMS>,
        prior_cov: SMatrix<T, FORCE_PARAMS, FORCE_PARAMS>,
        noise_cov: Matrix2<T>,
        config: ChangeConfig<T>,
    ) -> Result<Self> {
        let mut prior = Posterior::new(prior_mean, prior_cov, noise_cov)?;
        prior.set_process_noise_scaled(true);
        Ok(Self {
            model,
            smoothing: Smoothing::Compensated,
            pole_row: PoleRow::Quadrature,
            filter: RowFilter::new(),
            observed: Vector2::zeros(),
            belief: RunLengthPosterior::new(prior, config)?,
            path: KernelPath::auto(),
        })
    }

    /// The cart's mass, gravity and time step (`l_est` unused).
    pub fn model(&self) -> &NominalModel<T> {
        &self.model
    }

    /// The run-length belief over θ.
    pub fn belief(&self) -> &RunLengthPosterior<T, FORCE_PARAMS, K, FORCE_ROWS> {
        &self.belief
    }

    /// The raw rows `(Φ, y)` of one transition, `y = Φθ + ε` (checked).
    /// Under [`PoleRow::Quadrature`] the pole row takes the coupling
    /// `−m_p·l/(m_c + m_p)` from the current belief, so the rows of the same
    /// transition move a little as the belief does.
    pub fn rows(
        &self,
        state: &State<T>,
        force: T,
        next_state: &State<T>,
    ) -> Result<(SMatrix<T, FORCE_ROWS, FORCE_PARAMS>, Vector2<T>)> {
        check_transition(state, force, next_state)?;
        let m = &self.model;
        let c = coupling_of(self.pole_row, &self.belief, m.cart_mass());
        let o = Obs::of(m.cart_mass(), m.gravity(), m.dt(), state, force, next_state, c);
        Ok((o.phi, o.y))
    }
}

impl<T: Real, const K: usize> ForceEstimator<T> for ForceSpaceEstimator<T, K> {
    /// [`PHYSICS_NAME`]: the physics block alone, in force space.
    fn name(&self) -> &'static str {
        PHYSICS_NAME
    }

    fn update(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<Step<T, FORCE_ROWS>> {
        let (phi, y) = self.rows(state, force, next_state)?;
        let jac = noise_jacobians_of(self.smoothing, self.pole_row, &self.model, &self.belief, state, next_state);
        absorb_rows(
            &mut self.belief,
            self.path,
            self.smoothing,
            &mut self.filter,
            Obs { phi, y },
            jac.as_ref(),
            &mut self.observed,
        )
    }

    fn reset(&mut self) {
        self.belief.reset();
        self.filter.held = 0;
    }

    force_estimator_common!(FORCE_PARAMS);
}

/// The contract of the force-space estimators (the physics block alone,
/// [`ForceSpaceEstimator`], and with a learned residual-force basis,
/// [`LearnedForceEstimator`](crate::force_basis::LearnedForceEstimator)):
/// what an evaluation loop, a controller or the bindings use, written once.
/// The observation is the two rows of the force space, so a [`Step`] here
/// has `D = 2`; the next-state prediction is [`Self::predict`].
///
/// Object safe: `&mut dyn ForceEstimator<f64>` holds either. Every method
/// that can refuse its input returns `Err` and leaves the estimator
/// unchanged.
///
/// ```
/// use physalpaca::force_space::{ForceEstimator, ForceSpaceEstimator};
/// use physalpaca::force_basis::{ForceBasis, LearnedForceEstimator};
/// use physalpaca::State;
/// fn absorb(est: &mut dyn ForceEstimator<f64>) -> physalpaca::Result<f64> {
///     let step = est.update(&State::new(0.0, 0.0, 0.5, 0.0), 1.0, &State::new(0.0, 0.06, 0.49, -0.3))?;
///     Ok(step.log_likelihood)
/// }
/// let mut physics = ForceSpaceEstimator::<f64>::standard()?;
/// let mut learned = LearnedForceEstimator::<f64>::standard(ForceBasis::builtin("force-learned")?)?;
/// assert!(absorb(&mut physics)?.is_finite() && absorb(&mut learned)?.is_finite());
/// assert_eq!((physics.dim(), learned.dim()), (6, 14));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub trait ForceEstimator<T: Real> {
    /// `"force-physics"` or `"force-learned"`.
    fn name(&self) -> &str;
    /// The number of regression parameters: 5 (θ), plus the learned columns.
    fn dim(&self) -> usize;
    /// The bound `K` on run-length hypotheses (1: no change detection).
    fn max_hypotheses(&self) -> usize;
    /// Transitions absorbed since the prior.
    fn count(&self) -> u64;
    /// Absorbs the transition `state —force→ next_state`: the prediction of
    /// this step's (filtered) rows made before it, their log density and
    /// the change-detection read-out. On error nothing changes.
    fn update(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<Step<T, FORCE_ROWS>>;
    /// The rows `y` (after the filter) that the last update absorbed, whose
    /// predictive its step reported; zero before the first.
    fn observed(&self) -> Vector2<T>;
    /// The 90% interval `(5%, 95%)` of each of the last update's rows under
    /// the prediction made before it: the mixture's own quantiles
    /// ([`RunLengthPosterior::prediction_interval90`]); `None` before the
    /// first update since the estimator was built or reset.
    fn prediction_interval90(&self) -> Option<[(T, T); FORCE_ROWS]>;
    /// The pole: `l = θ₃` and `m_p = θ₁/θ₃` with their standard deviations
    /// (delta method on the moment-matched mixture) and the mixture's own
    /// 90% intervals.
    fn physical(&self) -> Result<PhysicalEstimate<T>>;
    /// The friction: `b_c = θ₂` and `b_p = β·(m_p·l) = θ₄·θ₁`, the medians
    /// of the mixture over run lengths (with one hypothesis, of its mean).
    fn friction(&self) -> Result<FrictionParams<T>>;
    /// The next state from `state` under `force`, by the plant at the
    /// physical block's mean integrated with 4 RK4 sub-steps, with the
    /// covariance the block's uncertainty gives it ([`predict_state`]; a
    /// learned residual force is not in it).
    fn predict(&self, state: &State<T>, force: T) -> Result<(State<T>, nalgebra::Matrix4<T>)>;
    /// The belief over the parameters (the moment-matched mixture when
    /// K > 1; under an unknown noise scale each hypothesis' `E[s]·P`) into
    /// `mean` ([`Self::dim`]) and `cov` (dim × dim, column-major).
    fn posterior_into(&self, mean: &mut [T], cov: &mut [T]) -> Result<()>;
    /// `P(run length ≤ window)` now.
    fn change_prob(&self) -> T;
    /// The errors-in-variables correction in use.
    fn smoothing(&self) -> Smoothing;
    /// Uses `smoothing` from the next transition on; the filter's history
    /// restarts (the belief is kept).
    fn set_smoothing(&mut self, smoothing: Smoothing);
    /// The form of the pole row.
    fn pole_row(&self) -> PoleRow;
    /// Sets the form of the pole row; it applies from the next update
    /// (the filter's held rows keep theirs).
    fn set_pole_row(&mut self, pole_row: PoleRow);
    /// The noise model.
    fn noise_model(&self) -> NoiseModel<T>;
    /// Sets the noise model of every hypothesis (the scale statistics
    /// restart, the belief is kept).
    fn set_noise_model(&mut self, noise_model: NoiseModel<T>) -> Result<()>;
    /// Sets the forgetting factor λ ∈ (0, 1].
    fn set_forgetting(&mut self, forgetting: T) -> Result<()>;
    /// Sets the process noise `Q = q·diag(P₀)` (`q ≥ 0`).
    fn set_process_noise(&mut self, q: T) -> Result<()>;
    /// Whether Q is in the units of the noise scale.
    fn process_noise_scaled(&self) -> bool;
    /// Puts Q in the units of the noise scale (`true`) or in absolute ones
    /// ([`Posterior::set_process_noise_scaled`]).
    fn set_process_noise_scaled(&mut self, scaled: bool);
    /// The kernels the step runs on.
    fn kernel_path(&self) -> KernelPath;
    /// Runs the step on `path` (refused, with nothing changed, if this CPU
    /// does not support it).
    fn set_kernel_path(&mut self, path: KernelPath) -> Result<()>;
    /// Returns to the prior; the filter's history (and a learned basis'
    /// force history) restarts.
    fn reset(&mut self);
}

/// The [`ForceEstimator`] methods both estimators share, for a type with
/// the fields `model`, `smoothing`, `filter`, `observed`, `belief`
/// (over `$n` parameters) and `path`.
macro_rules! force_estimator_common {
    ($n:expr) => {
        fn dim(&self) -> usize {
            $n
        }
        fn max_hypotheses(&self) -> usize {
            K
        }
        fn count(&self) -> u64 {
            self.belief.steps()
        }
        fn observed(&self) -> Vector2<T> {
            self.observed
        }
        fn prediction_interval90(&self) -> Option<[(T, T); $crate::force_space::FORCE_ROWS]> {
            self.belief.prediction_interval90()
        }
        fn physical(&self) -> Result<PhysicalEstimate<T>> {
            $crate::force_space::pole_of(&self.belief)
        }
        fn friction(&self) -> Result<FrictionParams<T>> {
            $crate::force_space::friction_of(&self.belief)
        }
        fn predict(&self, state: &State<T>, force: T) -> Result<(State<T>, nalgebra::Matrix4<T>)> {
            let (mean, cov) = self.belief.mixture();
            let head = mean.fixed_rows::<{ $crate::force_space::FORCE_PARAMS }>(0).into_owned();
            let block = cov
                .fixed_view::<{ $crate::force_space::FORCE_PARAMS }, { $crate::force_space::FORCE_PARAMS }>(0, 0)
                .into_owned();
            $crate::force_space::predict_state(&self.model, &head, &block, state, force, 4)
        }
        fn posterior_into(&self, mean: &mut [T], cov: &mut [T]) -> Result<()> {
            self.belief.posterior_into(mean, cov)
        }
        fn change_prob(&self) -> T {
            self.belief.change_prob()
        }
        fn smoothing(&self) -> Smoothing {
            self.smoothing
        }
        fn pole_row(&self) -> $crate::force_space::PoleRow {
            self.pole_row
        }
        fn set_pole_row(&mut self, pole_row: $crate::force_space::PoleRow) {
            self.pole_row = pole_row;
        }
        fn set_smoothing(&mut self, smoothing: Smoothing) {
            self.smoothing = smoothing;
            self.filter.held = 0;
        }
        fn noise_model(&self) -> NoiseModel<T> {
            self.belief.prior().noise_model()
        }
        fn set_noise_model(&mut self, noise_model: NoiseModel<T>) -> Result<()> {
            self.belief.set_noise_model(noise_model)
        }
        fn set_forgetting(&mut self, forgetting: T) -> Result<()> {
            self.belief.set_forgetting(forgetting)
        }
        fn set_process_noise(&mut self, q: T) -> Result<()> {
            self.belief.set_relative_process_noise(q)
        }
        fn process_noise_scaled(&self) -> bool {
            self.belief.prior().process_noise_scaled()
        }
        fn set_process_noise_scaled(&mut self, scaled: bool) {
            self.belief.set_process_noise_scaled(scaled)
        }
        fn kernel_path(&self) -> KernelPath {
            self.path
        }
        fn set_kernel_path(&mut self, path: KernelPath) -> Result<()> {
            self.path = path.checked("path")?;
            Ok(())
        }
    };
}
pub(crate) use force_estimator_common;

/// The filtered rows of `raw` absorbed into `belief` on `path`: the step.
/// On success the filter moves on (`raw` joins the valid rows of its
/// history; `jac`, the rows' sensitivities to the sensor noise, moves the
/// whitener under [`Smoothing::Whiten`]) and `observed` holds the rows `y`
/// absorbed; on error nothing changes.
pub(crate) fn absorb_rows<T: Real, const N: usize, const K: usize>(
    belief: &mut RunLengthPosterior<T, N, K, FORCE_ROWS>,
    path: KernelPath,
    smoothing: Smoothing,
    filter: &mut RowFilter<T, N>,
    raw: Obs<T, N>,
    jac: Option<&NoiseJacobians<T>>,
    observed: &mut Vector2<T>,
) -> Result<Step<T, FORCE_ROWS>> {
    let mut next = filter.whitener;
    let mut score = None;
    let (obs, noise) = if let (true, Some(jac)) = (smoothing.whitens(), jac) {
        if filter.held == 0 {
            next.count = 0;
        }
        // Without change detection there is no change to leave the rows.
        let (obs, var, after, beta) = next.whiten(&raw, jac, K > 1);
        next = after;
        score = beta;
        (obs, Some(var * T::lit(SENSOR_NOISE_VAR)))
    } else {
        let (obs, factor) = Obs::filtered(smoothing, filter.held, &filter.history, raw);
        // Row i scaled by √fᵢ: Σ'ᵢⱼ = Σᵢⱼ·√(fᵢ fⱼ).
        let noise = factor.map(|f| {
            let mut n = belief.prior().noise_cov().into_owned();
            for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                n[(i, j)] *= (f[i] * f[j]).sqrt();
            }
            n
        });
        (obs, noise)
    };
    let step = belief.update_noise_on(path, &obs.phi, &Vector2::zeros(), &obs.y, noise.as_ref())?;
    if let Some(beta) = score {
        // Learned columns, if any, are taken as free of sensor noise.
        let beta = SVector::<T, N>::from_fn(|i, _| if i < FORCE_PARAMS { beta[i] } else { T::zero() });
        belief.compensate_score(&beta);
    }
    filter.history.rotate_left(1);
    filter.history[HISTORY - 1] = raw;
    filter.whitener = next;
    filter.held = (filter.held + 1).min(HISTORY as u8);
    *observed = obs.y;
    Ok(step)
}

/// What [`Smoothing::Whiten`] needs of a transition: the rows'
/// sensitivities to the sensor noise at the most probable hypothesis' θ,
/// for the pole row `form`, and under [`Smoothing::Compensated`] the
/// regressors' (`None` under the other filters).
pub(crate) fn noise_jacobians_of<T: Real, const N: usize, const K: usize>(
    smoothing: Smoothing,
    form: PoleRow,
    model: &NominalModel<T>,
    belief: &RunLengthPosterior<T, N, K, FORCE_ROWS>,
    state: &State<T>,
    next_state: &State<T>,
) -> Option<NoiseJacobians<T>> {
    if !smoothing.whitens() {
        return None;
    }
    let mean = belief.map_mean();
    let coupling = (form == PoleRow::Quadrature).then(|| coupling_from(&mean, model.cart_mass()));
    let (m, dt) = (model, model.dt());
    let (start, end) =
        row_noise_jacobians(m.cart_mass(), m.gravity(), dt, state, next_state, mean.as_slice(), coupling);
    let cols = (smoothing == Smoothing::Compensated).then(|| regressor_noise_jacobians(dt, state, next_state));
    Some(NoiseJacobians { start, end, cols })
}

/// The `coupling` argument of [`Obs::of`] for `form`: `None` for the
/// midpoint form; for the quadrature ([`pole_quadrature`]) the coupling
/// `c = −m_p·l/(m_c + m_p)` from the most probable hypothesis of a belief whose first
/// six parameters are θ: `−θ₁/(m_c + θ₀)`, clamped to `[−l, 0]` with
/// `l = θ₃` (`m_p < m_c + m_p`), and 0 (no correction) where the mean names
/// no plant. The belief's error in `c` enters the rows only through the
/// correction, a term of O((ω·dt)²) of the row.
pub(crate) fn coupling_of<T: Real, const N: usize, const K: usize>(
    form: PoleRow,
    belief: &RunLengthPosterior<T, N, K, FORCE_ROWS>,
    cart_mass: T,
) -> Option<T> {
    (form == PoleRow::Quadrature).then(|| coupling_from(&belief.map_mean(), cart_mass))
}

/// The coupling `−θ₁/(m_c + θ₀)` of a mean whose first six entries are θ,
/// clamped to `[−θ₃, 0]`, 0 where the mean names no plant ([`coupling_of`]).
fn coupling_from<T: Real, const N: usize>(mean: &SVector<T, N>, cart_mass: T) -> T {
    let (mass, moment, length) = (cart_mass + mean[0], mean[1], mean[3]);
    let ratio = moment / mass;
    if mass > T::zero() && length > T::zero() && ratio.finite() { -ratio.max(T::zero()).min(length) } else { T::zero() }
}

/// The pole of a belief whose first six parameters are θ (the force-space
/// estimators, with or without learned columns after them): `l = θ₃` and
/// `m_p = θ₁/θ₃`, with their standard deviations and the mixture's own 90%
/// intervals.
pub(crate) fn pole_of<T: Real, const N: usize, const K: usize>(
    belief: &RunLengthPosterior<T, N, K, FORCE_ROWS>,
) -> Result<PhysicalEstimate<T>> {
    // [l, m_p·l] read as [m_p, m_p·l] gives (l, m_p): swap the outputs.
    let e = belief.physical_pair(3, 1)?;
    Ok(PhysicalEstimate {
        pole_mass: e.pole_length,
        pole_length: e.pole_mass,
        pole_mass_std: e.pole_length_std,
        pole_length_std: e.pole_mass_std,
        pole_mass_interval: e.pole_length_interval,
        pole_length_interval: e.pole_mass_interval,
        pole_mass_median: e.pole_length_median,
        pole_length_median: e.pole_mass_median,
    })
}

/// The friction of such a belief: the medians of `b_c = θ₂` and
/// `b_p = θ₄·θ₁` under the mixture over run lengths (each hypothesis' `b_p`
/// by its delta method), which the fresh hypotheses near the prior do not
/// pull as they pull the mixture mean; with one hypothesis its mean's.
pub(crate) fn friction_of<T: Real, const N: usize, const K: usize>(
    belief: &RunLengthPosterior<T, N, K, FORCE_ROWS>,
) -> Result<FrictionParams<T>> {
    let cart_friction = belief.mixture_median_of([2], |&[b_c]| (b_c, [T::one()]));
    let pivot_damping = belief.mixture_median_of([4, 1], |&[beta, moment]| (beta * moment, [moment, beta]));
    if cart_friction.finite() && pivot_damping.finite() {
        Ok(FrictionParams { cart_friction, pivot_damping })
    } else {
        Err(Error::NumericalFailure { during: "friction read-out" })
    }
}

/// The plant that `θ = [m_p, m_p·l, b_c, l, β, μ_c]` names, on the cart of
/// `model`: `m_p = θ₁/θ₃`, `l = θ₃`, `b_c = θ₂`, `b_p = θ₄·θ₁`, Coulomb
/// friction `μ_c = θ₅` (clamped at 0, as `b_c` and `b_p` are), and the
/// cart's mass `m_c + θ₀ − m_p` (the mass the cart row sees beyond the
/// pole). Refused as [`Error::InsufficientExcitation`] where θ names no
/// physical plant (a mass or length ≤ 0).
fn plant_of<T: Real>(model: &NominalModel<T>, theta: &[T; FORCE_PARAMS], substeps: u32) -> Result<CartPole<T>> {
    let [t0, t1, t2, t3, t4, t5] = *theta;
    if !(t3 > T::zero() && t1 > T::zero()) {
        return Err(Error::InsufficientExcitation);
    }
    let pole_mass = t1 / t3;
    let params = CartPoleParams::new(pole_mass, t3)
        .and_then(|p| p.with_cart_mass(model.cart_mass() + t0 - pole_mass))
        .and_then(|p| p.with_gravity(model.gravity()))
        .and_then(|p| p.with_damping(t2.max(T::zero()), (t4 * t1).max(T::zero())))
        .and_then(|p| p.with_coulomb_friction(t5.max(T::zero())))
        .map_err(|_| Error::InsufficientExcitation)?;
    CartPole::new(params, model.dt(), substeps)
}

/// The next state from `state` under `force` of the plant at the belief's
/// mean `mean` of θ, with the covariance that θ's covariance `cov` gives it
/// to first order (linearization: `J cov Jᵀ`, `J = ∂s'/∂θ` by central
/// differences through the RK4 step of `substeps` sub-steps). It is the
/// uncertainty of the *true* next state that the parameters leave; the
/// sensor noise is not in it, nor any learned residual force.
pub fn predict_state<T: Real>(
    model: &NominalModel<T>,
    mean: &SVector<T, FORCE_PARAMS>,
    cov: &SMatrix<T, FORCE_PARAMS, FORCE_PARAMS>,
    state: &State<T>,
    force: T,
    substeps: u32,
) -> Result<(State<T>, nalgebra::Matrix4<T>)> {
    crate::scalar::check_all_finite(state, "state")?;
    crate::scalar::check_finite(force, "force")?;
    let theta: [T; FORCE_PARAMS] = core::array::from_fn(|i| mean[i]);
    let next = plant_of(model, &theta, substeps)?.step(state, force)?;
    let step = T::default_epsilon().cbrt();
    let mut jac = SMatrix::<T, 4, FORCE_PARAMS>::zeros();
    for i in 0..FORCE_PARAMS {
        let h = step * theta[i].abs().max(T::lit(1e-2));
        let (mut up, mut down) = (theta, theta);
        up[i] += h;
        down[i] -= h;
        let d = plant_of(model, &up, substeps)?.step(state, force)?
            - plant_of(model, &down, substeps)?.step(state, force)?;
        jac.set_column(i, &(d / (h + h)));
    }
    let out = jac * cov * jac.transpose();
    Ok((next, (out + out.transpose()) * T::lit(0.5)))
}

/// Mean and covariance of `θ = [m_p, m_p·l, b_c, l, β, μ_c]` when `m_p`,
/// `l`, `b_c`, `β` and `μ_c` are independent and uniform on the given
/// `(low, high)` ranges (`b_c`, `β` and `μ_c` may start at 0).
pub fn force_prior_from_ranges<T: Real>(
    mass: (T, T),
    length: (T, T),
    cart_friction: (T, T),
    beta: (T, T),
    coulomb: (T, T),
) -> Result<(SVector<T, FORCE_PARAMS>, SMatrix<T, FORCE_PARAMS, FORCE_PARAMS>)> {
    let (head_mean, head_cov) = prior_from_ranges(mass.0, mass.1, length.0, length.1)?;
    let uniform = |(lo, hi): (T, T), argument: &'static str| {
        if lo.finite() && hi.finite() && lo >= T::zero() && hi > lo {
            Ok((T::lit(0.5) * (lo + hi), (hi - lo) * (hi - lo) * T::lit(1.0 / 12.0)))
        } else {
            Err(Error::InvalidArgument { argument, expected: "finite with 0 <= low < high" })
        }
    };
    let (eb, vb) = uniform(cart_friction, "cart friction range")?;
    let (e_beta, v_beta) = uniform(beta, "beta range")?;
    let (e_mu, v_mu) = uniform(coulomb, "coulomb friction range")?;
    let (el, vl) = uniform(length, "pole length range")?;
    let em = head_mean[0];
    let mut mean = SVector::<T, FORCE_PARAMS>::zeros();
    mean[0] = head_mean[0];
    mean[1] = head_mean[1];
    mean[2] = eb;
    mean[3] = el;
    mean[4] = e_beta;
    mean[5] = e_mu;
    let mut cov = SMatrix::<T, FORCE_PARAMS, FORCE_PARAMS>::zeros();
    cov.fixed_view_mut::<2, 2>(0, 0).copy_from(&head_cov);
    cov[(2, 2)] = vb;
    cov[(3, 3)] = vl;
    cov[(4, 4)] = v_beta;
    cov[(5, 5)] = v_mu;
    // Cov(m_p·l, l) = E[m_p]·Var(l); Cov(m_p, l) = 0.
    cov[(1, 3)] = em * vl;
    cov[(3, 1)] = em * vl;
    Ok((mean, cov))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::excitation::Rng;

    /// The physics block's defaults run [`FORCE_HAZARD`], by itself and by
    /// name, and that hazard matters on a run with a switch.
    #[test]
    fn the_default_detector_runs_the_chosen_hazard() {
        let change = |hazard: f64| ChangeConfig { hazard, ..ChangeConfig::default() };
        let mut by_default = ForceSpaceEstimator::<f64, 16>::standard().unwrap();
        let mut named = crate::pretrained::PretrainedForce::<f64, 16>::by_name(PHYSICS_NAME).unwrap();
        let mut chosen = ForceSpaceEstimator::<f64, 16>::standard_with(change(FORCE_HAZARD)).unwrap();
        let mut shared = ForceSpaceEstimator::<f64, 16>::standard_with(change(0.01)).unwrap();
        let mut rng = Rng::new(9);
        let mut s = State::new(0.0, 0.0, 0.4, 0.0);
        let mut largest_gap = 0.0f64;
        for k in 0..120 {
            let params = if k < 60 { CartPoleParams::new(0.2, 1.2) } else { CartPoleParams::new(0.45, 0.6) };
            let plant = CartPole::new(params.unwrap(), 0.05, 4).unwrap();
            let f = 6.0 * (0.5 * f64::from(k)).sin() + rng.uniform_in(-2.0, 2.0);
            let n = plant.step(&s, f).unwrap();
            let a = by_default.update(&s, f, &n).unwrap();
            assert_eq!(a, named.update(&s, f, &n).unwrap(), "step {k}");
            assert_eq!(a, chosen.update(&s, f, &n).unwrap(), "step {k}");
            largest_gap = largest_gap.max((a.change_prob - shared.update(&s, f, &n).unwrap().change_prob).abs());
            s = n;
        }
        assert!(largest_gap > 1e-3, "{largest_gap}");
    }

    /// A random transition of step `dt` up to fast spins (|ω| ≤ 10 rad/s),
    /// cart speeds up to `v_max`.
    fn random_transition(rng: &mut Rng, dt: f64, v_max: f64) -> (State<f64>, State<f64>) {
        let state = State::new(
            rng.uniform_in(-1.0, 1.0),
            rng.uniform_in(-v_max, v_max),
            rng.uniform_in(-3.1, 3.1),
            rng.uniform_in(-10.0, 10.0),
        );
        let step = State::new(
            0.0,
            rng.uniform_in(-0.5, 0.5),
            state[3] * dt + rng.uniform_in(-0.05, 0.05),
            rng.uniform_in(-1.0, 1.0),
        );
        (state, state + step)
    }

    /// The central-difference derivative of `f(state, next)` (2 rows) with
    /// respect to the start's (`which == 0`) or the end's readings.
    fn central_difference(
        f: impl Fn(&State<f64>, &State<f64>) -> Vector2<f64>,
        state: &State<f64>,
        next: &State<f64>,
        which: usize,
    ) -> SMatrix<f64, FORCE_ROWS, 4> {
        let h = 1e-6;
        let mut fd = SMatrix::<f64, FORCE_ROWS, 4>::zeros();
        for j in 0..4 {
            let (mut sp, mut np, mut sm, mut nm) = (*state, *next, *state, *next);
            if which == 0 {
                sp[j] += h;
                sm[j] -= h;
            } else {
                np[j] += h;
                nm[j] -= h;
            }
            fd.set_column(j, &((f(&sp, &np) - f(&sm, &nm)) / (2.0 * h)));
        }
        fd
    }

    /// The analytic sensitivities of [`Smoothing::Whiten`] against central
    /// differences of the rows themselves (`y − Φθ`, both pole-row forms),
    /// on transitions up to fast spins: within 1e-3 of each row's largest
    /// entry.
    #[test]
    fn noise_jacobians_are_the_rows_derivatives() {
        let mut rng = Rng::new(5);
        let (m_c, g, dt) = (1.0, 9.81, 0.05);
        for _ in 0..200 {
            let (state, next) = random_transition(&mut rng, dt, 3.0);
            let theta = [
                rng.uniform_in(0.1, 0.5),
                0.0,
                rng.uniform_in(0.0, 1.0),
                rng.uniform_in(0.5, 1.5),
                rng.uniform_in(0.0, 1.0),
                0.0,
            ];
            let theta = [theta[0], theta[0] * theta[3], theta[2], theta[3], theta[4], theta[5]];
            let th = SVector::<f64, FORCE_PARAMS>::from_row_slice(&theta);
            let c = -theta[1] / (m_c + theta[0]);
            for coupling in [None, Some(c)] {
                let (start, end) = row_noise_jacobians(m_c, g, dt, &state, &next, &theta, coupling);
                let resid = |s: &State<f64>, n: &State<f64>| {
                    let o = Obs::of(m_c, g, dt, s, 3.0, n, coupling);
                    o.y - o.phi * th
                };
                for (which, jac) in [(0, &start), (1, &end)] {
                    let fd = central_difference(resid, &state, &next, which);
                    for i in 0..FORCE_ROWS {
                        let scale = fd.row(i).amax();
                        let gap = (jac.row(i) - fd.row(i)).amax();
                        assert!(
                            gap <= 1e-3 * scale,
                            "row {i}, {which}, {coupling:?}: {} against {}",
                            jac.row(i),
                            fd.row(i)
                        );
                    }
                }
            }
        }
    }
    /// The regressors' sensitivities of [`Smoothing::Compensated`] against
    /// central differences of `Φ` itself, column by column, on the same
    /// kind of transitions (a velocity reversal in about one in ten, where
    /// the Coulomb column moves): within 1e-6 of each column's largest
    /// entry.
    #[test]
    fn regressor_jacobians_are_the_columns_derivatives() {
        let mut rng = Rng::new(6);
        let (m_c, g, dt) = (1.0, 9.81, 0.05);
        let mut reversals = 0;
        for _ in 0..400 {
            let (state, next) = random_transition(&mut rng, dt, 0.5);
            if state[1] * next[1] < 0.0 && (next[1] - state[1]).abs() > 0.05 {
                reversals += 1;
            } else if state[1] * next[1] < 0.0 {
                continue; // a reversal too close to a kink for a difference quotient
            }
            let cols = regressor_noise_jacobians(dt, &state, &next);
            let phi = |s: &State<f64>, n: &State<f64>| Obs::of(m_c, g, dt, s, 3.0, n, Some(-0.2)).phi;
            for (k, (start, end)) in cols.iter().enumerate() {
                for (which, row) in [(0, start), (1, end)] {
                    let mut jac = SMatrix::<f64, FORCE_ROWS, 4>::zeros();
                    jac.set_row(REGRESSOR_ROW[k], row);
                    let fd = central_difference(|s, n| phi(s, n).column(k).into_owned(), &state, &next, which);
                    let gap = (jac - fd).amax();
                    assert!(gap <= 1e-6 * fd.amax().max(1.0), "column {k}, {which}: {jac} against {fd}");
                }
            }
        }
        assert!(reversals > 10, "{reversals} reversals");
    }
}
