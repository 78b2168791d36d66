//! A measurement for issue #13's "batch the K hypotheses' kernels (a
//! structure-of-arrays layout, if it pays)": the posterior half of a
//! K = 16 change-detection step, done two ways on the same 16 beliefs.
//!
//! - **per hypothesis** (what `RunLengthPosterior` did before cf70c59): 16 calls
//!   of `Posterior::update_on`, each over its own column-major 34 × 34 `P`;
//! - **structure of arrays**: the 16 beliefs interleaved, entry `(i, j)`
//!   of every `P` side by side (`[f64; 16]`), so that every operation of
//!   the update (the product `P Φᵀ`, the 4 × 4 Cholesky, the forward
//!   substitution, `W`, the downdate of the lower triangle and its mirror)
//!   is one loop over the 16 hypotheses, which vectorizes without
//!   remainders, strided copies or horizontal sums; `Φ`, `b`, `y` and Σ_ε
//!   are shared.
//!
//! Known noise, no forgetting, no process noise; f64. The probe checks that
//! both give the same means, covariances and log likelihoods (to 1e-9
//! relative) before it times them, interleaved over rounds, and prints the
//! medians and their ratio.
//!
//! ```sh
//! cargo run --release -p physalpaca-benches --example soa_probe [ROUNDS]
//! ```
//!
//! It is a probe, not the product. The product's interleaved update is
//! `physalpaca::posterior::lanes` (since cf70c59): plain loops over the
//! lanes that the compiler vectorizes, and the same bits as the plain
//! posterior on every path, where this probe agrees only to rounding. The
//! probe stays as the hand-written AVX-512 version to compare it with.

// Everything under the target_feature entry point must inline into it.
#![allow(clippy::inline_always)]

#[cfg(target_arch = "x86_64")]
mod probe {

    use nalgebra::{SMatrix, SVector, Vector4};
    use physalpaca::OnlineEstimator;
    use physalpaca::estimator::Estimator;
    use physalpaca::posterior::Posterior;
    use physalpaca::simd::KernelPath;
    use physalpaca::weights::Variant;
    use physalpaca_benches::{model, trajectory};
    use std::hint::black_box;
    use std::time::Instant;

    const N: usize = 34;
    const K: usize = 16;
    const D: usize = 4;
    type Lanes = [f64; K];

    /// The 16 beliefs, interleaved.
    #[derive(Clone)]
    struct Soa {
        /// `p[j * N + i][h]` = P_h(i, j).
        p: Vec<Lanes>,
        mean: Vec<Lanes>,
        noise: [[f64; D]; D],
    }

    /// One observation shared by every hypothesis: Φ as D rows of N, b, y.
    struct Obs {
        phi: [[f64; N]; D],
        b: [f64; D],
        y: [f64; D],
    }

    /// 16 lanes as two AVX-512 registers (the probe's only unsafe: the
    /// intrinsics; every function that uses them runs under the
    /// `target_feature` entry point, after detection).
    #[derive(Clone, Copy)]
    struct L([__m512d; 2]);

