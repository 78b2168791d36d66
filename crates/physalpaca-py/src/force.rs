//! `ForceSpaceEstimator`: the core's force-space physics block
//! (`physalpaca::force_space`) behind one object-safe trait, so that the
//! compiled bounds K = 1, 4, 16, 32 are one Python class. Its observation is
//! the two force-space rows of a transition, not the state increment, so it
//! is its own class: it has no `predict(state, force)` (the rows need the
//! next state) and no network features.

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};

use physalpaca::PretrainedForce;
use physalpaca::changepoint::Step;
use physalpaca::force_basis::{
    BUILTIN_BASES, DEFAULT_LEARNED_PROCESS_NOISE, ForceBasis, LearnedForceEstimator as Learned,
};
use physalpaca::force_space::{
    DEFAULT_PROCESS_NOISE, FORCE_HAZARD, ForceEstimator, ForceSpaceEstimator as Core, PHYSICS_NAME, PoleRow, Smoothing,
};
use physalpaca::nominal::NominalModel;
use physalpaca::posterior::NoiseModel;
use physalpaca::{Result, State};

use crate::convert::{
    Arr, VectorMatrix, at_step, read_batch, read_run, run_out, run_tasks, to_py1, to_py2, transition,
};
use crate::errors::{IntoPyResult, InvalidInputError};
use crate::estimator::{MAX_HYPOTHESES, Options};

/// A force-space estimator at any compiled bound K: the core's
/// [`ForceEstimator`] plus what Python adds (cloning, the saved state).
pub(crate) trait Held: ForceEstimator<f64> + Send + Sync {
    fn clone_box(&self) -> Box<dyn Held>;
    fn state(&self) -> Result<Vec<u8>>;
    fn restored(&self, bytes: &[u8]) -> Result<Box<dyn Held>>;
}

/// The `[m_p, l]` mean, std, interval ends, `[b_c, b_p]` and the `[m_p, l]`
/// median of a read-out (NaN where there is none yet).
fn readout(e: &dyn Held) -> [[f64; 2]; 6] {
    let nan = [f64::NAN; 2];
    let mut out = [nan; 6];
    if let Ok(p) = e.physical() {
        let (m, l) = (p.pole_mass_interval, p.pole_length_interval);
        out[..4].copy_from_slice(&[
            [p.pole_mass, p.pole_length],
            [p.pole_mass_std, p.pole_length_std],
            [m.0, l.0],
            [m.1, l.1],
        ]);
        out[5] = [p.pole_mass_median, p.pole_length_median];
    }
    if let Ok(f) = e.friction() {
        out[4] = [f.cart_friction, f.pivot_damping];
    }
    out
}

impl<const K: usize> Held for Learned<f64, K> {
    fn clone_box(&self) -> Box<dyn Held> {
        Box::new(self.clone())
    }
    fn state(&self) -> Result<Vec<u8>> {
        Err(physalpaca::Error::State(physalpaca::StateError::Unsupported))
    }
    fn restored(&self, _bytes: &[u8]) -> Result<Box<dyn Held>> {
        Err(physalpaca::Error::State(physalpaca::StateError::Unsupported))
    }
}

impl<const K: usize> Held for Core<f64, K> {
    fn clone_box(&self) -> Box<dyn Held> {
        Box::new(self.clone())
    }
    fn state(&self) -> Result<Vec<u8>> {
        let mut buf = vec![0u8; self.state_len()];
        let n = self.save_state(&mut buf)?;
        buf.truncate(n);
        Ok(buf)
    }
    fn restored(&self, bytes: &[u8]) -> Result<Box<dyn Held>> {
        Ok(Box::new(Core::<f64, K>::from_state(bytes)?))
    }
}

impl Clone for Box<dyn Held> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

/// `basis` as a shipped basis' name, if it is one (a name wins over a path).
fn builtin(p: &std::path::Path) -> Option<&str> {
    p.to_str().filter(|n| BUILTIN_BASES.iter().any(|(b, _)| b == n))
}

/// The estimator at bound `K` with the options applied, with the learned
/// `basis` if one is given.
fn build<const K: usize>(
    model: NominalModel<f64>,
    choices: Choices,
    o: &Options,
    basis: Option<ForceBasis>,
) -> PyResult<Box<dyn Held>> {
    o.config.check().py()?;
    if let Some(basis) = basis {
        let mut e = Learned::<f64, K>::new(model, basis, o.config).py()?;
        configure(&mut e, choices, o)?;
        return Ok(Box::new(e));
    }
    let (mean, cov) = Core::<f64, K>::standard_prior().py()?;
    let noise = Core::<f64, K>::standard().py()?.belief().prior().noise_cov().to_owned();
    let mut e = Core::<f64, K>::new(model, mean, cov, noise, o.config).py()?;
    configure(&mut e, choices, o)?;
    Ok(Box::new(e))
}

