"""Every error path of the bindings: shapes, non-finite and non-physical
values, wrong types, overflow, a fuzz over all methods, and the guarantee
that a refused call changes nothing."""

import math

import numpy as np
import pytest

import physalpaca as pa
from conftest import (
    call,
    expect_error,
    expect_named_value_error,
    expect_shape_error,
    names_argument,
    random_spd,
)

NAN, INF = float("nan"), float("inf")
S0 = np.array([0.1, -0.2, 0.5, 0.3])


def _posterior(p=2, forgetting=1.0):
    rng = np.random.default_rng(p)
    return pa.Posterior(rng.normal(size=p), random_spd(rng, p, 0.1), random_spd(rng, 4, 0.01), forgetting=forgetting)


def _post_snapshot(post):
    return post.mean.copy(), post.cov.copy(), post.count, post.forgetting


def _assert_post_unchanged(post, snap):
    mean, cov, count, forgetting = snap
    np.testing.assert_array_equal(post.mean, mean)
    np.testing.assert_array_equal(post.cov, cov)
    assert post.count == count
    assert post.forgetting == forgetting


def _friction_ls(**kw):
    """inverse-ls with friction regressors, built like the other classes."""
    return pa.InverseLeastSquares(**kw, friction=True)


# Every least-squares form: nominal-ls, inverse-ls, inverse-ls with friction.
LS_FORMS = (pa.NominalLeastSquares, pa.InverseLeastSquares, _friction_ls)


def _ls_readouts(ls):
    """The read-out methods of a least-squares object: estimate, theta and,
    for the friction form, friction_estimate."""
    methods = [ls.estimate] + ([ls.theta] if hasattr(ls, "theta") else [])
    return methods + ([ls.friction_estimate] if getattr(ls, "friction", False) else [])


def _ls_snapshot(ls):
    out = [ls.count]
    for m in _ls_readouts(ls):
        ok, res = call(m)
        out.append(("ok", res.copy()) if ok else ("err", type(res)))
    return out


def _assert_ls_unchanged(ls, snap):
    now = _ls_snapshot(ls)
    assert now[0] == snap[0]
    for a, b in zip(now[1:], snap[1:]):
        assert a[0] == b[0]
        if a[0] == "ok":
            np.testing.assert_array_equal(a[1], b[1])
        else:
            assert a[1] is b[1]


def _trained_ls(cls):
    ls = cls()
    cp = pa.CartPole(0.3, 0.9, substeps=4)
    rng = np.random.default_rng(5)
    forces = rng.uniform(-10, 10, 10)
    traj = cp.rollout(np.array([0.0, 0.0, 1.0, 0.5]), forces)
    for k, f in enumerate(forces):
        ls.update(traj[k], float(f), traj[k + 1])
    return ls


# --------------------------------------------------------------------------
# Wrong shapes, 1-D vs 2-D confusion, empty arrays
# --------------------------------------------------------------------------

BAD_STATE_SHAPES = [(3,), (5,), (0,), (1, 4), (4, 1), (2, 2), ()]


@pytest.mark.parametrize("shape", BAD_STATE_SHAPES)
def test_cartpole_state_shapes(shape):
    cp = pa.CartPole(0.2, 1.0)
    bad = np.zeros(shape)
    expect_shape_error(cp.step, bad, 1.0, argument="state", got=shape)
    expect_shape_error(cp.energy, bad, argument="state", got=shape)
    expect_shape_error(cp.rollout, bad, np.zeros(3), argument="state0", got=shape)


@pytest.mark.parametrize("shape", [(3, 1), (1, 3), (2, 3), ()])
def test_rollout_forces_shapes(shape):
    cp = pa.CartPole(0.2, 1.0)
    expect_shape_error(cp.rollout, S0, np.zeros(shape), argument="forces", got=shape)


def test_rollout_empty_forces():
    """No force, no step: either the one-row rollout [state0], or a clean refusal."""
    ok, res = call(pa.CartPole(0.2, 1.0).rollout, S0, np.zeros(0))
    if ok:
        assert res.shape == (1, 4)
        np.testing.assert_array_equal(res[0], S0)
    else:
        assert isinstance(res, ValueError) and names_argument(str(res), "forces")


@pytest.mark.parametrize("shape", BAD_STATE_SHAPES)
def test_features_and_lsq_state_shapes(shape):
    bad = np.zeros(shape)
    expect_shape_error(pa.NominalModel().features, bad, 1.0, argument="state", got=shape)
    for cls in LS_FORMS:
        ls = cls()
        expect_shape_error(ls.update, bad, 1.0, S0, argument="state", got=shape)
        expect_shape_error(ls.update, S0, 1.0, bad, argument="next_state", got=shape)
        assert ls.count == 0


def test_simulate_batch_shapes():
    n, t = 5, 10
    params, states0, forces = np.full((n, 2), 0.5), np.zeros((n, 4)), np.zeros((n, t))
    sb = pa.simulate_batch
    for shape in [(n, 3), (n, 5), (n, 1), (2,), (n, 2, 1)]:
        expect_shape_error(sb, np.full(shape, 0.5), states0, forces, argument="params", got=shape)
    for shape in [(n, 3), (n, 5), (4,), (n - 1, 4), (n + 1, 4), (n, 4, 1), (4, n)]:
        expect_shape_error(sb, params, np.zeros(shape), forces, argument="states0", got=shape)
    for shape in [(t,), (n - 1, t), (n + 1, t), (n, t, 1), ()]:
        expect_shape_error(sb, params, states0, np.zeros(shape), argument="forces", got=shape)