    #[allow(unsafe_code)]
    mod lanes {
        use super::{K, L, Lanes};
        use std::arch::x86_64::{
            _mm512_div_pd, _mm512_fmadd_pd, _mm512_fnmadd_pd, _mm512_loadu_pd, _mm512_mul_pd, _mm512_set1_pd,
            _mm512_sqrt_pd, _mm512_storeu_pd, _mm512_sub_pd,
        };
        #[inline(always)]
        pub fn load(x: &Lanes) -> L {
            // SAFETY: 16 f64 are readable at x; AVX-512F is enabled by the caller.
            unsafe { L([_mm512_loadu_pd(x.as_ptr()), _mm512_loadu_pd(x.as_ptr().add(8))]) }
        }
        #[inline(always)]
        pub fn store(x: &mut Lanes, v: L) {
            // SAFETY: as `load`, writable.
            unsafe {
                _mm512_storeu_pd(x.as_mut_ptr(), v.0[0]);
                _mm512_storeu_pd(x.as_mut_ptr().add(8), v.0[1]);
            }
        }
        #[inline(always)]
        pub fn splat(a: f64) -> L {
            // SAFETY: AVX-512F is enabled by the caller.
            unsafe { L([_mm512_set1_pd(a); 2]) }
        }
        /// a·b + c, fused.
        #[inline(always)]
        pub fn fma(a: L, b: L, c: L) -> L {
            // SAFETY: AVX-512F is enabled by the caller.
            unsafe { L([_mm512_fmadd_pd(a.0[0], b.0[0], c.0[0]), _mm512_fmadd_pd(a.0[1], b.0[1], c.0[1])]) }
        }
        /// c − a·b, fused.
        #[inline(always)]
        pub fn fnma(a: L, b: L, c: L) -> L {
            // SAFETY: AVX-512F is enabled by the caller.
            unsafe { L([_mm512_fnmadd_pd(a.0[0], b.0[0], c.0[0]), _mm512_fnmadd_pd(a.0[1], b.0[1], c.0[1])]) }
        }
        #[inline(always)]
        pub fn mul(a: L, b: L) -> L {
            // SAFETY: AVX-512F is enabled by the caller.
            unsafe { L([_mm512_mul_pd(a.0[0], b.0[0]), _mm512_mul_pd(a.0[1], b.0[1])]) }
        }
        #[inline(always)]
        pub fn sub(a: L, b: L) -> L {
            // SAFETY: AVX-512F is enabled by the caller.
            unsafe { L([_mm512_sub_pd(a.0[0], b.0[0]), _mm512_sub_pd(a.0[1], b.0[1])]) }
        }
        #[inline(always)]
        pub fn sqrt(a: L) -> L {
            // SAFETY: AVX-512F is enabled by the caller.
            unsafe { L([_mm512_sqrt_pd(a.0[0]), _mm512_sqrt_pd(a.0[1])]) }
        }
        #[inline(always)]
        pub fn div(a: L, b: L) -> L {
            // SAFETY: AVX-512F is enabled by the caller.
            unsafe { L([_mm512_div_pd(a.0[0], b.0[0]), _mm512_div_pd(a.0[1], b.0[1])]) }
        }
        #[inline(always)]
        pub fn to_array(a: L) -> Lanes {
            let mut x = [0.0; K];
            store(&mut x, a);
            x
        }
    }

    use lanes::{div, fma, fnma, load, mul, splat, sqrt, store, sub, to_array};
    use std::arch::x86_64::__m512d;

