"""Data-parallel training (``distributed.py``): two gloo processes on loopback,
CPU only; the prefetcher; ``--device cuda`` without CUDA."""

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import physalpaca
import pytest
import torch
import torch.multiprocessing as mp

from conftest import make_model
from physalpaca_train import cli, export, fit
from physalpaca_train.config import TrainConfig
from physalpaca_train.distributed import World, rank_seed, session

LOOPBACK = "127.0.0.1"
#: Seconds one two-process run may take before the test fails (and kills it).
TIMEOUT = 120
#: Tasks per rank: the 2-rank runs see 2·B tasks per step.
B = 4
#: A tiny fit that still has every loss term (nll, parameter, orthogonality).
TINY = dict(variant="adaptive-orth", iters=4, batch_tasks=B, input_stats_tasks=32, seed=5)


#: Gloo's connections on the loopback interface (Linux names it ``lo``), unless set.
LOOPBACK_ENV = {"GLOO_SOCKET_IFNAME": "lo"} if sys.platform.startswith("linux") else {}


def _free_port() -> int:
    """A port free now on loopback (another process could take it before the
    rendezvous does; unlikely in a test run)."""
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def _float64_network(base=fit.build_model):
    """``fit.build_model`` with the layers in float64 (training runs them in float32)."""

    def build(cfg):
        model = base(cfg)
        model.layers.double()
        return model

    return build


def _recording_clip(norms: list, clip=torch.nn.utils.clip_grad_norm_):
    """``clip_grad_norm_`` that appends each step's gradient norm (before clipping) to ``norms``."""

    def clip_(parameters, max_norm):
        norm = clip(parameters, max_norm)
        norms.append(float(norm))
        return norm

    return clip_


def _rank_main(rank: int, port: int, out: str, cfg_kwargs: dict, fail_at: int, float64: bool) -> None:
    """One rank of a 2-process run; writes its parameters, curve and gradient
    norms to ``out``.

    ``fail_at`` > 0: rank 1's loss raises ``LinAlgError`` at that step (before
    any collective of the step), as a numerically failed batch does.
    ``float64``: the network runs in float64."""
    for key, value in LOOPBACK_ENV.items():
        os.environ.setdefault(key, value)
    if float64:
        fit.build_model = _float64_network()
    norms: list = []
    torch.nn.utils.clip_grad_norm_ = _recording_clip(norms)
    os.environ.update(MASTER_ADDR=LOOPBACK, MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE="2",
                      LOCAL_RANK=str(rank))
    if fail_at and rank == 1:
        real, calls = fit.alpaca_loss, []

        def failing(*args, **kwargs):
            calls.append(None)
            if len(calls) == fail_at:
                raise torch.linalg.LinAlgError("injected")
            return real(*args, **kwargs)

        fit.alpaca_loss = failing
    world = World.from_env()
    cfg = TrainConfig(**cfg_kwargs, world_size=2)
    with session(world, "cpu"):
        # Rank 1 prefetches, rank 0 does not: the batches are the same either way.
        model, curve = fit.train(cfg, progress=False, world=world, batches=fit.split_batches, prefetch=rank == 1)
    torch.save({k: v.detach().clone() for k, v in model.named_parameters()}, Path(out) / f"rank{rank}.pt")
    (Path(out) / f"rank{rank}.json").write_text(json.dumps({"rows": curve.rows, "skipped": curve.skipped,
                                                           "norms": norms}))


def _two_ranks(tmp_path, cfg_kwargs: dict, fail_at: int = 0, float64: bool = False):
    """Runs ``_rank_main`` on 2 processes (bounded by TIMEOUT); their parameters and curves."""
    ctx = mp.start_processes(_rank_main, args=(_free_port(), str(tmp_path), cfg_kwargs, fail_at, float64), nprocs=2,
                             join=False, start_method="spawn")
    deadline = time.monotonic() + TIMEOUT
    try:
        while not ctx.join(timeout=1.0):
            if time.monotonic() > deadline:
                pytest.fail(f"2-process training did not finish in {TIMEOUT} s (deadlock?)")
    finally:
        for p in ctx.processes:
            if p.is_alive():
                p.kill()
    params = [torch.load(tmp_path / f"rank{r}.pt") for r in range(2)]
    curves = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in range(2)]
    return params, curves


def test_torchrun_fit_trains_once_and_rank_0_writes_the_world_into_the_file(tmp_path):
    out = tmp_path / "m.safetensors"
    script = Path(sys.executable).with_name("physalpaca-train")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "--no-python",
           str(script), "fit", "--variant", "adaptive", "--iters", "3", "--batch-tasks", str(B), "--out", str(out),
           "--quiet"]
    env = {**LOOPBACK_ENV, **os.environ, "OMP_NUM_THREADS": "1"}
    run = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert run.returncode == 0, run.stderr[-3000:]
    # Rank 0 alone reports (and writes): one line, not one per process.
    assert run.stdout.count("physalpaca-train: wrote") == 1, run.stdout
    assert "over 2 process(es), 8 tasks per step" in run.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.csv", "m.png", "m.safetensors"]
    assert len(out.with_suffix(".csv").read_text().splitlines()) == 1 + 3
    est = physalpaca.Estimator.from_file(str(out))
    assert est.metadata["world_size"] == 2 and est.metadata["effective_batch_tasks"] == 2 * B
    cfg = export.config_from_metadata(export.read_metadata(out))
    assert (cfg.world_size, cfg.batch_tasks, cfg.effective_batch_tasks) == (2, B, 2 * B)