/// The filter, the pole row and whether the process noise is in the
/// scale's units, each where given (else the estimator's own default).
type Choices = (Option<Smoothing>, Option<PoleRow>, Option<bool>);

/// The options of either force-space estimator: `choices`, the noise
/// model, forgetting, process noise and kernel path.
fn configure(e: &mut dyn ForceEstimator<f64>, choices: Choices, o: &Options) -> PyResult<()> {
    let (smoothing, pole_row, q_scaled) = choices;
    if let Some(smoothing) = smoothing {
        e.set_smoothing(smoothing);
    }
    if let Some(form) = pole_row {
        e.set_pole_row(form);
    }
    if let Some(scaled) = q_scaled {
        e.set_process_noise_scaled(scaled);
    }
    e.set_noise_model(o.noise.unwrap_or_else(NoiseModel::scaled)).py()?;
    e.set_forgetting(o.forgetting).py()?;
    e.set_process_noise(o.process_noise).py()?;
    e.set_kernel_path(o.kernels).py()?;
    Ok(())
}

run_out! {
    ForceRunOut;
    observed: f64 => "observed" [2];
    residual: f64 => "residual" [2];
    pred_state: f64 => "pred_state" [4];
    pred_state_cov: f64 => "pred_state_cov" [4, 4];
    pred_mean: f64 => "pred_mean" [2];
    pred_cov: f64 => "pred_cov" [2, 2];
    pred_lo: f64 => "pred_lo" [2];
    pred_hi: f64 => "pred_hi" [2];
    log_likelihood: f64 => "log_likelihood" [];
    mean: f64 => "params_mean" [2];
    median: f64 => "params_median" [2];
    std: f64 => "params_std" [2];
    lo: f64 => "params_lo" [2];
    hi: f64 => "params_hi" [2];
    friction: f64 => "friction" [2];
    change_prob: f64 => "change_prob" [];
    run_length: u64 => "run_length" [];
    change_detected: bool => "change_detected" [];
    noise_scale: f64 => "noise_scale" [];
    dof: f64 => "dof" [];
}

impl ForceRunOut {
    fn push(
        &mut self,
        step: &Step<f64, 2>,
        interval: Option<[(f64, f64); 2]>,
        r: &[[f64; 2]; 6],
        observed: [f64; 2],
        state: &(State<f64>, nalgebra::Matrix4<f64>),
    ) {
        self.observed.extend_from_slice(&observed);
        self.residual.extend(observed.iter().zip(step.prediction.mean.iter()).map(|(y, m)| y - m));
        self.pred_state.extend_from_slice(state.0.as_slice());
        self.pred_state_cov.extend(state.1.transpose().iter().copied());
        self.pred_mean.extend_from_slice(step.prediction.mean.as_slice());
        self.pred_cov.extend(step.prediction.cov.transpose().iter().copied());
        let interval = interval.unwrap_or([(f64::NAN, f64::NAN); 2]);
        self.pred_lo.extend(interval.iter().map(|r| r.0));
        self.pred_hi.extend(interval.iter().map(|r| r.1));
        self.log_likelihood.push(step.log_likelihood);
        self.mean.extend_from_slice(&r[0]);
        self.median.extend_from_slice(&r[5]);
        self.std.extend_from_slice(&r[1]);
        self.lo.extend_from_slice(&r[2]);
        self.hi.extend_from_slice(&r[3]);
        self.friction.extend_from_slice(&r[4]);
        self.change_prob.push(step.change_prob);
        self.run_length.push(step.run_length);
        self.change_detected.push(step.change_detected);
        self.noise_scale.push(step.noise_scale);
        self.dof.push(step.dof);
    }
}

/// The next-state prediction before an update, NaN where the belief names
/// no plant yet.
fn predicted(e: &dyn Held, s: &State<f64>, f: f64) -> (State<f64>, nalgebra::Matrix4<f64>) {
    e.predict(s, f).unwrap_or((State::repeat(f64::NAN), nalgebra::Matrix4::repeat(f64::NAN)))
}

