"""The split-leakage guard: no raw frame used for training may lie inside a test split's raw frame range.

Rule. Every store (and every manifest entry, every planned build job) uses frames of one **raw source**:

* KITTI: the raw drive (store attribute ``raw_drive``, else a ``source`` like ``2011_09_30_drive_0033_sync``),
  frames = raw frame numbers (``frame_index``). Odometry sequences, ``--drive`` stores and any other dataset
  built from the same drive share the source, so an Eigen-style list of raw drives added with ``--drive …
  --split train`` is compared with the odometry test sequences 09 and 10 (drives 0033 and 0034 of
  2011_09_30).
* MVSEC: the recording, ``<source>/<sequence>`` (``mvsec/outdoor_night3``; synthetic files
  ``synthetic/...``), frames = GT-depth frame numbers (``frame_index``, as in the manifest) and frame
  times (``timestamp``, seconds on the recording's clock): two stores of a recording are compared by time.

A test store or entry covers the inclusive range [first, last] of its frames (numbers; MVSEC stores: times).
A training store **leaks** when one of its frames lies inside a test range of the same source; a planned
job (frames not read yet) when its planned range intersects one. Which splits train: ``train_splits``, by
default every split except the test splits, ``unassigned`` and ``excluded``.

This module imports only numpy and zarr (the trainer uses :func:`check_split_leakage`).
"""

from __future__ import annotations

import logging
import math
import re
import warnings
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .index import IndexEntry, read_index, select_stores, sequence_name_matches
from .reader import ShardStore
from .schema import INDEX_NAME, ShardError

log = logging.getLogger(__name__)

TEST_SPLITS = ("test",)
#: Splits that never train (a store in them is not checked unless named in ``train_splits``).
UNTRAINED_SPLITS = ("unassigned", "excluded")
UNITS = ("frame", "s")
_DRIVE = re.compile(r"^(\d{4}_\d{2}_\d{2}_drive_\d{4})(_sync)?$")
OVERRIDE_HINT = "override with --allow-leakage (training: allow_leakage=true, recorded in the run's metadata)"


class LeakageError(ShardError):
    """A training store (or planned one) uses raw frames of a test split; the one-line message names both."""


class LeakageWarning(UserWarning):
    """Leakage found and allowed (``allow=True``); the message is the same as the error's."""


@dataclass(frozen=True, eq=False)
class RawUse:
    """Raw frames used by a store, a planned build job or a manifest entry.

    ``start``/``end`` (inclusive; ``end`` may be ``inf``: to the end of the source) in ``unit``
    (``frame``: raw frame numbers; ``s``: frame time in seconds) is the span a test side covers; a built
    store also carries its exact ``frames`` (numbers) and ``times`` (seconds), which the training side uses.
    """

    label: str  # e.g. "store kitti/09 (shards/kitti/09.zarr)", "sequence kitti/09 (data_manifest.yaml …)"
    split: str
    source: str  # the raw source id (see the module docstring)
    start: float = 0.0
    end: float = math.inf
    unit: str = "frame"
    frames: np.ndarray | None = None
    times: np.ndarray | None = None
    planned: bool = False  # a build job: frames not read yet


@dataclass(frozen=True, eq=False)
class Overlap:
    """Raw frames of ``train`` inside the test range of ``test`` (``first``..``last`` in ``unit``)."""

    train: RawUse
    test: RawUse
    first: float
    last: float
    unit: str
    count: int | None  # frames of the training side inside the range (None: an open planned range)

    @property
    def message(self) -> str:
        """One line naming both sides, the source and the overlapping frames."""
        what = "frame times" if self.unit == "s" else "raw"
        n = f"{self.count} frames" if self.count is not None else "an open range"
        if self.train.planned and self.count is not None:
            n = f"up to {n}"
        uses = "would use" if self.train.planned else "uses"
        tr, te = self.train, self.test
        return (
            f"{tr.split} {tr.label} {uses} {what} {_span(self.first, self.last, self.unit)} of {tr.source} "
            f"({n}) inside {te.split} {te.label} ({_span(te.start, te.end, te.unit)})"
        )


