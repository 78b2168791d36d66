"""physalpaca.Controller: the closed loop from Python, around the package's
own simulator (any plant would do), and the error contract."""

import math

import numpy as np
import pytest

import physalpaca


def wrapped_upright_error(theta: float) -> float:
    """theta - pi wrapped to [-pi, pi)."""
    return (theta - math.pi + math.pi) % (2.0 * math.pi) - math.pi


def close_loop(ctl, m_p, l, steps=300, noise_std=1e-3, seed=0):
    """Runs the loop: act on the measured state, step the plant, observe."""
    plant = physalpaca.CartPole(pole_mass=m_p, pole_length=l, dt=0.05, substeps=4)
    rng = np.random.default_rng(seed)
    state = np.array([0.0, 0.0, 0.05, 0.0])
    measured = state + noise_std * rng.standard_normal(4)
    thetas, forces = [], []
    for _ in range(steps):
        force = ctl.act(measured)
        nxt = plant.step(state, force)
        next_measured = nxt + noise_std * rng.standard_normal(4)
        ctl.observe(measured, force, next_measured)
        thetas.append(nxt[2])
        forces.append(force)
        state, measured = nxt, next_measured
    return np.array(thetas), np.array(forces)


def test_adaptive_controller_swings_up_a_short_pole_the_fixed_one_cannot():
    # A short pole: the fixed guess (l = 1 m) misjudges its energy.
    m_p, l = 0.28, 0.57
    up = {}
    for name, ctl in [
        ("fixed", physalpaca.Controller.fixed(0.3, 1.0)),
        ("k16", physalpaca.Controller.pretrained("adaptive", max_hypotheses=16)),
        ("k1", physalpaca.Controller.pretrained("adaptive")),
        ("inverse-ls", physalpaca.Controller.inverse_ls()),
    ]:
        thetas, forces = close_loop(ctl, m_p, l)
        assert np.all(np.abs(forces) <= ctl.force_limit)
        # Up over the last 5 s.
        up[name] = all(abs(wrapped_upright_error(t)) < 0.2 for t in thetas[-100:])
        if name != "fixed":
            assert ctl.mode == "balance"
            est, std = ctl.estimate, ctl.estimate_std
            if name == "k16":
                # A false alarm while balancing restarts a hypothesis that the
                # small balancing motions barely excite: l may drift back
                # toward the prior, but the reported 90% interval still holds it.
                assert np.all(np.abs(est - [m_p, l]) < 1.645 * std + 0.02), (est, std)
            else:
                assert abs(est[0] - m_p) < 0.25 * m_p and abs(est[1] - l) < 0.25 * l, est
            assert ctl.redesigns >= 1
    assert up == {"fixed": False, "k16": True, "k1": True, "inverse-ls": True}


def test_properties_and_reset():
    # Known noise: a Gaussian belief (the learned scale's Student-t has its own quantiles).
    ctl = physalpaca.Controller.pretrained("adaptive", force_limit=5.0, noise="known")
    assert ctl.mode == "swing-up" and ctl.force_limit == 5.0 and ctl.source == "adaptive"
    prior, prior_std = ctl.estimate.copy(), ctl.estimate_std.copy()
    assert prior.shape == (2,) and np.all(prior_std > 0)
    # One hypothesis: the median is the mean and the 90% interval its own
    # quantiles, within t95 (≥ 1.645) sd of it on both sides.
    box = ctl.estimate_interval
    assert box.shape == (2, 2) and np.all(box[:, 0] < prior) and np.all(prior < box[:, 1])
    assert np.all(box[:, 1] - box[:, 0] >= 2 * 1.6448 * prior_std * (1 - 1e-9)), (box, prior_std)
    assert ctl.gain.shape == (4,)
    f = ctl.act([0.0, 0.0, math.pi + 0.1, 0.0])
    assert ctl.mode == "balance" and abs(f) <= 5.0
    ctl.observe([0.0, 0.0, 0.5, 0.0], 1.0, [0.0, 0.06, 0.49, -0.3])
    ctl.reset()
    assert ctl.mode == "swing-up" and ctl.redesigns == 0
    np.testing.assert_allclose(ctl.estimate, prior)
    fixed = physalpaca.Controller.fixed(0.2, 0.8)
    np.testing.assert_allclose(fixed.estimate, [0.2, 0.8])
    np.testing.assert_allclose(fixed.estimate_std, [0.0, 0.0])
    np.testing.assert_array_equal(fixed.estimate_interval, [[0.2, 0.2], [0.8, 0.8]])
    assert "Controller(" in repr(fixed) and fixed.source == "fixed"
    assert physalpaca.Controller.inverse_ls(friction=True).source == "inverse-ls (friction)"


