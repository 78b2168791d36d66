"""Task sampling: deterministic, in range, and really from the Rust simulator."""

import hashlib
import json

import numpy as np
import physalpaca
import pytest

from physalpaca_train.config import TrainConfig
from physalpaca_train.data import network_inputs, random_forces, sample_tasks
from physalpaca_train.loss import draw_context_sizes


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


#: Drawn at commit 06dd16f, before the wider-task options (issue #16), by
#: ``_fingerprint``: the digest of everything the generator alone decides
#: (parameters, context sizes, the generator's state afterwards: exact on any
#: machine) and sums of the simulated states and forces (these go through
#: the simulator and np.sin, so they are compared to 1e-12). On the machine
#: of that commit the full default batches were byte-identical too.
BEFORE_WIDER_TASKS = {
    "clean": ("24b45c5eabfbe1e1", [-213.77451095039783, 1255.2365023976365, 534.9580040196392,
                                   -112.21307421572757, 1018.0779764101396, 605.65999940588]),
    "noisy": ("24b45c5eabfbe1e1", [-213.57671638906035, 1255.4648241945947, 534.9580040196392,
                                   -111.85194608072425, 1018.4453934381805, 605.65999940588]),
    "friction": ("59eb6b5e0526a337", [-126.62762181384176, 1037.1370484366475, 534.9580040196392,
                                      -61.88144088342571, 899.3996989072119, 605.65999940588]),
}


def _fingerprint(cfg):
    rng = np.random.default_rng(7)
    h = hashlib.sha256()
    sums = []
    for _ in range(2):
        batch = sample_tasks(cfg, rng, 4)
        tau = draw_context_sizes(rng, 4, cfg.max_context)
        h.update(batch.params.tobytes())
        h.update(tau.tobytes())
        sums += [float(batch.states.sum()), float(np.abs(batch.states).sum()), float(np.abs(batch.forces).sum())]
    h.update(json.dumps(rng.bit_generator.state["state"]).encode())
    return h.hexdigest()[:16], sums


@pytest.mark.parametrize("scenario", sorted(BEFORE_WIDER_TASKS))
def test_default_tasks_are_those_before_the_wider_task_options(scenario):
    digest, sums = _fingerprint(TrainConfig(scenario=scenario))
    want_digest, want_sums = BEFORE_WIDER_TASKS[scenario]
    assert digest == want_digest
    np.testing.assert_allclose(sums, want_sums, rtol=1e-12, atol=0)


def test_noise_std_range_draws_each_task_log_uniform():
    lo, hi = 1e-3, 1e-2
    cfg = TrainConfig(noise_std_range=(lo, hi))
    noisy = sample_tasks(cfg, np.random.default_rng(0), 2000, 8)
    sigma = noisy.noise_std
    assert sigma.shape == (2000,) and sigma.min() >= lo and sigma.max() <= hi
    u = np.log(sigma / lo) / np.log(hi / lo)  # uniform on [0, 1] if log-uniform
    assert abs(u.mean() - 0.5) < 0.03 and abs(u.std() - 12 ** -0.5) < 0.02
    assert abs(np.mean(sigma < np.sqrt(lo * hi)) - 0.5) < 0.04
    # The states: the same clean trajectories plus noise of each task's σ.
    clean = sample_tasks(cfg.replace(noise_std_range=None, noise_std=0.0), np.random.default_rng(0), 2000, 8)
    assert np.array_equal(clean.params, noisy.params) and np.array_equal(clean.forces, noisy.forces)
    ratio = ((noisy.states - clean.states) ** 2).mean(axis=(1, 2)) / sigma ** 2  # 36 values per task
    assert abs(ratio.mean() - 1) < 0.02 and ratio.min() > 0.2 and ratio.max() < 2.5
    assert noisy.take(slice(3, 5)).noise_std.tolist() == sigma[3:5].tolist()


