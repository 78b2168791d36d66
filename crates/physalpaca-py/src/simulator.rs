//! The plant: the true cart-pole simulator (single steps, rollouts, and
//! batches with the interpreter lock released) and the nominal model.

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods, ToPyArray};
use pyo3::prelude::*;
use pyo3::types::PyTuple;

use physalpaca::State;
use physalpaca::dynamics as dyn_;
use physalpaca::excitation::Rng;
use physalpaca::nominal;

use crate::convert::{Arr, MatrixVector, finite, read, shape_error, to_py1, vec4};
use crate::errors::{IntoPyResult, InvalidInputError, NumericalError};

pub fn substeps(n: i64) -> PyResult<u32> {
    u32::try_from(n)
        .ok()
        .filter(|&n| n >= 1)
        .ok_or_else(|| InvalidInputError::new_err(format!("`substeps` must be an integer >= 1, got {n}")))
}

/// A plant from `[m_p, l, b_c, b_p, μ]` and the shared settings.
fn cart_pole(
    pole: [f64; 5],
    cart_mass: f64,
    gravity: f64,
    dt: f64,
    substeps: u32,
) -> physalpaca::Result<dyn_::CartPole<f64>> {
    let [pole_mass, pole_length, cart_friction, pivot_damping, coulomb] = pole;
    let p = dyn_::CartPoleParams::new(pole_mass, pole_length)?
        .with_cart_mass(cart_mass)?
        .with_gravity(gravity)?
        .with_damping(cart_friction, pivot_damping)?
        .with_coulomb_friction(coulomb)?;
    dyn_::CartPole::new(p, dt, substeps)
}

/// The true cart-pole (`docs/design.md#true-dynamics`), integrated by RK4 with `substeps`
/// sub-steps per `dt`. State `[x, v, θ, ω]`, θ = 0 hanging down.
#[pyclass(module = "physalpaca", frozen)]
pub struct CartPole {
    inner: dyn_::CartPole<f64>,
    /// Pole mass m_p (kg).
    #[pyo3(get)]
    pole_mass: f64,
    /// Pole length l (m).
    #[pyo3(get)]
    pole_length: f64,
    /// Cart mass m_c (kg).
    #[pyo3(get)]
    cart_mass: f64,
    /// Gravity g (m/s²).
    #[pyo3(get)]
    gravity: f64,
    /// Viscous cart friction b_c (N·s/m).
    #[pyo3(get)]
    cart_friction: f64,
    /// Pivot damping b_p (N·m·s/rad).
    #[pyo3(get)]
    pivot_damping: f64,
    /// Coulomb cart friction μ (N), smoothed as μ·tanh(v / 0.01 m/s).
    #[pyo3(get)]
    coulomb_friction: f64,
    /// Step (s).
    #[pyo3(get)]
    dt: f64,
    /// RK4 sub-steps per step.
    #[pyo3(get)]
    substeps: u32,
}

impl CartPole {
    /// The Python object of an accepted plant, its read-only attributes
    /// taken from it.
    fn wrap(inner: dyn_::CartPole<f64>) -> Self {
        let p = *inner.params();
        Self {
            pole_mass: p.pole_mass(),
            pole_length: p.pole_length(),
            cart_mass: p.cart_mass(),
            gravity: p.gravity(),
            cart_friction: p.cart_friction(),
            pivot_damping: p.pivot_damping(),
            coulomb_friction: p.coulomb_friction(),
            dt: inner.dt(),
            substeps: inner.substeps(),
            inner,
        }
    }
}

#[pymethods]
impl CartPole {
    #[new]
    #[pyo3(signature = (pole_mass, pole_length, cart_mass=1.0, gravity=9.81, cart_friction=0.0, pivot_damping=0.0, dt=0.05, substeps=1, coulomb_friction=0.0))]
    fn new(
        pole_mass: f64,
        pole_length: f64,
        cart_mass: f64,
        gravity: f64,
        cart_friction: f64,
        pivot_damping: f64,
        dt: f64,
        substeps: i64,
        coulomb_friction: f64,
    ) -> PyResult<Self> {
        let pole = [pole_mass, pole_length, cart_friction, pivot_damping, coulomb_friction];
        let inner = cart_pole(pole, cart_mass, gravity, dt, self::substeps(substeps)?).py()?;
        Ok(Self::wrap(inner))
    }

