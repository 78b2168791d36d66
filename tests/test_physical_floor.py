"""The physical floor (docs/design.md, "Physical read-out"): a model's fitted
systematic error of m_p and l, added in quadrature to the read-out's spread
and to each side of its 90% interval, and nothing else."""

import pickle

import numpy as np
import physalpaca
import pytest

Z90 = 1.6448536269514722
FLOORED = ("adaptive", "adaptive-orth", "adaptive-friction")


def rollout(seed=3, T=120):
    sim = physalpaca.CartPole(pole_mass=0.3, pole_length=0.9)
    rng = np.random.default_rng(seed)
    forces = rng.uniform(-8, 8, T)
    states = sim.rollout([0.0, 0.0, 0.3, 0.0], forces)
    return states + 1e-3 * rng.standard_normal(states.shape), forces


@pytest.mark.parametrize("name", FLOORED)
def test_every_model_with_a_physical_block_ships_a_fitted_floor(name):
    f = physalpaca.Estimator.pretrained(name).physical_floor
    assert f is not None and all(0.0 < x < 0.1 for x in f)
    assert physalpaca.Estimator.pretrained(name, physical_floor="none").physical_floor is None
    assert physalpaca.Estimator.pretrained(name).metadata["physical_floor"]["command"].startswith(
        "physalpaca-train physical-floor")


@pytest.mark.parametrize("hypotheses", [1, 16])
def test_the_floor_widens_the_read_out_and_changes_nothing_else(hypotheses):
    states, forces = rollout()
    with_floor = physalpaca.Estimator.pretrained("adaptive", max_hypotheses=hypotheses)
    fm, fl = with_floor.physical_floor
    a = with_floor.run(states, forces)
    b = physalpaca.Estimator.pretrained("adaptive", max_hypotheses=hypotheses, physical_floor="none").run(states, forces)
    for key in b:
        if key not in ("params_std", "params_lo", "params_hi"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    # The floor scales with the median (the mean with one hypothesis).
    x = b["params_median"]
    if hypotheses == 1:
        np.testing.assert_array_equal(b["params_median"], b["params_mean"])
    f = np.array([fm, fl])
    np.testing.assert_allclose(a["params_std"] ** 2, b["params_std"] ** 2 + (f * np.abs(x)) ** 2, rtol=1e-12)
    h2 = (Z90 * f * np.abs(x)) ** 2
    np.testing.assert_allclose((x - a["params_lo"]) ** 2, (x - b["params_lo"]) ** 2 + h2, rtol=1e-10)
    np.testing.assert_allclose((a["params_hi"] - x) ** 2, (b["params_hi"] - x) ** 2 + h2, rtol=1e-10)
    assert np.all(a["params_lo"] < b["params_lo"]) and np.all(a["params_hi"] > b["params_hi"])


def test_a_given_floor_is_used_and_survives_a_pickle():
    states, forces = rollout(T=40)
    est = physalpaca.Estimator.pretrained("adaptive", physical_floor=(0.05, 0.0))
    assert est.physical_floor == (0.05, 0.0)
    out = est.run(states, forces)
    plain = physalpaca.Estimator.pretrained("adaptive", physical_floor="none").run(states, forces)
    np.testing.assert_array_equal(out["params_std"][:, 1], plain["params_std"][:, 1])
    assert np.all(out["params_std"][:, 0] > plain["params_std"][:, 0])
    for floor in [(0.05, 0.0), None]:
        e = physalpaca.Estimator.pretrained("adaptive", physical_floor="none" if floor is None else floor)
        e.run(states[:11], forces[:10])
        back = pickle.loads(pickle.dumps(e))
        assert back.physical_floor == floor
        ra, rb = back.run(states[10:], forces[10:]), e.run(states[10:], forces[10:])
        for key in ("params_std", "params_lo", "params_hi"):
            np.testing.assert_array_equal(ra[key], rb[key])


@pytest.mark.parametrize("value, error, needle", [
    ((0.6, 0.0), physalpaca.InvalidInputError, "in [0, 0.5]"),
    ((-0.01, 0.0), physalpaca.InvalidInputError, "in [0, 0.5]"),
    ((float("nan"), 0.0), physalpaca.InvalidInputError, "in [0, 0.5]"),
    ((0.01,), physalpaca.InvalidInputError, "got 1 numbers"),
    ("wide", physalpaca.InvalidInputError, "got \"wide\""),
    (3, TypeError, "got int"),
])
def test_a_bad_floor_is_refused_by_name(value, error, needle):
    with pytest.raises(error, match="physical_floor") as e:
        physalpaca.Estimator.pretrained("adaptive", physical_floor=value)
    assert needle in str(e.value)


@pytest.mark.parametrize("make", [
    lambda: physalpaca.Estimator.pretrained("alpaca", physical_floor=(0.01, 0.01)),
    lambda: physalpaca.Estimator.pretrained("nominal-ls", physical_floor=(0.01, 0.01)),
    lambda: physalpaca.Estimator.pretrained("force-physics", physical_floor=(0.01, 0.01)),
])
def test_an_estimator_without_a_trained_physical_block_takes_no_floor(make):
    with pytest.raises(physalpaca.InvalidInputError, match="physical_floor"):
        make()