/// One trajectory (`states` flat `(T+1) × 4`, `forces` `T`) through `e`;
/// the index and error of the first refused step.
fn run_task(
    e: &mut dyn Held,
    states: &[f64],
    forces: &[f64],
) -> std::result::Result<ForceRunOut, (usize, physalpaca::Error)> {
    let mut out = ForceRunOut::with_capacity(forces.len());
    for (k, &f) in forces.iter().enumerate() {
        let a = State::from_column_slice(&states[4 * k..4 * k + 4]);
        let b = State::from_column_slice(&states[4 * k + 4..4 * k + 8]);
        let predicted = predicted(e, &a, f);
        let step = e.update(&a, f, &b).map_err(|err| (k, err))?;
        out.push(&step, e.prediction_interval90(), &readout(&*e), e.observed().into(), &predicted);
    }
    Ok(out)
}

fn pole_row_name(p: PoleRow) -> &'static str {
    match p {
        PoleRow::Quadrature => "quadrature",
        PoleRow::Midpoint => "midpoint",
    }
}

fn smoothing_name(s: Smoothing) -> &'static str {
    match s {
        Smoothing::None => "none",
        Smoothing::Binomial => "binomial",
        Smoothing::Integral => "integral",
        Smoothing::Whiten => "whiten",
        Smoothing::Compensated => "compensated",
    }
}

/// The physics block in force space (`physalpaca.force_space` in the
/// core, docs/design.md "Force space"): the cart-pole's exact inverse
/// dynamics as a Bayesian regression in `theta = [m_p, m_p*l, b_c, l,
/// beta]`, `beta = b_p/(m_p*l)`, one update per transition, with change
/// detection. No network and no training: `l` is read from the pole row
/// and `m_p = (m_p*l)/l`, so mass moving with the cart does not bias it.
///
/// With `basis` (a shipped basis, `"force-learned"`, or the path of a file
/// from `physalpaca-train force-basis --export`), the rows get the learned residual-force columns of that
/// basis (`physalpaca::force_basis`, variant `"force-learned"`; its state
/// does not save). A file that is not a valid basis raises `WeightsError`.
///
/// Keywords: `smoothing` (`"compensated"`, the physics block's default:
/// the whitened rows with their errors-in-variables bias removed from the
/// mean after each update, to first order; `"whiten"`: both
/// rows whitened by the recursive generalized least squares of the sensor
/// noise propagated through them, restarted every 8 transitions;
/// `"integral"`, the cart row summed over the last 8 transitions and the
/// pole row through the causal (1,2,1)/4 errors-in-variables filter;
/// `"binomial"`, both rows through that filter, the default with a `basis`;
/// or `"none"`), `pole_row` (`"quadrature"`, the physics block's default:
/// the pole row by quadrature inside the step, or `"midpoint"`, the default
/// with a `basis`, which was trained on it), `process_noise_units`
/// (`"scale"`, the physics block's default: the random walk in the units of
/// the noise scale, so that it grows with it; or `"absolute"`, the default
/// with a `basis`), `cart_mass`, `gravity`, `dt`,
/// and the options of `Estimator.pretrained` except `noise_shape` and
/// `physical_floor`:
/// `max_hypotheses`, `hazard` (default 0.001, the core's `FORCE_HAZARD`,
/// chosen for the physics block by a stated rule; with a `basis` 0.01),
/// `window`, `threshold`, `forgetting`,
/// `noise` (default `"scaled"`), `scale_shape`, `scale_rate`,
/// `scale_discount`, `process_noise` (default 1e-10, the core's
/// `DEFAULT_PROCESS_NOISE`; with a `basis` 3e-7,
/// `DEFAULT_LEARNED_PROCESS_NOISE`), `kernels`.
#[pyclass(module = "physalpaca")]
#[derive(Clone)]
pub struct ForceSpaceEstimator {
    inner: Box<dyn Held>,
}

/// Whether `Estimator.pretrained` / `Controller.pretrained` read `name` as
/// a force-space estimator (`physalpaca::PretrainedForce::names`).
pub(crate) fn is_force_name(name: &str) -> bool {
    PretrainedForce::<f64>::names().any(|n| n == name)
}

