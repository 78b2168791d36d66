"""The noise-shape fit (physalpaca_train/noise_shape.py): its basis is the
Rust interpolation, it recovers a known gain, and writing it changes only
the ``noise_shape`` key."""

from __future__ import annotations

import numpy as np
import physalpaca
from safetensors import safe_open

from physalpaca_train import export, noise_shape
from physalpaca_train.variants import weights_path


def test_the_basis_is_the_estimators_interpolation():
    """ln g from the hat basis, exponentiated, is the gain the Rust estimator
    puts on Σ_ε (read off its prediction with and without the shape)."""
    est = physalpaca.Estimator.pretrained("adaptive", noise="known")
    plain = physalpaca.Estimator.pretrained("adaptive", noise="known", noise_shape="none")
    lg = np.asarray(est.noise_shape["log_gain"])
    sigma = np.asarray(est.noise_cov)
    omegas = np.array([0.0, 1.0, 2.0, 5.5, -9.3, 14.0, 30.0])
    B = noise_shape.hat_basis(omegas)
    np.testing.assert_allclose(B.sum(axis=1), 1.0)
    for w, row in zip(omegas, B):
        s = np.array([0.2, 0.1, -0.7, w])
        added = est.predict(s, 1.0)[1] - plain.predict(s, 1.0)[1]
        gains = np.diag(added) / np.diag(sigma) + 1.0
        np.testing.assert_allclose(gains, np.exp(lg @ row), rtol=1e-8)


def test_the_fit_recovers_a_known_gain():
    rng = np.random.default_rng(0)
    w = rng.uniform(0, 16, 40000)
    true = np.interp(w, noise_shape.KNOTS, np.linspace(0.0, 4.0, 8) ** 1.5 / 2.0)
    z = np.exp(true) * rng.standard_normal(w.size) ** 2
    lg = noise_shape.fit_row(noise_shape.hat_basis(w), z, smooth=0.0)
    truth_at_knots = np.linspace(0.0, 4.0, 8) ** 1.5 / 2.0
    np.testing.assert_allclose(lg, truth_at_knots, atol=0.08)


def test_writing_a_shape_keeps_the_tensors_and_the_other_keys(tmp_path):
    src = weights_path("alpaca")
    dst = tmp_path / "alpaca.safetensors"
    dst.write_bytes(src.read_bytes())
    shape = {"knots": list(noise_shape.KNOTS), "log_gain": [[0.5] * 8] * 4, "command": "test"}
    noise_shape.write_shape(dst, shape)
    before, after = export.read_metadata(src), export.read_metadata(dst)
    assert after.pop("noise_shape") == shape
    before.pop("noise_shape", None)
    assert after == before
    with safe_open(str(src), framework="np") as a, safe_open(str(dst), framework="np") as b:
        assert sorted(a.keys()) == sorted(b.keys())
        for k in a.keys():
            np.testing.assert_array_equal(a.get_tensor(k), b.get_tensor(k))
    est = physalpaca.Estimator.from_file(dst)
    assert est.noise_shape == {"knots": shape["knots"], "log_gain": shape["log_gain"]}
    # A restamp rewrites the recipe keys and keeps the fitted shape.
    export.restamp(dst)
    assert export.read_metadata(dst)["noise_shape"] == shape


def test_every_shipped_shape_records_its_command():
    for name in ("alpaca", "residual", "adaptive", "adaptive-orth", "adaptive-friction"):
        meta = export.read_metadata(weights_path(name))
        cmd = meta["noise_shape"]["command"]
        assert cmd.startswith("physalpaca-train noise-shape --weights ") and f"{name}.safetensors" in cmd, cmd


def test_a_small_fit_runs_end_to_end_and_draws_its_figure(tmp_path):
    src = weights_path("adaptive")
    dst = tmp_path / "adaptive.safetensors"
    dst.write_bytes(src.read_bytes())
    png = tmp_path / "fit.png"
    argv = ["--weights", str(dst), "--tasks", "4", "--steps", "80", "--plot", str(png)]
    assert noise_shape.main(argv) == 0
    assert png.stat().st_size > 10_000
    shape = export.read_metadata(dst)["noise_shape"]
    # The recorded command is the fit's own, without the figure.
    assert shape["command"] == f"physalpaca-train noise-shape --weights {dst} --tasks 4 --steps 80"
    assert physalpaca.Estimator.from_file(dst).noise_shape["log_gain"] == shape["log_gain"]
    # --dry-run writes nothing.
    before = dst.read_bytes()
    assert noise_shape.main(["--weights", str(dst), "--tasks", "4", "--steps", "80", "--dry-run"]) == 0
    assert dst.read_bytes() == before
