//! Python bindings of the physalpaca core: conversion of numpy arrays to
//! and from the core's types, shape checks that name the argument, and one
//! mapping of core errors to Python exceptions. No math lives here.
#![allow(non_snake_case)]
// pyo3's macros expand to code these pedantic lints do not like.
#![allow(clippy::needless_pass_by_value, clippy::unused_self, clippy::too_many_arguments)]

use nalgebra::{Matrix4, SMatrix, Vector4};
use numpy::{AllowTypeChange, PyArray1, PyArray2, PyArrayLikeDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use physalpaca::State;
use physalpaca::dynamics as dyn_;
use physalpaca::estimator;
use physalpaca::excitation::Rng;
use physalpaca::lsq;
use physalpaca::nominal;
use physalpaca::nominal_estimator;
use physalpaca::posterior::DynPosterior;
use physalpaca::weights;

create_exception!(physalpaca, PhysalpacaError, PyValueError, "Base class of every error physalpaca raises.");
create_exception!(
    physalpaca,
    InvalidInputError,
    PhysalpacaError,
    "An argument was refused: wrong shape, non-finite or non-physical."
);
create_exception!(
    physalpaca,
    NumericalError,
    PhysalpacaError,
    "A computation failed on finite input (divergence, overflow, loss of definiteness)."
);
create_exception!(
    physalpaca,
    InsufficientDataError,
    PhysalpacaError,
    "The observations so far do not determine the estimate."
);

create_exception!(
    physalpaca,
    WeightsError,
    PhysalpacaError,
    "A weights file or model was refused (see docs/weights.md)."
);

/// Maps a core error to the exception hierarchy, with the core's message
/// (which names the argument).
fn py_err(e: physalpaca::Error) -> PyErr {
    use physalpaca::Error as E;
    let msg = e.to_string();
    match e {
        E::NumericalFailure { .. } => NumericalError::new_err(msg),
        E::NotPositiveDefinite { matrix } if matrix == "innovation covariance" || matrix == "predictive covariance" => {
            NumericalError::new_err(msg)
        }
        E::InsufficientExcitation => InsufficientDataError::new_err(msg),
        _ => InvalidInputError::new_err(msg),
    }
}

/// `.py()?` on a core result.
trait IntoPyResult<T> {
    fn py(self) -> PyResult<T>;
}

impl<T> IntoPyResult<T> for physalpaca::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(py_err)
    }
}

type Arr<'py> = PyArrayLikeDyn<'py, f64, AllowTypeChange>;

fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!("({})", shape.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")),
    }
}

fn shape_error(argument: &str, expected: &str, got: &[usize]) -> PyErr {
    InvalidInputError::new_err(format!("`{argument}` must have shape {expected}, got {}", shape_str(got)))
}

/// The entries of `a` in row-major order, after checking its shape.
/// `expected` holds `None` for a free dimension.
fn read(a: &Arr<'_>, argument: &str, expected: &[Option<usize>]) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let shape = a.shape().to_vec();
    let ok = shape.len() == expected.len() && shape.iter().zip(expected).all(|(s, e)| e.is_none_or(|e| e == *s));
    if !ok {
        let exp: Vec<String> = expected.iter().map(|e| e.map_or_else(|| "n".to_string(), |e| e.to_string())).collect();
        let exp = if exp.len() == 1 { format!("({},)", exp[0]) } else { format!("({})", exp.join(", ")) };
        return Err(shape_error(argument, &exp, &shape));
    }
    Ok((shape, a.as_array().iter().copied().collect()))
}

fn finite(values: &[f64], argument: &str) -> PyResult<()> {
    if values.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(InvalidInputError::new_err(format!("`{argument}` must be finite (got NaN or infinity)")))
    }
}

fn vec4(a: &Arr<'_>, argument: &str) -> PyResult<Vector4<f64>> {
    let (_, v) = read(a, argument, &[Some(4)])?;
    Ok(Vector4::from_column_slice(&v))
}

fn to_py1<'py>(py: Python<'py>, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v)
}

/// A nalgebra matrix as a row-major numpy array.
fn to_py2<'py, const R: usize, const C: usize>(py: Python<'py>, m: &SMatrix<f64, R, C>) -> Bound<'py, PyArray2<f64>> {
    let rows: Vec<Vec<f64>> = (0..R).map(|i| (0..C).map(|j| m[(i, j)]).collect()).collect();
    PyArray2::from_vec2(py, &rows).expect("rows of equal length")
}

/// A column-major `n × n` slice as a row-major numpy array.
fn square_to_py<'py>(py: Python<'py>, cm: &[f64], n: usize) -> Bound<'py, PyArray2<f64>> {
    let rows: Vec<Vec<f64>> = (0..n).map(|i| (0..n).map(|j| cm[i + n * j]).collect()).collect();
    PyArray2::from_vec2(py, &rows).expect("rows of equal length")
}

fn substeps(n: i64) -> PyResult<u32> {
    u32::try_from(n)
        .ok()
        .filter(|&n| n >= 1)
        .ok_or_else(|| InvalidInputError::new_err(format!("`substeps` must be an integer >= 1, got {n}")))
}

