"""The datasets: one sub-package each, declared in :data:`REGISTRY` (the interface: :mod:`.base`).

Adding a dataset is one sub-package ``selfodom_data/datasets/<name>/`` whose ``__init__`` exposes
``DATASET`` (a :class:`~.base.Dataset`) and registers its commands (``commands.py``: ``selfodom-data
build <name>`` and, where it has one, ``synth <name>``), plus one line here. No other module names a
dataset (``tests/test_dataset_interface.py`` checks it). This module imports nothing heavy: the leakage
guard reaches a dataset's :meth:`~.base.Dataset.raw_facts` through it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .base import Dataset

#: Dataset name -> its sub-package (which exposes ``DATASET``), in the order commands and summaries list them.
REGISTRY: dict[str, str] = {
    "kitti": "selfodom_data.datasets.kitti",
    "mvsec": "selfodom_data.datasets.mvsec",
    "rosbag": "selfodom_data.datasets.rosbag",
    "euroc": "selfodom_data.datasets.euroc",
}


class UnknownDatasetError(KeyError):
    """A dataset name that is not in the registry (the message lists the known ones)."""


def names() -> list[str]:
    """The registered dataset names."""
    return list(REGISTRY)


def get_dataset(name: str) -> Dataset:
    """The registered dataset ``name``; raises :class:`UnknownDatasetError`."""
    ds = find_dataset(name)
    if ds is None:
        raise UnknownDatasetError(f"unknown dataset {name!r} (known: {', '.join(REGISTRY)})")
    return ds


def find_dataset(name: str) -> Dataset | None:
    """The registered dataset ``name``, or None."""
    module = REGISTRY.get(name)
    if module is None:
        return None
    return importlib.import_module(module).DATASET


def all_datasets() -> list[Dataset]:
    """Every registered dataset, in registry order."""
    return [get_dataset(n) for n in REGISTRY]
