"""The state-dependent noise (docs/design.md#noise-shape) from Python: the
option, the property, the prediction it gives, and what copies and pickles keep."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

import physalpaca
from conftest import random_rollout, ref_shaped_noise

TRAINED = [n for n in physalpaca.Estimator.pretrained_names() if n != "nominal-ls"]


@pytest.mark.parametrize("name", TRAINED)
def test_every_shipped_model_carries_a_fitted_shape(name):
    shape = physalpaca.Estimator.pretrained(name).noise_shape
    assert shape is not None, name
    assert shape["knots"][0] == 0.0 and np.all(np.diff(shape["knots"]) > 0) and len(shape["knots"]) == 8
    lg = np.asarray(shape["log_gain"])
    assert lg.shape == (4, 8) and np.all(np.abs(lg) <= 20)
    # The fit found the error growing with the pole's speed on both velocity
    # rows from 0 to 14 rad/s, for every shipped model: more than 2-fold.
    assert lg[1, -1] > lg[1, 0] + np.log(2.0), (name, lg[:, [0, -1]])
    assert lg[3, -1] > lg[3, 0] + np.log(2.0), (name, lg[:, [0, -1]])
    # Every shipped model is trained with the unknown scale (the shipped recipe).
    assert physalpaca.Estimator.pretrained(name).noise != "known", name
    # Fitted under the model's own unknown scale (conjugate or plug-in), the shape carries no
    # level of the training noise (fitted with known noise it had gains
    # of 3-4 at rest on every row, which tilted the prior-to-noise ratio).
    # Trained on fast spins (the shipped recipe), the features fit them:
    # Δω grows 3- to 36-fold (adaptive-friction 3x, residual 19x, adaptive-orth 36x).
    assert np.all(np.abs(lg[:, 0]) < np.log(1.5)), (name, lg[:, 0])
    # A model trained on slow states only (the report's recipe, which
    # `residual` shipped until the wide fit) missed fast spins: its Δω grew
    # from 0.48 at rest to 3887; every shipped model stays below 100-fold.
    assert lg[3, -1] < lg[3, 0] + np.log(100.0), (name, lg[:, [0, -1]])
    assert physalpaca.Estimator.pretrained(name, noise_shape="none").noise_shape is None


def test_the_option_is_checked():
    with pytest.raises(physalpaca.InvalidInputError, match="noise_shape.*fitted.*none"):
        physalpaca.Estimator.pretrained("adaptive", noise_shape="learned")
    with pytest.raises(TypeError, match="noise_shape"):
        physalpaca.Estimator.pretrained("adaptive", noise_shape=True)
    assert physalpaca.Estimator.nominal().noise_shape is None
    assert physalpaca.Estimator.nominal(noise_shape="none").noise_shape is None


def _table(**change):
    table = {"knots": [0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0], "log_gain": [[0.0, 0.1, 0.3, 0.6, 1.0, 1.5, 2.0, 2.5]] * 4}
    table.update(change)
    return table


def test_a_given_table_is_used_and_bad_tables_are_refused():
    est = physalpaca.Estimator.pretrained("adaptive", noise="known", noise_shape=_table())
    assert est.noise_shape == _table()
    plain = physalpaca.Estimator.pretrained("adaptive", noise="known", noise_shape="none")
    state = np.array([0.0, 0.2, 0.5, 7.0])
    added = est.predict(state, 1.0)[1] - plain.predict(state, 1.0)[1]
    np.testing.assert_allclose(added, ref_shaped_noise(est, state) - np.asarray(est.noise_cov), rtol=1e-9, atol=1e-15)
    for bad, needle in [
        (_table(knots=[1.0, 2, 3, 4, 5, 6, 7, 8]), "first knot must be 0"),
        (_table(knots=[0.0, 2, 2, 6, 8, 10, 12, 14]), "strictly increasing"),
        (_table(log_gain=[[0.0] * 8] * 3), "4 rows of 8"),
        (_table(log_gain=[[0.0] * 7 + [30.0]] * 4), "within"),
        (_table(log_gain=[[0.0] * 7 + [float("nan")]] * 4), "finite"),
        ({**_table(), "command": "x"}, "unknown key"),
        ({"knots": _table()["knots"]}, "log_gain"),
    ]:
        with pytest.raises(physalpaca.InvalidInputError, match=needle):
            physalpaca.Estimator.pretrained("adaptive", noise_shape=bad)
    with pytest.raises(physalpaca.InvalidInputError, match="noise_shape"):
        physalpaca.Estimator.nominal(noise_shape=_table())


@pytest.mark.parametrize("omega", [0.0, 3.0, -9.0, 25.0])
def test_the_prediction_adds_the_shaped_noise(omega):
    est = physalpaca.Estimator.pretrained("adaptive", noise="known")
    plain = physalpaca.Estimator.pretrained("adaptive", noise="known", noise_shape="none")
    state, force = np.array([0.1, -0.5, 0.4, omega]), 3.0
    (m1, c1), (m2, c2) = est.predict(state, force), plain.predict(state, force)
    np.testing.assert_array_equal(m1, m2)
    added = ref_shaped_noise(est, state) - np.asarray(est.noise_cov)
    np.testing.assert_allclose(c1 - c2, added, rtol=1e-9, atol=1e-15)


def test_copies_and_pickles_keep_the_choice():
    states, forces = random_rollout(T=30, seed=4)
    for shape in ("fitted", "none", _table()):
        est = physalpaca.Estimator.pretrained("adaptive", max_hypotheses=4, noise_shape=shape)
        est.run(states[:11], forces[:10])
        for again in (copy.copy(est), copy.deepcopy(est), pickle.loads(pickle.dumps(est))):
            assert again.noise_shape == est.noise_shape
            a = again.run(states[10:], forces[10:])
            b = copy.copy(est).run(states[10:], forces[10:])
            np.testing.assert_array_equal(a["pred_cov"], b["pred_cov"])


def test_run_batch_is_run_under_the_shape():
    pairs = [random_rollout(T=40, seed=5 + k) for k in range(3)]
    states = np.stack([p[0] for p in pairs])
    forces = np.stack([p[1] for p in pairs])
    est = physalpaca.Estimator.pretrained("adaptive", max_hypotheses=4)
    batch = est.run_batch(states, forces)
    for k in range(3):
        one = copy.copy(est).run(states[k], forces[k])
        np.testing.assert_array_equal(batch["pred_cov"][k], one["pred_cov"])
