//! Simulates a cart-pole with an unknown pole and identifies it online, step
//! by step, then changes the pole mid-run and shows change detection
//! re-identifying it.
//!
//! Part 1 compares the meta-learned stacked estimator (`adaptive`, the
//! shipped model), the two least-squares baselines and the Bayesian nominal
//! block alone (`NominalEstimator`). Part 2 swaps the pole at step 200 and
//! compares `adaptive` without change detection, with a forgetting factor
//! and with change detection over 16 run-length hypotheses.
//!
//! ```text
//! cargo run --release --example identify [-- m_p l [seed [m_p_after l_after]]]
//! ```

use physalpaca::State;
use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::estimator::Estimator;
use physalpaca::excitation::{MultiSine, Rng, random_state};
use physalpaca::force_space::ForceSpaceEstimator;
use physalpaca::lsq::{InverseLeastSquares, NominalLeastSquares};
use physalpaca::nominal::NominalModel;
use physalpaca::nominal_estimator::NominalEstimator;
use physalpaca::physical::{PhysicalEstimate, PoleParams};
use physalpaca::posterior::NoiseModel;
use physalpaca::{ForceEstimator, OnlineEstimator};

/// Steps of the run; the pole changes after `CHANGE`.
const CHANGE: u32 = 200;
const STEPS: u32 = 300;

const READING: &str = "nominal-ls and the nominal block alone fit the Euler, D ≈ m_c model of docs/design.md §2 and stay\n\
         biased; the meta-learned features absorb that model error, so the same physical block stacked with\n\
         them converges to the truth. inverse-ls regresses the exact force-form dynamics. After the change,\n\
         the plain posterior averages the two poles and stays confident about the wrong one; forgetting\n\
         drifts over; change detection restarts the belief at the change. The force-space block regresses the\n\
         same exact dynamics as inverse-ls with a prior, friction columns and change detection.";

/// The median ± one standard deviation (for one hypothesis the median is
/// the mean; for the run-length mixture the standard deviation is the
/// moment-matched one, wider than the 90% interval).
fn pm(e: &PhysicalEstimate<f64>) -> String {
    format!(
        "{:>7.3} ± {:<6.3} {:>7.3} ± {:<6.3}",
        e.pole_mass_median, e.pole_mass_std, e.pole_length_median, e.pole_length_std
    )
}

fn ls(r: physalpaca::Result<PoleParams<f64>>) -> String {
    match r {
        Ok(p) => format!("{:>8.3} {:>8.3}", p.pole_mass, p.pole_length),
        Err(_) => format!("{:>8} {:>8}", "-", "-"),
    }
}

/// The alarm onsets of a run, relative to the change.
fn onsets(alarms: &[u32]) -> String {
    let after: Vec<String> = alarms.iter().filter(|&&k| k > CHANGE).map(|k| format!("+{}", k - CHANGE)).collect();
    let before = alarms.iter().filter(|&&k| k <= CHANGE).count();
    let after = if after.is_empty() { "none".to_string() } else { after.join(", ") };
    format!("alarm onsets at steps {after} after the change; {before} false alarm(s) in the {CHANGE} steps before it")
}

/// The scaled detector's alarms, then the force-space block's alarms and
/// its read-outs (the medians) with their 90% intervals.
fn print_alarms_and_force_space(scaled: &[u32], alarms: &[u32], reads: &[(u32, PhysicalEstimate<f64>)]) {
    println!("with an unknown noise scale (NoiseModel::scaled()): {}.", onsets(scaled));
    println!("\nthe force-space physics block (ForceSpaceEstimator, K = 16, no network): {}.", onsets(alarms));
    for (k, e) in reads {
        let ((m0, m1), (l0, l1)) = (e.pole_mass_interval, e.pole_length_interval);
        println!(
            "  after step {k:>3}: m_p = {:.3} kg (90%: {m0:.3}–{m1:.3}), l = {:.3} m (90%: {l0:.3}–{l1:.3})",
            e.pole_mass_median, e.pole_length_median
        );
    }
}

