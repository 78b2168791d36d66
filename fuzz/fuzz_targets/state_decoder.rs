//! Arbitrary bytes into `restore_state`, behind a recomputed checksum half
//! of the time (so that the decoder behind it is reached): refused or
//! accepted, never a panic; a refused state leaves the estimator unchanged.
#![no_main]

use libfuzzer_sys::fuzz_target;
use physalpaca::{ChangeDetectingEstimator, OnlineEstimator};

fuzz_target!(|data: &[u8]| {
    let mut est = ChangeDetectingEstimator::<f32, 4>::pretrained("adaptive").expect("the shipped model builds");
    let before = est.state();
    let mut bytes = data.to_vec();
    if bytes.len() >= 8 && bytes[0] & 1 == 1 {
        // The magic the decoder checks first, and a valid checksum.
        bytes[..4].copy_from_slice(b"PHAP");
        let n = bytes.len() - 4;
        let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI).checksum(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
    }
    if est.restore_state(&bytes).is_err() {
        assert!(est.state() == before, "a refused state changed the estimator");
    }
});
