//! Many independent estimators at once, in parallel on all cores (feature
//! `rayon`): an evaluation over a fleet of plants, or of many tasks.
//!
//! Every task runs on its own clone of a template estimator, from the
//! template's current belief; the template itself is not changed. Results
//! come back in task order, and each task's numbers are exactly those of
//! the same run done alone (the estimators share nothing).
//!
//! ```
//! use physalpaca::{State, OnlineEstimator, estimator::Estimator, fleet};
//! let template = Estimator::<f64, _, _>::pretrained("adaptive")?;
//! // Two tasks of three transitions each (states: T + 1 per task).
//! let states = [State::new(0.0, 0.0, 0.5, 0.0), State::new(0.0, 0.1, 0.5, 0.1),
//!               State::new(0.0, 0.2, 0.51, 0.2), State::new(0.01, 0.3, 0.52, 0.3)];
//! let forces = [1.0, 1.0, 1.0];
//! let runs = fleet::run_batch(&template, &[&states[..], &states[..]], &[&forces[..], &forces[..]]);
//! assert_eq!(runs.len(), 2);
//! assert_eq!(runs[0].as_ref().unwrap().len(), 3);
//! assert_eq!(runs[0], runs[1]);
//! assert_eq!(template.count(), 0);
//! # Ok::<(), physalpaca::Error>(())
//! ```

use alloc::vec::Vec;

use rayon::prelude::*;

use crate::changepoint::Step;
use crate::online::OnlineEstimator;
use crate::{Error, Real};

/// A task's steps, or the index and error of its first refused transition.
pub type TaskResult<T> = core::result::Result<Vec<Step<T>>, (usize, Error)>;

/// `f(i, &mut clone)` for every task `i < n`, each on its own clone of
/// `template`, in parallel on rayon's global pool; the results in task order.
pub fn map_tasks<E, R, F>(template: &E, n: usize, f: F) -> Vec<R>
where
    E: Clone + Sync,
    R: Send,
    F: Fn(usize, &mut E) -> R + Sync + Send,
{
    (0..n)
        .into_par_iter()
        .map(|i| {
            let mut est = template.clone();
            f(i, &mut est)
        })
        .collect()
}

/// Runs task `i` over the trajectory `states[i]` (`T_i + 1` states) and
/// `forces[i]` (`T_i` inputs) from the template's belief, every task in
/// parallel. Each entry is the task's steps, or the step index and error of
/// its first refused transition. A task whose lengths do not match, or a
/// different number of state and force sequences, is refused as
/// `Error::InvalidArgument` (for every task, in the second case).
pub fn run_batch<T, E>(template: &E, states: &[&[E::State]], forces: &[&[E::Input]]) -> Vec<TaskResult<T>>
where
    T: Real + Send,
    E: OnlineEstimator<T> + Clone + Sync,
    E::State: Sync,
    E::Input: Copy + Sync,
{
    if states.len() != forces.len() {
        let refuse = Error::InvalidArgument { argument: "states", expected: "one state sequence per force sequence" };
        return (0..states.len().max(forces.len())).map(|_| Err((0, refuse))).collect();
    }
    map_tasks(template, states.len(), |i, est| run_one(est, states[i], forces[i]))
}

/// One task: every transition in order, stopping at the first refusal.
fn run_one<T: Real, E: OnlineEstimator<T>>(est: &mut E, states: &[E::State], forces: &[E::Input]) -> TaskResult<T> {
    if states.len() != forces.len() + 1 {
        return Err((0, Error::InvalidArgument { argument: "states", expected: "T + 1 states for T forces" }));
    }
    let mut steps = Vec::with_capacity(forces.len());
    for (k, f) in forces.iter().enumerate() {
        steps.push(est.update(&states[k], *f, &states[k + 1]).map_err(|e| (k, e))?);
    }
    Ok(steps)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::State;
    use crate::dynamics::{CartPole, CartPoleParams};
    use crate::estimator::Estimator;

    #[test]
    fn each_task_equals_its_run_alone_and_the_template_is_unchanged() {
        let template = Estimator::<f64, _, _, 16>::pretrained("adaptive").unwrap();
        let mut trajectories = Vec::new();
        let mut inputs = Vec::new();
        for i in 0..6 {
            let plant = CartPole::new(
                CartPoleParams::new(0.1 + 0.05 * f64::from(i), 0.6 + 0.1 * f64::from(i)).unwrap(),
                0.05,
                4,
            )
            .unwrap();
            let mut s = State::new(0.0, 0.0, 0.3 * f64::from(i), 0.0);
            let (mut xs, mut fs) = (alloc::vec![s], Vec::new());
            for k in 0..40 {
                let f = 4.0 * (0.5 * f64::from(k) + f64::from(i)).sin();
                s = plant.step(&s, f).unwrap();
                xs.push(s);
                fs.push(f);
            }
            trajectories.push(xs);
            inputs.push(fs);
        }
        let states: Vec<&[State<f64>]> = trajectories.iter().map(Vec::as_slice).collect();
        let forces: Vec<&[f64]> = inputs.iter().map(Vec::as_slice).collect();
        let runs = run_batch(&template, &states, &forces);
        for (i, run) in runs.iter().enumerate() {
            let mut alone = template.clone();
            let want: Vec<Step<f64>> =
                (0..40).map(|k| alone.update(&states[i][k], forces[i][k], &states[i][k + 1]).unwrap()).collect();
            assert_eq!(run.as_ref().unwrap(), &want, "task {i}");
        }
        assert_eq!(template.count(), 0);
        // A task with a bad transition reports its step; the others run.
        let mut bad = trajectories[2].clone();
        bad[7][1] = f64::NAN;
        let mut with_bad = states.clone();
        with_bad[2] = &bad;
        let runs = run_batch(&template, &with_bad, &forces);
        assert!(matches!(&runs[2], Err((6, Error::NonFinite { .. }))), "{:?}", runs[2].as_ref().err());
        assert!(runs.iter().enumerate().all(|(i, r)| i == 2 || r.is_ok()));
        // Lengths that do not match are refused.
        let short = &forces[0][..10];
        assert!(matches!(&run_batch(&template, &states[..1], &[short])[0], Err((0, Error::InvalidArgument { .. }))));
        assert!(run_batch(&template, &states[..2], &forces[..1]).iter().all(core::result::Result::is_err));
    }
}
