//! The weights loader and the state decoder under hostile input, on the
//! stable toolchain: mutated inputs (truncations, bit flips, spliced
//! headers, huge lengths) are refused or accepted, never a panic, and
//! neither allocates past its cap: the loader at most its input's size plus
//! the 1 MiB header limit, the state decoder nothing at all.
//!
//! `cargo test --release -p physalpaca --features serde --test mutation`
//! runs 10⁴ of each; with `-- --ignored`, 10⁶ of each. The fuzz targets in
//! `fuzz/` (cargo-fuzz, nightly) search the same two entry points.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::panic::{AssertUnwindSafe, catch_unwind};

use physalpaca::excitation::Rng;
use physalpaca::{ChangeDetectingEstimator, OnlineEstimator, State, weights};

/// Counts this thread's live heap bytes and their peak (the tests run on
/// several threads; each measures its own).
struct Peak;

thread_local! {
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

fn grow(n: usize) {
    let _ = LIVE.try_with(|l| {
        l.set(l.get() + n);
        let _ = PEAK.try_with(|p| p.set(p.get().max(l.get())));
    });
}

fn shrink(n: usize) {
    let _ = LIVE.try_with(|l| l.set(l.get().saturating_sub(n)));
}

// SAFETY: forwards to the system allocator, only counting.
unsafe impl GlobalAlloc for Peak {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        grow(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        shrink(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        grow(new_size);
        shrink(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Peak = Peak;

/// The peak of live heap bytes above the level at the call, during `f`.
fn peak_during<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let base = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(base));
    let r = f();
    (r, PEAK.with(Cell::get) - base)
}

/// One mutation of `base`: a truncation, bit flips, a spliced or huge
/// header length, or a splice of another input's bytes.
fn mutate(base: &[u8], donor: &[u8], rng: &mut Rng) -> (Vec<u8>, &'static str) {
    let mut m = base.to_vec();
    let pick = |rng: &mut Rng, n: usize| ((rng.uniform() * n as f64) as usize).min(n.saturating_sub(1));
    let kind = match pick(rng, 6) {
        0 => {
            m.truncate(pick(rng, base.len()));
            "truncation"
        }
        1 => {
            for _ in 0..=pick(rng, 8) {
                let at = pick(rng, m.len());
                m[at] ^= 1 << pick(rng, 8);
            }
            "bit flips"
        }
        2 => {
            // A huge or random length in the first 8 bytes (the
            // safetensors header length; the state's magic and version).
            let len: u64 = match pick(rng, 3) {
                0 => u64::MAX - pick(rng, 1000) as u64,
                1 => 1 << (20 + pick(rng, 40)),
                _ => rng.next_u64(),
            };
            m[..8].copy_from_slice(&len.to_le_bytes());
            "huge length"
        }
        3 => {
            // Another input's leading bytes spliced over this one's.
            let n = pick(rng, donor.len().min(m.len()));
            m[..n].copy_from_slice(&donor[..n]);
            "spliced header"
        }
        4 => {
            // A run of bytes copied from elsewhere in the input.
            let (from, to) = (pick(rng, m.len()), pick(rng, m.len()));
            let n = pick(rng, 256).min(m.len() - from.max(to));
            m.copy_within(from..from + n, to);
            "shifted bytes"
        }
        _ => {
            for b in &mut m[pick(rng, base.len())..] {
                *b = (rng.next_u64() & 0xff) as u8;
            }
            "random tail"
        }
    };
    (m, kind)
}

/// The CRC-32C of a state recomputed over its (mutated) body, so that the
/// decoder behind the checksum is reached too.
fn resealed(mut m: Vec<u8>) -> Vec<u8> {
    if m.len() >= 8 {
        let n = m.len() - 4;
        let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI).checksum(&m[..n]);
        m[n..].copy_from_slice(&crc.to_le_bytes());
    }
    m
}

fn shipped(name: &str) -> Vec<u8> {
    std::fs::read(format!("{}/weights/{name}.safetensors", env!("CARGO_MANIFEST_DIR"))).unwrap()
}

fn loader(cases: usize) {
    let base = shipped("adaptive");
    let donor = shipped("alpaca");
    let cap = base.len() + weights::MAX_HEADER_BYTES + (64 << 10);
    let mut rng = Rng::new(1);
    let (mut accepted, mut worst) = (0, 0);
    for i in 0..cases {
        let (m, kind) = mutate(&base, &donor, &mut rng);
        let (r, peak) = peak_during(|| catch_unwind(AssertUnwindSafe(|| weights::from_bytes(&m).is_ok())));
        let ok = r.unwrap_or_else(|_| panic!("case {i} ({kind}, {} bytes): the loader panicked", m.len()));
        assert!(peak <= cap, "case {i} ({kind}): the loader allocated {peak} bytes, cap {cap}");
        accepted += usize::from(ok);
        worst = worst.max(peak);
    }
    println!("loader: {cases} mutated files, {accepted} accepted, peak allocation {worst} bytes (cap {cap})");
}

fn decoder(cases: usize) {
    // K = 4 in f32: several hypotheses, quick to decode.
    let mut est = ChangeDetectingEstimator::<f32, 4>::pretrained("adaptive").unwrap();
    let (s, n) = (State::new(0.0, 0.0, 0.5, 0.0), State::new(0.0, 0.06, 0.49, -0.3));
    for _ in 0..8 {
        est.update(&s, 1.0, &n).unwrap();
    }
    let mut base = vec![0u8; est.state_len()];
    est.save_state(&mut base).unwrap();
    let other = ChangeDetectingEstimator::<f32, 4>::pretrained("adaptive-orth").unwrap();
    let mut donor = vec![0u8; other.state_len()];
    other.save_state(&mut donor).unwrap();
    let before = est.state();
    let mut rng = Rng::new(2);
    let (mut accepted, mut past_checksum, mut worst) = (0, 0, 0);
    for i in 0..cases {
        let (m, kind) = mutate(&base, &donor, &mut rng);
        // Half of them with a valid checksum, as a hostile writer would.
        let m = if i % 2 == 0 { resealed(m) } else { m };
        let (r, peak) = peak_during(|| catch_unwind(AssertUnwindSafe(|| est.restore_state(&m))));
        let r = r.unwrap_or_else(|_| panic!("case {i} ({kind}, {} bytes): the decoder panicked", m.len()));
        assert_eq!(peak, 0, "case {i} ({kind}): the decoder allocated {peak} bytes");
        match r {
            Ok(()) => {
                accepted += 1;
                est.set_state(before.clone()).unwrap();
            }
            Err(e) => {
                past_checksum += usize::from(!matches!(
                    e,
                    physalpaca::Error::State(
                        physalpaca::StateError::Checksum
                            | physalpaca::StateError::NotAState
                            | physalpaca::StateError::Truncated { .. }
                    )
                ));
                assert_eq!(est.state(), before, "case {i} ({kind}): a refused state changed the estimator");
            }
        }
        worst = worst.max(peak);
    }
    println!(
        "state decoder: {cases} mutated states, {accepted} accepted, {past_checksum} refused behind the checksum, \
         peak allocation {worst} bytes"
    );
}

#[test]
fn mutated_weights_files_ci() {
    loader(10_000);
}

#[test]
fn mutated_states_ci() {
    decoder(10_000);
}

#[test]
#[ignore = "10⁶ mutated files: minutes; run with --ignored"]
fn mutated_weights_files_million() {
    loader(1_000_000);
}

#[test]
#[ignore = "10⁶ mutated states: minutes; run with --ignored"]
fn mutated_states_million() {
    decoder(1_000_000);
}
