"""The unknown noise scale (docs/design.md#unknown-noise-scale): the Student-t
predictive against scipy, the learned scale, the options and their refusals,
and the alarm onsets."""

import math

import numpy as np
import pytest
from scipy import stats

import physalpaca
from conftest import random_rollout, names_argument


def rollout(m_p=0.3, l=0.9, T=60, seed=0, noise=1e-3):
    return random_rollout(m_p, l, T, seed, noise)


@pytest.mark.parametrize("name", ["adaptive", "alpaca", "nominal-ls"])
def test_the_predictive_is_scipys_multivariate_t(name):
    states, forces = rollout(T=40, seed=1, noise=3e-3)
    est = physalpaca.Estimator.pretrained(name, noise="scaled", scale_shape=2.5, scale_rate=2.0, scale_discount=0.95)
    assert est.noise == "scaled"
    for k in range(len(forces)):
        up = est.update(states[k], forces[k], states[k + 1])
        nu = up.dof
        # ν = 2·δ·a, and a tends to 2/(1 − δ) = 40.
        assert 2.0 < nu <= 2 * 0.95 * 40 + 1e-9
        # pred_cov is the t's covariance: shape · ν / (ν − 2).
        shape = up.pred_cov * (nu - 2.0) / nu
        y = states[k + 1] - states[k]
        direct = stats.multivariate_t(loc=up.pred_mean, shape=shape, df=nu).logpdf(y)
        assert up.log_likelihood == pytest.approx(direct, rel=1e-9, abs=1e-9)


def test_the_scale_is_learned_and_the_intervals_stay_honest_at_ten_times_the_training_noise():
    hits_known, hits_scaled, n = 0, 0, 0
    for seed in range(6):
        states, forces = rollout(T=150, seed=10 + seed, noise=1e-2)
        known = physalpaca.Estimator.pretrained("adaptive", noise="known").run(states, forces)
        scaled = physalpaca.Estimator.pretrained("adaptive", noise="scaled").run(states, forces)
        y = np.diff(states, axis=0)
        for out, name in ((known, "known"), (scaled, "scaled")):
            z = np.abs(y - out["pred_mean"])[20:] / np.sqrt(np.einsum("tii->ti", out["pred_cov"]))[20:]
            hits = int((z < 1.645).sum())
            if name == "known":
                hits_known += hits
            else:
                hits_scaled += hits
        n += z.size
        # The trained Σ_ε is the base of a scale learned over σ ∈ [1e-3, 1e-2] (about σ = 2.5e-3
        # on the position rows): at σ = 1e-2 the scale must come out far above 1.
        assert scaled["noise_scale"][-1] > 10.0
        assert np.all(np.isinf(known["dof"])) and np.all(known["noise_scale"] == 1.0)
    cov_known, cov_scaled = hits_known / n, hits_scaled / n
    # Per-coordinate 90% intervals: collapsed with the trained noise, close to
    # nominal with the learned scale (the scale is one number for all four
    # rows, so a row can be off; the band allows it).
    assert cov_known < 0.5, cov_known
    assert 0.75 < cov_scaled < 0.99, cov_scaled


def test_the_recorded_noise_model_is_the_default_and_known_noise_an_option():
    states, forces = rollout(T=30, seed=2)
    # Every shipped model was trained with the scale and records it (run as trained: noise-form's choice).
    est = physalpaca.Estimator.pretrained("adaptive")
    assert est.noise == "scaled" and est.metadata["noise_model"] == "scaled"
    a = est.run(states, forces)
    b = physalpaca.Estimator.pretrained("adaptive", noise="scaled").run(states, forces)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    known = physalpaca.Estimator.pretrained("adaptive", noise="known")
    assert known.noise == "known"
    c = known.run(states, forces)
    assert np.all(np.isinf(c["dof"])) and np.all(c["noise_scale"] == 1.0) and np.all(np.isfinite(a["dof"]))


def test_process_noise_keeps_the_parameter_intervals_open():
    states, forces = rollout(T=300, seed=3)
    std = {}
    for q in (0.0, 1e-3):
        # The belief's own spread: the physical floor would add a constant to both.
        out = physalpaca.Estimator.pretrained("adaptive", process_noise=q, physical_floor="none").run(states, forces)
        std[q] = out["params_std"][-1]
    assert np.all(std[1e-3] > 2 * std[0.0]), std


