//! Saving and restoring estimators mid-run (feature `serde`): a restored
//! estimator continues bit for bit as the one that was saved, through a
//! change after the save, in both forms (postcard bytes and serde_json);
//! and every kind of bad state is refused with the estimator unchanged.

use physalpaca::changepoint::Step;
use physalpaca::dynamics::{CartPole, CartPoleParams};
use physalpaca::excitation::{MultiSine, Rng};
use physalpaca::nominal_estimator::NominalEstimator;
use physalpaca::posterior::NoiseModel;
use physalpaca::{ChangeDetectingEstimator, Error, OnlineEstimator, PretrainedEstimator, State, StateError};

/// Runs `f` on a thread with a large stack: a K = 16 estimator in f64 is
/// about 190 kB, and a debug build keeps several copies on the stack.
fn big_stack(f: impl FnOnce() + Send + 'static) {
    std::thread::Builder::new().stack_size(256 << 20).spawn(f).unwrap().join().unwrap();
}

/// A noisy trajectory of `n` transitions whose pole changes at `change`.
fn trajectory(n: usize, change: usize, seed: u64) -> Vec<(State<f64>, f64, State<f64>)> {
    let before = CartPole::new(CartPoleParams::new(0.2, 0.7).unwrap(), 0.05, 4).unwrap();
    let after = CartPole::new(CartPoleParams::new(0.4, 1.2).unwrap(), 0.05, 4).unwrap();
    let mut rng = Rng::new(seed);
    let u = MultiSine::standard(&mut rng);
    let mut s = State::new(0.0, 0.0, 0.3, 0.0);
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let f: f64 = u.at(0.05 * k as f64);
        let plant = if k < change { &before } else { &after };
        let next = plant.step(&s, f).unwrap();
        let noisy = |x: &State<f64>, rng: &mut Rng| x.map(|v| v + 1e-3 * rng.normal());
        out.push((noisy(&s, &mut rng), f, noisy(&next, &mut rng)));
        s = next;
    }
    out
}

fn run(
    e: &mut dyn OnlineEstimator<f64, State = State<f64>, Input = f64>,
    data: &[(State<f64>, f64, State<f64>)],
) -> Vec<(Step<f64>, Option<[f64; 4]>)> {
    data.iter()
        .map(|(s, f, n)| {
            let step = e.update(s, *f, n).unwrap();
            let p = e
                .physical()
                .map(|p| p.map(|p| [p.pole_mass, p.pole_length, p.pole_mass_std, p.pole_length_interval.1]).unwrap());
            (step, p)
        })
        .collect()
}

/// The bits of every number of a run, so that `-0.0 != 0.0` and NaN == NaN.
fn bits(run: &[(Step<f64>, Option<[f64; 4]>)]) -> Vec<u64> {
    let mut out = Vec::new();
    for (s, p) in run {
        out.extend(s.prediction.mean.iter().chain(s.prediction.cov.iter()).map(|x| x.to_bits()));
        out.extend([s.log_likelihood, s.change_prob, s.noise_scale, s.dof].map(f64::to_bits));
        out.extend([s.run_length, u64::from(s.change_detected)]);
        out.extend(p.iter().flatten().map(|x| x.to_bits()));
    }
    out
}

/// Saves `a` after `save_at` steps with `save`, restores a fresh estimator
/// made by `fresh` with `restore`, continues both, and compares.
fn continues_bit_for_bit<E>(
    fresh: impl Fn() -> E,
    save: impl Fn(&E) -> Vec<u8>,
    restore: impl Fn(&mut E, &[u8]),
    change: usize,
    require_alarm: bool,
) where
    E: OnlineEstimator<f64, State = State<f64>, Input = f64>,
{
    let data = trajectory(300, change, 7);
    let save_at = 100;
    let mut a = fresh();
    run(&mut a, &data[..save_at]);
    let saved = save(&a);
    let mut b = fresh();
    restore(&mut b, &saved);
    assert_eq!(b.count(), save_at as u64);
    let rest_a = run(&mut a, &data[save_at..]);
    let rest_b = run(&mut b, &data[save_at..]);
    assert_eq!(bits(&rest_a), bits(&rest_b), "the restored estimator diverged");
    if require_alarm {
        assert!(rest_a.iter().any(|(s, _)| s.change_detected), "the change after the save is detected");
    }
}

fn postcard_save(e: &dyn OnlineEstimator<f64, State = State<f64>, Input = f64>) -> Vec<u8> {
    let mut buf = vec![0u8; e.state_len()];
    let n = e.save_state(&mut buf).unwrap();
    assert_eq!(n, buf.len(), "state_len is exact");
    buf
}

