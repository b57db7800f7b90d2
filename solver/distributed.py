"""Data-parallel training under ``torchrun``: which process this is, the process group, and each rank's share.

``torchrun --standalone --nproc_per_node N --no-python mocap-solve train data.h5 --out model.pt`` starts N copies
of the command with ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK`` (and the rendezvous ``MASTER_ADDR``/``MASTER_PORT``)
in their environment. :func:`from_env` reads them (a plain run, without them, is rank 0 of 1 and starts no process
group); :meth:`Dist.start` opens the group with ``nccl`` when training on CUDA (each rank on ``cuda:LOCAL_RANK``) and
``gloo`` otherwise. :func:`shard_sequences` deals the training sequences out to the ranks (whole sequences, balanced
by frames), so each rank reads only its own share of the file. The reductions (:meth:`Dist.all_sum`,
:meth:`Dist.all_min`) are no-ops on one process.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta

import torch

from occlu.core.errors import InputError

ENV_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK")


@dataclass
class Dist:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None  # set by start(); None: one process, no group
    owned: bool = False  # start() opened the group (and stop() closes it); False when the caller had opened it

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def device(self, requested: torch.device) -> torch.device:
        """The device this rank trains on: with several ranks on CUDA, ``cuda:LOCAL_RANK``."""
        if self.enabled and requested.type == "cuda" and requested.index is None:
            return torch.device("cuda", self.local_rank)
        return requested

    def start(self, device: torch.device) -> None:
        """Open the process group (``nccl`` for CUDA, ``gloo`` for CPU). Nothing to do on one process."""
        if not self.enabled or self.backend is not None:
            return
        import torch.distributed as td

        if not td.is_available():
            raise InputError(None, "WORLD_SIZE", "this torch build has no torch.distributed")
        self.backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(device)
        if not td.is_initialized():
            td.init_process_group(self.backend, rank=self.rank, world_size=self.world_size,
                                  timeout=timedelta(minutes=30))
            self.owned = True

    def stop(self) -> None:
        if self.backend is not None:
            import torch.distributed as td

            if self.owned and td.is_initialized():
                td.destroy_process_group()
            self.backend, self.owned = None, False

    def barrier(self) -> None:
        if self.backend is not None:
            import torch.distributed as td

            td.barrier()

    def _reduce(self, values, op, device) -> list[float]:
        t = torch.tensor([float(v) for v in values], dtype=torch.float64, device=device)
        if self.backend is not None:
            import torch.distributed as td

            td.all_reduce(t, op=op)
        return t.tolist()

    def all_sum(self, values, device=None) -> list[float]:
        """Element-wise sum of ``values`` over the ranks (float64)."""
        import torch.distributed as td

        return self._reduce(values, td.ReduceOp.SUM if self.backend else None, self._dev(device))

    def all_min(self, values, device=None) -> list[float]:
        import torch.distributed as td

        return self._reduce(values, td.ReduceOp.MIN if self.backend else None, self._dev(device))

    def _dev(self, device):
        # nccl reduces CUDA tensors only; gloo CPU ones
        return device if (self.backend == "nccl" and device is not None) else "cpu"


def from_env(environ=None) -> Dist:
    """The rank, world size and local rank torchrun put in the environment; rank 0 of 1 without them. A partial
    or inconsistent set is an InputError."""
    env = os.environ if environ is None else environ
    present = [k for k in ENV_VARS if k in env]
    if not present:
        return Dist()
    if "RANK" not in env or "WORLD_SIZE" not in env:
        raise InputError(None, "RANK", f"{', '.join(present)} set without both RANK and WORLD_SIZE "
                                       "(start distributed training with torchrun)")
    try:
        rank, world = int(env["RANK"]), int(env["WORLD_SIZE"])
        local = int(env.get("LOCAL_RANK", rank))
    except ValueError:
        raise InputError(None, "RANK", "RANK, WORLD_SIZE and LOCAL_RANK must be integers") from None
    if world < 1 or not 0 <= rank < world or local < 0:
        raise InputError(None, "RANK", f"rank {rank} of world size {world}")
    return Dist(rank, world, local)


def shard_sequences(ids: list[int], lengths, world_size: int) -> list[list[int]]:
    """Whole sequences dealt to ``world_size`` ranks: in file order, each to the rank with the fewest frames so far
    (ties to the lowest rank), so equal-length sequences go round-robin (rank r gets ``ids[r::N]``). Each rank's
    list stays in file order. An InputError when there are fewer sequences than ranks."""
    if world_size > len(ids):
        raise InputError(None, "WORLD_SIZE", f"{world_size} ranks but only {len(ids)} training sequence(s): "
                                             "each rank needs at least one")
    shares: list[list[int]] = [[] for _ in range(world_size)]
    load = [0] * world_size
    for i in ids:
        r = min(range(world_size), key=lambda k: (load[k], k))
        shares[r].append(i)
        load[r] += int(lengths[i])
    return shares
