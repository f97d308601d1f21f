"""EuRoC's facts: its manifest section (the 11 sequences, their split) and the summary columns.

Stores record their raw source themselves (``raw_source`` = ``euroc/<sequence>``, synthetic folders
``synthetic/<sequence>``; ``raw_unit`` = ``s``: frame times), so :func:`raw_facts` is only the fallback.
Light to import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from selfodom_data.manifest import Manifest
from selfodom_data.shards.leakage import RawFacts, RawUse

DATASET = "euroc"
SUMMARY_COLUMNS = [
    ("depth", "depth"),
    ("frame_rate_hz", "Hz"),
    ("dropped_no_pair", "no pair"),
    ("dropped_no_pose", "no pose"),
    ("depth_px_median", "depth px/frame"),
    ("imu_invalid", "IMU bad"),
]


def sequences(mf: Manifest) -> dict[str, dict[str, Any]]:
    """The manifest's EuRoC sequences (environment, split)."""
    return dict(mf.section(DATASET).get("sequences", {}) or {})


def split_ranges(mf: Manifest) -> list[RawUse]:
    """Each sequence: the recording ``euroc/<name>``, all of it (frame times ``0..inf``)."""
    return [
        RawUse(
            f"sequence {DATASET}/{seq} ({mf.path.name} {DATASET}.sequences.{seq})",
            str(e.get("split") or mf.split_of(DATASET, seq)),
            f"{DATASET}/{seq}",
            0.0,
            math.inf,
            "s",
        )
        for seq, e in sequences(mf).items()
    ]


def raw_facts(attrs: Mapping[str, Any]) -> RawFacts | None:
    """Stores written before they recorded ``raw_source``: the recording, compared by frame time."""
    if not attrs.get("sequence"):
        return None
    return RawFacts(f"{attrs.get('source') or DATASET}/{attrs.get('sequence')}", "s")
