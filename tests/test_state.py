"""Saving and restoring: pickle, copy and deepcopy of every stateful object,
`Estimator.state_bytes`/`restore_state`, multiprocessing, and refusals.

A restored estimator continues bit for bit as the one that was saved,
through a change after the save.
"""

import copy
import multiprocessing
import pickle
from pathlib import Path

import numpy as np
import pytest

import physalpaca
from physalpaca import CartPole, Estimator, StateError

WEIGHTS = Path(__file__).resolve().parents[1] / "crates" / "physalpaca" / "weights"

KEYS = ("pred_mean", "pred_cov", "pred_lo", "pred_hi", "log_likelihood", "params_mean", "params_median", "params_std", "params_lo", "params_hi",
        "change_prob", "run_length", "change_detected", "noise_scale", "dof")


def switch_run(T=300, change=200, seed=0, noise=1e-3):
    """A noisy run whose pole changes from (0.2 kg, 0.7 m) to (0.4, 1.2) at `change`."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * 0.05
    forces = 6.0 * np.sin(1.3 * t) + 3.0 * np.sin(4.1 * t + 1.0)
    a = CartPole(0.2, 0.7, substeps=4).rollout([0.0, 0.0, 0.3, 0.0], forces[:change])
    b = CartPole(0.4, 1.2, substeps=4).rollout(a[-1], forces[change:])
    states = np.vstack([a, b[1:]])
    return states + noise * rng.standard_normal(states.shape), forces


def same(a, b):
    """Every key of two `run` outputs equal bit for bit (NaN where NaN)."""
    for k in KEYS:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.shape == y.shape, k
        if x.dtype.kind == "f":
            assert np.array_equal(x.view(np.uint64), y.view(np.uint64)), k
        else:
            assert np.array_equal(x, y), k


@pytest.mark.parametrize("how", ["pickle", "bytes", "deepcopy", "copy"])
@pytest.mark.parametrize("options", [{}, {"max_hypotheses": 16}, {"max_hypotheses": 16, "noise": "scaled", "hazard": 0.002}])
def test_restored_estimator_continues_bit_for_bit(how, options):
    states, forces = switch_run()
    save_at = 100
    a = Estimator.pretrained("adaptive", **options)
    a.run(states[: save_at + 1], forces[:save_at])
    if how == "pickle":
        b = pickle.loads(pickle.dumps(a))
    elif how == "bytes":
        b = Estimator.pretrained("adaptive", max_hypotheses=a.max_hypotheses)
        b.restore_state(a.state_bytes())
    elif how == "deepcopy":
        b = copy.deepcopy(a)
    else:
        b = copy.copy(a)
    assert b is not a and b.count == a.count == save_at
    assert (b.variant, b.max_hypotheses, b.noise) == (a.variant, a.max_hypotheses, a.noise)
    ra = a.run(states[save_at:], forces[save_at:])
    rb = b.run(states[save_at:], forces[save_at:])
    same(ra, rb)
    if options.get("max_hypotheses", 1) > 1:
        assert ra["change_detected"][200 - save_at - 2 :].any(), "the change after the save is detected"
    # The two are independent afterwards.
    a.reset()
    assert a.count == 0 and b.count == len(forces)


def test_every_source_pickles():
    """A model from a file, the nominal block with its constants, and
    `nominal-ls`, with their settings."""
    states, forces = switch_run(T=60, change=60)
    for est in (
        Estimator.from_file(WEIGHTS / "adaptive-orth.safetensors", max_hypotheses=4),
        Estimator.nominal(cart_mass=1.2, max_hypotheses=16),
        Estimator.pretrained("nominal-ls"),
        Estimator.pretrained("alpaca", forgetting=0.98),
    ):
        est.run(states[:31], forces[:30])
        b = pickle.loads(pickle.dumps(est))
        assert (b.variant, b.count) == (est.variant, est.count)
        same(est.run(states[30:], forces[30:]), b.run(states[30:], forces[30:]))


def test_settings_travel_with_the_state():
    a = Estimator.pretrained("adaptive", max_hypotheses=16, hazard=0.002, window=1, threshold=0.99,
                             forgetting=0.99, noise="scaled", process_noise=1e-4)
    b = Estimator.pretrained("adaptive", max_hypotheses=16)
    b.restore_state(a.state_bytes())
    assert b.noise == "scaled"
    states, forces = switch_run(T=40, change=40)
    same(a.run(states, forces), b.run(states, forces))


def test_bad_states_raise_state_error_and_change_nothing():
    states, forces = switch_run(T=50, change=50)
    a = Estimator.pretrained("adaptive", max_hypotheses=16)
    a.run(states, forces)
    good = a.state_bytes()
    b = Estimator.pretrained("adaptive", max_hypotheses=16)
    b.run(states[:6], forces[:5])
    before = b.state_bytes()
    flipped = bytearray(good)
    flipped[len(good) // 3] ^= 0x10
    cases = [
        ("checksum mismatch", bytes(flipped)),
        ("changed or cut", good[:-7]),
        ("checksum mismatch", good + b"\0"),
        ("not a physalpaca state", b"hello, world, this is not a state"),
        ("another model", Estimator.pretrained("adaptive-orth", max_hypotheses=16).state_bytes()),
        ("max_hypotheses = 4", Estimator.pretrained("adaptive", max_hypotheses=4).state_bytes()),
        ("another kind", Estimator.pretrained("nominal-ls", max_hypotheses=16).state_bytes()),
        ("truncated: 8 bytes needed, got 0", b""),
    ]
    for expected, bad in cases:
        with pytest.raises(StateError, match=expected) as info:
            b.restore_state(bad)
        assert isinstance(info.value, physalpaca.PhysalpacaError)
        assert b.state_bytes() == before, expected
    with pytest.raises(TypeError):
        b.restore_state("not bytes")  # type: ignore[arg-type]
    # A corrupt pickle raises too, and never crashes.
    blob = bytearray(pickle.dumps(a))
    blob[len(blob) // 2] ^= 0x01
    with pytest.raises((StateError, pickle.UnpicklingError, ValueError)):
        pickle.loads(bytes(blob))
    with pytest.raises(StateError, match="source"):
        Estimator._from_pickle("nowhere", None, 1, good)


def test_set_posterior_injects_a_belief():
    states, forces = switch_run(T=100, change=100)
    first = Estimator.pretrained("adaptive")
    first.run(states, forces)
    mean, cov = first.posterior()
    second = Estimator.pretrained("adaptive", max_hypotheses=16)
    second.set_posterior(mean, cov)
    m2, c2 = second.posterior()
    np.testing.assert_array_equal(m2, mean)
    np.testing.assert_allclose(c2, cov, rtol=1e-13, atol=0)
    with pytest.raises(physalpaca.InvalidInputError, match="cov"):
        second.set_posterior(mean, -cov)
    with pytest.raises(physalpaca.InvalidInputError, match="mean"):
        second.set_posterior(mean[:3], cov)


def test_other_objects_pickle_and_copy():
    states, forces = switch_run(T=40, change=40)
    plant = CartPole(0.3, 0.9, cart_friction=0.2, dt=0.05, substeps=3)
    for p in (pickle.loads(pickle.dumps(plant)), copy.deepcopy(plant), copy.copy(plant)):
        assert (p.pole_mass, p.cart_friction, p.substeps) == (0.3, 0.2, 3)
        np.testing.assert_array_equal(p.rollout([0, 0, 1, 0], forces), plant.rollout([0, 0, 1, 0], forces))
    model = physalpaca.NominalModel(cart_mass=1.5, l_est=0.8)
    m2 = pickle.loads(pickle.dumps(model))
    assert (m2.cart_mass, m2.l_est) == (1.5, 0.8)
    for ls in (physalpaca.InverseLeastSquares(friction=True, cart_mass=1.1), physalpaca.NominalLeastSquares(l_est=0.9)):
        for k in range(20):
            ls.update(states[k], forces[k], states[k + 1])
        for other in (pickle.loads(pickle.dumps(ls)), copy.deepcopy(ls)):
            assert type(other) is type(ls) and other.count == 20
            for k in range(20, 40):
                ls_k = (states[k], forces[k], states[k + 1])
                other.update(*ls_k)
            ref = copy.copy(ls)
            for k in range(20, 40):
                ref.update(states[k], forces[k], states[k + 1])
            np.testing.assert_array_equal(other.estimate(), ref.estimate())
    inv = physalpaca.InverseLeastSquares(friction=True)
    assert pickle.loads(pickle.dumps(inv)).friction
    with pytest.raises(StateError):
        physalpaca.NominalLeastSquares().__setstate__(inv.__reduce__()[2])
    post = physalpaca.Posterior(np.zeros(3), np.eye(3), 1e-2 * np.eye(4), forgetting=0.99)
    rng = np.random.default_rng(1)
    for _ in range(10):
        post.update(rng.standard_normal((4, 3)), np.zeros(4), rng.standard_normal(4))
    for p2 in (pickle.loads(pickle.dumps(post)), copy.deepcopy(post)):
        assert (p2.count, p2.forgetting) == (10, 0.99)
        np.testing.assert_array_equal(p2.mean, post.mean)
        np.testing.assert_array_equal(p2.cov, post.cov)
        phi, y = rng.standard_normal((4, 3)), rng.standard_normal(4)
        assert p2.update(phi, np.zeros(4), y) == copy.deepcopy(post).update(phi, np.zeros(4), y)


def _continue(args):
    est, states, forces = args
    return est.count, est.run(states, forces)["params_mean"][-1]


def test_estimators_travel_through_multiprocessing():
    states, forces = switch_run(T=80, change=80)
    est = Estimator.pretrained("adaptive", max_hypotheses=16)
    est.run(states[:41], forces[:40])
    expected = copy.deepcopy(est).run(states[40:], forces[40:])["params_mean"][-1]
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        out = pool.map(_continue, [(est, states[40:], forces[40:])] * 2)
    for count, last in out:
        assert count == 40
        np.testing.assert_array_equal(last, expected)


@pytest.mark.parametrize("make", [
    lambda: physalpaca.Controller.pretrained("adaptive", max_hypotheses=16, noise="plugin"),
    lambda: physalpaca.Controller.inverse_ls(friction=True, force_limit=8.0),
    lambda: physalpaca.Controller.fixed(0.3, 0.6),
])
def test_controllers_pickle_and_continue_bit_for_bit(make):
    plant = CartPole(0.3, 0.6, substeps=4)

    def steps(c, s, n):
        forces = []
        for _ in range(n):
            f = c.act(s)
            nxt = plant.step(s, f)
            c.observe(s, f, nxt)
            forces.append(f)
            s = nxt
        return np.array(forces), s

    a = make()
    _, s = steps(a, np.array([0.0, 0.0, 0.05, 0.0]), 120)
    for b in (pickle.loads(pickle.dumps(a)), copy.deepcopy(a)):
        assert (b.mode, b.source, b.force_limit, b.redesigns) == (a.mode, a.source, a.force_limit, a.redesigns)
        np.testing.assert_array_equal(b.gain, a.gain)
        fb, _ = steps(b, s, 80)
        fa, _ = steps(copy.deepcopy(a), s, 80)
        np.testing.assert_array_equal(fa, fb)
    with pytest.raises(StateError):
        physalpaca.Controller._from_pickle("fixed", None, 1, b"", b"\x01\x02")
