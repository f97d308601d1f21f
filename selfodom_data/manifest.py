"""Dataset facts from ``data_manifest.yaml`` (sequences, drives, splits, frame ranges, defaults).

The manifest is the single source of these facts: code reads them from a :class:`Manifest` and never
repeats them. Lookup: an explicit file (``--manifest FILE``), else the copy packaged with the toolkit
(``selfodom_data/data_manifest.yaml`` inside the wheel; the repository's top-level file in a source tree).
A user manifest has the same layout. One section per dataset, named as the dataset; what a section holds
beyond ``output_size``, ``splits``, ``sequences`` and ``drives`` is read by the dataset's own sub-package
(``selfodom_data/datasets/<name>/``).
"""

from __future__ import annotations

import functools
from collections.abc import Collection
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from selfodom_data.shards.leakage import RawUse

MANIFEST_NAME = "data_manifest.yaml"


class ManifestError(ValueError):
    """The manifest file is missing, not YAML, or lacks a section (the message names the file)."""


def packaged_manifest_path() -> Path:
    """The manifest shipped with the toolkit: inside the installed package, else the source tree's."""
    packaged = resources.files("selfodom_data").joinpath(MANIFEST_NAME)
    if packaged.is_file():
        return Path(str(packaged))
    return Path(__file__).resolve().parent.parent / MANIFEST_NAME


@dataclass(frozen=True)
class Manifest:
    """A parsed manifest. ``path`` names the file in error messages."""

    path: Path
    doc: dict[str, Any]

    def section(self, name: str) -> dict[str, Any]:
        if not isinstance(self.doc.get(name), dict):
            raise ManifestError(f"{self.path}: no '{name}' section")
        return dict(self.doc[name])

    def defaults(self) -> dict[str, int]:
        """Window length n, window stride and IMU samples per interval m."""
        return {k: int(v) for k, v in self.section("defaults").items()}

    def output_size(self, dataset: str, camera: str | None = None) -> tuple[int, int]:
        """Default output (width, height) in pixels of a dataset (or of one of its cameras)."""
        sec = self.section(dataset)
        s = sec.get("cameras", {}).get(camera, {}).get("output_size") if camera else None
        s = s or sec["output_size"]
        return int(s["width"]), int(s["height"])

    # splits --------------------------------------------------------------------------------------
    def datasets(self) -> list[str]:
        """The sections that describe a dataset (every top-level mapping but ``defaults``)."""
        return [k for k, v in self.doc.items() if k != "defaults" and isinstance(v, dict)]

    def split_of(self, dataset: str, sequence: str) -> str:
        """The split ('train', 'test', ...) of a sequence or drive of ``dataset``: the section's ``splits``
        lists, else the ``split`` of its ``sequences`` or ``drives`` entry, else 'unassigned'."""
        sec = self.section(dataset)
        for split, names in (sec.get("splits", {}) or {}).items():
            if sequence in names:
                return str(split)
        for key in ("sequences", "drives"):
            entry = (sec.get(key, {}) or {}).get(sequence)
            if isinstance(entry, dict) and entry.get("split"):
                return str(entry["split"])
            if isinstance(entry, str):
                return entry
        return "unassigned"

    def split_ranges(self, splits: Collection[str] | None = None) -> list[RawUse]:
        """The raw frames every entry uses, with its split: the reference of the split-leakage guard
        (:mod:`selfodom_data.shards.leakage`), so a store overlapping a test entry is caught even when the
        test store is not built. Each registered dataset with a section here gives its own
        (``Dataset.split_ranges``). Only ``splits`` when given.
        """
        from selfodom_data.datasets import find_dataset

        out: list[RawUse] = []
        for name in self.datasets():
            ds = find_dataset(name)
            if ds is not None:
                out += ds.split_ranges(self)
        return [u for u in out if splits is None or u.split in splits]


@functools.cache
def _load(path: str) -> Manifest:
    p = Path(path)
    if not p.is_file():
        raise ManifestError(f"{p}: data manifest not found")
    try:
        doc = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ManifestError(f"{p}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise ManifestError(f"{p}: expected a mapping with a defaults section and one section per dataset")
    return Manifest(p, doc)


def load_manifest(path: str | Path | None = None) -> Manifest:
    """The manifest at ``path``, else the packaged one (parsed once per file)."""
    return _load(str(Path(path).resolve() if path else packaged_manifest_path()))
