//! The nominal physics model (`docs/design.md#2-nominal-model-and-baselines`, report eq. 3): affine in
//! `θ_nom = [m_p, m_p·l]`.
//!
//! Approximating `D ≈ m_c` and using a fixed length guess `l_est` in the θ̈
//! row, one explicit Euler step over `dt` gives `y ≈ Φ_nom θ_nom + φ_nom`:
//!
//! ```text
//! row Δx : Φ = [0, 0]                                         φ = dt·v
//! row Δv : Φ = dt·[g sinθ cosθ / m_c,  ω² sinθ / m_c]         φ = dt·F / m_c
//! row Δθ : Φ = [0, 0]                                         φ = dt·ω
//! row Δω : Φ = dt·[(−g sinθ − l_est ω² sinθ cosθ)/(l_est m_c), 0]
//!                                          φ = dt·(−F cosθ − m_c g sinθ)/(l_est m_c)
//! ```

use nalgebra::{SMatrix, Vector2, Vector4};

use crate::scalar::{check_all_finite, check_finite};
use crate::{Error, Real, Result, State};

/// Φ_nom: the 4 × 2 nominal feature matrix.
pub type NominalFeatures<T> = SMatrix<T, 4, 2>;

/// The known part of the nominal model: `m_c`, `g`, the length guess `l_est`
/// and the step `dt`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(remote = "Self", bound = ""))]
pub struct NominalModel<T: Real> {
    cart_mass: T,
    gravity: T,
    l_est: T,
    dt: T,
}

#[cfg(feature = "serde")]
validated_serde!([T: Real] NominalModel<T>);

impl<T: Real> NominalModel<T> {
    /// Refuses constants [`Self::new`] refuses (for a restored state).
    #[cfg(feature = "serde")]
    fn check_state(&mut self) -> Result<()> {
        Self::new(self.cart_mass, self.gravity, self.l_est, self.dt)
            .map(|_| ())
            .map_err(|_| crate::state::invalid("nominal model constants"))
    }

    /// A nominal model; `cart_mass`, `l_est` and `dt` must be finite and
    /// > 0, `gravity` finite and ≥ 0.
    pub fn new(cart_mass: T, gravity: T, l_est: T, dt: T) -> Result<Self> {
        let pos = |x: T, argument| {
            if x.finite() && x > T::zero() {
                Ok(x)
            } else {
                Err(Error::InvalidArgument { argument, expected: "finite and > 0" })
            }
        };
        if !(gravity.finite() && gravity >= T::zero()) {
            return Err(Error::InvalidArgument { argument: "gravity", expected: "finite and >= 0" });
        }
        Ok(Self { cart_mass: pos(cart_mass, "cart_mass")?, gravity, l_est: pos(l_est, "l_est")?, dt: pos(dt, "dt")? })
    }

    /// The protocol defaults of `docs/design.md#defaults-and-ranges`: `m_c = 1`, `g = 9.81`,
    /// `l_est = 1`, `dt = 0.05`.
    pub fn standard() -> Self {
        Self { cart_mass: T::one(), gravity: T::lit(9.81), l_est: T::one(), dt: T::lit(0.05) }
    }

    /// Cart mass `m_c` (kg).
    pub fn cart_mass(&self) -> T {
        self.cart_mass
    }
    /// Gravity `g` (m/s²).
    pub fn gravity(&self) -> T {
        self.gravity
    }
    /// The length guess `l_est` (m) used in the θ̈ row.
    pub fn l_est(&self) -> T {
        self.l_est
    }
    /// The step `dt` (s).
    pub fn dt(&self) -> T {
        self.dt
    }

    /// `(Φ_nom, φ_nom)` at state `s` and force `force`.
    ///
    /// ```
    /// use physalpaca::{State, nominal::NominalModel};
    /// let (phi, b) = NominalModel::<f64>::standard().features(&State::new(0.0, 1.0, 0.0, 0.0), 2.0)?;
    /// assert_eq!(phi.row(0).sum(), 0.0); // the Δx row has no parameter
    /// assert!((b[0] - 0.05).abs() < 1e-15 && (b[1] - 0.1).abs() < 1e-15); // dt·v, dt·F/m_c
    /// # Ok::<(), physalpaca::Error>(())
    /// ```
    pub fn features(&self, s: &State<T>, force: T) -> Result<(NominalFeatures<T>, Vector4<T>)> {
        check_all_finite(s, "state")?;
        check_finite(force, "force")?;
        Ok(self.features_unchecked(s, force))
    }

