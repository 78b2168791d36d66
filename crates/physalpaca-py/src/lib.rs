//! Python bindings of the physalpaca core: conversion of numpy arrays to
//! and from the core's types, shape checks that name the argument, and one
//! mapping of core errors to Python exceptions. No math lives here.
//!
//! One module per concern: `errors` (the exception hierarchy, mapped by
//! `physalpaca::ErrorKind`), `convert` (arrays in and out), `simulator`
//! (the plant and the nominal model), `lsq` (the least-squares
//! baselines), `posterior` (Bayesian regression at a run-time dimension)
//! `estimator` (every online estimator behind one trait object) and
//! `controller` (the swing-up and balance controller of `physalpaca-control`).
#![allow(non_snake_case)]
// pyo3's macros expand to code these pedantic lints do not like.
#![allow(clippy::needless_pass_by_value, clippy::unused_self, clippy::too_many_arguments)]

mod controller;
mod convert;
mod errors;
mod estimator;
mod force;
mod lsq;
mod posterior;
mod simulator;

use pyo3::prelude::*;

/// The compiled extension; `physalpaca/__init__.py` re-exports it.
#[pymodule]
mod _core {
    #[pymodule_export]
    use super::controller::Controller;
    #[pymodule_export]
    use super::estimator::{Estimator, Update, kernel_paths};
    #[pymodule_export]
    use super::force::ForceSpaceEstimator;
    #[pymodule_export]
    use super::lsq::{InverseLeastSquares, LeastSquares, NominalLeastSquares};
    #[pymodule_export]
    use super::posterior::Posterior;
    #[pymodule_export]
    use super::simulator::{CartPole, NominalModel, simulate_batch};

    use pyo3::prelude::*;

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        super::errors::register(m)
    }
}
