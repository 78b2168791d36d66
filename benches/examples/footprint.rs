//! Bytes of estimator state (the belief, scratch and model handles, and in
//! f64 the network converted to f64 once, 103 kB; the shipped weights
//! themselves are `static` data, 12 608 + 2 · 64 + 128 network parameters
//! in `f32`, plus the prior):
//!
//! ```sh
//! cargo run --release -p physalpaca-benches --example footprint
//! ```

use physalpaca::estimator::Estimator;

type Est<T, const K: usize> = Estimator<T, &'static [f32], &'static str, K>;

fn main() {
    println!("| K | f32 | f64 |");
    println!("|---|---|---|");
    println!("| 1 | {} | {} |", size_of::<Est<f32, 1>>(), size_of::<Est<f64, 1>>());
    println!("| 4 | {} | {} |", size_of::<Est<f32, 4>>(), size_of::<Est<f64, 4>>());
    println!("| 16 | {} | {} |", size_of::<Est<f32, 16>>(), size_of::<Est<f64, 16>>());
    println!("| 32 | {} | {} |", size_of::<Est<f32, 32>>(), size_of::<Est<f64, 32>>());
}
