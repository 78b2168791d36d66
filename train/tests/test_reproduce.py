"""``physalpaca-train reproduce`` on a tiny setting, and its metric helpers."""

import json

import numpy as np
import pytest

from physalpaca_train import cli, export, plots, reproduce_report, reproduce_stages
from physalpaca_train.variants import SHIPPED

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    argv = ["reproduce", "--out", str(out), "--tasks", "4", "--horizon", "30", "--long-horizon", "40"]
    assert cli.main(argv) == 0
    return out, json.loads((out / "results.json").read_text()), (out / "results.md").read_text()


def test_writes_every_figure_as_a_small_png(tiny):
    out, res, md = tiny
    assert set(res["figures"]) == {"Fig. 2", "Fig. 3", "Fig. 3b", "Fig. 4", "Fig. 5"}
    for rel in res["figures"].values():
        data = (out / rel).read_bytes()
        assert data[:8] == PNG and 5_000 < len(data) < 600_000
        assert f"]({rel})" in md


def test_every_scenario_has_its_rows_and_the_metrics_that_fit_the_horizon(tiny):
    _, res, _ = tiny
    sc = res["scenarios"]
    assert {"clean", "noisy", "friction", "switch"} <= set(sc)
    for name, block in sc.items():
        assert block["info"]["tasks"] == 4
        rows = block["rows"]
        for v in (*SHIPPED, "adaptive + detection", "nominal-ls", "inverse-ls"):
            assert v in rows, (name, v)
        if name == "switch":
            assert block["info"]["transitions"] == 40
            # Counted from the change at 20: 5 new transitions fit, 20 do not.
            assert "nll@5" in rows["adaptive"] and "nll@20" not in rows["adaptive"]
            det = rows["adaptive + detection"]
            assert "median_delay" in det and 0.0 <= det["missed"] <= 1.0 and det["false_alarms_per_1000"] >= 0
            assert any(k.startswith("adaptive + forgetting") for k in rows)
        else:
            assert block["info"]["transitions"] == 30
            a = rows["adaptive"]
            assert {"nll@5", "nll@20", "mp@10", "mp@20"} <= set(a) and "nll@50" not in a and "mp@50" not in a
            assert np.isfinite(a["nll@5"]) and 0.0 <= a["coverage90"] <= 1.0
            assert "mp@10" not in rows["alpaca"] and "nll@5" not in rows["inverse-ls"]
            assert rows["adaptive + detection"]["false_alarms_per_1000"] >= 0
        # The force-space estimators: parameters, the next-state prediction's
        # error, no predictive density in state space (so no NLL, no coverage).
        for v in ("force-physics", "force-learned"):
            f, det = rows[v], rows[f"{v} + detection"]
            assert "nll@5" not in f and "coverage90" not in f and np.isfinite(f["rmse@5"]), (name, v)
            assert np.isfinite(f["mp@10"]) and 0.0 <= f["mp_cover@10"] <= 1.0, (name, v)
            assert det["false_alarms_per_1000"] >= 0 and "false_alarms_per_1000" not in f, (name, v)
    # The friction-aware force-space rows read a pole under friction to a few percent.
    assert sc["friction"]["rows"]["force-physics"]["l@20"] < 0.05
    # A learned model predicts a clean rollout far better than the nominal least squares.
    assert sc["clean"]["rows"]["adaptive"]["rmse@20"] < sc["clean"]["rows"]["nominal-ls"]["rmse@20"]


def test_markdown_shows_the_json_numbers_and_the_run(tiny):
    _, res, md = tiny
    a = res["scenarios"]["clean"]["rows"]["adaptive"]
    assert f"| {a['nll@5']:.3f} |" in md and f"| {reproduce_report.pct(a['mp@20'])} |" in md
    assert res["command"].startswith("physalpaca-train reproduce --out") and res["command"] in md
    assert res["wall_s"] > 0 and f"{res['wall_s']:.0f} s wall" in md
    assert len(res["claims"]) >= 5 and all(len(c) == 3 for c in res["claims"])
    lam = res["ablation_lambda"]
    assert set(lam) == {"0", "0.1", "0.3", "1"}
    # λ = 0.1 is the report-recipe adaptive, not the shipped (wide) one, on the same clean tasks.
    assert lam["0.1"]["nll@20"] != res["scenarios"]["clean"]["rows"]["adaptive"]["nll@20"]
    assert export.read_metadata(reproduce_stages.ABLATION_LAMBDAS[0.1])["scenario"] == "clean"
    assert f"| 0 | {lam['0']['nll@20']:.3f} |" in md