def test_simulate_batch_empty():
    """Empty batches and empty horizons: a correctly shaped result or a clean refusal."""
    cases = [
        (np.zeros((0, 2)), np.zeros((0, 4)), np.zeros((0, 7)), (0, 8, 4)),
        (np.full((3, 2), 0.5), np.zeros((3, 4)) + 0.1, np.zeros((3, 0)), (3, 1, 4)),
    ]
    for params, states0, forces, shape in cases:
        ok, res = call(pa.simulate_batch, params, states0, forces)
        if ok:
            assert res.shape == shape and res.dtype == np.float64
            np.testing.assert_array_equal(res[:, 0, :], states0)
        else:
            assert isinstance(res, ValueError)


def test_posterior_constructor_shapes():
    mu, P, S = np.zeros(3), np.eye(3), np.eye(4)
    expect_shape_error(pa.Posterior, mu, np.eye(2), S, argument="prior_cov", got=(2, 2), expected=(3, 3))
    expect_shape_error(pa.Posterior, mu, np.ones((3, 4)), S, argument="prior_cov", got=(3, 4), expected=(3, 3))
    expect_shape_error(pa.Posterior, mu, np.ones(9), S, argument="prior_cov", got=(9,), expected=(3, 3))
    expect_shape_error(pa.Posterior, mu, np.ones((3, 3, 1)), S, argument="prior_cov", got=(3, 3, 1))
    expect_shape_error(pa.Posterior, np.zeros((3, 1)), P, S, argument="prior_mean", got=(3, 1))
    expect_shape_error(pa.Posterior, np.zeros(()), P, S, argument="prior_mean", got=())
    expect_shape_error(pa.Posterior, mu, P, np.eye(3), argument="noise_cov", got=(3, 3), expected=(4, 4))
    expect_shape_error(pa.Posterior, mu, P, np.ones(16), argument="noise_cov", got=(16,), expected=(4, 4))
    expect_shape_error(pa.Posterior, mu, P, np.eye(5), argument="noise_cov", got=(5, 5), expected=(4, 4))
    # P = 0 is not a model.
    expect_error(ValueError, pa.Posterior, np.zeros(0), np.zeros((0, 0)), S)


@pytest.mark.parametrize("method", ["update", "predict", "log_likelihood"])
def test_posterior_method_shapes(method):
    post = _posterior(2)
    post.update(np.ones((4, 2)), np.zeros(4), np.ones(4))
    snap = _post_snapshot(post)
    fn = getattr(post, method)
    extra = (np.zeros(4),) if method != "predict" else ()
    for shape in [(4, 3), (4, 1), (2, 4), (8,), (3, 2), (4, 2, 1), (4, 0), ()]:
        expect_shape_error(fn, np.zeros(shape), np.zeros(4), *extra, argument="Phi", got=shape, expected=(4, 2))
    for shape in [(3,), (5,), (1, 4), (4, 1), (0,), ()]:
        expect_shape_error(fn, np.zeros((4, 2)), np.zeros(shape), *extra, argument="b", got=shape, expected=(4,))
        if method != "predict":
            expect_shape_error(fn, np.zeros((4, 2)), np.zeros(4), np.zeros(shape), argument="y", got=shape, expected=(4,))
    _assert_post_unchanged(post, snap)


# --------------------------------------------------------------------------
# Non-finite values
# --------------------------------------------------------------------------


