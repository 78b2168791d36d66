//! Reproducible excitation and noise: a small PRNG, Gaussian samples, a
//! band-limited random force and random initial states, shared by the
//! tests, the examples and the bindings so that every language draws the
//! same streams from the same seed.

use crate::{Real, State};

/// xoshiro256++ (Blackman & Vigna), seeded through SplitMix64. Not
/// cryptographic; fast, `no_std`, and identical on every platform.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// A generator from a 64-bit seed (any value, 0 included).
    pub fn new(seed: u64) -> Self {
        let mut z = seed;
        let mut next = || {
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^ (x >> 31)
        };
        Self { s: [next(), next(), next(), next()] }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let out = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        out
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// A standard normal sample (Box–Muller; one sample per call).
    pub fn normal(&mut self) -> f64 {
        // 1 − u ∈ (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(core::f64::consts::TAU * u2)
    }
}

/// Number of sinusoids in a [`MultiSine`].
pub const MULTISINE_COMPONENTS: usize = 6;

/// A band-limited random force: a sum of sinusoids with random frequencies
/// in `[f_min, f_max]` Hz, random phases and weights, scaled so that
/// `|F(t)| ≤ amplitude` for all t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MultiSine {
    amplitude: f64,
    freq: [f64; MULTISINE_COMPONENTS],
    phase: [f64; MULTISINE_COMPONENTS],
    weight: [f64; MULTISINE_COMPONENTS],
}

impl MultiSine {
    /// Draws a force signal with `|F| ≤ amplitude` and frequencies in
    /// `[f_min, f_max]` Hz.
    pub fn random(rng: &mut Rng, amplitude: f64, f_min: f64, f_max: f64) -> Self {
        let mut freq = [0.0; MULTISINE_COMPONENTS];
        let mut phase = [0.0; MULTISINE_COMPONENTS];
        let mut weight = [0.0; MULTISINE_COMPONENTS];
        for k in 0..MULTISINE_COMPONENTS {
            freq[k] = rng.uniform_in(f_min, f_max);
            phase[k] = rng.uniform_in(0.0, core::f64::consts::TAU);
            weight[k] = rng.uniform_in(0.2, 1.0);
        }
        let total: f64 = weight.iter().sum();
        for w in &mut weight {
            *w /= total;
        }
        Self { amplitude, freq, phase, weight }
    }

    /// The protocol's excitation (`docs/design.md#defaults-and-ranges`): `|F| ≤ 10` N, 0.1–2 Hz.
    pub fn standard(rng: &mut Rng) -> Self {
        Self::random(rng, 10.0, 0.1, 2.0)
    }

    /// The force (N) at time `t` (s).
    pub fn at<T: Real>(&self, t: f64) -> T {
        let mut f = 0.0;
        for k in 0..MULTISINE_COMPONENTS {
            f += self.weight[k] * libm::sin(core::f64::consts::TAU * self.freq[k] * t + self.phase[k]);
        }
        T::lit(self.amplitude * f)
    }

    /// The force (N) at time `t` (s), with the time in the caller's scalar
    /// type (`f32` code need not widen it; the phase is computed in `f64`).
    ///
    /// ```
    /// use physalpaca::excitation::{MultiSine, Rng};
    /// let f = MultiSine::standard(&mut Rng::new(3));
    /// let (t, dt) = (0.0f32, 0.05f32);
    /// let force: f32 = f.at_time(t + 4.0 * dt);
    /// assert_eq!(force, f.at::<f32>(f64::from(t + 4.0 * dt)));
    /// ```
    pub fn at_time<T: Real>(&self, t: T) -> T {
        self.at(t.widen())
    }

    /// Fills `out` with the force sampled at `t = k·dt`, held over each step.
    pub fn fill<T: Real>(&self, dt: f64, out: &mut [T]) {
        for (k, f) in out.iter_mut().enumerate() {
            *f = self.at(k as f64 * dt);
        }
    }
}

/// `state` as a sensor reads it: i.i.d. Gaussian noise of standard
/// deviation `noise_std` on every component (the protocol's observation
/// noise, `docs/design.md#defaults-and-ranges`). `noise_std = 0` returns
/// `state` unchanged and draws nothing.
pub fn add_noise<T: Real>(state: &State<T>, noise_std: T, rng: &mut Rng) -> State<T> {
    if noise_std == T::zero() {
        return *state;
    }
    state.map(|x| x + noise_std * T::lit(rng.normal()))
}

/// A random initial state (`docs/design.md#defaults-and-ranges`): `x, v ∈ [−1, 1]`, θ over the whole
/// circle, `ω ∈ [−2, 2]`.
pub fn random_state<T: Real>(rng: &mut Rng) -> State<T> {
    State::new(
        T::lit(rng.uniform_in(-1.0, 1.0)),
        T::lit(rng.uniform_in(-1.0, 1.0)),
        T::lit(rng.uniform_in(-core::f64::consts::PI, core::f64::consts::PI)),
        T::lit(rng.uniform_in(-2.0, 2.0)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_samples_have_unit_moments() {
        let mut rng = Rng::new(7);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
        let mean = xs.iter().sum::<f64>() / f64::from(n);
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / f64::from(n);
        // 5 standard errors.
        assert!(mean.abs() < 5.0 / f64::from(n).sqrt(), "mean {mean}");
        assert!((var - 1.0).abs() < 5.0 * (2.0 / f64::from(n)).sqrt(), "variance {var}");
    }

    #[test]
    fn same_seed_same_stream() {
        let a: Vec<u64> = {
            let mut r = Rng::new(42);
            (0..8).map(|_| r.next_u64()).collect()
        };
        let b: Vec<u64> = {
            let mut r = Rng::new(42);
            (0..8).map(|_| r.next_u64()).collect()
        };
        let c: Vec<u64> = {
            let mut r = Rng::new(43);
            (0..8).map(|_| r.next_u64()).collect()
        };
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn multisine_is_bounded_and_not_trivial() {
        let mut rng = Rng::new(1);
        let f = MultiSine::standard(&mut rng);
        let mut out = [0.0f64; 2000];
        f.fill(0.05, &mut out);
        let peak = out.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(peak <= 10.0 && peak > 2.0, "peak {peak}");
    }
}
