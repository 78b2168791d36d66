"""The trainer of the residual-force basis (``force_basis.py``): its rows
against the Rust core, its loss against the online recursion, and a run."""

import json
import math

import numpy as np
import physalpaca
import pytest
import torch

from physalpaca_train import force_basis as fb


@pytest.fixture(scope="module")
def tasks():
    return fb.sample_tasks(np.random.default_rng(5), 6, 40)


def test_rows_and_filter_are_the_rust_estimators():
    rng = np.random.default_rng(3)
    p = np.column_stack([[0.3, 0.2], [0.9, 1.3], [0.4, 0.0], [0.02, 0.0], [0.5, 0.0], [0.0, 0.1]])
    s0 = np.array([[0.0, 0.5, 2.0, -4.0], [0.1, -0.3, -1.0, 6.0]])
    forces = rng.uniform(-8, 8, (2, 50))
    states = physalpaca.simulate_batch(p, s0, forces, substeps=4) + 1e-3 * rng.standard_normal((2, 51, 4))
    y, H, z = fb.raw_rows(states, forces)
    for i in range(2):
        est = physalpaca.ForceSpaceEstimator(pole_row="midpoint", smoothing="binomial")  # the trainer's rows and filter
        observed = est.run(states[i], forces[i])["observed"]
        np.testing.assert_allclose(fb.smooth(y)[i], observed, rtol=1e-12, atol=1e-9)
    # The rows hold at the truth on noise-free data (discretization only).
    clean = physalpaca.simulate_batch(p[:1], s0[:1], forces[:1], substeps=4)  # its Coulomb friction, no lag
    y, H, z = fb.raw_rows(clean, forces[:1])
    theta = np.array([0.3, 0.27, 0.4, 0.9, 0.02 / 0.27, 0.5])  # μ_c = 0.5 N: task 0's Coulomb friction
    # (0.6% of the largest row measured; without the Coulomb column 3.3%.)
    assert np.abs(y - H @ theta).max() < 0.015 * np.abs(y).max()
    # The force history: z[..., 5 + j] is F_{k−1−j}, zero before the start.
    np.testing.assert_array_equal(z[0, 3:, 6], forces[0, 1:-2])
    assert np.all(z[0, :2, 6] == 0.0)


def recursion(model, tasks, i):
    """Sequential one-step Student-t log densities and the final mean, by the
    textbook NIG recursion (no discount, no process noise)."""
    X = model.design(tasks.H, tasks.z)[i].detach().numpy()
    y = tasks.y[i].numpy()
    R = model.noise(len(y)).detach().numpy()
    mu, P = (t.detach().numpy().copy() for t in model.prior())
    a, b = fb.SCALE_PRIOR
    total = 0.0
    for t in range(len(y)):
        S = X[t] @ P @ X[t].T + np.diag(R[t])
        e = y[t] - X[t] @ mu
        q = e @ np.linalg.solve(S, e)
        nu, d = 2 * a, 2
        total += (math.lgamma((nu + d) / 2) - math.lgamma(nu / 2) - d / 2 * math.log(nu * math.pi)
                  - 0.5 * np.linalg.slogdet((b / a) * S)[1] - (nu + d) / 2 * math.log1p(q / (nu * b / a)))
        K = P @ X[t].T @ np.linalg.inv(S)
        mu, P = mu + K @ e, P - K @ X[t] @ P
        a, b = a + 1, b + 0.5 * q
    return total, mu, b, P


@pytest.mark.parametrize("features", [0, 3])
def test_stacked_evidence_is_the_online_recursion(tasks, features):
    model = fb.build(features, seed=1)
    with torch.no_grad():
        evidence = fb.log_evidence(model, tasks).numpy()
        post = fb.posterior(model, tasks, tasks.y.shape[1])
    for i in range(len(evidence)):
        total, mu, rate, P = recursion(model, tasks, i)
        assert abs(evidence[i] - total) < 1e-8 * abs(total) + 1e-8
        np.testing.assert_allclose(post.mean[i].numpy(), mu, rtol=1e-8, atol=1e-10)
        # The scale statistics: a_n = a₀ + n (two rows a transition), and the
        # covariance is (b_n / a_n)·P_n, the marginal Student-t's scale.
        assert float(post.shape[i]) == fb.SCALE_PRIOR[0] + 40
        np.testing.assert_allclose(post.cov[i].numpy(), rate / post.shape[i].item() * P, rtol=1e-7, atol=1e-12)