def _with(a, index, value):
    a = np.array(a, dtype=np.float64)
    a[index] = value
    return a


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_non_finite_simulator_inputs(bad):
    cp = pa.CartPole(0.2, 1.0)
    for i in range(4):
        expect_named_value_error(cp.step, _with(S0, i, bad), 1.0, argument="state")
        expect_named_value_error(cp.rollout, _with(S0, i, bad), np.ones(3), argument="state0")
    expect_named_value_error(cp.step, S0, bad, argument="force")
    expect_named_value_error(cp.rollout, S0, _with(np.ones(5), 3, bad), argument="forces")
    params, states0, forces = np.full((3, 4), 0.01), np.zeros((3, 4)), np.ones((3, 6))
    params[:, 0], params[:, 1] = 0.2, 1.0
    names_p = ("params", "pole_mass", "pole_length", "cart_friction", "pivot_damping")
    for j in range(4):
        expect_named_value_error(pa.simulate_batch, _with(params, (1, j), bad), states0, forces, argument=names_p)
        expect_named_value_error(pa.simulate_batch, params, _with(states0, (2, j), bad), forces, argument="states0")
    expect_named_value_error(pa.simulate_batch, params, states0, _with(forces, (0, 5), bad), argument="forces")
    for kw in ("dt", "cart_mass", "gravity", "noise_std"):
        expect_named_value_error(pa.simulate_batch, params, states0, forces, **{kw: bad}, argument=kw)


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_non_finite_model_and_lsq_inputs(bad):
    model = pa.NominalModel()
    for i in range(4):
        expect_named_value_error(model.features, _with(S0, i, bad), 0.0, argument="state")
    expect_named_value_error(model.features, S0, bad, argument="force")
    for cls in LS_FORMS:
        ls = _trained_ls(cls)
        snap = _ls_snapshot(ls)
        for i in range(4):
            expect_named_value_error(ls.update, _with(S0, i, bad), 1.0, S0, argument="state")
            expect_named_value_error(ls.update, S0, 1.0, _with(S0, i, bad), argument="next_state")
        expect_named_value_error(ls.update, S0, bad, S0, argument="force")
        _assert_ls_unchanged(ls, snap)


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_non_finite_posterior_inputs(bad):
    mu, P, S = np.zeros(3), np.eye(3), np.eye(4)
    expect_named_value_error(pa.Posterior, _with(mu, 1, bad), P, S, argument="prior_mean")
    expect_named_value_error(pa.Posterior, mu, _with(P, (1, 1), bad), S, argument="prior_cov")
    expect_named_value_error(pa.Posterior, mu, _with(P, (0, 2), bad), S, argument="prior_cov")
    expect_named_value_error(pa.Posterior, mu, P, _with(S, (3, 3), bad), argument="noise_cov")
    expect_named_value_error(pa.Posterior, mu, P, S, forgetting=bad, argument="forgetting")
    post = _posterior(3)
    post.update(np.ones((4, 3)), np.zeros(4), np.ones(4))
    snap = _post_snapshot(post)
    Phi, b, y = np.ones((4, 3)), np.zeros(4), np.ones(4)
    for idx in [(0, 0), (3, 2), (1, 1)]:
        expect_named_value_error(post.update, _with(Phi, idx, bad), b, y, argument="Phi")
        expect_named_value_error(post.predict, _with(Phi, idx, bad), b, argument="Phi")
        expect_named_value_error(post.log_likelihood, _with(Phi, idx, bad), b, y, argument="Phi")
    for i in range(4):
        expect_named_value_error(post.update, Phi, _with(b, i, bad), y, argument="b")
        expect_named_value_error(post.update, Phi, b, _with(y, i, bad), argument="y")
        expect_named_value_error(post.predict, Phi, _with(b, i, bad), argument="b")
        expect_named_value_error(post.log_likelihood, Phi, b, _with(y, i, bad), argument="y")
    _assert_post_unchanged(post, snap)


# --------------------------------------------------------------------------
# Non-physical parameters
# --------------------------------------------------------------------------

CARTPOLE_BAD = [
    ("pole_mass", 0.0),
    ("pole_mass", -0.2),
    ("pole_mass", -0.0),
    ("pole_length", 0.0),
    ("pole_length", -1.0),
    ("cart_mass", 0.0),
    ("cart_mass", -1.0),
    ("gravity", -9.81),
    ("cart_friction", -0.1),
    ("pivot_damping", -0.01),
    ("coulomb_friction", -0.5),
    ("dt", 0.0),
    ("dt", -0.05),
    ("substeps", 0),
    ("substeps", -1),
]


@pytest.mark.parametrize("name,value", CARTPOLE_BAD)
def test_cartpole_refuses_non_physical_parameters(name, value):
    kw = dict(pole_mass=0.2, pole_length=1.0)
    kw[name] = value
    e = expect_named_value_error(pa.CartPole, **kw, argument=name)
    if name != "substeps":
        assert isinstance(e, pa.InvalidInputError)


@pytest.mark.parametrize("name,value", CARTPOLE_BAD)
def test_simulate_batch_refuses_non_physical_parameters(name, value):
    params, states0, forces = np.array([[0.2, 1.0, 0.0, 0.0, 0.0, 0.0]] * 3), np.zeros((3, 4)), np.ones((3, 4))
    columns = {"pole_mass": 0, "pole_length": 1, "cart_friction": 2, "pivot_damping": 3, "coulomb_friction": 4}
    if name in columns:
        params[1, columns[name]] = value
        names = ("params", name)
        expect_named_value_error(pa.simulate_batch, params, states0, forces, argument=names)
    else:
        expect_named_value_error(pa.simulate_batch, params, states0, forces, **{name: value}, argument=name)
    for sigma in (-1e-3, -INF):
        expect_named_value_error(pa.simulate_batch, params, states0, forces, noise_std=sigma, argument="noise_std")


@pytest.mark.parametrize("cls", ["NominalModel", "NominalLeastSquares", "InverseLeastSquares"])
def test_model_constructors_refuse_non_physical_parameters(cls):
    ctor = getattr(pa, cls)
    cases = [("cart_mass", 0.0), ("cart_mass", -1.0), ("gravity", -1.0), ("dt", 0.0), ("dt", -0.1)]
    if cls != "InverseLeastSquares":
        cases += [("l_est", 0.0), ("l_est", -1.0)]
    for name, value in cases + [(n, NAN) for n, _ in cases] + [(n, INF) for n, _ in cases]:
        expect_named_value_error(ctor, **{name: value}, argument=name)
    ctor(gravity=0.0)  # no gravity is physical


@pytest.mark.parametrize("lam", [0.0, -0.5, 1.0 + 1e-12, 1.5, 2.0])
def test_posterior_refuses_forgetting_outside_unit_interval(lam):
    expect_named_value_error(pa.Posterior, np.zeros(2), np.eye(2), np.eye(4), forgetting=lam, argument="forgetting")
    pa.Posterior(np.zeros(2), np.eye(2), np.eye(4), forgetting=1e-3)
    pa.Posterior(np.zeros(2), np.eye(2), np.eye(4), forgetting=1.0)


