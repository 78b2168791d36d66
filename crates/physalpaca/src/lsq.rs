//! Least-squares baselines (`docs/design.md#classical-baselines`): the report's forward regression on
//! the nominal model (`nominal-ls`, eq. 4) and exact inverse-dynamics
//! regression (`inverse-ls`), optionally with viscous-friction regressors.
//!
//! All are recursive in the sense that matters online: each keeps only the
//! sufficient statistics `AᵀA` and `Aᵀb` of all transitions so far
//! (constant memory, O(1) per step) and solves the small (N ≤ 3) normal
//! equations on demand, which is exactly the batch least-squares fit
//! without prior.

use nalgebra::{Const, DimMin, RowVector2, RowVector3, SMatrix, SVector, Vector1, Vector2, Vector3};

use crate::nominal::NominalModel;
use crate::physical::{FrictionParams, PoleParams};
use crate::scalar::{check_all_finite, check_finite, wrap_angle};
use crate::{Error, Real, Result, State};

/// Checks one transition `(s, F, s')`.
pub(crate) fn check_transition<T: Real>(state: &State<T>, force: T, next_state: &State<T>) -> Result<()> {
    check_all_finite(state, "state")?;
    check_finite(force, "force")?;
    check_all_finite(next_state, "next_state")
}

/// The sufficient statistics `AᵀA`, `Aᵀb` of a least-squares fit of `N`
/// parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(bound = ""))]
struct Normal<T: Real, const N: usize> {
    ata: SMatrix<T, N, N>,
    atb: SVector<T, N>,
    /// Transitions absorbed.
    count: u64,
}

impl<T: Real, const N: usize> Normal<T, N> {
    fn zeros() -> Self {
        Self { ata: SMatrix::zeros(), atb: SVector::zeros(), count: 0 }
    }

    /// Refuses statistics no update produces (for a restored state).
    #[cfg(feature = "serde")]
    fn check_state(&self) -> Result<()> {
        let finite = self.ata.iter().chain(self.atb.iter()).all(|x| x.finite());
        let psd_diagonal = self.ata.diagonal().iter().all(|x| *x >= T::zero());
        if finite && psd_diagonal { Ok(()) } else { Err(crate::state::invalid("least-squares statistics")) }
    }

    /// The statistics with the rows `A θ ≈ b` of one more transition added,
    /// or an error if a sum left the finite range (then nothing should
    /// change).
    fn added<const R: usize>(&self, a: &SMatrix<T, R, N>, b: &SVector<T, R>) -> Result<Self> {
        let ata = self.ata + a.transpose() * a;
        let atb = self.atb + a.transpose() * b;
        if ata.iter().chain(atb.iter()).all(|x| x.finite()) {
            Ok(Self { ata, atb, count: self.count + 1 })
        } else {
            Err(Error::NumericalFailure { during: "least-squares update" })
        }
    }
}

/// Solves the normal equations `(AᵀA) θ = Aᵀb` by Cholesky, refusing a
/// rank-deficient system: one whose relative determinant
/// `det(AᵀA) / tr(AᵀA)ᴺ` is below 1e3·ε. Since `λ_max ≤ tr`, passing the
/// check bounds the condition number by `1 / (1e3·ε)` for any `N`; for
/// `N = 2` it is, bit for bit, the 2 × 2 check the crate always had. The
/// check is not invariant to the scale of the columns; the columns used
/// here (accelerations, velocities in SI units) are all of order one.
fn solve_normal<T: Real, const N: usize>(normal: &Normal<T, N>) -> Result<SVector<T, N>>
where
    Const<N>: DimMin<Const<N>, Output = Const<N>>,
{
    let (ata, atb) = (&normal.ata, &normal.atb);
    let tr = ata.trace();
    // ((1e3·ε)·tr)·tr… in this order, as the 2 × 2 check always computed it.
    let mut bound = T::default_epsilon() * T::lit(1e3);
    for _ in 0..N {
        bound *= tr;
    }
    if !(tr > T::zero() && ata.determinant() > bound) {
        return Err(Error::InsufficientExcitation);
    }
    let chol = ata.cholesky().ok_or(Error::InsufficientExcitation)?;
    // Spelled out: without `std` the inference of the solve's shape goes astray.
    let theta = chol.solve::<Const<N>, Const<1>, _>(atb);
    check_all_finite(&theta, "theta").map_err(|_| Error::NumericalFailure { during: "least-squares solve" })?;
    Ok(theta)
}

