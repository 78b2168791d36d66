"""``python -m physalpaca_train.force_space --quick``: its outputs, its new
conditions (actuator lag, Coulomb friction) and the ``EXTRA_METHODS`` hook."""

import json

import numpy as np
import physalpaca
import pytest

from physalpaca_train import calibration, force_space

PNG = b"\x89PNG\r\n\x1a\n"
QUICK_ARGS = ["--quick", "--tasks", "4", "--steps", "150"]
CLEAN = "sines+steps, σ = 0.001"


def _run(out):
    assert force_space.main([*QUICK_ARGS, "--out", str(out)]) == 0
    return json.loads((out / "force_space.json").read_text()), (out / "force_space.md").read_text()


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("force_space")
    res, md = _run(out)
    return out, res, md


def _rows(res, name):
    return next(c["rows"] for c in res["conditions"] if c["name"] == name)


def test_files_and_every_condition_times_method(quick):
    out, res, md = quick
    assert (out / "figures" / "force_space_errors.png").read_bytes()[:8] == PNG
    assert res["tasks"] == 4 and res["steps"] == 150 and res["at"] == [3, 5, 10, 20, 100, 150]
    assert [c["name"] for c in res["conditions"]] == [c.name for c in force_space.conditions()]
    names = [c["name"] for c in res["conditions"]]
    for family in calibration.FAMILIES:
        for suffix in ("", ", friction", ", rod", ", actuator lag", ", Coulomb friction"):
            assert f"{family}, σ = 0.001{suffix}" in names
        assert f"{family}, σ = 0.01" in names
    expected = set(force_space.methods()) | set(force_space.EXTRA_METHODS)
    assert {force_space.FORCE_ROW, force_space.FORCE_K1, force_space.ADAPTIVE, "adaptive-friction scaled",
            force_space.ILS, force_space.ILS_F} <= expected
    for c in res["conditions"]:
        assert set(c["rows"]) == expected == set(c["curves"]), c["name"]
        for label, m in c["rows"].items():
            assert m["tasks"] == res["tasks"]
            for p in ("mp", "l"):
                for n in res["at"]:
                    x = m[f"{p}@{n}"]
                    assert np.isfinite(x) and x >= 0.0, (c["name"], label, p, n)
            for key, value in m.items():
                if "cov" in key or key.startswith("invalid"):
                    assert 0.0 <= value <= 1.0, (c["name"], label, key)
            if label.startswith("inverse-ls"):
                assert "cov90" not in m and "mp_cover@20" not in m and "false_alarms_per_1000" not in m
            else:
                # The force-space rows are 2-d (χ²(2)), the forward models' increments 4-d (χ²(4)).
                assert m["chi2_dof"] == (2 if label.startswith("force-") else 4), label
                assert np.isfinite(m["nll"])
                # Alarms are counted for the estimators with change detection (K = 16) only.
                assert ("false_alarms_per_1000" in m) == (label not in (force_space.FORCE_K1, force_space.LEARNED_K1)), label
                assert m.get("false_alarms_per_1000", 0.0) >= 0.0
                assert {f"{p}_cover@{n}" for p in ("mp", "l") for n in force_space.COVER_AT} <= set(m)
            # The figure's curve is the same median as the table's, at the table's n.
            grid = res["grid"]
            for n in res["at"]:
                assert c["curves"][label]["mp"][grid.index(n)] == pytest.approx(m[f"mp@{n}"])


def test_physics_only_force_space_reads_the_clean_pole(quick):
    _, res, _ = quick
    for name in (CLEAN, "chirp, σ = 0.001"):
        m = _rows(res, name)[force_space.FORCE_ROW]
        assert m["l@100"] <= 0.02 and m["mp@100"] <= 0.05, name
        # No change on these runs and no model error: the detector stays quiet.
        assert m["false_alarms_per_1000"] <= 5.0, name
    # The effects are in the data. Lag, which no column names, moves the
    # estimate by far more than the noise does; Coulomb friction has its
    # column and does not (before the column it moved m_p by more than 2% here).
    for family in calibration.FAMILIES:
        clean = _rows(res, f"{family}, σ = 0.001")[force_space.FORCE_ROW]["mp@100"]
        lag = _rows(res, f"{family}, σ = 0.001, actuator lag")[force_space.FORCE_ROW]["mp@100"]
        coulomb = _rows(res, f"{family}, σ = 0.001, Coulomb friction")[force_space.FORCE_ROW]["mp@100"]
        assert lag > 3 * clean and lag > 0.02, (family, lag, clean)
        assert coulomb < 0.02 and coulomb < lag / 3, (family, coulomb, lag)


