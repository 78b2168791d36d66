"""Posterior against closed-form Bayesian linear regression (docs/design.md#4-posterior-update)."""

import numpy as np
import pytest

import physalpaca as pa
from conftest import info_form, kalman_update, mvn_logpdf, random_spd, rel_err

DIMS = [1, 3, 7, 34]


def make_data(seed, p, n):
    rng = np.random.default_rng(seed)
    mu0 = rng.normal(size=p)
    P0 = random_spd(rng, p, 0.1)
    Se = random_spd(rng, 4, 0.01)
    theta = rng.normal(size=p)
    obs = []
    for _ in range(n):
        Phi = rng.normal(size=(4, p))
        b = rng.normal(size=4)
        y = Phi @ theta + b + 0.1 * rng.normal(size=4)
        obs.append((Phi, b, y))
    return mu0, P0, Se, obs


def test_constructor_properties():
    mu0, P0, Se, _ = make_data(1, 3, 0)
    post = pa.Posterior(mu0, P0, Se)
    assert post.dim == 3 and isinstance(post.dim, int)
    assert post.count == 0 and isinstance(post.count, int)
    assert post.forgetting == 1.0
    for arr, want in [(post.mean, mu0), (post.prior_mean, mu0), (post.cov, P0), (post.prior_cov, P0), (post.noise_cov, Se)]:
        assert isinstance(arr, np.ndarray) and arr.dtype == np.float64 and arr.shape == want.shape
        np.testing.assert_array_equal(arr, want)
    assert pa.Posterior(mu0, P0, Se, forgetting=0.9).forgetting == 0.9


@pytest.mark.parametrize("p", DIMS)
def test_recursive_equals_information_form(p):
    mu0, P0, Se, obs = make_data(100 + p, p, 50)
    post = pa.Posterior(mu0, P0, Se)
    for n, (Phi, b, y) in enumerate(obs, start=1):
        post.update(Phi, b, y)
        assert post.count == n
        if n in (1, 2, 5, 20, 50):
            mean, cov = info_form(mu0, P0, Se, obs[:n])
            assert post.mean.shape == (p,) and post.cov.shape == (p, p)
            assert rel_err(post.mean, mean) < 1e-9, n
            assert rel_err(post.cov, cov) < 1e-9, n
            # Stored exactly symmetric.
            np.testing.assert_array_equal(post.cov, post.cov.T)


@pytest.mark.parametrize("p", DIMS)
def test_step_by_step_kalman_update_and_log_likelihood(p):
    mu0, P0, Se, obs = make_data(200 + p, p, 30)
    post = pa.Posterior(mu0, P0, Se)
    mu, P = mu0.copy(), P0.copy()
    for k, (Phi, b, y) in enumerate(obs):
        # Predictive before the update.
        S = Phi @ P @ Phi.T + Se
        m, c = post.predict(Phi, b)
        assert m.shape == (4,) and c.shape == (4, 4) and m.dtype == c.dtype == np.float64
        assert rel_err(m, Phi @ mu + b) < 1e-10
        assert rel_err(c, S) < 1e-10
        direct = mvn_logpdf(y, Phi @ mu + b, S)
        ll = post.log_likelihood(Phi, b, y)
        assert isinstance(ll, float)
        assert abs(ll - direct) < 1e-10 * max(1.0, abs(direct))
        # predict / log_likelihood leave the belief alone.
        assert post.count == k
        # The update returns the log-likelihood under the prediction before it.
        ret = post.update(Phi, b, y)
        assert isinstance(ret, float)
        assert abs(ret - direct) < 1e-10 * max(1.0, abs(direct))
        assert abs(ret - ll) < 1e-12 * max(1.0, abs(ll))
        mu, P = kalman_update(mu, P, Se, Phi, b, y)
        assert rel_err(post.mean, mu) < 1e-10, k
        assert rel_err(post.cov, P) < 1e-10, k
        assert post.count == k + 1


