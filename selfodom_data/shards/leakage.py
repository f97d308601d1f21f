"""The split-leakage guard: no raw frame used for training may lie inside a test split's raw frame range.

Rule. Every store (and every manifest entry, every planned build job) uses frames of one **raw source**,
which the store's dataset names (:class:`RawFacts`): a store that records ``raw_source`` (and ``raw_unit``,
optionally ``raw_frame_range``) in its attributes says it itself; for the others the dataset's own rule
(``Dataset.raw_facts`` of its sub-package in :mod:`selfodom_data.datasets`, found by the store's
``dataset`` attribute) reads it from the attributes it wrote (for example the raw drive of a store built
from a KITTI drive, or the recording of a store built from an MVSEC sequence). Frames are the stored
``frame_index`` (unit ``frame``) or the frame times ``timestamp`` (unit ``s``: stores of one recording are
then compared by time); ``raw_frame_range`` replaces ``frame_index`` where the stored frame numbers count
something else than the source's frames. Stores from the same raw source share it, so a training store
built from the raw drive of a test sequence is caught whatever it was built as.

A test store or entry covers the inclusive range [first, last] of its frames (numbers or times).
A training store **leaks** when one of its frames lies inside a test range of the same source; a planned
job (frames not read yet) when its planned range intersects one. Which splits train: ``train_splits``, by
default every split except the test splits, ``unassigned`` and ``excluded``.

This module imports only numpy and zarr (the trainer uses :func:`check_split_leakage`); a dataset's rule
is looked up in the registry when a store does not name its raw source.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .index import IndexEntry, read_index, select_stores, sequence_name_matches
from .reader import ShardStore
from .schema import INDEX_NAME, ShardError

log = logging.getLogger(__name__)

TEST_SPLITS = ("test",)
#: Splits that never train (a store in them is not checked unless named in ``train_splits``).
UNTRAINED_SPLITS = ("unassigned", "excluded")
UNITS = ("frame", "s")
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

    label: str  # e.g. "store <dataset>/09 (shards/<dataset>/09.zarr)", "sequence <dataset>/09 (<manifest> …)"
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
@dataclass(frozen=True)
class RawFacts:
    """The raw source a store used: its id, the unit its frames are compared in (``frame``: the stored
    ``frame_index``; ``s``: the stored ``timestamp``) and, where the stored frame numbers count something
    else, the inclusive raw frame range used instead of them."""

    source: str
    unit: str = "frame"
    frame_range: tuple[int, int] | None = None


def raw_facts(attrs: Mapping[str, Any]) -> RawFacts | None:
    """The raw source of a store from its attributes: ``raw_source`` / ``raw_unit`` /
    ``raw_frame_range`` when it records them, else its dataset's rule (None: unknown, not checked)."""
    src = attrs.get("raw_source")
    if src:
        rng = attrs.get("raw_frame_range")
        fr = (int(rng[0]), int(rng[1])) if rng else None
        return RawFacts(str(src), str(attrs.get("raw_unit") or "frame"), fr)
    from selfodom_data.datasets import find_dataset  # the registry: light, no dataset reader imported

    ds = find_dataset(str(attrs.get("dataset", "")))
    return ds.raw_facts(attrs) if ds is not None else None


def raw_source(attrs: Mapping[str, Any]) -> str | None:
    """The raw source id of a store from its attributes, or None when it has none (e.g. test fixtures)."""
    f = raw_facts(attrs)
    return f.source if f is not None else None


def store_use(store: ShardStore) -> RawUse | None:
    """The raw frames of a complete store (None: no known raw source, not checked)."""
    facts = raw_facts(store.attrs)
    if facts is None:
        return None
    src = facts.source
    frames = np.asarray(store["frame_index"], dtype=np.int64)
    times = np.asarray(store["timestamp"], dtype=np.float64)
    if facts.frame_range is not None:
        lo, hi = facts.frame_range
        frames = np.arange(lo, hi + 1, dtype=np.int64)
    label = f"store {store.dataset}/{store.sequence} ({store.path})"
    if not len(frames):
        return RawUse(label, store.split, src, 0, -1, frames=frames, times=times)
    if facts.unit == "s":  # a recording's stores share its clock: compare by time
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
