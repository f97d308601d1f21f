"""KITTI's facts: its manifest section (odometry sequences, raw drives) and the raw source of its stores.

Light to import (the leakage guard reaches :func:`raw_facts` through the registry): numpy and the
manifest only.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from selfodom_data.manifest import Manifest, ManifestError
from selfodom_data.shards.leakage import RawFacts, RawUse

DATASET = "kitti"
#: The KITTI columns of the build summary (keys of ``SequenceResult.info``).
SUMMARY_COLUMNS = [
    ("imu_source", "IMU source"),
    ("pose_source", "pose"),
    ("lidar_points_median", "lidar px/frame"),
]
_DRIVE = re.compile(r"^(\d{4}_\d{2}_\d{2}_drive_\d{4})(_sync)?$")
_ODOMETRY_ID = re.compile(r"^\d{2}$")  # an odometry sequence as stores name it: "09"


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


@dataclass(frozen=True)
class DriveEntry:
    """A KITTI raw drive listed under ``kitti.drives``: its split and optional inclusive frame range."""

    drive: str
    split: str
    start: int | None = None
    end: int | None = None


def sequences(mf: Manifest) -> dict[str, KittiSequence]:
    """KITTI odometry sequences ``"00"``..``"10"`` with drive, frame range and split."""
    seqs = mf.section(DATASET).get("sequences", {}) or {}
    return {
        k: KittiSequence(
            sequence=str(k), drive=v["drive"], start=int(v["start"]), end=int(v["end"]), split=str(v["split"])
        )
        for k, v in seqs.items()
    }


def drives(mf: Manifest) -> dict[str, DriveEntry]:
    """Raw drives listed under ``kitti.drives`` (the bundled synthetic drives, a user's own drives)."""
    out = {}
    for name, v in (mf.section(DATASET).get("drives", {}) or {}).items():
        v = v if isinstance(v, dict) else {"split": v}
        if "split" not in v:
            raise ManifestError(f"{mf.path}: {DATASET}.drives.{name} has no split")
        out[str(name)] = DriveEntry(
            str(name),
            str(v["split"]),
            None if v.get("start") is None else int(v["start"]),
            None if v.get("end") is None else int(v["end"]),
        )
    return out


def split_ranges(mf: Manifest) -> list[RawUse]:
    """Odometry sequences: their raw drive and inclusive frame range; ``kitti.drives``: the drive and its
    range (all frames without one)."""
    name = mf.path.name
    out = [
        RawUse(
            f"sequence {DATASET}/{sid} ({name} {DATASET}.sequences.{sid})", k.split, k.drive, k.start, k.end
        )
        for sid, k in sequences(mf).items()
    ]
    for drive, d in drives(mf).items():
        end = math.inf if d.end is None else d.end
        label = f"drive {DATASET}/{drive} ({name} {DATASET}.drives)"
        out.append(RawUse(label, d.split, drive, d.start or 0, end))
    return out


def raw_facts(attrs: Mapping[str, Any]) -> RawFacts | None:
    """The raw drive (attribute ``raw_drive``, else a ``source`` like ``2011_09_30_drive_0033_sync``);
    frames = raw frame numbers (``frame_index``). Odometry sequences, ``--drive`` stores and any other
    store built from the same drive share it."""
    drive = attrs.get("raw_drive")
    if drive:
        m = _DRIVE.match(str(drive))
        return RawFacts(m.group(1) if m else str(drive))
    m = _DRIVE.match(str(attrs.get("source", "")))
    return RawFacts(m.group(1)) if m else None


def rebuild_selection(sequence: str, attrs: Mapping[str, Any]) -> str:
    """``-s 09`` for an odometry sequence; ``--drive D --split S`` for a store built from a drive by name."""
    if _ODOMETRY_ID.match(sequence):
        return f"-s {sequence}"
    return f"--drive {sequence} --split {attrs.get('split', 'unassigned')}"
