//! The force-space estimator with a meta-learned residual-force basis
//! (`docs/design.md#force-space`): the physical rows of
//! [`crate::force_space`] plus [`BASIS_COLUMNS`] learned columns per row,
//!
//! ```text
//! y = H θ + Φ_net(z) w + ε,   z = [v̄, sin θ̄, cos θ̄, ω̄, F_k, F_{k−1}, F_{k−2}, F_{k−3}]
//! ```
//!
//! adapted online together (`θ` and `w` in one posterior of
//! [`LEARNED_PARAMS`] = 14 parameters). The network, the prior of `w` and
//! the rows' noise come from a [`ForceBasis`] file written by
//! `physalpaca-train force-basis --export FILE`; the physical prior is
//! [`ForceSpaceEstimator::standard_prior`](crate::force_space::ForceSpaceEstimator::standard_prior).
//! `Φ_net` goes through the same errors-in-variables filter as the rows, and
//! the force history starts at rest (zeros) after construction and after a
//! reset, as in training.
//!
//! The state of this estimator does not save (`state`): it would need the
//! basis too.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

use crate::changepoint::{ChangeConfig, RunLengthPosterior, Step};
use crate::force_space::{
    FORCE_PARAMS, FORCE_ROWS, ForceEstimator, ForceSpaceEstimator, Obs, PoleRow, RowFilter, Smoothing, absorb_rows,
    coupling_of, force_estimator_common, noise_jacobians_of,
};
use crate::lsq::check_transition;
use crate::nominal::NominalModel;
use crate::physical::{FrictionParams, PhysicalEstimate};
use crate::posterior::{NoiseModel, Posterior};
use crate::scalar::wrap_angle;
use crate::simd::KernelPath;
use crate::{Error, Real, Result, State};

/// The network's inputs: `[v̄, sin θ̄, cos θ̄, ω̄, F_k, F_{k−1}, F_{k−2}, F_{k−3}]`.
pub const BASIS_INPUTS: usize = 8;
/// Past forces among the inputs.
pub const FORCE_LAGS: usize = 3;
/// Units of each hidden layer (tanh).
pub const BASIS_HIDDEN: usize = 32;
/// Learned columns per row.
pub const BASIS_COLUMNS: usize = 8;
/// Parameters of the learned estimator: θ (6) and w (8).
pub const LEARNED_PARAMS: usize = FORCE_PARAMS + BASIS_COLUMNS;
/// The `format` the file's metadata must name.
pub const BASIS_FORMAT: &str = "physalpaca-force-basis/1";

/// The shipped bases, by name: the bytes of `weights/force/<name>.safetensors`
/// (made by the command in each file's metadata, `docs/force_basis.md`).
pub const BUILTIN_BASES: [(&str, &[u8]); 1] =
    [("force-learned", include_bytes!("../weights/force/force-learned.safetensors"))];

/// A trained residual-force basis: the network `8 → 32 → 32 → 2·8` (tanh),
/// its input standardization, the prior `N(μ_w, P_w)` of its weights (in
/// units of the noise scale) and the rows' noise variances. Plain arrays,
/// `f32` as stored; checked when read.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceBasis {
    w0: [[f32; BASIS_INPUTS]; BASIS_HIDDEN],
    b0: [f32; BASIS_HIDDEN],
    w1: [[f32; BASIS_HIDDEN]; BASIS_HIDDEN],
    b1: [f32; BASIS_HIDDEN],
    w2: [[f32; BASIS_HIDDEN]; 2 * BASIS_COLUMNS],
    b2: [f32; 2 * BASIS_COLUMNS],
    input_mean: [f32; BASIS_INPUTS],
    input_std: [f32; BASIS_INPUTS],
    prior_mean: [f32; BASIS_COLUMNS],
    prior_cov: [[f32; BASIS_COLUMNS]; BASIS_COLUMNS],
    noise_var: [f32; FORCE_ROWS],
}

/// `W x + b`, row-major `W`, in `T`.
fn dense<T: Real, const IN: usize, const OUT: usize>(w: &[[f32; IN]; OUT], b: &[f32; OUT], x: &[T; IN]) -> [T; OUT] {
    let mut out = [T::zero(); OUT];
    for (o, (row, &bias)) in out.iter_mut().zip(w.iter().zip(b.iter())) {
        let mut acc = T::lit(f64::from(bias));
        for (&wi, &xi) in row.iter().zip(x.iter()) {
            acc += T::lit(f64::from(wi)) * xi;
        }
        *o = acc;
    }
    out
}

