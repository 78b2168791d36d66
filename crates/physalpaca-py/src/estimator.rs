//! The online estimators — every trained variant and the nominal block
//! alone, with any compiled bound on the run-length hypotheses — behind one
//! trait object ([`physalpaca::OnlineEstimator`]).

use nalgebra::{Matrix2, Matrix4, Vector2};
use numpy::{PyArray1, PyArray2, PyArrayMethods, ToPyArray};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};

use physalpaca::changepoint::{ChangeConfig, Step};
use physalpaca::estimator::Estimator as CoreEstimator;
use physalpaca::nominal_estimator::{NAME as NOMINAL_NAME, NominalEstimator};
use physalpaca::posterior::NoiseModel;
use physalpaca::simd::KernelPath;
use physalpaca::{DynCartPoleEstimator, OnlineEstimator, State, nominal, weights};

use crate::convert::{
    Arr, MatrixVector, VectorMatrix, at_step, read, read_batch, read_matrix, read_run, run_out, run_tasks, to_py1,
    to_py2, transition, vec4,
};
use crate::errors::{IntoPyResult, InvalidInputError, StateError, weights_err};

/// An estimator the bindings can hold, clone (for `run`, which works on a
/// copy) and send between threads.
pub(crate) trait Held: OnlineEstimator<f64, State = State<f64>, Input = f64> + Send + Sync {
    fn clone_box(&self) -> Box<dyn Held>;
}

impl<E> Held for E
where
    E: OnlineEstimator<f64, State = State<f64>, Input = f64> + Clone + Send + Sync + 'static,
{
    fn clone_box(&self) -> Box<dyn Held> {
        Box::new(self.clone())
    }
}

/// The hypothesis bounds compiled into the wheel.
pub(crate) const MAX_HYPOTHESES: [usize; 4] = [1, 4, 16, 32];

/// How to build an estimator once its bound `K` is a compile-time constant.
trait Recipe {
    fn build<const K: usize>(self) -> PyResult<Box<dyn Held>>;
}

/// The one place a run-time bound becomes a compile-time one.
fn with_bound(max_hypotheses: usize, recipe: impl Recipe) -> PyResult<Box<dyn Held>> {
    match max_hypotheses {
        1 => recipe.build::<1>(),
        4 => recipe.build::<4>(),
        16 => recipe.build::<16>(),
        32 => recipe.build::<32>(),
        k => Err(InvalidInputError::new_err(format!(
            "`max_hypotheses` must be one of {MAX_HYPOTHESES:?} (compiled bounds), got {k}"
        ))),
    }
}

/// A trained model.
struct Trained<'o> {
    model: weights::Model<Vec<f32>, String>,
    options: &'o Options,
}

impl Recipe for Trained<'_> {
    fn build<const K: usize>(self) -> PyResult<Box<dyn Held>> {
        // The settings are the caller's; anything the core refuses after
        // them is the model's.
        self.options.config.check().py()?;
        let mut e = CoreEstimator::<f64, Vec<f32>, String, K>::with_change_detection(self.model, self.options.config)
            .map_err(weights_err)?;
        self.options.apply(&mut e)?;
        Ok(Box::new(e))
    }
}

/// The nominal block alone.
struct Nominal<'o> {
    model: nominal::NominalModel<f64>,
    prior: (Vector2<f64>, Matrix2<f64>),
    noise: Matrix4<f64>,
    options: &'o Options,
}

impl Recipe for Nominal<'_> {
    fn build<const K: usize>(self) -> PyResult<Box<dyn Held>> {
        let config = self.options.config;
        let mut e = NominalEstimator::<f64, K>::new(self.model, self.prior.0, self.prior.1, self.noise, config).py()?;
        self.options.apply(&mut e)?;
        Ok(Box::new(e))
    }
}

/// The kernel paths this CPU supports, portable first (the values of the
/// `kernels` option besides `"auto"`; `physalpaca::simd`).
#[pyfunction]
pub fn kernel_paths() -> Vec<&'static str> {
    KernelPath::supported().map(KernelPath::name).collect()
}

/// The Python type name of `v`, for an error message ("?" if it has none).
fn type_name(v: &Bound<'_, PyAny>) -> String {
    v.get_type().name().map_or_else(|_| "?".to_string(), |n| n.to_string())
}

/// The options every constructor takes as keywords, parsed in one place.
pub(crate) struct Options {
    pub(crate) max_hypotheses: usize,
    pub(crate) config: ChangeConfig<f64>,
    pub(crate) forgetting: f64,
    /// `None`: the model's own noise model.
    pub(crate) noise: Option<NoiseModel<f64>>,
    pub(crate) process_noise: f64,
    /// The kernels the step runs on (`physalpaca::simd`).
    pub(crate) kernels: KernelPath,
    /// The noise shape the option asks for.
    noise_shape: ShapeChoice,
    /// The physical floor the option asks for.
    physical_floor: FloorChoice,
}

/// What the `physical_floor` option asks for.
#[derive(Clone, Copy)]
enum FloorChoice {
    /// `"fitted"` (the default): the model's own floor, if it has one.
    Fitted,
    /// `"none"`: the belief's spread alone.
    Off,
    /// A pair `(f_m, f_l)` of relative standard deviations.
    Given(weights::PhysicalFloor),
}

