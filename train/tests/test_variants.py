"""``variants``, the one list of each, against what ships: the weights files,
their metadata and the wheel's embedded models."""

import physalpaca
import pytest
from safetensors import safe_open

from physalpaca_train import export
from physalpaca_train.cli import config_from_command
from physalpaca_train.variants import (ADAPTIVE, DEFAULT_WEIGHTS, ORTHOGONAL, SCENARIO_TABLE, SCENARIOS, SHIPPED,
                                       VARIANTS, n_params, weights_path)


def test_the_lists_hang_together():
    assert set(ADAPTIVE) < set(VARIANTS) and ORTHOGONAL in ADAPTIVE
    assert set(SCENARIOS) < set(SCENARIO_TABLE)
    assert all(s.variant in VARIANTS and s.scenario in SCENARIOS for s in SHIPPED.values())


def test_shipped_names_are_the_weights_files_and_the_wheels_models():
    assert sorted(p.stem for p in DEFAULT_WEIGHTS.glob("*.safetensors")) == sorted(SHIPPED)
    assert sorted(n for n in physalpaca.Estimator.pretrained_names() if n != "nominal-ls") == sorted(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_file_is_its_variant_trained_on_its_scenario_with_the_defaults(name):
    path = weights_path(name)
    meta = export.read_metadata(path)
    shipped = SHIPPED[name]
    assert (meta["variant"], meta["scenario"]) == shipped[:2]
    # The file was trained by the shipped recipe (variants.SHIPPED), word for word.
    assert meta["command"] == shipped.command(name)
    # The metadata keys alone rebuild the whole recipe that the recorded
    # command trains: the task options, the likelihood and the loss weights.
    recorded = config_from_command(meta["command"], world_size=meta.get("world_size", 1))
    assert export.config_from_metadata(meta) == recorded
    assert (recorded.variant, recorded.scenario) == shipped[:2]
    top = SCENARIO_TABLE[shipped.scenario].noise_std if recorded.noise_std_range is None else recorded.noise_std_range[1]
    assert meta["noise_std"] == top
    with safe_open(str(path), framework="np") as f:
        assert f.get_tensor("prior_mean").shape == (n_params(shipped.variant),)
    est = physalpaca.Estimator.pretrained(name)
    assert est.variant == shipped.variant and est.dim == n_params(shipped.variant)
    # The estimator runs with the likelihood the model was trained with, in
    # the form the file records (a scaled-likelihood file: conjugate or plug-in).
    ran = meta.get("run_noise_model", {}).get("model", "scaled") if recorded.noise_model == "scaled" else "known"
    assert recorded.noise_model in ("known", "scaled") and est.noise == ran
