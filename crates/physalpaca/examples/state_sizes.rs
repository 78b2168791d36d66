//! The size of a saved estimator state (module `state`), per bound K and
//! scalar type: the buffer a no_std caller must provide to `save_state`.
//! The size is fixed by the model's dimension, K and the scalar (every
//! K slot is written), up to a few bytes of variable-length counters.
//!
//! `cargo run --release -p physalpaca --features serde --example state_sizes`

use physalpaca::nominal_estimator::NominalEstimator;
use physalpaca::{ChangeDetectingEstimator, NetScalar, OnlineEstimator, State};

fn len_after_steps(e: &mut dyn OnlineEstimator<f64, State = State<f64>, Input = f64>) -> (usize, usize) {
    let fresh = e.state_len();
    for k in 0..300 {
        let s = State::new(0.0, 0.1, 0.5 + 0.01 * f64::from(k), 0.0);
        e.update(&s, 1.0, &State::new(0.0, 0.16, s[2] - 0.01, -0.3)).unwrap();
    }
    (fresh, e.state_len())
}

fn trained<T: NetScalar, const K: usize>() -> usize {
    ChangeDetectingEstimator::<T, K>::pretrained("adaptive").unwrap().state_len()
}

fn main() {
    println!("| estimator | K | f32 bytes | f64 bytes | f64 after 300 steps |");
    println!("|---|---|---|---|---|");
    let (_, a1) = len_after_steps(&mut ChangeDetectingEstimator::<f64, 1>::pretrained("adaptive").unwrap());
    let (_, a4) = len_after_steps(&mut ChangeDetectingEstimator::<f64, 4>::pretrained("adaptive").unwrap());
    let (_, a16) = len_after_steps(&mut ChangeDetectingEstimator::<f64, 16>::pretrained("adaptive").unwrap());
    let (_, a32) = len_after_steps(&mut ChangeDetectingEstimator::<f64, 32>::pretrained("adaptive").unwrap());
    for (k, f32_len, f64_len, after) in [
        (1, trained::<f32, 1>(), trained::<f64, 1>(), a1),
        (4, trained::<f32, 4>(), trained::<f64, 4>(), a4),
        (16, trained::<f32, 16>(), trained::<f64, 16>(), a16),
        (32, trained::<f32, 32>(), trained::<f64, 32>(), a32),
    ] {
        println!("| adaptive (N = 34) | {k} | {f32_len} | {f64_len} | {after} |");
    }
    let nominal = |k: usize| -> (usize, usize, usize) {
        macro_rules! at {
            ($k:literal) => {{
                let f32_len = NominalEstimator::<f32, $k>::standard().unwrap().state_len();
                let mut e = NominalEstimator::<f64, $k>::standard().unwrap();
                let (fresh, after) = len_after_steps(&mut e);
                (f32_len, fresh, after)
            }};
        }
        match k {
            1 => at!(1),
            16 => at!(16),
            _ => unreachable!("only the rows printed"),
        }
    };
    for k in [1, 16] {
        let (f32_len, f64_len, after) = nominal(k);
        println!("| nominal-ls (N = 2) | {k} | {f32_len} | {f64_len} | {after} |");
    }
}
