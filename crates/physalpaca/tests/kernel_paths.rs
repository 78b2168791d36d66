//! Every kernel path this CPU supports (`physalpaca::simd`) against the
//! portable one, on every shipped model: the paths differ by rounding
//! only (fused multiply-adds, wider partial sums), each is deterministic,
//! and an unsupported path is refused.
//!
//! Differences are measured in the units of the distribution they belong
//! to: a mean in standard deviations (`|Δμ_i| / √S_ii`), a covariance
//! entry relative to its correlation scale (`|ΔS_ij| / √(S_ii S_jj)`), a
//! log likelihood relative to `max(1, |ℓ|)`. Tolerances after 300
//! updates: f64 1e-10, f32 1e-2 (measured here: about 1e-12, and in f32
//! 1.5e-4 to 3.8e-3 over the shipped models, the most for the wide
//! `residual`, whose 32-entry θ_net runs the plug-in noise form; 1.2e-3
//! for `adaptive-friction`). A perturbation of one observation by one
//! part in 10⁶ already exceeds the f64 tolerance (`a_wrong_kernel_is_caught`).

use physalpaca::simd::KernelPath;
use physalpaca::weights::BUILTIN;
use physalpaca::{NetScalar, OnlineEstimator, Real, State};

#[path = "support/rollout.rs"]
mod rollout;

type Est<T, const K: usize> = physalpaca::PretrainedEstimator<T, K>;

/// `n` noisy transitions of a pole under a multisine.
fn transitions<T: Real>(n: usize, seed: u64) -> Vec<(State<T>, T, State<T>)> {
    rollout::multisine(0.35, 0.75, n, 1e-3, seed)
}

/// A mean and covariance of side n, widened to f64.
#[derive(Debug, PartialEq)]
struct Moments {
    mean: Vec<f64>,
    cov: Vec<f64>,
}

impl Moments {
    /// The largest difference from `other` in the units above.
    fn distance(&self, other: &Self) -> f64 {
        let n = self.mean.len();
        let sd = |i: usize| self.cov[i * n + i].max(other.cov[i * n + i]).sqrt();
        let mut d: f64 = 0.0;
        for i in 0..n {
            d = d.max((self.mean[i] - other.mean[i]).abs() / sd(i));
            for j in 0..n {
                d = d.max((self.cov[i * n + j] - other.cov[i * n + j]).abs() / (sd(i) * sd(j)));
            }
        }
        d
    }
}

/// Everything one run reports: per step the prediction and log
/// likelihood, at the end the belief over θ.
#[derive(Debug, PartialEq)]
struct Run {
    predictions: Vec<Moments>,
    log_likelihood: Vec<f64>,
    belief: Moments,
}

fn run<T: NetScalar, const K: usize>(name: &str, path: KernelPath, data: &[(State<T>, T, State<T>)]) -> Run {
    let mut est = Est::<T, K>::pretrained(name).unwrap();
    est.set_kernel_path(path).unwrap();
    assert_eq!(est.kernel_path(), path);
    let widen = |x: &[T]| x.iter().map(|v| v.widen()).collect::<Vec<f64>>();
    let (mut predictions, mut log_likelihood) = (Vec::new(), Vec::new());
    for (s, f, next) in data {
        let p = est.predict(s, *f).unwrap();
        let step = est.update(s, *f, next).unwrap();
        assert_eq!(p.mean, step.prediction.mean, "{name} {path}: predict and update agree");
        let (m, c) = (step.prediction.mean, step.prediction.cov);
        predictions.push(Moments { mean: widen(m.as_slice()), cov: widen(c.as_slice()) });
        log_likelihood.push(step.log_likelihood.widen());
    }
    let n = est.dim();
    let (mut mean, mut cov) = (vec![T::zero(); n], vec![T::zero(); n * n]);
    est.posterior_into(&mut mean, &mut cov).unwrap();
    Run { predictions, log_likelihood, belief: Moments { mean: widen(&mean), cov: widen(&cov) } }
}

/// The largest log-likelihood difference relative to `max(1, |ℓ|)`.
fn worst(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs() / x.abs().max(y.abs()).max(1.0)).fold(0.0, f64::max)
}