    impl Soa {
        /// The update of all 16 beliefs; returns each one's log likelihood.
        #[inline(always)]
        fn update(&mut self, o: &Obs) -> Lanes {
            let zero = splat(0.0);
            // c[k][i] = Σ_j P(i, j) Φ(k, j), two rows of c at a time.
            // 17 kB of accumulators on the stack: the probe's own thread has
            // the default 8 MB.
            #[allow(clippy::large_stack_arrays)]
            let mut c = [[zero; N]; D];
            const { assert!(N.is_multiple_of(2)) };
            for i in (0..N).step_by(2) {
                let (mut a0, mut a1) = ([zero; D], [zero; D]);
                for j in 0..N {
                    let (p0, p1) = (load(&self.p[j * N + i]), load(&self.p[j * N + i + 1]));
                    for k in 0..D {
                        let f = splat(o.phi[k][j]);
                        a0[k] = fma(p0, f, a0[k]);
                        a1[k] = fma(p1, f, a1[k]);
                    }
                }
                for k in 0..D {
                    c[k][i] = a0[k];
                    c[k][i + 1] = a1[k];
                }
            }
            // S = Φ c + Σ_ε (lower triangle) and the predictive mean.
            let mut s = [[zero; D]; D];
            let mut pred = [zero; D];
            for k in 0..D {
                for l in 0..=k {
                    let mut acc = splat(self.noise[k][l]);
                    for i in 0..N {
                        acc = fma(splat(o.phi[k][i]), c[l][i], acc);
                    }
                    s[k][l] = acc;
                }
                let mut acc = splat(o.b[k]);
                for i in 0..N {
                    acc = fma(splat(o.phi[k][i]), load(&self.mean[i]), acc);
                }
                pred[k] = acc;
            }
            // Cholesky, every hypothesis at once.
            let mut l = [[zero; D]; D];
            let mut inv = [zero; D];
            let one = splat(1.0);
            for j in 0..D {
                let mut d = s[j][j];
                for m in 0..j {
                    d = fnma(l[j][m], l[j][m], d);
                }
                let d = sqrt(d);
                l[j][j] = d;
                inv[j] = div(one, d);
                for i in j + 1..D {
                    let mut x = s[i][j];
                    for m in 0..j {
                        x = fnma(l[i][m], l[j][m], x);
                    }
                    l[i][j] = mul(x, inv[j]);
                }
            }
            // z = L⁻¹ (y − pred), the log likelihood.
            let mut z = [zero; D];
            let mut z2 = zero;
            let mut det = one;
            for k in 0..D {
                let mut x = sub(splat(o.y[k]), pred[k]);
                for m in 0..k {
                    x = fnma(l[k][m], z[m], x);
                }
                z[k] = mul(x, inv[k]);
                z2 = fma(z[k], z[k], z2);
                det = mul(det, l[k][k]);
            }
            let (z2, det) = (to_array(z2), to_array(det));
            let c0 = 0.5 * D as f64 * (2.0 * std::f64::consts::PI).ln();
            let ll: Lanes = core::array::from_fn(|h| -0.5 * z2[h] - det[h].ln() - c0);
            // W = c L⁻ᵀ in place, the mean.
            for i in 0..N {
                for k in 0..D {
                    let mut x = c[k][i];
                    for m in 0..k {
                        x = fnma(l[k][m], c[m][i], x);
                    }
                    c[k][i] = mul(x, inv[k]);
                }
                let mut m = load(&self.mean[i]);
                for k in 0..D {
                    m = fma(c[k][i], z[k], m);
                }
                store(&mut self.mean[i], m);
            }
            // The downdate of the lower triangle, then its mirror (contiguous
            // lane copies, unlike the strided copy of a column-major P).
            for j in 0..N {
                for i in j..N {
                    let mut x = load(&self.p[j * N + i]);
                    for k in 0..D {
                        x = fnma(c[k][i], c[k][j], x);
                    }
                    store(&mut self.p[j * N + i], x);
                }
            }
            for j in 0..N {
                for i in j + 1..N {
                    let x = load(&self.p[j * N + i]);
                    store(&mut self.p[i * N + j], x);
                }
            }
            ll
        }
    }

    #[target_feature(enable = "avx512f,avx2,fma")]
    fn update_avx512(s: &mut Soa, o: &Obs) -> Lanes {
        s.update(o)
    }

