"""``physalpaca-train recipe-check``: what it refuses (its numbers are
checked against the calibration page in ``test_calibration.py``)."""

import pytest

from physalpaca_train import recipe_check
from physalpaca_train.variants import weights_path


@pytest.mark.parametrize("args, says", [
    (["--weights", "no-such-file.safetensors"], "--weights: no-such-file.safetensors is not a file"),
    (["--weights", str(weights_path("adaptive")), "--tasks", "1"], "--tasks >= 2"),
    (["--weights", str(weights_path("adaptive")), "--steps", "100"], "--steps >= 200"),
    (["--weights", str(weights_path("adaptive")), "--noise", "loud"], "invalid choice: 'loud'"),
])
def test_bad_arguments_are_refused_by_name(args, says, capsys):
    with pytest.raises(SystemExit) as e:
        recipe_check.main(args)
    assert e.value.code == 2 and says in capsys.readouterr().err


def test_a_file_the_loader_refuses_is_named_with_the_loaders_reason(tmp_path, capsys):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x01\x02\x03")
    with pytest.raises(SystemExit) as e:
        recipe_check.main(["--weights", str(bad)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and f"--weights: {bad}: weights refused" in err