fn compare<T: NetScalar, const K: usize>(tol: f64) {
    let data = transitions::<T>(300, 7);
    for &name in BUILTIN {
        let portable = run::<T, K>(name, KernelPath::Portable, &data);
        for path in KernelPath::supported() {
            let other = run::<T, K>(name, path, &data);
            // Deterministic: the same path twice gives the same bits.
            assert_eq!(other, run::<T, K>(name, path, &data), "{name} {path}: not deterministic");
            let d_step =
                portable.predictions.iter().zip(&other.predictions).map(|(a, b)| a.distance(b)).fold(0.0, f64::max);
            let d_ll = worst(&portable.log_likelihood, &other.log_likelihood);
            let d_belief = portable.belief.distance(&other.belief);
            eprintln!(
                "{name} K = {K} {}: {path} vs portable: predictions {d_step:.1e}, log likelihood {d_ll:.1e}, belief {d_belief:.1e}",
                core::any::type_name::<T>()
            );
            assert!(d_step <= tol && d_ll <= tol && d_belief <= tol, "{name} {path}: {d_step:e} {d_ll:e} {d_belief:e}");
        }
    }
}

#[test]
fn every_path_matches_the_portable_one_f64() {
    compare::<f64, 1>(1e-10);
}

#[test]
fn every_path_matches_the_portable_one_f32() {
    compare::<f32, 1>(1e-2);
}

#[test]
fn every_path_matches_the_portable_one_with_change_detection() {
    // K = 4: the same dispatched update over several hypotheses, on a
    // test thread's stack.
    compare::<f64, 4>(1e-10);
}

#[test]
fn the_network_matches_on_every_path() {
    let data = transitions::<f64>(200, 3);
    for &name in BUILTIN {
        let mut reference = Est::<f64, 1>::pretrained(name).unwrap();
        reference.set_kernel_path(KernelPath::Portable).unwrap();
        let mut narrow = Est::<f32, 1>::pretrained(name).unwrap();
        narrow.set_kernel_path(KernelPath::Portable).unwrap();
        for path in KernelPath::supported() {
            let mut e = Est::<f64, 1>::pretrained(name).unwrap();
            e.set_kernel_path(path).unwrap();
            let mut e32 = Est::<f32, 1>::pretrained(name).unwrap();
            e32.set_kernel_path(path).unwrap();
            for (s, f, _) in &data {
                let a = reference.network_features(s, *f).unwrap();
                let b = e.network_features(s, *f).unwrap();
                let scale = a.amax().max(1e-3);
                assert!((a - b).amax() <= 1e-12 * scale, "{name} {path}: f64 features");
                let s32 = s.map(|x| x as f32);
                let a32 = narrow.network_features(&s32, *f as f32).unwrap();
                let b32 = e32.network_features(&s32, *f as f32).unwrap();
                assert!((a32 - b32).amax() <= 1e-5 * scale as f32, "{name} {path}: f32 features");
            }
        }
    }
}

#[test]
fn an_unsupported_path_is_refused_and_nothing_changes() {
    let mut est = Est::<f64, 1>::pretrained("adaptive").unwrap();
    let before = est.kernel_path();
    assert_eq!(before, KernelPath::auto());
    for path in KernelPath::ALL {
        let mut copy = est.clone();
        match copy.set_kernel_path(path) {
            Ok(()) => assert!(path.is_supported()),
            Err(e) => {
                assert!(!path.is_supported());
                assert!(e.to_string().contains("path"), "{e}");
                assert_eq!(copy.kernel_path(), before);
            }
        }
    }
    est.set_kernel_path(KernelPath::Portable).unwrap();
    assert_eq!(est.kernel_path(), KernelPath::Portable);
    assert_eq!(KernelPath::from_name("sse9"), None);
    for path in KernelPath::ALL {
        assert_eq!(KernelPath::from_name(path.name()), Some(path));
    }
}

/// The comparison has teeth: a kernel that drops one term, simulated by a
/// perturbation of the size of a lost remainder row's contribution, is
/// far outside the tolerance.
#[test]
fn a_wrong_kernel_is_caught() {
    let data = transitions::<f64>(300, 7);
    let a = run::<f64, 1>("adaptive", KernelPath::Portable, &data);
    // The same run on features perturbed by one part in 10⁶ in one row:
    // far less than any real kernel bug, still 10³× the tolerance.
    let mut est = Est::<f64, 1>::pretrained("adaptive").unwrap();
    est.set_kernel_path(KernelPath::Portable).unwrap();
    let mut ll = Vec::new();
    for (k, (s, f, next)) in data.iter().enumerate() {
        let nudged = if k == 10 { *next + State::new(0.0, 1e-6 * next[1].abs().max(1e-3), 0.0, 0.0) } else { *next };
        ll.push(est.update(s, *f, &nudged).unwrap().log_likelihood);
    }
    assert!(worst(&a.log_likelihood, &ll) > 1e-6);
}
