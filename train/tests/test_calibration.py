"""``python -m physalpaca_train.calibration --quick``: its outputs, its task
helpers, and the effect issue #16 is about (a known Gaussian noise model
under-covers at a noise level it was not trained for; the unknown scale does not)."""

import json

import numpy as np
import physalpaca
import pytest

from physalpaca_train import calibration, quality

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("calibration")
    assert calibration.main(["--out", str(out), "--quick"]) == 0
    return out, json.loads((out / "calibration.json").read_text()), (out / "calibration.md").read_text()


def _rows(res, name):
    return next(c["rows"] for c in res["conditions"] if c["name"] == name)


def test_every_condition_and_method_has_a_task_count_and_values_in_range(quick):
    _, res, _ = quick
    assert res["tasks"] == calibration.QUICK["tasks"] and res["steps"] == calibration.QUICK["steps"]
    assert [c["name"] for c in res["conditions"]] == [c.name for c in calibration.conditions()]
    expected = set(calibration.methods(res["q"])) | set(calibration.inverse_ls_variants())
    for c in res["conditions"]:
        assert set(c["rows"]) == expected, c["name"]
        for label, m in c["rows"].items():
            if m.get("not_available"):
                assert label == "inverse-ls (friction)" and not res["inverse_ls_friction_available"]
                continue
            assert m["tasks"] == res["tasks"]
            for key, value in m.items():
                if "cov" in key or key.startswith("invalid"):
                    assert 0.0 <= value <= 1.0, (c["name"], label, key)
            assert all(np.isfinite(m[f"{p}@{n}"]) for p in ("mp", "l") for n in res["at"]), (c["name"], label)
            if label.startswith("inverse-ls"):
                assert "cov90" not in m and "mp_cover@20" not in m
            else:
                assert np.isfinite(m["nll"]) and f"mp_cover@{res['steps']}" in m
            if label in ("adaptive known", "adaptive scaled", "nominal-ls scaled"):
                # change_detected marks onsets: never two in a row.
                assert m["false_alarms_per_1000"] >= 0 and m["adjacent_onsets"] == 0


def test_unknown_noise_scale_covers_where_the_trained_gaussian_does_not(quick):
    """At σ = 1e-2 (10× training's) the known-noise model's one-step 90%
    intervals hold almost nothing (quick run: 0.00), the scaled model's about
    90% (0.89); the margin is wide at any task count."""
    _, res, _ = quick
    for family in calibration.FAMILIES:
        rows = _rows(res, f"{family}, σ = 0.01")
        for known, scaled in (("adaptive known", "adaptive scaled"), ("adaptive K=1 known", "adaptive K=1 scaled")):
            assert rows[scaled]["cov90"] > rows[known]["cov90"] + 0.4, (family, known)
            assert rows[scaled]["cov90_z"] > rows[known]["cov90_z"] + 0.3, (family, known)
        assert 0.75 <= rows["adaptive scaled"]["cov90"] <= 0.98
        assert rows["adaptive known"]["nll"] > rows["adaptive scaled"]["nll"]


def test_the_mixtures_own_intervals_cover_where_its_moments_over_cover(quick):
    """With K = 16 the force-space block's young hypotheses predict far off
    with small weights: the moment-matched ± 1.645 sd covers 0.92-0.96 of the
    rows (quick run, at the physics block's hazard 0.001; 0.96-0.99 at 0.01),
    its own intervals (pred_lo, pred_hi) 0.89-0.91, as its K = 1 intervals do
    (0.90-0.91, where the two agree within 0.002)."""
    _, res, _ = quick
    for c in res["conditions"]:
        row, one = c["rows"][calibration.FORCE_ROW], c["rows"]["force-physics K=1 scaled"]
        assert 0.85 <= row["cov90_z"] <= 0.95 and 0.85 <= one["cov90_z"] <= 0.95, c["name"]
        assert row["cov90_mm"] > row["cov90_z"] + 0.02, c["name"]
        assert abs(one["cov90_mm"] - one["cov90_z"]) < 0.01, c["name"]