/// The truth and Part 1's table header.
fn print_header([m_p, l, m_p2, l2]: [f64; 4], dt: f64, sigma: f64, seed: u64) {
    println!(
        "truth: m_p = {m_p:.3} kg, l = {l:.3} m, then {m_p2:.3} kg, {l2:.3} m after step {CHANGE}   \
         (dt = {dt} s, noise σ = {sigma}, |F| ≤ 10 N, seed {seed})\n"
    );
    println!("Part 1: identification (estimates after each number of observed transitions)");
    println!(
        "{:>5} | {:>33} | {:>17} | {:>17} | {:>33}",
        "step", "adaptive (meta-learned), ±1σ", "nominal-ls", "inverse-ls", "nominal block alone, ±1σ"
    );
    println!(
        "{:>5} | {:>16} {:>16} | {:>8} {:>8} | {:>8} {:>8} | {:>16} {:>16}",
        "", "m_p", "l", "m_p", "l", "m_p", "l", "m_p", "l"
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, default: f64| args.get(i).map_or(Ok(default), |a| a.parse::<f64>());
    let (m_p, l) = (arg(0, 0.25)?, arg(1, 0.7)?);
    let seed = arg(2, 1.0)? as u64;
    let (m_p2, l2) = (arg(3, 0.45)?, arg(4, 1.3)?);
    let (dt, sigma) = (0.05, 1e-3);

    let plants =
        [CartPole::new(CartPoleParams::new(m_p, l)?, dt, 4)?, CartPole::new(CartPoleParams::new(m_p2, l2)?, dt, 4)?];
    let mut nominal_ls = NominalLeastSquares::new(NominalModel::new(1.0, 9.81, 1.0, dt)?);
    let mut inverse_ls = InverseLeastSquares::new(1.0, 9.81, dt)?;
    // The nominal block alone, Bayesian: training-range prior, and a noise
    // covariance that covers the nominal model's own error (`docs/design.md#bayesian-nominal-ls`).
    let mut nominal = NominalEstimator::<f64>::standard()?;
    let mut adaptive = Estimator::<f64, _, _>::pretrained("adaptive")?;
    let mut forgetting = Estimator::<f64, _, _>::pretrained("adaptive")?;
    forgetting.set_forgetting(0.95)?;
    let mut detecting = Estimator::<f64, _, _, 16>::pretrained("adaptive")?; // ChangeConfig::default()
    let config = detecting.change_config();
    // The same detector with an unknown noise scale (Student-t predictive).
    let mut scaled = Estimator::<f64, _, _, 16>::pretrained("adaptive")?;
    scaled.set_noise_model(NoiseModel::scaled())?;
    // The physics block alone in force space, exact, with its defaults (K = 16).
    let mut force_space = ForceSpaceEstimator::<f64, 16>::standard()?;
    let (mut force_alarms, mut force_reads) = (Vec::new(), Vec::new());

    let mut rng = Rng::new(seed);
    let force = MultiSine::standard(&mut rng);
    let mut s: State<f64> = random_state(&mut rng);
    let observe = |s: &State<f64>, rng: &mut Rng| s + State::from_fn(|_, _| sigma * rng.normal());
    let mut obs = observe(&s, &mut rng);

    print_header([m_p, l, m_p2, l2], dt, sigma, seed);
    let (mut alarms, mut scaled_alarms) = (Vec::new(), Vec::new());
    for k in 1..=STEPS {
        if k == CHANGE + 1 {
            println!("\nPart 2: the pole changes to {m_p2:.3} kg, {l2:.3} m (steps after the change)");
            println!(
                "{:>5} | {:>33} | {:>33} | {:>33} | {:>12}",
                "step",
                "adaptive, no detection",
                "adaptive, forgetting λ = 0.95",
                "adaptive + change detection",
                "P(change)"
            );
        }
        let f = force.at(f64::from(k - 1) * dt);
        s = plants[usize::from(k > CHANGE)].step(&s, f)?;
        let next_obs = observe(&s, &mut rng);
        nominal_ls.update(&obs, f, &next_obs)?;
        inverse_ls.update(&obs, f, &next_obs)?;
        nominal.update(&obs, f, &next_obs)?;
        adaptive.update(&obs, f, &next_obs)?;
        forgetting.update(&obs, f, &next_obs)?;
        let step = detecting.update(&obs, f, &next_obs)?;
        // `change_detected` marks an alarm's onset, once per crossing.
        if step.change_detected {
            alarms.push(k);
        }
        if scaled.update(&obs, f, &next_obs)?.change_detected {
            scaled_alarms.push(k);
        }
        if force_space.update(&obs, f, &next_obs)?.change_detected {
            force_alarms.push(k);
        }
        if [20, CHANGE, CHANGE + 50].contains(&k) {
            force_reads.push((k, force_space.physical()?));
        }
        obs = next_obs;
        let physical = |e: &Estimator<f64, _, _>| e.physical().expect("adaptive has a physical block");
        if k <= CHANGE && [1, 2, 5, 10, 20, 50, 100, 200].contains(&k) {
            println!(
                "{k:>5} | {} | {} | {} | {}",
                pm(&physical(&adaptive)?),
                ls(nominal_ls.estimate()),
                ls(inverse_ls.estimate()),
                pm(&nominal.physical().expect("the nominal block is physical")?)
            );
        }
        if k > CHANGE && [1, 2, 3, 5, 10, 20, 50, 100].contains(&(k - CHANGE)) {
            let d = detecting.physical().expect("adaptive has a physical block")?;
            println!(
                "{:>+5} | {} | {} | {} | {:>12.3}",
                k - CHANGE,
                pm(&physical(&adaptive)?),
                pm(&physical(&forgetting)?),
                pm(&d),
                step.change_prob
            );
        }
    }
    println!(
        "\nchange detection (K = 16, hazard {}, P(run length ≤ {}) > {}): {}.",
        config.hazard,
        config.window,
        config.threshold,
        onsets(&alarms)
    );
    print_alarms_and_force_space(&scaled_alarms, &force_alarms, &force_reads);
    println!("\n{READING}");
    Ok(())
}
