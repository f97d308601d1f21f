"""Files that hold network weights, and a trained PoseNet rebuilt with what it needs to be fed.

Accepted everywhere a user hands over weights: a RUN folder (its ``checkpoints/last.pt``, or its
``export/`` TorchScript files), a trainer checkpoint, a ``{"posenet": sd, ...}`` or ``{"state_dict": sd}``
dict, a plain state dict, an exported TorchScript file (``pose.ts`` / ``depth.ts``).

A trainer checkpoint (written by :mod:`selfodom_model.training.checkpoint`) is a dict with the keys
``format`` (:data:`CHECKPOINT_FORMAT`), ``posenet``, ``depthnet`` (state dicts), ``config`` (the resolved
training config as a dict), ``posenet_config`` (the PoseNet's constructor options) and the trainer's own
resume state; everything is tensors and plain Python values, so ``torch.load(..., weights_only=True)``
reads it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from selfodom_model.networks import DepthNet, PoseNet

from .torchscript import META_FILE, is_torchscript, load_torchscript

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "load_file",
    "is_trainer_checkpoint",
    "CHECKPOINTS",
    "resolve_checkpoint",
    "choose_checkpoint",
    "extract_state_dict",
    "load_weights",
    "weights_file",
    "read_weights",
    "weights_record",
    "load_strict",
    "POSENET_OPTIONS",
    "posenet_kwargs_from_state_dict",
    "PoseFeed",
    "load_posenet",
    "load_depthnet",
]

CHECKPOINT_FORMAT = "selfodom-train-checkpoint-v1"
CHECKPOINTS = ("best", "last")  # RUN/checkpoints/best.pt (lowest validation loss), last.pt (the latest)

POSENET_OPTIONS = (
    "use_imu",
    "use_attention",
    "use_lstm",
    "bidirectional",
    "hidden",
    "dropout",
    "visual_dim",
    "imu_hidden",
    "lstm_layers",
    "init_scale",
)


class CheckpointError(RuntimeError):
    """A checkpoint or weights file is missing, unreadable or holds no matching weights."""


def load_file(path: str | Path, mmap: bool = False) -> Any:
    """``torch.load`` (CPU, weights only; ``mmap``: tensors mapped, not read, for a look at the small
    entries); CheckpointError naming the file when missing or unreadable."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: checkpoint file not found")
    try:
        return torch.load(p, map_location="cpu", weights_only=True, mmap=mmap)
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"{p}: not a readable torch checkpoint ({type(e).__name__}: {e})") from e


def is_trainer_checkpoint(obj: Any) -> bool:
    return isinstance(obj, dict) and obj.get("format") == CHECKPOINT_FORMAT


def resolve_checkpoint(run_or_ckpt: str | Path, checkpoint: str = "last") -> Path:
    """A RUN folder -> its ``checkpoints/<checkpoint>.pt`` (``last`` also accepts a bare ``model.pt``);
    a file -> itself."""
    if checkpoint not in CHECKPOINTS:
        raise CheckpointError(f"checkpoint {checkpoint!r}: must be one of {', '.join(CHECKPOINTS)}")
    p = Path(run_or_ckpt)
    if p.is_dir():
        found = [p / "checkpoints" / f"{checkpoint}.pt"] + ([p / "model.pt"] if checkpoint == "last" else [])
        for c in found:
            if c.is_file():
                return c
        raise CheckpointError(f"{p}: no checkpoints/{checkpoint}.pt in this run folder")
    if not p.is_file():
        raise CheckpointError(f"{p}: checkpoint file or run folder not found")
    return p


def choose_checkpoint(run_or_ckpt: str | Path, checkpoint: str | None = None) -> tuple[Path, str]:
    """The checkpoint to evaluate and a note on the choice: ``checkpoint`` None = ``best`` where the RUN
    folder has one, else ``last`` (note ``" (no best.pt)"``); a file is itself whatever ``checkpoint``."""
    p = Path(run_or_ckpt)
    if checkpoint is None:
        if p.is_dir() and not (p / "checkpoints" / "best.pt").is_file():
            return resolve_checkpoint(p, "last"), " (no best.pt)"
        checkpoint = "best" if p.is_dir() else "last"
    return resolve_checkpoint(p, checkpoint), ""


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


def _load_ts(path: Path, extra_files: dict[str, str] | None = None) -> torch.jit.ScriptModule:
    return load_torchscript(path, "cpu", extra_files=extra_files, error=CheckpointError)