@pytest.mark.parametrize(
    "matrix",
    [
        -np.eye(3),
        np.zeros((3, 3)),
        np.diag([1.0, 0.0, 1.0]),
        np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),  # indefinite
        np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),  # asymmetric
        np.ones((3, 3)),  # singular
    ],
)
def test_posterior_refuses_non_spd_covariances(matrix):
    expect_named_value_error(pa.Posterior, np.zeros(3), matrix, np.eye(4), argument="prior_cov")
    noise = np.eye(4)
    noise[:3, :3] = matrix
    expect_named_value_error(pa.Posterior, np.zeros(3), np.eye(3), noise, argument="noise_cov")


# --------------------------------------------------------------------------
# Conversions: lists, ints, float32, non-contiguous memory
# --------------------------------------------------------------------------


def test_lists_and_int_arrays_are_accepted():
    cp = pa.CartPole(1, 2, cart_mass=1, gravity=10, dt=1 / 20)
    ref = cp.step(np.array([0.0, 1.0, 2.0, -1.0]), 3.0)
    for state in ([0, 1, 2, -1], (0, 1, 2, -1), np.array([0, 1, 2, -1]), np.array([0, 1, 2, -1], dtype=np.int32), np.array([0, 1, 2, -1], dtype=np.float32)):
        out = cp.step(state, 3)
        assert out.dtype == np.float64
        np.testing.assert_array_equal(out, ref)
    np.testing.assert_array_equal(cp.rollout([0, 1, 2, -1], [3, 3]), cp.rollout(np.array([0.0, 1, 2, -1]), np.array([3.0, 3.0])))
    assert cp.energy([0, 1, 2, -1]) == cp.energy(np.array([0.0, 1.0, 2.0, -1.0]))
    a = pa.simulate_batch([[1, 2]], [[0, 1, 2, -1]], [[3, 3]], dt=1 / 20, gravity=10)
    b = pa.simulate_batch(np.array([[1.0, 2.0]]), np.array([[0.0, 1, 2, -1]]), np.array([[3.0, 3.0]]), dt=0.05, gravity=10.0)
    np.testing.assert_array_equal(a, b)
    m = pa.NominalModel()
    for x, y in zip(m.features([0, 1, 2, -1], 3), m.features(np.array([0.0, 1, 2, -1]), 3.0)):
        np.testing.assert_array_equal(x, y)
    for cls in LS_FORMS:
        ls = cls()
        ls.update([0, 0, 1, 0], 2, [0, 1, 1, 0])
        ls.update(np.array([0, 0, 2, 1]), 1, np.array([0, 1, 2, 2]))
        assert ls.count == 2
    post = pa.Posterior([0, 0], [[1, 0], [0, 2]], np.eye(4, dtype=np.int64), forgetting=1)
    ref_post = pa.Posterior(np.zeros(2), np.diag([1.0, 2.0]), np.eye(4))
    assert post.mean.dtype == np.float64 and post.cov.dtype == np.float64
    Phi = [[1, 0], [0, 1], [1, 1], [2, -1]]
    assert post.log_likelihood(Phi, [0, 0, 0, 0], [1, 2, 3, 4]) == ref_post.log_likelihood(np.array(Phi, dtype=float), np.zeros(4), np.arange(1.0, 5.0))
    m1, c1 = post.predict(Phi, [1, 1, 1, 1])
    m2, c2 = ref_post.predict(np.array(Phi, dtype=float), np.ones(4))
    np.testing.assert_array_equal(m1, m2)
    np.testing.assert_array_equal(c1, c2)
    assert post.update(Phi, [0, 0, 0, 0], [1, 2, 3, 4]) == ref_post.update(np.array(Phi, dtype=float), np.zeros(4), np.arange(1.0, 5.0))
    np.testing.assert_array_equal(post.mean, ref_post.mean)


def test_non_contiguous_and_fortran_arrays():
    rng = np.random.default_rng(61)
    big = rng.normal(size=(8, 12))
    Phi_view = big[::2, 1:7:2]  # (4, 3), strided
    Phi_f = np.asfortranarray(Phi_view)
    Phi_c = np.ascontiguousarray(Phi_view)
    b_view, y_view = big[0, ::3], big[1, 1::3]
    post = pa.Posterior(np.zeros(3), np.eye(3), np.eye(4))
    twin = pa.Posterior(np.zeros(3), np.eye(3), np.eye(4))
    for Phi in (Phi_view, Phi_f, Phi_view.T.T):
        for x, y in zip(post.predict(Phi, b_view), twin.predict(Phi_c, b_view.copy())):
            np.testing.assert_array_equal(x, y)
    assert post.update(Phi_view, b_view, y_view) == twin.update(Phi_c, b_view.copy(), y_view.copy())
    assert post.update(Phi_f, b_view, y_view) == twin.update(Phi_c, b_view.copy(), y_view.copy())
    np.testing.assert_array_equal(post.mean, twin.mean)
    np.testing.assert_array_equal(post.cov, twin.cov)
    # Prior covariance given transposed / column-major.
    A = rng.normal(size=(3, 3))
    P0 = A @ A.T + np.eye(3)
    P0 = 0.5 * (P0 + P0.T)
    for P in (np.asfortranarray(P0), P0.T):
        np.testing.assert_array_equal(pa.Posterior(np.zeros(3), P, np.eye(4)).cov, P0)
    # Simulator inputs from strided views.
    cp = pa.CartPole(0.2, 1.0)
    states = np.asfortranarray(rng.normal(size=(6, 4)))
    forces = rng.normal(size=(6, 20))
    np.testing.assert_array_equal(cp.step(states[2], 1.0), cp.step(states[2].copy(), 1.0))
    np.testing.assert_array_equal(cp.rollout(states[2], forces[1, ::2]), cp.rollout(states[2].copy(), forces[1, ::2].copy()))
    params = np.asfortranarray(np.column_stack([rng.uniform(0.1, 0.5, 6), rng.uniform(0.5, 1.5, 6)]))
    got = pa.simulate_batch(params[::2], states[::2], forces[::2, ::2])
    want = pa.simulate_batch(params[::2].copy(order="C"), states[::2].copy(order="C"), forces[::2, ::2].copy())
    np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(got[1], pa.CartPole(params[2, 0], params[2, 1]).rollout(states[2], forces[2, ::2]), rtol=0, atol=1e-12)


