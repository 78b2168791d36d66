//! The closed-loop benchmark of `docs/control.md`: swing up and balance
//! random poles that change mid-run, with the same control law and five
//! sources of the pole estimate.
//!
//! ```text
//! cargo run --release -p physalpaca-control --example balance [-- --poles N] [--seed S] [--sigma S] [--trace PATH [--trace-pole I]]
//! ```
//!
//! * Two pole sets of `N` (default 200) poles each: `wide` (m_p 0.05–0.8 kg,
//!   l 0.3–2.0 m) and `training` (before and after the change inside the
//!   training ranges m_p 0.1–0.5 kg, l 0.5–1.5 m).
//! * Each run: 20 s at dt = 0.05 s, starting near hanging down
//!   (θ, ω uniform in ±0.1), the pole changing at 10 s (m_p and l each
//!   multiplied or divided by a factor uniform in 1.3–1.6, the direction that
//!   stays in the set's ranges).
//! * Controllers: fixed, `inverse-ls` (and with friction regressors), the
//!   meta-learned `adaptive` with K = 1 and with change detection (K = 16),
//!   and, as extra rows, K = 16 with the noise scale plugged in, the
//!   force-space estimators, and two K = 16 controllers in f32.
//! * Conditions: σ = 1e-3; σ = 1e-2; σ = 1e-3 with unmodelled friction
//!   (b_c uniform in 0–1 N·s/m, b_p in 0–0.05 N·m·s/rad, as the `friction`
//!   scenario).
//!   `--sigma S` runs the first and the last at σ = S instead (the same
//!   poles and sensor seeds; no targets are printed).
//! * Success: |wrap(θ − π)| < 0.2 rad at every step of the last 5 s.
//! * The last column: the fraction of the steps spent balancing at which
//!   the true m_p and l lie inside the estimate's 90% intervals
//!   (`episode::Coverage`), before and after the change.
//!
//! `--trace PATH` also writes a CSV of one run (pole `--trace-pole i`, 0 by
//! default, of the `training` set at σ = 1e-3 or the `--sigma`, the same
//! run as in its table) for the meta-learned controller with change
//! detection, the force-space one (`force-physics`, K = 16) and the fixed
//! one; `benches/plot_control.py` draws `docs/figures/control.png`
//! from it.

use std::fmt::Write as _;
use std::io::Write as _;

use physalpaca::dynamics::CartPoleParams;
use physalpaca::estimator::Estimator;
use physalpaca::excitation::Rng;
use physalpaca::lsq::InverseLeastSquares;
use physalpaca::posterior::NoiseModel;
use physalpaca::{ForceEstimator, OnlineEstimator, PretrainedForce, Real, State};
type Result<T, E = physalpaca::Error> = core::result::Result<T, E>;
use physalpaca_control::episode::{self, Coverage, Outcome, Sample, Scenario};
use physalpaca_control::{Bayesian, Config, Controller, Fixed, Force, Identifier};

/// A pole set: its ranges.
struct PoleSet {
    name: &'static str,
    mass: (f64, f64),
    length: (f64, f64),
}

const SETS: [PoleSet; 2] = [
    PoleSet { name: "wide (m_p 0.05–0.8 kg, l 0.3–2.0 m)", mass: (0.05, 0.8), length: (0.3, 2.0) },
    PoleSet {
        name: "within the training ranges (m_p 0.1–0.5 kg, l 0.5–1.5 m)", mass: (0.1, 0.5), length: (0.5, 1.5)
    },
];

/// A condition: noise and friction.
#[derive(Clone, Copy)]
struct Condition {
    noise_std: f64,
    friction: bool,
}

impl Condition {
    /// `σ = 1e-3`, with `, unmodelled friction` where it applies.
    fn name(&self) -> String {
        let friction = if self.friction { ", unmodelled friction" } else { "" };
        format!("σ = {:e}{friction}", self.noise_std)
    }
}

const CONDITIONS: [Condition; 3] = [
    Condition { noise_std: 1e-3, friction: false },
    Condition { noise_std: 1e-2, friction: false },
    Condition { noise_std: 1e-3, friction: true },
];

