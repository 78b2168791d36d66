//! How much stack a K = 16, f64 `adaptive` estimator needs: built and
//! updated once (`none`), then also saved (`save`), restored from bytes
//! (`postcard`) or from JSON (`json`), on a thread with `KB` kB of stack.
//! A stack overflow aborts the process, so one run tests one size:
//!
//! ```text
//! cargo build --release -p physalpaca --features serde --example stack_probe
//! for kb in 512 1024 1536 2048 3072 4096; do
//!   target/release/examples/stack_probe $kb postcard && break; done
//! ```
use physalpaca::{ChangeDetectingEstimator, OnlineEstimator, State};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (Some(kb), Some(which)) = (args.get(1).and_then(|a| a.parse::<usize>().ok()), args.get(2).cloned()) else {
        eprintln!("usage: stack_probe KB none|save|postcard|json");
        std::process::exit(2);
    };
    let run = move || {
        let mut est = Box::new(ChangeDetectingEstimator::<f64>::pretrained("adaptive").unwrap());
        est.update(&State::new(0.0, 0.0, 0.5, 0.0), 1.0, &State::new(0.0, 0.06, 0.49, -0.3)).unwrap();
        let mut restored = Box::new(ChangeDetectingEstimator::<f64>::pretrained("adaptive").unwrap());
        let mut buf = vec![0u8; est.state_len()];
        match which.as_str() {
            "none" => {}
            "save" => drop(est.save_state(&mut buf).unwrap()),
            "postcard" => {
                let n = est.save_state(&mut buf).unwrap();
                restored.restore_state(&buf[..n]).unwrap();
            }
            "json" => {
                let json = serde_json::to_string(&est.state()).unwrap();
                restored.set_state(serde_json::from_str(&json).unwrap()).unwrap();
            }
            other => panic!("unknown case {other:?}"),
        }
    };
    std::thread::Builder::new().stack_size(kb << 10).spawn(run).unwrap().join().unwrap();
    println!("{kb} kB: ok");
}