def test_lag_and_coulomb_tasks_share_the_clean_draws_and_match_the_simulator():
    n, T, seed = 3, 40, 5
    base = calibration.base_draws(seed, "sines+steps", n, T)
    effects = force_space.effect_draws(seed, "sines+steps", n)
    assert np.all((effects["lag"] >= 0.05) & (effects["lag"] <= 0.15))
    assert np.all((effects["coulomb"] >= 0.2) & (effects["coulomb"] <= 1.0))
    cache: dict = {}
    clean = force_space.tasks_for(force_space.FSCondition("sines+steps", 1e-3), base, effects, cache)
    again = calibration.condition_tasks(calibration.Condition("sines+steps", 1e-3), base, {})
    assert np.array_equal(clean.states, again.states)
    for effect, col in (("lag", 5), ("coulomb", 4)):
        t = force_space.tasks_for(force_space.FSCondition("sines+steps", 1e-3, effect), base, effects, cache)
        assert np.array_equal(t.truth, clean.truth) and np.array_equal(t.forces, clean.forces)
        assert np.array_equal(t.states[:, 0], clean.states[:, 0])  # same initial state and noise draw
        assert not np.allclose(t.states[:, -1], clean.states[:, -1], atol=1e-3)
        params = np.zeros((n, 6))
        params[:, :2], params[:, col] = base.point, effects[effect]
        sim = physalpaca.simulate_batch(params, base.states0, base.forces, dt=0.05, substeps=4)
        np.testing.assert_allclose(t.states, sim + 1e-3 * base.noise, rtol=0, atol=1e-12)
    # Deterministic from the seed, and independent of the family's other draws.
    assert np.array_equal(force_space.effect_draws(seed, "sines+steps", n)["lag"], effects["lag"])
    assert not np.array_equal(force_space.effect_draws(seed + 1, "sines+steps", n)["lag"], effects["lag"])


def test_switch_runs_detection_rows(quick):
    _, res, _ = quick
    assert [i["sigma"] for i in res["switch_info"]] == list(force_space.SWITCH_SIGMAS)
    for rows, info in zip(res["switch"], res["switch_info"]):
        assert set(rows) == set(force_space.methods()) | set(force_space.EXTRA_METHODS)
        assert info["after_measured"]
        for label, m in rows.items():
            assert m["tasks"] == res["tasks"]
            if label.startswith("inverse-ls") or label in (force_space.FORCE_K1, force_space.LEARNED_K1):
                assert "median_delay" not in m
            else:
                assert 0.0 <= m["missed"] <= 1.0
                assert np.isinf(m["median_delay"]) or 0 <= m["median_delay"] < calibration.MISS_WITHIN
            assert np.isfinite(m[f"mp@+{calibration.AFTER}"])


def test_markdown_targets_and_numbers(quick):
    _, res, md = quick
    assert res["command"] in md and f"commit {res['commit']}" in md
    for c in res["conditions"]:
        assert f"### {c['name']}" in md
    assert "nan" not in md.lower().replace("nanmedian", "")
    judged = res["targets_judged"][force_space.FORCE_ROW]
    assert [t["key"] for t in judged] == ["late", "early", "l_fine", "mp_unmodelled", "fa", "cov", "pcov", "delay",
                                         "missed"]
    assert len(next(t for t in judged if t["key"] == "mp_unmodelled")["cells"]) == 2 * len(calibration.FAMILIES)
    for t in judged:
        assert t["met"] == all(c["ok"] for c in t["cells"])
        assert t["text"] in md
    # The l target follows the numbers of the tables.
    l_fine = next(t for t in judged if t["key"] == "l_fine")
    for cell in l_fine["cells"]:
        m = _rows(res, cell["where"])[force_space.FORCE_ROW]
        assert cell["ok"] == all(m[f"l@{n}"] <= 0.005 for n in res["at"] if n >= 20)
    # The shipped meta-learned rows are judged beside the physics-only ones.
    assert res["extra_methods"] == [force_space.LEARNED, force_space.LEARNED_K1]
    assert f"`{force_space.LEARNED}`" in md and "not there yet" not in md


def test_extra_methods_hook_adds_a_judged_row(quick, tmp_path, monkeypatch):
    """A callable in EXTRA_METHODS becomes a row of every table and a column of
    the target table; run on the same tasks as the physics-only estimator it
    reproduces its numbers (and the other rows are those of the first run)."""
    _, first, _ = quick

    def same_as_physics(states, forces, at):
        return physalpaca.ForceSpaceEstimator(max_hypotheses=calibration.K).run_batch(states, forces)

    monkeypatch.setattr(force_space, "EXTRA_METHODS", {"meta (test)": same_as_physics})
    res, md = _run(tmp_path)
    assert res["extra_methods"] == ["meta (test)"] and "not there yet" not in md
    assert "`meta (test)`" in md
    for c, c0 in zip(res["conditions"], first["conditions"]):
        assert c["rows"]["meta (test)"] == c["rows"][force_space.FORCE_ROW]
        assert {k: v for k, v in c["rows"].items() if k != "meta (test)"} == {
            k: v for k, v in c0["rows"].items() if k not in (force_space.LEARNED, force_space.LEARNED_K1)}
    for rows in res["switch"]:
        assert rows["meta (test)"] == rows[force_space.FORCE_ROW]
    assert [t["met"] for t in res["targets_judged"]["meta (test)"]] == [
        t["met"] for t in res["targets_judged"][force_space.FORCE_ROW]]
