"""The facts of your own recordings: the manifest's defaults (``rosbag`` section) and the summary columns.

A recording has no manifest entry (its facts are in its rig file), so :func:`split_ranges` is empty and
stores record their raw source themselves (``raw_source`` = ``rosbag/<sequence>``, ``raw_unit`` = ``s``).
Light to import.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from selfodom_data.manifest import Manifest
from selfodom_data.shards.leakage import RawFacts, RawUse

DATASET = "rosbag"
SUMMARY_COLUMNS = [
    ("depth", "depth"),
    ("ground_truth", "ground truth"),
    ("frame_rate_hz", "Hz"),
    ("dropped_no_pose", "no pose"),
    ("no_depth", "no depth"),
    ("imu_invalid", "IMU bad"),
]


def split_ranges(mf: Manifest) -> list[RawUse]:
    """None: recordings are not listed in the manifest (their split is given when they are built)."""
    return []


def raw_facts(attrs: Mapping[str, Any]) -> RawFacts | None:
    """Fallback for stores without ``raw_source``: the recording, compared by frame time."""
    seq = attrs.get("sequence")
    return RawFacts(f"{DATASET}/{seq}", "s") if seq else None