def test_one_direct_observation_by_hand():
    """One parameter seen directly in the first output: mean 2*1/(1+1) = 1, variance 1/2."""
    post = pa.Posterior(np.zeros(1), np.eye(1), np.eye(4))
    Phi = np.array([[1.0], [0.0], [0.0], [0.0]])
    m, c = post.predict(Phi, np.zeros(4))
    np.testing.assert_array_equal(m, np.zeros(4))
    np.testing.assert_allclose(c, np.diag([2.0, 1.0, 1.0, 1.0]), rtol=0, atol=1e-15)
    ll = post.update(Phi, np.zeros(4), np.array([2.0, 0.0, 0.0, 0.0]))
    assert abs(post.mean[0] - 1.0) < 1e-15 and abs(post.cov[0, 0] - 0.5) < 1e-15
    want = -0.5 * 4.0 / 2.0 - 0.5 * np.log(2.0) - 2.0 * np.log(2.0 * np.pi)
    assert abs(ll - want) < 1e-14


def test_phi_orientation_and_offset():
    """Phi is (4, P) row-major as NumPy gives it (a transposed or column-major
    read would mix up the parameters), and b is subtracted, not added."""
    rng = np.random.default_rng(3)
    mu0 = np.array([1.0, -2.0, 0.5])
    post = pa.Posterior(mu0, np.diag([1.0, 2.0, 3.0]), 0.1 * np.eye(4))
    Phi = np.arange(12.0).reshape(4, 3) - 5.0
    b = rng.normal(size=4)
    m, _ = post.predict(Phi, b)
    np.testing.assert_allclose(m, Phi @ mu0 + b, rtol=1e-14, atol=1e-14)
    # Same data, column-major memory: same answer.
    m2, c2 = post.predict(np.asfortranarray(Phi), b)
    m1, c1 = post.predict(Phi, b)
    np.testing.assert_array_equal(m1, m2)
    np.testing.assert_array_equal(c1, c2)


@pytest.mark.parametrize("p", [2, 5])
@pytest.mark.parametrize("lam", [0.9, 0.5])
def test_forgetting_inflates_before_each_update(p, lam):
    mu0, P0, Se, obs = make_data(300 + p, p, 20)
    post = pa.Posterior(mu0, P0, Se, forgetting=lam)
    assert post.forgetting == lam
    # Its first step equals exact regression from the inflated prior.
    twin = pa.Posterior(mu0, P0 / lam, Se)
    Phi, b, y = obs[0]
    assert rel_err(post.predict(Phi, b)[1], twin.predict(Phi, b)[1]) < 1e-12
    mu, P = mu0.copy(), P0.copy()
    # Information form with forgetting: P <- P / lambda is info <- lambda * info
    # (and eta = info @ mean scales alike), then the observation adds.
    info = np.linalg.inv(P0)
    eta = info @ mu0
    Sei = np.linalg.inv(Se)
    for k, (Phi, b, y) in enumerate(obs):
        S = Phi @ (P / lam) @ Phi.T + Se
        m, c = post.predict(Phi, b)
        assert rel_err(m, Phi @ mu + b) < 1e-10
        assert rel_err(c, S) < 1e-10
        direct = mvn_logpdf(y, Phi @ mu + b, S)
        assert abs(post.log_likelihood(Phi, b, y) - direct) < 1e-10 * max(1.0, abs(direct))
        ret = post.update(Phi, b, y)
        assert abs(ret - direct) < 1e-10 * max(1.0, abs(direct))
        mu, P = kalman_update(mu, P, Se, Phi, b, y, forgetting=lam)
        info = lam * info + Phi.T @ Sei @ Phi
        eta = lam * eta + Phi.T @ Sei @ (y - b)
        cov_info = np.linalg.inv(info)
        assert rel_err(post.mean, cov_info @ eta) < 1e-10, k
        assert rel_err(post.cov, cov_info) < 1e-10, k
        # The hand-written gain form loses a little to cancellation when
        # lambda is small (measured 1.7e-10 at lambda = 0.5), hence 1e-9.
        assert rel_err(post.mean, mu) < 1e-9, k
        assert rel_err(post.cov, P) < 1e-9, k
    # Without information the belief widens by exactly 1/lambda per step.
    before_mean, before_cov = post.mean, post.cov
    post.update(np.zeros((4, p)), np.zeros(4), np.zeros(4))
    np.testing.assert_array_equal(post.mean, before_mean)
    assert rel_err(post.cov, before_cov / lam) < 1e-14


