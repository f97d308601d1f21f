"""Trainer checkpoints: atomic fsynced save and RNG state capture/restore.

A trainer checkpoint (``RUN/checkpoints/last.pt``) is a dict with the keys ``posenet``, ``depthnet``
(state dicts), ``optimizer``, ``config`` (the resolved config as a dict), ``stage``, ``epoch`` (epochs
completed in ``stage``), ``step`` (optimiser steps of the whole run), ``rng`` and the extras
``format``, ``batch_in_epoch`` (batches of the running epoch already done; 0 at epoch end),
``stages_done`` and ``rng_ranks`` (every DDP rank's RNG state). Everything is stored as tensors and
plain Python values, so ``torch.load(..., weights_only=True)`` reads it.

Reading checkpoints (and any other weights file) is :mod:`selfodom_model.runtime.weights`' job, shared with
evaluation; its names are re-exported here. This module adds the trainer's side: the atomic save and the
RNG state.
"""

from __future__ import annotations

import io
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from selfodom_data.shards.files import os_reason
from selfodom_model.atomic import atomic_write
from selfodom_model.runtime.weights import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    extract_state_dict,
    is_trainer_checkpoint,
    load_file,
    load_weights,
    resolve_checkpoint,
)

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "save_checkpoint",
    "load_file",
    "is_trainer_checkpoint",
    "resolve_checkpoint",
    "extract_state_dict",
    "load_weights",
    "get_rng_state",
    "set_rng_state",
]


class _File(io.FileIO):
    """A file that keeps the OSError of a failed write: torch.save turns it into a RuntimeError without
    the errno ("unexpected pos ..."), and the one-line error should say "No space left on device"."""

    error: OSError | None = None

    def write(self, b: Any) -> int:
        try:
            return int(super().write(b) or 0)
        except OSError as e:
            self.error = e
            raise


def save_checkpoint(obj: dict[str, Any], path: str | Path) -> Path:
    """``torch.save`` through :func:`selfodom_model.atomic.atomic_write` (temporary file, fsync, rename).

    A failed write (a full disk, EFBIG, EIO) raises CheckpointError in one line; the previous checkpoint
    at ``path`` is not touched and the temporary file is removed."""

    def write(tmp: Path) -> None:
        with _File(tmp, "wb") as f:
            try:
                torch.save(obj, f)
            except RuntimeError:
                if f.error is not None:
                    raise f.error from None
                raise

    try:
        return atomic_write(path, write, fsync=True)
    except OSError as e:
        reason = os_reason(e)
        kept = "the previous checkpoint is intact" if Path(path).exists() else "no checkpoint was written"
        raise CheckpointError(
            f"{path}: cannot write the checkpoint ({reason}); {kept}: free space and rerun with --resume"
        ) from e


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Delete ``.<name>.tmp-<pid>`` files of killed writers in ``folder`` (a checkpoint written when the
    process was killed: never renamed into place, never read); returns them."""

    gone = []
    for p in Path(folder).glob(".*.tmp-*"):
        pid = p.name.rsplit("-", 1)[-1]
        alive = False
        if pid.isdigit() and int(pid) != os.getpid():
            try:
                os.kill(int(pid), 0)
                alive = True
            except ProcessLookupError:
                alive = False
            except PermissionError:
                alive = True
        if not alive and p.is_file():
            p.unlink(missing_ok=True)
            gone.append(p)
    return gone


# ------------------------------------------------------------------------------------------ RNG state
def get_rng_state() -> dict[str, Any]:
    """Python, numpy (legacy global) and torch (CPU and every CUDA device) generator states."""
    np_state = np.random.get_state(legacy=True)
    assert isinstance(np_state, tuple)  # legacy=True: (name, key, pos, has_gauss, cached)
    st: dict[str, Any] = {
        "python": _py_state_to_plain(random.getstate()),
        "numpy": {
            "name": np_state[0],
            "key": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached": float(np_state[4]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def set_rng_state(st: dict[str, Any]) -> None:
    random.setstate(_plain_to_py_state(st["python"]))
    n = st["numpy"]
    key = n["key"].numpy().astype(np.uint32)
    np.random.set_state((n["name"], key, n["pos"], n["has_gauss"], n["cached"]))
    torch.set_rng_state(st["torch"])
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


def _py_state_to_plain(s: tuple) -> list:
    version, internal, gauss = s
    return [version, torch.tensor(internal, dtype=torch.int64), gauss]


def _plain_to_py_state(s: list) -> tuple:
    version, internal, gauss = s
    return (version, tuple(int(x) for x in internal.tolist()), gauss)