    #[allow(clippy::too_many_lines)] // one measurement, read top to bottom
    pub fn main() {
        let rounds: usize = std::env::args().nth(1).map_or(200, |a| a.parse().expect("ROUNDS: a number"));
        let est = Estimator::<f64, Vec<f32>, String, 1>::new(model(Variant::Adaptive).0).expect("valid model");
        let obs: Vec<Obs> = trajectory::<f64>(1000, 1)
            .iter()
            .map(|t| {
                let mut phi = SMatrix::<f64, 4, N>::zeros();
                let b = est.features_into(&t.state, t.force, phi.as_mut_slice()).expect("finite");
                let y: Vector4<f64> = t.next_state - t.state;
                let mut rows = [[0.0; N]; D];
                for (k, row) in rows.iter_mut().enumerate() {
                    for (j, x) in row.iter_mut().enumerate() {
                        *x = phi[(k, j)];
                    }
                }
                Obs { phi: rows, b: [b[0], b[1], b[2], b[3]], y: [y[0], y[1], y[2], y[3]] }
            })
            .collect();
        let phis: Vec<(SMatrix<f64, 4, N>, Vector4<f64>, Vector4<f64>)> = obs
            .iter()
            .map(|o| {
                let phi = SMatrix::<f64, 4, N>::from_fn(|k, j| o.phi[k][j]);
                (phi, Vector4::from(o.b), Vector4::from(o.y))
            })
            .collect();
        let prior = Posterior::<f64, N>::new(
            SVector::from_column_slice(est.prior_mean()),
            SMatrix::from_column_slice(est.prior_cov()),
            *est.noise_cov(),
        )
        .expect("valid prior");
        // 16 beliefs of run lengths 0, 3, 6, …: different P's, like the live
        // hypotheses of a K = 16 detector.
        let path = KernelPath::auto();
        let mut hyps: Vec<Posterior<f64, N>> = (0..K)
            .map(|h| {
                let mut p = prior;
                for (phi, b, y) in &phis[..3 * h] {
                    p.update_on(path, phi, b, y).expect("update");
                }
                p
            })
            .collect();
        let noise = est.noise_cov();
        let mut soa = Soa {
            p: vec![[0.0; K]; N * N],
            mean: vec![[0.0; K]; N],
            noise: core::array::from_fn(|k| core::array::from_fn(|l| noise[(k, l)])),
        };
        for (h, post) in hyps.iter().enumerate() {
            for j in 0..N {
                for i in 0..N {
                    soa.p[j * N + i][h] = post.cov()[(i, j)];
                }
                soa.mean[j][h] = post.mean()[j];
            }
        }
        let avx512 = std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma");
        assert!(avx512, "the probe needs AVX-512F (its lanes are two 512-bit registers)");
        let run_soa = |s: &mut Soa, o: &Obs| -> Lanes {
            // SAFETY: the features were detected above.
            #[allow(unsafe_code)]
            unsafe {
                update_avx512(s, o)
            }
        };
        // Same numbers first: 50 steps of both from the same beliefs.
        let mut check = soa.clone();
        let mut worst: f64 = 0.0;
        for (o, (phi, b, y)) in obs.iter().zip(&phis).skip(100).take(50) {
            let ll = run_soa(&mut check, o);
            for (h, post) in hyps.iter_mut().enumerate() {
                let u = post.update_on(path, phi, b, y).expect("update");
                worst = worst.max((u.log_likelihood - ll[h]).abs() / u.log_likelihood.abs().max(1.0));
                for j in 0..N {
                    for i in 0..N {
                        let (a, s) = (post.cov()[(i, j)], check.p[j * N + i][h]);
                        worst = worst.max((a - s).abs() / post.cov()[(j, j)].abs().max(1e-300));
                    }
                    let (a, s) = (post.mean()[j], check.mean[j][h]);
                    worst = worst.max((a - s).abs() / a.abs().max(1e-6));
                }
            }
        }
        assert!(worst < 1e-9, "the two updates disagree: worst relative difference {worst:e}");
        // Timed, interleaved: each round 200 steps of each.
        let steps = 200;
        let (mut t_hyp, mut t_soa) = (Vec::new(), Vec::new());
        let mut sink = 0.0;
        for _ in 0..rounds {
            let mut a = hyps.clone();
            let t0 = Instant::now();
            for (phi, b, y) in phis.iter().skip(300).take(steps) {
                for post in &mut a {
                    sink += black_box(post.update_on(path, phi, b, y).expect("update")).log_likelihood;
                }
            }
            t_hyp.push(t0.elapsed().as_secs_f64() / steps as f64);
            let mut s = soa.clone();
            let t0 = Instant::now();
            for o in obs.iter().skip(300).take(steps) {
                sink += black_box(run_soa(&mut s, o))[0];
            }
            t_soa.push(t0.elapsed().as_secs_f64() / steps as f64);
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2] * 1e6
        };
        let (h, s) = (median(&mut t_hyp), median(&mut t_soa));
        println!(
            "posterior half of a K = 16 step ({} path, {rounds} rounds of {steps} steps; worst relative difference {worst:.1e}):",
            if avx512 { "avx512" } else { "avx2" }
        );
        println!("  16 × Posterior::update_on: {h:.2} µs");
        println!("  structure of arrays:       {s:.2} µs ({:.2}× faster)", h / s);
        println!("(checksum {sink:.3e})");
    }
}

fn main() {
    #[cfg(target_arch = "x86_64")]
    probe::main();
    #[cfg(not(target_arch = "x86_64"))]
    eprintln!("soa_probe measures AVX-512 code: it runs on x86-64 only");
}
