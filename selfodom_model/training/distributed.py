"""Processes and devices: the torchrun process group, the training device, and the few collectives the
trainer needs (all of them no-ops in a single process)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

from .config import Config
from .errors import TrainError

__all__ = [
    "DistInfo",
    "setup_distributed",
    "resolve_device",
    "wants_cuda",
    "broadcast_object",
    "barrier",
    "gather_objects",
    "any_rank",
]


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    start: int = 1  # which start of the process group this is (> 1: torchrun restarted it)

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def setup_distributed(use_cuda: bool) -> DistInfo:
    """Join the torchrun process group (env://) when WORLD_SIZE > 1: nccl on CUDA, gloo on CPU."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    start = 1
    if not dist.is_initialized():
        backend = "nccl" if use_cuda else "gloo"
        if "TORCHELASTIC_RUN_ID" in os.environ:  # under torchrun: restarts reuse the agent's store
            rank = int(os.environ["RANK"])
            store, start = _start_store(rank)
            dist.init_process_group(backend=backend, store=store, rank=rank, world_size=world)
        else:
            dist.init_process_group(backend=backend, init_method="env://")
    return DistInfo(
        rank=dist.get_rank(),
        world=dist.get_world_size(),
        local_rank=int(os.environ.get("LOCAL_RANK", "0")),
        start=start,
    )


def _start_store(rank: int) -> tuple[dist.Store, int]:
    """torchrun's env:// store under a key prefix of this start of the group (``selfodom/start_K``).

    torchrun keeps its store across restarts, so a restarted group would read the first start's gloo
    addresses (ranks that are gone: "connectFullMesh ... Connection refused"). Every rank counts its own
    starts on that store; torchrun starts every rank once per round (a failed worker's restart and the
    other nodes' membership-change restarts alike), so the K of a round is the same on every rank without
    any exchange (``TORCHELASTIC_RESTART_COUNT`` is not: a node that only saw a peer fail keeps its count).
    Returns the prefixed store and K (the trainer resumes when K > 1).
    """
    from torch.distributed.rendezvous import rendezvous

    store, _, _ = next(rendezvous("env://"))
    k = int(store.add(f"selfodom/starts/rank{rank}", 1))
    return dist.PrefixStore(f"selfodom/start_{k}", store), k


def wants_cuda(cfg: Config) -> bool:
    """Whether ``cfg.device`` asks for CUDA (``auto`` does when CUDA is available)."""
    return cfg.device.startswith("cuda") or (cfg.device == "auto" and torch.cuda.is_available())


def resolve_device(cfg: Config, local_rank: int = 0) -> torch.device:
    """The device of ``cfg.device`` (``auto`` -> cuda when available; ``cuda`` -> this rank's GPU)."""
    want = cfg.device
    if want == "auto":
        want = "cuda" if torch.cuda.is_available() else "cpu"
    if want.startswith("cuda"):
        if not torch.cuda.is_available():
            raise TrainError(f"config device={cfg.device!r}: CUDA is not available on this machine")
        if want == "cuda":
            want = f"cuda:{local_rank}"
    return torch.device(want)


def broadcast_object(obj: Any, d: DistInfo) -> Any:
    """Rank 0's ``obj`` on every rank."""
    if not d.enabled:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def barrier(d: DistInfo) -> None:
    if d.enabled:
        dist.barrier()


def gather_objects(obj: Any, d: DistInfo) -> list[Any]:
    """Every rank's ``obj``, in rank order (``[obj]`` in a single process)."""
    if not d.enabled:
        return [obj]
    out: list[Any] = [None] * d.world
    dist.all_gather_object(out, obj)
    return out


def any_rank(flag: bool, d: DistInfo, device: torch.device) -> bool:
    """True on every rank when ``flag`` is true on any rank."""
    if not d.enabled:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=device if device.type == "cuda" else torch.device("cpu"))
    dist.all_reduce(t)
    return bool(t.item() > 0)