@pytest.mark.parametrize(
    "kwargs, argument, exc",
    [
        ({"noise": "gaussian"}, "noise", physalpaca.InvalidInputError),
        ({"scale_shape": 3.0}, "scale_shape", physalpaca.InvalidInputError),  # needs noise="scaled"
        ({"noise": "scaled", "scale_shape": 0.5}, "scale_shape", physalpaca.InvalidInputError),
        ({"noise": "scaled", "scale_rate": -1.0}, "scale_rate", physalpaca.InvalidInputError),
        ({"noise": "scaled", "scale_discount": 1.5}, "scale_discount", physalpaca.InvalidInputError),
        ({"process_noise": -1e-3}, "process_noise", physalpaca.InvalidInputError),
        ({"process_noise": math.nan}, "process_noise", physalpaca.InvalidInputError),
        ({"hazard": "often"}, "hazard", TypeError),
        ({"max_hypothesis": 16}, "max_hypothesis", TypeError),  # a typo of an option
    ],
)
@pytest.mark.parametrize("constructor", ["pretrained", "from_file", "nominal"])
def test_refused_options_name_the_option(kwargs, argument, exc, constructor):
    if constructor == "pretrained":
        call = lambda: physalpaca.Estimator.pretrained("adaptive", **kwargs)  # noqa: E731
    elif constructor == "from_file":
        from pathlib import Path

        path = Path(__file__).resolve().parents[1] / "crates" / "physalpaca" / "weights" / "adaptive.safetensors"
        call = lambda: physalpaca.Estimator.from_file(path, **kwargs)  # noqa: E731
    else:
        call = lambda: physalpaca.Estimator.nominal(**kwargs)  # noqa: E731
    with pytest.raises(exc) as info:
        call()
    assert names_argument(str(info.value), argument), str(info.value)


def test_alarms_are_onsets():
    states_a, forces_a = rollout(m_p=0.2, l=0.7, T=150, seed=4)
    states_b, forces_b = rollout(m_p=0.45, l=1.3, T=150, seed=5)
    # The pole changes at step 150; the second run continues from its own start.
    states = np.concatenate([states_a, states_b[1:] - states_b[0] + states_a[-1]])
    forces = np.concatenate([forces_a, forces_b])
    for noise in ("known", "scaled"):
        est = physalpaca.Estimator.pretrained("adaptive", max_hypotheses=16, noise=noise)
        out = est.run(states, forces)
        onsets = np.flatnonzero(out["change_detected"])
        assert np.all(out["change_prob"][onsets] > 0.9)
        assert np.all(np.diff(onsets) > 3), onsets  # at least window + 1 apart
        above = out["change_prob"] > 0.9
        assert above.sum() > len(onsets) or len(onsets) == 0


@pytest.mark.parametrize("name", ["adaptive-orth", "adaptive-friction", "alpaca"])
def test_the_plug_in_default_runs_a_noise_free_rollout_with_change_detection(name):
    # The plug-in form's scale is floored (design §6): on a clean rollout a
    # young hypothesis drove it to zero, and adaptive-orth's K = 16 update
    # went non-finite at step 298 of this rollout.
    rng = np.random.default_rng(1)
    plant = physalpaca.CartPole(pole_mass=0.3, pole_length=0.8, dt=0.05, substeps=4)
    t = 0.05 * np.arange(1000)
    forces = np.clip(sum(a * np.sin(w * t + p) for a, w, p in
                         zip(rng.uniform(1, 3, 5), rng.uniform(0.5, 6, 5), rng.uniform(0, 6.3, 5))), -10.0, 10.0)
    states = plant.rollout([0.0, 0.0, 0.3, 0.0], forces)
    est = physalpaca.Estimator.pretrained(name, max_hypotheses=16)
    assert est.noise == "plugin"
    out = est.run(states, forces)
    assert np.all(np.isfinite(out["log_likelihood"])) and np.all(out["noise_scale"] > 0)
    assert np.all(np.isfinite(out["pred_mean"])) and np.all(np.isfinite(out["pred_cov"]))