impl ForceSpaceEstimator {
    /// The force-space estimator `name` (`"force-physics"`, or a shipped
    /// basis' name) with every default but the keyword `options`.
    pub(crate) fn by_name(name: &str, options: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        if !is_force_name(name) {
            return Err(InvalidInputError::new_err(format!(
                "`name` must be one of {:?}, got {name:?}",
                PretrainedForce::<f64>::names().collect::<Vec<_>>()
            )));
        }
        let basis = (name != PHYSICS_NAME).then(|| std::path::PathBuf::from(name));
        // The constructor's named choices may come among the options.
        let rest = options.map(PyDictMethods::copy).transpose()?;
        let take = |key: &str| -> PyResult<Option<String>> {
            let Some(rest) = rest.as_ref() else { return Ok(None) };
            let Some(value) = rest.get_item(key)? else { return Ok(None) };
            rest.del_item(key)?;
            value.extract::<String>().map(Some).map_err(|_| {
                InvalidInputError::new_err(format!(
                    "`{key}` must be a string, got {}",
                    value.repr().map_or_else(|_| "?".into(), |r| r.to_string())
                ))
            })
        };
        let (smoothing, pole_row, units) = (take("smoothing")?, take("pole_row")?, take("process_noise_units")?);
        Self::new(smoothing.as_deref(), pole_row.as_deref(), units.as_deref(), 1.0, 9.81, 0.05, basis, rest.as_ref())
    }

    /// The boxed core estimator (what a controller adapts with).
    pub(crate) fn into_held(self) -> Box<dyn Held> {
        self.inner
    }
}