/// The conditions of a run, each with the index that seeds its poles:
/// the three of the protocol, or with `--sigma S` the first and the last
/// at noise `S` (the same poles and sensor seeds as at σ = 1e-3).
fn conditions(sigma: Option<f64>) -> Vec<(usize, Condition)> {
    match sigma {
        None => CONDITIONS.iter().copied().enumerate().collect(),
        Some(s) => [0, 2].iter().map(|&i| (i, Condition { noise_std: s, ..CONDITIONS[i] })).collect(),
    }
}

/// Multiplies or divides `x` by a factor in 1.3–1.6, the way that stays in `range`.
fn changed(x: f64, range: (f64, f64), rng: &mut Rng) -> f64 {
    let f = rng.uniform_in(1.3, 1.6);
    let up = rng.uniform() < 0.5;
    let (a, b) = if up { (x * f, x / f) } else { (x / f, x * f) };
    if (range.0..=range.1).contains(&a) { a } else { b }
}

/// The scenarios of one set under one condition (seeded by set, condition and pole).
fn scenarios(set: &PoleSet, cond: &Condition, poles: usize, seed: u64) -> Result<Vec<(Scenario<f64>, u64)>> {
    let mut rng = Rng::new(seed);
    let mut out = Vec::with_capacity(poles);
    for i in 0..poles {
        let (m, l) = (rng.uniform_in(set.mass.0, set.mass.1), rng.uniform_in(set.length.0, set.length.1));
        let (m2, l2) = (changed(m, set.mass, &mut rng), changed(l, set.length, &mut rng));
        let (b_c, b_p) = (rng.uniform_in(0.0, 1.0), rng.uniform_in(0.0, 0.05));
        let (b_c, b_p) = if cond.friction { (b_c, b_p) } else { (0.0, 0.0) };
        let before = CartPoleParams::new(m, l)?.with_damping(b_c, b_p)?;
        let after = CartPoleParams::new(m2, l2)?.with_damping(b_c, b_p)?;
        let initial = State::new(0.0, 0.0, rng.uniform_in(-0.1, 0.1), rng.uniform_in(-0.1, 0.1));
        out.push((Scenario::protocol(before, after, cond.noise_std, initial), seed ^ (i as u64 + 1) << 20));
    }
    Ok(out)
}

/// Everything one controller did on one set of scenarios.
struct Stats {
    name: String,
    outcomes: Vec<Outcome>,
    coverage: Coverage,
}

/// The coverage cell: `m_p / l before → m_p / l after`, fractions of the
/// balancing steps; `–` for a point estimate.
fn coverage_cell(c: &Coverage) -> String {
    if !c.has_width {
        return "–".to_string();
    }
    let pair =
        |after: bool| c.fractions(after).map_or_else(|| "– / –".to_string(), |(m, l)| format!("{m:.2} / {l:.2}"));
    format!("{} → {}", pair(false), pair(true))
}

fn median(mut xs: Vec<f64>) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    Some(if n % 2 == 1 { xs[n / 2] } else { 0.5 * (xs[n / 2 - 1] + xs[n / 2]) })
}

fn fmt_opt(x: Option<f64>, unit: &str) -> String {
    x.map_or_else(|| "–".to_string(), |v| format!("{v:.2}{unit}"))
}

impl Stats {
    fn successes(&self) -> usize {
        self.outcomes.iter().filter(|o| o.success).count()
    }
    fn row(&self) -> String {
        let n = self.outcomes.len();
        let up: Vec<f64> = self.outcomes.iter().filter_map(|o| o.time_to_upright).collect();
        let fell: Vec<f64> =
            self.outcomes.iter().filter(|o| o.success).filter_map(|o| o.recovery).filter(|&r| r > 0.0).collect();
        let effort = median(self.outcomes.iter().map(|o| o.force_rms).collect());
        let alarms = |f: fn(&Outcome) -> u32| self.outcomes.iter().map(|o| f64::from(f(o))).sum::<f64>() / n as f64;
        let (before, after) = (alarms(|o| o.alarms_before), alarms(|o| o.alarms_after));
        format!(
            "| {} | {}/{} ({:.1}%) | {}/{} | {} | {} | {} | {} | {before:.2} / {after:.2} | {} |",
            self.name,
            self.successes(),
            n,
            100.0 * self.successes() as f64 / n as f64,
            up.len(),
            n,
            fmt_opt(median(up.clone()), " s"),
            fmt_opt(effort, " N"),
            fell.len(),
            fmt_opt(median(fell), " s"),
            coverage_cell(&self.coverage),
        )
    }
}