def test_switch_drift_and_sweep_report_what_the_page_shows(quick):
    out, res, md = quick
    grid = res["sweep"]
    assert len(grid) == 27 and {(g["hazard"], g["window"], g["threshold"]) for g in grid} == {
        (h, w, t) for h in calibration.SWEEP["hazard"] for w in calibration.SWEEP["window"]
        for t in calibration.SWEEP["threshold"]}
    for g in grid:
        assert g["tasks"] == g["switch_tasks"] == res["sweep_tasks"]
        assert 0.0 <= g["missed"] <= 1.0 and g["false_alarms_per_1000"] >= 0.0
        assert np.isinf(g["median_delay"]) or 0 <= g["median_delay"] < calibration.MISS_WITHIN
    assert res["sweep_best"] in grid
    # The choice is checked on the evaluation runs, which the sweep never saw.
    check = res["sweep_check"]
    for key in ("hazard", "window", "threshold"):
        assert check["best"][key] == res["sweep_best"][key]
        assert check["defaults"][key] == calibration.DEFAULTS[key]
    assert check["best"]["tasks"] == res["tasks"]
    tracked = calibration.tracking_methods(res["q"], calibration.K)
    assert len(tracked) == 8 and f"force-physics K={calibration.K} scaled" in tracked
    assert f"adaptive K={calibration.K} plug-in, plain" in tracked
    assert set(res["switch"]) == set(tracked) | set(calibration.inverse_ls_variants())
    assert len(res["drift"]) == 2 * len(tracked)
    # The force-space rows are judged on their own 2-dimensional predictive.
    for c in res["conditions"]:
        row = c["rows"][calibration.FORCE_ROW]
        assert row["tasks"] == res["tasks"] and 0.0 <= row["cov90"] <= 1.0 and row["false_alarms_per_1000"] >= 0.0
        assert np.isfinite(row[f"mp@{res['at'][1]}"]) and f"mp_cover@{res['steps']}" in row
    for m in res["drift"].values():
        assert m["tasks"] == res["tasks"] and np.isfinite(m["mp@end"])
    for rel in res["figures"].values():
        data = (out / rel).read_bytes()
        assert data[:8] == PNG and 5_000 < len(data) < 600_000
        assert f"]({rel})" in md
    assert res["command"] in md and res["commit"] in md and f"q = {res['q']:g}" in md


def test_forces_of_both_families_respect_the_bound_and_the_chirp_sweeps():
    rng = np.random.default_rng(0)
    for family, make in calibration.FAMILIES.items():
        f = make(rng, 20, 1000)
        assert f.shape == (20, 1000) and np.max(np.abs(f)) <= 10.0 and np.max(np.abs(f)) > 5.0, family
    chirp = calibration.forces_chirp(np.random.default_rng(2), 1, 1000)[0]
    crossings = np.flatnonzero(np.diff(np.sign(chirp)) != 0)
    first, last = np.diff(crossings[:6]).mean(), np.diff(crossings[-6:]).mean()
    assert max(first, last) > 3 * min(first, last)


def test_segments_continue_from_the_state_and_the_rod_is_a_heavier_cart():
    rng = np.random.default_rng(3)
    s0 = rng.uniform(-1, 1, (2, 4))
    forces = rng.uniform(-5, 5, (2, 30))
    a, b = np.array([[0.2, 0.8], [0.3, 1.1]]), np.array([[0.4, 0.6], [0.15, 1.4]])
    per_step = np.where(np.arange(30)[None, :, None] < 12, a[:, None], b[:, None])
    joined = calibration.rollouts(per_step, s0, forces)
    first = physalpaca.simulate_batch(a, s0, forces[:, :12], dt=0.05, substeps=4)
    second = physalpaca.simulate_batch(b, first[:, -1], forces[:, 12:], dt=0.05, substeps=4)
    np.testing.assert_array_equal(joined, np.concatenate([first, second[:, 1:]], axis=1))
    heavy = calibration.rollouts(a, s0, forces, cart_mass=np.array([1.0, 1.1]))
    np.testing.assert_array_equal(heavy[0], physalpaca.simulate_batch(a[:1], s0[:1], forces[:1], dt=0.05, substeps=4)[0])
    assert not np.allclose(heavy[1], joined[1])


def test_conditions_of_a_family_share_their_draws():
    base = calibration.base_draws(5, "chirp", 3, 200)
    cache: dict = {}
    lo = calibration.condition_tasks(calibration.Condition("chirp", 1e-3), base, cache)
    hi = calibration.condition_tasks(calibration.Condition("chirp", 1e-2), base, cache)
    np.testing.assert_allclose(hi.states - lo.states, 9e-3 * base.noise, atol=1e-12)
    rod = calibration.condition_tasks(calibration.Condition("chirp", 1e-3, rod=True), base, cache)
    m, L = base.rod.T
    np.testing.assert_allclose(rod.truth, np.stack([0.75 * m, 2 * L / 3], axis=1))
    assert np.all((rod.truth >= [0.1, 0.5]) & (rod.truth <= [0.5, 1.5]))