def _num(v: float, unit: str) -> str:
    if math.isinf(v):
        return "end"
    return f"{v:.3f}" if unit == "s" else str(int(v))


def _span(a: float, b: float, unit: str) -> str:
    s = f"{_num(a, unit)}..{_num(b, unit)}"
    return f"{s} s" if unit == "s" else f"frames {s}"


# ------------------------------------------------------------------------------------ raw sources
def raw_source(attrs: dict) -> str | None:
    """The raw source id of a store from its attributes, or None when it has none (e.g. test fixtures)."""
    drive = attrs.get("raw_drive")
    if drive:
        m = _DRIVE.match(str(drive))
        return m.group(1) if m else str(drive)
    if attrs.get("dataset") == "mvsec":
        return f"{attrs.get('source') or 'mvsec'}/{attrs.get('sequence')}"
    m = _DRIVE.match(str(attrs.get("source", "")))
    return m.group(1) if m else None


def store_use(store: ShardStore) -> RawUse | None:
    """The raw frames of a complete store (None: no known raw source, not checked)."""
    src = raw_source(store.attrs)
    if src is None:
        return None
    frames = np.asarray(store["frame_index"], dtype=np.int64)
    times = np.asarray(store["timestamp"], dtype=np.float64)
    a = store.attrs
    if a.get("dataset") == "mvsec" and a.get("clock") == "image" and a.get("frame_range"):
        # image clock: frame_index counts images; the manifest counts GT-depth frames, the span used
        lo, hi = (int(v) for v in a["frame_range"])
        frames = np.arange(lo, hi + 1, dtype=np.int64)
    label = f"store {store.dataset}/{store.sequence} ({store.path})"
    if not len(frames):
        return RawUse(label, store.split, src, 0, -1, frames=frames, times=times)
    if store.dataset == "mvsec":  # a recording's stores share its clock: compare by time
        return RawUse(label, store.split, src, float(times.min()), float(times.max()), "s", frames, times)
    return RawUse(label, store.split, src, float(frames.min()), float(frames.max()), "frame", frames, times)


# ------------------------------------------------------------------------------------------- rule
def overlap(train: RawUse, test: RawUse) -> Overlap | None:
    """Frames of ``train`` inside ``test``'s range (same source and unit), else None (pure)."""
    if train.source != test.source or train is test or test.end < test.start:
        return None
    exact = train.frames if test.unit == "frame" else train.times
    if exact is not None:
        v = np.asarray(exact, dtype=np.float64)
        inside = v[(v >= test.start) & (v <= test.end)]
        if not len(inside):
            return None
        return Overlap(train, test, float(inside.min()), float(inside.max()), test.unit, int(len(inside)))
    if train.unit != test.unit:
        return None
    lo, hi = max(train.start, test.start), min(train.end, test.end)
    if lo > hi:
        return None
    count = int(hi - lo) + 1 if test.unit == "frame" and math.isfinite(hi) else None
    return Overlap(train, test, lo, hi, test.unit, count)


def find_overlaps(train: Iterable[RawUse], test: Iterable[RawUse]) -> list[Overlap]:
    """Every (training use, test use) pair that overlaps, in input order (pure)."""
    tests = list(test)
    return [o for tr in train for te in tests if (o := overlap(tr, te)) is not None]


def trains(
    split: str, train_splits: Collection[str] | None, test_splits: Collection[str] = TEST_SPLITS
) -> bool:
    """Whether a store of ``split`` is on the training side (see the module docstring)."""
    if train_splits is not None:
        return split in train_splits and split not in test_splits
    return split not in test_splits and split not in UNTRAINED_SPLITS


