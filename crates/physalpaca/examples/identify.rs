//! Simulates a cart-pole with an unknown pole and identifies it online, step
//! by step, with the meta-learned stacked estimator (`adaptive`, the shipped
//! model), the two least-squares baselines and the Bayesian posterior over
//! the nominal physics block alone, printing the estimates against the truth.
//!
//! ```text
//! cargo run --release --example identify [-- m_p l [seed]]
//! ```

use nalgebra::Matrix4;
use physalpaca::State;
use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::estimator::Estimator;
use physalpaca::excitation::{MultiSine, Rng, random_state};
use physalpaca::lsq::{InverseLeastSquares, NominalLeastSquares};
use physalpaca::nominal::NominalModel;
use physalpaca::physical::{PhysicalEstimate, prior_from_ranges};
use physalpaca::posterior::Posterior;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, default: f64| args.get(i).map_or(Ok(default), |a| a.parse::<f64>());
    let (m_p, l) = (arg(0, 0.25)?, arg(1, 0.7)?);
    let seed = arg(2, 1.0)? as u64;
    let (dt, sigma) = (0.05, 1e-3);

    let plant = CartPole::new(CartPoleParams::new(m_p, l)?, dt, 4)?;
    let model = NominalModel::new(1.0, 9.81, 1.0, dt)?;
    let (prior_mean, prior_cov) = prior_from_ranges(0.1, 0.5, 0.5, 1.5)?;
    // The nominal model is an Euler step with D ≈ m_c: the noise covariance
    // has to cover that model error, not only the sensor noise.
    let noise = Matrix4::from_diagonal(&nalgebra::Vector4::new(1e-5, 1e-3, 1e-5, 1e-2));
    let mut posterior = Posterior::<f64, 2>::new(prior_mean, prior_cov, noise)?;
    let mut nominal_ls = NominalLeastSquares::new(model);
    let mut inverse_ls = InverseLeastSquares::new(1.0, 9.81, dt)?;
    let mut adaptive = Estimator::<f64, _, _>::pretrained("adaptive")?;

    let mut rng = Rng::new(seed);
    let force = MultiSine::standard(&mut rng);
    let mut s: State<f64> = random_state(&mut rng);
    let observe = |s: &State<f64>, rng: &mut Rng| s + State::from_fn(|_, _| sigma * rng.normal());
    let mut obs = observe(&s, &mut rng);

    println!("truth: m_p = {m_p:.3} kg, l = {l:.3} m   (dt = {dt} s, noise σ = {sigma}, |F| ≤ 10 N, seed {seed})");
    println!(
        "{:>5} | {:>33} | {:>17} | {:>17} | {:>33}",
        "step", "adaptive (meta-learned), ±1σ", "nominal-ls", "inverse-ls", "nominal block alone, ±1σ"
    );
    println!(
        "{:>5} | {:>16} {:>16} | {:>8} {:>8} | {:>8} {:>8} | {:>16} {:>16}",
        "", "m_p", "l", "m_p", "l", "m_p", "l", "m_p", "l"
    );
    let fmt = |r: physalpaca::Result<physalpaca::physical::PoleParams<f64>>| match r {
        Ok(p) => format!("{:>8.3} {:>8.3}", p.pole_mass, p.pole_length),
        Err(_) => format!("{:>8} {:>8}", "-", "-"),
    };
    for k in 1..=200 {
        let f = force.at(f64::from(k - 1) * dt);
        s = plant.step(&s, f)?;
        let next_obs = observe(&s, &mut rng);
        nominal_ls.update(&obs, f, &next_obs)?;
        inverse_ls.update(&obs, f, &next_obs)?;
        let (phi, b) = model.features(&obs, f)?;
        posterior.update(&phi, &b, &(next_obs - obs))?;
        adaptive.update(&obs, f, &next_obs)?;
        obs = next_obs;
        if [1, 2, 5, 10, 20, 50, 100, 200].contains(&k) {
            let est = PhysicalEstimate::from_nominal(posterior.mean(), posterior.cov())?;
            let ad = adaptive.physical().expect("adaptive has a physical block")?;
            println!(
                "{k:>5} | {:>7.3} ± {:<6.3} {:>7.3} ± {:<6.3} | {} | {} | {:>7.3} ± {:<6.3} {:>7.3} ± {:<6.3}",
                ad.pole_mass,
                ad.pole_mass_std,
                ad.pole_length,
                ad.pole_length_std,
                fmt(nominal_ls.estimate()),
                fmt(inverse_ls.estimate()),
                est.pole_mass,
                est.pole_mass_std,
                est.pole_length,
                est.pole_length_std
            );
        }
    }
    println!(
        "\nnominal-ls and the nominal block alone fit the Euler, D ≈ m_c approximation of DESIGN §2 and stay\n\
         biased; the meta-learned features absorb that model error, so the same physical block stacked with\n\
         them converges to the truth. inverse-ls regresses the exact force-form dynamics."
    );
    Ok(())
}
