//! Bayesian linear regression at a run-time dimension, for users who bring
//! their own features.

use nalgebra::{Matrix4, Vector4};
use numpy::{PyArray1, PyArray2, ToPyArray};
use pyo3::prelude::*;
use pyo3::types::PyTuple;

use physalpaca::posterior::DynPosterior;

use crate::convert::{Arr, VectorMatrix, read, read_matrix, to_py1, to_py2, vec4};
use crate::errors::IntoPyResult;

/// Bayesian linear regression `y = Phi θ + b + ε` over θ ∈ R^N (`docs/design.md#4-posterior-update`).
#[pyclass(module = "physalpaca")]
pub struct Posterior {
    inner: DynPosterior<f64>,
    /// The number of parameters N.
    #[pyo3(get)]
    dim: usize,
    /// The forgetting factor λ ∈ (0, 1] (1 = none).
    #[pyo3(get)]
    forgetting: f64,
}

impl Posterior {
    /// `(Phi column-major, b)` after checking shapes against N.
    fn features(&self, phi: &Arr<'_>, b: &Arr<'_>) -> PyResult<(Vec<f64>, Vector4<f64>)> {
        let p = self.inner.view().dim;
        let phi = read_matrix(phi, "Phi", 4, p)?;
        Ok((phi.as_slice().to_vec(), vec4(b, "b")?))
    }
}

#[pymethods]
impl Posterior {
    #[new]
    #[pyo3(signature = (prior_mean, prior_cov, noise_cov, forgetting=1.0))]
    fn new(prior_mean: Arr<'_>, prior_cov: Arr<'_>, noise_cov: Arr<'_>, forgetting: f64) -> PyResult<Self> {
        let (_, mu) = read(&prior_mean, "prior_mean", &[None])?;
        let p = mu.len();
        let cov = read_matrix(&prior_cov, "prior_cov", p, p)?;
        let noise = Matrix4::from_iterator(read_matrix(&noise_cov, "noise_cov", 4, 4)?.iter().copied());
        let mut inner = DynPosterior::new(&mu, cov.as_slice(), noise).py()?;
        inner.set_forgetting(forgetting).py()?;
        Ok(Self { dim: p, forgetting: inner.view().forgetting, inner })
    }

    /// Absorbs `y (4,)` at features `Phi (4, N)`, `b (4,)`; returns the log
    /// density of `y` under the prediction made before the update.
    fn update(&mut self, Phi: Arr<'_>, b: Arr<'_>, y: Arr<'_>) -> PyResult<f64> {
        let (phi, b) = self.features(&Phi, &b)?;
        let y = vec4(&y, "y")?;
        Ok(self.inner.update(&phi, &b, &y).py()?.log_likelihood)
    }

    /// The predictive `(mean (4,), cov (4, 4))` of the next observation.
    fn predict<'py>(&self, py: Python<'py>, Phi: Arr<'py>, b: Arr<'py>) -> PyResult<VectorMatrix<'py>> {
        let (phi, b) = self.features(&Phi, &b)?;
        let pred = self.inner.predict(&phi, &b).py()?;
        Ok((to_py1(py, pred.mean.as_slice()), pred.cov.to_pyarray(py)))
    }

    /// Log density of `y` under `predict(Phi, b)`.
    fn log_likelihood(&self, Phi: Arr<'_>, b: Arr<'_>, y: Arr<'_>) -> PyResult<f64> {
        let (phi, b) = self.features(&Phi, &b)?;
        let y = vec4(&y, "y")?;
        self.inner.log_likelihood(&phi, &b, &y).py()
    }

    /// Returns to the prior.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Replaces the belief by `N(mean (N,), cov (N, N))` with `count`
    /// observations absorbed (e.g. the posterior of a previous run); `cov`
    /// must be symmetric positive definite. On error nothing changes.
    #[pyo3(signature = (mean, cov, count=0))]
    fn set_belief(&mut self, mean: Arr<'_>, cov: Arr<'_>, count: u64) -> PyResult<()> {
        let (_, m) = read(&mean, "mean", &[Some(self.dim)])?;
        let c = read_matrix(&cov, "cov", self.dim, self.dim)?;
        self.inner.set_belief(&m, c.as_slice(), count).py()
    }

    /// Pickling and copying: the constructor's arguments, then the belief.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let this = slf.borrow();
        let v = this.inner.view();
        let (p, dim) = (this.dim, v.dim);
        let args = (to_py1(py, v.prior_mean), to_py2(py, v.prior_cov, p, p), v.noise_cov.to_pyarray(py), v.forgetting);
        let state = (to_py1(py, v.mean), to_py2(py, v.cov, dim, dim), v.count);
        (slf.get_type(), args, state).into_pyobject(py)
    }

    fn __setstate__(&mut self, state: (Arr<'_>, Arr<'_>, u64)) -> PyResult<()> {
        self.set_belief(state.0, state.1, state.2)
    }

    #[getter]
    fn mean<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_py1(py, self.inner.view().mean)
    }
    #[getter]
    fn cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_py2(py, self.inner.view().cov, self.dim, self.dim)
    }
    #[getter]
    fn prior_mean<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_py1(py, self.inner.view().prior_mean)
    }
    #[getter]
    fn prior_cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_py2(py, self.inner.view().prior_cov, self.dim, self.dim)
    }
    #[getter]
    fn noise_cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        self.inner.view().noise_cov.to_pyarray(py)
    }
    #[getter]
    fn count(&self) -> u64 {
        self.inner.view().count
    }

    fn __repr__(&self) -> String {
        format!(
            "Posterior(dim={}, count={}, forgetting={:?})",
            self.inner.view().dim,
            self.inner.view().count,
            self.inner.view().forgetting
        )
    }
}
