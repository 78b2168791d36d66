//! The `adaptive` step written the straightforward way with fixed-size
//! nalgebra — matrix products, `cholesky().solve`, `map(tanh)` — what a
//! competent user would write in an afternoon. It is the same math as
//! `physalpaca::estimator::Estimator` (a test checks that they agree), and
//! the yardstick its speed is measured against.

use nalgebra::{Matrix4, SMatrix, SVector, Vector4};
use physalpaca::State;

use crate::OwnedModel;

/// θ = [m_p, m_p·l, θ_net]: 2 + 32.
pub const N: usize = 34;

/// What one step reports (the prediction made before the observation).
#[derive(Debug, Clone, Copy)]
pub struct PeerStep {
    /// Predictive mean Φμ + b.
    pub mean: Vector4<f64>,
    /// Predictive covariance S = Φ P Φᵀ + Σ_ε.
    pub cov: Matrix4<f64>,
    /// log N(y; mean, S).
    pub log_likelihood: f64,
}

/// The network, nominal model and posterior of an `adaptive` model, in f64.
#[derive(Debug, Clone)]
pub struct Peer {
    w0: SMatrix<f64, 64, 5>,
    b0: SVector<f64, 64>,
    w1: SMatrix<f64, 64, 64>,
    b1: SVector<f64, 64>,
    w2: SMatrix<f64, 128, 64>,
    b2: SVector<f64, 128>,
    input_mean: SVector<f64, 5>,
    input_std: SVector<f64, 5>,
    m_c: f64,
    g: f64,
    l_est: f64,
    dt: f64,
    noise: Matrix4<f64>,
    /// The model's state-dependent noise, if it has one.
    shape: Option<physalpaca::weights::NoiseShape>,
    /// Posterior mean μ.
    pub mu: SVector<f64, N>,
    /// Posterior covariance.
    pub cov: SMatrix<f64, N, N>,
}

impl Peer {
    /// The peer of an `adaptive` model (tanh activation).
    pub fn new(m: &OwnedModel) -> Self {
        let f = |x: &f32| f64::from(*x);
        Self {
            w0: SMatrix::from_row_iterator(m.layers[0].weight.iter().map(f)),
            b0: SVector::from_iterator(m.layers[0].bias.iter().map(f)),
            w1: SMatrix::from_row_iterator(m.layers[1].weight.iter().map(f)),
            b1: SVector::from_iterator(m.layers[1].bias.iter().map(f)),
            w2: SMatrix::from_row_iterator(m.layers[2].weight.iter().map(f)),
            b2: SVector::from_iterator(m.layers[2].bias.iter().map(f)),
            input_mean: SVector::from_iterator(m.input_mean.iter().map(f)),
            input_std: SVector::from_iterator(m.input_std.iter().map(f)),
            m_c: m.m_c,
            g: m.g,
            l_est: m.l_est,
            dt: m.dt,
            noise: SMatrix::from_row_iterator(m.noise_cov.iter().map(f)),
            shape: m.noise_shape,
            mu: SVector::from_iterator(m.prior_mean.iter().map(f)),
            cov: SMatrix::from_row_iterator(m.prior_cov.iter().map(f)),
        }
    }

    /// Φ (4 × N) and b at `s`, `u`.
    pub fn features(&self, s: &State<f64>, u: f64) -> (SMatrix<f64, 4, N>, Vector4<f64>) {
        let (v, th, w) = (s[1], s[2], s[3]);
        let (sin, cos) = th.sin_cos();
        let z = (SVector::<f64, 5>::new(v, sin, cos, w, u) - self.input_mean).component_div(&self.input_std);
        let h1 = (self.w0 * z + self.b0).map(f64::tanh);
        let h2 = (self.w1 * h1 + self.b1).map(f64::tanh);
        let o = self.w2 * h2 + self.b2;
        let (dt, m_c, g, l) = (self.dt, self.m_c, self.g, self.l_est);
        let mut phi = SMatrix::<f64, 4, N>::zeros();
        phi[(1, 0)] = dt / m_c * g * sin * cos;
        phi[(1, 1)] = dt / m_c * w * w * sin;
        phi[(3, 0)] = dt / m_c * (-g * sin - l * w * w * sin * cos) / l;
        for i in 0..4 {
            for j in 0..32 {
                phi[(i, 2 + j)] = o[i * 32 + j];
            }
        }
        let b = Vector4::new(dt * v, dt / m_c * u, dt * w, dt / m_c * (-u * cos - m_c * g * sin) / l);
        (phi, b)
    }