impl FloorChoice {
    const EXPECTED: &'static str = "\"fitted\" (the model's systematic error of m_p and l, if it has one), \"none\" \
        (the belief's spread alone) or a pair (f_m, f_l) of relative standard deviations in [0, 0.5]";

    /// Reads the option (`None`: not given, the fitted floor).
    fn from_py(v: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let Some(v) = v else { return Ok(Self::Fitted) };
        if let Ok(name) = v.extract::<String>() {
            return match name.as_str() {
                "fitted" => Ok(Self::Fitted),
                "none" => Ok(Self::Off),
                other => Err(InvalidInputError::new_err(format!(
                    "`physical_floor` must be {}, got {other:?}",
                    Self::EXPECTED
                ))),
            };
        }
        let pair: Vec<f64> = v.extract().map_err(|_| {
            PyTypeError::new_err(format!("`physical_floor` must be {}, got {}", Self::EXPECTED, type_name(v)))
        })?;
        let [f_m, f_l] = pair[..] else {
            return Err(InvalidInputError::new_err(format!(
                "`physical_floor` must be {}, got {} numbers",
                Self::EXPECTED,
                pair.len()
            )));
        };
        let floor = weights::PhysicalFloor { relative_std: [f_m, f_l] };
        floor.check().map_err(|e| InvalidInputError::new_err(format!("`physical_floor`: {e}")))?;
        Ok(Self::Given(floor))
    }

    /// Applies the choice to a built estimator.
    fn apply(self, e: &mut DynCartPoleEstimator<f64>) -> PyResult<()> {
        match self {
            Self::Fitted => Ok(()),
            Self::Off => e.set_physical_floor(None).py(),
            Self::Given(floor) => e.set_physical_floor(Some(floor)).py(),
        }
    }
}

/// What the `noise_shape` option asks for (parsed once per constructor
/// call, so the size of `Given` does not matter).
#[derive(Clone, Copy)]
#[allow(clippy::large_enum_variant)]
enum ShapeChoice {
    /// `"fitted"` (the default): the model's own shape, if it has one.
    Fitted,
    /// `"none"`: Σ_ε at every state.
    Flat,
    /// A dict `{"knots": 8 numbers, "log_gain": 4 rows of 8}`.
    Given(weights::NoiseShape),
}

impl ShapeChoice {
    const EXPECTED: &'static str = "\"fitted\" (the model's state-dependent noise, if it has one), \"none\" (Σ_ε at \
        every state) or a dict {\"knots\": 8 numbers, \"log_gain\": 4 rows of 8} (as `Estimator.noise_shape` returns)";

    /// Reads the option (`None`: not given, the fitted shape).
    fn from_py(v: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let Some(v) = v else { return Ok(Self::Fitted) };
        if let Ok(d) = v.cast::<PyDict>() {
            return Self::from_dict(d).map(Self::Given);
        }
        match v.extract::<String>().ok().as_deref() {
            Some("fitted") => Ok(Self::Fitted),
            Some("none") => Ok(Self::Flat),
            Some(other) => {
                Err(InvalidInputError::new_err(format!("`noise_shape` must be {}, got {other:?}", Self::EXPECTED)))
            }
            None => {
                Err(PyTypeError::new_err(format!("`noise_shape` must be {}, got {}", Self::EXPECTED, type_name(v))))
            }
        }
    }

    fn from_dict(d: &Bound<'_, PyDict>) -> PyResult<weights::NoiseShape> {
        let bad = || InvalidInputError::new_err(format!("`noise_shape` must be {}", Self::EXPECTED));
        for key in d.keys() {
            let key: String = key.extract().map_err(|_| bad())?;
            if key != "knots" && key != "log_gain" {
                return Err(InvalidInputError::new_err(format!(
                    "`noise_shape` has an unknown key {key:?} (expected \"knots\" and \"log_gain\")"
                )));
            }
        }
        let knots: Vec<f64> = d.get_item("knots")?.ok_or_else(bad)?.extract().map_err(|_| bad())?;
        let rows: Vec<Vec<f64>> = d.get_item("log_gain")?.ok_or_else(bad)?.extract().map_err(|_| bad())?;
        let n = weights::SHAPE_KNOTS;
        if knots.len() != n || rows.len() != 4 || rows.iter().any(|r| r.len() != n) {
            return Err(bad());
        }
        let shape = weights::NoiseShape {
            knots: core::array::from_fn(|j| knots[j]),
            log_gain: core::array::from_fn(|i| core::array::from_fn(|j| rows[i][j])),
        };
        shape.check().map_err(|e| InvalidInputError::new_err(format!("`noise_shape`: {e}")))?;
        Ok(shape)
    }

    /// Applies the choice to a built estimator.
    fn apply(self, e: &mut DynCartPoleEstimator<f64>) -> PyResult<()> {
        match self {
            Self::Fitted => Ok(()),
            Self::Flat => e.set_noise_shape(None).py(),
            Self::Given(shape) => e.set_noise_shape(Some(shape)).py(),
        }
    }
}

/// A noise shape as the dict `Estimator.noise_shape` returns.
fn shape_dict<'py>(py: Python<'py>, shape: &weights::NoiseShape) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("knots", shape.knots.to_vec())?;
    d.set_item("log_gain", shape.log_gain.iter().map(|r| r.to_vec()).collect::<Vec<_>>())?;
    Ok(d)
}

/// The keyword options of `Estimator.pretrained`, `from_file` and `nominal`.
const OPTIONS: [&str; 13] = [
    "max_hypotheses",
    "hazard",
    "window",
    "threshold",
    "forgetting",
    "noise",
    "scale_shape",
    "scale_rate",
    "scale_discount",
    "process_noise",
    "kernels",
    "noise_shape",
    "physical_floor",
];

fn option<T: for<'a, 'py> FromPyObject<'a, 'py>>(
    options: Option<&Bound<'_, PyDict>>,
    key: &str,
    default: T,
) -> PyResult<T> {
    match options.map(|o| o.get_item(key)).transpose()?.flatten() {
        None => Ok(default),
        Some(v) => v.extract().map_err(|_| {
            PyTypeError::new_err(format!("`{key}` must be a {}, got {}", std::any::type_name::<T>(), type_name(&v)))
        }),
    }
}

