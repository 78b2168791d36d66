//! `physalpaca.Controller`: the swing-up and balance controller of
//! `physalpaca-control`, adapting from the transitions the caller observes,
//! so that a Python loop closes around any plant.

use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};

use physalpaca::State;
use physalpaca::lsq::InverseLeastSquares;
use physalpaca::physical::PhysicalEstimate;
use physalpaca_control::identify::plausible;
use physalpaca_control::{Config, Controller as CoreController, ControllerState, Fixed, Identifier};

use crate::convert::{Arr, to_py1, to_py2, transition, vec4};
use crate::errors::{IntoPyResult, InvalidInputError, StateError};
use crate::estimator::{Held, pretrained_bound, pretrained_held};

/// Where the controller's estimate comes from.
enum Source {
    Fixed(Fixed),
    InverseLs(InverseLeastSquares<f64>),
    Estimator(Box<dyn Held>),
    Force(Box<dyn crate::force::Held>),
}

impl Identifier<f64> for Source {
    fn name(&self) -> &str {
        match self {
            Self::Fixed(f) => Identifier::<f64>::name(f),
            Self::InverseLs(ls) => Identifier::name(ls),
            Self::Estimator(e) => e.name(),
            Self::Force(e) => e.name(),
        }
    }
    fn observe(&mut self, state: &State<f64>, force: f64, next_state: &State<f64>) -> physalpaca::Result<bool> {
        match self {
            Self::Fixed(f) => f.observe(state, force, next_state),
            Self::InverseLs(ls) => Identifier::observe(ls, state, force, next_state),
            Self::Estimator(e) => Ok(e.update(state, force, next_state)?.change_detected),
            Self::Force(e) => Ok(e.update(state, force, next_state)?.change_detected),
        }
    }
    fn estimate(&self) -> Option<PhysicalEstimate<f64>> {
        match self {
            Self::Fixed(f) => Identifier::<f64>::estimate(f),
            Self::InverseLs(ls) => Identifier::estimate(ls),
            Self::Estimator(e) => e.physical().and_then(Result::ok).and_then(plausible),
            Self::Force(e) => e.physical().ok().and_then(plausible),
        }
    }
    fn reset(&mut self) {
        match self {
            Self::Fixed(_) => {}
            Self::InverseLs(ls) => ls.reset(),
            Self::Estimator(e) => e.reset(),
            Self::Force(e) => e.reset(),
        }
    }
}

/// Swing-up and balance of a cart-pole whose pole is identified online:
/// energy-based swing-up, discrete LQR balance about upright (theta = pi),
/// hysteresis between them, the force saturated at `force_limit`, and gains
/// redesigned from the estimate when it moves or a change is detected
/// (`docs/control.md`).
///
/// Each `observe(state, force, next_state)` updates the estimate; `act`
/// uses it. Any plant works: a simulator, a physics engine, hardware.
#[pyclass(module = "physalpaca")]
pub struct Controller {
    inner: CoreController<f64, Source>,
    /// The shipped model of `Controller.pretrained` (a pickle builds it again).
    model: Option<String>,
}

impl Controller {
    /// The identifier's kind and its state's bytes.
    fn identifier_state(&self) -> PyResult<(&'static str, Vec<u8>)> {
        Ok(match self.inner.identifier() {
            Source::Fixed(_) => ("fixed", Vec::new()),
            Source::InverseLs(ls) => {
                let mut buf = vec![0u8; ls.state_len()];
                let n = ls.save_state(&mut buf).py()?;
                buf.truncate(n);
                ("inverse-ls", buf)
            }
            Source::Estimator(e) => {
                let mut buf = vec![0u8; e.state_len()];
                let n = e.save_state(&mut buf).py()?;
                buf.truncate(n);
                ("estimator", buf)
            }
            Source::Force(e) => ("force", e.state().py()?),
        })
    }

    fn max_hypotheses(&self) -> usize {
        match self.inner.identifier() {
            Source::Estimator(e) => e.max_hypotheses(),
            Source::Force(e) => e.max_hypotheses(),
            _ => 1,
        }
    }
}

fn config(force_limit: f64) -> PyResult<Config<f64>> {
    Config::default().with_force_limit(force_limit).py()
}

