"""The default noise model of the Bayesian nominal-ls estimator is the
nominal model's residual covariance, recomputed here on other tasks."""

import numpy as np
import physalpaca

from physalpaca_train import nominal_noise


def test_shipped_noise_matches_a_fresh_measurement():
    shipped = physalpaca.Estimator.pretrained("nominal-ls").noise_cov
    fresh = nominal_noise.second_moment(nominal_noise.nominal_residuals(200, 100, seed=7))
    # Variances to 25% (measured: within 15% between seeds 0 and 7).
    np.testing.assert_allclose(np.diag(fresh), np.diag(shipped), rtol=0.25)
    corr = lambda S: S / np.sqrt(np.outer(np.diag(S), np.diag(S)))  # noqa: E731
    np.testing.assert_allclose(corr(fresh), corr(shipped), atol=0.1)


def test_residual_is_zero_mean_and_far_above_the_sensor_noise():
    r = nominal_noise.nominal_residuals(50, 60, seed=3)
    sd = r.std(axis=0)
    assert np.all(np.abs(r.mean(axis=0)) < 0.2 * sd)
    # The model error dominates the sensor noise (σ = 1e-3 on each state, √2·1e-3 on y).
    assert np.all(sd > 3 * np.sqrt(2) * 1e-3)


def test_cli_prints_the_matrix(capsys):
    assert nominal_noise.main(["--tasks", "5", "--horizon", "10"]) == 0
    out = capsys.readouterr().out
    assert "Σ_ε" in out and out.count(",\n") == 4
