"""The noise-form choice (physalpaca_train/noise_form.py): the rule picks the
plug-in form only on a clear gain, the scores are the estimator's own log
predictive, and the key it writes sets the estimator's default."""

from __future__ import annotations

import numpy as np
import physalpaca
import pytest

from conftest import make_model
from physalpaca_train import export, noise_form
from physalpaca_train.variants import weights_path


def _known_noise_file(tmp_path):
    """A file trained with known noise (none ships: every shipped model learns the scale)."""
    path = tmp_path / "known.safetensors"
    export.save(make_model("adaptive"), path)
    assert export.read_metadata(path).get("noise_model", "known") == "known"
    return path

def test_the_rule_needs_a_gain_of_more_than_the_margin():
    rng = np.random.default_rng(3)
    base = rng.normal(15.0, 1.0, 200)
    noise = 0.01 * rng.standard_normal(200)
    clear = noise_form.choose({"scaled": base, "plugin": base + 0.01 + noise})
    assert clear["model"] == "plugin" and clear["log_score"]["tasks"] == 200
    assert clear["log_score"]["gain"] == pytest.approx(0.01, abs=0.003)
    # A gain inside the margin (here about one standard error) keeps the trained form.
    se = 0.01 / np.sqrt(200)
    unclear = noise_form.choose({"scaled": base, "plugin": base + se + noise - noise.mean()})
    assert unclear["model"] == "scaled"
    assert unclear["log_score"]["gain_se"] == pytest.approx(se, rel=0.15)
    worse = noise_form.choose({"scaled": base, "plugin": base - 0.05 + noise})
    assert worse["model"] == "scaled" and worse["log_score"]["wins"] < 10


def test_the_scores_are_the_estimators_log_predictive():
    path = weights_path("adaptive")
    per_task = noise_form.scores(path, tasks=3, steps=60, seed=5)
    batch = noise_form.fit_tasks(export.read_metadata(path), 3, 60, 5)
    for form in noise_form.FORMS:
        est = physalpaca.Estimator.from_file(path, max_hypotheses=16, noise=form, noise_shape="none",
                                             physical_floor="none")
        ll = est.run(batch.states[1], batch.forces[1])["log_likelihood"]
        assert per_task[form][1] == pytest.approx(ll[noise_form.START:].mean(), rel=1e-12)
    # The two forms are different likelihoods on the same runs.
    assert not np.allclose(per_task["scaled"], per_task["plugin"])


def test_the_written_form_is_the_estimators_default(tmp_path):
    src = weights_path("adaptive")
    dst = tmp_path / "wide.safetensors"
    dst.write_bytes(src.read_bytes())
    export.write_fitted(dst, "run_noise_model", {"model": "plugin", "command": "test"})
    assert physalpaca.Estimator.from_file(dst).noise == "plugin"
    # An explicit choice still wins over the file's.
    assert physalpaca.Estimator.from_file(dst, noise="scaled").noise == "scaled"
    export.write_fitted(dst, "run_noise_model", {"model": "scaled", "command": "test"})
    assert physalpaca.Estimator.from_file(dst).noise == "scaled"
    # A form the loader does not know, or a key on a file trained with known noise, is refused on both sides.
    export.write_fitted(dst, "run_noise_model", {"model": "laplace"})
    with pytest.raises(export.WeightsError, match="run_noise_model"):
        export.read_metadata(dst)
    with pytest.raises(physalpaca.WeightsError, match="run_noise_model.model `laplace`"):
        physalpaca.Estimator.from_file(dst)
    known = _known_noise_file(tmp_path)
    export.write_fitted(known, "run_noise_model", {"model": "plugin"})
    with pytest.raises(physalpaca.WeightsError, match="needs noise_model `scaled`"):
        physalpaca.Estimator.from_file(known)


def test_the_command_refuses_a_file_without_a_learned_scale(capsys, tmp_path):
    with pytest.raises(SystemExit):
        noise_form.main(["--weights", str(_known_noise_file(tmp_path)), "--dry-run"])
    assert "only a model trained with --noise-model scaled" in capsys.readouterr().err


def test_the_shipped_scaled_file_records_its_choice():
    meta = export.read_metadata(weights_path("adaptive"))
    form = meta["run_noise_model"]
    assert form["command"].startswith("physalpaca-train noise-form --weights ") and "adaptive." in form["command"]
    assert physalpaca.Estimator.pretrained("adaptive").noise == form["model"]
    s = form["log_score"]
    assert (form["model"] == "plugin") == (s["gain"] > noise_form.MARGIN * s["gain_se"])


@pytest.mark.parametrize("command", ["noise-form", "physical-floor"])
def test_a_file_that_is_not_a_weights_file_is_a_usage_error(tmp_path, capsys, command):
    from physalpaca_train import physical_floor

    bad = tmp_path / "notes.safetensors"
    bad.write_text("# not a safetensors file\n")
    main = noise_form.main if command == "noise-form" else physical_floor.main
    with pytest.raises(SystemExit):
        main(["--weights", str(bad), "--dry-run"])
    assert f"--weights {bad}: not a weights file" in capsys.readouterr().err