impl Options {
    /// Reads the options from the keywords, refusing an unknown one.
    pub(crate) fn from_kwargs(options: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        if let Some(o) = options {
            for key in o.keys() {
                let key: String = key.extract()?;
                if !OPTIONS.contains(&key.as_str()) {
                    return Err(PyTypeError::new_err(format!(
                        "unexpected option `{key}` (expected one of {})",
                        OPTIONS.join(", ")
                    )));
                }
            }
        }
        let window: i64 = option(options, "window", 3)?;
        let window = u64::try_from(window).map_err(|_| {
            InvalidInputError::new_err(format!("`window` must be a non-negative integer, got {window}"))
        })?;
        let config = ChangeConfig {
            hazard: option(options, "hazard", 0.01)?,
            window,
            threshold: option(options, "threshold", 0.9)?,
        };
        let given = |key: &str| options.is_some_and(|o| o.contains(key).unwrap_or(false));
        if !given("noise") {
            for key in ["scale_shape", "scale_rate", "scale_discount"] {
                if given(key) {
                    return Err(InvalidInputError::new_err(format!(
                        "`{key}` applies only with noise=\"scaled\" or \"plugin\""
                    )));
                }
            }
        }
        let noise_name: String = option(options, "noise", String::new())?;
        let default = NoiseModel::<f64>::scaled();
        let NoiseModel::Scaled { shape, rate, discount } = default else { unreachable!("scaled() is Scaled") };
        let noise = match noise_name.as_str() {
            // Not given: the model's own (the likelihood it was trained with).
            "" if !given("noise") => None,
            "known" => {
                for key in ["scale_shape", "scale_rate", "scale_discount"] {
                    if options.is_some_and(|o| o.contains(key).unwrap_or(false)) {
                        return Err(InvalidInputError::new_err(format!(
                            "`{key}` applies only with noise=\"scaled\" or \"plugin\""
                        )));
                    }
                }
                Some(NoiseModel::Known)
            }
            "scaled" => Some(NoiseModel::Scaled {
                shape: option(options, "scale_shape", shape)?,
                rate: option(options, "scale_rate", rate)?,
                discount: option(options, "scale_discount", discount)?,
            }),
            "plugin" => Some(NoiseModel::PlugIn {
                shape: option(options, "scale_shape", shape)?,
                rate: option(options, "scale_rate", rate)?,
                discount: option(options, "scale_discount", discount)?,
            }),
            other => {
                return Err(InvalidInputError::new_err(format!(
                    "`noise` must be \"known\", \"scaled\" or \"plugin\", got {other:?}"
                )));
            }
        };
        let kernels_name: String = option(options, "kernels", "auto".to_string())?;
        let kernels = KernelPath::from_name(&kernels_name).ok_or_else(|| {
            InvalidInputError::new_err(format!("`kernels` must be {}, got {kernels_name:?}", KernelPath::EXPECTED))
        })?;
        if !kernels.is_supported() {
            let supported: Vec<&str> = KernelPath::supported().map(KernelPath::name).collect();
            return Err(InvalidInputError::new_err(format!(
                "`kernels` {kernels_name:?} is not supported by this CPU (supported: {})",
                supported.join(", ")
            )));
        }
        let noise_shape =
            ShapeChoice::from_py(options.map(|o| o.get_item("noise_shape")).transpose()?.flatten().as_ref())?;
        let physical_floor =
            FloorChoice::from_py(options.map(|o| o.get_item("physical_floor")).transpose()?.flatten().as_ref())?;
        Ok(Self {
            kernels,
            noise_shape,
            physical_floor,
            max_hypotheses: option(options, "max_hypotheses", 1)?,
            config,
            forgetting: option(options, "forgetting", 1.0)?,
            noise,
            process_noise: option(options, "process_noise", 0.0)?,
        })
    }

    /// Applies the settings that every estimator has after it is built.
    fn apply(&self, e: &mut DynCartPoleEstimator<f64>) -> PyResult<()> {
        e.set_forgetting(self.forgetting).py()?;
        e.set_kernel_path(self.kernels).py()?;
        self.noise_shape.apply(e)?;
        self.physical_floor.apply(e)?;
        if let Some(noise) = self.noise {
            e.set_noise_model(noise).py()?;
        }
        e.set_process_noise(self.process_noise).py()
    }
}

/// `[m_p, l]`, their standard deviations and the lower and upper ends of
/// their 90% intervals; NaN where there is no physical block or the read-out
/// is undefined (m_p = 0 exactly).
fn physical_rows(e: &DynCartPoleEstimator<f64>) -> [[f64; 2]; 5] {
    match e.physical() {
        Some(Ok(p)) => {
            let (m, l) = (p.pole_mass_interval, p.pole_length_interval);
            let median = [p.pole_mass_median, p.pole_length_median];
            [[p.pole_mass, p.pole_length], [p.pole_mass_std, p.pole_length_std], [m.0, l.0], [m.1, l.1], median]
        }
        _ => [[f64::NAN; 2]; 5],
    }
}

