//! The balance law's design: the cart-pole linearized about upright, its
//! zero-order-hold discretization and the discrete Riccati iteration.
//!
//! With `φ = θ − π` (so φ = 0 is upright) and `z = [x, v, φ, ω]`, the
//! frictionless equations of `physalpaca::dynamics` linearize at
//! `z = 0, F = 0` (`sin θ ≈ −φ`, `cos θ ≈ −1`, `D ≈ m_c`) to
//!
//! ```text
//! ẋ = v
//! v̇ = (F + m_p g φ) / m_c
//! φ̇ = ω
//! ω̇ = (F + (m_c + m_p) g φ) / (m_c l)
//! ```
//!
//! The continuous pair `(A, B)` is discretized exactly for a force held
//! over `dt` (the exponential of the augmented matrix `[[A, B], [0, 0]]·dt`),
//! and the gain minimizes `Σ zᵀQz + R F²` through the discrete algebraic
//! Riccati equation, iterated from `P = Q` to a fixed point.

use nalgebra::{Matrix4, RowVector4, SMatrix, Vector4};
use physalpaca::{Error, Real, Result};

/// A discrete-time linear model `z' = A z + B F`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discrete<T: Real> {
    /// State transition over one step.
    pub a: Matrix4<T>,
    /// Input matrix over one step (force held constant).
    pub b: Vector4<T>,
}

/// The continuous-time linearization about upright for pole mass `m_p`,
/// length `l`, cart mass `m_c` and gravity `g` (no checks).
pub fn upright_continuous<T: Real>(m_c: T, m_p: T, l: T, g: T) -> (Matrix4<T>, Vector4<T>) {
    let mut a = Matrix4::zeros();
    a[(0, 1)] = T::one();
    a[(1, 2)] = m_p * g / m_c;
    a[(2, 3)] = T::one();
    a[(3, 2)] = (m_c + m_p) * g / (m_c * l);
    let b = Vector4::new(T::zero(), T::one() / m_c, T::zero(), T::one() / (m_c * l));
    (a, b)
}

/// `exp(M)` of a 5 × 5 matrix by scaling and squaring with a 12-term
/// Taylor series (ample for the norms a cart-pole step produces).
fn expm5<T: Real>(m: &SMatrix<T, 5, 5>) -> SMatrix<T, 5, 5> {
    let norm = m.iter().fold(T::zero(), |acc, x| acc + x.abs());
    let mut squarings = 0u32;
    let mut scale = T::one();
    let half = T::lit(0.5);
    while norm * scale > half && squarings < 40 {
        scale *= half;
        squarings += 1;
    }
    let x = m * scale;
    let mut term = SMatrix::<T, 5, 5>::identity();
    let mut sum = term;
    for k in 1..=12u32 {
        term = term * x * (T::one() / T::lit(f64::from(k)));
        sum += term;
    }
    for _ in 0..squarings {
        sum = sum * sum;
    }
    sum
}

/// The exact zero-order-hold discretization of `ż = A z + B F` over `dt`.
pub fn discretize<T: Real>(a: &Matrix4<T>, b: &Vector4<T>, dt: T) -> Discrete<T> {
    let mut m = SMatrix::<T, 5, 5>::zeros();
    m.fixed_view_mut::<4, 4>(0, 0).copy_from(&(a * dt));
    m.fixed_view_mut::<4, 1>(0, 4).copy_from(&(b * dt));
    let e = expm5(&m);
    Discrete { a: e.fixed_view::<4, 4>(0, 0).into_owned(), b: e.fixed_view::<4, 1>(0, 4).into_owned() }
}

/// The discrete model about upright for `m_p`, `l` (checked: finite, > 0).
pub fn upright_discrete<T: Real>(m_c: T, m_p: T, l: T, g: T, dt: T) -> Result<Discrete<T>> {
    for (x, argument) in [(m_c, "cart_mass"), (m_p, "pole_mass"), (l, "pole_length"), (dt, "dt")] {
        if !(x.finite() && x > T::zero()) {
            return Err(Error::InvalidArgument { argument, expected: "finite and > 0" });
        }
    }
    if !(g.finite() && g >= T::zero()) {
        return Err(Error::InvalidArgument { argument: "gravity", expected: "finite and >= 0" });
    }
    let (a, b) = upright_continuous(m_c, m_p, l, g);
    Ok(discretize(&a, &b, dt))
}

/// The most Riccati iterations [`dlqr`] runs before giving up.
pub const MAX_RICCATI_ITERATIONS: u32 = 5000;