def test_friction_zero_prob_puts_mass_at_exactly_zero():
    cfg = TrainConfig(scenario="friction", friction_zero_prob=0.3)
    p = sample_tasks(cfg, np.random.default_rng(1), 2000, 4).params
    for k, hi in ((2, 1.0), (3, 0.05)):
        zero = p[:, k] == 0.0
        assert abs(zero.mean() - 0.3) < 0.04, zero.mean()
        assert np.all(p[~zero, k] > 0) and p[:, k].max() <= hi and p[~zero, k].max() > 0.9 * hi
    both = (p[:, 2] == 0) & (p[:, 3] == 0)
    assert abs(both.mean() - 0.09) < 0.03  # independently
    # Without the option no friction coefficient is exactly zero.
    assert np.all(sample_tasks(TrainConfig(scenario="friction"), np.random.default_rng(1), 500, 4).params[:, 2:] > 0)


def test_initial_speeds_and_force_bounds_widen():
    cfg = TrainConfig(initial_speed=(3.0, 10.0), force_amplitude_range=(5.0, 20.0))
    batch = sample_tasks(cfg, np.random.default_rng(2), 1000, 40)
    s0 = batch.states[:, 0]
    assert np.abs(s0[:, 1]).max() <= 3 + 5e-3 and np.abs(s0[:, 1]).max() > 2.9
    assert np.abs(s0[:, 3]).max() <= 10 + 5e-3 and np.abs(s0[:, 3]).max() > 9.9
    peak = np.abs(batch.forces).max(axis=1)
    assert peak.max() <= 20.0 and peak.max() > 15.0 and peak.min() < 8.0


def test_initial_speed_share_keeps_the_other_tasks_at_the_default_speeds():
    cfg = TrainConfig(initial_speed=(3.0, 10.0), initial_speed_share=0.25)
    s0 = sample_tasks(cfg, np.random.default_rng(5), 4000, 2).states[:, 0]
    fast = (np.abs(s0[:, 1]) > 1.0 + 5e-3) | (np.abs(s0[:, 3]) > 2.0 + 5e-3)
    # A wide task lands outside the default box with probability
    # 1 − (1/3)(1/5) = 14/15, so about 0.25 · 14/15 of the tasks are fast.
    assert abs(fast.mean() - 0.25 * 14 / 15) < 0.03
    assert np.abs(s0[:, 3]).max() > 9.9 and np.abs(s0[:, 3]).max() <= 10 + 5e-3
    # The others are uniform over the default box: their |ω| reaches 2.
    slow = s0[~fast]
    assert np.abs(slow[:, 3]).max() > 1.95 and abs(np.mean(np.abs(slow[:, 3]) < 1.0) - 0.5) < 0.05
    # Share 1 (the default) draws the same tasks as before the option existed.
    a = sample_tasks(TrainConfig(initial_speed=(3.0, 10.0)), np.random.default_rng(6), 50, 3).states
    b = sample_tasks(TrainConfig(initial_speed=(3.0, 10.0), initial_speed_share=1.0), np.random.default_rng(6), 50,
                     3).states
    assert np.array_equal(a, b)


@pytest.mark.parametrize("bad", [dict(noise_std_range=(0.0, 1e-2)), dict(noise_std_range=(1e-2, 1e-3)),
                                 dict(friction_zero_prob=1.5), dict(initial_speed=(-1.0, 2.0)),
                                 dict(initial_speed_share=1.5), dict(initial_speed_share=-0.1),
                                 dict(force_amplitude_range=(5.0, 1.0))])
def test_config_refuses_bad_task_options(bad):
    with pytest.raises(ValueError):
        TrainConfig(**bad)


def test_coverage_reports_the_speeds_and_the_wide_tasks_reach_further():
    from physalpaca_train.coverage import rows, speed_quantiles

    states = np.zeros((2, 3, 4))
    states[..., 3] = [[-4.0, 1.0, 2.0], [0.0, 3.0, -5.0]]
    q = speed_quantiles(states, (0.5, 1.0))
    assert q["omega"].tolist() == [2.5, 5.0] and q["v"].tolist() == [0.0, 0.0]
    table = dict(rows(300, 0))
    wide = table["wide tasks (config.WIDE_TASKS), T=60"]
    today = table["today's tasks, clean, T=60"]
    assert wide["omega"][2] > today["omega"][2] + 1.0 and wide["v"][2] > today["v"][2]