def weights_file(path: str | Path, which: str) -> Path:
    """The file :func:`read_weights` reads: a RUN folder's ``checkpoints/last.pt`` (else its
    ``export/pose.ts`` / ``depth.ts``), any other path itself (CheckpointError when missing)."""
    p = Path(path)
    if p.is_dir():
        ts = p / "export" / ("pose.ts" if which == "posenet" else "depth.ts")
        p = resolve_checkpoint(p) if (p / "checkpoints" / "last.pt").is_file() or not ts.is_file() else ts
    if not p.is_file():
        raise CheckpointError(f"{p}: weights file not found")
    return p


def weights_record(path: str | Path, which: str) -> dict[str, Any]:
    """What the file of :func:`weights_file` records beside its weights: ``file``; ``kind``
    (``trainer`` | ``torchscript`` | ``state dict``); a trainer checkpoint's ``config``, ``stages`` (those
    done and the one it was saved in) and ``depth_range`` [min, max] m; an export's metadata as ``meta``
    and, for a depth export, its ``depth_range``."""
    p = weights_file(path, which)
    rec: dict[str, Any] = {"file": p}
    if is_torchscript(p):
        extra = {META_FILE: ""}
        _load_ts(p, extra)
        meta = json.loads(extra[META_FILE] or "{}")
        rec.update(kind="torchscript", meta=meta)
        if meta.get("min_depth") is not None and meta.get("max_depth") is not None:
            rec["depth_range"] = [float(meta["min_depth"]), float(meta["max_depth"])]
        return rec
    obj = load_file(p, mmap=True)
    if not is_trainer_checkpoint(obj):
        return {**rec, "kind": "state dict"}
    stages = list(obj.get("stages_done") or [])
    if obj.get("stage") and obj["stage"] not in stages:
        stages.append(obj["stage"])
    rec.update(kind="trainer", config=dict(obj.get("config") or {}), stages=stages)
    if obj.get("depth_range"):
        rec["depth_range"] = [float(v) for v in obj["depth_range"]]
    return rec


def read_weights(path: str | Path, which: str) -> dict[str, torch.Tensor]:
    """``which`` ("posenet" | "depthnet") weights from a RUN folder, trainer checkpoint, plain state dict
    or an exported TorchScript file (``depth.ts`` / ``pose.ts``)."""
    p = weights_file(path, which)
    if is_torchscript(p):
        sd = dict(_load_ts(p).state_dict())
        if which == "depthnet" and sd and all(k.startswith("net.") for k in sd):
            sd = {k[4:]: v for k, v in sd.items()}
        return sd
    found = extract_state_dict(load_file(p), which)
    if found is None:
        raise CheckpointError(f"{p}: holds no {which} weights")
    return found


def load_strict(module: torch.nn.Module, sd: dict[str, torch.Tensor], what: str) -> None:
    """Load ``sd`` into ``module``; every tensor of the network must be in it (else CheckpointError)."""
    missing = load_weights(module, sd, what)
    if missing:
        raise CheckpointError(
            f"{what}: {len(missing)} tensors of the network are not in the file "
            f"(e.g. {missing[:3]}); do the network options (use_imu, lstm, attention, "
            f"pose_hidden, ...) match?"
        )


def posenet_kwargs_from_state_dict(sd: dict[str, torch.Tensor], where: str = "state dict") -> dict[str, Any]:
    """PoseNet constructor options inferred from a state dict's keys and shapes (foreign files);
    CheckpointError naming ``where`` when the keys are not a PoseNet's."""
    for key in ("visual_fc.weight",):
        if key not in sd:
            raise CheckpointError(f"{where}: holds no PoseNet weights (no {key!r})")
    lstm = "pose_lstm.weight_hh_l0" in sd
    kw: dict[str, Any] = {
        "use_imu": "imu_encoder.weight_hh_l0" in sd,
        "use_attention": "attention.weight" in sd,
        "use_lstm": lstm,
        "bidirectional": "pose_lstm.weight_hh_l0_reverse" in sd,
        "visual_dim": int(sd["visual_fc.weight"].shape[0]),
        "hidden": int(sd["pose_lstm.weight_hh_l0"].shape[1] if lstm else sd["pose_mlp.0.weight"].shape[0]),
    }
    if kw["use_imu"]:
        kw["imu_hidden"] = int(sd["imu_encoder.weight_hh_l0"].shape[1])
    if lstm:
        kw["lstm_layers"] = sum(1 for k in sd if k.startswith("pose_lstm.weight_hh_l") and "reverse" not in k)
    return kw