def leakage_message(overlaps: Sequence[Overlap]) -> str:
    """One line: the first overlap, how many more, and how to override."""
    more = (
        f" (+{len(overlaps) - 1} more overlap{'s' if len(overlaps) > 2 else ''})" if len(overlaps) > 1 else ""
    )
    return f"split leakage: {overlaps[0].message}{more}; {OVERRIDE_HINT}"


def enforce(overlaps: list[Overlap], allow: bool = False) -> list[Overlap]:
    """Raise :class:`LeakageError` for any overlap, unless ``allow`` (then warn once and return them)."""
    if not overlaps:
        return overlaps
    msg = leakage_message(overlaps)
    if not allow:
        raise LeakageError(msg)
    log.warning("allowed: %s", msg)
    warnings.warn(msg.replace("; " + OVERRIDE_HINT, " (allowed)"), LeakageWarning, stacklevel=3)
    return overlaps


def check_split_leakage(
    root: str | Path,
    *,
    train_splits: Collection[str] | None = None,
    test_splits: Collection[str] = TEST_SPLITS,
    sequences: Collection[str] | None = None,
    reference: Iterable[RawUse] = (),
    allow: bool = False,
) -> list[Overlap]:
    """Check the stores under ``root`` (``index.json``; or one store) for split leakage.

    Training side: stores whose split trains (``train_splits``, default: every split except
    ``test_splits``, ``unassigned``, ``excluded``), only ``sequences`` (ids or ``dataset/id``) when given.
    Test side: every store of ``test_splits`` under ``root`` and the ``reference`` uses of those splits
    (e.g. ``selfodom_data.manifest.Manifest.split_ranges()``, so a test sequence is covered even when its
    store is not built). Returns the overlaps (empty: no leakage); raises :class:`LeakageError` with a
    one-line message naming both sides unless ``allow`` (then a :class:`LeakageWarning` and the list, for
    the run's metadata: ``[o.message for o in overlaps]``). Stores without a known raw source are skipped.
    ``train_splits`` that name a test split are leakage by themselves (the same error / warning).
    """
    direct = sorted(set(train_splits or ()) & set(test_splits))
    if direct:
        msg = f"split leakage: the run trains on test split(s) {direct} of {root}"
        if not allow:
            raise LeakageError(f"{msg}; {OVERRIDE_HINT}")
        log.warning("allowed: %s", msg)
        warnings.warn(f"{msg} (allowed)", LeakageWarning, stacklevel=2)
    root = Path(root)
    wanted = set(sequences) if sequences else None
    train: list[RawUse] = []
    test: list[RawUse] = []
    if (root / INDEX_NAME).exists():  # test stores from the index alone: none of them is opened
        for e in read_index(root):
            if e.split in test_splits:
                test += [u] if (u := index_use(root, e)) is not None else []
            elif trains(e.split, train_splits, test_splits) and (
                wanted is None or any(sequence_name_matches(e.dataset, e.sequence, n) for n in wanted)
            ):
                train += [u] if (u := store_use(ShardStore(root / e.path))) is not None else []
    else:  # a single store
        for s in select_stores(root):
            u = store_use(s)
            if u is not None and s.split in test_splits:
                test.append(u)
            elif u is not None and trains(s.split, train_splits, test_splits):
                train.append(u)
    test += [r for r in reference if r.split in test_splits]
    return enforce(find_overlaps(train, test), allow)


def index_use(root: Path, entry: IndexEntry) -> RawUse | None:
    """The raw frames an ``index.json`` entry records (an older index without them: read from the store)."""
    if entry.raw_unit is None:
        return store_use(ShardStore(root / entry.path))
    if entry.raw_source is None:
        return None
    label = f"store {entry.dataset}/{entry.sequence} ({root / entry.path})"
    if entry.raw_first is None or entry.raw_last is None:
        return RawUse(label, entry.split, entry.raw_source, 0, -1, entry.raw_unit or "frame")
    return RawUse(
        label, entry.split, entry.raw_source, entry.raw_first, entry.raw_last, entry.raw_unit or "frame"
    )