def test_bad_input_raises_and_leaves_the_controller_unchanged():
    ctl = physalpaca.Controller.pretrained("nominal-ls", max_hypotheses=4)
    ctl.act([0.0, 0.0, 0.1, 0.0])
    before = (ctl.mode, ctl.estimate.copy(), ctl.gain.copy(), ctl.redesigns)
    with pytest.raises(physalpaca.InvalidInputError, match="state"):
        ctl.act([0.0, float("nan"), 0.1, 0.0])
    with pytest.raises(physalpaca.InvalidInputError, match=r"shape \(4,\)"):
        ctl.act([0.0, 0.1])
    with pytest.raises(physalpaca.InvalidInputError, match="force"):
        ctl.observe([0.0, 0.0, 0.1, 0.0], float("inf"), [0.0, 0.0, 0.1, 0.0])
    with pytest.raises(physalpaca.InvalidInputError, match="next_state"):
        ctl.observe([0.0, 0.0, 0.1, 0.0], 0.0, [0.0, 0.0, float("nan"), 0.0])
    after = (ctl.mode, ctl.estimate, ctl.gain, ctl.redesigns)
    assert before[0] == after[0] and before[3] == after[3]
    np.testing.assert_array_equal(before[1], after[1])
    np.testing.assert_array_equal(before[2], after[2])


def test_constructor_errors_name_the_argument():
    with pytest.raises(physalpaca.InvalidInputError, match="force_limit"):
        physalpaca.Controller.fixed(0.3, 1.0, force_limit=0.0)
    with pytest.raises(physalpaca.InvalidInputError, match="pole_length"):
        physalpaca.Controller.fixed(0.3, -1.0)
    with pytest.raises(physalpaca.InvalidInputError, match="physical block"):
        physalpaca.Controller.pretrained("alpaca")
    with pytest.raises(physalpaca.InvalidInputError, match="name"):
        physalpaca.Controller.pretrained("no-such-model")
    with pytest.raises(physalpaca.InvalidInputError, match="max_hypotheses"):
        physalpaca.Controller.pretrained("adaptive", max_hypotheses=8)
    with pytest.raises(physalpaca.InvalidInputError, match="dt"):
        physalpaca.Controller.inverse_ls(dt=0.0)