fn cart_pole(
    pole_mass: f64,
    pole_length: f64,
    cart_mass: f64,
    gravity: f64,
    cart_friction: f64,
    pivot_damping: f64,
    dt: f64,
    substeps: u32,
) -> physalpaca::Result<dyn_::CartPole<f64>> {
    let p = dyn_::CartPoleParams::new(pole_mass, pole_length)?
        .with_cart_mass(cart_mass)?
        .with_gravity(gravity)?
        .with_damping(cart_friction, pivot_damping)?;
    dyn_::CartPole::new(p, dt, substeps)
}

/// The true cart-pole (DESIGN §1), integrated by RK4 with `substeps`
/// sub-steps per `dt`. State `[x, v, θ, ω]`, θ = 0 hanging down.
#[pyclass(module = "physalpaca", frozen)]
struct CartPole {
    inner: dyn_::CartPole<f64>,
}

#[pymethods]
impl CartPole {
    #[new]
    #[pyo3(signature = (pole_mass, pole_length, cart_mass=1.0, gravity=9.81, cart_friction=0.0, pivot_damping=0.0, dt=0.05, substeps=1))]
    fn new(
        pole_mass: f64,
        pole_length: f64,
        cart_mass: f64,
        gravity: f64,
        cart_friction: f64,
        pivot_damping: f64,
        dt: f64,
        substeps: i64,
    ) -> PyResult<Self> {
        let inner = cart_pole(
            pole_mass,
            pole_length,
            cart_mass,
            gravity,
            cart_friction,
            pivot_damping,
            dt,
            self::substeps(substeps)?,
        )
        .py()?;
        Ok(Self { inner })
    }

    /// The state after one step `dt` under the constant `force`.
    fn step<'py>(&self, py: Python<'py>, state: Arr<'py>, force: f64) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let s = vec4(&state, "state")?;
        let next = self.inner.step(&s, force).py()?;
        Ok(to_py1(py, next.as_slice()))
    }

    /// The states `(T+1, 4)` from `state0` under `forces (T,)`.
    fn rollout<'py>(&self, py: Python<'py>, state0: Arr<'py>, forces: Arr<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let s0 = vec4(&state0, "state0")?;
        let (_, f) = read(&forces, "forces", &[None])?;
        let mut out = vec![State::zeros(); f.len() + 1];
        self.inner.rollout(&s0, &f, &mut out).py()?;
        let rows: Vec<Vec<f64>> = out.iter().map(|s| s.as_slice().to_vec()).collect();
        Ok(PyArray2::from_vec2(py, &rows).expect("rows of equal length"))
    }

    /// Total mechanical energy (J) of `state`.
    fn energy(&self, state: Arr<'_>) -> PyResult<f64> {
        let s = vec4(&state, "state")?;
        finite(s.as_slice(), "state")?;
        Ok(self.inner.params().energy(&s))
    }

    #[getter]
    fn pole_mass(&self) -> f64 {
        self.inner.params().pole_mass()
    }
    #[getter]
    fn pole_length(&self) -> f64 {
        self.inner.params().pole_length()
    }
    #[getter]
    fn cart_mass(&self) -> f64 {
        self.inner.params().cart_mass()
    }
    #[getter]
    fn gravity(&self) -> f64 {
        self.inner.params().gravity()
    }
    #[getter]
    fn cart_friction(&self) -> f64 {
        self.inner.params().cart_friction()
    }
    #[getter]
    fn pivot_damping(&self) -> f64 {
        self.inner.params().pivot_damping()
    }
    #[getter]
    fn dt(&self) -> f64 {
        self.inner.dt()
    }
    #[getter]
    fn substeps(&self) -> u32 {
        self.inner.substeps()
    }

    fn __repr__(&self) -> String {
        let p = self.inner.params();
        format!(
            "CartPole(pole_mass={:?}, pole_length={:?}, cart_mass={:?}, gravity={:?}, cart_friction={:?}, pivot_damping={:?}, dt={:?}, substeps={})",
            p.pole_mass(),
            p.pole_length(),
            p.cart_mass(),
            p.gravity(),
            p.cart_friction(),
            p.pivot_damping(),
            self.inner.dt(),
            self.inner.substeps()
        )
    }
}

/// Independent noise stream of trajectory `i` for `seed`.
fn trajectory_rng(seed: u64, i: usize) -> Rng {
    let base = Rng::new(seed).next_u64();
    Rng::new(base ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03))
}