impl ForceBasis {
    /// `Φ_net(z)` (2 × 8): the network's 16 outputs, row-major.
    pub fn features<T: Real>(&self, z: &[T; BASIS_INPUTS]) -> SMatrix<T, FORCE_ROWS, BASIS_COLUMNS> {
        let mut x = [T::zero(); BASIS_INPUTS];
        for i in 0..BASIS_INPUTS {
            x[i] = (z[i] - T::lit(f64::from(self.input_mean[i]))) / T::lit(f64::from(self.input_std[i]));
        }
        let mut h = dense(&self.w0, &self.b0, &x);
        for v in &mut h {
            *v = v.tanh();
        }
        let mut h = dense(&self.w1, &self.b1, &h);
        for v in &mut h {
            *v = v.tanh();
        }
        let out = dense(&self.w2, &self.b2, &h);
        SMatrix::from_row_slice(&out)
    }

    /// The prior of the weights `w`: mean and covariance (units of s).
    pub fn prior<T: Real>(&self) -> (SVector<T, BASIS_COLUMNS>, SMatrix<T, BASIS_COLUMNS, BASIS_COLUMNS>) {
        let mean = SVector::from_fn(|i, _| T::lit(f64::from(self.prior_mean[i])));
        let cov = SMatrix::from_fn(|i, j| T::lit(f64::from(self.prior_cov[i][j])));
        (mean, cov)
    }

    /// The raw rows' noise covariance (diagonal).
    pub fn noise_cov<T: Real>(&self) -> Matrix2<T> {
        Matrix2::new(T::lit(f64::from(self.noise_var[0])), T::zero(), T::zero(), T::lit(f64::from(self.noise_var[1])))
    }

    /// Reads and checks a basis file: safetensors with exactly the tensors
    /// `layers.{0,1,2}.{weight,bias}`, `input_mean`, `input_std`,
    /// `prior_mean`, `prior_cov`, `noise_var` (F32, the compiled shapes,
    /// finite; `input_std` and `noise_var` > 0, `prior_cov` symmetric
    /// positive definite) and the metadata `format` = [`BASIS_FORMAT`].
    /// Never panics; anything else is refused with what was wrong.
    #[cfg(feature = "alloc")]
    pub fn from_bytes(bytes: &[u8]) -> core::result::Result<Self, crate::weights::LoadError> {
        parse(bytes).map_err(crate::weights::refuse)
    }

    /// A shipped basis by name ([`BUILTIN_BASES`]), checked as a file is.
    #[cfg(feature = "alloc")]
    pub fn builtin(name: &str) -> core::result::Result<Self, crate::weights::LoadError> {
        match BUILTIN_BASES.iter().find(|(n, _)| *n == name) {
            Some((_, bytes)) => Self::from_bytes(bytes),
            None => Err(crate::weights::refuse(alloc::format!(
                "unknown basis `{name}` (shipped: {})",
                BUILTIN_BASES.map(|(n, _)| n).join(", ")
            ))),
        }
    }

    /// Reads a basis file (at most `weights::MAX_FILE_BYTES`) and checks it
    /// as [`Self::from_bytes`] does.
    #[cfg(feature = "std")]
    pub fn from_file(path: impl AsRef<std::path::Path>) -> core::result::Result<Self, crate::weights::LoadError> {
        Self::from_bytes(&crate::weights::read_file(path)?)
    }
}

#[cfg(feature = "alloc")]
/// A row-major `R × C` matrix from a checked tensor.
fn rows<const R: usize, const C: usize>(v: &[f32]) -> [[f32; C]; R] {
    core::array::from_fn(|i| core::array::from_fn(|j| v[i * C + j]))
}

/// A vector from a checked tensor.
#[cfg(feature = "alloc")]
fn vector<const N: usize>(v: &[f32]) -> [f32; N] {
    core::array::from_fn(|i| v[i])
}

