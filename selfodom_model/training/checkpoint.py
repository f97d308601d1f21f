"""Trainer checkpoints: atomic fsynced save, weights-only loading of foreign files, RNG state capture/restore.

A trainer checkpoint (``RUN/checkpoints/last.pt``) is a dict with the keys ``posenet``, ``depthnet``
(state dicts), ``optimizer``, ``config`` (the resolved config as a dict), ``stage``, ``epoch`` (epochs
completed in ``stage``), ``step`` (optimiser steps of the whole run), ``rng`` and the extras
``format``, ``batch_in_epoch`` (batches of the running epoch already done; 0 at epoch end),
``stages_done`` and ``rng_ranks`` (every DDP rank's RNG state). Everything is stored as tensors and
plain Python values, so ``torch.load(..., weights_only=True)`` reads it.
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

CHECKPOINT_FORMAT = "selfodom-train-checkpoint-v1"


class CheckpointError(RuntimeError):
    """A checkpoint file is missing or unreadable."""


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


def load_file(path: str | Path) -> Any:
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: checkpoint file not found")
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"{p}: not a readable torch checkpoint ({type(e).__name__}: {e})") from e


def is_trainer_checkpoint(obj: Any) -> bool:
    return isinstance(obj, dict) and obj.get("format") == CHECKPOINT_FORMAT


def resolve_checkpoint(run_or_ckpt: str | Path) -> Path:
    """A RUN folder -> its ``checkpoints/last.pt``; a file -> itself."""
    p = Path(run_or_ckpt)
    if p.is_dir():
        for c in (p / "checkpoints" / "last.pt", p / "model.pt"):
            if c.is_file():
                return c
        raise CheckpointError(f"{p}: no checkpoints/last.pt in this run folder")
    if not p.is_file():
        raise CheckpointError(f"{p}: checkpoint file or run folder not found")
    return p


def _strip(sd: dict[str, Any]) -> dict[str, Any]:
    """Drop DDP / torch.compile prefixes from state-dict keys."""
    out = {}
    for k, v in sd.items():
        for pre in ("module.", "_orig_mod."):
            while k.startswith(pre):
                k = k[len(pre) :]
        out[k] = v
    return out


def extract_state_dict(obj: Any, which: str) -> dict[str, torch.Tensor] | None:
    """The ``which`` ("posenet" | "depthnet") weights of a trainer checkpoint, a ``{which: sd}`` dict, a
    ``{"state_dict": sd}`` dict or a plain state dict (returned as is). None when absent."""
    if not isinstance(obj, dict):
        return None
    if which in obj and isinstance(obj[which], dict):
        return _strip(obj[which])
    if "state_dict" in obj and isinstance(obj["state_dict"], dict):
        return _strip(obj["state_dict"])
    if obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
        return _strip(obj)
    return None


def load_weights(module: torch.nn.Module, sd: dict[str, torch.Tensor], what: str) -> list[str]:
    """Load matching tensors (same name and shape) into ``module``; returns the keys of ``module`` left
    at their current values. Raises CheckpointError when nothing matches (wrong file)."""
    own = module.state_dict()
    ok = {k: v for k, v in sd.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    if not ok:
        raise CheckpointError(f"{what}: no tensor matches the network (wrong kind of checkpoint?)")
    module.load_state_dict(ok, strict=False)
    return sorted(set(own) - set(ok))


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