/// Simulates N cart-poles at once: `(N, T+1, 4)` states from `states0 (N, 4)`
/// under `forces (N, T)`, with `params` `(N, 2)` `[m_p, l]` or `(N, 4)`
/// `[m_p, l, b_c, b_p]`. Releases the interpreter lock while it runs.
#[pyfunction]
#[pyo3(signature = (params, states0, forces, *, dt=0.05, substeps=1, cart_mass=1.0, gravity=9.81, noise_std=0.0, seed=0))]
fn simulate_batch<'py>(
    py: Python<'py>,
    params: Arr<'py>,
    states0: Arr<'py>,
    forces: Arr<'py>,
    dt: f64,
    substeps: i64,
    cart_mass: f64,
    gravity: f64,
    noise_std: f64,
    seed: u64,
) -> PyResult<Bound<'py, numpy::PyArray3<f64>>> {
    let substeps = self::substeps(substeps)?;
    let pshape = params.shape().to_vec();
    if !(pshape.len() == 2 && (pshape[1] == 2 || pshape[1] == 4)) {
        return Err(shape_error("params", "(N, 2) or (N, 4)", &pshape));
    }
    let n = pshape[0];
    let (_, p) = read(&params, "params", &[Some(n), Some(pshape[1])])?;
    let (_, s0) = read(&states0, "states0", &[Some(n), Some(4)])?;
    let fshape = forces.shape().to_vec();
    let (_, f) = read(&forces, "forces", &[Some(n), None])?;
    let t = fshape[1];
    finite(&p, "params")?;
    finite(&s0, "states0")?;
    finite(&f, "forces")?;
    if !(noise_std.is_finite() && noise_std >= 0.0) {
        return Err(InvalidInputError::new_err(format!("`noise_std` must be finite and >= 0, got {noise_std}")));
    }
    let cols = pshape[1];
    let sims = (0..n)
        .map(|i| {
            let row = &p[i * cols..(i + 1) * cols];
            let (b_c, b_p) = if cols == 4 { (row[2], row[3]) } else { (0.0, 0.0) };
            cart_pole(row[0], row[1], cart_mass, gravity, b_c, b_p, dt, substeps)
                .map_err(|e| InvalidInputError::new_err(format!("params[{i}]: {e}")))
        })
        .collect::<PyResult<Vec<_>>>()?;
    let out = py.detach(|| -> Result<Vec<f64>, (usize, usize, physalpaca::Error)> {
        let mut out = vec![0.0; n * (t + 1) * 4];
        for (i, sim) in sims.iter().enumerate() {
            let traj = &mut out[i * (t + 1) * 4..(i + 1) * (t + 1) * 4];
            let mut s = State::from_column_slice(&s0[i * 4..i * 4 + 4]);
            traj[..4].copy_from_slice(s.as_slice());
            for k in 0..t {
                s = sim.step(&s, f[i * t + k]).map_err(|e| (i, k, e))?;
                traj[(k + 1) * 4..(k + 2) * 4].copy_from_slice(s.as_slice());
            }
            if noise_std > 0.0 {
                let mut rng = trajectory_rng(seed, i);
                for x in traj.iter_mut() {
                    *x += noise_std * rng.normal();
                }
            }
        }
        Ok(out)
    });
    let out = out.map_err(|(i, k, e)| NumericalError::new_err(format!("trajectory {i}, step {k}: {e}")))?;
    PyArray1::from_vec(py, out).reshape([n, t + 1, 4])
}

/// The nominal affine model (DESIGN §2): features `Phi (4, 2)`, `phi (4,)`
/// with `y ≈ Phi @ [m_p, m_p·l] + phi`.
#[pyclass(module = "physalpaca", frozen)]
struct NominalModel {
    inner: nominal::NominalModel<f64>,
}

#[pymethods]
impl NominalModel {
    #[new]
    #[pyo3(signature = (cart_mass=1.0, gravity=9.81, l_est=1.0, dt=0.05))]
    fn new(cart_mass: f64, gravity: f64, l_est: f64, dt: f64) -> PyResult<Self> {
        Ok(Self { inner: nominal::NominalModel::new(cart_mass, gravity, l_est, dt).py()? })
    }

    /// `(Phi (4, 2), phi (4,))` at `state` and `force`.
    #[allow(clippy::type_complexity)]
    fn features<'py>(
        &self,
        py: Python<'py>,
        state: Arr<'py>,
        force: f64,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
        let s = vec4(&state, "state")?;
        let (a, b) = self.inner.features(&s, force).py()?;
        Ok((to_py2(py, &a), to_py1(py, b.as_slice())))
    }

    #[getter]
    fn cart_mass(&self) -> f64 {
        self.inner.cart_mass()
    }
    #[getter]
    fn gravity(&self) -> f64 {
        self.inner.gravity()
    }
    #[getter]
    fn l_est(&self) -> f64 {
        self.inner.l_est()
    }
    #[getter]
    fn dt(&self) -> f64 {
        self.inner.dt()
    }
}

/// Reads one transition.
fn transition(state: &Arr<'_>, force: f64, next_state: &Arr<'_>) -> PyResult<(Vector4<f64>, f64, Vector4<f64>)> {
    Ok((vec4(state, "state")?, force, vec4(next_state, "next_state")?))
}

/// `nominal-ls`: the report's least squares on the nominal model (eq. 4).
#[pyclass(module = "physalpaca")]
struct NominalLeastSquares {
    inner: lsq::NominalLeastSquares<f64>,
}

#[pymethods]
impl NominalLeastSquares {
    #[new]
    #[pyo3(signature = (cart_mass=1.0, gravity=9.81, l_est=1.0, dt=0.05))]
    fn new(cart_mass: f64, gravity: f64, l_est: f64, dt: f64) -> PyResult<Self> {
        Ok(Self {
            inner: lsq::NominalLeastSquares::new(nominal::NominalModel::new(cart_mass, gravity, l_est, dt).py()?),
        })
    }

