"""The weights file: docs/weights.md exactly, round trip, refusals."""

import json
import os

import numpy as np
import pytest
import torch
from safetensors import safe_open

from conftest import make_model
from physalpaca_train import export
from physalpaca_train.model import closed_form_posterior
from physalpaca_train.data import sample_tasks
from physalpaca_train.variants import VARIANTS, is_adaptive, n_params

DOC_KEYS = {
    "format_version", "variant", "dt", "m_c", "g", "l_est", "layer_sizes", "n_phi", "activation",
    "input_scaling", "nominal_prior", "training_ranges", "scenario", "noise_std", "lambda_param",
    "lambda_orth", "iters", "seed", "command",
}


@pytest.mark.parametrize("variant", VARIANTS)
def test_file_matches_the_contract(tmp_path, variant):
    model = make_model(variant)
    model.cfg.command = f"physalpaca-train fit --variant {variant} --out x.safetensors"
    path = tmp_path / "m.safetensors"
    export.save(model, path)
    with safe_open(str(path), framework="np") as f:
        names = set(f.keys())
        arrays = {k: f.get_tensor(k) for k in names}
        meta = f.metadata()
    p = n_params(variant)
    want = {"layers.0.weight": (64, 5), "layers.0.bias": (64,), "layers.1.weight": (64, 64),
            "layers.1.bias": (64,), "layers.2.weight": (128, 64), "layers.2.bias": (128,),
            "input_mean": (5,), "input_std": (5,), "prior_mean": (p,), "prior_cov": (p, p), "noise_cov": (4, 4)}
    if variant == "residual":
        want["theta_guess"] = (2,)
    assert {k: a.shape for k, a in arrays.items()} == want
    assert all(a.dtype == np.float32 for a in arrays.values())
    assert set(meta) == {"physalpaca"}
    obj = json.loads(meta["physalpaca"])
    assert set(obj) == DOC_KEYS
    assert obj["format_version"] == 1 and obj["variant"] == variant
    assert obj["layer_sizes"] == [5, 64, 64, 128] and obj["n_phi"] == 32
    assert obj["input_scaling"] == "standardize" and obj["activation"] == "tanh"
    assert set(obj["training_ranges"]) == {"pole_mass", "pole_length", "cart_friction", "pivot_damping"}
    assert obj["command"].startswith("physalpaca-train fit")
    assert np.all(arrays["input_std"] > 0)
    # Row-major: layers.2.weight row i·32 + j produces Φ_net[i, j].
    if is_adaptive(variant):
        nom = np.array(obj["nominal_prior"]["cov"], dtype=np.float32)
        assert np.array_equal(arrays["prior_cov"][:2, :2], nom)
        assert np.array_equal(arrays["prior_mean"][:2], np.array(obj["nominal_prior"]["mean"], dtype=np.float32))
        assert np.all(arrays["prior_cov"][:2, 2:] == 0)
    assert np.array_equal(arrays["noise_cov"], np.diag(np.diag(arrays["noise_cov"])))
    np.linalg.cholesky(arrays["prior_cov"])
    assert os.path.getsize(path) < 1_000_000