def test_two_ranks_on_halves_of_a_batch_train_what_one_process_trains_on_the_whole(tmp_path, monkeypatch):
    params, curves = _two_ranks(tmp_path, TINY, float64=True)
    # Same averaged gradients, same Adam steps: the ranks agree bit for bit.
    assert all(torch.equal(params[0][k], params[1][k]) for k in params[0])
    assert curves[0]["norms"] == curves[1]["norms"]
    norms: list = []
    monkeypatch.setattr(fit, "build_model", _float64_network())
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", _recording_clip(norms))
    model, curve = fit.train(TrainConfig(**{**TINY, "batch_tasks": 2 * B}), progress=False)
    # The network runs in float64 here (float32 in training): Adam divides each
    # gradient component by its own running magnitude, which turns float32
    # rounding in components where the tasks' terms cancel into parameter
    # differences ~3e-6 after 4 steps; in float64 they are ~2e-13. So 1e-10:
    # 500 times the float64 differences, 10^7 times smaller than one Adam step
    # (lr = 1e-3), and a wrong scale of the averaged gradient (which Adam would
    # nearly hide) still shows in the gradient norms before clipping.
    for name, p in model.named_parameters():
        torch.testing.assert_close(params[0][name], p.detach(), rtol=0, atol=1e-10, msg=name)
    np.testing.assert_allclose(curves[0]["norms"], norms, rtol=1e-9)
    assert len(norms) == TINY["iters"] and max(norms) > TrainConfig().grad_clip  # clipping was exercised
    # The curve of rank 0 is the global batch's loss (all four terms).
    np.testing.assert_allclose(np.array(curves[0]["rows"])[:, 1:5], np.array(curve.rows)[:, 1:5],
                               rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("variant", ["alpaca", "adaptive-orth"])
def test_a_batch_failing_on_one_rank_is_skipped_by_both_without_deadlock(tmp_path, variant):
    # adaptive-orth: the healthy rank learns of the failure inside the loss
    # (the orthogonality term's agreement); alpaca: after it.
    params, curves = _two_ranks(tmp_path, {**TINY, "variant": variant}, fail_at=2)
    assert [c["skipped"] for c in curves] == [1, 1]
    assert [r[:5] for r in curves[0]["rows"]] == [r[:5] for r in curves[1]["rows"]]
    assert all(torch.equal(params[0][k], params[1][k]) for k in params[0])


def test_ranks_draw_their_own_tasks_and_one_process_keeps_its_stream():
    assert rank_seed(7, World()) == [7, 1]
    streams = [np.random.default_rng(rank_seed(7, World(rank=r, size=2))).random(4) for r in range(2)]
    single = np.random.default_rng([7, 1]).random(4)
    assert not np.array_equal(streams[0], streams[1])
    assert not any(np.array_equal(s, single) for s in streams)


def test_world_size_is_in_the_metadata_only_when_more_than_one_process_trains(tmp_path):
    from safetensors.numpy import save_file

    model = make_model("adaptive")
    assert not set(export.OPTIONAL_METADATA_KEYS) & set(export.metadata(model))
    model.cfg = model.cfg.replace(world_size=3, batch_tasks=5)
    meta = export.metadata(model)
    assert (meta["world_size"], meta["effective_batch_tasks"]) == (3, 15)
    path = tmp_path / "m.safetensors"
    export.save(model, path)
    assert physalpaca.Estimator.from_file(str(path)).metadata["effective_batch_tasks"] == 15
    assert export.load(path).cfg.effective_batch_tasks == 15
    # Both readers refuse what is not an integer >= 1.
    bad = tmp_path / "bad.safetensors"
    save_file(export.tensors(model), str(bad), metadata={"physalpaca": json.dumps({**meta, "world_size": 0})})
    with pytest.raises(export.WeightsError, match="world_size"):
        export.read_metadata(bad)
    with pytest.raises(physalpaca.WeightsError, match="world_size"):
        physalpaca.Estimator.from_file(str(bad))


def test_prefetching_changes_nothing_but_the_thread_that_simulates():
    cfg = TrainConfig(**{**TINY, "variant": "adaptive", "iters": 3})
    runs = [fit.train(cfg, progress=False, prefetch=prefetch) for prefetch in (False, True)]
    (plain, plain_curve), (pre, pre_curve) = runs
    assert all(torch.equal(a, b) for a, b in zip(plain.state_dict().values(), pre.state_dict().values()))
    assert [r[:5] for r in plain_curve.rows] == [r[:5] for r in pre_curve.rows]

    threads = []

    def draw():
        threads.append(threading.current_thread().name)
        return len(threads)

    assert list(fit.batch_stream(draw, 5, prefetch=True)) == [1, 2, 3, 4, 5]
    assert len(threads) == 5 and all(t.startswith("physalpaca-prefetch") for t in threads)
    assert list(fit.batch_stream(draw, 0, prefetch=True)) == [] and len(threads) == 5


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without CUDA")
def test_device_cuda_without_cuda_is_a_clear_refusal(tmp_path, capsys):
    out = tmp_path / "m.safetensors"
    assert cli.main(["fit", "--variant", "alpaca", "--out", str(out), "--iters", "1", "--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert "--device cuda" in err and "CUDA is not available" in err and "Traceback" not in err
    assert not out.exists()