    /// Absorbs the transition `state —force→ next_state`.
    fn update(&mut self, state: Arr<'_>, force: f64, next_state: Arr<'_>) -> PyResult<()> {
        let (s, f, n) = transition(&state, force, &next_state)?;
        self.inner.update(&s, f, &n).py()
    }

    /// The fitted `[m_p, m_p·l]`.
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
}

/// `inverse-ls`: exact inverse-dynamics least squares (DESIGN §2).
#[pyclass(module = "physalpaca")]
struct InverseLeastSquares {
    inner: lsq::InverseLeastSquares<f64>,
}

#[pymethods]
impl InverseLeastSquares {
    #[new]
    #[pyo3(signature = (cart_mass=1.0, gravity=9.81, dt=0.05))]
    fn new(cart_mass: f64, gravity: f64, dt: f64) -> PyResult<Self> {
        Ok(Self { inner: lsq::InverseLeastSquares::new(cart_mass, gravity, dt).py()? })
    }

    /// Absorbs the transition `state —force→ next_state`.
    fn update(&mut self, state: Arr<'_>, force: f64, next_state: Arr<'_>) -> PyResult<()> {
        let (s, f, n) = transition(&state, force, &next_state)?;
        self.inner.update(&s, f, &n).py()
    }

    /// The cart equation's fit of `[m_p, m_p·l]`.
    fn theta<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(to_py1(py, self.inner.theta_cart().py()?.as_slice()))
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
}

/// Bayesian linear regression `y = Phi θ + b + ε` over θ ∈ R^P (DESIGN §3–4).
#[pyclass(module = "physalpaca")]
struct Posterior {
    inner: DynPosterior<f64>,
}

impl Posterior {
    /// `(Phi column-major, b)` after checking shapes against P.
    fn features(&self, phi: &Arr<'_>, b: &Arr<'_>) -> PyResult<(Vec<f64>, Vector4<f64>)> {
        let p = self.inner.dim();
        let (_, rm) = read(phi, "Phi", &[Some(4), Some(p)])?;
        let cm: Vec<f64> = (0..4 * p).map(|idx| rm[(idx % 4) * p + idx / 4]).collect();
        Ok((cm, vec4(b, "b")?))
    }
}

#[pymethods]
impl Posterior {
    #[new]
    #[pyo3(signature = (prior_mean, prior_cov, noise_cov, forgetting=1.0))]
    fn new(prior_mean: Arr<'_>, prior_cov: Arr<'_>, noise_cov: Arr<'_>, forgetting: f64) -> PyResult<Self> {
        let (_, mu) = read(&prior_mean, "prior_mean", &[None])?;
        let p = mu.len();
        let (_, cov) = read(&prior_cov, "prior_cov", &[Some(p), Some(p)])?;
        let (_, noise) = read(&noise_cov, "noise_cov", &[Some(4), Some(4)])?;
        // Row-major in, column-major to the core (a transpose of a symmetric
        // matrix, so the core's symmetry check still sees what was passed).
        let cov_cm: Vec<f64> = (0..p * p).map(|idx| cov[(idx % p) * p + idx / p]).collect();
        let mut inner = DynPosterior::new(&mu, &cov_cm, Matrix4::from_row_slice(&noise)).py()?;
        inner.set_forgetting(forgetting).py()?;
        Ok(Self { inner })
    }

    /// Absorbs `y (4,)` at features `Phi (4, P)`, `b (4,)`; returns the log
    /// density of `y` under the prediction made before the update.
    fn update(&mut self, Phi: Arr<'_>, b: Arr<'_>, y: Arr<'_>) -> PyResult<f64> {
        let (phi, b) = self.features(&Phi, &b)?;
        let y = vec4(&y, "y")?;
        Ok(self.inner.update(&phi, &b, &y).py()?.log_likelihood)
    }

    /// The predictive `(mean (4,), cov (4, 4))` of the next observation.
    #[allow(clippy::type_complexity)]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        Phi: Arr<'py>,
        b: Arr<'py>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>)> {
        let (phi, b) = self.features(&Phi, &b)?;
        let pred = self.inner.predict(&phi, &b).py()?;
        Ok((to_py1(py, pred.mean.as_slice()), to_py2(py, &pred.cov)))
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

    #[getter]
    fn mean<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_py1(py, self.inner.mean())
    }
    #[getter]
    fn cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        square_to_py(py, self.inner.cov(), self.inner.dim())
    }
    #[getter]
    fn prior_mean<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        to_py1(py, self.inner.prior_mean())
    }
    #[getter]
    fn prior_cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        square_to_py(py, self.inner.prior_cov(), self.inner.dim())
    }
    #[getter]
    fn noise_cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        to_py2(py, self.inner.noise_cov())
    }
    #[getter]
    fn forgetting(&self) -> f64 {
        self.inner.forgetting()
    }
    #[getter]
    fn count(&self) -> u64 {
        self.inner.count()
    }
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    fn __repr__(&self) -> String {
        format!(
            "Posterior(dim={}, count={}, forgetting={:?})",
            self.inner.dim(),
            self.inner.count(),
            self.inner.forgetting()
        )
    }
}

type Est<const K: usize> = estimator::Estimator<f64, Vec<f32>, String, K>;
type NomEst<const K: usize> = nominal_estimator::NominalEstimator<f64, K>;