fn to_pole<T: Real>(pole_mass: T, pole_length: T) -> Result<PoleParams<T>> {
    if pole_mass.finite() && pole_length.finite() {
        Ok(PoleParams { pole_mass, pole_length })
    } else {
        Err(Error::InsufficientExcitation)
    }
}

/// `nominal-ls`: least squares of `y − φ_nom = Φ_nom θ_nom` over all
/// transitions (report eq. 4), no prior.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(remote = "Self", bound = ""))]
pub struct NominalLeastSquares<T: Real> {
    model: NominalModel<T>,
    normal: Normal<T, 2>,
}

#[cfg(feature = "serde")]
validated_serde!([T: Real] NominalLeastSquares<T>);

#[cfg(feature = "serde")]
impl<T: Real> NominalLeastSquares<T> {
    fn check_state(&mut self) -> Result<()> {
        self.normal.check_state()
    }
    whole_state_methods!(NominalLs, 2);
}

impl<T: Real> NominalLeastSquares<T> {
    /// An empty fit on the nominal model `model`.
    pub fn new(model: NominalModel<T>) -> Self {
        Self { model, normal: Normal::zeros() }
    }

    /// The nominal model the fit uses.
    pub fn model(&self) -> &NominalModel<T> {
        &self.model
    }
    /// Transitions absorbed so far.
    pub fn count(&self) -> u64 {
        self.normal.count
    }