#[test]
fn k1_and_k16_continue_bit_for_bit_through_postcard() {
    big_stack(|| {
        continues_bit_for_bit(
            || PretrainedEstimator::<f64>::pretrained("adaptive").unwrap(),
            |e| postcard_save(e),
            |e, b| e.restore_state(b).unwrap(),
            usize::MAX,
            false,
        );
        continues_bit_for_bit(
            || ChangeDetectingEstimator::<f64>::pretrained("adaptive").unwrap(),
            |e| postcard_save(e),
            |e, b| e.restore_state(b).unwrap(),
            200,
            true,
        );
    });
}

#[test]
fn k16_continues_bit_for_bit_through_serde_json() {
    big_stack(|| {
        let scaled = || {
            let mut e = ChangeDetectingEstimator::<f64>::pretrained("adaptive").unwrap();
            e.set_noise_model(NoiseModel::scaled()).unwrap();
            e.set_process_noise(1e-4).unwrap();
            e
        };
        continues_bit_for_bit(
            scaled,
            |e| serde_json::to_vec(&e.state()).unwrap(),
            |e, b| e.set_state(serde_json::from_slice(b).unwrap()).unwrap(),
            200,
            true,
        );
        continues_bit_for_bit(
            || PretrainedEstimator::<f64>::pretrained("alpaca").unwrap(),
            |e| serde_json::to_vec(&e.state()).unwrap(),
            |e, b| e.set_state(serde_json::from_slice(b).unwrap()).unwrap(),
            usize::MAX,
            false,
        );
    });
}

#[test]
fn the_nominal_estimator_and_the_settings_are_restored() {
    big_stack(|| {
        continues_bit_for_bit(
            || NominalEstimator::<f64, 16>::standard().unwrap(),
            |e| postcard_save(e),
            |e, b| e.restore_state(b).unwrap(),
            200,
            false,
        );
        // The settings travel with the state: a restored estimator built with
        // the defaults has the saved hazard, forgetting and noise model.
        let mut a = ChangeDetectingEstimator::<f64>::pretrained_with(
            "adaptive",
            physalpaca::changepoint::ChangeConfig { hazard: 0.002, window: 1, threshold: 0.99 },
        )
        .unwrap();
        a.set_forgetting(0.99).unwrap();
        a.set_noise_model(NoiseModel::scaled()).unwrap();
        let mut b = ChangeDetectingEstimator::<f64>::pretrained("adaptive").unwrap();
        b.restore_state(&postcard_save(&a)).unwrap();
        assert_eq!((b.change_config(), b.forgetting(), b.noise_model()), (a.change_config(), 0.99, a.noise_model()));
    });
}

#[test]
fn an_f32_state_round_trips() {
    big_stack(|| {
        let mut a = ChangeDetectingEstimator::<f32, 4>::pretrained("adaptive").unwrap();
        let (s, f, n) = (State::new(0.0, 0.0, 0.5, 0.0), 1.0, State::new(0.0, 0.06, 0.49, -0.3));
        for _ in 0..10 {
            a.update(&s, f, &n).unwrap();
        }
        let mut buf = vec![0u8; a.state_len()];
        a.save_state(&mut buf).unwrap();
        let mut b = ChangeDetectingEstimator::<f32, 4>::pretrained("adaptive").unwrap();
        b.restore_state(&buf).unwrap();
        assert_eq!(a.state(), b.state());
        // f32 is 4 bytes a scalar: about half the f64 state.
        let f64_len = ChangeDetectingEstimator::<f64, 4>::pretrained("adaptive").unwrap().state_len();
        assert!(buf.len() * 2 < f64_len + 200, "{} vs {f64_len}", buf.len());
    });
}

fn state_error(r: physalpaca::Result<()>) -> StateError {
    match r {
        Err(Error::State(e)) => e,
        other => panic!("expected a state error, got {other:?}"),
    }
}

/// A state whose bytes were edited, with its checksum made valid again: what
/// a hostile writer can produce.
fn resealed(mut bytes: Vec<u8>, edit: impl FnOnce(&mut [u8])) -> Vec<u8> {
    let n = bytes.len() - 4;
    edit(&mut bytes[..n]);
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI).checksum(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
    bytes
}