/// The estimator of a trained model (`K*`) or of the nominal block alone
/// (`N*`, `nominal-ls`), with one of the offered hypothesis bounds K.
#[derive(Clone)]
enum AnyEstimator {
    K1(Box<Est<1>>),
    K4(Box<Est<4>>),
    K16(Box<Est<16>>),
    K32(Box<Est<32>>),
    N1(Box<NomEst<1>>),
    N4(Box<NomEst<4>>),
    N16(Box<NomEst<16>>),
    N32(Box<NomEst<32>>),
}

/// The hypothesis bounds compiled into the wheel.
const MAX_HYPOTHESES: [usize; 4] = [1, 4, 16, 32];

/// The refusal of a hypothesis bound that is not compiled in.
fn unknown_bound(k: usize) -> PyErr {
    InvalidInputError::new_err(format!("`max_hypotheses` must be one of {MAX_HYPOTHESES:?} (compiled bounds), got {k}"))
}

/// The name under which the nominal block alone is offered.
const NOMINAL_NAME: &str = "nominal-ls";

/// Calls the same method on whichever estimator is inside; both kinds
/// share the method names.
macro_rules! on_est {
    ($e:expr, $x:ident => $body:expr) => {
        match $e {
            AnyEstimator::K1($x) => $body,
            AnyEstimator::K4($x) => $body,
            AnyEstimator::K16($x) => $body,
            AnyEstimator::K32($x) => $body,
            AnyEstimator::N1($x) => $body,
            AnyEstimator::N4($x) => $body,
            AnyEstimator::N16($x) => $body,
            AnyEstimator::N32($x) => $body,
        }
    };
}

/// What differs between the two kinds of estimator.
trait Kind {
    /// `([m_p, l], [std m_p, std l])`; NaN where there is no physical block
    /// or the read-out is undefined (m_p = 0 exactly).
    fn physical_pair(&self) -> ([f64; 2], [f64; 2]);
    /// The variant's name.
    fn name(&self) -> &'static str;
    /// The metadata as JSON text.
    fn metadata_json(&self) -> String;
}

fn pair(p: physalpaca::Result<physalpaca::physical::PhysicalEstimate<f64>>) -> ([f64; 2], [f64; 2]) {
    match p {
        Ok(p) => ([p.pole_mass, p.pole_length], [p.pole_mass_std, p.pole_length_std]),
        Err(_) => ([f64::NAN; 2], [f64::NAN; 2]),
    }
}

impl<const K: usize> Kind for Est<K> {
    fn physical_pair(&self) -> ([f64; 2], [f64; 2]) {
        self.physical().map_or(([f64::NAN; 2], [f64::NAN; 2]), pair)
    }
    fn name(&self) -> &'static str {
        self.variant().name()
    }
    fn metadata_json(&self) -> String {
        self.model().metadata.clone()
    }
}

impl<const K: usize> Kind for NomEst<K> {
    fn physical_pair(&self) -> ([f64; 2], [f64; 2]) {
        pair(self.physical())
    }
    fn name(&self) -> &'static str {
        NOMINAL_NAME
    }
    fn metadata_json(&self) -> String {
        let m = self.nominal();
        format!(
            r#"{{"variant": "{NOMINAL_NAME}", "dt": {:?}, "m_c": {:?}, "g": {:?}, "l_est": {:?}, "noise": "stated: full 4 x 4 covariance of the nominal model's residual (NOMINAL_NOISE_COV by default)", "prior": "N(prior_mean, prior_cov) of [m_p, m_p*l] (the training ranges by default)"}}"#,
            m.dt(),
            m.cart_mass(),
            m.gravity(),
            m.l_est()
        )
    }
}

/// What `Estimator.update` returns: the prediction of the transition made
/// before observing it, and the estimates after it.
#[pyclass(module = "physalpaca", frozen, get_all)]
struct Update {
    /// Predictive mean (4,) of the increment `next_state - state`.
    pred_mean: Py<PyArray1<f64>>,
    /// Predictive covariance (4, 4).
    pred_cov: Py<PyArray2<f64>>,
    /// Log density of the observed increment under the prediction.
    log_likelihood: f64,
    /// `[m_p, l]` after the update (NaN for variants without a physical block).
    params_mean: Py<PyArray1<f64>>,
    /// Delta-method standard deviations of `[m_p, l]` (NaN likewise).
    params_std: Py<PyArray1<f64>>,
    /// `P(run length <= window)`: a change within the last `window` steps.
    change_prob: f64,
    /// The most probable run length (steps since the last change).
    run_length: u64,
    /// `change_prob > threshold`.
    change_detected: bool,
}

#[pymethods]
impl Update {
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
    step: estimator::Step<f64>,
    mean: [f64; 2],
    std: [f64; 2],
}

