//! Least-squares baselines (`docs/design.md#classical-baselines`): the report's forward regression on
//! the nominal model (`nominal-ls`, eq. 4) and exact inverse-dynamics
//! regression (`inverse-ls`).
//!
//! Both are recursive in the sense that matters online: each keeps only the
//! sufficient statistics `AᵀA` and `Aᵀb` of all transitions so far
//! (constant memory, O(1) per step) and solves the 2 × 2 normal equations
//! on demand, which is exactly the batch least-squares fit without prior.

use nalgebra::{Matrix1, SMatrix, SVector, Vector1, Vector2};

use crate::nominal::NominalModel;
use crate::physical::PoleParams;
use crate::scalar::{check_all_finite, check_finite, wrap_angle};
use crate::{Error, Real, Result, State};

/// Checks one transition `(s, F, s')`.
fn check_transition<T: Real>(state: &State<T>, force: T, next_state: &State<T>) -> Result<()> {
    check_all_finite(state, "state")?;
    check_finite(force, "force")?;
    check_all_finite(next_state, "next_state")
}

/// The sufficient statistics `AᵀA`, `Aᵀb` of a least-squares fit of `N`
/// parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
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

/// Solves the normal equations `(AᵀA) θ = Aᵀb`, refusing a rank-deficient
/// system (relative determinant below ~1e3·ε).
fn solve_normal<T: Real>(normal: &Normal<T, 2>) -> Result<Vector2<T>> {
    let (ata, atb) = (&normal.ata, &normal.atb);
    let det = ata[(0, 0)] * ata[(1, 1)] - ata[(0, 1)] * ata[(1, 0)];
    let tr = ata[(0, 0)] + ata[(1, 1)];
    if !(tr > T::zero() && det > T::default_epsilon() * T::lit(1e3) * tr * tr) {
        return Err(Error::InsufficientExcitation);
    }
    let chol = ata.cholesky().ok_or(Error::InsufficientExcitation)?;
    let theta = chol.solve(atb);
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
pub struct NominalLeastSquares<T: Real> {
    model: NominalModel<T>,
    normal: Normal<T, 2>,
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
/// It knows nothing of friction or damping.
#[derive(Debug, Clone, PartialEq)]
pub struct InverseLeastSquares<T: Real> {
    cart_mass: T,
    gravity: T,
    dt: T,
    /// The cart equation, in `[m_p, m_p·l]`.
    cart: Normal<T, 2>,
    /// The pole equation, in `l`.
    pole: Normal<T, 1>,
}

impl<T: Real> InverseLeastSquares<T> {
    /// An empty fit for a cart of mass `cart_mass` (kg, > 0), gravity
    /// `gravity` (m/s², ≥ 0) and sampling step `dt` (s, > 0).
    pub fn new(cart_mass: T, gravity: T, dt: T) -> Result<Self> {
        // The nominal model checks exactly these arguments.
        let m = NominalModel::new(cart_mass, gravity, T::one(), dt)?;
        Ok(Self {
            cart_mass: m.cart_mass(),
            gravity: m.gravity(),
            dt: m.dt(),
            cart: Normal::zeros(),
            pole: Normal::zeros(),
        })
    }

    /// Transitions absorbed so far.
    pub fn count(&self) -> u64 {
        self.cart.count
    }

    /// Absorbs the transition `state —force→ next_state`. Angles may be
    /// wrapped; the midpoint is taken on the circle. On error nothing
    /// changes.
    pub fn update(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<()> {
        check_transition(state, force, next_state)?;
        let half = T::lit(0.5);
        let a = (next_state[1] - state[1]) / self.dt;
        let alpha = (next_state[3] - state[3]) / self.dt;
        let theta = state[2] + half * wrap_angle(next_state[2] - state[2]);
        let omega = half * (state[3] + next_state[3]);
        let (sin, cos) = theta.sin_cos();
        let row = Vector2::new(a, alpha * cos - omega * omega * sin);
        let rhs = force - self.cart_mass * a;
        let pole_rhs = -a * cos - self.gravity * sin;
        let cart = self.cart.added(&row.transpose(), &Vector1::new(rhs))?;
        let pole = self.pole.added(&Matrix1::new(alpha), &Vector1::new(pole_rhs))?;
        (self.cart, self.pole) = (cart, pole);
        Ok(())
    }

    /// The cart equation's fit of `[m_p, m_p·l]`.
    pub fn theta_cart(&self) -> Result<Vector2<T>> {
        solve_normal(&self.cart)
    }

    /// The fitted pole: `m_p` from the cart equation, `l` from the pole
    /// equation.
    pub fn estimate(&self) -> Result<PoleParams<T>> {
        let th = self.theta_cart()?;
        let (aa, ab) = (self.pole.ata[(0, 0)], self.pole.atb[0]);
        if !(aa > T::zero()) {
            return Err(Error::InsufficientExcitation);
        }
        to_pole(th[0], ab / aa)
    }

    /// Forgets all transitions.
    pub fn reset(&mut self) {
        (self.cart, self.pole) = (Normal::zeros(), Normal::zeros());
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

    /// Median relative errors of `inverse-ls` over `rollouts` noisy rollouts.
    fn inverse_ls_median_errors(m_p: f64, l: f64, rollouts: usize, steps: usize, seed: u64) -> (f64, f64) {
        let dt = 0.05;
        let sigma = 1e-3;
        let sim = CartPole::new(CartPoleParams::new(m_p, l).unwrap(), dt, 4).unwrap();
        let mut rng = Rng::new(seed);
        let (mut em, mut el) = (Vec::new(), Vec::new());
        for _ in 0..rollouts {
            let force = MultiSine::standard(&mut rng);
            let mut s = random_state(&mut rng);
            let noisy = |s: &State<f64>, rng: &mut Rng| s + State::from_fn(|_, _| sigma * rng.normal());
            let mut obs = noisy(&s, &mut rng);
            let mut ls = InverseLeastSquares::new(1.0, 9.81, dt).unwrap();
            for k in 0..steps {
                let f = force.at(k as f64 * dt);
                s = sim.step(&s, f).unwrap();
                let next_obs = noisy(&s, &mut rng);
                ls.update(&obs, f, &next_obs).unwrap();
                obs = next_obs;
            }
            let est = ls.estimate().unwrap();
            em.push((est.pole_mass / m_p - 1.0).abs());
            el.push((est.pole_length / l - 1.0).abs());
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        (median(&mut em), median(&mut el))
    }

    #[test]
    fn inverse_ls_recovers_the_pole_from_clean_data() {
        for (m_p, l, seed) in [(0.12, 0.6, 1), (0.3, 1.0, 2), (0.48, 1.4, 3)] {
            let (em, el) = inverse_ls_median_errors(m_p, l, 20, 20, seed);
            assert!(em < 0.02 && el < 0.02, "m_p={m_p}, l={l}: median errors {em:.4}, {el:.4}");
        }
    }

    #[test]
    fn refuses_bad_transitions_and_too_little_data() {
        let mut ls = InverseLeastSquares::new(1.0, 9.81, 0.05).unwrap();
        assert_eq!(ls.estimate(), Err(Error::InsufficientExcitation));
        let s = State::new(0.0, 0.0, 0.5, 0.0);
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
        assert!(InverseLeastSquares::new(0.0, 9.81, 0.05).is_err());

        let mut nls = NominalLeastSquares::new(NominalModel::standard());
        assert_eq!(
            nls.update(&State::new(f64::INFINITY, 0.0, 0.0, 0.0), 0.0, &s),
            Err(Error::NonFinite { argument: "state" })
        );
        assert_eq!(nls.count(), 0);
        assert_eq!(nls.estimate(), Err(Error::InsufficientExcitation));
    }
}
