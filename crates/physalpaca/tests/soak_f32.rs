//! 10⁶ posterior updates with random features in f32: the covariance stays
//! symmetric and positive definite (`docs/design.md#4-posterior-update`), and close to the same
//! stream run in f64.

use nalgebra::{Matrix4, SMatrix, SVector, Vector4};
use physalpaca::excitation::Rng;
use physalpaca::posterior::Posterior;

const N: usize = 10;
const UPDATES: usize = 1_000_000;

#[test]
fn covariance_stays_symmetric_positive_definite_in_f32() {
    let mut rng = Rng::new(2024);
    let noise = Matrix4::from_diagonal(&Vector4::new(1e-2, 4e-2, 1e-3, 1e-1));
    let theta: SVector<f64, N> = SVector::from_fn(|_, _| rng.normal());
    let mut p32 = Posterior::<f32, N>::new(SVector::zeros(), SMatrix::identity(), noise.cast()).unwrap();
    let mut p64 = Posterior::<f64, N>::new(SVector::zeros(), SMatrix::identity(), noise).unwrap();
    for _ in 0..UPDATES {
        // Features over four decades of scale, as a cart-pole's are.
        let scale = 10f64.powf(rng.uniform_in(-2.0, 2.0));
        let phi: SMatrix<f64, 4, N> = SMatrix::from_fn(|_, _| scale * rng.normal());
        let b: Vector4<f64> = Vector4::from_fn(|_, _| rng.normal());
        let eps: Vector4<f64> = Vector4::from_fn(|i, _| noise[(i, i)].sqrt() * rng.normal());
        let y = phi * theta + b + eps;
        p32.update(&phi.cast(), &b.cast(), &y.cast()).unwrap();
        p64.update(&phi, &b, &y).unwrap();
    }
    let cov = p32.cov();
    let asymmetry = (cov - cov.transpose()).amax() / cov.amax();
    let chol = cov.cholesky();
    let cov64: SMatrix<f64, N, N> = cov.cast();
    let rel_to_f64 = (cov64 - p64.cov()).amax() / p64.cov().amax();
    let mean_rel = (p32.mean().cast::<f64>() - p64.mean()).amax() / p64.mean().amax();
    eprintln!(
        "f32 soak, {UPDATES} updates, N = {N}: relative asymmetry {asymmetry:e}, Cholesky {}, \
         max|N| {:e}, covariance vs f64 {rel_to_f64:e}, mean vs f64 {mean_rel:e}",
        if chol.is_some() { "ok" } else { "FAILED" },
        cov.amax()
    );
    assert!(asymmetry < 1e-5, "relative asymmetry {asymmetry:e}");
    assert!(chol.is_some(), "covariance is no longer positive definite");
    assert!(rel_to_f64 < 0.05, "f32 covariance drifted from f64 by {rel_to_f64:e}");
    assert!(mean_rel < 1e-3, "f32 mean drifted from f64 by {mean_rel:e}");
}

/// 10⁷ steps of the change-detecting estimator in f32 (K = 16, the shipped
/// `adaptive` features, a plant that switches every 500 steps, σ = 1e-3):
/// every live hypothesis' `P` stays exactly symmetric with a positive
/// diagonal at every step, and positive definite (Cholesky) every 1000
/// steps. Minutes in release: `cargo test --release -p physalpaca --test
/// soak_f32 -- --ignored` (the README states the time).
#[test]
#[ignore = "10⁷ steps: minutes in release; run with --ignored"]
fn change_detecting_estimator_stays_positive_definite_for_ten_million_steps_in_f32() {
    use physalpaca::changepoint::{ChangeConfig, RunLengthPosterior};
    use physalpaca::dynamics::{CartPole, CartPoleParams};
    use physalpaca::excitation::MultiSine;
    use physalpaca::{OnlineEstimator, PretrainedEstimator, State};
    const P: usize = 34;
    const SEGMENT: u64 = 500;

    std::thread::Builder::new()
        .stack_size(64 << 20)
        .spawn(|| {
            // PHYSALPACA_SOAK_STEPS shortens it, for a trial run.
            let steps: u64 =
                std::env::var("PHYSALPACA_SOAK_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(10_000_000);
            let start = std::time::Instant::now();
            let est = PretrainedEstimator::<f32>::pretrained("adaptive").unwrap();
            let prior = Posterior::<f32, P>::new(
                SVector::from_column_slice(est.prior_mean()),
                SMatrix::from_column_slice(est.prior_cov()),
                *est.noise_cov(),
            )
            .unwrap()
            .with_noise_model(est.noise_model())
            .unwrap();
            let mut belief = Box::new(RunLengthPosterior::<f32, P, 16>::new(prior, ChangeConfig::default()).unwrap());
            let mut rng = Rng::new(7);
            let mut phi = [0.0f32; 4 * P];
            let (mut alarms, mut cholesky_checks) = (0u64, 0u64);
            let (mut plant, mut force, mut s) =
                (CartPole::new(CartPoleParams::new(0.3, 1.0).unwrap(), 0.05, 2).unwrap(), MultiSine::standard(&mut rng), State::zeros());
            for t in 0..steps {
                if t % SEGMENT == 0 {
                    let params = CartPoleParams::new(rng.uniform_in(0.1, 0.5) as f32, rng.uniform_in(0.5, 1.5) as f32);
                    plant = CartPole::new(params.unwrap(), 0.05, 2).unwrap();
                    force = MultiSine::standard(&mut rng);
                    s = State::new(0.0, 0.0, rng.uniform_in(-3.0, 3.0) as f32, 0.0);
                }
                let f: f32 = force.at(0.05 * (t % SEGMENT) as f64);
                let next = plant.step(&s, f).unwrap();
                let noisy = |x: &State<f32>, rng: &mut Rng| x.map(|v| v + (1e-3 * rng.normal()) as f32);
                let (a, b) = (noisy(&s, &mut rng), noisy(&next, &mut rng));
                let offset = est.features_into(&a, f, &mut phi).unwrap();
                let step = belief.update(&SMatrix::from_column_slice(&phi), &offset, &(b - a)).unwrap();
                assert!(step.log_likelihood.is_finite() && step.change_prob.is_finite(), "step {t}: {step:?}");
                alarms += u64::from(step.change_detected);
                for (j, (_, _, cov)) in belief.hypotheses().enumerate() {
                    // Element by element: a transposed copy per hypothesis
                    // and step would cost more than the update itself.
                    let symmetric = (0..P).all(|c| (0..c).all(|r| cov[(r, c)].to_bits() == cov[(c, r)].to_bits()));
                    assert!(symmetric, "step {t}, hypothesis {j}: P is not exactly symmetric");
                    assert!(cov.diagonal().iter().all(|d| *d > 0.0), "step {t}, hypothesis {j}: a variance <= 0");
                    if t % 1000 == 0 {
                        assert!(cov.cholesky().is_some(), "step {t}, hypothesis {j}: P is not positive definite");
                        cholesky_checks += 1;
                    }
                }
                s = next;
                if (t + 1) % 1_000_000 == 0 {
                    println!("{} steps in {:.0} s", t + 1, start.elapsed().as_secs_f64());
                }
            }
            println!(
                "{steps} steps (f32, K = 16) in {:.0} s: {alarms} alarm onsets over {} switches, {cholesky_checks} Cholesky checks",
                start.elapsed().as_secs_f64(),
                steps / SEGMENT
            );
        })
        .unwrap()
        .join()
        .unwrap();
}