#[test]
fn bad_states_are_refused_and_the_estimator_is_unchanged() {
    big_stack(|| {
        let data = trajectory(50, usize::MAX, 3);
        let mut saved_from = ChangeDetectingEstimator::<f64>::pretrained("adaptive").unwrap();
        run(&mut saved_from, &data);
        let good = postcard_save(&saved_from);

        let mut target = ChangeDetectingEstimator::<f64>::pretrained("adaptive").unwrap();
        run(&mut target, &data[..5]);
        let before = target.state();
        let mut check = |bytes: &[u8], expected: &dyn Fn(StateError) -> bool| {
            let e = state_error(target.restore_state(bytes));
            assert!(expected(e), "unexpected refusal {e:?}");
            assert_eq!(target.state(), before, "a refused state changed the estimator");
            assert!(Error::State(e).to_string().starts_with("`state` refused: "));
        };

        // Corruption: every single flipped bit in the first 64 bytes and a
        // sample of the rest; a cut or an extended state; not a state at all.
        for i in (0..64).chain((64..good.len()).step_by(997)) {
            let mut bad = good.clone();
            bad[i] ^= 1 << (i % 8);
            check(&bad, &|e| matches!(e, StateError::Checksum | StateError::NotAState));
        }
        for cut in [0, 3, 8, 100, good.len() - 1] {
            check(&good[..cut], &|e| matches!(e, StateError::Checksum | StateError::Truncated { .. }));
        }
        let mut longer = good.clone();
        longer.push(0);
        check(&longer, &|e| e == StateError::Checksum);
        check(b"{\"header\": 1}\n\n\n", &|e| e == StateError::NotAState);

        // Another model, K, scalar type or kind of estimator.
        let other = postcard_save(&ChangeDetectingEstimator::<f64>::pretrained("adaptive-orth").unwrap());
        check(&other, &|e| matches!(e, StateError::Model { .. }));
        let k4 = postcard_save(&ChangeDetectingEstimator::<f64, 4>::pretrained("adaptive").unwrap());
        check(&k4, &|e| e == StateError::Hypotheses { found: 4, expected: 16 });
        let f32_est = ChangeDetectingEstimator::<f32>::pretrained("adaptive").unwrap();
        let mut f32_bytes = vec![0u8; f32_est.state_len()];
        f32_est.save_state(&mut f32_bytes).unwrap();
        check(&f32_bytes, &|e| e == StateError::Scalar { found: 4, expected: 8 });
        let nominal = postcard_save(&NominalEstimator::<f64, 16>::standard().unwrap());
        check(&nominal, &|e| e == StateError::Kind);
        let alpaca = postcard_save(&ChangeDetectingEstimator::<f64>::pretrained("alpaca").unwrap());
        check(&alpaca, &|e| matches!(e, StateError::Dimension { found: 32, expected: 34 }));

        // A future format version and the one before (byte 4, after the
        // magic), resealed.
        let v = physalpaca::state::VERSION;
        let byte = |x: u16| u8::try_from(x).unwrap();
        for older_or_newer in [v + 1, v - 1, v - 2, 1] {
            let found = older_or_newer;
            check(&resealed(good.clone(), |b| b[4] = byte(found)), &|e| {
                e == StateError::Version { found, expected: v }
            });
        }
        // Content that no update produces, resealed so that only the checks of
        // the belief can catch it: a NaN in the last hypothesis' numbers.
        let nan = resealed(good.clone(), |b| {
            let n = b.len();
            b[n - 60..n - 52].copy_from_slice(&f64::NAN.to_le_bytes());
        });
        check(&nan, &|e| matches!(e, StateError::Invalid { .. }));
        // Random bytes with a valid checksum and the right magic.
        let mut rng = Rng::new(11);
        for len in [20, 200, good.len()] {
            let mut junk: Vec<u8> = (0..len).map(|_| (rng.uniform() * 256.0) as u8).collect();
            junk[..4].copy_from_slice(&good[..4]);
            junk[4..6].copy_from_slice(&good[4..6]);
            let junk = resealed(junk, |_| {});
            let e = state_error(target.restore_state(&junk));
            assert!(!matches!(e, StateError::Checksum | StateError::NotAState), "{e:?}");
            assert_eq!(target.state(), before);
        }

        // A buffer too small is refused.
        let mut small = vec![0u8; 10];
        let e = saved_from.save_state(&mut small).unwrap_err();
        assert!(matches!(e, Error::State(StateError::Truncated { got: 10, .. })), "{e:?}");

        // And the good state restores.
        target.restore_state(&good).unwrap();
        assert_eq!(target.state(), saved_from.state());
    });
}