#[cfg(feature = "alloc")]
fn parse(bytes: &[u8]) -> core::result::Result<ForceBasis, alloc::string::String> {
    use alloc::format;
    use alloc::string::String;
    use alloc::vec::Vec;
    use safetensors::{Dtype, SafeTensors};

    crate::weights::format::check_prefix(bytes)?;
    let file = SafeTensors::deserialize(bytes).map_err(|e| format!("malformed safetensors file: {e}"))?;
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| format!("malformed safetensors file: {e}"))?;
    let format = meta.metadata().as_ref().and_then(|m| m.get("format")).map(String::as_str);
    if format != Some(BASIS_FORMAT) {
        return Err(format!("not a force basis: metadata `format` must be `{BASIS_FORMAT}`, got {format:?}"));
    }
    let expected: [(&str, &[usize]); 11] = [
        ("layers.0.weight", &[BASIS_HIDDEN, BASIS_INPUTS]),
        ("layers.0.bias", &[BASIS_HIDDEN]),
        ("layers.1.weight", &[BASIS_HIDDEN, BASIS_HIDDEN]),
        ("layers.1.bias", &[BASIS_HIDDEN]),
        ("layers.2.weight", &[2 * BASIS_COLUMNS, BASIS_HIDDEN]),
        ("layers.2.bias", &[2 * BASIS_COLUMNS]),
        ("input_mean", &[BASIS_INPUTS]),
        ("input_std", &[BASIS_INPUTS]),
        ("prior_mean", &[BASIS_COLUMNS]),
        ("prior_cov", &[BASIS_COLUMNS, BASIS_COLUMNS]),
        ("noise_var", &[FORCE_ROWS]),
    ];
    for name in file.names() {
        if !expected.iter().any(|(e, _)| *e == name) {
            return Err(format!("unexpected tensor `{name}`"));
        }
    }
    let read = |name: &str, shape: &[usize]| -> core::result::Result<Vec<f32>, String> {
        let view = file.tensor(name).map_err(|_| format!("tensor `{name}` is missing"))?;
        if view.dtype() != Dtype::F32 {
            return Err(format!("tensor `{name}` has dtype {}, expected F32", view.dtype()));
        }
        if view.shape() != shape {
            return Err(format!("tensor `{name}` has shape {:?}, expected {shape:?}", view.shape()));
        }
        let values: Vec<f32> =
            view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        if values.iter().all(|x| x.is_finite()) {
            Ok(values)
        } else {
            Err(format!("tensor `{name}` holds non-finite values"))
        }
    };
    let t: Vec<Vec<f32>> = expected.iter().map(|(n, s)| read(n, s)).collect::<core::result::Result<_, _>>()?;
    let basis = ForceBasis {
        w0: rows(&t[0]),
        b0: vector(&t[1]),
        w1: rows(&t[2]),
        b1: vector(&t[3]),
        w2: rows(&t[4]),
        b2: vector(&t[5]),
        input_mean: vector(&t[6]),
        input_std: vector(&t[7]),
        prior_mean: vector(&t[8]),
        prior_cov: rows(&t[9]),
        noise_var: vector(&t[10]),
    };
    if !basis.input_std.iter().all(|&s| s > 0.0) {
        return Err("tensor `input_std` must be > 0 everywhere".into());
    }
    if !basis.noise_var.iter().all(|&s| s > 0.0) {
        return Err("tensor `noise_var` must be > 0 everywhere".into());
    }
    let (_, cov) = basis.prior::<f64>();
    if (cov - cov.transpose()).amax() > 1e-6 * cov.amax() || cov.cholesky().is_none() {
        return Err("tensor `prior_cov` must be symmetric positive definite".into());
    }
    Ok(basis)
}

/// The force-space estimator with a learned residual-force basis, with at
/// most `K` run-length hypotheses. No allocation per step; `f32` or `f64`;
/// a refused call leaves it unchanged.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedForceEstimator<T: Real, const K: usize = 1> {
    model: NominalModel<T>,
    basis: ForceBasis,
    smoothing: Smoothing,
    pole_row: PoleRow,
    filter: RowFilter<T, LEARNED_PARAMS>,
    /// The last `FORCE_LAGS` forces, newest first.
    forces: [T; FORCE_LAGS],
    observed: Vector2<T>,
    belief: RunLengthPosterior<T, LEARNED_PARAMS, K, FORCE_ROWS>,
    path: KernelPath,
}

/// The default process noise `q` of [`LearnedForceEstimator::standard`]
/// (`P ← P + q·diag(P₀)` per step, absolute units): the physics block's
/// earlier default, chosen with the rows its basis was trained on (the
/// binomial filter and the midpoint pole row).
pub const DEFAULT_LEARNED_PROCESS_NOISE: f64 = 3e-7;

impl<T: Real, const K: usize> LearnedForceEstimator<T, K> {
    /// The defaults of [`ForceSpaceEstimator::standard`] (a cart of 1 kg,
    /// g = 9.81 m/s², dt = 0.05 s, unknown noise scale, process noise
    /// [`DEFAULT_LEARNED_PROCESS_NOISE`] in absolute units, binomial smoothing, the midpoint pole row
    /// ([`PoleRow::Midpoint`]: what the shipped basis was trained on), the
    /// default detector)
    /// with `basis`: its prior on `w` and its noise.
    pub fn standard(basis: ForceBasis) -> Result<Self> {
        Self::standard_with(basis, ChangeConfig::default())
    }

    /// [`Self::standard`] with the change-detection settings `config`.
    pub fn standard_with(basis: ForceBasis, config: ChangeConfig<T>) -> Result<Self> {
        let model = NominalModel::new(T::one(), T::lit(9.81), T::one(), T::lit(0.05))?;
        let mut est = Self::new(model, basis, config)?;
        est.belief.set_noise_model(NoiseModel::scaled())?;
        est.belief.set_relative_process_noise(T::lit(DEFAULT_LEARNED_PROCESS_NOISE))?;
        Ok(est)
    }

