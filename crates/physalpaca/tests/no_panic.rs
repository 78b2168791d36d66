//! Arbitrary f64 (NaN, ±∞, huge, subnormal) thrown at the public API: no
//! call panics, and a refused call leaves its object unchanged.

use nalgebra::{Matrix2, Matrix4, SMatrix, SVector, Vector2, Vector4};
use physalpaca::OnlineEstimator;
use physalpaca::State;
use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::lsq::{InverseLeastSquares, NominalLeastSquares};
use physalpaca::nominal::NominalModel;
use physalpaca::nominal_estimator::NominalEstimator;
use physalpaca::physical::PhysicalEstimate;
use physalpaca::posterior::{Posterior, Prediction};
use proptest::prelude::*;

/// Every class of f64, the hostile ones over-represented.
fn wild() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => proptest::num::f64::ANY,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(f64::MAX),
        1 => Just(f64::MIN_POSITIVE / 4.0),
        1 => Just(0.0),
        2 => -10.0..10.0f64,
    ]
}

fn vec4() -> impl Strategy<Value = Vector4<f64>> {
    proptest::array::uniform4(wild()).prop_map(Vector4::from)
}

const N: usize = 3;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn simulator_never_panics(p in proptest::array::uniform6(wild()), s in vec4(), f in wild(), dt in wild()) {
        let params = CartPoleParams::new(p[0], p[1])
            .and_then(|q| q.with_cart_mass(p[2]))
            .and_then(|q| q.with_gravity(p[3]))
            .and_then(|q| q.with_damping(p[4], p[5]));
        let fallback = CartPoleParams::new(0.2, 1.0).unwrap();
        let sim = CartPole::new(params.unwrap_or(fallback), dt, 2)
            .unwrap_or_else(|_| CartPole::new(fallback, 0.05, 1).unwrap());
        if let Ok(next) = sim.step(&s, f) {
            prop_assert!(next.iter().all(|x| x.is_finite()));
        }
        let mut out = [State::zeros(); 3];
        let _ = sim.rollout(&s, &[f, -f], &mut out);
        let _ = sim.params().energy(&s);
    }

    #[test]
    fn nominal_and_least_squares_never_panic(m in proptest::array::uniform4(wild()), s in vec4(), s2 in vec4(), f in wild(), th in proptest::array::uniform2(wild())) {
        let model = NominalModel::new(m[0], m[1], m[2], m[3]).unwrap_or_else(|_| NominalModel::standard());
        let _ = model.features(&s, f);
        let _ = model.increment(&s, f, &Vector2::from(th));
        let mut nls = NominalLeastSquares::new(model);
        let mut ils = InverseLeastSquares::new(m[0], m[1], m[3]).unwrap_or_else(|_| InverseLeastSquares::new(1.0, 9.81, 0.05).unwrap());
        let mut fls = InverseLeastSquares::with_friction(m[0], m[1], m[3]).unwrap_or_else(|_| InverseLeastSquares::with_friction(1.0, 9.81, 0.05).unwrap());
        for _ in 0..3 {
            let (n0, i0, f0) = (nls.clone(), ils.clone(), fls.clone());
            if nls.update(&s, f, &s2).is_err() { prop_assert_eq!(&nls, &n0); }
            if ils.update(&s, f, &s2).is_err() { prop_assert_eq!(&ils, &i0); }
            if fls.update(&s, f, &s2).is_err() { prop_assert_eq!(&fls, &f0); }
        }
        if let Ok(e) = nls.estimate() { prop_assert!(e.pole_mass.is_finite() && e.pole_length.is_finite()); }
        for ls in [&ils, &fls] {
            if let Ok(e) = ls.estimate() { prop_assert!(e.pole_mass.is_finite() && e.pole_length.is_finite()); }
            if let Ok(e) = ls.friction() { prop_assert!(e.cart_friction.is_finite() && e.pivot_damping.is_finite()); }
        }
        prop_assert!(ils.friction().is_err());
        let _ = PhysicalEstimate::from_nominal(&Vector2::from(th), &Matrix2::new(m[0], m[1], m[1], m[2]));
    }

    #[test]
    fn posterior_never_panics(
        mu in proptest::array::uniform3(wild()),
        cov in proptest::array::uniform9(wild()),
        noise in proptest::array::uniform16(wild()),
        phi in proptest::array::uniform12(wild()),
        b in vec4(),
        y in vec4(),
        lambda in wild(),
    ) {
        let _ = Posterior::<f64, N>::new(SVector::from(mu), SMatrix::from_column_slice(&cov), Matrix4::from_column_slice(&noise));
        let mut post = Posterior::<f64, N>::new(SVector::zeros(), SMatrix::identity(), Matrix4::identity() * 1e-3).unwrap();
        let phi = SMatrix::<f64, 4, N>::from_column_slice(&phi);
        for _ in 0..3 {
            let before = post;
            if let Ok(u) = post.update(&phi, &b, &y) {
                prop_assert!(u.log_likelihood.is_finite());
                prop_assert!(post.cov().iter().all(|x| x.is_finite()));
            } else { prop_assert_eq!(&post, &before) }
        }
        let before = post;
        if post.set_forgetting(lambda).is_err() { prop_assert_eq!(&post, &before); }
        let _ = post.predict(&phi, &b);
        let _ = post.log_likelihood(&phi, &b, &y);
        let _ = Prediction { mean: b, cov: Matrix4::from_column_slice(&noise) }.log_density(&y);
    }

    #[test]
    fn nominal_estimator_never_panics(
        mu in proptest::array::uniform2(wild()),
        cov in proptest::array::uniform4(wild()),
        noise in proptest::array::uniform16(wild()),
        s in vec4(),
        s2 in vec4(),
        f in wild(),
        lambda in wild(),
    ) {
        let config = physalpaca::changepoint::ChangeConfig::default();
        let _ = NominalEstimator::<f64, 4>::new(NominalModel::standard(), Vector2::from(mu), Matrix2::from_column_slice(&cov), Matrix4::from_column_slice(&noise), config);
        let mut est = NominalEstimator::<f64, 4>::standard().unwrap();
        for _ in 0..3 {
            let before = est.clone();
            if let Ok(step) = est.update(&s, f, &s2) {
                prop_assert!(step.log_likelihood.is_finite() && step.change_prob.is_finite());
            } else { prop_assert_eq!(&est, &before) }
        }
        let before = est.clone();
        if est.set_forgetting(lambda).is_err() { prop_assert_eq!(&est, &before); }
        let _ = est.predict(&s, f);
        let _ = est.physical();
    }
}