@pytest.mark.parametrize("max_hypotheses", [1, 16])
def test_force_space_controllers_swing_up_and_balance_a_pole_with_friction(max_hypotheses):
    # The force-space estimators name viscous friction; the forward models do not.
    m_p, l = 0.28, 0.57
    plant = physalpaca.CartPole(pole_mass=m_p, pole_length=l, cart_friction=0.4, pivot_damping=0.01,
                                dt=0.05, substeps=4)
    for name in physalpaca.ForceSpaceEstimator.pretrained_names():
        ctl = physalpaca.Controller.pretrained(name, max_hypotheses=max_hypotheses)
        assert ctl.source == name
        rng = np.random.default_rng(3)
        state = np.array([0.0, 0.0, 0.05, 0.0])
        thetas = []
        for _ in range(300):
            measured = state + 1e-3 * rng.standard_normal(4)
            force = ctl.act(measured)
            nxt = plant.step(state, force)
            ctl.observe(measured, force, nxt + 1e-3 * rng.standard_normal(4))
            thetas.append(nxt[2])
            state = nxt
        assert all(abs(wrapped_upright_error(t)) < 0.2 for t in thetas[-100:]), name
        assert ctl.mode == "balance"
        est, std, box = ctl.estimate, ctl.estimate_std, ctl.estimate_interval
        # The law's point is the median, inside its 90% interval.
        assert np.all(box[:, 0] <= est) and np.all(est <= box[:, 1]), (name, est, box)
        if max_hypotheses == 1:
            assert np.all(np.abs(est / [m_p, l] - 1) < 0.1), (name, est)
            np.testing.assert_allclose(box[:, 1] - est, est - box[:, 0], rtol=1e-9)
        else:
            # Balancing barely excites the pole: the run-length mixture moves
            # weight to short runs, whose rows are all balance and whose
            # estimates the errors in the regressors pull low; the estimate
            # widens but its 90% interval does not always hold the pole (on
            # 12 random plants, train/scripts/balance_intervals.py: 10/12 with
            # the compensated rows, the default, docs/control.md). What holds:
            # the estimate names a plant inside the prior's ranges, with a
            # moment-matched spread that says it is unsure.
            assert np.all((est > [0.02, 0.2]) & (est < [0.6, 1.6])), (name, est)
            assert np.all(std > 0.05), (name, std)


def test_a_force_physics_controller_pickles_and_continues_bit_for_bit():
    import pickle

    ctl = physalpaca.Controller.pretrained("force-physics", max_hypotheses=4)
    close_loop(ctl, 0.3, 0.8, steps=60)
    again = pickle.loads(pickle.dumps(ctl))
    assert again.source == "force-physics"
    s, f = np.array([0.1, 0.2, 3.0, 0.1]), 1.0
    n = np.array([0.11, 0.25, 3.01, 0.15])
    for c in (ctl, again):
        c.observe(s, f, n)
    assert ctl.act(s) == again.act(s)
    np.testing.assert_array_equal(ctl.estimate, again.estimate)
    # The learned basis' state does not save: its controller says so.
    learned = physalpaca.Controller.pretrained("force-learned")
    with pytest.raises(physalpaca.StateError):
        pickle.dumps(learned)


@pytest.mark.parametrize("name", ["force-physics", "adaptive"])
def test_the_controller_reads_the_estimators_median_and_interval(name):
    """`Controller.estimate` / `estimate_interval` are the estimator's
    `params_median` / `params_lo`, `params_hi` on the same transitions (the
    point and box the law designs for), not its mixture mean; with K = 16
    the force-space mean leaves the interval on some of these steps."""
    ctl = physalpaca.Controller.pretrained(name, max_hypotheses=16)
    est = physalpaca.Estimator.pretrained(name, max_hypotheses=16)
    plant = physalpaca.CartPole(pole_mass=0.25, pole_length=0.8, dt=0.05, substeps=4)
    rng = np.random.default_rng(5)
    state, mean_outside = np.array([0.0, 0.0, 0.05, 0.0]), 0
    for _ in range(120):
        force = ctl.act(state)
        nxt = plant.step(state, force) + 1e-3 * rng.standard_normal(4)
        ctl.observe(state, force, nxt)
        u = est.update(state, force, nxt)  # a dict (force space) or an Update: both read by key
        np.testing.assert_array_equal(ctl.estimate, u["params_median"])
        np.testing.assert_array_equal(ctl.estimate_interval, np.stack([u["params_lo"], u["params_hi"]], axis=1))
        mean_outside += bool(np.any((u["params_mean"] < u["params_lo"]) | (u["params_mean"] > u["params_hi"])))
        state = nxt
    if name == "force-physics":  # adaptive's physical floor keeps its interval wider than the mean's pull
        assert mean_outside > 0