def test_no_forgetting_is_exact_regression():
    mu0, P0, Se, obs = make_data(7, 4, 10)
    a = pa.Posterior(mu0, P0, Se)
    b = pa.Posterior(mu0, P0, Se, forgetting=1.0)
    for Phi, bb, y in obs:
        assert a.update(Phi, bb, y) == b.update(Phi, bb, y)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)
    # Zero information does not change the belief without forgetting.
    m, c = a.mean, a.cov
    a.update(np.zeros((4, 4)), np.zeros(4), np.zeros(4))
    np.testing.assert_array_equal(a.mean, m)
    np.testing.assert_array_equal(a.cov, c)


@pytest.mark.parametrize("lam", [1.0, 0.8])
def test_reset_returns_to_prior(lam):
    mu0, P0, Se, obs = make_data(8, 3, 12)
    post = pa.Posterior(mu0, P0, Se, forgetting=lam)
    first = [post.update(*o) for o in obs]
    m1, c1 = post.mean, post.cov
    assert post.count == 12
    assert np.max(np.abs(m1 - mu0)) > 1e-3
    post.reset()
    assert post.count == 0
    assert post.forgetting == lam
    np.testing.assert_array_equal(post.mean, mu0)
    np.testing.assert_array_equal(post.cov, P0)
    np.testing.assert_array_equal(post.prior_mean, mu0)
    np.testing.assert_array_equal(post.prior_cov, P0)
    np.testing.assert_array_equal(post.noise_cov, Se)
    # And the same data give the same results again, bit for bit.
    second = [post.update(*o) for o in obs]
    assert first == second
    np.testing.assert_array_equal(post.mean, m1)
    np.testing.assert_array_equal(post.cov, c1)


def test_arrays_out_are_copies_and_inputs_are_not_kept():
    mu0, P0, Se, obs = make_data(9, 3, 1)
    mu_in, P_in, S_in = mu0.copy(), P0.copy(), Se.copy()
    post = pa.Posterior(mu_in, P_in, S_in)
    mu_in[:] = 99.0
    P_in[:] = 99.0
    S_in[:] = 99.0
    np.testing.assert_array_equal(post.prior_mean, mu0)
    np.testing.assert_array_equal(post.cov, P0)
    np.testing.assert_array_equal(post.noise_cov, Se)
    for name in ("mean", "cov", "prior_mean", "prior_cov", "noise_cov"):
        arr = getattr(post, name)
        want = arr.copy()
        try:
            arr[...] = -7.0
        except ValueError:
            pass  # read-only is fine too
        np.testing.assert_array_equal(getattr(post, name), want)
    Phi, b, y = obs[0]
    keep = [Phi.copy(), b.copy(), y.copy()]
    post.update(Phi, b, y)
    for a, k in zip((Phi, b, y), keep):
        np.testing.assert_array_equal(a, k)


def test_identity_prior_and_symmetric_input_are_stored_exactly():
    post = pa.Posterior([0.5, -0.5], [[2.0, 0.3], [0.3, 1.0]], np.eye(4))
    np.testing.assert_array_equal(post.prior_cov, np.array([[2.0, 0.3], [0.3, 1.0]]))
    np.testing.assert_array_equal(post.mean, np.array([0.5, -0.5]))


def test_log_likelihood_prefers_the_right_parameters():
    """Sign sanity: after learning, the observation the model generated scores
    higher than a shifted one."""
    mu0, P0, Se, obs = make_data(10, 3, 40)
    post = pa.Posterior(mu0, P0, Se)
    for o in obs[:-1]:
        post.update(*o)
    Phi, b, y = obs[-1]
    assert post.log_likelihood(Phi, b, y) > post.log_likelihood(Phi, b, y + 1.0)