fn bench<T: Real, I: Identifier<T>>(
    controller: &mut Controller<T, I>,
    name: &str,
    scenarios: &[(Scenario<T>, u64)],
) -> Result<Stats> {
    let mut outcomes = Vec::with_capacity(scenarios.len());
    let mut coverage = Coverage::default();
    for (sc, noise_seed) in scenarios {
        controller.reset();
        outcomes.push(episode::run(controller, sc, &mut Rng::new(*noise_seed), |s| coverage.add(s, sc.change_step))?);
    }
    Ok(Stats { name: name.to_string(), outcomes, coverage })
}

/// The same scenario in `f32`, for the controllers that run in `f32`
/// (as on a microcontroller): the pole set's parameters, the noise and the
/// initial state rounded once; the plant is simulated in `f32` too.
fn in_f32(sc: &Scenario<f64>) -> Result<Scenario<f32>> {
    // `scenarios` sets the pole, its friction and damping on the default
    // cart (m_c = 1 kg, g = 9.81 m/s²), which `new` gives in f32 too.
    let params = |p: &CartPoleParams<f64>| {
        CartPoleParams::new(p.pole_mass() as f32, p.pole_length() as f32)?
            .with_damping(p.cart_friction() as f32, p.pivot_damping() as f32)
    };
    let s = &sc.initial;
    let initial = State::new(s[0] as f32, s[1] as f32, s[2] as f32, s[3] as f32);
    Ok(Scenario::protocol(params(&sc.before)?, params(&sc.after)?, sc.noise_std as f32, initial))
}

fn all_controllers(scenarios: &[(Scenario<f64>, u64)]) -> Result<Vec<Stats>> {
    let cfg = Config::default();
    let cfg32 = Config::<f32>::default();
    let in32 = scenarios.iter().map(|(sc, seed)| Ok((in_f32(sc)?, *seed))).collect::<Result<Vec<_>>>()?;
    Ok(vec![
        bench(&mut Controller::new(Fixed, cfg)?, "fixed (nominal m_p 0.3 kg, l 1.0 m)", scenarios)?,
        bench(&mut Controller::new(InverseLeastSquares::new(1.0, 9.81, 0.05)?, cfg)?, "inverse-ls", scenarios)?,
        bench(
            &mut Controller::new(InverseLeastSquares::with_friction(1.0, 9.81, 0.05)?, cfg)?,
            "inverse-ls with friction regressors",
            scenarios,
        )?,
        bench(
            &mut Controller::new(Bayesian(Estimator::<f64, _, _, 1>::pretrained("adaptive")?), cfg)?,
            "meta-learned `adaptive`, K = 1",
            scenarios,
        )?,
        bench(
            &mut Controller::new(Bayesian(Estimator::<f64, _, _, 16>::pretrained("adaptive")?), cfg)?,
            "meta-learned `adaptive`, change detection K = 16",
            scenarios,
        )?,
        bench(
            &mut Controller::new(Bayesian(plugged_in(Estimator::<f64, _, _, 16>::pretrained("adaptive")?)?), cfg)?,
            "meta-learned `adaptive`, K = 16, noise scale plugged in (extra row)",
            scenarios,
        )?,
        bench(
            &mut Controller::new(Force(PretrainedForce::<f64, 1>::by_name("force-physics")?), cfg)?,
            "force space `force-physics`, K = 1 (extra row)",
            scenarios,
        )?,
        bench(
            &mut Controller::new(Force(PretrainedForce::<f64, 16>::by_name("force-physics")?), cfg)?,
            "force space `force-physics`, K = 16 (extra row)",
            scenarios,
        )?,
        bench(
            &mut Controller::new(Force(PretrainedForce::<f64, 16>::by_name("force-learned")?), cfg)?,
            "force space `force-learned`, K = 16 (extra row)",
            scenarios,
        )?,
        bench(
            &mut Controller::new(Force(plugged_in_force(PretrainedForce::<f64, 16>::by_name("force-physics")?)?), cfg)?,
            "force space `force-physics`, K = 16, noise scale plugged in (extra row)",
            scenarios,
        )?,
        bench(
            &mut Controller::new(Bayesian(Estimator::<f32, _, _, 16>::pretrained("adaptive")?), cfg32)?,
            "meta-learned `adaptive`, K = 16, in f32 (extra row)",
            &in32,
        )?,
        bench(
            &mut Controller::new(Force(PretrainedForce::<f32, 16>::by_name("force-physics")?), cfg32)?,
            "force space `force-physics`, K = 16, in f32 (extra row)",
            &in32,
        )?,
    ])
}

