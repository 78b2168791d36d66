//! The classical least-squares baselines: one Python base class,
//! `LeastSquares`, holds the shared methods; `NominalLeastSquares` and
//! `InverseLeastSquares` differ in how they are built, and
//! `InverseLeastSquares` adds the friction read-out of its friction form.

use numpy::PyArray1;
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyTuple};

use physalpaca::{State, lsq, nominal};

use crate::convert::{Arr, to_py1, transition};
use crate::errors::IntoPyResult;

/// Which baseline a `LeastSquares` object fits.
#[derive(Clone)]
enum Fit {
    Nominal(lsq::NominalLeastSquares<f64>),
    Inverse(lsq::InverseLeastSquares<f64>),
}

impl Fit {
    fn update(&mut self, s: &State<f64>, f: f64, n: &State<f64>) -> physalpaca::Result<()> {
        match self {
            Self::Nominal(ls) => ls.update(s, f, n),
            Self::Inverse(ls) => ls.update(s, f, n),
        }
    }
    fn theta(&self) -> physalpaca::Result<nalgebra::Vector2<f64>> {
        match self {
            Self::Nominal(ls) => ls.theta(),
            Self::Inverse(ls) => ls.theta_cart(),
        }
    }
    fn estimate(&self) -> physalpaca::Result<physalpaca::physical::PoleParams<f64>> {
        match self {
            Self::Nominal(ls) => ls.estimate(),
            Self::Inverse(ls) => ls.estimate(),
        }
    }
    fn reset(&mut self) {
        match self {
            Self::Nominal(ls) => ls.reset(),
            Self::Inverse(ls) => ls.reset(),
        }
    }
    fn count(&self) -> u64 {
        match self {
            Self::Nominal(ls) => ls.count(),
            Self::Inverse(ls) => ls.count(),
        }
    }
    /// The whole fit as checksummed bytes (`physalpaca::state`).
    fn state(&self) -> physalpaca::Result<Vec<u8>> {
        let mut buf = match self {
            Self::Nominal(ls) => vec![0u8; ls.state_len()],
            Self::Inverse(ls) => vec![0u8; ls.state_len()],
        };
        let n = match self {
            Self::Nominal(ls) => ls.save_state(&mut buf)?,
            Self::Inverse(ls) => ls.save_state(&mut buf)?,
        };
        buf.truncate(n);
        Ok(buf)
    }
    /// The same kind of fit, restored from [`Self::state`]'s bytes.
    fn restored(&self, bytes: &[u8]) -> physalpaca::Result<Self> {
        Ok(match self {
            Self::Nominal(_) => Self::Nominal(lsq::NominalLeastSquares::from_state(bytes)?),
            Self::Inverse(_) => Self::Inverse(lsq::InverseLeastSquares::from_state(bytes)?),
        })
    }
    /// The `inverse-ls` fit, which is what an `InverseLeastSquares` holds.
    fn inverse(&self) -> Option<&lsq::InverseLeastSquares<f64>> {
        match self {
            Self::Nominal(_) => None,
            Self::Inverse(ls) => Some(ls),
        }
    }
}

/// The shared interface of the least-squares baselines (not built directly:
/// use `NominalLeastSquares` or `InverseLeastSquares`).
#[pyclass(module = "physalpaca", subclass)]
pub struct LeastSquares {
    inner: Fit,
}

#[pymethods]
impl LeastSquares {
    /// Absorbs the transition `state —force→ next_state`.
    fn update(&mut self, state: Arr<'_>, force: f64, next_state: Arr<'_>) -> PyResult<()> {
        let (s, f, n) = transition(&state, force, &next_state)?;
        self.inner.update(&s, f, &n).py()
    }

    /// The fitted `[m_p, m_p·l]` (for `inverse-ls`, the cart equation's fit;
    /// with friction, its first two parameters).
    fn theta<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(to_py1(py, self.inner.theta().py()?.as_slice()))
    }

    /// The fitted `[m_p, l]`.
    fn estimate<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let e = self.inner.estimate().py()?;
        Ok(to_py1(py, &[e.pole_mass, e.pole_length]))
    }

    /// Forgets all transitions.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Transitions absorbed so far.
    #[getter]
    fn count(&self) -> u64 {
        self.inner.count()
    }

    /// Pickling and copying: a default fit of the same class, then the
    /// whole fit (constants, form and statistics) as checksummed bytes.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let state = PyBytes::new(py, &slf.borrow().inner.state().py()?);
        (slf.get_type(), PyTuple::empty(py), state).into_pyobject(py)
    }

    /// Restores what `__reduce__` saved; a corrupt state, or one of the
    /// other baseline, raises `StateError` and nothing changes.
    fn __setstate__(&mut self, state: &[u8]) -> PyResult<()> {
        self.inner = self.inner.restored(state).py()?;
        Ok(())
    }
}

/// `nominal-ls`: the report's least squares on the nominal model (eq. 4).
#[pyclass(module = "physalpaca", extends = LeastSquares)]
pub struct NominalLeastSquares;

#[pymethods]
impl NominalLeastSquares {
    #[new]
    #[pyo3(signature = (cart_mass=1.0, gravity=9.81, l_est=1.0, dt=0.05))]
    fn new(cart_mass: f64, gravity: f64, l_est: f64, dt: f64) -> PyResult<PyClassInitializer<Self>> {
        let model = nominal::NominalModel::new(cart_mass, gravity, l_est, dt).py()?;
        Ok(PyClassInitializer::from(LeastSquares { inner: Fit::Nominal(lsq::NominalLeastSquares::new(model)) })
            .add_subclass(Self))
    }
}

/// `inverse-ls`: exact inverse-dynamics least squares
/// (`docs/design.md#classical-baselines`); with `friction=True` it also fits
/// viscous cart friction `b_c` and pivot damping `b_p`.
#[pyclass(module = "physalpaca", extends = LeastSquares)]
pub struct InverseLeastSquares;

impl InverseLeastSquares {
    fn fit<'a>(slf: &'a PyRef<'_, Self>) -> PyResult<&'a lsq::InverseLeastSquares<f64>> {
        slf.as_super().inner.inverse().ok_or_else(|| PyTypeError::new_err("not an inverse-ls fit"))
    }
}

#[pymethods]
impl InverseLeastSquares {
    #[new]
    #[pyo3(signature = (cart_mass=1.0, gravity=9.81, dt=0.05, *, friction=false))]
    fn new(cart_mass: f64, gravity: f64, dt: f64, friction: bool) -> PyResult<PyClassInitializer<Self>> {
        let ls = if friction {
            lsq::InverseLeastSquares::with_friction(cart_mass, gravity, dt)
        } else {
            lsq::InverseLeastSquares::new(cart_mass, gravity, dt)
        }
        .py()?;
        Ok(PyClassInitializer::from(LeastSquares { inner: Fit::Inverse(ls) }).add_subclass(Self))
    }

    /// The fitted `[b_c, b_p]`: viscous cart friction (N·s/m) and pivot
    /// damping (N·m·s/rad). Built without `friction=True` it raises
    /// `InvalidInputError` naming `friction`.
    fn friction_estimate<'py>(slf: PyRef<'_, Self>, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let f = Self::fit(&slf)?.friction().py()?;
        Ok(to_py1(py, &[f.cart_friction, f.pivot_damping]))
    }

    /// Whether friction and damping are fitted (`friction=True`).
    #[getter]
    fn friction(slf: PyRef<'_, Self>) -> PyResult<bool> {
        Ok(Self::fit(&slf)?.has_friction())
    }
}
