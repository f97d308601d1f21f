"""Shared factory of the trainer tests: a Config for tiny synthetic shards (window 3, 2-window batches,
4-window epochs, one epoch per stage, a 16-wide PoseNet, no workers, exports, augmentation or bar)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from selfodom_model.training import Config


def tiny_config(shards: Path, out: Path, **kw: Any) -> Config:
    """The tiny training Config on ``shards`` into ``out``; ``kw`` overrides any key."""
    base: dict[str, Any] = dict(
        shards=str(shards),
        out=str(out),
        window=3,
        batch_size=2,
        epoch_size=4,
        workers=0,
        pose_hidden=16,
        epochs_coarse=1,
        epochs_fine=1,
        epochs_depth_pretrain=1,
        log_every=1,
        progress=False,
        export=False,
        threads=1,
        val_windows=2,
        augment=False,
    )
    base.update(kw)
    return Config(**base)