/// `e` with its unknown noise scale plugged into the θ update
/// (`NoiseModel::plug_in`) instead of the file's conjugate form, so that
/// the prior of θ, a fresh hypothesis' included, stays in θ's units
/// whatever the sensor's noise (design §6, "Unknown noise scale").
fn plugged_in<E: OnlineEstimator<f64>>(mut e: E) -> Result<E> {
    e.set_noise_model(NoiseModel::plug_in())?;
    Ok(e)
}

/// [`plugged_in`] for a force-space estimator.
fn plugged_in_force<E: ForceEstimator<f64>>(mut e: E) -> Result<E> {
    e.set_noise_model(NoiseModel::plug_in())?;
    Ok(e)
}

/// The seed of the scenarios of set `si` under condition `ci`.
fn table_seed(seed: u64, si: usize, ci: usize) -> u64 {
    seed.wrapping_mul(1000) + (si * 10 + ci) as u64
}

fn write_trace(path: &str, seed: u64, pole: usize, sigma: Option<f64>) -> Result<(), Box<dyn std::error::Error>> {
    let cond = conditions(sigma)[0].1;
    let (sc, noise_seed) = scenarios(&SETS[1], &cond, pole + 1, table_seed(seed, 1, 0))?[pole];
    let mut out = String::from(
        "controller,t,x,theta,force,mode,pole_mass,pole_mass_lo,pole_mass_hi,pole_mass_std,pole_length,pole_length_lo,pole_length_hi,pole_length_std,change_detected,redesigned,true_pole_mass,true_pole_length\n",
    );
    let mut write = |name: &str, s: &Sample<f64>| {
        let e = &s.estimate;
        let _ = writeln!(
            out,
            "{name},{:.2},{:.5},{:.5},{:.5},{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{},{},{:.5},{:.5}",
            f64::from(s.step) * sc.dt,
            s.state[0],
            s.state[2],
            s.force,
            s.mode,
            e.pole_mass_median,
            e.pole_mass_interval.0,
            e.pole_mass_interval.1,
            e.pole_mass_std,
            e.pole_length_median,
            e.pole_length_interval.0,
            e.pole_length_interval.1,
            e.pole_length_std,
            u8::from(s.change_detected),
            u8::from(s.redesigned),
            s.params.pole_mass(),
            s.params.pole_length(),
        );
    };
    let cfg = Config::default();
    let mut adaptive = Controller::new(Bayesian(Estimator::<f64, _, _, 16>::pretrained("adaptive")?), cfg)?;
    let a = episode::run(&mut adaptive, &sc, &mut Rng::new(noise_seed), |s| write("adaptive K=16", s))?;
    let mut physics = Controller::new(Force(PretrainedForce::<f64, 16>::by_name("force-physics")?), cfg)?;
    let p = episode::run(&mut physics, &sc, &mut Rng::new(noise_seed), |s| write("force-physics K=16", s))?;
    let mut fixed = Controller::new(Fixed, cfg)?;
    let f = episode::run(&mut fixed, &sc, &mut Rng::new(noise_seed), |s| write("fixed", s))?;
    std::fs::File::create(path)?.write_all(out.as_bytes())?;
    println!(
        "trace: pole {:.3} kg, {:.3} m → {:.3} kg, {:.3} m, {}; success: adaptive K = 16 {}, force-physics K = 16 {}, \
         fixed {}; written to {path}",
        sc.before.pole_mass(),
        sc.before.pole_length(),
        sc.after.pole_mass(),
        sc.after.pole_length(),
        cond.name(),
        a.success,
        p.success,
        f.success
    );
    Ok(())
}

