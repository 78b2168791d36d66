//! numpy arrays to and from the core's types: shape checks that name the
//! argument, and nalgebra matrices out through numpy's `nalgebra` feature.

use nalgebra::{DMatrix, DMatrixView, Vector4};
use numpy::{AllowTypeChange, PyArray1, PyArray2, PyArrayLikeDyn, PyUntypedArrayMethods, ToPyArray};
use pyo3::prelude::*;

use crate::errors::{InvalidInputError, py_err};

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

/// One trajectory's `states (T+1, 4)` and `forces (T,)`, flat, and T (what
/// every estimator's `run` takes).
pub fn read_run(states: &Arr<'_>, forces: &Arr<'_>) -> PyResult<(Vec<f64>, Vec<f64>, usize)> {
    let sshape = states.shape().to_vec();
    let (_, f) = read(forces, "forces", &[None])?;
    let t = f.len();
    let (_, s) = read(states, "states", &[Some(t + 1), Some(4)])
        .map_err(|_| shape_error("states", &format!("(T+1, 4) = ({}, 4) for forces of length {t}", t + 1), &sshape))?;
    Ok((s, f, t))
}

/// N trajectories' `states (N, T+1, 4)` and `forces (N, T)`, flat, and
/// `(N, T)` (what every estimator's `run_batch` takes).
pub fn read_batch(states: &Arr<'_>, forces: &Arr<'_>) -> PyResult<(Vec<f64>, Vec<f64>, usize, usize)> {
    let sshape = states.shape().to_vec();
    let (fshape, f) = read(forces, "forces", &[None, None])?;
    let (n, t) = (fshape[0], fshape[1]);
    let (_, s) = read(states, "states", &[Some(n), Some(t + 1), Some(4)]).map_err(|_| {
        shape_error("states", &format!("(N, T+1, 4) = ({n}, {}, 4) for forces of shape ({n}, {t})", t + 1), &sshape)
    })?;
    Ok((s, f, n, t))
}

/// A core error at step `k` (of task `task` in a batch) as the Python
/// exception of its kind, the place named first.
pub fn at_step(py: Python<'_>, task: Option<usize>, k: usize, e: physalpaca::Error) -> PyErr {
    let e = py_err(e);
    let place = task.map_or_else(|| format!("step {k}"), |i| format!("task {i}, step {k}"));
    PyErr::from_type(e.get_type(py), format!("{place}: {}", e.value(py)))
}

/// Runs task `i` of `read_batch`'s flat arrays through `run` on its own copy
/// of `template`, every task in parallel with the GIL released; the outputs
/// in task order, or the first refused task's error.
pub fn run_tasks<E, O>(
    py: Python<'_>,
    template: &E,
    (s, f, n, t): (&[f64], &[f64], usize, usize),
    run: impl Fn(&mut E, &[f64], &[f64]) -> Result<O, (usize, physalpaca::Error)> + Sync,
) -> PyResult<Vec<O>>
where
    E: Clone + Send + Sync,
    O: Send,
{
    let runs = py.detach(|| {
        physalpaca::fleet::map_tasks(template, n, |i, e| {
            run(e, &s[i * (t + 1) * 4..(i + 1) * (t + 1) * 4], &f[i * t..(i + 1) * t])
        })
    });
    runs.into_iter().enumerate().map(|(i, r)| r.map_err(|(k, e)| at_step(py, Some(i), k, e))).collect()
}

/// The slices `part(run)` of every run, one after the other, copied in
/// parallel (rayon) into one zeroed array, whose pages are touched first by
/// the copying threads. Every run holds the same number of entries.
pub fn concat<R: Sync, T: Copy + Default + Send + Sync>(runs: &[R], part: impl Fn(&R) -> &[T] + Sync) -> Vec<T> {
    use rayon::prelude::*;
    let each = runs.first().map_or(0, |r| part(r).len());
    let mut all = vec![T::default(); each * runs.len()];
    if each > 0 {
        all.par_chunks_mut(each).zip(runs.par_iter()).for_each(|(to, r)| to.copy_from_slice(part(r)));
    }
    all
}

/// Declares a run's output struct (`name`) from one table of its fields:
/// the field, its element type, the key of `run`'s dict and the shape of
/// one step's entry; the capacity, `concat` and `into_dict` follow from it.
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

            /// The tasks' outputs in task order (`run_batch`), each field
            /// copied into one array in parallel: a serial copy, and the page
            /// faults of its fresh array, held 2 cores to 1.75x one core.
            fn concat(runs: &[Self]) -> Self {
                Self { $($field: crate::convert::concat(runs, |r| &r.$field),)* }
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