def test_error_shape_measures_alternation_and_persistence():
    rng = np.random.default_rng(0)
    N, T = 50, 400
    truth = np.zeros((N, T, 4))
    alternating = {"pred_mean": np.ones((N, T, 4)) * (-1.0) ** np.arange(T)[None, :, None]}
    white = {"pred_mean": rng.standard_normal((N, T, 4))}
    walk = {"pred_mean": np.cumsum(rng.standard_normal((N, T, 4)), axis=1)}
    scale = np.ones(4)
    assert reproduce_stages.error_shape(truth, alternating, scale)["rho1"] < -0.95
    assert abs(reproduce_stages.error_shape(truth, white, scale)["rho1"]) < 0.05
    assert reproduce_stages.error_shape(truth, walk, scale)["rho1"] > 0.5
    # Leading NaN steps (nominal-ls before its third transition) are left out.
    white["pred_mean"][:, :3] = np.nan
    assert np.isfinite(reproduce_stages.error_shape(truth, white, scale)["nrmse_all"])


def test_one_colour_per_method_in_every_figure():
    labels = set(reproduce_stages.methods("switch")) | {"adaptive + forgetting (λ = 0.95)", "nominal-ls (Bayesian)"}
    assert set(SHIPPED) <= set(plots.COLORS)
    colours = {name: plots.color(name) for name in labels}
    assert plots.color("adaptive + forgetting (λ = 0.95)") == plots.COLORS["adaptive + forgetting"]
    assert plots.COLORS["truth"] == "black" and "black" not in colours.values()
    assert len(set(colours.values())) == len(colours)


def test_the_calibration_targets_are_carried_or_their_absence_said(tiny):
    """results.md carries the targets table of a calibration run; with none in
    --out it says so and names the command."""
    _, res, md = tiny
    assert "missing" in res["calibration"] and "## Honest uncertainty" in md
    assert "No calibration run was found" in md and "physalpaca-train calibration --out docs" in md


def test_calibration_summary_is_the_calibration_pages_table():
    """On the repository's own docs/calibration.json: the same table as the
    calibration page, its commit, and whether it is this run's."""
    from physalpaca_train import calibration, reproduce
    from physalpaca_train.variants import REPO

    path = REPO / "docs" / "calibration.json"
    c = json.loads(path.read_text())
    s = reproduce.calibration_summary(path, c["commit"])
    assert s["commit"] == c["commit"] and not s["stale"] and s["tasks"] == c["tasks"]
    assert s["table"] == calibration.target_summary(c, tuple(c["at"]))[0]
    assert s["table"] in (REPO / "docs" / "calibration.md").read_text()
    assert reproduce.calibration_summary(path, "not-a-commit")["stale"]
    # A commit that changed only docs leaves it current; one before the code changed does not.
    assert not reproduce.code_changed(c["commit"], c["commit"])
    fp = s["counts"]["force-physics scaled"]
    assert fp["false_alarms_per_1000"][1] == len(c["conditions"]) and "| force-physics K=16 scaled |" in s["switch"]


def test_pct_keeps_two_significant_digits_below_one_percent():
    from physalpaca_train.reproduce_report import pct

    assert [pct(x) for x in (0.0, 0.00045, 0.0013, 0.0099, 0.01, 0.1234)] == \
        ["0.0%", "0.045%", "0.13%", "0.99%", "1.0%", "12.3%"]
    assert pct(None) == "–" and pct(float("nan")) == "–"