    /// Absorbs the transition `state —force→ next_state`. On error nothing
    /// changes.
    pub fn update(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<()> {
        check_transition(state, force, next_state)?;
        let (a, phi) = self.model.features_unchecked(state, force);
        let target = next_state - state - phi;
        self.normal = self.normal.added(&a, &target)?;
        Ok(())
    }

    /// The fitted `θ_nom = [m_p, m_p·l]`.
    pub fn theta(&self) -> Result<Vector2<T>> {
        solve_normal(&self.normal)
    }

    /// The fitted pole: `m_p = θ₀`, `l = θ₁/θ₀`.
    pub fn estimate(&self) -> Result<PoleParams<T>> {
        let th = self.theta()?;
        to_pole(th[0], th[1] / th[0])
    }

    /// Forgets all transitions.
    pub fn reset(&mut self) {
        *self = Self::new(self.model);
    }
}

/// The finite-difference regressors of one transition, shared by both forms
/// of `inverse-ls`: the rows with friction, whose leading columns are the
/// frictionless rows.
///
/// With `a = Δv/dt`, `α = Δω/dt`, `θ̄ = θ + wrap(Δθ)/2`, `ω̄ = (ω+ω')/2`,
/// `v̄ = (v+v')/2`:
///
/// ```text
/// cart: F − m_c·a          = m_p·a + (m_p·l)(α cos θ̄ − ω̄² sin θ̄) + b_c·v̄   → [m_p, m_p·l, b_c]
/// pole: −a cos θ̄ − g sin θ̄ = l·α + β·ω̄,   β = b_p / (m_p·l)                → [l, β]
/// ```
///
/// Both follow from the simulator's vector field (`docs/design.md#true-dynamics`)
/// with no sign change: multiplying its `θ̈` equation by `l` gives the pole
/// row; adding `m_p l cosθ` times that equation to its `ẍ` equation times
/// `D` cancels the pivot damping (an internal torque) and gives the cart
/// row, `(m_c + m_p)·ẍ + m_p l (θ̈ cosθ − ω² sinθ) = F − b_c v`, the
/// balance of horizontal momentum.
struct Rows<T: Real> {
    cart: RowVector3<T>,
    cart_rhs: T,
    pole: RowVector2<T>,
    pole_rhs: T,
}

impl<T: Real> Rows<T> {
    /// The rows of the transition `state —force→ next_state` (finite, unchecked).
    fn of(ls: &InverseLeastSquares<T>, state: &State<T>, force: T, next_state: &State<T>) -> Self {
        let half = T::lit(0.5);
        let a = (next_state[1] - state[1]) / ls.dt;
        let alpha = (next_state[3] - state[3]) / ls.dt;
        let theta = state[2] + half * wrap_angle(next_state[2] - state[2]);
        let omega = half * (state[3] + next_state[3]);
        let v = half * (state[1] + next_state[1]);
        let (sin, cos) = theta.sin_cos();
        Self {
            cart: RowVector3::new(a, alpha * cos - omega * omega * sin, v),
            cart_rhs: force - ls.cart_mass * a,
            pole: RowVector2::new(alpha, omega),
            pole_rhs: -a * cos - ls.gravity * sin,
        }
    }
}

/// The sufficient statistics of the two regressions of `inverse-ls`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(bound = ""))]
enum Fits<T: Real> {
    /// No friction: the cart equation in `[m_p, m_p·l]`, the pole equation in `l`.
    Rigid { cart: Normal<T, 2>, pole: Normal<T, 1> },
    /// Viscous friction: the cart equation in `[m_p, m_p·l, b_c]`, the pole
    /// equation in `[l, β]`, `β = b_p / (m_p·l)`.
    Damped { cart: Normal<T, 3>, pole: Normal<T, 2> },
}

/// `inverse-ls`: the dynamics are exactly affine in the parameters in
/// force form. From the finite-difference accelerations `a = Δv/dt`,
/// `α = Δω/dt` and the midpoint angle and angular velocity of each
/// transition, it fits
///
/// ```text
/// cart:  m_p·a + (m_p l)·(α cosθ − ω² sinθ) = F − m_c a     → [m_p, m_p·l]
/// pole:  l·α = −a cosθ − g sinθ                             → l
/// ```
///
/// and reports `m_p` from the cart equation and `l` from the pole equation.
/// Built with [`new`](Self::new) it knows nothing of friction or damping,
/// so they bias it. Built with [`with_friction`](Self::with_friction) it
/// adds the regressors `b_c·v̄` to the cart equation and `β·ω̄`,
/// `β = b_p / (m_p·l)`, to the pole equation (midpoint `v̄`, `ω̄`), and also
/// reports them ([`friction`](Self::friction)). Its rows are then exact for
/// the simulator's viscous cart friction and pivot damping; what is left on
/// noise-free data is the O(dt²) error of the finite differences and
/// midpoints (about 0.2% on `m_p` and `l` at dt = 0.05 s).
///
/// One type for both forms: they share the constants, the rows, the update
/// and the read-out of the pole, and the Python class is one class with a
/// `friction` flag. The statistics are an enum of the two fixed-size sets,
/// so neither form allocates.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(remote = "Self", bound = ""))]
pub struct InverseLeastSquares<T: Real> {
    cart_mass: T,
    gravity: T,
    dt: T,
    fits: Fits<T>,
}

#[cfg(feature = "serde")]
validated_serde!([T: Real] InverseLeastSquares<T>);

#[cfg(feature = "serde")]
impl<T: Real> InverseLeastSquares<T> {
    fn check_state(&mut self) -> Result<()> {
        NominalModel::new(self.cart_mass, self.gravity, T::one(), self.dt)
            .map_err(|_| crate::state::invalid("inverse-ls constants"))?;
        match &self.fits {
            Fits::Rigid { cart, pole } => cart.check_state().and(pole.check_state()),
            Fits::Damped { cart, pole } => cart.check_state().and(pole.check_state()),
        }
    }
    whole_state_methods!(InverseLs, 0);
}

impl<T: Real> InverseLeastSquares<T> {
    /// An empty, frictionless fit for a cart of mass `cart_mass` (kg, > 0),
    /// gravity `gravity` (m/s², ≥ 0) and sampling step `dt` (s, > 0).
    pub fn new(cart_mass: T, gravity: T, dt: T) -> Result<Self> {
        Self::build(cart_mass, gravity, dt, Fits::Rigid { cart: Normal::zeros(), pole: Normal::zeros() })
    }

    /// An empty fit with viscous cart friction `b_c` and pivot damping `b_p`
    /// among the unknowns; the arguments are those of [`new`](Self::new).
    ///
    /// ```
    /// use physalpaca::{dynamics::{CartPole, CartPoleParams}, lsq::InverseLeastSquares, State};
    /// let params = CartPoleParams::new(0.3, 0.9)?.with_damping(0.5, 0.02)?;
    /// let plant = CartPole::new(params, 0.05, 4)?;
    /// let mut ls = InverseLeastSquares::with_friction(1.0, 9.81, 0.05)?;
    /// let mut s = State::new(0.0, 0.0, 1.0, 0.0);
    /// for k in 0..40 {
    ///     let force = 5.0 * (0.7 * f64::from(k)).sin();
    ///     let next = plant.step(&s, force)?;
    ///     ls.update(&s, force, &next)?;
    ///     s = next;
    /// }
    /// let (pole, friction) = (ls.estimate()?, ls.friction()?);
    /// assert!((pole.pole_mass - 0.3).abs() < 0.01 && (pole.pole_length - 0.9).abs() < 0.01);
    /// assert!((friction.cart_friction - 0.5).abs() < 0.02);
    /// # Ok::<(), physalpaca::Error>(())
    /// ```
    pub fn with_friction(cart_mass: T, gravity: T, dt: T) -> Result<Self> {
        Self::build(cart_mass, gravity, dt, Fits::Damped { cart: Normal::zeros(), pole: Normal::zeros() })
    }