/// What `Estimator.update` returns: the prediction of the transition made
/// before observing it, and the estimates after it.
#[pyclass(module = "physalpaca", frozen, get_all)]
pub struct Update {
    /// Predictive mean (4,) of the increment `next_state - state`.
    pred_mean: Py<PyArray1<f64>>,
    /// Predictive covariance (4, 4).
    pred_cov: Py<PyArray2<f64>>,
    /// Lower ends (4,) of the 90% intervals of the increment's components
    /// under the prediction (the run-length mixture's own 5% quantiles).
    pred_lo: Py<PyArray1<f64>>,
    /// Upper ends (4,) of those intervals (its 95% quantiles).
    pred_hi: Py<PyArray1<f64>>,
    /// Log density of the observed increment under the prediction.
    log_likelihood: f64,
    /// `[m_p, l]` after the update (NaN for variants without a physical block).
    params_mean: Py<PyArray1<f64>>,
    /// The median of `[m_p, l]` (the belief's 50% quantiles; the mean for
    /// one hypothesis): the point estimate that goes with the intervals.
    params_median: Py<PyArray1<f64>>,
    /// Delta-method standard deviations of `[m_p, l]` (NaN likewise).
    params_std: Py<PyArray1<f64>>,
    /// Lower ends of the 90% intervals of `[m_p, l]` (the belief's 5% quantiles).
    params_lo: Py<PyArray1<f64>>,
    /// Upper ends of the 90% intervals of `[m_p, l]` (the belief's 95% quantiles).
    params_hi: Py<PyArray1<f64>>,
    /// `P(run length <= window)`: a change within the last `window` steps.
    change_prob: f64,
    /// The most probable run length (steps since the last change).
    run_length: u64,
    /// An alarm onset: `change_prob` crossed the threshold at this step.
    change_detected: bool,
    /// The estimated noise scale `E[s]` (`Σ = s·Σ_ε`; 1 with known noise).
    noise_scale: f64,
    /// Degrees of freedom of the Student-t predictive (inf with known noise).
    dof: f64,
}

/// The fields of [`Update`], which it also answers as a mapping (`u["params_median"]`,
/// `u.keys()`, `dict(u)`), as `ForceSpaceEstimator.update`'s dict does.
const UPDATE_KEYS: [&str; 15] = [
    "pred_mean",
    "pred_cov",
    "pred_lo",
    "pred_hi",
    "log_likelihood",
    "params_mean",
    "params_median",
    "params_std",
    "params_lo",
    "params_hi",
    "change_prob",
    "run_length",
    "change_detected",
    "noise_scale",
    "dof",
];

#[pymethods]
impl Update {
    /// The field names, as a dict's keys: generic code can read an
    /// `Estimator` and a `ForceSpaceEstimator` update alike by `u[key]`.
    fn keys(&self) -> Vec<&'static str> {
        UPDATE_KEYS.to_vec()
    }

    /// `u[key]` is `getattr(u, key)`; a key that is not a field raises
    /// `KeyError` naming the keys there are.
    fn __getitem__<'py>(slf: &Bound<'py, Self>, key: &str) -> PyResult<Bound<'py, PyAny>> {
        if UPDATE_KEYS.contains(&key) {
            slf.getattr(key)
        } else {
            Err(pyo3::exceptions::PyKeyError::new_err(format!(
                "{key:?}: an Update has the keys {}",
                UPDATE_KEYS.join(", ")
            )))
        }
    }

    fn __contains__(&self, key: &str) -> bool {
        UPDATE_KEYS.contains(&key)
    }

    fn __len__(&self) -> usize {
        UPDATE_KEYS.len()
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        let r = |a: &Py<PyArray1<f64>>| a.bind(py).repr().map_or_else(|_| "?".into(), |r| r.to_string());
        format!(
            "Update(log_likelihood={:?}, params_mean={}, params_std={}, change_prob={:?}, run_length={})",
            self.log_likelihood,
            r(&self.params_mean),
            r(&self.params_std),
            self.change_prob,
            self.run_length
        )
    }
}

/// One step's numbers, before they become numpy arrays.
struct StepOut {
    step: Step<f64>,
    /// The increment's 90% intervals, `(lo, hi)` per component.
    interval: [(f64, f64); 4],
    mean: [f64; 2],
    median: [f64; 2],
    std: [f64; 2],
    lo: [f64; 2],
    hi: [f64; 2],
}

fn step(e: &mut DynCartPoleEstimator<f64>, s: &State<f64>, f: f64, n: &State<f64>) -> physalpaca::Result<StepOut> {
    let step = e.update(s, f, n)?;
    let interval = e.prediction_interval90().unwrap_or([(f64::NAN, f64::NAN); 4]);
    let [mean, std, lo, hi, median] = physical_rows(e);
    Ok(StepOut { step, interval, mean, median, std, lo, hi })
}

impl Clone for Box<dyn Held> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

run_out! {
    RunOut;
    pred_mean: f64 => "pred_mean" [4];
    pred_cov: f64 => "pred_cov" [4, 4];
    pred_lo: f64 => "pred_lo" [4];
    pred_hi: f64 => "pred_hi" [4];
    log_likelihood: f64 => "log_likelihood" [];
    mean: f64 => "params_mean" [2];
    median: f64 => "params_median" [2];
    std: f64 => "params_std" [2];
    lo: f64 => "params_lo" [2];
    hi: f64 => "params_hi" [2];
    change_prob: f64 => "change_prob" [];
    run_length: u64 => "run_length" [];
    change_detected: bool => "change_detected" [];
    noise_scale: f64 => "noise_scale" [];
    dof: f64 => "dof" [];
}

impl RunOut {
    fn push(&mut self, out: &StepOut) {
        self.pred_mean.extend_from_slice(out.step.prediction.mean.as_slice());
        // Row-major (4, 4) per step.
        self.pred_cov.extend(out.step.prediction.cov.transpose().iter().copied());
        self.pred_lo.extend(out.interval.iter().map(|r| r.0));
        self.pred_hi.extend(out.interval.iter().map(|r| r.1));
        self.log_likelihood.push(out.step.log_likelihood);
        self.mean.extend_from_slice(&out.mean);
        self.median.extend_from_slice(&out.median);
        self.std.extend_from_slice(&out.std);
        self.lo.extend_from_slice(&out.lo);
        self.hi.extend_from_slice(&out.hi);
        self.change_prob.push(out.step.change_prob);
        self.run_length.push(out.step.run_length);
        self.change_detected.push(out.step.change_detected);
        self.noise_scale.push(out.step.noise_scale);
        self.dof.push(out.step.dof);
    }
}