impl AnyEstimator {
    fn build(
        model: weights::Model<Vec<f32>, String>,
        max_hypotheses: usize,
        config: physalpaca::changepoint::ChangeConfig<f64>,
        forgetting: f64,
    ) -> PyResult<Self> {
        fn make<const K: usize>(
            model: weights::Model<Vec<f32>, String>,
            config: physalpaca::changepoint::ChangeConfig<f64>,
            forgetting: f64,
        ) -> PyResult<Box<Est<K>>> {
            let mut e = Box::new(Est::<K>::with_change_detection(model, config).map_err(|e| match e {
                physalpaca::Error::InvalidArgument { argument: "hazard" | "threshold", .. } => py_err(e),
                _ => WeightsError::new_err(format!("weights refused: {e}")),
            })?);
            e.set_forgetting(forgetting).py()?;
            Ok(e)
        }
        Ok(match max_hypotheses {
            1 => Self::K1(make(model, config, forgetting)?),
            4 => Self::K4(make(model, config, forgetting)?),
            16 => Self::K16(make(model, config, forgetting)?),
            32 => Self::K32(make(model, config, forgetting)?),
            k => return Err(unknown_bound(k)),
        })
    }

    fn nominal(
        model: nominal::NominalModel<f64>,
        prior: (nalgebra::Vector2<f64>, nalgebra::Matrix2<f64>),
        noise: Matrix4<f64>,
        max_hypotheses: usize,
        config: physalpaca::changepoint::ChangeConfig<f64>,
        forgetting: f64,
    ) -> PyResult<Self> {
        fn one<const K: usize>(
            model: nominal::NominalModel<f64>,
            prior: (nalgebra::Vector2<f64>, nalgebra::Matrix2<f64>),
            noise: Matrix4<f64>,
            config: physalpaca::changepoint::ChangeConfig<f64>,
            forgetting: f64,
        ) -> PyResult<Box<NomEst<K>>> {
            let mut e = Box::new(NomEst::<K>::new(model, prior.0, prior.1, noise, config).py()?);
            e.set_forgetting(forgetting).py()?;
            Ok(e)
        }
        Ok(match max_hypotheses {
            1 => Self::N1(one(model, prior, noise, config, forgetting)?),
            4 => Self::N4(one(model, prior, noise, config, forgetting)?),
            16 => Self::N16(one(model, prior, noise, config, forgetting)?),
            32 => Self::N32(one(model, prior, noise, config, forgetting)?),
            k => return Err(unknown_bound(k)),
        })
    }

    fn max_hypotheses(&self) -> usize {
        match self {
            Self::K1(_) | Self::N1(_) => 1,
            Self::K4(_) | Self::N4(_) => 4,
            Self::K16(_) | Self::N16(_) => 16,
            Self::K32(_) | Self::N32(_) => 32,
        }
    }

    fn step(&mut self, s: &Vector4<f64>, f: f64, n: &Vector4<f64>) -> physalpaca::Result<StepOut> {
        on_est!(self, e => {
            let step = e.update(s, f, n)?;
            let (mean, std) = e.physical_pair();
            Ok(StepOut { step, mean, std })
        })
    }
}

/// The online estimator of a trained model: network features, nominal
/// model and posterior for one variant, one Bayesian update per transition,
/// optionally with change detection over at most `max_hypotheses` run
/// lengths, or with a forgetting factor.
#[pyclass(module = "physalpaca")]
struct Estimator {
    inner: AnyEstimator,
}

fn change_config(hazard: f64, window: i64, threshold: f64) -> PyResult<physalpaca::changepoint::ChangeConfig<f64>> {
    let window = u64::try_from(window)
        .map_err(|_| InvalidInputError::new_err(format!("`window` must be a non-negative integer, got {window}")))?;
    Ok(physalpaca::changepoint::ChangeConfig { hazard, window, threshold })
}

#[pymethods]
impl Estimator {
    /// A shipped model by name (`Estimator.pretrained_names()`).
    #[staticmethod]
    #[pyo3(signature = (name, *, max_hypotheses=1, hazard=0.01, window=3, threshold=0.9, forgetting=1.0))]
    fn pretrained(
        name: &str,
        max_hypotheses: usize,
        hazard: f64,
        window: i64,
        threshold: f64,
        forgetting: f64,
    ) -> PyResult<Self> {
        let config = change_config(hazard, window, threshold)?;
        if name == NOMINAL_NAME {
            let prior = NomEst::<1>::standard_prior().py()?;
            let (model, noise) = (nominal::NominalModel::standard(), NomEst::<1>::default_noise_cov());
            return Ok(Self { inner: AnyEstimator::nominal(model, prior, noise, max_hypotheses, config, forgetting)? });
        }
        let model = weights::builtin(name).ok_or_else(|| {
            InvalidInputError::new_err(format!("`name` must be one of {:?}, got {name:?}", Self::pretrained_names()))
        })?;
        Ok(Self { inner: AnyEstimator::build(model.to_owned_model(), max_hypotheses, config, forgetting)? })
    }

    /// A model from a weights file (docs/weights.md); anything that does not
    /// match the contract raises `WeightsError`.
    #[staticmethod]
    #[pyo3(signature = (path, *, max_hypotheses=1, hazard=0.01, window=3, threshold=0.9, forgetting=1.0))]
    fn from_file(
        path: std::path::PathBuf,
        max_hypotheses: usize,
        hazard: f64,
        window: i64,
        threshold: f64,
        forgetting: f64,
    ) -> PyResult<Self> {
        let model = weights::from_file(&path).map_err(|e| WeightsError::new_err(e.to_string()))?;
        let config = change_config(hazard, window, threshold)?;
        Ok(Self { inner: AnyEstimator::build(model, max_hypotheses, config, forgetting)? })
    }

