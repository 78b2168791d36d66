//! Arbitrary bytes into the weights loader: refused or accepted, never a
//! panic, a hang or an allocation past the input plus the 1 MiB header limit
//! (run with `-rss_limit_mb` to check the last). An accepted model must also
//! build an estimator or be refused by it cleanly.
#![no_main]

use libfuzzer_sys::fuzz_target;
use physalpaca::estimator::Estimator;

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = physalpaca::weights::from_bytes(data) {
        let _ = Estimator::<f64, _, _>::new(model);
    }
});