/// One trajectory (`states` flat `(T+1) × 4`, `forces` `T`) through `e`;
/// the index and error of the first refused step.
fn run_task(
    e: &mut DynCartPoleEstimator<f64>,
    states: &[f64],
    forces: &[f64],
) -> Result<RunOut, (usize, physalpaca::Error)> {
    let mut out = RunOut::with_capacity(forces.len());
    for (k, &f) in forces.iter().enumerate() {
        let a = State::from_column_slice(&states[4 * k..4 * k + 4]);
        let b = State::from_column_slice(&states[4 * k + 4..4 * k + 8]);
        out.push(&step(e, &a, f, &b).map_err(|err| (k, err))?);
    }
    Ok(out)
}

/// `Estimator.pretrained(name, **options)` as the boxed core estimator
/// (also what `Controller.pretrained` adapts with).
pub(crate) fn pretrained_held(name: &str, options: Option<&Bound<'_, PyDict>>) -> PyResult<Box<dyn Held>> {
    pretrained_with(name, &Options::from_kwargs(options)?)
}

/// `Estimator.pretrained(name, max_hypotheses=K)` with every other default,
/// as the boxed core estimator (what a controller's pickle rebuilds).
pub(crate) fn pretrained_bound(name: &str, max_hypotheses: usize) -> PyResult<Box<dyn Held>> {
    pretrained_with(name, &Options { max_hypotheses, ..Options::from_kwargs(None)? })
}

/// The nominal block on `model` with the standard prior and noise.
fn standard_nominal(model: nominal::NominalModel<f64>, options: &Options) -> PyResult<Box<dyn Held>> {
    let prior = NominalEstimator::<f64>::standard_prior().py()?;
    let noise = NominalEstimator::<f64>::default_noise_cov();
    with_bound(options.max_hypotheses, Nominal { model, prior, noise, options })
}

fn pretrained_with(name: &str, options: &Options) -> PyResult<Box<dyn Held>> {
    if name == NOMINAL_NAME {
        return standard_nominal(nominal::NominalModel::standard(), options);
    }
    let model = weights::builtin(name).ok_or_else(|| {
        InvalidInputError::new_err(format!(
            "`name` must be one of {:?} or a force-space name {:?}, got {name:?}",
            Estimator::pretrained_names(),
            physalpaca::PretrainedForce::<f64>::names().collect::<Vec<_>>()
        ))
    })?;
    with_bound(options.max_hypotheses, Trained { model: model.to_owned_model(), options })
}

/// What an estimator was built from, so that a pickle can build it again
/// (the state carries the belief and the settings, not the model).
#[derive(Clone)]
enum Source {
    /// `Estimator.pretrained(name)`, `"nominal-ls"` included.
    Builtin(String),
    /// `Estimator.from_file`: the file's bytes.
    File(std::sync::Arc<Vec<u8>>),
    /// `Estimator.nominal`: `[cart_mass, gravity, l_est, dt]`.
    Nominal([f64; 4]),
}