    /// An estimator for the cart of `model` (cart mass, gravity, `dt`) with
    /// `basis`, known noise and the detector settings `config`.
    pub fn new(model: NominalModel<T>, basis: ForceBasis, config: ChangeConfig<T>) -> Result<Self> {
        let (phys_mean, phys_cov) = ForceSpaceEstimator::<T>::standard_prior()?;
        let (w_mean, w_cov) = basis.prior::<T>();
        let mut mean = SVector::<T, LEARNED_PARAMS>::zeros();
        let mut cov = SMatrix::<T, LEARNED_PARAMS, LEARNED_PARAMS>::zeros();
        mean.fixed_rows_mut::<FORCE_PARAMS>(0).copy_from(&phys_mean);
        mean.fixed_rows_mut::<BASIS_COLUMNS>(FORCE_PARAMS).copy_from(&w_mean);
        cov.fixed_view_mut::<FORCE_PARAMS, FORCE_PARAMS>(0, 0).copy_from(&phys_cov);
        cov.fixed_view_mut::<BASIS_COLUMNS, BASIS_COLUMNS>(FORCE_PARAMS, FORCE_PARAMS).copy_from(&w_cov);
        let prior = Posterior::new(mean, cov, basis.noise_cov())?;
        Ok(Self {
            model,
            basis,
            smoothing: Smoothing::Binomial,
            pole_row: PoleRow::Midpoint,
            filter: RowFilter::new(),
            forces: [T::zero(); FORCE_LAGS],
            observed: Vector2::zeros(),
            belief: RunLengthPosterior::new(prior, config)?,
            path: KernelPath::auto(),
        })
    }

    /// The basis in use.
    pub fn basis(&self) -> &ForceBasis {
        &self.basis
    }

    /// The run-length belief over `[θ, w]`.
    pub fn belief(&self) -> &RunLengthPosterior<T, LEARNED_PARAMS, K, FORCE_ROWS> {
        &self.belief
    }

    /// The network input of a transition given the forces before it.
    fn input(&self, state: &State<T>, force: T, next_state: &State<T>) -> [T; BASIS_INPUTS] {
        let half = T::lit(0.5);
        let dtheta = wrap_angle(next_state[2] - state[2]);
        let (sin, cos) = (state[2] + half * dtheta).sin_cos();
        let [f1, f2, f3] = self.forces;
        [half * (state[1] + next_state[1]), sin, cos, dtheta / self.model.dt(), force, f1, f2, f3]
    }

    /// The raw rows `(Φ, y)` of one transition after the forces absorbed so
    /// far (checked): the physical six columns, then `Φ_net`.
    pub fn rows(
        &self,
        state: &State<T>,
        force: T,
        next_state: &State<T>,
    ) -> Result<(SMatrix<T, FORCE_ROWS, LEARNED_PARAMS>, Vector2<T>)> {
        check_transition(state, force, next_state)?;
        let m = &self.model;
        let c = coupling_of(self.pole_row, &self.belief, m.cart_mass());
        let phys = Obs::of(m.cart_mass(), m.gravity(), m.dt(), state, force, next_state, c);
        let net = self.basis.features(&self.input(state, force, next_state));
        if !net.iter().all(|x| x.finite()) {
            return Err(Error::NumericalFailure { during: "force basis" });
        }
        let mut phi = SMatrix::<T, FORCE_ROWS, LEARNED_PARAMS>::zeros();
        phi.fixed_columns_mut::<FORCE_PARAMS>(0).copy_from(&phys.phi);
        phi.fixed_columns_mut::<BASIS_COLUMNS>(FORCE_PARAMS).copy_from(&net);
        Ok((phi, phys.y))
    }
}

impl<T: Real, const K: usize> ForceEstimator<T> for LearnedForceEstimator<T, K> {
    /// `"force-learned"`.
    fn name(&self) -> &'static str {
        "force-learned"
    }

    fn update(&mut self, state: &State<T>, force: T, next_state: &State<T>) -> Result<Step<T, FORCE_ROWS>> {
        let (phi, y) = self.rows(state, force, next_state)?;
        let jac = noise_jacobians_of(self.smoothing, self.pole_row, &self.model, &self.belief, state, next_state);
        let step = absorb_rows(
            &mut self.belief,
            self.path,
            self.smoothing,
            &mut self.filter,
            Obs { phi, y },
            jac.as_ref(),
            &mut self.observed,
        )?;
        self.forces = [force, self.forces[0], self.forces[1]];
        Ok(step)
    }

    fn reset(&mut self) {
        self.belief.reset();
        self.filter.held = 0;
        self.forces = [T::zero(); FORCE_LAGS];
    }

    force_estimator_common!(LEARNED_PARAMS);
}
