"""Dataset facts from ``data_manifest.yaml`` (sequences, splits, frame ranges, defaults).

The manifest is the single source of these facts: code reads them from here and never repeats them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

MANIFEST_PATH = Path(__file__).resolve().parent.parent / "data_manifest.yaml"
_PACKAGED = Path(__file__).resolve().parent / "data_manifest.yaml"


@dataclass(frozen=True)
class KittiSequence:
    """One KITTI odometry sequence mapped to its raw drive (inclusive frame range)."""

    sequence: str
    drive: str  # e.g. 2011_09_30_drive_0033
    start: int
    end: int
    split: str

    @property
    def date(self) -> str:
        return self.drive[:10]

    @property
    def drive_number(self) -> str:
        return self.drive.split("_drive_")[1]


@functools.cache
def load_manifest(path: str | None = None) -> dict[str, Any]:
    """Parse the manifest (the repository's ``data_manifest.yaml``, or an installed copy)."""
    p = Path(path) if path else (MANIFEST_PATH if MANIFEST_PATH.exists() else _PACKAGED)
    if not p.exists():
        raise FileNotFoundError(f"{p}: data manifest not found")
    with open(p) as f:
        return yaml.safe_load(f)


def defaults() -> dict[str, int]:
    """Window length n, window stride and IMU samples per interval m."""
    return dict(load_manifest()["defaults"])


def kitti_sequences() -> dict[str, KittiSequence]:
    """KITTI odometry sequences ``"00"``..``"10"`` with drive, frame range and split."""
    seqs = load_manifest()["kitti"]["sequences"]
    return {
        k: KittiSequence(sequence=k, drive=v["drive"], start=int(v["start"]), end=int(v["end"]),
                         split=v["split"])
        for k, v in seqs.items()
    }


def kitti_camera() -> str:
    return load_manifest()["kitti"]["camera"]


def kitti_output_size() -> tuple[int, int]:
    """Default KITTI output (width, height) in pixels."""
    s = load_manifest()["kitti"]["output_size"]
    return int(s["width"]), int(s["height"])


def mvsec_sequences() -> dict[str, dict[str, Any]]:
    return dict(load_manifest()["mvsec"]["sequences"])


def split_of(dataset: str, sequence: str) -> str:
    """The split ('train', 'test', ...) of a manifest sequence, or 'unassigned'."""
    for split, names in load_manifest()[dataset]["splits"].items():
        if sequence in names:
            return split
    return "unassigned"


def kitti_synthetic_drives() -> dict[str, str]:
    """Synthetic KITTI drives of ``selfodom-data synth kitti`` -> split."""
    return dict(load_manifest()["kitti"].get("synthetic_drives", {}))
