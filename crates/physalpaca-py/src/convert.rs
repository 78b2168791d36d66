//! numpy arrays to and from the core's types: shape checks that name the
//! argument, and nalgebra matrices out through numpy's `nalgebra` feature.

use nalgebra::{DMatrix, DMatrixView, Vector4};
use numpy::{AllowTypeChange, PyArray1, PyArray2, PyArrayLikeDyn, PyUntypedArrayMethods, ToPyArray};
use pyo3::prelude::*;

use crate::errors::InvalidInputError;

/// Any array-like of floats (converted to float64 if needed).
pub type Arr<'py> = PyArrayLikeDyn<'py, f64, AllowTypeChange>;

/// A `(mean, covariance)` pair.
pub type VectorMatrix<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);

/// A `(features, offset)` pair.
pub type MatrixVector<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>);

fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!("({})", shape.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")),
    }
}

/// The refusal of an array of the wrong shape.
pub fn shape_error(argument: &str, expected: &str, got: &[usize]) -> PyErr {
    InvalidInputError::new_err(format!("`{argument}` must have shape {expected}, got {}", shape_str(got)))
}

/// The entries of `a` in row-major order, after checking its shape.
/// `expected` holds `None` for a free dimension.
pub fn read(a: &Arr<'_>, argument: &str, expected: &[Option<usize>]) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let shape = a.shape().to_vec();
    let ok = shape.len() == expected.len() && shape.iter().zip(expected).all(|(s, e)| e.is_none_or(|e| e == *s));
    if !ok {
        let exp: Vec<String> = expected.iter().map(|e| e.map_or_else(|| "n".to_string(), |e| e.to_string())).collect();
        let exp = if exp.len() == 1 { format!("({},)", exp[0]) } else { format!("({})", exp.join(", ")) };
        return Err(shape_error(argument, &exp, &shape));
    }
    Ok((shape, a.as_array().iter().copied().collect()))
}

/// A `(rows, cols)` array as a nalgebra matrix, after checking its shape.
pub fn read_matrix(a: &Arr<'_>, argument: &str, rows: usize, cols: usize) -> PyResult<DMatrix<f64>> {
    let (_, v) = read(a, argument, &[Some(rows), Some(cols)])?;
    Ok(DMatrix::from_row_slice(rows, cols, &v))
}

/// Refuses NaN and infinities in `values`.
pub fn finite(values: &[f64], argument: &str) -> PyResult<()> {
    if values.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(InvalidInputError::new_err(format!("`{argument}` must be finite (got NaN or infinity)")))
    }
}

/// A `(4,)` array.
pub fn vec4(a: &Arr<'_>, argument: &str) -> PyResult<Vector4<f64>> {
    let (_, v) = read(a, argument, &[Some(4)])?;
    Ok(Vector4::from_column_slice(&v))
}

/// One transition `state —force→ next_state`.
pub fn transition(state: &Arr<'_>, force: f64, next_state: &Arr<'_>) -> PyResult<(Vector4<f64>, f64, Vector4<f64>)> {
    Ok((vec4(state, "state")?, force, vec4(next_state, "next_state")?))
}

/// A slice as a 1-D array.
pub fn to_py1<'py>(py: Python<'py>, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v)
}

/// A column-major `rows × cols` slice (the core's layout) as a 2-D array.
pub fn to_py2<'py>(py: Python<'py>, column_major: &[f64], rows: usize, cols: usize) -> Bound<'py, PyArray2<f64>> {
    DMatrixView::from_slice(column_major, rows, cols).to_pyarray(py)
}

/// Declares a run's output struct (`name`) from one table of its fields:
/// the field, its element type, the key of `run`'s dict and the shape of
/// one step's entry; the capacity, `extend` and `into_dict` follow from it.
macro_rules! run_out {
    ($name:ident; $($field:ident: $ty:ty => $key:literal [$($dim:expr),*];)*) => {
        /// The per-step outputs of a run, flat (row-major per step).
        struct $name {
            $($field: Vec<$ty>,)*
        }

        impl $name {
            fn with_capacity(t: usize) -> Self {
                Self { $($field: Vec::with_capacity(<[usize]>::iter(&[$($dim),*]).product::<usize>() * t),)* }
            }

            fn extend(&mut self, other: Self) {
                $(self.$field.extend(other.$field);)*
            }

            /// The dict of `run` (`lead = [T]`) or `run_batch` (`lead = [N, T]`).
            fn into_dict<'py>(self, py: Python<'py>, lead: &[usize]) -> PyResult<Bound<'py, PyDict>> {
                let shape = |tail: &[usize]| -> Vec<usize> { lead.iter().chain(tail).copied().collect() };
                let d = PyDict::new(py);
                $(d.set_item($key, PyArray1::from_vec(py, self.$field).reshape(shape(&[$($dim),*]))?)?;)*
                Ok(d)
            }
        }
    };
}
pub(crate) use run_out;
