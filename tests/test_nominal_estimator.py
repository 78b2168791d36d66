"""The Bayesian form of ``nominal-ls`` (``Estimator.nominal``,
``Estimator.pretrained("nominal-ls")``): the nominal block alone with a
stated prior and noise model, so that it runs with change detection."""

from __future__ import annotations

import numpy as np
import pytest

import physalpaca


def uniform_prior(m=(0.1, 0.5), l=(0.5, 1.5)):
    """Moments of [m_p, m_p·l] for independent uniform m_p, l (numpy, independent of the core)."""
    em, vm = np.mean(m), (m[1] - m[0]) ** 2 / 12
    el, vl = np.mean(l), (l[1] - l[0]) ** 2 / 12
    em2, el2 = vm + em**2, vl + el**2
    mean = np.array([em, em * el])
    c01 = em2 * el - em**2 * el
    return mean, np.array([[vm, c01], [c01, em2 * el2 - em**2 * el**2]])


def rollout(pairs, T, change, seed, noise=1e-3):
    """Observed states (T+1, 4) and forces (T,): parameters pairs[0] until
    transition ``change``, pairs[1] after."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * 0.05
    w, f, p = rng.uniform(0.2, 1, 6), rng.uniform(0.1, 2, 6), rng.uniform(0, 2 * np.pi, 6)
    forces = 10 * sum(wi * np.sin(2 * np.pi * fi * t + pi) for wi, fi, pi in zip(w / w.sum(), f, p))
    s0 = np.array([[rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-np.pi, np.pi), rng.uniform(-2, 2)]])
    a = physalpaca.simulate_batch([pairs[0]], s0, forces[None, :change], substeps=4)[0]
    b = physalpaca.simulate_batch([pairs[1]], a[-1:], forces[None, change:], substeps=4)[0]
    clean = np.concatenate([a, b[1:]])
    return clean + noise * rng.standard_normal(clean.shape), forces


def test_pretrained_nominal_is_the_posterior_over_the_nominal_block():
    states, forces = rollout([(0.3, 0.9)] * 2, 60, 60, seed=0)
    est = physalpaca.Estimator.pretrained("nominal-ls")
    assert (est.variant, est.dim, est.max_hypotheses) == ("nominal-ls", 2, 1)
    assert est.metadata["variant"] == "nominal-ls"
    mean0, cov0 = uniform_prior()
    np.testing.assert_allclose(est.prior()[0], mean0, rtol=1e-12)
    np.testing.assert_allclose(est.prior()[1], cov0, rtol=1e-12)
    noise = est.noise_cov
    np.testing.assert_array_equal(noise, noise.T)
    assert np.all(np.linalg.eigvalsh(noise) > 0)
    ref = physalpaca.Posterior(mean0, cov0, noise)
    model = physalpaca.NominalModel()
    out = est.run(states, forces)
    for k in range(60):
        Phi, phi = model.features(states[k], forces[k])
        ll = ref.update(Phi, phi, states[k + 1] - states[k])
        assert out["log_likelihood"][k] == pytest.approx(ll, rel=1e-12, abs=1e-12)
        th = ref.mean
        np.testing.assert_allclose(out["params_mean"][k], [th[0], th[1] / th[0]], rtol=1e-12)
    np.testing.assert_allclose(est.posterior()[0], ref.mean, rtol=1e-12)
    np.testing.assert_allclose(est.posterior()[1], ref.cov, rtol=1e-10, atol=1e-18)
    Phi, phi = est.features(states[0], forces[0])
    np.testing.assert_array_equal(Phi, model.features(states[0], forces[0])[0])
    assert Phi.shape == (4, 2)


def test_update_equals_run_and_reset():
    states, forces = rollout([(0.2, 0.8), (0.45, 1.3)], 40, 20, seed=1)
    est = physalpaca.Estimator.pretrained("nominal-ls", max_hypotheses=4)
    steps = [est.update(states[k], forces[k], states[k + 1]) for k in range(40)]
    est.reset()
    assert est.count == 0
    out = est.run(states, forces)
    assert est.count == 40
    np.testing.assert_array_equal(out["change_prob"], [s.change_prob for s in steps])
    np.testing.assert_array_equal(out["params_mean"], np.array([s.params_mean for s in steps]))


def test_detection_follows_a_change_that_the_plain_posterior_averages():
    # The nominal block is biased even without a change, so the reference is
    # an oracle restart that sees only the transitions after the change.
    ratios = []
    for seed in range(12):
        states, forces = rollout([(0.2, 0.8), (0.45, 1.3)], 200, 100, seed=seed)
        plain = physalpaca.Estimator.pretrained("nominal-ls")
        cpd = physalpaca.Estimator.pretrained("nominal-ls", max_hypotheses=16)
        oracle = physalpaca.Estimator.pretrained("nominal-ls")
        plain.run(states, forces)
        out = cpd.run(states, forces)
        oracle.run(states[100:], forces[100:])
        assert not out["change_detected"][:100].any(), f"seed {seed}: false alarm before the change"
        o = oracle.posterior()[0]
        ratios.append(np.linalg.norm(cpd.posterior()[0] - o) / np.linalg.norm(plain.posterior()[0] - o))
    assert np.median(ratios) < 0.3, ratios


def test_custom_models_and_refusals():
    mean, cov = uniform_prior((0.2, 0.4), (0.8, 1.0))
    est = physalpaca.Estimator.nominal(prior_mean=mean, prior_cov=cov, noise_cov=1e-2 * np.eye(4), dt=0.02,
                                       max_hypotheses=32, forgetting=0.99)
    assert est.dt == 0.02 and est.max_hypotheses == 32
    np.testing.assert_array_equal(est.noise_cov, 1e-2 * np.eye(4))
    with pytest.raises(physalpaca.InvalidInputError, match="prior_cov"):
        physalpaca.Estimator.nominal(prior_cov=-np.eye(2))
    with pytest.raises(physalpaca.InvalidInputError, match="noise_cov"):
        physalpaca.Estimator.nominal(noise_cov=np.eye(3))
    with pytest.raises(physalpaca.InvalidInputError, match="prior_mean"):
        physalpaca.Estimator.nominal(prior_mean=[0.3, np.nan])
    with pytest.raises(physalpaca.InvalidInputError, match="max_hypotheses"):
        physalpaca.Estimator.nominal(max_hypotheses=5)
    with pytest.raises(physalpaca.InvalidInputError, match="hazard"):
        physalpaca.Estimator.pretrained("nominal-ls", hazard=1.5)
    with pytest.raises(physalpaca.InvalidInputError, match="dt"):
        physalpaca.Estimator.nominal(dt=0.0)
    s = np.array([0.0, 0.1, 0.5, 0.2])
    est.update(s, 1.0, s + 0.01)
    before = est.posterior()
    with pytest.raises(physalpaca.InvalidInputError, match="next_state"):
        est.update(s, 1.0, [0.0, np.inf, 0.0, 0.0])
    with pytest.raises(physalpaca.InvalidInputError, match="force"):
        est.update(s, np.nan, s)
    after = est.posterior()
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])
    assert est.count == 1