    /// Pickling and copying: the constructor's arguments (the plant has no
    /// other state).
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let c = slf.get();
        let args = (
            c.pole_mass,
            c.pole_length,
            c.cart_mass,
            c.gravity,
            c.cart_friction,
            c.pivot_damping,
            c.dt,
            c.substeps,
            c.coulomb_friction,
        );
        (slf.get_type(), args).into_pyobject(slf.py())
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
        let flat: Vec<f64> = out.iter().flat_map(|s| s.iter().copied()).collect();
        PyArray1::from_vec(py, flat).reshape([out.len(), 4])
    }

    /// Total mechanical energy (J) of `state`.
    fn energy(&self, state: Arr<'_>) -> PyResult<f64> {
        let s = vec4(&state, "state")?;
        finite(s.as_slice(), "state")?;
        Ok(self.inner.params().energy(&s))
    }

    fn __repr__(&self) -> String {
        format!(
            "CartPole(pole_mass={:?}, pole_length={:?}, cart_mass={:?}, gravity={:?}, cart_friction={:?}, pivot_damping={:?}, dt={:?}, substeps={}, coulomb_friction={:?})",
            self.pole_mass,
            self.pole_length,
            self.cart_mass,
            self.gravity,
            self.cart_friction,
            self.pivot_damping,
            self.dt,
            self.substeps,
            self.coulomb_friction
        )
    }
}

/// Independent noise stream of trajectory `i` for `seed`.
fn trajectory_rng(seed: u64, i: usize) -> Rng {
    let base = Rng::new(seed).next_u64();
    Rng::new(base ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03))
}

/// Simulates N cart-poles at once: `(N, T+1, 4)` states from `states0 (N, 4)`
/// under `forces (N, T)`, with `params` `(N, 2)` `[m_p, l]`, `(N, 4)`
/// `[m_p, l, b_c, b_p]` or `(N, 6)` `[m_p, l, b_c, b_p, μ, τ]`: Coulomb cart
/// friction μ (N) and a first-order actuator lag τ (s) between the force
/// given and the force applied (`physalpaca::dynamics::LaggedActuator`, at
/// rest at the start). Releases the interpreter lock while it runs.
#[pyfunction]
#[pyo3(signature = (params, states0, forces, *, dt=0.05, substeps=1, cart_mass=1.0, gravity=9.81, noise_std=0.0, seed=0))]
pub fn simulate_batch<'py>(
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
    if !(pshape.len() == 2 && matches!(pshape[1], 2 | 4 | 6)) {
        return Err(shape_error("params", "(N, 2), (N, 4) or (N, 6)", &pshape));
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
            let mut pole = [0.0; 6];
            pole[..cols].copy_from_slice(&p[i * cols..(i + 1) * cols]);
            let sim = cart_pole([pole[0], pole[1], pole[2], pole[3], pole[4]], cart_mass, gravity, dt, substeps);
            let motor = dyn_::LaggedActuator::new(pole[5]);
            sim.and_then(|sim| Ok((sim, motor?))).map_err(|e| InvalidInputError::new_err(format!("params[{i}]: {e}")))
        })
        .collect::<PyResult<Vec<_>>>()?;
    let out = py.detach(|| -> Result<Vec<f64>, (usize, usize, physalpaca::Error)> {
        let mut out = vec![0.0; n * (t + 1) * 4];
        for (i, (sim, motor)) in sims.iter().enumerate() {
            let traj = &mut out[i * (t + 1) * 4..(i + 1) * (t + 1) * 4];
            let mut s = State::from_column_slice(&s0[i * 4..i * 4 + 4]);
            let mut motor = *motor;
            traj[..4].copy_from_slice(s.as_slice());
            for k in 0..t {
                s = motor.step(sim, &s, f[i * t + k]).map_err(|e| (i, k, e))?;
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

/// The nominal affine model (`docs/design.md#2-nominal-model-and-baselines`): features `Phi (4, 2)`, `phi (4,)`
/// with `y ≈ Phi @ [m_p, m_p·l] + phi`.
#[pyclass(module = "physalpaca", frozen)]
pub struct NominalModel {
    inner: nominal::NominalModel<f64>,
    /// Cart mass m_c (kg).
    #[pyo3(get)]
    cart_mass: f64,
    /// Gravity g (m/s²).
    #[pyo3(get)]
    gravity: f64,
    /// The fixed length guess l_est (m).
    #[pyo3(get)]
    l_est: f64,
    /// Step (s).
    #[pyo3(get)]
    dt: f64,
}

#[pymethods]
impl NominalModel {
    #[new]
    #[pyo3(signature = (cart_mass=1.0, gravity=9.81, l_est=1.0, dt=0.05))]
    fn new(cart_mass: f64, gravity: f64, l_est: f64, dt: f64) -> PyResult<Self> {
        let inner = nominal::NominalModel::new(cart_mass, gravity, l_est, dt).py()?;
        Ok(Self { cart_mass: inner.cart_mass(), gravity: inner.gravity(), l_est: inner.l_est(), dt: inner.dt(), inner })
    }

    /// Pickling and copying: the constructor's arguments.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let m = slf.get();
        (slf.get_type(), (m.cart_mass, m.gravity, m.l_est, m.dt)).into_pyobject(slf.py())
    }

    /// `(Phi (4, 2), phi (4,))` at `state` and `force`.
    fn features<'py>(&self, py: Python<'py>, state: Arr<'py>, force: f64) -> PyResult<MatrixVector<'py>> {
        let s = vec4(&state, "state")?;
        let (a, b) = self.inner.features(&s, force).py()?;
        Ok((a.to_pyarray(py), to_py1(py, b.as_slice())))
    }
}