fn wrap(source: Source, force_limit: f64) -> PyResult<Controller> {
    Ok(Controller { inner: CoreController::new(source, config(force_limit)?).py()?, model: None })
}

#[pymethods]
impl Controller {
    /// Adapted by the estimator `Estimator.pretrained(name, **estimator_options)`
    /// (e.g. `max_hypotheses=16` for change detection). The model must have a
    /// physical block: `adaptive`, `adaptive-orth`, `adaptive-friction`,
    /// `nominal-ls`, or a force-space estimator (`force-physics`,
    /// `force-learned`; a controller with `force-learned` does not pickle,
    /// as its estimator's state does not save).
    #[staticmethod]
    #[pyo3(signature = (name, *, force_limit = 10.0, **estimator_options))]
    fn pretrained(name: &str, force_limit: f64, estimator_options: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let cfg = config(force_limit)?;
        if crate::force::is_force_name(name) {
            let held = crate::force::ForceSpaceEstimator::by_name(name, estimator_options)?.into_held();
            return Ok(Self {
                inner: CoreController::new(Source::Force(held), cfg).py()?,
                model: Some(name.to_string()),
            });
        }
        let held = pretrained_held(name, estimator_options)?;
        if held.physical().is_none() {
            return Err(InvalidInputError::new_err(format!(
                "`name` must be a model with a physical block (adaptive, adaptive-orth, adaptive-friction, nominal-ls, force-physics, force-learned), got {name:?}"
            )));
        }
        Ok(Self { inner: CoreController::new(Source::Estimator(held), cfg).py()?, model: Some(name.to_string()) })
    }

    /// No adaptation: the gains of the guess `(pole_mass, pole_length)`.
    #[staticmethod]
    #[pyo3(signature = (pole_mass, pole_length, *, force_limit = 10.0))]
    fn fixed(pole_mass: f64, pole_length: f64, force_limit: f64) -> PyResult<Self> {
        let cfg = Config { nominal: (pole_mass, pole_length), ..config(force_limit)? };
        Ok(Self { inner: CoreController::new(Source::Fixed(Fixed), cfg).py()?, model: None })
    }

    /// Adapted by `inverse-ls` (least squares on the exact force-form
    /// dynamics; `friction=True` adds viscous friction regressors), no change
    /// detection. Until it has enough data the nominal guess (0.3 kg, 1.0 m)
    /// is used.
    #[staticmethod]
    #[pyo3(signature = (*, force_limit = 10.0, friction = false, cart_mass = 1.0, gravity = 9.81, dt = 0.05))]
    fn inverse_ls(force_limit: f64, friction: bool, cart_mass: f64, gravity: f64, dt: f64) -> PyResult<Self> {
        let ls = if friction {
            InverseLeastSquares::with_friction(cart_mass, gravity, dt)
        } else {
            InverseLeastSquares::new(cart_mass, gravity, dt)
        }
        .py()?;
        wrap(Source::InverseLs(ls), force_limit)
    }

    /// The force (N) for the measured `state` `[x, v, theta, omega]`;
    /// updates the mode. A refused state changes nothing.
    fn act(&mut self, state: Arr<'_>) -> PyResult<f64> {
        let s = vec4(&state, "state")?;
        self.inner.act(&s).py()
    }

    /// Absorbs the observed transition `state --force--> next_state` and
    /// refreshes the gains when due. A refused transition changes nothing.
    fn observe(&mut self, state: Arr<'_>, force: f64, next_state: Arr<'_>) -> PyResult<()> {
        let (s, f, n) = transition(&state, force, &next_state)?;
        self.inner.observe(&s, f, &n).py().map(|_| ())
    }