#[pymethods]
impl ForceSpaceEstimator {
    #[new]
    #[pyo3(signature = (*, smoothing=None, pole_row=None, process_noise_units=None, cart_mass=1.0, gravity=9.81, dt=0.05, basis=None, **options))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        smoothing: Option<&str>,
        pole_row: Option<&str>,
        process_noise_units: Option<&str>,
        cart_mass: f64,
        gravity: f64,
        dt: f64,
        basis: Option<std::path::PathBuf>,
        options: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        for key in ["noise_shape", "physical_floor"] {
            if options.is_some_and(|o| o.contains(key).unwrap_or(false)) {
                return Err(InvalidInputError::new_err(format!(
                    "`{key}` applies to trained models (Estimator.pretrained); the force-space rows have none"
                )));
            }
        }
        let smoothing = match smoothing {
            None => None,
            Some("binomial") => Some(Smoothing::Binomial),
            Some("integral") => Some(Smoothing::Integral),
            Some("whiten") => Some(Smoothing::Whiten),
            Some("compensated") => Some(Smoothing::Compensated),
            Some("none") => Some(Smoothing::None),
            Some(other) => {
                return Err(InvalidInputError::new_err(format!(
                    "`smoothing` must be \"compensated\", \"whiten\", \"binomial\", \"integral\" or \"none\", got {other:?}"
                )));
            }
        };
        let pole_row = match pole_row {
            None => None,
            Some("quadrature") => Some(PoleRow::Quadrature),
            Some("midpoint") => Some(PoleRow::Midpoint),
            Some(other) => {
                return Err(InvalidInputError::new_err(format!(
                    "`pole_row` must be \"quadrature\" or \"midpoint\", got {other:?}"
                )));
            }
        };
        let q_scaled = match process_noise_units {
            None => None,
            Some("scale") => Some(true),
            Some("absolute") => Some(false),
            Some(other) => {
                return Err(InvalidInputError::new_err(format!(
                    "`process_noise_units` must be \"scale\" or \"absolute\", got {other:?}"
                )));
            }
        };
        let mut o = Options::from_kwargs(options)?;
        if !options.is_some_and(|o| o.contains("process_noise").unwrap_or(false)) {
            o.process_noise = if basis.is_some() { DEFAULT_LEARNED_PROCESS_NOISE } else { DEFAULT_PROCESS_NOISE };
        }
        if basis.is_none() && !options.is_some_and(|o| o.contains("hazard").unwrap_or(false)) {
            o.config.hazard = FORCE_HAZARD;
        }
        let model = NominalModel::new(cart_mass, gravity, 1.0, dt).py()?;
        let basis = basis
            .map(|path| match builtin(&path) {
                Some(name) => ForceBasis::builtin(name),
                None => ForceBasis::from_file(&path),
            })
            .transpose()
            .map_err(|e| crate::errors::WeightsError::new_err(e.to_string()))?;
        let inner = match o.max_hypotheses {
            1 => build::<1>(model, (smoothing, pole_row, q_scaled), &o, basis),
            4 => build::<4>(model, (smoothing, pole_row, q_scaled), &o, basis),
            16 => build::<16>(model, (smoothing, pole_row, q_scaled), &o, basis),
            32 => build::<32>(model, (smoothing, pole_row, q_scaled), &o, basis),
            k => Err(InvalidInputError::new_err(format!(
                "`max_hypotheses` must be one of {MAX_HYPOTHESES:?} (compiled bounds), got {k}"
            ))),
        }?;
        Ok(Self { inner })
    }

    /// Absorbs the transition `state —force→ next_state`; returns a dict of
    /// one step of `run`'s keys (arrays without the leading T). On error
    /// nothing changes.
    fn update<'py>(
        &mut self,
        py: Python<'py>,
        state: Arr<'_>,
        force: f64,
        next_state: Arr<'_>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (s, f, n) = transition(&state, force, &next_state)?;
        let mut out = ForceRunOut::with_capacity(1);
        let predicted = predicted(&*self.inner, &s, f);
        let step = self.inner.update(&s, f, &n).py()?;
        out.push(
            &step,
            self.inner.prediction_interval90(),
            &readout(&*self.inner),
            self.inner.observed().into(),
            &predicted,
        );
        let d = out.into_dict(py, &[1])?;
        // One step: drop the leading axis of length 1.
        let single = PyDict::new(py);
        for (k, v) in d.iter() {
            single.set_item(k, v.get_item(0)?)?;
        }
        Ok(single)
    }

    /// Runs over a trajectory `states (T+1, 4)`, `forces (T,)` from the
    /// current belief; returns a dict of `observed (T, 2)` (each step's
    /// force-space rows `y`, after the filter), `residual (T, 2)`
    /// (`observed − pred_mean`), `pred_state (T, 4)` and `pred_state_cov
    /// (T, 4, 4)` (the next state as `predict` gives it before the step; NaN
    /// while the belief names no plant), `pred_mean (T, 2)` and
    /// `pred_cov (T, 2, 2)` (their predictive, made before the step),
    /// `pred_lo (T, 2)`, `pred_hi (T, 2)` (each row's 90% interval under
    /// that predictive: the run-length mixture's own 5% and 95% quantiles,
    /// narrower than `pred_mean ± 1.645·sqrt(pred_cov)` where improbable
    /// hypotheses predict far off), `log_likelihood (T,)`, `params_mean (T, 2)` (`[m_p, l]`),
    /// `params_median` (the belief's own medians, inside the intervals,
    /// where the mean can be pulled out of them by improbable hypotheses),
    /// `params_std`, `params_lo`, `params_hi` (the 90% intervals),
    /// `friction (T, 2)` (`[b_c, b_p]`), `change_prob`, `run_length`,
    /// `change_detected`, `noise_scale`, `dof`. The estimator continues
    /// from the run's end. On error nothing changes.
    fn run<'py>(&mut self, py: Python<'py>, states: Arr<'py>, forces: Arr<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (s, f, t) = read_run(&states, &forces)?;
        let mut work = self.inner.clone_box();
        let out = run_task(&mut *work, &s, &f).map_err(|(k, e)| at_step(py, None, k, e))?;
        self.inner = work;
        out.into_dict(py, &[t])
    }

    /// Runs N independent tasks in parallel on all cores with the GIL
    /// released (`states (N, T+1, 4)`, `forces (N, T)`), each from the
    /// current belief on its own copy; returns `run`'s keys stacked over
    /// the tasks. The estimator itself does not change.
    fn run_batch<'py>(&self, py: Python<'py>, states: Arr<'py>, forces: Arr<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (s, f, n, t) = read_batch(&states, &forces)?;
        let runs = run_tasks(py, &self.inner, (&s, &f, n, t), |e, s, f| run_task(&mut **e, s, f))?;
        py.detach(|| ForceRunOut::concat(&runs)).into_dict(py, &[n, t])
    }

    /// The current belief `(mean (P,), cov (P, P))` of
    /// `[m_p, m_p*l, b_c, l, beta, mu_c]` (P = 6; `mu_c` the cart's Coulomb
    /// friction, N), followed by the basis weights
    /// `w` with a learned basis (P = 14) (the moment-matched mixture over
    /// run lengths; under the unknown noise scale, `E[s]*P`).
    fn posterior<'py>(&self, py: Python<'py>) -> PyResult<VectorMatrix<'py>> {
        let p = self.inner.dim();
        let (mut mean, mut cov) = (vec![0.0; p], vec![0.0; p * p]);
        self.inner.posterior_into(&mut mean, &mut cov).py()?;
        Ok((to_py1(py, &mean), to_py2(py, &cov, p, p)))
    }

    /// The next state from `state` under `force`: `(mean (4,), cov (4, 4))`,
    /// the plant at the physical block's mean integrated by RK4 (4
    /// sub-steps), and the covariance its uncertainty gives that state to
    /// first order (linearization; no sensor noise, no learned residual).
    fn predict<'py>(&self, py: Python<'py>, state: Arr<'_>, force: f64) -> PyResult<VectorMatrix<'py>> {
        let s = crate::convert::vec4(&state, "state")?;
        let (mean, cov) = self.inner.predict(&s, force).py()?;
        Ok((to_py1(py, mean.as_slice()), to_py2(py, cov.as_slice(), 4, 4)))
    }

    /// `[m_p, l]` now (NaN before the read-out is defined).
    fn estimate<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_py1(py, &readout(&*self.inner)[0])
    }

    /// `[b_c, b_p]` now: cart friction (N*s/m) and pivot damping (N*m*s/rad).
    fn friction_estimate<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_py1(py, &readout(&*self.inner)[4])
    }

    /// Returns to the prior (the filter's history restarts).
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Transitions absorbed since the prior.
    #[getter]
    fn count(&self) -> u64 {
        self.inner.count()
    }
    /// The bound K on run-length hypotheses.
    #[getter]
    fn max_hypotheses(&self) -> usize {
        self.inner.max_hypotheses()
    }
    /// `"compensated"`, `"whiten"`, `"integral"`, `"binomial"` or `"none"`.
    #[getter]
    fn smoothing(&self) -> &'static str {
        smoothing_name(self.inner.smoothing())
    }
    /// `"scale"` (the process noise in the units of the noise scale) or
    /// `"absolute"`.
    #[getter]
    fn process_noise_units(&self) -> &'static str {
        if self.inner.process_noise_scaled() { "scale" } else { "absolute" }
    }
    /// `"quadrature"` or `"midpoint"`: the form of the pole row.
    #[getter]
    fn pole_row(&self) -> &'static str {
        pole_row_name(self.inner.pole_row())
    }
    /// `"known"` or `"scaled"`.
    #[getter]
    fn noise(&self) -> &'static str {
        match self.inner.noise_model() {
            NoiseModel::Known => "known",
            NoiseModel::Scaled { .. } => "scaled",
            NoiseModel::PlugIn { .. } => "plugin",
        }
    }
    /// `"force-physics"`, or `"force-learned"` with a basis.
    #[getter]
    fn variant(&self) -> String {
        self.inner.name().to_string()
    }

    /// The whole estimator as checksummed bytes (`physalpaca::state`).
    fn state_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        Ok(PyBytes::new(py, &self.inner.state().py()?))
    }

    /// Restores what `state_bytes()` wrote on an estimator of the same
    /// `max_hypotheses`; anything else raises `StateError` and nothing
    /// changes. The kernel path is not part of the state.
    fn restore_state(&mut self, state: &[u8]) -> PyResult<()> {
        self.inner = self.inner.restored(state).py()?;
        Ok(())
    }

    /// Names `Estimator.pretrained` (and `Controller.pretrained`) read as a
    /// force-space estimator: `"force-physics"` and the shipped bases.
    #[staticmethod]
    fn pretrained_names() -> Vec<&'static str> {
        PretrainedForce::<f64>::names().collect()
    }

    /// The estimator a pickle holds.
    #[staticmethod]
    fn _from_pickle(py: Python<'_>, max_hypotheses: usize, state: &[u8]) -> PyResult<Self> {
        let kw = PyDict::new(py);
        kw.set_item("max_hypotheses", max_hypotheses)?;
        // The state carries the constants, settings and belief.
        let mut e = Self::new(None, None, None, 1.0, 9.81, 0.05, None, Some(&kw))?;
        e.restore_state(state)?;
        Ok(e)
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let this = slf.borrow();
        let args = (this.inner.max_hypotheses(), this.state_bytes(py)?).into_pyobject(py)?;
        Ok((slf.get_type().getattr("_from_pickle")?, args))
    }

    fn __copy__(&self) -> Self {
        self.clone()
    }

    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "ForceSpaceEstimator(max_hypotheses={}, smoothing={:?}, pole_row={:?}, noise={:?}, count={})",
            self.inner.max_hypotheses(),
            self.smoothing(),
            self.pole_row(),
            self.noise(),
            self.inner.count()
        )
    }
}
