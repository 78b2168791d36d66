"""Task sampling: deterministic, in range, and really from the Rust simulator."""

import numpy as np
import physalpaca

from physalpaca_train.config import TrainConfig
from physalpaca_train.data import network_inputs, random_forces, sample_tasks


def test_same_seed_same_tasks_other_seed_other_tasks():
    cfg = TrainConfig(scenario="friction")
    a = sample_tasks(cfg, np.random.default_rng(3), 8)
    b = sample_tasks(cfg, np.random.default_rng(3), 8)
    c = sample_tasks(cfg, np.random.default_rng(4), 8)
    assert np.array_equal(a.states, b.states) and np.array_equal(a.forces, b.forces)
    assert not np.array_equal(a.states, c.states)


def test_ranges_and_shapes():
    cfg = TrainConfig(scenario="friction")
    batch = sample_tasks(cfg, np.random.default_rng(0), 500)
    assert batch.states.shape == (500, 61, 4) and batch.forces.shape == (500, 60)
    lo, hi = batch.params.min(0), batch.params.max(0)
    assert lo[0] >= 0.1 and hi[0] <= 0.5 and lo[1] >= 0.5 and hi[1] <= 1.5
    assert lo[2] >= 0 and hi[2] <= 1 and lo[3] >= 0 and hi[3] <= 0.05 and hi[3] > 0.04
    s0 = batch.states[:, 0]
    assert np.all(np.abs(s0[:, [0, 1]]) <= 1 + 5e-3) and np.all(np.abs(s0[:, 3]) <= 2 + 5e-3)
    assert np.all(np.abs(s0[:, 2]) <= np.pi + 5e-3) and s0[:, 2].std() > 1.5  # the whole circle
    assert np.array_equal(batch.targets, batch.states[:, 1:] - batch.states[:, :-1])
    assert np.allclose(batch.theta_nom[:, 1], batch.params[:, 0] * batch.params[:, 1])
    clean = sample_tasks(TrainConfig(), np.random.default_rng(0), 50)
    assert np.all(clean.params[:, 2:] == 0)


def test_forces_are_bounded_band_limited_and_not_trivial():
    f = random_forces(np.random.default_rng(1), 200, 2000, 0.05)
    assert np.abs(f).max() <= 10.0 and np.abs(f).max() > 8.0
    # Nothing above 2 Hz: the spectrum of each row beyond 2.2 Hz is negligible.
    spec = np.abs(np.fft.rfft(f * np.hanning(2000), axis=1)) ** 2
    freqs = np.fft.rfftfreq(2000, 0.05)
    assert spec[:, freqs > 2.2].sum() < 1e-3 * spec.sum()


def test_trajectories_are_the_rust_simulator_plus_noise():
    quiet = TrainConfig(scenario="clean", noise_std=0.0)
    exact = sample_tasks(quiet, np.random.default_rng(9), 3, 30)
    for k in range(3):
        m_p, l = exact.params[k, :2]
        sim = physalpaca.CartPole(m_p, l, dt=0.05, substeps=4)
        np.testing.assert_array_equal(sim.rollout(exact.states[k, 0], exact.forces[k]), exact.states[k])
    noisy = sample_tasks(TrainConfig(scenario="noisy"), np.random.default_rng(9), 3, 30)
    assert np.array_equal(noisy.params, exact.params) and np.array_equal(noisy.forces, exact.forces)
    noise = noisy.states - exact.states
    assert abs(noise.std() - 1e-2) < 1.5e-3 and abs(noise.mean()) < 2e-3
    z = network_inputs(noisy.states[:, :-1], noisy.forces)
    assert z.shape == (3, 30, 5) and np.allclose(z[..., 1] ** 2 + z[..., 2] ** 2, 1)