    /// [`Self::features`] without the finiteness checks, for callers that
    /// checked their inputs already.
    #[inline]
    pub fn features_unchecked(&self, s: &State<T>, force: T) -> (NominalFeatures<T>, Vector4<T>) {
        let (v, omega) = (s[1], s[3]);
        let (sin, cos) = s[2].sin_cos();
        let (m_c, g, l, dt) = (self.cart_mass, self.gravity, self.l_est, self.dt);
        let dt_mc = dt / m_c;
        let z = T::zero();
        let w2 = omega * omega;
        let phi_mat = NominalFeatures::new(
            z,
            z,
            dt_mc * g * sin * cos,
            dt_mc * w2 * sin,
            z,
            z,
            dt_mc * (-g * sin - l * w2 * sin * cos) / l,
            z,
        );
        let phi_vec = Vector4::new(dt * v, dt_mc * force, dt * omega, dt_mc * (-force * cos - m_c * g * sin) / l);
        (phi_mat, phi_vec)
    }

    /// The nominal increment `Φ_nom θ_nom + φ_nom` for given `θ_nom`.
    pub fn increment(&self, s: &State<T>, force: T, theta_nom: &Vector2<T>) -> Result<Vector4<T>> {
        check_all_finite(theta_nom, "theta_nom")?;
        let (a, b) = self.features(s, force)?;
        Ok(a * theta_nom + b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::CartPoleParams;

    const STATES: [[f64; 4]; 4] =
        [[0.0, 0.0, 0.3, 0.0], [1.0, -0.5, 2.5, 3.0], [-0.3, 2.0, -1.2, -4.0], [0.0, 0.1, 3.1, 0.5]];

    #[test]
    fn features_are_the_jacobian_of_the_increment() {
        let m = NominalModel::new(1.2, 9.81, 0.9, 0.05).unwrap();
        let theta = Vector2::new(0.3, 0.27);
        let h = 1e-6;
        for s in STATES {
            let s = State::from(s);
            let f = 2.5;
            let (phi, _) = m.features(&s, f).unwrap();
            for j in 0..2 {
                let mut tp = theta;
                let mut tm = theta;
                tp[j] += h;
                tm[j] -= h;
                let fd = (m.increment(&s, f, &tp).unwrap() - m.increment(&s, f, &tm).unwrap()) / (2.0 * h);
                for i in 0..4 {
                    assert!((fd[i] - phi[(i, j)]).abs() < 1e-8, "d y_{i} / d theta_{j}: {} vs {}", fd[i], phi[(i, j)]);
                }
            }
        }
    }

    #[test]
    fn massless_pole_is_the_true_dynamics() {
        let l = 0.8;
        let m_p = 1e-12;
        let dt = 0.05;
        let m = NominalModel::new(1.0, 9.81, l, dt).unwrap();
        let truth = CartPoleParams::new(m_p, l).unwrap();
        for s in STATES {
            let s = State::from(s);
            for f in [-7.0, 0.0, 4.0] {
                let y = m.increment(&s, f, &Vector2::new(m_p, m_p * l)).unwrap();
                let expected = truth.derivative(&s, f) * dt;
                assert!((y - expected).amax() < 1e-9, "{y} vs {expected}");
            }
        }
    }

    #[test]
    fn refuses_bad_input() {
        assert!(NominalModel::new(0.0, 9.81, 1.0, 0.05).is_err());
        assert!(NominalModel::new(1.0, f64::NAN, 1.0, 0.05).is_err());
        assert!(NominalModel::new(1.0, 9.81, -1.0, 0.05).is_err());
        let m = NominalModel::<f64>::standard();
        assert_eq!(m.features(&State::new(0.0, f64::NAN, 0.0, 0.0), 0.0), Err(Error::NonFinite { argument: "state" }));
        assert_eq!(m.features(&State::zeros(), f64::INFINITY), Err(Error::NonFinite { argument: "force" }));
    }
}