    fn build(cart_mass: T, gravity: T, dt: T, fits: Fits<T>) -> Result<Self> {
        // The nominal model checks exactly these arguments.
        let m = NominalModel::new(cart_mass, gravity, T::one(), dt)?;
        Ok(Self { cart_mass: m.cart_mass(), gravity: m.gravity(), dt: m.dt(), fits })
    }

    /// Whether friction and damping are fitted ([`with_friction`](Self::with_friction)).
    pub fn has_friction(&self) -> bool {
        matches!(self.fits, Fits::Damped { .. })
    }

    /// Transitions absorbed so far.
    pub fn count(&self) -> u64 {
        match &self.fits {
            Fits::Rigid { cart, .. } => cart.count,
            Fits::Damped { cart, .. } => cart.count,
        }
    }

    /// Absorbs the transition `state —force→ next_state`. Angles may be
    /// wrapped; the midpoint is taken on the circle. On error nothing
    /// changes.
    pub fn update(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<()> {
        check_transition(state, force, next_state)?;
        let r = Rows::of(self, state, force, next_state);
        let (cart_rhs, pole_rhs) = (Vector1::new(r.cart_rhs), Vector1::new(r.pole_rhs));
        self.fits = match &self.fits {
            Fits::Rigid { cart, pole } => Fits::Rigid {
                cart: cart.added(&r.cart.fixed_columns::<2>(0).into_owned(), &cart_rhs)?,
                pole: pole.added(&r.pole.fixed_columns::<1>(0).into_owned(), &pole_rhs)?,
            },
            Fits::Damped { cart, pole } => {
                Fits::Damped { cart: cart.added(&r.cart, &cart_rhs)?, pole: pole.added(&r.pole, &pole_rhs)? }
            }
        };
        Ok(())
    }

    /// The cart equation's fit of `[m_p, m_p·l]` (with friction, the first
    /// two of `[m_p, m_p·l, b_c]`).
    pub fn theta_cart(&self) -> Result<Vector2<T>> {
        match &self.fits {
            Fits::Rigid { cart, .. } => solve_normal(cart),
            Fits::Damped { cart, .. } => solve_normal(cart).map(|th| th.fixed_rows::<2>(0).into_owned()),
        }
    }

    /// Both fits with friction: cart `[m_p, m_p·l, b_c]`, pole `[l, β]`.
    fn damped(cart: &Normal<T, 3>, pole: &Normal<T, 2>) -> Result<(Vector3<T>, Vector2<T>)> {
        Ok((solve_normal(cart)?, solve_normal(pole)?))
    }

    /// The fitted pole: `m_p` from the cart equation, `l` from the pole
    /// equation.
    pub fn estimate(&self) -> Result<PoleParams<T>> {
        match &self.fits {
            Fits::Rigid { cart, pole } => {
                let th = solve_normal(cart)?;
                let (aa, ab) = (pole.ata[(0, 0)], pole.atb[0]);
                if !(aa > T::zero()) {
                    return Err(Error::InsufficientExcitation);
                }
                to_pole(th[0], ab / aa)
            }
            Fits::Damped { cart, pole } => {
                let (c, p) = Self::damped(cart, pole)?;
                to_pole(c[0], p[0])
            }
        }
    }

    /// The fitted friction: `b_c` from the cart equation and
    /// `b_p = β·m_p·l`, with `β` from the pole equation and the `m_p`, `l`
    /// that [`estimate`](Self::estimate) reports. A frictionless fit
    /// ([`new`](Self::new)) refuses with [`Error::InvalidArgument`] naming
    /// `friction`.
    pub fn friction(&self) -> Result<FrictionParams<T>> {
        let Fits::Damped { cart, pole } = &self.fits else {
            return Err(Error::InvalidArgument {
                argument: "friction",
                expected: "fitted: build the estimator with friction (`with_friction`, Python `friction=True`)",
            });
        };
        let (c, p) = Self::damped(cart, pole)?;
        let (cart_friction, pivot_damping) = (c[2], p[1] * c[0] * p[0]);
        if cart_friction.finite() && pivot_damping.finite() {
            Ok(FrictionParams { cart_friction, pivot_damping })
        } else {
            Err(Error::InsufficientExcitation)
        }
    }

    /// Forgets all transitions (the form, with or without friction, stays).
    pub fn reset(&mut self) {
        self.fits = match self.fits {
            Fits::Rigid { .. } => Fits::Rigid { cart: Normal::zeros(), pole: Normal::zeros() },
            Fits::Damped { .. } => Fits::Damped { cart: Normal::zeros(), pole: Normal::zeros() },
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{CartPole, CartPoleParams};
    use crate::excitation::{MultiSine, Rng, random_state};

    #[test]
    fn nominal_ls_recovers_theta_from_nominal_data() {
        let model = NominalModel::new(1.0, 9.81, 1.0, 0.05).unwrap();
        let theta = Vector2::new(0.27, 0.27 * 1.3);
        let mut rng = Rng::new(3);
        let mut ls = NominalLeastSquares::new(model);
        let force = MultiSine::standard(&mut rng);
        let mut s: State<f64> = random_state(&mut rng);
        for k in 0..40 {
            let f = force.at(f64::from(k) * 0.05);
            let next = s + model.increment(&s, f, &theta).unwrap();
            ls.update(&s, f, &next).unwrap();
            s = next;
        }
        let err = (ls.theta().unwrap() - theta).amax();
        assert!(err < 1e-9, "theta error {err:e}");
        let est = ls.estimate().unwrap();
        assert!((est.pole_length - 1.3).abs() < 1e-8);
    }

    /// The friction scenario's upper bounds on `b_c` (N·s/m) and `b_p`
    /// (N·m·s/rad), `docs/design.md#scenarios`: friction errors are measured
    /// in these units, relative errors of tiny coefficients being noise.
    const FRICTION_SCALE: [f64; 2] = [1.0, 0.05];

    /// The errors of `inverse-ls` (with or without friction) over `rollouts`
    /// rollouts of `steps` transitions of step `dt` of the plant `p`, each
    /// observed with noise σ = `sigma`: per rollout, the relative errors of
    /// `m_p` and `l` and (with friction) the errors of `b_c` and `b_p` in
    /// units of [`FRICTION_SCALE`].
    fn inverse_ls_errors(
        p: CartPoleParams<f64>,
        friction: bool,
        sigma: f64,
        (rollouts, steps, dt): (usize, usize, f64),
        seed: u64,
    ) -> [Vec<f64>; 4] {
        let sim = CartPole::new(p, dt, 4).unwrap();
        let mut rng = Rng::new(seed);
        let mut errors: [Vec<f64>; 4] = Default::default();
        for _ in 0..rollouts {
            let force = MultiSine::standard(&mut rng);
            let mut s = random_state(&mut rng);
            let noisy = |s: &State<f64>, rng: &mut Rng| s + State::from_fn(|_, _| sigma * rng.normal());
            let mut obs = noisy(&s, &mut rng);
            let mut ls = if friction {
                InverseLeastSquares::with_friction(1.0, 9.81, dt).unwrap()
            } else {
                InverseLeastSquares::new(1.0, 9.81, dt).unwrap()
            };
            for k in 0..steps {
                let f = force.at(k as f64 * dt);
                s = sim.step(&s, f).unwrap();
                let next_obs = noisy(&s, &mut rng);
                ls.update(&obs, f, &next_obs).unwrap();
                obs = next_obs;
            }
            let est = ls.estimate().unwrap();
            errors[0].push((est.pole_mass / p.pole_mass() - 1.0).abs());
            errors[1].push((est.pole_length / p.pole_length() - 1.0).abs());
            if let Ok(fr) = ls.friction() {
                errors[2].push((fr.cart_friction - p.cart_friction()).abs() / FRICTION_SCALE[0]);
                errors[3].push((fr.pivot_damping - p.pivot_damping()).abs() / FRICTION_SCALE[1]);
            }
        }
        errors
    }

    /// The median (NaN if `v` is empty: no friction fitted).
    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    }

    /// 20 rollouts of 20 transitions at the default step, 0.05 s.
    const SHORT: (usize, usize, f64) = (20, 20, 0.05);

    #[test]
    fn inverse_ls_recovers_the_pole_from_clean_data() {
        for (m_p, l, seed) in [(0.12, 0.6, 1), (0.3, 1.0, 2), (0.48, 1.4, 3)] {
            let p = CartPoleParams::new(m_p, l).unwrap();
            let [em, el, ..] = inverse_ls_errors(p, false, 1e-3, SHORT, seed).map(median);
            assert!(em < 0.02 && el < 0.02, "m_p={m_p}, l={l}: median errors {em:.4}, {el:.4}");
        }
    }

    /// Plants with friction and damping: `(m_p, l, b_c, b_p)` across the
    /// training ranges and the `friction` scenario's (b_c ∈ [0, 1] N·s/m,
    /// b_p ∈ [0, 0.05] N·m·s/rad).
    const DAMPED: [(f64, f64, f64, f64); 4] =
        [(0.12, 0.6, 0.3, 0.01), (0.3, 1.0, 1.0, 0.05), (0.48, 1.4, 0.6, 0.03), (0.2, 0.8, 0.05, 0.002)];

    fn damped(i: usize) -> CartPoleParams<f64> {
        let (m_p, l, b_c, b_p) = DAMPED[i];
        CartPoleParams::new(m_p, l).unwrap().with_damping(b_c, b_p).unwrap()
    }

    /// The median errors (m_p, l, b_c, b_p) of the friction form on 20
    /// noise-free rollouts of one second each of the plant `DAMPED[i]`, at
    /// step `dt`.
    fn clean_errors(i: usize, dt: f64) -> [f64; 4] {
        let steps = (1.0 / dt).round() as usize;
        inverse_ls_errors(damped(i), true, 0.0, (20, steps, dt), 10 + i as u64).map(median)
    }

    /// The worst over the plants [`DAMPED`] of [`clean_errors`].
    fn clean_friction_errors(dt: f64) -> [f64; 4] {
        (0..DAMPED.len()).map(|i| clean_errors(i, dt)).fold([0.0; 4], |w, e| [0, 1, 2, 3].map(|k| w[k].max(e[k])))
    }

    #[test]
    fn inverse_ls_with_friction_recovers_all_four_from_noise_free_data() {
        // The rows are exact for the simulator's friction model; what is left
        // is the finite-difference and midpoint discretization, O(dt²).
        // Measured at dt = 0.05 s, 4 RK4 substeps: m_p 1.8e-3, l 1.9e-3 (relative),
        // b_c 2.5e-3 N·s/m, b_p 9.6e-3 · 0.05 N·m·s/rad.
        let [em, el, ebc, ebp] = clean_friction_errors(0.05);
        assert!(em < 5e-3 && el < 5e-3, "median relative errors m_p {em:.2e}, l {el:.2e}");
        assert!(ebc < 1e-2 && ebp < 3e-2, "median friction errors b_c {ebc:.2e}, b_p {ebp:.2e} (scaled)");
        // A quarter of the step leaves a sixteenth of the error (measured 12–32×
        // less): the residual is the discretization, not a missing term.
        let fine = clean_friction_errors(0.0125);
        for (k, (coarse, fine)) in [em, el, ebc, ebp].into_iter().zip(fine).enumerate() {
            assert!(fine * 8.0 < coarse, "parameter {k}: {coarse:.2e} at dt = 0.05, {fine:.2e} at dt = 0.0125");
        }
    }

    #[test]
    fn inverse_ls_with_friction_is_accurate_on_noisy_data_where_the_frictionless_form_is_biased() {
        for i in 0..DAMPED.len() {
            let (m_p, l, b_c, b_p) = DAMPED[i];
            // The same noisy observations (same seed) for both forms.
            let [em, el, ebc, ebp] = inverse_ls_errors(damped(i), true, 1e-3, SHORT, 20 + i as u64).map(median);
            assert!(em < 0.02 && el < 0.02, "{:?}: median errors m_p {em:.4}, l {el:.4}", DAMPED[i]);
            assert!(ebc < 0.05 && ebp < 0.1, "{:?}: median friction errors {ebc:.4}, {ebp:.4} (scaled)", DAMPED[i]);
            let [rm, rl, ..] = inverse_ls_errors(damped(i), false, 1e-3, SHORT, 20 + i as u64).map(median);
            assert!(rl < 0.02, "{:?}: l is hardly biased ({rl:.4})", DAMPED[i]);
            if b_c >= 0.3 {
                // Measured 38–41%: the friction form is the one that can fit these.
                assert!(
                    rm > 0.1 && rm > 10.0 * em,
                    "m_p={m_p} l={l} b_c={b_c} b_p={b_p}: frictionless {rm:.3} vs {em:.3}"
                );
            }
        }
    }

    /// The numbers behind the tolerances above and `docs/design.md#classical-baselines`:
    /// `cargo test -p physalpaca --lib print_friction_errors -- --ignored --nocapture`.
    #[test]
    #[ignore = "prints a table"]
    fn print_friction_errors() {
        let show = |e: [f64; 4]| e.map(|x| format!("{x:.2e}")).join("  ");
        println!("median errors m_p, l (relative), b_c, b_p (in units of {FRICTION_SCALE:?})");
        for (i, plant) in DAMPED.iter().enumerate() {
            for dt in [0.05, 0.025, 0.0125] {
                println!("{plant:?} noise-free, dt = {dt}: {}", show(clean_errors(i, dt)));
            }
            let noisy = inverse_ls_errors(damped(i), true, 1e-3, SHORT, 20 + i as u64).map(median);
            let rigid = inverse_ls_errors(damped(i), false, 1e-3, SHORT, 20 + i as u64).map(median);
            println!("{plant:?} sigma = 1e-3, dt = 0.05: {}; frictionless: {}", show(noisy), show(rigid));
        }
    }

    #[test]
    fn both_forms_share_their_rows() {
        // The frictionless statistics are the leading block of the friction
        // form's, bit for bit.
        let sim = CartPole::new(damped(1), 0.05, 4).unwrap();
        let mut rng = Rng::new(5);
        let force = MultiSine::standard(&mut rng);
        let mut s = random_state(&mut rng);
        let mut rigid = InverseLeastSquares::new(1.0, 9.81, 0.05).unwrap();
        let mut damped = InverseLeastSquares::with_friction(1.0, 9.81, 0.05).unwrap();
        for k in 0..30 {
            let f = force.at(f64::from(k) * 0.05);
            let next = sim.step(&s, f).unwrap();
            rigid.update(&s, f, &next).unwrap();
            damped.update(&s, f, &next).unwrap();
            s = next;
        }
        let (Fits::Rigid { cart: rc, pole: rp }, Fits::Damped { cart: dc, pole: dp }) = (rigid.fits, damped.fits)
        else {
            panic!("the two forms")
        };
        assert_eq!(rc.ata, dc.ata.fixed_view::<2, 2>(0, 0).into_owned());
        assert_eq!(rc.atb, dc.atb.fixed_rows::<2>(0).into_owned());
        assert_eq!(rp.ata, dp.ata.fixed_view::<1, 1>(0, 0).into_owned());
        assert_eq!(rp.atb, dp.atb.fixed_rows::<1>(0).into_owned());
        assert_eq!((rc.count, rp.count, dc.count, dp.count), (30, 30, 30, 30));
    }

    #[test]
    fn the_friction_form_refuses_like_the_frictionless_one() {
        // Non-finite input and the constructors: `refuses_bad_transitions_and_too_little_data`.
        let mut ls = InverseLeastSquares::<f64>::with_friction(1.0, 9.81, 0.05).unwrap();
        assert!(ls.has_friction() && !InverseLeastSquares::new(1.0, 9.81, 0.05).unwrap().has_friction());
        // Three cart parameters need three independent transitions, two pole
        // parameters two.
        let transitions = [
            (State::new(0.0, 0.3, 0.5, 0.2), 1.0, State::new(0.0, 0.35, 0.51, 0.1)),
            (State::new(0.0, -0.2, 1.5, -1.0), -2.0, State::new(0.0, -0.3, 1.45, -0.8)),
            (State::new(0.0, 1.0, -0.7, 2.0), 4.0, State::new(0.0, 1.2, -0.6, 1.7)),
        ];
        for (k, (s, f, n)) in transitions.iter().enumerate() {
            assert_eq!(ls.estimate(), Err(Error::InsufficientExcitation), "after {k} transitions");
            assert_eq!(ls.friction(), Err(Error::InsufficientExcitation), "after {k} transitions");
            ls.update(s, *f, n).unwrap();
        }
        let (pole, friction) = (ls.estimate().unwrap(), ls.friction().unwrap());
        assert!(pole.pole_mass.is_finite() && pole.pole_length.is_finite());
        assert!(friction.cart_friction.is_finite() && friction.pivot_damping.is_finite());
        // The midpoint velocity alone overflows in the friction column: refused,
        // nothing changes.
        let before = ls.clone();
        assert!(ls.update(&State::new(0.0, 1e200, 0.5, 0.0), 0.0, &State::new(0.0, 1e200, 0.5, 0.0)).is_err());
        assert_eq!(ls, before);
        // Reset keeps the form.
        ls.reset();
        assert!(ls.has_friction() && ls.count() == 0);
        assert_eq!(ls.friction(), Err(Error::InsufficientExcitation));

        // The frictionless form has no friction to report, however much it saw.
        let mut rigid = InverseLeastSquares::new(1.0, 9.81, 0.05).unwrap();
        for (s, f, n) in &transitions {
            rigid.update(s, *f, n).unwrap();
        }
        assert!(rigid.estimate().is_ok());
        let err = rigid.friction().unwrap_err();
        assert!(matches!(err, Error::InvalidArgument { argument: "friction", .. }), "{err:?}");
        // …and accepts the transition whose friction column overflows.
        rigid.update(&State::new(0.0, 1e200, 0.5, 0.0), 0.0, &State::new(0.0, 1e200, 0.5, 0.0)).unwrap();
    }

    #[test]
    fn solve_normal_refuses_rank_deficient_systems_of_any_size() {
        let mut n3 = Normal::<f64, 3>::zeros();
        // Two independent rows and a third that is their sum: rank 2.
        for row in [[1.0, 0.0, 2.0], [0.0, 1.0, -1.0], [1.0, 1.0, 1.0]] {
            n3 = n3.added(&RowVector3::from(row), &Vector1::new(1.0)).unwrap();
        }
        assert_eq!(solve_normal(&n3), Err(Error::InsufficientExcitation));
        n3 = n3.added(&RowVector3::new(0.0, 0.0, 1.0), &Vector1::new(1.0)).unwrap();
        assert!(solve_normal(&n3).is_ok());
        assert_eq!(solve_normal(&Normal::<f64, 3>::zeros()), Err(Error::InsufficientExcitation));
        let n2 = Normal::<f64, 2>::zeros().added(&RowVector2::new(1.0, 3.0), &Vector1::new(1.0)).unwrap();
        assert_eq!(solve_normal(&n2), Err(Error::InsufficientExcitation));
    }

    #[test]
    fn refuses_bad_transitions_and_too_little_data() {
        type Form = fn(f64, f64, f64) -> Result<InverseLeastSquares<f64>>;
        let s = State::new(0.0, 0.0, 0.5, 0.0);
        for form in [InverseLeastSquares::new as Form, InverseLeastSquares::with_friction] {
            let mut ls = form(1.0, 9.81, 0.05).unwrap();
            assert_eq!(ls.estimate(), Err(Error::InsufficientExcitation));
            assert_eq!(
                ls.update(&s, 1.0, &State::new(0.0, f64::NAN, 0.5, 0.0)),
                Err(Error::NonFinite { argument: "next_state" })
            );
            assert_eq!(ls.update(&s, f64::NAN, &s), Err(Error::NonFinite { argument: "force" }));
            assert_eq!(ls.count(), 0);
            // One transition cannot determine two parameters.
            ls.update(&s, 1.0, &State::new(0.0, 0.05, 0.5, -0.1)).unwrap();
            assert_eq!(ls.estimate(), Err(Error::InsufficientExcitation));
            let before = ls.clone();
            assert!(ls.update(&s, 1e300, &State::new(0.0, 1e300, 0.5, 1e300)).is_err());
            assert_eq!(ls, before);
            assert!(form(0.0, 9.81, 0.05).is_err());
            assert!(form(1.0, 9.81, f64::NAN).is_err());
        }

        let mut nls = NominalLeastSquares::new(NominalModel::standard());
        assert_eq!(
            nls.update(&State::new(f64::INFINITY, 0.0, 0.0, 0.0), 0.0, &s),
            Err(Error::NonFinite { argument: "state" })
        );
        assert_eq!(nls.count(), 0);
        assert_eq!(nls.estimate(), Err(Error::InsufficientExcitation));
    }
}
