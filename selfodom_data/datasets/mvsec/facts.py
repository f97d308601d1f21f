"""MVSEC's facts: its manifest section (sequences, frame ranges) and the raw source of its stores.

Light to import (the leakage guard reaches :func:`raw_facts` through the registry).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from selfodom_data.manifest import Manifest
from selfodom_data.shards.leakage import RawFacts, RawUse

DATASET = "mvsec"
#: The MVSEC columns of the build summary (keys of ``SequenceResult.info``).
#: ``candidates`` ("cands"): depth ticks in range (depth clock) or images in the GT span (image clock); every
#: candidate is a frame or one of the drops.
SUMMARY_COLUMNS = [
    ("camera", "camera"),
    ("clock", "clock"),
    ("frame_rate_hz", "Hz"),
    ("candidates", "cands"),
    ("dropped_no_image", "no image"),
    ("dropped_no_depth", "no depth"),
    ("dropped_no_pose", "no pose"),
    ("imu_invalid", "IMU bad"),
]


def sequences(mf: Manifest) -> dict[str, dict[str, Any]]:
    """The manifest's MVSEC sequences (scene, split, usable GT-depth frame range)."""
    return dict(mf.section(DATASET).get("sequences", {}) or {})


def split_ranges(mf: Manifest) -> list[RawUse]:
    """Each sequence: the recording ``mvsec/<name>`` and its inclusive GT-depth frame range (the store's
    ``frame_index``)."""
    out = []
    for seq, e in sequences(mf).items():
        split = str(e.get("split") or mf.split_of(DATASET, seq))
        end = math.inf if e.get("end") is None else int(e["end"])
        out.append(
            RawUse(
                f"sequence {DATASET}/{seq} ({mf.path.name} {DATASET}.sequences.{seq})",
                split,
                f"{DATASET}/{seq}",
                int(e.get("start") or 0),
                end,
            )
        )
    return out


def raw_facts(attrs: Mapping[str, Any]) -> RawFacts:
    """The recording ``<source>/<sequence>`` (``mvsec/outdoor_night3``; synthetic files
    ``synthetic/...``), compared by frame time (unit ``s``: two stores of a recording share its clock); on
    the image clock ``frame_index`` counts images, so the GT-frame range used (``frame_range``) stands for
    the frames, as in the manifest."""
    src = f"{attrs.get('source') or DATASET}/{attrs.get('sequence')}"
    rng = attrs.get("frame_range")
    fr = (int(rng[0]), int(rng[1])) if attrs.get("clock") == "image" and rng else None
    return RawFacts(src, "s", fr)