def test_physics_only_reads_the_pole_and_training_lowers_the_loss(tasks):
    phys = fb.build(0, seed=2)
    with torch.no_grad():
        est = fb.read_out(fb.posterior(phys, tasks, 40))
    assert np.median(np.abs(est[:, 1] / tasks.truth[:, 1] - 1)) < 0.02
    model = fb.build(4, seed=2)
    fixed = fb.sample_tasks(np.random.default_rng(9), 16, 60)

    def loss():
        with torch.no_grad():
            return float(-fb.log_evidence(model, fixed).mean() / 120 + fb.LAMBDA * fb.physical_nll(model, fixed).mean())

    before = loss()
    curve = fb.train(model, 40, seed=4, batch=16, horizon=60, progress=False)
    assert curve[0][0] == 0 and curve[-1][0] == 39
    assert loss() < before - 0.05


def test_quick_run_writes_every_condition(tmp_path):
    assert fb.main(["--out", str(tmp_path), "--quick", "--save", str(tmp_path / "basis.pt")]) == 0
    res = json.loads((tmp_path / "force_basis.json").read_text())
    assert set(res["errors"]) == set(fb.CONDITIONS)
    for fams in res["errors"].values():
        for models in fams.values():
            assert set(models) == {"physics-only", "learned"}
            for e in models.values():
                assert len(e["m_p"]) == len(res["at"]) and all(np.isfinite(e["m_p"] + e["l"]))
    md = (tmp_path / "force_basis.md").read_text()
    assert res["command"] in md and "| actuator lag |" in md
    state = torch.load(tmp_path / "basis.pt")
    assert state["mu_w"].shape == (8,) and state["log_noise"].shape == (2,)


def test_the_core_runs_the_exported_basis_as_torch_does(tmp_path):
    """Export, read back by the core (physalpaca.ForceSpaceEstimator(basis=…)):
    its posterior after a run equals the trainer's batch posterior of the
    same file to rounding, so the network, the force history, the filter,
    the prior and the noise agree."""
    model = fb.build(8, seed=6)
    fb.train(model, 3, seed=6, batch=8, horizon=30, progress=False)  # away from the initialization
    path = tmp_path / "basis.safetensors"
    fb.export(model, path, "test")
    back = fb.load(path)
    rng = np.random.default_rng(8)
    p = np.array([[0.25, 0.8, 0.3, 0.01, 0.4, 0.08]])
    forces = rng.uniform(-8, 8, (1, 60))
    states = physalpaca.simulate_batch(p, np.array([[0.0, 0.3, 2.5, -1.0]]), forces, substeps=4)
    states = states + 2e-3 * rng.standard_normal(states.shape)
    y, H, z = fb.raw_rows(states, forces)
    tasks = fb.Tasks(p[:, :2], torch.tensor(fb.smooth(y)), torch.tensor(fb.smooth(H)), torch.tensor(z))
    with torch.no_grad():
        want = fb.posterior(back, tasks, 60)
        _, P_want = back.prior()
    core = physalpaca.ForceSpaceEstimator(basis=path, noise="known", process_noise=0.0)
    assert core.variant == "force-learned"
    mean0, cov0 = core.posterior()
    np.testing.assert_allclose(cov0, P_want.numpy(), rtol=1e-12, atol=1e-15)
    core.run(states[0], forces[0])
    mean, cov = core.posterior()
    np.testing.assert_allclose(mean, want.mean[0].numpy(), rtol=1e-6, atol=1e-8)
    # Under the unknown scale the mean is the same (it does not depend on s).
    scaled = physalpaca.ForceSpaceEstimator(basis=path, process_noise=0.0, max_hypotheses=1)
    scaled.run(states[0], forces[0])
    np.testing.assert_allclose(scaled.posterior()[0], mean, rtol=1e-9, atol=1e-12)
    # The learned columns matter: the physics-only block ends elsewhere.
    plain = physalpaca.ForceSpaceEstimator(noise="known", process_noise=0.0)
    plain.run(states[0], forces[0])
    assert np.abs(plain.posterior()[0] - mean[:fb.PHYS]).max() > 1e-4
    # It saves nothing, and says so.
    with pytest.raises(physalpaca.StateError):
        core.state_bytes()