#[test]
fn hostile_serde_content_is_refused() {
    big_stack(|| {
        let mut e = ChangeDetectingEstimator::<f64, 4>::pretrained("adaptive").unwrap();
        run(&mut e, &trajectory(20, usize::MAX, 5));
        let json: serde_json::Value = serde_json::to_value(e.state()).unwrap();
        let refused = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut v = json.clone();
            edit(&mut v);
            serde_json::from_value::<physalpaca::estimator::EstimatorState<f64, 4>>(v).unwrap_err().to_string()
        };
        let belief = |v: &mut serde_json::Value| v["belief"]["Stacked"].clone();
        assert!(belief(&mut json.clone()).is_object(), "layout: {json:.200}");
        let msg = refused(&|v| v["belief"]["Stacked"]["active"] = 5.into());
        assert!(msg.contains("live hypotheses"), "{msg}");
        let msg = refused(&|v| v["belief"]["Stacked"]["hyps"][0]["cov"][0] = (-1.0).into());
        assert!(msg.contains("covariance"), "{msg}");
        let msg = refused(&|v| v["belief"]["Stacked"]["prior"]["forgetting"] = 1.5.into());
        assert!(msg.contains("forgetting"), "{msg}");
        let msg = refused(&|v| v["belief"]["Stacked"]["config"]["hazard"] = 0.0.into());
        assert!(msg.contains("hazard") || msg.contains("change-detection settings"), "{msg}");
        let msg = refused(&|v| v["belief"]["Stacked"]["hyps"][1]["run_length"] = 1000.into());
        assert!(msg.contains("run length"), "{msg}");
        // A valid belief under another model's header is refused by set_state.
        let mut other = ChangeDetectingEstimator::<f64, 4>::pretrained("adaptive-orth").unwrap();
        let err = other.set_state(e.state()).unwrap_err();
        assert!(matches!(err, Error::State(StateError::Model { .. })), "{err}");
    });
}

#[test]
fn set_posterior_injects_a_belief() {
    big_stack(|| {
        let data = trajectory(100, usize::MAX, 9);
        let mut first = PretrainedEstimator::<f64>::pretrained("adaptive").unwrap();
        run(&mut first, &data);
        let p = first.dim();
        let (mut mean, mut cov) = (vec![0.0; p], vec![0.0; p * p]);
        first.posterior_into(&mut mean, &mut cov).unwrap();
        let mut second = ChangeDetectingEstimator::<f64>::pretrained("adaptive").unwrap();
        second.set_posterior(&mean, &cov).unwrap();
        let (mut m2, mut c2) = (vec![0.0; p], vec![0.0; p * p]);
        second.posterior_into(&mut m2, &mut c2).unwrap();
        assert_eq!(m2, mean);
        let worst = c2.iter().zip(&cov).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst <= 1e-15 * cov.iter().fold(0.0, |m: f64, x| m.max(x.abs())), "{worst}");
        let pe = second.physical_estimate().unwrap();
        let pf = first.physical_estimate().unwrap();
        assert!((pe.pole_mass - pf.pole_mass).abs() < 1e-12 && (pe.pole_length - pf.pole_length).abs() < 1e-12);
        // Refusals leave it unchanged.
        let before = second.state();
        let mut bad = cov.clone();
        bad[0] = -1.0;
        assert!(matches!(second.set_posterior(&mean, &bad), Err(Error::NotPositiveDefinite { matrix: "cov" })));
        assert!(matches!(second.set_posterior(&mean[..3], &cov), Err(Error::LengthMismatch { argument: "mean", .. })));
        assert_eq!(second.state(), before);
    });
}

#[test]
fn least_squares_fits_round_trip() {
    use physalpaca::lsq::{InverseLeastSquares, NominalLeastSquares};
    use physalpaca::nominal::NominalModel;
    let data = trajectory(60, usize::MAX, 4);
    let mut inv = InverseLeastSquares::with_friction(1.0, 9.81, 0.05).unwrap();
    let mut nom = NominalLeastSquares::new(NominalModel::standard());
    for (s, f, n) in &data[..30] {
        inv.update(s, *f, n).unwrap();
        nom.update(s, *f, n).unwrap();
    }
    let save = |len: usize, save: &dyn Fn(&mut [u8]) -> physalpaca::Result<usize>| {
        let mut buf = vec![0u8; len];
        let n = save(&mut buf).unwrap();
        assert_eq!(n, len);
        buf
    };
    let inv_bytes = save(inv.state_len(), &|b| inv.save_state(b));
    let nom_bytes = save(nom.state_len(), &|b| nom.save_state(b));
    let mut inv2 = InverseLeastSquares::<f64>::from_state(&inv_bytes).unwrap();
    let mut nom2 = NominalLeastSquares::<f64>::from_state(&nom_bytes).unwrap();
    assert!(inv2.has_friction());
    for (s, f, n) in &data[30..] {
        inv.update(s, *f, n).unwrap();
        inv2.update(s, *f, n).unwrap();
        nom.update(s, *f, n).unwrap();
        nom2.update(s, *f, n).unwrap();
    }
    assert_eq!((inv, nom), (inv2, nom2));
    let e = InverseLeastSquares::<f64>::from_state(&nom_bytes).unwrap_err();
    assert_eq!(e, Error::State(StateError::Kind));
    let mut bad = inv_bytes.clone();
    bad[10] ^= 4;
    assert_eq!(InverseLeastSquares::<f64>::from_state(&bad).unwrap_err(), Error::State(StateError::Checksum));
}
