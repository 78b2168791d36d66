"""Data-parallel meta-training: the world of ``torchrun`` and the per-step collectives.

``physalpaca-train fit`` started by ``torchrun`` (which sets ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``) trains one
model with every process: rank r of W draws its own ``batch_tasks`` tasks per
step (:func:`rank_seed`), the gradients are averaged over the ranks, and every
rank applies the same clipped Adam step, so the ranks hold the same weights
throughout and rank 0 alone writes them. Backend: gloo on CPU, nccl on CUDA.
Without ``torchrun``, or with ``WORLD_SIZE=1``, there is no process group and
training is the single-process code path, bit for bit.

Why an explicit ``all_reduce`` of the gradients and not
``DistributedDataParallel``: the loss is not ``model.forward`` (``loss.py``
calls ``features``, ``prior`` and ``noise_cov``), which DDP's reducer needs to
see; the skip of a numerically failed batch must be agreed on *before* any
rank starts its backward pass (DDP would start reducing inside ``backward``);
and the model is small (about 14 000 parameters), so DDP's overlap of communication
with the backward pass buys nothing over one flat ``all_reduce`` per step.
Each step runs exactly these collectives, in this order, on every rank:

1. :meth:`Sync.agree`: a flag, so that all ranks skip a batch on which any
   rank hit ``torch.linalg.LinAlgError`` (no rank waits for a peer that
   skipped);
2. with the orthogonality term: the batch Gram sum (:meth:`Sync.orthogonality`);
3. :meth:`Sync.average`: the gradients and the four loss values, averaged.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator, List

import numpy as np
import torch
import torch.distributed as dist

from .loss import gram_penalty, gram_sum


@dataclass(frozen=True)
class World:
    """This process's place among the training processes."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that shows progress and writes the outputs."""
        return self.rank == 0

    @classmethod
    def from_env(cls) -> "World":
        """The world ``torchrun`` describes in the environment (one process without it)."""
        size = int(os.environ.get("WORLD_SIZE", "1"))
        rank = int(os.environ.get("RANK", "0"))
        local = int(os.environ.get("LOCAL_RANK", str(rank)))
        if size < 1 or not 0 <= rank < size:
            raise ValueError(f"RANK={rank} and WORLD_SIZE={size} from the environment do not fit together")
        return cls(rank=rank, size=size, local_rank=local)


def rank_seed(seed: int, world: World) -> List[int]:
    """The entropy of this rank's task stream.

    One process: ``[seed, 1]``, the stream of single-process training.
    Rank r of W > 1: ``[seed, 1, W, r]`` (numpy's ``SeedSequence`` pads short
    entropy with zeros, so W ≥ 2 in third place keeps every rank's stream
    apart from the single-process one and from each other).
    """
    return [seed, 1] if world.size == 1 else [seed, 1, world.size, world.rank]


def device_for(device: str, world: World) -> str:
    """The device this rank trains on: ``cuda:LOCAL_RANK`` for CUDA under torchrun."""
    if device.startswith("cuda") and world.size > 1:
        if world.local_rank >= torch.cuda.device_count():
            raise ValueError(f"--device cuda: LOCAL_RANK {world.local_rank} but only "
                             f"{torch.cuda.device_count()} CUDA device(s) on this node")
        return f"cuda:{world.local_rank}"
    return device


@contextmanager
def session(world: World, device: str) -> Iterator[None]:
    """The process group of ``world`` while the block runs (nothing for one process)."""
    if world.size == 1:
        yield
        return
    cuda = device.startswith("cuda")
    if cuda:
        torch.cuda.set_device(torch.device(device))
    dist.init_process_group(backend="nccl" if cuda else "gloo", init_method="env://",
                            rank=world.rank, world_size=world.size)
    try:
        yield
        # Teardown is collective: without this barrier the first rank to finish
        # closes its connections (rank 0 also its rendezvous store) while a
        # peer may still be tearing down. One CI run saw rank 0 abort after
        # training ("terminate called without an active exception"), which
        # fits that race; 22 local runs since did not reproduce it.
        dist.barrier()
    finally:
        dist.destroy_process_group()


class PeerSkipped(torch.linalg.LinAlgError):
    """Another rank's batch failed numerically: this rank skips the step too."""


class Sync:
    """The collectives of one data-parallel training run (see the module docstring)."""

    def __init__(self, world: World, model: torch.nn.Module):
        if not dist.is_initialized() or dist.get_world_size() != world.size:
            raise RuntimeError(f"a process group of {world.size} processes must be initialized (distributed.session)")
        self.world = world
        self.device = model.input_mean.device
        self._agreed = None
        # Same seed ⇒ same initial weights already; rank 0's copy makes sure of it.
        with torch.no_grad():
            for p in model.parameters():
                dist.broadcast(p.data, src=0)

    def new_step(self) -> None:
        """Forgets the last step's agreement."""
        self._agreed = None

    def agree(self, ok: bool) -> bool:
        """Whether every rank's batch is usable this step (one collective per step;
        a second call in the same step returns the first answer)."""
        if self._agreed is None:
            flag = torch.tensor([0.0 if ok else 1.0], dtype=torch.float64, device=self.device)
            dist.all_reduce(flag)
            self._agreed = flag.item() == 0.0
        return self._agreed

    def orthogonality(self, Phi: torch.Tensor) -> torch.Tensor:
        """The orthogonality term of the *global* batch (``loss.orthogonality`` of
        all W·B inputs), from this rank's B inputs ``Phi (B, 4, P)``.

        Its value is the global term; its gradient is W times this rank's share,
        so that after :meth:`average` divides by W the gradient is the global
        term's. ``alpaca_loss`` computes it after everything that can fail, and
        it agrees on the step first: a peer that failed raises :class:`PeerSkipped`.
        """
        if not self.agree(True):
            raise PeerSkipped("a peer rank's batch failed")
        local = gram_sum(Phi)
        total = local.detach().clone()
        dist.all_reduce(total)
        count = Phi.shape[0] * self.world.size
        gram = (total / count).requires_grad_(True)
        with torch.enable_grad():
            value = gram_penalty(gram)
            (slope,) = torch.autograd.grad(value, gram)
        share = (slope * local).sum() * (self.world.size / count)
        return value.detach() + (share - share.detach())

    def average(self, parameters, values: np.ndarray) -> np.ndarray:
        """Replaces every gradient by its mean over the ranks, in place, and
        returns the mean over the ranks of ``values`` (the loss terms)."""
        params = [p for p in parameters if p.grad is not None]
        flat = torch.cat([p.grad.reshape(-1).to(torch.float64) for p in params]
                         + [torch.as_tensor(values, dtype=torch.float64, device=self.device)])
        dist.all_reduce(flat)
        flat /= self.world.size
        offset = 0
        for p in params:
            n = p.grad.numel()
            p.grad.copy_(flat[offset:offset + n].view_as(p.grad))
            offset += n
        return flat[offset:].cpu().numpy()