# --------------------------------------------------------------------------
# Wrong types: TypeError or ValueError, never anything else
# --------------------------------------------------------------------------

WRONG = ["abc", None, {}, {"a": 1}, [[1.0, 2.0], [3.0]], object(), [1.0, "x", 2.0, 3.0]]


def _type_cases():
    cp = pa.CartPole(0.2, 1.0)
    model = pa.NominalModel()
    nls, ils, fls = pa.NominalLeastSquares(), pa.InverseLeastSquares(), _friction_ls()
    post = _posterior(2)
    P2, b4 = np.zeros((4, 2)), np.zeros(4)
    prm, st, fr = np.full((2, 2), 0.5), np.zeros((2, 4)), np.zeros((2, 3))
    # (label, function taking the wrong value)
    cases = [
        ("step.state", lambda w: cp.step(w, 0.0)),
        ("step.force", lambda w: cp.step(S0, w)),
        ("rollout.state0", lambda w: cp.rollout(w, [0.0])),
        ("rollout.forces", lambda w: cp.rollout(S0, w)),
        ("energy.state", lambda w: cp.energy(w)),
        ("sim.params", lambda w: pa.simulate_batch(w, st, fr)),
        ("sim.states0", lambda w: pa.simulate_batch(prm, w, fr)),
        ("sim.forces", lambda w: pa.simulate_batch(prm, st, w)),
        ("features.state", lambda w: model.features(w, 0.0)),
        ("features.force", lambda w: model.features(S0, w)),
        ("post.Phi", lambda w: post.update(w, b4, b4)),
        ("post.b", lambda w: post.update(P2, w, b4)),
        ("post.y", lambda w: post.update(P2, b4, w)),
        ("predict.Phi", lambda w: post.predict(w, b4)),
        ("loglik.y", lambda w: post.log_likelihood(P2, b4, w)),
        ("Posterior.prior_mean", lambda w: pa.Posterior(w, np.eye(2), np.eye(4))),
        ("Posterior.prior_cov", lambda w: pa.Posterior(np.zeros(2), w, np.eye(4))),
        ("Posterior.noise_cov", lambda w: pa.Posterior(np.zeros(2), np.eye(2), w)),
        ("Posterior.forgetting", lambda w: pa.Posterior(np.zeros(2), np.eye(2), np.eye(4), forgetting=w)),
    ]
    for kw in ("pole_mass", "pole_length", "cart_mass", "gravity", "cart_friction", "pivot_damping", "dt", "substeps"):
        cases.append((f"CartPole.{kw}", lambda w, kw=kw: pa.CartPole(**{"pole_mass": 0.2, "pole_length": 1.0, kw: w})))
    for kw in ("dt", "substeps", "cart_mass", "gravity", "noise_std", "seed"):
        cases.append((f"sim.{kw}", lambda w, kw=kw: pa.simulate_batch(prm, st, fr, **{kw: w})))
    for kw in ("cart_mass", "gravity", "l_est", "dt"):
        cases.append((f"NominalModel.{kw}", lambda w, kw=kw: pa.NominalModel(**{kw: w})))
        cases.append((f"NominalLeastSquares.{kw}", lambda w, kw=kw: pa.NominalLeastSquares(**{kw: w})))
    for kw in ("cart_mass", "gravity", "dt", "friction"):
        cases.append((f"InverseLeastSquares.{kw}", lambda w, kw=kw: pa.InverseLeastSquares(**{kw: w})))
    for ls in (nls, ils, fls):
        cases.append((f"{type(ls).__name__}.state", lambda w, ls=ls: ls.update(w, 0.0, S0)))
        cases.append((f"{type(ls).__name__}.force", lambda w, ls=ls: ls.update(S0, w, S0)))
        cases.append((f"{type(ls).__name__}.next_state", lambda w, ls=ls: ls.update(S0, 0.0, w)))
    return cases, (post, nls, ils, fls)