def test_inverse_ls_at_its_read_out_points_matches_the_quality_helper():
    base = calibration.base_draws(7, "sines+steps", 2, 200)
    tasks = calibration.condition_tasks(calibration.Condition("sines+steps", 1e-3), base, {})
    at = (20, 100, 200)
    mine = calibration.inverse_ls(tasks.states, tasks.forces, at)
    ref = quality.run_inverse_ls(tasks.states, tasks.forces)["params"]
    for n in at:
        np.testing.assert_array_equal(mine[:, n - 1], ref[:, n - 1])
    assert np.isnan(mine[:, 50]).all()


def test_the_same_seed_draws_the_same_tasks_and_another_seed_does_not():
    a, b = calibration.base_draws(9, "sines+steps", 3, 200), calibration.base_draws(9, "sines+steps", 3, 200)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.forces, calibration.base_draws(10, "sines+steps", 3, 200).forces)
    s1, s2 = calibration.switch_tasks(9, 3, 200), calibration.switch_tasks(9, 3, 200)
    np.testing.assert_array_equal(s1[2].states, s2[2].states)
    assert np.all((s1[1] >= 40) & (s1[1] <= 120))
    assert np.all(np.abs(s1[0][:, 1] / s1[0][:, 0] - 1) >= calibration.SWITCH_MOVE)


def test_recipe_check_gives_the_pages_numbers_for_a_shipped_file(quick, tmp_path):
    """``physalpaca-train recipe-check`` on the shipped ``adaptive`` (whose
    recorded noise model is the scaled one) reproduces, value for value, the
    ``adaptive scaled`` rows and the ``adaptive`` K = 16 switch rows of a
    calibration run with the same tasks; and its clean tables are quality's."""
    from physalpaca_train import recipe_check
    from physalpaca_train.variants import weights_path

    _, res, _ = quick
    path = weights_path("adaptive")
    out = tmp_path / "check.md"
    n, T = calibration.QUICK["tasks"], calibration.QUICK["steps"]
    assert recipe_check.main(["--weights", str(path), "--tasks", str(n), "--steps", str(T), "--clean-tasks", "8",
                              "--out", str(out)]) == 0
    got = json.loads(out.with_suffix(".json").read_text())["results"]["adaptive"]
    for mine, page in zip(got["held_out"]["conditions"], res["conditions"]):
        assert mine["condition"] == page["condition"]
        row, want = mine["rows"]["adaptive"], page["rows"]["adaptive scaled"]
        for key, value in row.items():
            assert value == pytest.approx(want[key], rel=1e-12, abs=1e-12, nan_ok=True), (page["name"], key)
    for sigma, page in (("0.001", res["switch"]), ("0.01", res["switch_noisy"])):
        want = page["adaptive K=16 scaled, plain"]
        for key, value in got["held_out"]["switch"][sigma].items():
            assert value == pytest.approx(want[key], rel=1e-12, abs=1e-12, nan_ok=True), (sigma, key)
    batch = quality.in_range_tasks(8)
    scale = batch.targets.reshape(-1, 4).std(axis=0)
    want = quality.evaluate_variant(physalpaca.Estimator.from_file(path), batch, scale)
    assert got["clean"]["in-range"] == pytest.approx(want, rel=1e-12, nan_ok=True)
    text = out.read_text()
    assert "| `adaptive` |" in text and f"{n} tasks per held-out condition" in text


def test_the_compensated_rows_survive_every_switch_of_the_calibration_seed():
    """The force-space defaults (compensated rows, K = 16) on the calibration's 40 switch runs: no numerical
    failure, and the pole read within 5% (the issue's target after a change) at the end. Without the compensation's per-step limit
    (changepoint::MAX_COMPENSATION_SD) one of these runs diverged: a hypothesis born at the change inherits
    the inflated noise scale, and its shift fed the residuals that inflated it."""
    import physalpaca

    pairs, t_change, tasks = calibration.switch_tasks(16_016, 40, 1000)
    out = physalpaca.ForceSpaceEstimator(max_hypotheses=16).run_batch(tasks.states, tasks.forces)
    err = np.abs(out["params_mean"][:, -1] / pairs[:, 1] - 1)
    assert np.all(err < 0.05), err.max(axis=0)
