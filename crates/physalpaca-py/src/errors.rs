//! The exception hierarchy and the one mapping of core errors onto it, by
//! [`physalpaca::ErrorKind`] (never by message text).

use physalpaca::ErrorKind;
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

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
    StateError,
    PhysalpacaError,
    "A saved state was refused: corrupt, truncated, or of another model, version or size."
);
create_exception!(
    physalpaca,
    WeightsError,
    PhysalpacaError,
    "A weights file or model was refused (see docs/weights.md)."
);

/// Maps a core error to its exception class, with the core's message (which
/// names the argument).
pub fn py_err(e: physalpaca::Error) -> PyErr {
    let msg = e.to_string();
    match e.kind() {
        ErrorKind::Numerical => NumericalError::new_err(msg),
        ErrorKind::InsufficientData => InsufficientDataError::new_err(msg),
        ErrorKind::InvalidState => StateError::new_err(msg),
        // `ErrorKind` is non-exhaustive: a kind added later is the caller's
        // input until it is mapped here.
        _ => InvalidInputError::new_err(msg),
    }
}

/// A model the core refused while building an estimator from it.
pub fn weights_err(e: impl core::fmt::Display) -> PyErr {
    WeightsError::new_err(format!("weights refused: {e}"))
}

/// `.py()?` on a core result.
pub trait IntoPyResult<T> {
    /// The result with the error mapped by [`py_err`].
    fn py(self) -> PyResult<T>;
}

impl<T> IntoPyResult<T> for physalpaca::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(py_err)
    }
}

/// Registers the exception classes on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("PhysalpacaError", py.get_type::<PhysalpacaError>())?;
    m.add("InvalidInputError", py.get_type::<InvalidInputError>())?;
    m.add("NumericalError", py.get_type::<NumericalError>())?;
    m.add("InsufficientDataError", py.get_type::<InsufficientDataError>())?;
    m.add("StateError", py.get_type::<StateError>())?;
    m.add("WeightsError", py.get_type::<WeightsError>())?;
    Ok(())
}