def test_wrong_types_raise_type_or_value_error():
    cases, (post, nls, ils, fls) = _type_cases()
    snap = _post_snapshot(post)
    for label, fn in cases:
        for w in WRONG:
            ok, res = call(fn, w)
            assert not ok, f"{label} accepted {w!r}"
    # Scalar arguments given an array.
    cp = pa.CartPole(0.2, 1.0)
    for w in ([1.0, 2.0], np.ones(3), np.ones((2, 2))):
        assert not call(cp.step, S0, w)[0]
        assert not call(pa.CartPole, w, 1.0)[0]
        assert not call(pa.Posterior, np.zeros(2), np.eye(2), np.eye(4), forgetting=w)[0]
    for w in (1.5, "2"):
        assert not call(pa.CartPole, 0.2, 1.0, substeps=w)[0]
        assert not call(pa.simulate_batch, np.full((1, 2), 0.5), np.zeros((1, 4)), np.zeros((1, 2)), seed=w)[0]
    _assert_post_unchanged(post, snap)
    assert nls.count == ils.count == fls.count == 0


# --------------------------------------------------------------------------
# Overflow: NumericalError, never a panic, never NaN
# --------------------------------------------------------------------------


@pytest.mark.parametrize("plant", [dict(), dict(cart_friction=0.5, pivot_damping=0.02, substeps=4)])
def test_overflow_in_simulation_is_numerical_error(plant):
    cp = pa.CartPole(0.2, 1.0, **plant)
    for state, force in [([0, 0, 0, 1e308], 0.0), ([0, 0, 0, 1e200], 0.0), ([0, 1e308, 0, 0], 0.0), (S0, 1e308), (S0, -1e308)]:
        e = expect_error(pa.NumericalError, cp.step, np.array(state, dtype=float), force)
        assert isinstance(e, pa.PhysalpacaError) and isinstance(e, ValueError)
        expect_error(pa.NumericalError, cp.rollout, np.array(state, dtype=float), [force, 0.0])
    expect_error(pa.NumericalError, cp.rollout, S0, [0.0, 1.0, 1e308, 0.0])
    params = np.array([[0.2, 1.0]] * 3)
    states0 = np.zeros((3, 4))
    states0[2, 3] = 1e308
    expect_error(pa.NumericalError, pa.simulate_batch, params, states0, np.zeros((3, 4)))
    forces = np.zeros((3, 4))
    forces[1, 2] = 1e308
    expect_error(pa.NumericalError, pa.simulate_batch, params, np.zeros((3, 4)), forces)


def test_overflow_in_posterior_is_numerical_error_and_changes_nothing():
    post = _posterior(3)
    post.update(np.ones((4, 3)), np.zeros(4), np.ones(4))
    snap = _post_snapshot(post)
    for scale in (1e200, 1e308):
        Phi = np.full((4, 3), scale)
        expect_error(pa.NumericalError, post.update, Phi, np.zeros(4), np.zeros(4))
        expect_error(pa.NumericalError, post.predict, Phi, np.zeros(4))
        expect_error(pa.NumericalError, post.log_likelihood, Phi, np.zeros(4), np.zeros(4))
    # Huge but finite observations overflow the innovation.
    expect_error(pa.PhysalpacaError, post.update, np.ones((4, 3)), np.zeros(4), np.full(4, 1e308))
    expect_error(pa.PhysalpacaError, post.update, np.ones((4, 3)), np.full(4, -1e308), np.full(4, 1e308))
    _assert_post_unchanged(post, snap)


def test_overflow_in_least_squares_is_numerical_error_and_changes_nothing():
    fast = np.array([0.0, 1e200, 0.5, 0.0])
    for cls in LS_FORMS:
        ls = _trained_ls(cls)
        snap = _ls_snapshot(ls)
        # omega^2 (nominal features) or the squared angular acceleration overflows.
        expect_error(pa.NumericalError, ls.update, np.array([0.0, 0.0, 0.5, 1e200]), 0.0, S0)
        if cls is not pa.NominalLeastSquares:
            # The squared finite-difference accelerations overflow.
            expect_error(pa.NumericalError, ls.update, S0, 0.0, np.array([0.0, 0.0, 0.5, -1e200]))
            expect_error(pa.NumericalError, ls.update, S0, 1e300, np.array([0.0, 1e300, 0.5, 1e300]))
        if cls is _friction_ls:
            # The friction column alone, the midpoint cart velocity, overflows.
            expect_error(pa.NumericalError, ls.update, fast, 0.0, fast)
        _assert_ls_unchanged(ls, snap)
    # The frictionless form has no such column.
    ls = _trained_ls(pa.InverseLeastSquares)
    ls.update(fast, 0.0, fast)


def test_log_likelihood_is_never_nan():
    """A score that is NaN would poison change detection: finite inputs give
    a finite (or -inf) log-likelihood, or a refusal."""
    post = pa.Posterior(np.zeros(2), np.eye(2) * 1e300, np.eye(4))
    for Phi, y in [(np.ones((4, 2)), np.ones(4)), (np.full((4, 2), 1e10), np.full(4, 1e300)), (np.ones((4, 2)) * 1e-300, np.full(4, 1e308))]:
        ok, res = call(post.log_likelihood, Phi, np.zeros(4), y)
        if ok:
            assert not math.isnan(res)
        ok, res = call(post.update, Phi, np.zeros(4), y)
        if ok:
            assert math.isfinite(res)


