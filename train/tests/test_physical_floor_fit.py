"""The physical-floor fit (physalpaca_train/physical_floor.py): its widening
is the Rust read-out's, the bisection finds the smallest floor that covers,
and writing it changes only the ``physical_floor`` key."""

from __future__ import annotations

import numpy as np
import physalpaca
import pytest
from safetensors import safe_open

from physalpaca_train import export, physical_floor
from physalpaca_train.variants import weights_path


def test_the_widening_is_the_estimators_read_out():
    rng = np.random.default_rng(1)
    forces = rng.uniform(-8, 8, 60)
    states = physalpaca.CartPole(pole_mass=0.25, pole_length=1.1).rollout([0, 0, 0.2, 0], forces)
    states = states + 1e-3 * rng.standard_normal(states.shape)
    plain = physalpaca.Estimator.pretrained("adaptive", max_hypotheses=4, physical_floor="none").run(states, forces)
    f = (0.03, 0.02)
    floored = physalpaca.Estimator.pretrained("adaptive", max_hypotheses=4, physical_floor=f).run(states, forces)
    for j in range(2):
        lo, hi = physical_floor.widen(plain["params_median"][:, j], plain["params_lo"][:, j],
                                      plain["params_hi"][:, j], f[j])
        np.testing.assert_allclose(lo, floored["params_lo"][:, j], rtol=1e-12)
        np.testing.assert_allclose(hi, floored["params_hi"][:, j], rtol=1e-12)


def synthetic(n=400, T=200, bias=0.03, seed=0):
    """Runs whose belief is centred off the truth by a relative error of
    spread ``bias`` and whose own interval is ±0.2% of the estimate."""
    rng = np.random.default_rng(seed)
    truth = np.column_stack([rng.uniform(0.1, 0.5, n), rng.uniform(0.5, 1.5, n)])
    est = truth[:, None, :] * (1 + bias * rng.standard_normal((n, 1, 2))) * np.ones((1, T, 1))
    half = 0.002 * np.abs(est)
    return {"params_mean": est, "params_median": est, "params_lo": est - half, "params_hi": est + half}, truth


def test_the_bisection_finds_the_smallest_floor_that_covers():
    out, truth = synthetic()
    at = physical_floor.late(200)
    for j in range(2):
        f = physical_floor.solve(out, truth, j, at)
        # A relative error of spread 3% needs about 3% (1.645·3% = the 90% quantile), less the belief's ±0.2%.
        assert 0.025 < f < 0.035, f
        assert np.mean(physical_floor.coverage(out, truth, j, f, at)) >= physical_floor.TARGET
        assert np.mean(physical_floor.coverage(out, truth, j, f * (1 - 1e-3), at)) < physical_floor.TARGET
    # A belief that already covers needs no floor.
    wide = dict(out, params_lo=out["params_mean"] * 0.5, params_hi=out["params_mean"] * 1.5)
    assert physical_floor.solve(wide, truth, 0, at) == 0.0


def test_writing_a_floor_keeps_the_tensors_and_the_other_keys(tmp_path):
    src = weights_path("adaptive")
    dst = tmp_path / "adaptive.safetensors"
    dst.write_bytes(src.read_bytes())
    floor = {"relative_std": [0.031, 0.017], "command": "test"}
    export.write_fitted(dst, "physical_floor", floor)
    before, after = export.read_metadata(src), export.read_metadata(dst)
    assert after.pop("physical_floor") == floor
    before.pop("physical_floor")
    assert after == before
    with safe_open(str(src), framework="np") as a, safe_open(str(dst), framework="np") as b:
        for k in a.keys():
            np.testing.assert_array_equal(a.get_tensor(k), b.get_tensor(k))
    assert physalpaca.Estimator.from_file(dst).physical_floor == (0.031, 0.017)
    export.restamp(dst)
    assert export.read_metadata(dst)["physical_floor"] == floor
    with pytest.raises(export.WeightsError, match="key must be one of"):
        export.write_fitted(dst, "noise_cov", {})


def test_every_shipped_floor_records_its_command():
    for name in ("adaptive", "adaptive-orth", "adaptive-friction"):
        cmd = export.read_metadata(weights_path(name))["physical_floor"]["command"]
        assert cmd.startswith("physalpaca-train physical-floor --weights ") and f"{name}.safetensors" in cmd, cmd
    for name in ("alpaca", "residual"):
        assert "physical_floor" not in export.read_metadata(weights_path(name))


def test_a_small_fit_runs_end_to_end_and_draws_its_figure(tmp_path):
    dst = tmp_path / "adaptive.safetensors"
    dst.write_bytes(weights_path("adaptive").read_bytes())
    png = tmp_path / "fit.png"
    assert physical_floor.main(["--weights", str(dst), "--tasks", "6", "--steps", "150", "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000
    floor = export.read_metadata(dst)["physical_floor"]
    assert floor["command"] == f"physalpaca-train physical-floor --weights {dst} --tasks 6 --steps 150"
    assert physalpaca.Estimator.from_file(dst).physical_floor == tuple(floor["relative_std"])
    before = dst.read_bytes()
    assert physical_floor.main(["--weights", str(dst), "--tasks", "6", "--steps", "150", "--dry-run"]) == 0
    assert dst.read_bytes() == before


@pytest.mark.parametrize("argv, needle", [
    (["--weights", "nope.safetensors"], "no such file"),
    (["--weights", str(weights_path("alpaca"))], "has no physical block"),
    (["--weights", str(weights_path("adaptive")), "--steps", "50"], "--steps must be >= 100"),
    (["--weights", str(weights_path("adaptive")), "--tasks", "0"], "--tasks must be >= 1"),
])
def test_bad_arguments_are_refused_by_name(argv, needle, capsys):
    with pytest.raises(SystemExit):
        physical_floor.main(argv)
    assert needle in capsys.readouterr().err