def test_the_core_refuses_a_corrupt_basis(tmp_path):
    from safetensors.torch import load_file, save_file

    good = tmp_path / "good.safetensors"
    fb.export(fb.build(8, seed=1), good)
    tensors = load_file(str(good))
    cases = {
        "missing": ({k: v for k, v in tensors.items() if k != "noise_var"}, {"format": fb.BASIS_FORMAT}),
        "shape": ({**tensors, "input_mean": torch.zeros(7)}, {"format": fb.BASIS_FORMAT}),
        "dtype": ({**tensors, "noise_var": tensors["noise_var"].double()}, {"format": fb.BASIS_FORMAT}),
        "nan": ({**tensors, "prior_mean": torch.full((8,), float("nan"))}, {"format": fb.BASIS_FORMAT}),
        "std": ({**tensors, "input_std": torch.zeros(8)}, {"format": fb.BASIS_FORMAT}),
        "indefinite": ({**tensors, "prior_cov": -torch.eye(8)}, {"format": fb.BASIS_FORMAT}),
        "format": (tensors, {"format": "something else"}),
        "extra": ({**tensors, "bonus": torch.zeros(1)}, {"format": fb.BASIS_FORMAT}),
    }
    for name, (t, meta) in cases.items():
        path = tmp_path / f"{name}.safetensors"
        save_file(t, str(path), metadata=meta)
        with pytest.raises(physalpaca.WeightsError):
            physalpaca.ForceSpaceEstimator(basis=path)
    data = good.read_bytes()
    for cut in (0, 7, 100, len(data) - 3):
        (tmp_path / "cut.safetensors").write_bytes(data[:cut])
        with pytest.raises(physalpaca.WeightsError):
            physalpaca.ForceSpaceEstimator(basis=tmp_path / "cut.safetensors")
    with pytest.raises(physalpaca.WeightsError):
        physalpaca.ForceSpaceEstimator(basis=tmp_path / "absent.safetensors")


def test_the_shipped_basis_loads_by_name_and_reads_a_lagged_plant():
    """``basis="force-learned"``: the file in the crate, made by the recorded
    command; on a lagged plant it reads m_p closer than the physics-only block
    after 20 transitions (the trainer's headline, online: a median at least 20% lower)."""
    learned = physalpaca.ForceSpaceEstimator(basis="force-learned", max_hypotheses=1)
    assert learned.variant == "force-learned" and learned.posterior()[0].shape == (14,)
    rng = np.random.default_rng(11)
    n, T = 24, 20
    p = np.zeros((n, 6))
    p[:, :2] = np.column_stack([rng.uniform(0.1, 0.5, n), rng.uniform(0.5, 1.5, n)])
    p[:, 5] = rng.uniform(0.05, 0.15, n)
    forces = fb.cal.forces_sines_steps(rng, n, T)
    states = physalpaca.simulate_batch(p, fb.random_states(rng, n), forces, substeps=4)
    states = states + 1e-3 * rng.standard_normal(states.shape)
    err = {}
    for label, est in {"learned": learned, "physics": physalpaca.ForceSpaceEstimator(max_hypotheses=1)}.items():
        mp = est.run_batch(states, forces)["params_mean"][:, -1, 0]
        err[label] = np.abs(mp / p[:, 0] - 1)
    assert np.median(err["learned"]) < 0.8 * np.median(err["physics"]), err