/// A flag's value parsed, or an error that names the flag and what it takes.
fn parsed<T: std::str::FromStr>(value: Option<&String>, name: &str, expected: &str) -> Result<Option<T>, String> {
    value.map(|v| v.parse().map_err(|_| format!("{name}: expected {expected}, got {v:?}"))).transpose()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1));
    let poles: usize = parsed(flag("--poles"), "--poles", "a number of poles")?.unwrap_or(200);
    let seed: u64 = parsed(flag("--seed"), "--seed", "a seed (an unsigned integer)")?.unwrap_or(14);
    let sigma: Option<f64> = parsed(flag("--sigma"), "--sigma", "a noise level such as 3e-3")?;
    if let Some(s) = sigma
        && !(s.is_finite() && s >= 0.0)
    {
        return Err(format!("--sigma: expected a finite noise level ≥ 0, got {s}").into());
    }
    if let Some(path) = flag("--trace") {
        let pole: usize = parsed(flag("--trace-pole"), "--trace-pole", "a pole index")?.unwrap_or(0);
        write_trace(path, seed, pole, sigma)?;
    }
    if poles == 0 {
        return Ok(());
    }
    let commit = std::process::Command::new("git")
        .args(["describe", "--always", "--dirty", "--abbrev=7"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or_else(|| "unknown".to_string(), |o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    let shown: Vec<&str> = args.iter().map(String::as_str).collect();
    let extra = if shown.is_empty() { String::new() } else { format!(" -- {}", shown.join(" ")) };
    println!(
        "Printed by `cargo run --release -p physalpaca-control --example balance{extra}` at commit {commit}: \
         {poles} poles per set, seed {seed}."
    );
    let header = "| controller | success | up at the change | time to upright (median) | force RMS (median) | fell after the change (successes) | back up after (median) | alarm onsets per run, before / after the change | truth inside the 90% interval while balancing, m_p / l, before → after the change |\n|---|---|---|---|---|---|---|---|---|";
    // Successes per (set, condition): fixed, inverse-ls, K = 16.
    let mut summary = Vec::new();
    for (si, set) in SETS.iter().enumerate() {
        for &(ci, cond) in &conditions(sigma) {
            let scs = scenarios(set, &cond, poles, table_seed(seed, si, ci))?;
            let stats = all_controllers(&scs)?;
            println!("\n### {}, {}\n\n{header}", set.name, cond.name());
            for s in &stats {
                println!("{}", s.row());
            }
            summary.push((si, ci, stats.iter().map(Stats::successes).collect::<Vec<_>>(), poles));
        }
    }
    if sigma.is_some() {
        // The targets are stated at the protocol's noise levels.
        return Ok(());
    }
    println!("\n### Targets\n");
    for (si, ci, succ, n) in &summary {
        let (fixed, inv, detect) = (succ[0], succ[1], succ[4]);
        if *si == 1 && *ci == 0 {
            let rate = 100.0 * detect as f64 / *n as f64;
            println!(
                "- K = 16 within the training ranges with the pole change, σ = 1e-3: {rate:.1}% success (target ≥ 95%: {})",
                if rate >= 95.0 { "met" } else { "missed" }
            );
        }
        if *ci > 0 {
            println!(
                "- {}, {}: K = 16 {detect} vs fixed {fixed}, inverse-ls {inv} (target strictly more than both: {})",
                SETS[*si].name,
                CONDITIONS[*ci].name(),
                if detect > fixed && detect > inv { "met" } else { "missed" }
            );
        }
    }
    Ok(())
}