    /// The controller a pickle holds: its identifier built again (the
    /// shipped model by name, or `inverse-ls` from its state) and restored,
    /// then the controller's own state (settings, mode, gain, counters).
    #[staticmethod]
    fn _from_pickle(
        py: Python<'_>,
        kind: &str,
        model: Option<&str>,
        max_hypotheses: usize,
        identifier: &[u8],
        controller: &[u8],
    ) -> PyResult<Self> {
        let source = match (kind, model) {
            ("fixed", _) => Source::Fixed(Fixed),
            ("inverse-ls", _) => Source::InverseLs(InverseLeastSquares::from_state(identifier).py()?),
            ("estimator", Some(name)) => {
                let mut held = pretrained_bound(name, max_hypotheses)?;
                held.restore_state(identifier).py()?;
                Source::Estimator(held)
            }
            ("force", Some(name)) => {
                let kw = PyDict::new(py);
                kw.set_item("max_hypotheses", max_hypotheses)?;
                let fresh = crate::force::ForceSpaceEstimator::by_name(name, Some(&kw))?.into_held();
                Source::Force(fresh.restored(identifier).py()?)
            }
            _ => return Err(StateError::new_err(format!("`kind` {kind:?} is not one a controller pickle writes"))),
        };
        let state: ControllerState<f64> = postcard::from_bytes(controller)
            .map_err(|e| StateError::new_err(format!("`controller` state refused: {e}")))?;
        let mut inner = CoreController::new(source, Config::default()).py()?;
        inner.set_state(state).py()?;
        Ok(Self { inner, model: model.map(str::to_string) })
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let this = slf.borrow();
        let (kind, identifier) = this.identifier_state()?;
        let controller = postcard::to_allocvec(&this.inner.state())
            .map_err(|e| StateError::new_err(format!("controller state could not be written: {e}")))?;
        let args = (
            kind,
            this.model.clone(),
            this.max_hypotheses(),
            PyBytes::new(py, &identifier),
            PyBytes::new(py, &controller),
        )
            .into_pyobject(py)?;
        Ok((slf.get_type().getattr("_from_pickle")?, args))
    }

    /// Back to the start: the estimator forgets, swing-up mode.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// `"swing-up"` or `"balance"`: the law the last `act` used.
    #[getter]
    fn mode(&self) -> &'static str {
        self.inner.mode().name()
    }

    /// The estimate in use, `[m_p, l]`: the estimator's median, the point
    /// the law designs for (the mean for one hypothesis; the nominal guess
    /// until the estimator has one).
    #[getter]
    fn estimate<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let e = self.inner.estimate();
        to_py1(py, &[e.pole_mass_median, e.pole_length_median])
    }

    /// The 90% intervals of the estimate, `[[m_p low, m_p high], [l low,
    /// l high]]`: the box the cautious design checks (a point for a point
    /// estimate).
    #[getter]
    fn estimate_interval<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let e = self.inner.estimate();
        let (m, l) = (e.pole_mass_interval, e.pole_length_interval);
        to_py2(py, &[m.0, l.0, m.1, l.1], 2, 2)
    }

    /// Moment-matched standard deviations of the estimate, `[std m_p, std
    /// l]` (zero for a point estimate; under a run-length mixture far wider
    /// than the interval, see `Estimator.run`'s `params_std`).
    #[getter]
    fn estimate_std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let e = self.inner.estimate();
        to_py1(py, &[e.pole_mass_std, e.pole_length_std])
    }

    /// The balance gain K (`F = -K [x, v, theta - pi, omega]`, x clipped).
    #[getter]
    fn gain<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let k = self.inner.gain();
        to_py1(py, &[k[0], k[1], k[2], k[3]])
    }

    /// Gain recomputations since construction or `reset`.
    #[getter]
    fn redesigns(&self) -> u64 {
        self.inner.redesigns()
    }

    /// Whether the last observed transition was a change-detection onset.
    #[getter]
    fn change_detected(&self) -> bool {
        self.inner.change_detected()
    }

    /// The force limit (N).
    #[getter]
    fn force_limit(&self) -> f64 {
        self.inner.config().force_limit
    }

    /// Where the estimate comes from: `"fixed"`, `"inverse-ls"`, or the
    /// estimator's variant.
    #[getter]
    fn source(&self) -> String {
        self.inner.identifier().name().to_string()
    }

    fn __repr__(&self) -> String {
        let e = self.inner.estimate();
        format!(
            "Controller(source={:?}, mode={:?}, estimate=[{:.4}, {:.4}], force_limit={})",
            self.inner.identifier().name(),
            self.inner.mode().name(),
            e.pole_mass_median,
            e.pole_length_median,
            self.inner.config().force_limit
        )
    }
}