@dataclass(frozen=True)
class PoseFeed:
    """How to feed a trained PoseNet: what its training fed it, as far as the file records it."""

    path: Path  # the file the weights were read from
    note: str = ""  # on the choice of the checkpoint (" (no best.pt)")
    window: int | None = None  # frames per window (None: not recorded; use the shards' window_length)
    height: int | None = None  # training resolution (None: not recorded; the shards' resolution)
    width: int | None = None
    imu_frame: str = "camera"  # frame of the IMU readings (selfodom_model.runtime.inputs.imu_to_frame)
    config: dict[str, Any] = field(default_factory=dict)  # the training config (trainer checkpoints)

    @property
    def size(self) -> tuple[int, int] | None:
        return (int(self.height), int(self.width)) if self.height and self.width else None


def load_posenet(
    run_or_ckpt: str | Path, device: str | torch.device = "cpu", checkpoint: str | None = None
) -> tuple[PoseNet, PoseFeed]:
    """PoseNet (eval mode) and its :class:`PoseFeed` from a RUN folder (``checkpoint``: ``best`` | ``last``;
    None = ``best`` where present, else ``last``: :func:`choose_checkpoint`), a trainer checkpoint, an
    exported ``pose.ts`` or a plain PoseNet state dict (options inferred from its keys).

    A trainer checkpoint records the whole training config (window, resolution, IMU frame); an export
    records window and resolution in its metadata; a plain state dict records none of them."""
    p, note = choose_checkpoint(run_or_ckpt, checkpoint)
    config: dict[str, Any] = {}
    if is_torchscript(p):
        meta_extra = {META_FILE: ""}
        sd = dict(_load_ts(p, meta_extra).state_dict())
        meta = json.loads(meta_extra[META_FILE] or "{}")
        kw = meta.get("config") or posenet_kwargs_from_state_dict(sd, str(p))
        rec = meta if meta.get("height") else {}
    else:
        obj = load_file(p)
        found = extract_state_dict(obj, "posenet")
        if found is None:
            raise CheckpointError(f"{p}: holds no PoseNet weights")
        sd = found
        if is_trainer_checkpoint(obj):
            config = dict(obj["config"])
            kw = obj.get("posenet_config") or posenet_kwargs_from_state_dict(sd, str(p))
        else:
            kw = posenet_kwargs_from_state_dict(sd, str(p))
        rec = config
    net = PoseNet(**{k: v for k, v in kw.items() if k in POSENET_OPTIONS})
    load_strict(net, sd, str(p))

    def num(key: str) -> int | None:
        v = rec.get(key)
        return int(v) if v is not None else None

    feed = PoseFeed(
        path=p,
        note=note,
        window=num("window"),
        height=num("height"),
        width=num("width"),
        imu_frame=str(config.get("imu_frame") or "camera"),
        config=config,
    )
    return net.to(device).eval(), feed


def load_depthnet(
    run_or_ckpt: str | Path, device: str | torch.device = "cpu", checkpoint: str | None = None
) -> tuple[torch.nn.Module, Path, str]:
    """A trained DepthNet (eval mode; ``forward(image (B,3,H,W) in [0,1]) -> depth (B,1,H,W)`` m, the
    depth-model contract), the file it came from and a note on the choice: a RUN folder (``checkpoint``
    best | last, None = best where present: :func:`choose_checkpoint`), a trainer checkpoint (its
    ``depth_range``), an exported ``depth.ts`` (loaded as it is) or a plain DepthNet state dict (range
    0.1-100 m)."""
    p, note = choose_checkpoint(run_or_ckpt, checkpoint)
    if is_torchscript(p):
        return load_torchscript(p, device, error=CheckpointError), p, note
    obj = load_file(p)
    sd = extract_state_dict(obj, "depthnet")
    if sd is None:
        raise CheckpointError(f"{p}: holds no DepthNet weights")
    lo, hi = (obj.get("depth_range") if is_trainer_checkpoint(obj) else None) or (0.1, 100.0)
    net = DepthNet(min_depth=float(lo), max_depth=float(hi), num_scales=1)
    load_strict(net, sd, f"{p} depthnet")
    return net.to(device).eval(), p, note