    /// Σ_ε, scaled row by row by the noise shape's gains at `|ω|`.
    fn noise_at(&self, omega: f64) -> Matrix4<f64> {
        let Some(shape) = &self.shape else { return self.noise };
        let k = &shape.knots;
        let w = omega.abs().min(k[7]);
        let j = (0..7).find(|&j| w <= k[j + 1]).unwrap_or(6);
        let t = (w - k[j]) / (k[j + 1] - k[j]);
        let d = Vector4::from_fn(|i, _| ((1.0 - t) * shape.log_gain[i][j] + t * shape.log_gain[i][j + 1]).exp().sqrt());
        self.noise.component_mul(&(d * d.transpose()))
    }

    /// Absorbs `s —u→ s_next`; `None` if the innovation covariance is not
    /// positive definite.
    pub fn update(&mut self, s: &State<f64>, u: f64, s_next: &State<f64>) -> Option<PeerStep> {
        let (phi, b) = self.features(s, u);
        let y = s_next - s;
        let pred = phi * self.mu + b;
        let pht = self.cov * phi.transpose();
        let s_cov = phi * pht + self.noise_at(s[3]);
        let chol = s_cov.cholesky()?;
        let r = y - pred;
        let gain = chol.solve(&pht.transpose()).transpose();
        self.mu += gain * r;
        self.cov -= gain * pht.transpose();
        self.cov = (self.cov + self.cov.transpose()) * 0.5;
        let log_det = 2.0 * chol.l().diagonal().map(f64::ln).sum();
        let maha = r.dot(&chol.solve(&r));
        let log_likelihood = -0.5 * (maha + log_det) - 2.0 * (2.0 * std::f64::consts::PI).ln();
        Some(PeerStep { mean: pred, cov: s_cov, log_likelihood })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{model, trajectory};
    use physalpaca::OnlineEstimator;
    use physalpaca::estimator::Estimator;
    use physalpaca::weights::Variant;

    #[test]
    fn the_peer_is_the_same_step_as_the_estimator() {
        let (m, _) = model(Variant::Adaptive);
        let mut est = Estimator::<f64, _, _>::new(m.clone()).unwrap();
        let mut peer = Peer::new(&m);
        for t in trajectory::<f64>(300, 3) {
            let a = est.update(&t.state, t.force, &t.next_state).unwrap();
            let b = peer.update(&t.state, t.force, &t.next_state).unwrap();
            let scale = b.cov.amax();
            assert!((a.prediction.mean - b.mean).amax() < 1e-9 * b.mean.amax().max(1e-3), "predictive mean");
            assert!((a.prediction.cov - b.cov).amax() < 1e-9 * scale, "predictive covariance");
            assert!((a.log_likelihood - b.log_likelihood).abs() < 1e-8 * b.log_likelihood.abs().max(1.0));
        }
        let mut mean = vec![0.0; N];
        let mut cov = vec![0.0; N * N];
        est.posterior_into(&mut mean, &mut cov).unwrap();
        let scale = peer.cov.amax();
        assert!(peer.mu.iter().zip(&mean).all(|(a, b)| (a - b).abs() < 1e-8 * peer.mu.amax()), "posterior mean");
        assert!(peer.cov.iter().zip(&cov).all(|(a, b)| (a - b).abs() < 1e-8 * scale), "posterior covariance");
    }
}
