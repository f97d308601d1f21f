"""``SHARDS/index.json``: every complete store, rebuilt by a scan and replaced atomically; store selection."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from .files import atomic_write_text
from .reader import ShardStore
from .schema import FORMAT, FORMAT_VERSION, INDEX_NAME, ShardError


@dataclass(frozen=True)
class IndexEntry:
    dataset: str
    sequence: str
    split: str
    source: str
    frames: int
    windows: int
    format_version: int
    path: str  # relative to the SHARDS root
    # the raw frames the store uses (see selfodom_data.shards.leakage): source id, unit ("frame" or "s";
    # "" = the store has no raw source) and the inclusive range, so the leakage guard opens no test store
    raw_source: str | None = None
    raw_unit: str | None = None
    raw_first: float | None = None
    raw_last: float | None = None


def rebuild_index(root: str | Path) -> list[IndexEntry]:
    """Scan ``root`` for complete stores and atomically rewrite ``index.json``."""
    from .leakage import store_use  # leakage imports this module

    root = Path(root)
    entries: list[IndexEntry] = []
    for ds_dir in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for sp in sorted(ds_dir.glob("*.zarr")):
            if sp.name.startswith("."):
                continue
            try:
                s = ShardStore(sp)
            except ShardError:
                continue
            a = s.attrs
            use = store_use(s)
            spans = use is not None and use.end >= use.start
            entries.append(
                IndexEntry(
                    dataset=a["dataset"],
                    sequence=a["sequence"],
                    split=a["split"],
                    source=a["source"],
                    frames=s.n_frames,
                    windows=int(s.array("window_start").shape[0]),
                    format_version=int(a["format_version"]),
                    path=str(sp.relative_to(root)),
                    raw_source=use.source if use is not None else None,
                    raw_unit=use.unit if use is not None else "",  # "": no raw source (checked)
                    raw_first=float(use.start) if use is not None and spans else None,
                    raw_last=float(use.end) if use is not None and spans else None,
                )
            )
    doc = {
        "format": f"{FORMAT}-index",
        "format_version": FORMAT_VERSION,
        "sequences": [asdict(e) for e in entries],
    }
    atomic_write_text(root / INDEX_NAME, json.dumps(doc, indent=2) + "\n")
    return entries


def read_index(root: str | Path) -> list[IndexEntry]:
    """Entries of ``SHARDS/index.json``; raises ShardError naming the file when it is missing or bad."""
    p = Path(root) / INDEX_NAME
    if not p.exists():
        raise ShardError(f"{p}: no shard index (build shards with `selfodom-data build ...`)")
    try:
        doc = json.loads(p.read_text())
        return [IndexEntry(**e) for e in doc["sequences"]]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ShardError(f"{p}: not a selfodom shard index ({e})") from e


def sequence_name_matches(dataset: str, sequence: str, name: str) -> int:
    """How a user's ``name`` names the store ``dataset/sequence``: 2 exactly (``sequence`` or
    ``dataset/sequence``), 1 by the end of the id after an underscore (``0052`` or ``kitti/0052`` for
    ``2011_09_26_drive_0052``), 0 not at all."""
    ds, _, short = name.rpartition("/")
    if ds and ds != dataset:
        return 0
    if short == sequence:
        return 2
    return 1 if short and sequence.endswith("_" + short) else 0


def match_sequences(
    stores: Sequence[tuple[str, str]], names: Sequence[str]
) -> tuple[set[int], list[str], dict[str, list[str]]]:
    """Which of ``stores`` ((dataset, sequence) pairs) the ``names`` select: the indices, the names that
    match none, and the names that match several stores only by their ends (ambiguous). An exact match
    wins over matches by the end of the id."""
    chosen: set[int] = set()
    unknown: list[str] = []
    ambiguous: dict[str, list[str]] = {}
    for name in names:
        score = [sequence_name_matches(d, s, name) for d, s in stores]
        best = max(score, default=0)
        hits = [k for k, v in enumerate(score) if v == best and best > 0]
        if not hits:
            unknown.append(name)
        elif best == 1 and len(hits) > 1:
            ambiguous[name] = [f"{stores[k][0]}/{stores[k][1]}" for k in hits]
        else:
            chosen.update(hits)
    return chosen, unknown, ambiguous


def open_stores(
    root: str | Path,
    split: str | None = None,
    dataset: str | None = None,
    sequences: Sequence[str] | None = None,
) -> list[ShardStore]:
    """Open the indexed stores, optionally filtered by split, dataset and sequence names (each named as
    :func:`sequence_name_matches` reads it; names that match no store select nothing)."""
    root = Path(root)
    entries = read_index(root)
    if sequences is not None:
        chosen, _, _ = match_sequences([(e.dataset, e.sequence) for e in entries], list(sequences))
        entries = [e for k, e in enumerate(entries) if k in chosen]
    out = []
    for e in entries:
        if split is not None and e.split != split:
            continue
        if dataset is not None and e.dataset != dataset:
            continue
        out.append(ShardStore(root / e.path))
    return out


def select_stores(root: str | Path, sequences: Sequence[str] | None = None) -> list[ShardStore]:
    """Stores under a SHARDS root, or the single store ``root`` itself; optionally only ``sequences``
    (each ``seq`` or ``dataset/seq``). Raises ShardError naming the index for unknown names or none."""
    root = Path(root)
    if not root.exists():
        raise ShardError(f"{root / INDEX_NAME}: no shard index ({root}: no such directory)")
    if (root / "zarr.json").exists() and not (root / INDEX_NAME).exists():
        stores = [ShardStore(root)]
    else:
        stores = open_stores(root)
    if sequences:
        chosen, unknown, ambiguous = match_sequences([(s.dataset, s.sequence) for s in stores], sequences)
        have = sorted(f"{s.dataset}/{s.sequence}" for s in stores)
        if unknown:
            raise ShardError(
                f"{root / INDEX_NAME}: no sequence {unknown} (have {have}; name one by its id, "
                "dataset/id, or the end of its id, e.g. 0052 for 2011_09_26_drive_0052)"
            )
        if ambiguous:
            name, hits = next(iter(ambiguous.items()))
            raise ShardError(
                f"{root / INDEX_NAME}: {name!r} names several sequences ({hits}); give the whole id"
            )
        stores = [s for k, s in enumerate(stores) if k in chosen]
    if not stores:
        raise ShardError(f"{root / INDEX_NAME}: index lists no sequences")
    return stores