@pytest.mark.parametrize("variant", VARIANTS)
def test_round_trip(tmp_path, variant):
    model = make_model(variant)
    path = tmp_path / "m.safetensors"
    export.save(model, path)
    loaded = export.load(path)
    assert export.metadata(loaded) == export.metadata(model)
    assert loaded.layers[0].weight.dtype == torch.float64  # f32 values, evaluated in f64
    a, b = export.tensors(model), export.tensors(loaded)
    assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)
    # Saving the loaded model again gives the same bytes.
    path2 = tmp_path / "m2.safetensors"
    export.save(loaded, path2)
    assert path.read_bytes() == path2.read_bytes()
    # Same features and posterior up to float32 (the loaded net runs in float64).
    batch = sample_tasks(model.cfg, np.random.default_rng(4), 1, 12)
    s, f = torch.from_numpy(batch.states[0, :-1]), torch.from_numpy(batch.forces[0])
    with torch.no_grad():
        Phi0, b0 = model.features(s, f)
        Phi1, b1 = loaded.features(s, f)
    torch.testing.assert_close(Phi1, Phi0, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(b1, b0, rtol=1e-6, atol=1e-9)
    m0, _ = closed_form_posterior(model, batch.states[0], batch.forces[0], 10)
    m1, _ = closed_form_posterior(loaded, batch.states[0], batch.forces[0], 10)
    np.testing.assert_allclose(m1, m0, atol=1e-3 * max(1.0, np.abs(m0).max()))


def test_refuses_non_finite_model(tmp_path):
    model = make_model("adaptive")
    path = tmp_path / "bad.safetensors"
    with torch.no_grad():
        model.layers[1].weight[3, 7] = float("nan")
    with pytest.raises(export.WeightsError, match="layers.1.weight is not finite"):
        export.save(model, path)
    assert not path.exists() and list(tmp_path.iterdir()) == []
    model = make_model("alpaca")
    with torch.no_grad():
        model.log_noise_var[2] = float("inf")
    with pytest.raises(export.WeightsError):
        export.save(model, path)
    assert not path.exists()


def test_refuses_indefinite_prior(tmp_path):
    model = make_model("alpaca")
    with torch.no_grad():
        model.prior_log_diag.fill_(-200.0)  # exp(-200) underflows in float32: singular
        model.prior_chol.zero_()
        model.prior_chol[0, 0] = 1.0
    with pytest.raises(export.WeightsError, match="prior_cov"):
        export.save(model, tmp_path / "bad.safetensors")


def test_loader_refuses_extra_tensor_and_unknown_key(tmp_path):
    from safetensors.numpy import save_file

    model = make_model("alpaca")
    arrays = export.tensors(model)
    meta = export.metadata(model)
    save_file({**arrays, "extra": np.zeros(1, np.float32)}, str(tmp_path / "a.safetensors"),
              metadata={"physalpaca": json.dumps(meta)})
    with pytest.raises(export.WeightsError, match="unknown"):
        export.load(tmp_path / "a.safetensors")
    save_file(arrays, str(tmp_path / "b.safetensors"), metadata={"physalpaca": json.dumps({**meta, "x": 1})})
    with pytest.raises(export.WeightsError, match="unknown"):
        export.load(tmp_path / "b.safetensors")


def test_recipe_keys_round_trip_and_set_the_estimators_noise_model(tmp_path):
    import dataclasses

    import physalpaca
    from safetensors.numpy import save_file

    base = make_model("adaptive")
    cfg = dataclasses.replace(base.cfg, noise_model="scaled", scale_shape=3.0, scale_rate=2.5, scale_discount=0.9,
                              noise_std_range=(1e-3, 1e-2), friction_zero_prob=0.25, initial_speed=(3.0, 10.0),
                              initial_speed_share=0.5)
    base.cfg = cfg
    meta = export.metadata(base)
    assert meta["noise_model"] == "scaled"
    assert meta["scale_prior"] == {"shape": 3.0, "rate": 2.5, "discount": 0.9}
    assert meta["task_options"] == {"noise_std_range": [1e-3, 1e-2], "friction_zero_prob": 0.25,
                                    "initial_speed": [3.0, 10.0], "initial_speed_share": 0.5}
    rebuilt = export.config_from_metadata(meta)
    for key in ("noise_model", "scale_shape", "scale_rate", "scale_discount", "noise_std_range",
                "friction_zero_prob", "initial_speed", "initial_speed_share", "horizon"):
        assert getattr(rebuilt, key) == getattr(cfg, key), key
    path = tmp_path / "scaled.safetensors"
    export.save(base, path)
    assert export.read_metadata(path)["scale_prior"]["shape"] == 3.0
    est = physalpaca.Estimator.from_file(path)
    assert est.noise == "scaled"
    assert physalpaca.Estimator.from_file(path, noise="known").noise == "known"
    # A file without the keys (the default recipe) keeps the known-noise model and its metadata.
    plain = make_model("adaptive")
    assert not set(export.OPTIONAL_RECIPE_KEYS) & set(export.metadata(plain))
    export.save(plain, tmp_path / "plain.safetensors")
    assert physalpaca.Estimator.from_file(tmp_path / "plain.safetensors").noise == "known"
    # The Rust loader refuses recipe keys that do not make sense.
    arrays = export.tensors(base)
    for bad, match in [({"noise_model": "weird"}, "noise_model"),
                       ({"scale_prior": {"shape": 0.5, "rate": 2.0, "discount": 0.9}}, "shape > 1"),
                       ({"noise_model": "known"}, "scale_prior"),
                       ({"task_options": {"nonsense": 1}}, "task option")]:
        save_file(arrays, str(tmp_path / "bad.safetensors"), metadata={"physalpaca": json.dumps({**meta, **bad})})
        with pytest.raises(physalpaca.WeightsError, match=match):
            physalpaca.Estimator.from_file(tmp_path / "bad.safetensors")


def test_restamp_records_the_recipe_of_the_command(tmp_path):
    import dataclasses

    model = make_model("adaptive")
    command = ("physalpaca-train fit --variant adaptive --scenario friction --noise-std-range 1e-3 1e-2 "
               "--noise-model scaled --iters 0 --seed 0 --out x.safetensors")
    model.cfg = dataclasses.replace(model.cfg, scenario="friction", command=command)
    path = tmp_path / "old.safetensors"
    export.save(model, path)  # the cfg says "known": as an older export wrote it
    before = export.tensors(export.load(path))
    assert "noise_model" not in export.read_metadata(path)
    export.restamp(path)
    meta = export.read_metadata(path)
    assert meta["noise_model"] == "scaled" and meta["task_options"] == {"noise_std_range": [1e-3, 1e-2]}
    after = export.tensors(export.load(path))
    assert all(np.array_equal(before[k], after[k]) for k in before)
