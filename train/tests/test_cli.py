"""``physalpaca-train fit``: outputs, recorded command, bit-for-bit repeats."""

import json

import numpy as np
from safetensors import safe_open

from physalpaca_train import cli


def _fit(path, *extra):
    argv = ["fit", "--variant", "adaptive-orth", "--out", str(path), "--iters", "3", "--quiet", *extra]
    assert cli.main(argv) == 0
    return path.read_bytes()


def test_same_seed_gives_identical_bytes_and_other_seed_does_not(tmp_path):
    path = tmp_path / "m.safetensors"
    first = _fit(path, "--seed", "11")
    again = _fit(path, "--seed", "11")
    assert first == again
    other = _fit(path, "--seed", "12")
    with safe_open(str(path), framework="np") as f:
        w_other = f.get_tensor("layers.2.weight")
    (tmp_path / "first.safetensors").write_bytes(first)
    with safe_open(str(tmp_path / "first.safetensors"), framework="np") as f:
        w_first = f.get_tensor("layers.2.weight")
    assert other != first and not np.array_equal(w_first, w_other)


def test_writes_curve_plot_and_command(tmp_path):
    path = tmp_path / "sub" / "m.safetensors"
    _fit(path, "--seed", "3", "--lambda-param", "0.5", "--lambda-orth", "0.2")
    rows = (tmp_path / "sub" / "m.csv").read_text().splitlines()
    assert rows[0] == "iter,loss,nll,param,orth,wall_s" and len(rows) == 4
    assert [int(r.split(",")[0]) for r in rows[1:]] == [1, 2, 3]
    png = (tmp_path / "sub" / "m.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    with safe_open(str(path), framework="np") as f:
        meta = json.loads(f.metadata()["physalpaca"])
    assert meta["command"] == (f"physalpaca-train fit --variant adaptive-orth --out {path} --iters 3 --quiet "
                               "--seed 3 --lambda-param 0.5 --lambda-orth 0.2")
    assert meta["lambda_param"] == 0.5 and meta["lambda_orth"] == 0.2 and meta["iters"] == 3 and meta["seed"] == 3


def test_refuses_lambda_param_for_alpaca(tmp_path, capsys):
    argv = ["fit", "--variant", "alpaca", "--out", str(tmp_path / "a.safetensors"), "--iters", "1",
            "--lambda-param", "1", "--quiet"]
    assert cli.main(argv) == 1
    assert "lambda_param" in capsys.readouterr().err
    assert not (tmp_path / "a.safetensors").exists()


def test_fit_with_the_wider_tasks_and_the_scaled_loss_loads_in_rust(tmp_path):
    import physalpaca

    path = tmp_path / "wide.safetensors"
    options = ["--scenario", "friction", "--noise-model", "scaled", "--scale-discount", "0.9",
               "--noise-std-range", "1e-3", "1e-2", "--friction-zero-prob", "0.25", "--initial-speed", "3", "10",
               "--initial-speed-share", "0.5", "--force-amplitude-range", "8", "12", "--horizon", "40", "--max-context", "30"]
    argv = ["fit", "--variant", "adaptive", "--out", str(path), "--iters", "3", "--quiet", *options]
    assert cli.main(argv) == 0
    est = physalpaca.Estimator.from_file(str(path), noise="scaled", scale_discount=0.9)
    meta = est.metadata
    # The contract's keys only: the options live in the recorded command.
    assert meta["scenario"] == "friction" and meta["noise_std"] == 0.01
    assert meta["command"] == "physalpaca-train " + " ".join(argv)
    states = physalpaca.simulate_batch([[0.3, 0.9, 0.2, 0.01]], [[0.0, 0.0, 0.5, 8.0]], np.full((1, 5), 3.0),
                                       substeps=4, noise_std=3e-3, seed=1)[0]
    upd = est.run(states, np.full(5, 3.0))
    assert np.all(np.isfinite(upd["log_likelihood"]))