    /// The Bayesian form of `nominal-ls`: the nominal physics block alone
    /// (`Phi = Phi_nom`, `b = phi_nom`, `theta = [m_p, m_p*l]`) with a prior
    /// and a stated Gaussian noise model, so that it can run with change
    /// detection and forgetting like the trained variants. Defaults: the
    /// prior of the training ranges and the nominal model's measured
    /// residual covariance (`physalpaca_train.nominal_noise`);
    /// `Estimator.pretrained("nominal-ls", ...)` is this with every default.
    #[staticmethod]
    #[pyo3(signature = (*, max_hypotheses=1, hazard=0.01, window=3, threshold=0.9, forgetting=1.0,
                        prior_mean=None, prior_cov=None, noise_cov=None,
                        cart_mass=1.0, gravity=9.81, l_est=1.0, dt=0.05))]
    fn nominal(
        max_hypotheses: usize,
        hazard: f64,
        window: i64,
        threshold: f64,
        forgetting: f64,
        prior_mean: Option<Arr<'_>>,
        prior_cov: Option<Arr<'_>>,
        noise_cov: Option<Arr<'_>>,
        cart_mass: f64,
        gravity: f64,
        l_est: f64,
        dt: f64,
    ) -> PyResult<Self> {
        let config = change_config(hazard, window, threshold)?;
        let model = nominal::NominalModel::new(cart_mass, gravity, l_est, dt).py()?;
        let (m0, c0) = NomEst::<1>::standard_prior().py()?;
        let mean = match prior_mean {
            Some(a) => {
                let (_, v) = read(&a, "prior_mean", &[Some(2)])?;
                nalgebra::Vector2::new(v[0], v[1])
            }
            None => m0,
        };
        let cov = match prior_cov {
            Some(a) => nalgebra::Matrix2::from_row_slice(&read(&a, "prior_cov", &[Some(2), Some(2)])?.1),
            None => c0,
        };
        let noise = match noise_cov {
            Some(a) => Matrix4::from_row_slice(&read(&a, "noise_cov", &[Some(4), Some(4)])?.1),
            None => NomEst::<1>::default_noise_cov(),
        };
        Ok(Self { inner: AnyEstimator::nominal(model, (mean, cov), noise, max_hypotheses, config, forgetting)? })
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
        let out = self.inner.step(&s, f, &n).py()?;
        Ok(Update {
            pred_mean: to_py1(py, out.step.prediction.mean.as_slice()).unbind(),
            pred_cov: to_py2(py, &out.step.prediction.cov).unbind(),
            log_likelihood: out.step.log_likelihood,
            params_mean: to_py1(py, &out.mean).unbind(),
            params_std: to_py1(py, &out.std).unbind(),
            change_prob: out.step.change_prob,
            run_length: out.step.run_length,
            change_detected: out.step.change_detected,
        })
    }

    /// The predictive `(mean (4,), cov (4, 4))` of the increment at `state`,
    /// `force`.
    #[allow(clippy::type_complexity)]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        state: Arr<'py>,
        force: f64,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>)> {
        let s = vec4(&state, "state")?;
        let p = on_est!(&self.inner, e => e.predict(&s, force)).py()?;
        Ok((to_py1(py, p.mean.as_slice()), to_py2(py, &p.cov)))
    }

    /// Runs over a trajectory `states (T+1, 4)`, `forces (T,)` from the
    /// current belief; returns a dict of `pred_mean (T, 4)`, `pred_cov
    /// (T, 4, 4)`, `log_likelihood (T,)`, `params_mean (T, 2)`,
    /// `params_std (T, 2)`, `change_prob (T,)`, `run_length (T,)`,
    /// `change_detected (T,)`. On error nothing changes.
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        states: Arr<'py>,
        forces: Arr<'py>,
    ) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let sshape = states.shape().to_vec();
        let (_, f) = read(&forces, "forces", &[None])?;
        let t = f.len();
        let (_, s) = read(&states, "states", &[Some(t + 1), Some(4)]).map_err(|_| {
            shape_error("states", &format!("(T+1, 4) = ({}, 4) for forces of length {t}", t + 1), &sshape)
        })?;
        let mut work = self.inner.clone();
        let mut pm = Vec::with_capacity(4 * t);
        let mut pc = Vec::with_capacity(16 * t);
        let mut ll = Vec::with_capacity(t);
        let mut mm = Vec::with_capacity(2 * t);
        let mut ms = Vec::with_capacity(2 * t);
        let mut cp = Vec::with_capacity(t);
        let mut rl = Vec::with_capacity(t);
        let mut cd = Vec::with_capacity(t);
        for k in 0..t {
            let a = State::from_column_slice(&s[4 * k..4 * k + 4]);
            let b = State::from_column_slice(&s[4 * k + 4..4 * k + 8]);
            let out = work
                .step(&a, f[k], &b)
                .map_err(py_err)
                .map_err(|e| PyErr::from_type(e.get_type(py), format!("step {k}: {}", e.value(py))))?;
            pm.extend_from_slice(out.step.prediction.mean.as_slice());
            for i in 0..4 {
                for j in 0..4 {
                    pc.push(out.step.prediction.cov[(i, j)]);
                }
            }
            ll.push(out.step.log_likelihood);
            mm.extend_from_slice(&out.mean);
            ms.extend_from_slice(&out.std);
            cp.push(out.step.change_prob);
            rl.push(out.step.run_length);
            cd.push(out.step.change_detected);
        }
        self.inner = work;
        let d = pyo3::types::PyDict::new(py);
        d.set_item("pred_mean", PyArray1::from_vec(py, pm).reshape([t, 4])?)?;
        d.set_item("pred_cov", PyArray1::from_vec(py, pc).reshape([t, 4, 4])?)?;
        d.set_item("log_likelihood", PyArray1::from_vec(py, ll))?;
        d.set_item("params_mean", PyArray1::from_vec(py, mm).reshape([t, 2])?)?;
        d.set_item("params_std", PyArray1::from_vec(py, ms).reshape([t, 2])?)?;
        d.set_item("change_prob", PyArray1::from_vec(py, cp))?;
        d.set_item("run_length", PyArray1::from_vec(py, rl))?;
        d.set_item("change_detected", PyArray1::from_vec(py, cd))?;
        Ok(d)
    }

    /// `(Phi (4, P), b (4,))`: the model's features at `state`, `force`.
    #[allow(clippy::type_complexity)]
    fn features<'py>(
        &self,
        py: Python<'py>,
        state: Arr<'py>,
        force: f64,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
        let s = vec4(&state, "state")?;
        let p = self.dim();
        let mut phi = vec![0.0; 4 * p];
        let b = on_est!(&self.inner, e => e.features_into(&s, force, &mut phi)).py()?;
        let rows: Vec<Vec<f64>> = (0..4).map(|i| (0..p).map(|j| phi[i + 4 * j]).collect()).collect();
        Ok((PyArray2::from_vec2(py, &rows).expect("rows of equal length"), to_py1(py, b.as_slice())))
    }

    /// The prior `(mean (P,), cov (P, P))` of θ.
    #[allow(clippy::type_complexity)]
    fn prior<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>) {
        let p = self.dim();
        on_est!(&self.inner, e => (to_py1(py, e.prior_mean()), square_to_py(py, e.prior_cov(), p)))
    }

    /// The current belief `(mean (P,), cov (P, P))` of θ: the posterior, or
    /// with change detection its moment-matched mixture over run lengths.
    #[allow(clippy::type_complexity)]
    fn posterior<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>)> {
        let p = self.dim();
        let (mut mean, mut cov) = (vec![0.0; p], vec![0.0; p * p]);
        on_est!(&self.inner, e => e.posterior_into(&mut mean, &mut cov)).py()?;
        Ok((to_py1(py, &mean), square_to_py(py, &cov, p)))
    }

    /// Returns to the prior.
    fn reset(&mut self) {
        on_est!(&mut self.inner, e => e.reset());
    }

    /// Σ_ε (4, 4).
    #[getter]
    fn noise_cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        on_est!(&self.inner, e => to_py2(py, e.noise_cov()))
    }
    /// The variant's name.
    #[getter]
    fn variant(&self) -> &'static str {
        on_est!(&self.inner, e => e.name())
    }
    /// The step (s) the model was trained at.
    #[getter]
    fn dt(&self) -> f64 {
        on_est!(&self.inner, e => e.dt())
    }
    /// The number of regression parameters P.
    #[getter]
    fn dim(&self) -> usize {
        on_est!(&self.inner, e => e.dim())
    }
    /// Transitions absorbed since the prior.
    #[getter]
    fn count(&self) -> u64 {
        on_est!(&self.inner, e => e.count())
    }
    /// The bound K on run-length hypotheses (1: no change detection).
    #[getter]
    fn max_hypotheses(&self) -> usize {
        self.inner.max_hypotheses()
    }
    /// The model's metadata (docs/weights.md) as a dict.
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = on_est!(&self.inner, e => e.metadata_json());
        py.import("json")?.call_method1("loads", (text,))
    }

    fn __repr__(&self) -> String {
        format!(
            "Estimator(variant={:?}, dim={}, max_hypotheses={}, count={})",
            self.variant(),
            self.dim(),
            self.max_hypotheses(),
            self.count()
        )
    }
}

/// The compiled extension; `physalpaca/__init__.py` re-exports it.
#[pymodule]
mod _core {
    #[pymodule_export]
    use super::{
        CartPole, Estimator, InverseLeastSquares, NominalLeastSquares, NominalModel, Posterior, Update, simulate_batch,
    };

    use pyo3::prelude::*;

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        let py = m.py();
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        m.add("PhysalpacaError", py.get_type::<super::PhysalpacaError>())?;
        m.add("InvalidInputError", py.get_type::<super::InvalidInputError>())?;
        m.add("NumericalError", py.get_type::<super::NumericalError>())?;
        m.add("InsufficientDataError", py.get_type::<super::InsufficientDataError>())?;
        m.add("WeightsError", py.get_type::<super::WeightsError>())?;
        Ok(())
    }
}