/// The source as pickle arguments: a tag and its payload.
type SourceArgs = (&'static str, Py<PyAny>);

impl Source {
    fn args(&self, py: Python<'_>) -> PyResult<SourceArgs> {
        Ok(match self {
            Self::Builtin(name) => ("builtin", name.into_pyobject(py)?.into_any().unbind()),
            Self::File(bytes) => ("file", PyBytes::new(py, bytes).into_any().unbind()),
            Self::Nominal(c) => ("nominal", c.into_pyobject(py)?.into_any().unbind()),
        })
    }

    fn from_args(tag: &str, payload: &Bound<'_, PyAny>) -> PyResult<Self> {
        let bad = || {
            StateError::new_err(format!("`source` must be a (tag, payload) that `__reduce__` wrote, got tag {tag:?}"))
        };
        match tag {
            "builtin" => Ok(Self::Builtin(payload.extract().map_err(|_| bad())?)),
            "file" => Ok(Self::File(std::sync::Arc::new(payload.extract().map_err(|_| bad())?))),
            "nominal" => Ok(Self::Nominal(payload.extract().map_err(|_| bad())?)),
            _ => Err(bad()),
        }
    }

    /// A fresh estimator of this source with every default but `K`.
    fn build(&self, max_hypotheses: usize) -> PyResult<Box<dyn Held>> {
        let options = Options { max_hypotheses, ..Options::from_kwargs(None)? };
        match self {
            Self::Builtin(name) => pretrained_bound(name, max_hypotheses),
            Self::File(bytes) => {
                let model = weights::from_bytes(bytes).map_err(weights_err)?;
                with_bound(max_hypotheses, Trained { model, options: &options })
            }
            Self::Nominal([cart_mass, gravity, l_est, dt]) => {
                standard_nominal(nominal::NominalModel::new(*cart_mass, *gravity, *l_est, *dt).py()?, &options)
            }
        }
    }
}

/// The online estimator of a trained model: network features, nominal
/// model and posterior for one variant, one Bayesian update per transition,
/// optionally with change detection over at most `max_hypotheses` run
/// lengths, or with a forgetting factor.
#[pyclass(module = "physalpaca")]
#[derive(Clone)]
pub struct Estimator {
    inner: Box<dyn Held>,
    source: Source,
    /// The variant's name.
    #[pyo3(get)]
    variant: String,
    /// The step (s) the model was trained at.
    #[pyo3(get)]
    dt: f64,
    /// The number of regression parameters N.
    #[pyo3(get)]
    dim: usize,
    /// The bound K on run-length hypotheses (1: no change detection).
    #[pyo3(get)]
    max_hypotheses: usize,
}

impl Estimator {
    fn est(&self) -> &DynCartPoleEstimator<f64> {
        &*self.inner
    }

    /// The Python object of a built estimator.
    fn wrap(inner: PyResult<Box<dyn Held>>, source: Source) -> PyResult<Self> {
        let inner = inner?;
        let e: &DynCartPoleEstimator<f64> = &*inner;
        Ok(Self {
            variant: e.name().to_string(),
            dt: e.dt(),
            dim: e.dim(),
            max_hypotheses: e.max_hypotheses(),
            inner,
            source,
        })
    }
}

#[pymethods]
impl Estimator {
    /// A shipped model by name (`Estimator.pretrained_names()`). Options
    /// (keywords): `max_hypotheses` (1, 4, 16 or 32), `hazard`, `window`,
    /// `threshold` (change detection), `forgetting`, `noise` (`"known"` or
    /// `"scaled"`: an unknown noise scale, with `scale_shape`, `scale_rate`,
    /// `scale_discount`; by default the noise model the file records, the
    /// likelihood it was meta-trained with), `process_noise` (per-step
    /// growth of each parameter's variance, as a fraction of its prior
    /// variance), `noise_shape` (`"fitted"`, the model's state-dependent
    /// noise when it records one, `"none"`: Σ_ε at every state, or a dict
    /// like `Estimator.noise_shape`'s: that table), `physical_floor`
    /// (`"fitted"`, the model's systematic error of m_p and l when it
    /// records one, `"none"`: the belief's spread alone, or a pair
    /// `(f_m, f_l)`: see `Estimator.physical_floor`) and
    /// `kernels` (`"auto"`, the fastest this CPU supports, or
    /// one of `physalpaca.kernel_paths()`; the paths differ by rounding).
    ///
    /// A force-space name (`ForceSpaceEstimator.pretrained_names()`:
    /// `"force-physics"`, `"force-learned"`) gives a `ForceSpaceEstimator`
    /// with the same options (but `noise_shape` and `physical_floor`): its observation is two
    /// rows of inverse dynamics, not the state increment, so it is its own
    /// class, with the same `update`, `run`, `predict` and read-outs.
    #[staticmethod]
    #[pyo3(signature = (name, **options))]
    fn pretrained(py: Python<'_>, name: &str, options: Option<&Bound<'_, PyDict>>) -> PyResult<Py<PyAny>> {
        if crate::force::is_force_name(name) {
            return Ok(Py::new(py, crate::force::ForceSpaceEstimator::by_name(name, options)?)?.into_any());
        }
        Ok(Py::new(py, Self::wrap(pretrained_held(name, options), Source::Builtin(name.to_string()))?)?.into_any())
    }

    /// A model from a weights file (docs/weights.md); anything that does not
    /// match the contract raises `WeightsError`. Options as `pretrained`.
    #[staticmethod]
    #[pyo3(signature = (path, **options))]
    fn from_file(path: std::path::PathBuf, options: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let refused = |e: weights::LoadError| crate::errors::WeightsError::new_err(e.to_string());
        // Read once: the model, and the bytes its pickle carries.
        let bytes = weights::read_file(&path).map_err(refused)?;
        let model = weights::from_bytes(&bytes).map_err(refused)?;
        let options = Options::from_kwargs(options)?;
        let source = Source::File(std::sync::Arc::new(bytes));
        Self::wrap(with_bound(options.max_hypotheses, Trained { model, options: &options }), source)
    }

    /// The Bayesian form of `nominal-ls`: the nominal physics block alone
    /// (`Phi = Phi_nom`, `b = phi_nom`, `theta = [m_p, m_p*l]`) with a prior
    /// and a stated Gaussian noise model, so that it can run with change
    /// detection and forgetting like the trained variants. Defaults: the
    /// prior of the training ranges and the nominal model's measured
    /// residual covariance (`physalpaca_train.nominal_noise`);
    /// `Estimator.pretrained("nominal-ls", ...)` is this with every default.
    /// Options as `pretrained`.
    #[staticmethod]
    #[pyo3(signature = (*, prior_mean=None, prior_cov=None, noise_cov=None,
                        cart_mass=1.0, gravity=9.81, l_est=1.0, dt=0.05, **options))]
    fn nominal(
        prior_mean: Option<Arr<'_>>,
        prior_cov: Option<Arr<'_>>,
        noise_cov: Option<Arr<'_>>,
        cart_mass: f64,
        gravity: f64,
        l_est: f64,
        dt: f64,
        options: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let options = Options::from_kwargs(options)?;
        let model = nominal::NominalModel::new(cart_mass, gravity, l_est, dt).py()?;
        let (m0, c0) = NominalEstimator::<f64>::standard_prior().py()?;
        let mean = match prior_mean {
            Some(a) => Vector2::from_column_slice(&read(&a, "prior_mean", &[Some(2)])?.1),
            None => m0,
        };
        let cov = match prior_cov {
            Some(a) => Matrix2::from_iterator(read_matrix(&a, "prior_cov", 2, 2)?.iter().copied()),
            None => c0,
        };
        let noise = match noise_cov {
            Some(a) => Matrix4::from_iterator(read_matrix(&a, "noise_cov", 4, 4)?.iter().copied()),
            None => NominalEstimator::<f64>::default_noise_cov(),
        };
        let recipe = Nominal { model, prior: (mean, cov), noise, options: &options };
        Self::wrap(with_bound(options.max_hypotheses, recipe), Source::Nominal([cart_mass, gravity, l_est, dt]))
    }

    /// Names `Estimator.pretrained` accepts: the shipped models and
    /// `"nominal-ls"` (the nominal block alone, `Estimator.nominal`).
    #[staticmethod]
    fn pretrained_names() -> Vec<&'static str> {
        let mut names = weights::BUILTIN.to_vec();
        names.push(NOMINAL_NAME);
        names
    }

    /// Absorbs the transition `state —force→ next_state`; returns the
    /// prediction made before it and the estimates after it. On error
    /// nothing changes.
    fn update(&mut self, py: Python<'_>, state: Arr<'_>, force: f64, next_state: Arr<'_>) -> PyResult<Update> {
        let (s, f, n) = transition(&state, force, &next_state)?;
        let out = step(&mut *self.inner, &s, f, &n).py()?;
        Ok(Update {
            pred_mean: to_py1(py, out.step.prediction.mean.as_slice()).unbind(),
            pred_cov: out.step.prediction.cov.to_pyarray(py).unbind(),
            pred_lo: to_py1(py, &out.interval.map(|r| r.0)).unbind(),
            pred_hi: to_py1(py, &out.interval.map(|r| r.1)).unbind(),
            log_likelihood: out.step.log_likelihood,
            params_mean: to_py1(py, &out.mean).unbind(),
            params_median: to_py1(py, &out.median).unbind(),
            params_std: to_py1(py, &out.std).unbind(),
            params_lo: to_py1(py, &out.lo).unbind(),
            params_hi: to_py1(py, &out.hi).unbind(),
            change_prob: out.step.change_prob,
            run_length: out.step.run_length,
            change_detected: out.step.change_detected,
            noise_scale: out.step.noise_scale,
            dof: out.step.dof,
        })
    }

    /// The predictive `(mean (4,), cov (4, 4))` of the increment at `state`,
    /// `force`.
    fn predict<'py>(&self, py: Python<'py>, state: Arr<'py>, force: f64) -> PyResult<VectorMatrix<'py>> {
        let s = vec4(&state, "state")?;
        let p = self.est().predict(&s, force).py()?;
        Ok((to_py1(py, p.mean.as_slice()), p.cov.to_pyarray(py)))
    }

    /// Runs over a trajectory `states (T+1, 4)`, `forces (T,)` from the
    /// current belief; returns a dict of `pred_mean (T, 4)`, `pred_cov
    /// (T, 4, 4)`, `pred_lo (T, 4)`, `pred_hi (T, 4)` (each component's
    /// 90% interval under the prediction: the run-length mixture's own 5%
    /// and 95% quantiles, narrower than `pred_mean ± 1.645·sqrt(pred_cov)`
    /// where improbable hypotheses predict far off), `log_likelihood (T,)`, `params_mean (T, 2)`,
    /// `params_median (T, 2)` (the belief's own medians, inside the
    /// intervals, where the mean can be pulled out of them by improbable
    /// hypotheses), `params_std (T, 2)`, `params_lo (T, 2)`, `params_hi
    /// (T, 2)` (the 90% intervals), `change_prob (T,)`, `run_length (T,)`, `change_detected
    /// (T,)`, `noise_scale (T,)`, `dof (T,)`. The estimator continues from
    /// the run's end. On error nothing changes.
    fn run<'py>(&mut self, py: Python<'py>, states: Arr<'py>, forces: Arr<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (s, f, t) = read_run(&states, &forces)?;
        let mut work = self.inner.clone_box();
        let out = run_task(&mut *work, &s, &f).map_err(|(k, e)| at_step(py, None, k, e))?;
        self.inner = work;
        out.into_dict(py, &[t])
    }

    /// Runs N independent tasks at once, in parallel on all cores with the
    /// GIL released: task `i` is `states[i] (T+1, 4)`, `forces[i] (T,)`, each
    /// from the current belief on its own copy of the estimator, which
    /// itself does not change. Returns the keys of `run`, stacked over the
    /// tasks: `pred_mean (N, T, 4)`, `params_mean (N, T, 2)`, and so on;
    /// each task's numbers are exactly those of `run` on it alone. An error
    /// names the first refused task and step, and nothing is returned.
    fn run_batch<'py>(&self, py: Python<'py>, states: Arr<'py>, forces: Arr<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (s, f, n, t) = read_batch(&states, &forces)?;
        let runs = run_tasks(py, &self.inner, (&s, &f, n, t), |e, s, f| run_task(&mut **e, s, f))?;
        py.detach(|| RunOut::concat(&runs)).into_dict(py, &[n, t])
    }

    /// `(Phi (4, N), b (4,))`: the model's features at `state`, `force`.
    fn features<'py>(&self, py: Python<'py>, state: Arr<'py>, force: f64) -> PyResult<MatrixVector<'py>> {
        let s = vec4(&state, "state")?;
        let p = self.dim;
        let mut phi = vec![0.0; 4 * p];
        let b = self.est().features_into(&s, force, &mut phi).py()?;
        Ok((to_py2(py, &phi, 4, p), to_py1(py, b.as_slice())))
    }

    /// The prior `(mean (N,), cov (N, N))` of θ.
    fn prior<'py>(&self, py: Python<'py>) -> VectorMatrix<'py> {
        let p = self.dim;
        (to_py1(py, self.est().prior_mean()), to_py2(py, self.est().prior_cov(), p, p))
    }

    /// The current belief `(mean (N,), cov (N, N))` of θ: the posterior, or
    /// with change detection its moment-matched mixture over run lengths.
    fn posterior<'py>(&self, py: Python<'py>) -> PyResult<VectorMatrix<'py>> {
        let p = self.dim;
        let (mut mean, mut cov) = (vec![0.0; p], vec![0.0; p * p]);
        self.est().posterior_into(&mut mean, &mut cov).py()?;
        Ok((to_py1(py, &mean), to_py2(py, &cov, p, p)))
    }

    /// Returns to the prior.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Replaces the belief by `theta ~ N(mean (N,), cov (N, N))`, e.g. the
    /// `posterior()` of a previous run: one hypothesis, the noise-scale
    /// statistics at their prior; the count and settings are kept. On error
    /// nothing changes.
    fn set_posterior(&mut self, mean: Arr<'_>, cov: Arr<'_>) -> PyResult<()> {
        let p = self.dim;
        let (_, m) = read(&mean, "mean", &[Some(p)])?;
        let c = read_matrix(&cov, "cov", p, p)?;
        self.inner.set_posterior(&m, c.as_slice()).py()
    }

    /// The whole belief as bytes: every hypothesis, the noise-scale
    /// statistics, the settings and the counters, with a header that ties
    /// it to this model and a checksum (not the weights; `docs/state.md`).
    fn state_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let mut buf = vec![0u8; self.est().state_len()];
        let n = self.est().save_state(&mut buf).py()?;
        Ok(PyBytes::new(py, &buf[..n]))
    }

    /// Restores a belief `state_bytes()` wrote, on an estimator of the same
    /// model and `max_hypotheses`. A corrupt or truncated state, or one of
    /// another model, version or size, raises `StateError`, and then nothing
    /// changes.
    fn restore_state(&mut self, state: &[u8]) -> PyResult<()> {
        self.inner.restore_state(state).py()
    }

    /// The estimator a pickle holds: built again from its source (a shipped
    /// model's name, a weights file's bytes or the nominal model's
    /// constants), then restored from `state`.
    #[staticmethod]
    #[pyo3(signature = (tag, payload, max_hypotheses, state, noise_shape = None, physical_floor = None))]
    fn _from_pickle(
        tag: &str,
        payload: &Bound<'_, PyAny>,
        max_hypotheses: usize,
        state: &[u8],
        noise_shape: Option<&Bound<'_, PyAny>>,
        physical_floor: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let source = Source::from_args(tag, payload)?;
        let mut est = Self::wrap(source.build(max_hypotheses), source)?;
        est.restore_state(state)?;
        ShapeChoice::from_py(noise_shape)?.apply(&mut *est.inner)?;
        FloorChoice::from_py(physical_floor)?.apply(&mut *est.inner)?;
        Ok(est)
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let this = slf.borrow();
        let (tag, payload) = this.source.args(py)?;
        // The shape in use: its table, or "none" (a pickle without it takes the fitted one).
        let shape = match this.est().noise_shape() {
            Some(s) => shape_dict(py, &s)?.into_any(),
            None => "none".into_pyobject(py)?.into_any(),
        };
        // Likewise the floor: its pair, or "none".
        let floor = match this.est().physical_floor() {
            Some(f) => f.relative_std.to_vec().into_pyobject(py)?.into_any(),
            None => "none".into_pyobject(py)?.into_any(),
        };
        let args = (tag, payload, this.max_hypotheses, this.state_bytes(py)?, shape, floor).into_pyobject(py)?;
        Ok((slf.get_type().getattr("_from_pickle")?, args))
    }

    fn __copy__(&self) -> Self {
        self.clone()
    }

    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.clone()
    }

    /// The kernels the step runs on: `"portable"`, `"avx2"` or `"avx512"`
    /// (option `kernels`; by default the fastest this CPU supports). The
    /// paths differ by rounding only. A pickle does not carry it: the
    /// unpickled estimator runs on the fastest path of the machine that
    /// loads it.
    #[getter]
    fn kernels(&self) -> &'static str {
        self.est().kernel_path().name()
    }

    /// The state-dependent noise the step uses (docs/design.md, "Noise
    /// shape"): `{"knots": [8 |ω| in rad/s], "log_gain": 4 rows of 8}`, the
    /// noise covariance at pole speed ω being `D Σ_ε D` with
    /// `D = diag(√g_i(|ω|))`; `None` when the noise is Σ_ε at every state
    /// (option `noise_shape="none"`, or a model without a fitted shape).
    #[getter]
    fn noise_shape<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.est().noise_shape().map(|s| shape_dict(py, &s)).transpose()
    }

    /// The systematic error the physical read-out adds to the belief's
    /// spread (docs/design.md, "Physical read-out"): `(f_m, f_l)`, relative
    /// standard deviations of m_p and l added in quadrature to `params_std`
    /// and to each side of the 90% interval; `None` when the read-out is the
    /// belief's alone (option `physical_floor="none"`, or a model without a
    /// fitted floor).
    #[getter]
    fn physical_floor(&self) -> Option<(f64, f64)> {
        self.est().physical_floor().map(|f| (f.relative_std[0], f.relative_std[1]))
    }

    /// Σ_ε (4, 4).
    #[getter]
    fn noise_cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        self.est().noise_cov().to_pyarray(py)
    }
    /// The observation-noise model: `"known"` (the model's Σ_ε),
    /// `"scaled"` (an unknown scale, Student-t predictive) or `"plugin"`
    /// (the same scale plugged into the θ update).
    #[getter]
    fn noise(&self) -> &'static str {
        match self.est().noise_model() {
            NoiseModel::Known => "known",
            NoiseModel::Scaled { .. } => "scaled",
            NoiseModel::PlugIn { .. } => "plugin",
        }
    }
    /// Transitions absorbed since the prior.
    #[getter]
    fn count(&self) -> u64 {
        self.est().count()
    }
    /// The model's metadata (docs/weights.md) as a dict.
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let mut text = String::new();
        self.est()
            .write_metadata(&mut text)
            .map_err(|_| crate::errors::NumericalError::new_err("metadata could not be written"))?;
        py.import("json")?.call_method1("loads", (text,))
    }

    fn __repr__(&self) -> String {
        format!(
            "Estimator(variant={:?}, dim={}, max_hypotheses={}, count={})",
            self.variant,
            self.dim,
            self.max_hypotheses,
            self.count()
        )
    }
}