# --------------------------------------------------------------------------
# Fuzz: random mixtures of hostile values at every method
# --------------------------------------------------------------------------

POOL = np.array([NAN, INF, -INF, 1e308, -1e308, -0.0, 0.0, 5e-324, -5e-324, 1e-300, 1e300, 1.0, -2.5, 0.3])


def _wild(rng, shape, p=0.3):
    x = rng.normal(size=shape) * rng.choice([0.1, 1.0, 10.0])
    mask = rng.random(shape) < p
    x[mask] = rng.choice(POOL, size=int(mask.sum()))
    return x


def _wild_scalar(rng, p=0.4):
    return float(rng.choice(POOL)) if rng.random() < p else float(rng.normal() * 3.0)


def _finite_positive(x):
    return math.isfinite(x) and x > 0.0


def _finite_non_negative(x):
    return math.isfinite(x) and x >= 0.0


def test_fuzz_constructors():
    rng = np.random.default_rng(71)
    for _ in range(400):
        v = [_wild_scalar(rng, 0.5) for _ in range(7)]
        if rng.random() < 0.5:
            v = [abs(x) for x in v]
        substeps = int(rng.choice([0, 1, 2, 4]))
        ok, cp = call(pa.CartPole, v[0], v[1], cart_mass=v[2], gravity=v[3], cart_friction=v[4], pivot_damping=v[5], dt=v[6], substeps=substeps)
        valid = (
            all(_finite_positive(x) for x in (v[0], v[1], v[2], v[6]))
            and all(_finite_non_negative(x) for x in (v[3], v[4], v[5]))
            and substeps >= 1
        )
        assert ok == valid, (v, substeps, cp)
        if ok:
            assert (cp.pole_mass, cp.pole_length, cp.cart_mass, cp.gravity) == tuple(v[:4])
            assert (cp.cart_friction, cp.pivot_damping, cp.dt, cp.substeps) == (v[4], v[5], v[6], substeps)
        ok, _ = call(pa.NominalModel, cart_mass=v[0], gravity=v[1], l_est=v[2], dt=v[3])
        assert ok == (_finite_positive(v[0]) and _finite_non_negative(v[1]) and _finite_positive(v[2]) and _finite_positive(v[3]))
        ok, _ = call(pa.InverseLeastSquares, cart_mass=v[0], gravity=v[1], dt=v[3])
        assert ok == (_finite_positive(v[0]) and _finite_non_negative(v[1]) and _finite_positive(v[3]))
        ok, _ = call(pa.Posterior, np.zeros(2), np.eye(2), np.eye(4), forgetting=v[4])
        assert ok == (math.isfinite(v[4]) and 0.0 < v[4] <= 1.0)
        # Matrices with hostile entries: refusal or a valid, finite posterior.
        p = int(rng.integers(1, 5))
        mu = _wild(rng, (p,), 0.15)
        P = random_spd(rng, p, 0.1) * rng.choice([1e-300, 1.0, 1e300])
        if rng.random() < 0.5:
            P = _wild(rng, (p, p), 0.15)
        S = random_spd(rng, 4, 0.01)
        if rng.random() < 0.3:
            S = _wild(rng, (4, 4), 0.15)
        ok, post = call(pa.Posterior, mu, P, S)
        if ok:
            assert np.all(np.isfinite(post.mean)) and np.all(np.isfinite(post.cov))
            np.testing.assert_array_equal(post.cov, post.cov.T)
            assert np.all(np.isfinite(mu))


def test_fuzz_simulator():
    rng = np.random.default_rng(72)
    cps = [pa.CartPole(0.2, 1.0), pa.CartPole(0.05, 2.0, cart_friction=1.0, pivot_damping=0.05, substeps=3, dt=0.1), pa.CartPole(5e-324, 1e308), pa.CartPole(1e308, 5e-324, dt=5e-324)]
    for _ in range(500):
        cp = cps[int(rng.integers(len(cps)))]
        s, f = _wild(rng, (4,)), _wild_scalar(rng)
        ok, out = call(cp.step, s, f)
        if ok:
            assert out.shape == (4,) and np.all(np.isfinite(out))
            assert np.all(np.isfinite(s)) and math.isfinite(f)
        forces = _wild(rng, (int(rng.integers(0, 5)),), 0.2)
        ok, out = call(cp.rollout, s, forces)
        if ok:
            assert out.shape == (forces.size + 1, 4) and np.all(np.isfinite(out))
        call(cp.energy, s)
        n, t = int(rng.integers(1, 4)), int(rng.integers(1, 5))
        params = _wild(rng, (n, int(rng.choice([2, 4]))), 0.2)
        if rng.random() < 0.5:
            params = np.abs(params)
        states0, fb = _wild(rng, (n, 4), 0.1), _wild(rng, (n, t), 0.1)
        keep = [a.copy() for a in (params, states0, fb)]
        kw = dict(dt=abs(_wild_scalar(rng, 0.2)), substeps=int(rng.choice([1, 2])), noise_std=abs(_wild_scalar(rng, 0.2)) * 1e-3, seed=int(rng.integers(0, 2**32)))
        ok, out = call(pa.simulate_batch, params, states0, fb, **kw)
        if ok:
            assert out.shape == (n, t + 1, 4) and np.all(np.isfinite(out))
        for a, k in zip((params, states0, fb), keep):
            np.testing.assert_array_equal(a, k)


