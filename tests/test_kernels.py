"""The kernel paths from Python (`kernels=` option, `Estimator.kernels`,
`physalpaca.kernel_paths()`): every supported path gives the portable
path's numbers to rounding, and an unknown or unsupported one is refused
with the argument named."""

from __future__ import annotations

import numpy as np
import pytest

import physalpaca

PATHS = physalpaca.kernel_paths()


def rollout(n: int = 200, seed: int = 4):
    plant = physalpaca.CartPole(pole_mass=0.3, pole_length=0.85, dt=0.05, substeps=4)
    rng = np.random.default_rng(seed)
    forces = 6 * np.sin(0.9 * np.arange(n)) + rng.normal(0, 1, n)
    states = plant.rollout([0.0, 0.0, 0.4, 0.0], forces) + rng.normal(0, 1e-3, (n + 1, 4))
    return states, forces


def test_portable_is_always_supported_and_auto_is_the_fastest():
    assert PATHS[0] == "portable"
    assert set(PATHS) <= {"portable", "avx2", "avx512"}
    assert physalpaca.Estimator.pretrained("adaptive").kernels == PATHS[-1]
    assert physalpaca.Estimator.pretrained("adaptive", kernels="auto").kernels == PATHS[-1]


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("max_hypotheses", [1, 16])
def test_every_path_matches_portable(path, max_hypotheses):
    states, forces = rollout()
    ref = physalpaca.Estimator.pretrained("adaptive", kernels="portable", max_hypotheses=max_hypotheses).run(states, forces)
    est = physalpaca.Estimator.pretrained("adaptive", kernels=path, max_hypotheses=max_hypotheses)
    assert est.kernels == path
    out = est.run(states, forces)
    sd = np.sqrt(np.einsum("tii->ti", ref["pred_cov"]))
    assert np.max(np.abs(out["pred_mean"] - ref["pred_mean"]) / sd) < 1e-9
    np.testing.assert_allclose(out["log_likelihood"], ref["log_likelihood"], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(out["params_mean"], ref["params_mean"], rtol=1e-9)
    # Deterministic: the same path again gives the same bits.
    again = physalpaca.Estimator.pretrained("adaptive", kernels=path, max_hypotheses=max_hypotheses).run(states, forces)
    assert np.array_equal(again["log_likelihood"], out["log_likelihood"])


def test_unknown_and_unsupported_paths_are_refused():
    with pytest.raises(physalpaca.InvalidInputError, match="`kernels` must be one of"):
        physalpaca.Estimator.pretrained("adaptive", kernels="sse9")
    with pytest.raises(TypeError, match="`kernels` must be a"):
        physalpaca.Estimator.pretrained("adaptive", kernels=2)
    for path in {"avx2", "avx512"} - set(PATHS):
        with pytest.raises(physalpaca.InvalidInputError, match="not supported by this CPU"):
            physalpaca.Estimator.pretrained("adaptive", kernels=path)


def test_copies_keep_the_path_and_pickles_take_the_fastest():
    import copy
    import pickle

    est = physalpaca.Estimator.pretrained("adaptive", kernels="portable")
    assert copy.deepcopy(est).kernels == "portable"
    assert pickle.loads(pickle.dumps(est)).kernels == PATHS[-1]


def test_nominal_ls_accepts_a_path_and_stays_portable():
    est = physalpaca.Estimator.pretrained("nominal-ls", kernels=PATHS[-1])
    assert est.kernels == "portable"