/// The discrete LQR gain `K` (the law is `F = −K z`) and the Riccati
/// solution `P` for `Σ zᵀ Q z + r F²`, by iterating
/// `P ← Q + AᵀPA − AᵀPB (r + BᵀPB)⁻¹ BᵀPA` from `P = Q` until the largest
/// change is below `max(1e-10, 64 ε)` of the largest entry.
///
/// `Q` must be symmetric positive semi-definite with a positive diagonal
/// and `r > 0`; a pair that is not stabilizable makes the iteration
/// diverge, reported as [`Error::NumericalFailure`].
///
/// ```
/// use nalgebra::Matrix4;
/// use physalpaca_control::lqr::{contraction, dlqr, upright_discrete};
/// let sys = upright_discrete(1.0, 0.3, 1.0, 9.81, 0.05)?;
/// let (k, _) = dlqr(&sys, &Matrix4::from_diagonal(&[1.0, 1.0, 10.0, 1.0].into()), 0.1)?;
/// // The closed loop is stable (the open loop is not), and its 400th power is small.
/// assert!(contraction(&sys, &k) < 1.0 && contraction(&sys, &nalgebra::RowVector4::zeros()) > 1.0);
/// assert!((sys.a - sys.b * k).pow(400).norm() < 1e-3);
/// # Ok::<(), physalpaca::Error>(())
/// ```
pub fn dlqr<T: Real>(sys: &Discrete<T>, q: &Matrix4<T>, r: T) -> Result<(RowVector4<T>, Matrix4<T>)> {
    if !(r.finite() && r > T::zero()) {
        return Err(Error::InvalidArgument { argument: "r", expected: "finite and > 0" });
    }
    if !(q.iter().all(|x| x.finite()) && (0..4).all(|i| q[(i, i)] > T::zero())) {
        return Err(Error::InvalidArgument { argument: "q", expected: "finite with a positive diagonal" });
    }
    let tol = T::lit(1e-10).max(T::lit(64.0) * T::default_epsilon());
    let (a, b) = (&sys.a, &sys.b);
    let at = a.transpose();
    let mut p = *q;
    for _ in 0..MAX_RICCATI_ITERATIONS {
        let pa = p * a;
        let pb = p * b;
        let s = r + (b.transpose() * pb)[0];
        let bpa = b.transpose() * pa; // 1 × 4
        let mut next = q + at * pa - (bpa.transpose() * bpa) / s;
        next = (next + next.transpose()) * T::lit(0.5);
        if !next.iter().all(|x| x.finite()) {
            break;
        }
        let change = (next - p).amax();
        p = next;
        if change <= tol * p.amax() {
            let s = r + (b.transpose() * p * b)[0];
            let k = (b.transpose() * p * a) / s;
            return Ok((k, p));
        }
    }
    Err(Error::NumericalFailure { during: "discrete Riccati iteration" })
}

/// Squarings [`contraction`] takes: it measures `‖M^4096‖^{1/4096}`.
pub const CONTRACTION_SQUARINGS: u32 = 12;

/// A robustness score of the closed loop `M = A − B K`: `‖M^n‖_F^{1/n}` for
/// `n = 2^12`, which tends to the spectral radius of `M` (below 1: stable)
/// as n grows, within a factor `cond^{1/n}` of it, and is computed with 12
/// squarings (renormalized each time, so nothing overflows) and no
/// eigenvalue routine.
pub fn contraction<T: Real>(sys: &Discrete<T>, k: &RowVector4<T>) -> T {
    let mut m = sys.a - sys.b * k;
    let n0 = m.norm();
    if !(n0.finite() && n0 > T::zero()) {
        return if n0 == T::zero() { T::zero() } else { T::lit(f64::INFINITY) };
    }
    m /= n0;
    // log of the score after i squarings: log ‖M^(2^i)‖ / 2^i.
    let mut log_score = n0.ln();
    let mut weight = T::one();
    for _ in 0..CONTRACTION_SQUARINGS {
        m = m * m;
        let n = m.norm();
        if n == T::zero() {
            return T::zero();
        }
        weight *= T::lit(0.5);
        log_score += weight * n.ln();
        m /= n;
    }
    if log_score.finite() { log_score.exp() } else { T::lit(f64::INFINITY) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discretization_matches_a_fine_euler_integration() {
        let (a, b) = upright_continuous(1.0, 0.3, 0.8, 9.81);
        let d = discretize(&a, &b, 0.05);
        let z0 = Vector4::new(0.1, -0.2, 0.05, 0.3);
        let f = 1.5;
        let n = 200_000;
        let h = 0.05 / f64::from(n);
        let mut z = z0;
        for _ in 0..n {
            z += (a * z + b * f) * h;
        }
        let exact = d.a * z0 + d.b * f;
        assert!((exact - z).amax() < 1e-5, "{exact} vs {z}");
    }

    #[test]
    fn riccati_fixed_point_holds_and_stabilizes() {
        for (m_p, l) in [(0.05, 0.3), (0.3, 1.0), (0.8, 2.0), (0.8, 0.3)] {
            let sys = upright_discrete(1.0, m_p, l, 9.81, 0.05).unwrap();
            let q = Matrix4::from_diagonal(&Vector4::new(1.0, 1.0, 10.0, 1.0));
            let (k, p) = dlqr(&sys, &q, 0.1).unwrap();
            let (a, b) = (sys.a, sys.b);
            let s = 0.1 + (b.transpose() * p * b)[0];
            let residual = q + a.transpose() * p * a - (a.transpose() * p * b) * (b.transpose() * p * a) / s - p;
            assert!(residual.amax() < 1e-7 * p.amax(), "Riccati residual {}", residual.amax());
            let rho = contraction(&sys, &k);
            assert!(rho < 1.0, "m_p={m_p}, l={l}: closed loop not contracting ({rho})");
            // The open loop is unstable: the score sees it.
            assert!(contraction(&sys, &RowVector4::zeros()) > 1.0);
        }
    }

    #[test]
    fn refuses_bad_weights_and_parameters() {
        let sys = upright_discrete(1.0, 0.3, 1.0, 9.81, 0.05).unwrap();
        assert!(dlqr(&sys, &Matrix4::identity(), 0.0).is_err());
        assert!(dlqr(&sys, &Matrix4::zeros(), 1.0).is_err());
        assert_eq!(
            upright_discrete(1.0, 0.3, -1.0, 9.81, 0.05),
            Err(Error::InvalidArgument { argument: "pole_length", expected: "finite and > 0" })
        );
        assert!(upright_discrete(1.0, f64::NAN, 1.0, 9.81, 0.05).is_err());
    }
}