def test_fuzz_models_and_least_squares():
    rng = np.random.default_rng(73)
    model = pa.NominalModel(1.2, 9.81, 0.8, 0.05)
    estimators = [_trained_ls(cls) for cls in LS_FORMS] + [cls() for cls in LS_FORMS]
    for _ in range(500):
        s, s2, f = _wild(rng, (4,)), _wild(rng, (4,)), _wild_scalar(rng)
        ok, out = call(model.features, s, f)
        if ok:
            assert out[0].shape == (4, 2) and out[1].shape == (4,)
        for ls in estimators:
            snap = _ls_snapshot(ls)
            ok, res = call(ls.update, s, f, s2)
            if ok:
                assert res is None
                assert ls.count == snap[0] + 1
            else:
                _assert_ls_unchanged(ls, snap)
            for m in _ls_readouts(ls):
                ok, est = call(m)
                if ok:
                    assert est.shape == (2,) and np.all(np.isfinite(est))
                else:
                    assert isinstance(est, pa.PhysalpacaError)


@pytest.mark.parametrize("p", [1, 3, 7])
def test_fuzz_posterior(p):
    rng = np.random.default_rng(74 + p)
    posts = [_posterior(p), _posterior(p, forgetting=0.95)]
    for _ in range(400):
        post = posts[int(rng.integers(2))]
        Phi, b, y = _wild(rng, (4, p), 0.1), _wild(rng, (4,), 0.1), _wild(rng, (4,), 0.1)
        snap = _post_snapshot(post)
        ok, res = call(post.predict, Phi, b)
        if ok:
            assert res[0].shape == (4,) and res[1].shape == (4, 4)
        call(post.log_likelihood, Phi, b, y)
        _assert_post_unchanged(post, snap)
        ok, res = call(post.update, Phi, b, y)
        if ok:
            assert math.isfinite(res)
            assert post.count == snap[2] + 1
            assert np.all(np.isfinite(post.mean)) and np.all(np.isfinite(post.cov))
            assert np.all(np.diag(post.cov) > 0)
            np.testing.assert_array_equal(post.cov, post.cov.T)
        else:
            _assert_post_unchanged(post, snap)
        if rng.random() < 0.05:
            post.reset()
            assert post.count == 0
            np.testing.assert_array_equal(post.mean, post.prior_mean)
            np.testing.assert_array_equal(post.cov, post.prior_cov)


# ---------------------------------------------------------------------------
# The bindings map core errors by kind (physalpaca::ErrorKind), never by
# message text: one case per core error variant reachable from Python.
# ---------------------------------------------------------------------------

_NEAR_SINGULAR = np.array([[1.0, 1.0 - 1e-16], [1.0 - 1e-16, 1.0]])

ERROR_KIND_CASES = [
    # (core variant, exception class, call)
    ("NonFinite", pa.InvalidInputError, lambda: pa.CartPole(0.3, 0.9).step([0.0, 0.0, NAN, 0.0], 0.0)),
    ("InvalidArgument", pa.InvalidInputError, lambda: pa.CartPole(-0.3, 0.9)),
    ("InvalidArgument (change settings)", pa.InvalidInputError, lambda: pa.Estimator.pretrained("adaptive", hazard=2.0)),
    ("NotPositiveDefinite (an argument)", pa.InvalidInputError, lambda: pa.Posterior(np.zeros(2), -np.eye(2), np.eye(4))),
    ("NumericalFailure", pa.NumericalError, lambda: pa.CartPole(0.3, 0.9).step([0.0, 0.0, 0.0, 1e200], 0.0)),
    (
        "Indefinite (formed during the computation)",
        pa.NumericalError,
        lambda: pa.Posterior(np.zeros(2), _NEAR_SINGULAR, 1e-300 * np.eye(4)).update(np.ones((4, 2)), np.zeros(4), np.ones(4)),
    ),
    ("InvalidArgument (friction of a frictionless fit)", pa.InvalidInputError, lambda: pa.InverseLeastSquares().friction_estimate()),
    ("InsufficientExcitation", pa.InsufficientDataError, lambda: pa.InverseLeastSquares().estimate()),
]


@pytest.mark.parametrize("variant, exc, call", ERROR_KIND_CASES, ids=[c[0] for c in ERROR_KIND_CASES])
def test_each_core_error_kind_raises_its_exception_class(variant, exc, call):
    with pytest.raises(pa.PhysalpacaError) as info:
        call()
    # Exactly this class: not a sibling, not only the base class.
    assert type(info.value) is exc, f"{variant}: {type(info.value).__name__}"


def test_a_refused_model_is_a_weights_error_and_a_refused_setting_is_not(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00not json")
    with pytest.raises(pa.WeightsError, match="not a safetensors file"):
        pa.Estimator.from_file(bad)
    with pytest.raises(pa.InvalidInputError, match="threshold"):
        pa.Estimator.pretrained("alpaca", threshold=1.5)


def test_simulate_batch_refuses_a_negative_actuator_lag():
    params = np.array([[0.2, 1.0, 0.0, 0.0, 0.0, 0.05]] * 3)
    params[2, 5] = -0.1
    expect_named_value_error(pa.simulate_batch, params, np.zeros((3, 4)), np.ones((3, 4)), argument=("params[2]", "tau"))
