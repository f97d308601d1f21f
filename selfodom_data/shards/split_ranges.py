"""``SHARDS/split_ranges.json``: the manifest's split ranges, recorded in the root for the trainer's guard.

``selfodom-data build`` and ``label`` check for split leakage against the test ranges of the manifest
they read (``Manifest.split_ranges()``), so a leak is caught even when the test store is not built. The
trainer reads no manifest (it imports only :mod:`selfodom_data.shards` and ``.geometry`` from the data
wing), so build and label record the ranges they used here, and the trainer passes them to
:func:`~.leakage.check_split_leakage` as its ``reference``. The last build or label run that had a
manifest replaces the file (written aside, then renamed). A root without the file (stores written by
hand, or by toolkit 0.2 and older) is checked against its test stores only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

from .files import atomic_write_text
from .leakage import RawUse
from .schema import ShardError

SPLIT_RANGES_NAME = "split_ranges.json"
SPLIT_RANGES_FORMAT = "selfodom-split-ranges"


def split_ranges_path(root: str | Path) -> Path:
    """``SHARDS/split_ranges.json`` of a root, or of the root holding the single store ``root``."""
    root = Path(root)
    if (root / "zarr.json").exists() and not (root / SPLIT_RANGES_NAME).exists():
        return root.parent.parent / SPLIT_RANGES_NAME
    return root / SPLIT_RANGES_NAME


def write_split_ranges(root: str | Path, uses: Iterable[RawUse]) -> Path | None:
    """Record ``uses`` (label, split, source, inclusive range, unit) in ``root``; nothing when empty."""
    rows = [
        {
            "label": u.label,
            "split": u.split,
            "source": u.source,
            "start": float(u.start),
            "end": None if math.isinf(u.end) else float(u.end),
            "unit": u.unit,
        }
        for u in uses
    ]
    if not rows:
        return None
    doc = {"format": SPLIT_RANGES_FORMAT, "format_version": 1, "ranges": rows}
    return atomic_write_text(Path(root) / SPLIT_RANGES_NAME, json.dumps(doc, indent=1) + "\n")


def read_split_ranges(root: str | Path) -> list[RawUse] | None:
    """The recorded ranges, or None when the root has none. A bad file raises ShardError naming it."""
    p = split_ranges_path(root)
    if not p.is_file():
        return None
    try:
        doc = json.loads(p.read_text())
        if doc.get("format") != SPLIT_RANGES_FORMAT:
            raise ValueError(f"format {doc.get('format')!r}, not {SPLIT_RANGES_FORMAT!r}")
        out = []
        for i, r in enumerate(doc["ranges"]):
            unit = str(r.get("unit", "frame"))
            if unit not in ("frame", "s"):
                raise ValueError(f"ranges[{i}].unit {unit!r}")
            end = math.inf if r["end"] is None else float(r["end"])
            out.append(
                RawUse(str(r["label"]), str(r["split"]), str(r["source"]), float(r["start"]), end, unit)
            )
        return out
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as e:
        raise ShardError(f"{p}: not a selfodom split-ranges file ({e})") from None
