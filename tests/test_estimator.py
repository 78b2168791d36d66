"""The meta-learned estimator from Python: shipped models, files, results,
refusals. The numbers themselves are checked against torch in test_parity.py."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest

import physalpaca
from conftest import assert_student_t_intervals, random_rollout, ref_shaped_noise

WEIGHTS = Path(__file__).resolve().parents[1] / "crates" / "physalpaca" / "weights"
# The shipped set, pinned on purpose (the bindings' tests do not import the
# training package, whose variants.SHIPPED is the list everything else uses):
# adding or dropping an embedded model must change this line too.
SHIPPED = ["adaptive", "adaptive-friction", "adaptive-orth", "alpaca", "residual"]


def rollout(m_p=0.3, l=0.9, T=40, seed=0, noise=1e-3):
    return random_rollout(m_p, l, T, seed, noise)


def test_every_shipped_model_is_embedded():
    names = physalpaca.Estimator.pretrained_names()
    assert sorted(n for n in names if n != "nominal-ls") == SHIPPED
    assert "nominal-ls" in names  # the nominal block alone, test_nominal_estimator.py
    states, forces = rollout(T=1)
    for name in SHIPPED:
        est = physalpaca.Estimator.pretrained(name)
        assert est.dt == 0.05
        meta = est.metadata
        # P: the n_phi network weights, plus θ_nom = [m_p, m_p·l] first where
        # the model reads out physical parameters (the adaptive variants).
        physical = np.isfinite(est.update(states[0], forces[0], states[1]).params_mean).all()
        assert est.dim == meta["n_phi"] + (2 if physical else 0)
        assert meta["format_version"] == 1
        assert meta["variant"] == est.variant
        assert meta["command"].startswith("physalpaca-train fit")
        assert (WEIGHTS / f"{name}.safetensors").stat().st_size < 1_000_000


def test_embedded_equals_file():
    states, forces = rollout()
    for name in SHIPPED:
        a = physalpaca.Estimator.pretrained(name).run(states, forces)
        b = physalpaca.Estimator.from_file(WEIGHTS / f"{name}.safetensors").run(states, forces)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


def test_update_and_run_agree_and_shapes():
    states, forces = rollout(T=25)
    for name in ["adaptive", "alpaca"]:
        est = physalpaca.Estimator.pretrained(name)
        steps = [est.update(states[k], forces[k], states[k + 1]) for k in range(25)]
        post_a = est.posterior()
        est.reset()
        assert est.count == 0
        run = est.run(states, forces)
        assert run["pred_mean"].shape == (25, 4) and run["pred_cov"].shape == (25, 4, 4)
        assert run["params_mean"].shape == (25, 2) and run["params_std"].shape == (25, 2)
        np.testing.assert_array_equal(run["pred_mean"], np.array([s.pred_mean for s in steps]))
        np.testing.assert_array_equal(run["pred_cov"], np.array([s.pred_cov for s in steps]))
        np.testing.assert_array_equal(run["params_mean"], np.array([s.params_mean for s in steps]))
        np.testing.assert_array_equal(run["log_likelihood"], np.array([s.log_likelihood for s in steps]))
        np.testing.assert_array_equal(est.posterior()[0], post_a[0])
        if name == "alpaca":
            assert np.isnan(run["params_mean"]).all()
        else:
            assert np.isfinite(run["params_mean"]).all() and (run["params_std"] > 0).all()


def test_an_update_reads_as_a_mapping_like_the_force_space_dict():
    """`Update` answers `u[key]`, `keys()`, `in`, `len` and `dict(u)` with
    `run`'s keys, so that code reads an `Estimator` and a
    `ForceSpaceEstimator` update alike by key (the latter returns a dict
    whose keys include all of these)."""
    states, forces = rollout(T=3)
    est = physalpaca.Estimator.pretrained("adaptive", max_hypotheses=4)
    u = est.update(states[0], forces[0], states[1])
    keys = u.keys()
    assert sorted(keys) == sorted(est.run(states, forces).keys()) and len(u) == len(keys) == 15
    as_dict = dict(u)
    for key in keys:
        assert key in u
        value = getattr(u, key)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(u[key], value)
            np.testing.assert_array_equal(as_dict[key], value)
        else:
            assert u[key] == value == as_dict[key]
    assert "friction" not in u
    with pytest.raises(KeyError, match="params_median"):
        u["params_medain"]
    force = physalpaca.ForceSpaceEstimator(max_hypotheses=4).update(states[0], forces[0], states[1])
    assert set(keys) <= set(force.keys())
    # The read-out and the detector's keys mean the same there; `pred_*` are
    # in the force space's two rows (its `pred_state` is the increment's).
    for key in keys:
        if not key.startswith("pred_"):
            assert np.shape(force[key]) == np.shape(u[key]), key


def test_parameter_intervals_are_the_beliefs_quantiles():
    states, forces = rollout(T=60)
    z90 = 1.6448536269514722
    # One Gaussian belief (K = 1, known noise): mean ± 1.645 std, as the update reports it.
    est = physalpaca.Estimator.pretrained("adaptive", noise="known")
    run = est.run(states, forces)
    mean, std = run["params_mean"], run["params_std"]
    np.testing.assert_allclose(run["params_lo"], mean - z90 * std, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(run["params_hi"], mean + z90 * std, rtol=1e-12, atol=1e-15)
    est.reset()
    upd = [est.update(states[k], forces[k], states[k + 1]) for k in range(60)][-1]
    np.testing.assert_array_equal(upd.params_lo, run["params_lo"][-1])
    np.testing.assert_array_equal(upd.params_hi, run["params_hi"][-1])
    # A Student-t belief and a mixture: still an interval around the estimate, never the Gaussian one.
    for options in ({"noise": "scaled"}, {"noise": "scaled", "max_hypotheses": 16}, {"max_hypotheses": 16}):
        r = physalpaca.Estimator.pretrained("adaptive", **options).run(states, forces)
        lo, hi = r["params_lo"], r["params_hi"]
        assert np.isfinite(lo).all() and np.isfinite(hi).all(), options
        assert (lo < hi).all() and (lo[5:] < r["params_mean"][5:]).all() and (r["params_mean"][5:] < hi[5:]).all(), options
        gauss = 2 * z90 * r["params_std"]
        assert np.abs((hi - lo) / gauss - 1).max() > 1e-6, options
    # Variants without a physical block report NaN.
    r = physalpaca.Estimator.pretrained("alpaca").run(states, forces)
    assert np.isnan(r["params_lo"]).all() and np.isnan(r["params_hi"]).all() and np.isnan(r["params_median"]).all()


@pytest.mark.parametrize("options", [{}, {"noise": "scaled"}, {"max_hypotheses": 16}, {"noise": "scaled", "max_hypotheses": 16}])
def test_the_median_is_the_mean_of_one_hypothesis_and_inside_the_interval(options):
    states, forces = rollout(T=120)
    est = physalpaca.Estimator.pretrained("adaptive", **options)
    r = est.run(states, forces)
    med, lo, hi = r["params_median"], r["params_lo"], r["params_hi"]
    assert ((lo < med) & (med < hi)).all(), options
    if options.get("max_hypotheses", 1) == 1:
        np.testing.assert_array_equal(med, r["params_mean"])
    else:
        # Half of the mixture on each side: not the mean, which the spread of the hypotheses moves.
        assert np.abs(med - r["params_mean"]).max() > 0, options
    est.reset()
    upd = [est.update(states[k], forces[k], states[k + 1]) for k in range(len(forces))][-1]
    np.testing.assert_array_equal(upd.params_median, med[-1])



def test_prediction_intervals_are_the_predictives_quantiles():
    """One Student-t (K = 1, scaled noise): its own 5%/95% quantiles, scipy's t.ppf
    (to the Cornish-Fisher expansion's 3e-4 at ν ≥ 4). One Gaussian: mean ± 1.645 sd.
    A mixture (K = 16): inside the moment-matched ± 1.645 sd wherever young
    hypotheses widen pred_cov, and the update reports the run's last row."""
    pytest.importorskip("scipy.stats")
    states, forces = rollout(T=60)
    z90 = 1.6448536269514722
    r = physalpaca.Estimator.pretrained("adaptive", noise="known").run(states, forces)
    sd = np.sqrt(np.diagonal(r["pred_cov"], axis1=1, axis2=2))
    np.testing.assert_allclose(r["pred_lo"], r["pred_mean"] - z90 * sd, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(r["pred_hi"], r["pred_mean"] + z90 * sd, rtol=1e-12, atol=1e-15)
    assert_student_t_intervals(physalpaca.Estimator.pretrained("adaptive", noise="scaled").run(states, forces))
    est = physalpaca.Estimator.pretrained("adaptive", noise="scaled", max_hypotheses=16)
    r = est.run(states, forces)
    lo, hi, mean = r["pred_lo"], r["pred_hi"], r["pred_mean"]
    assert np.isfinite(lo).all() and (lo < mean).all() and (mean < hi).all()
    gauss = 2 * z90 * np.sqrt(np.diagonal(r["pred_cov"], axis1=1, axis2=2))
    assert ((hi - lo) < gauss).mean() > 0.5
    est.reset()
    u = [est.update(states[k], forces[k], states[k + 1]) for k in range(60)][-1]
    np.testing.assert_array_equal(u.pred_lo, lo[-1])
    np.testing.assert_array_equal(u.pred_hi, hi[-1])


def test_first_prediction_is_the_prior_predictive():
    states, forces = rollout(T=3)
    # The Gaussian prior predictive (known noise; the learned scale's is a Student-t: test_noise_scale.py).
    est = physalpaca.Estimator.pretrained("adaptive", noise="known")
    Phi, b = est.features(states[0], forces[0])
    mu0, P0 = est.prior()
    assert Phi.shape == (4, 34) and b.shape == (4,)
    # The nominal block is docs/design.md#2-nominal-model-and-baselines: Δx and Δθ rows have no parameter.
    np.testing.assert_array_equal(Phi[[0, 2], :2], 0.0)
    nPhi, nphi = physalpaca.NominalModel().features(states[0], forces[0])
    np.testing.assert_allclose(Phi[:, :2], nPhi, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(b, nphi, rtol=1e-12, atol=1e-15)
    mean, cov = est.predict(states[0], forces[0])
    np.testing.assert_allclose(mean, Phi @ mu0 + b, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(cov, Phi @ P0 @ Phi.T + ref_shaped_noise(est, states[0]), rtol=1e-10, atol=1e-14)
    upd = est.update(states[0], forces[0], states[1])
    np.testing.assert_array_equal(upd.pred_mean, mean)
    r = states[1] - states[0] - mean
    direct = -0.5 * r @ np.linalg.solve(cov, r) - 0.5 * np.linalg.slogdet(cov)[1] - 2 * math.log(2 * math.pi)
    assert abs(upd.log_likelihood - direct) < 1e-9 * max(1, abs(direct))


def test_adaptive_identifies_the_pole():
    errs = []
    for seed in range(10):
        m_p, l = 0.15 + 0.03 * seed, 0.6 + 0.08 * seed
        states, forces = rollout(m_p, l, T=50, seed=seed)
        est = physalpaca.Estimator.pretrained("adaptive")
        p = est.run(states, forces)["params_mean"][-1]
        errs.append([abs(p[0] / m_p - 1), abs(p[1] / l - 1)])
    med = np.median(np.array(errs), axis=0)
    # nominal-ls is far off here (docs/design.md#classical-baselines); the stacked model must do far better.
    assert med[0] < 0.15 and med[1] < 0.15, med


def test_refusals_leave_the_estimator_unchanged():
    states, forces = rollout(T=5)
    est = physalpaca.Estimator.pretrained("adaptive")
    est.update(states[0], forces[0], states[1])
    before = est.posterior()
    for bad in [
        lambda: est.update([np.nan, 0, 0, 0], 0.0, states[1]),
        lambda: est.update(states[0], np.inf, states[1]),
        lambda: est.update(states[0], 0.0, [0, 0, 0]),
        lambda: est.update(states[0], 1e300, states[1] * 1e300),
        lambda: est.run(states, forces[:3]),
        lambda: est.run(np.vstack([states[:3], [[np.nan] * 4]]), forces[:3]),
        lambda: est.predict([0, 0, 0, 0, 0], 0.0),
        lambda: est.features(states[0], np.nan),
    ]:
        with pytest.raises(ValueError) as info:
            bad()
        assert type(info.value).__name__ != "PanicException"
    after = est.posterior()
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])
    assert est.count == 1
    with pytest.raises(physalpaca.InvalidInputError, match="name"):
        physalpaca.Estimator.pretrained("maml")


def _corrupt(tmp_path: Path, data: bytes, name="bad.safetensors") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_refuses_corrupt_and_hostile_files(tmp_path):
    good = (WEIGHTS / "adaptive.safetensors").read_bytes()
    n = struct.unpack("<Q", good[:8])[0]
    header = json.loads(good[8 : 8 + n])
    cases = {
        "truncated": good[: len(good) // 2],
        "empty": b"",
        "huge header": struct.pack("<Q", 2**63) + good[8:],
        "garbage": b"\x00" * 64,
    }
    meta = json.loads(header["__metadata__"]["physalpaca"])
    for key, value in [("variant", "maml"), ("n_phi", 16), ("format_version", 9)]:
        h = dict(header)
        h["__metadata__"] = {"physalpaca": json.dumps({**meta, key: value})}
        hb = json.dumps(h).encode()
        cases[key] = struct.pack("<Q", len(hb)) + hb + good[8 + n :]
    for what, data in cases.items():
        with pytest.raises(physalpaca.WeightsError):
            physalpaca.Estimator.from_file(_corrupt(tmp_path, data))
    with pytest.raises(physalpaca.WeightsError, match="cannot open"):
        physalpaca.Estimator.from_file(tmp_path / "missing.safetensors")


def test_run_batch_equals_run_per_task_and_leaves_the_estimator_alone():
    tasks = [rollout(0.15 + 0.05 * i, 0.6 + 0.1 * i, T=30, seed=i) for i in range(5)]
    states = np.stack([s for s, _ in tasks])
    forces = np.stack([f for _, f in tasks])
    for options in ({}, {"max_hypotheses": 16, "noise": "scaled"}):
        est = physalpaca.Estimator.pretrained("adaptive", **options)
        est.update(states[0, 0], forces[0, 0], states[0, 1])  # a belief that is not the prior
        before = est.posterior()
        batch = est.run_batch(states, forces)
        np.testing.assert_array_equal(est.posterior()[0], before[0])
        assert est.count == 1
        for i in range(5):
            alone = physalpaca.Estimator.pretrained("adaptive", **options)
            alone.update(states[0, 0], forces[0, 0], states[0, 1])
            run = alone.run(states[i], forces[i])
            assert set(batch) == set(run)
            for key in run:
                assert batch[key].shape == (5, *run[key].shape), key
                np.testing.assert_array_equal(batch[key][i], run[key], err_msg=key)
    est = physalpaca.Estimator.pretrained("adaptive")
    with pytest.raises(physalpaca.InvalidInputError, match="states"):
        est.run_batch(states[:, :-1], forces)
    with pytest.raises(physalpaca.InvalidInputError, match="forces"):
        est.run_batch(states, forces[0])
    bad = states.copy()
    bad[3, 12, 1] = np.nan
    with pytest.raises(physalpaca.InvalidInputError, match="task 3, step 11"):
        est.run_batch(bad, forces)
    assert est.count == 0
