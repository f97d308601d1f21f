"""The declared dataset interface: what a dataset supplies and what the build runner does with it.

The split follows tensorflow-datasets' builders (``_split_generators`` + ``_generate_examples``; the
framework writes): a dataset **plans** its sequences (:meth:`Dataset.plan`: one picklable
:class:`~selfodom_data.build.runner.Job` per store) and, per sequence, **opens** a
:class:`SequencePlan`: the frame table (timestamps, poses, the IMU block of every frame interval,
``T_cam_imu``, intrinsics, window starts; whole arrays, cheap, so bad input fails before any pixel work),
the store attributes, and the frames themselves as two callables: ``read_frame(k)`` (file I/O and
decoding; the runner calls it in a read-ahead thread) and ``make_frame(k, raw)`` (undistortion,
projection of the metric depth, resizing; the main thread) giving the image and the metric depth of
frame ``k``. The runner (:mod:`selfodom_data.build.runner`) owns the rest: the atomic writer, the
progress bar, the read-ahead and write-behind threads, the commit, skip/resume, the label pass and the
summary table. Nothing outside ``selfodom_data/datasets/<name>/`` names a dataset: the registry
(:mod:`selfodom_data.datasets`) maps each name to its sub-package, and each dataset keeps its own facts
(the raw frames a store used: :meth:`Dataset.raw_facts`; the manifest's split ranges:
:meth:`Dataset.split_ranges`).

Units and frames as everywhere: metres, seconds; ``T_a_b`` maps b-frame points to frame a.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # the runner imports this module; no import back at run time
    from selfodom_data.build.runner import Job, SequenceResult
    from selfodom_data.manifest import Manifest
    from selfodom_data.shards import ShardStore
    from selfodom_data.shards.leakage import RawFacts, RawUse

#: The whole arrays of a store, in the order the runner writes them after the frames.
TABLE_ARRAYS = (
    "timestamp",
    "frame_index",
    "intrinsics",
    "pose",
    "imu",
    "imu_timestamp",
    "imu_valid",
    "T_cam_imu",
    "window_start",
)


@dataclass
class SequencePlan:
    """One sequence, planned: everything the runner needs to write its store.

    ``table``: the arrays of :data:`TABLE_ARRAYS` (one row per frame; ``imu`` (N-1, m, 6) is the IMU
    block of each frame interval). ``read_frame(k)`` runs in the runner's reader thread (it may return
    anything); ``make_frame(k, raw)`` runs in the main thread and returns ``(image (H,W,C) uint8, depth
    (H,W) float32 metres, 0 = none)`` at the output size. ``finish(lidar_returns)`` (optional) runs after
    the last frame with the per-frame count of depth pixels: it may raise (bad input: nothing is kept) and
    returns attributes to add to the store; ``after_commit(path)`` (optional) runs once the store is in
    place (warnings about it). ``close`` releases the dataset's open files (always called).
    ``info``: the dataset's summary columns; ``stages``: seconds per named stage (the runner adds
    ``read_decode`` and ``write``).
    """

    n_frames: int
    height: int
    width: int
    channels: int
    imu_samples: int
    attrs: dict[str, Any]
    table: dict[str, np.ndarray]
    read_frame: Callable[[int], Any]
    make_frame: Callable[[int, Any], tuple[np.ndarray, np.ndarray]]
    finish: Callable[[np.ndarray], Mapping[str, Any]] | None = None
    after_commit: Callable[[Path], None] | None = None
    close: Callable[[], None] | None = None
    info: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    stages: dict[str, float] = field(default_factory=dict)
    desc: str = ""  # progress bar label (default "<dataset> <sequence>")


@runtime_checkable
class Dataset(Protocol):
    """A dataset: one sub-package of :mod:`selfodom_data.datasets` exposing ``DATASET`` (an instance).

    Its module must stay light to import (numpy, the standard library): the leakage guard and the trainer
    reach :meth:`raw_facts` through the registry; readers (cv2, h5py, rosbags, pykitti) are imported
    inside the methods that need them.
    """

    #: Registry name, ``SHARDS/<name>/`` and the store attribute ``dataset``.
    name: str
    #: Title of the build summary ("KITTI build").
    title: str
    #: The dataset's own summary columns (keys of ``SequenceResult.info``, header).
    summary_columns: Sequence[tuple[str, str]]

    def plan(self, root: str | Path, out: str | Path, **options: Any) -> list[Job]:
        """The jobs of one build (one store per sequence); raises the dataset's input error (one line,
        naming the file) when the selection is impossible."""
        ...

    def open_sequence(self, job: Job) -> SequencePlan:
        """Open and check one sequence's input and plan its frames (raise on bad input: nothing is
        written yet)."""
        ...

    def describe_store(self, job: Job, store: ShardStore) -> SequenceResult:
        """The summary row of an already complete store (notes where it differs from the request)."""
        ...

    def raw_facts(self, attrs: Mapping[str, Any]) -> RawFacts | None:
        """The raw source a store of this dataset used, from its attributes (None: not checked)."""
        ...

    def split_ranges(self, manifest: Manifest) -> list[RawUse]:
        """The raw frames every manifest entry of this dataset uses, with its split (the leakage guard's
        reference)."""
        ...

    def rebuild_selection(self, sequence: str, attrs: Mapping[str, Any]) -> str:
        """The ``selfodom-data build`` options that select this one store again (``verify``'s repair)."""
        ...


class PackageDataset:
    """A :class:`Dataset` whose parts live in its sub-package: ``<package>.build`` (``plan_jobs``,
    ``open_sequence``, ``describe_store``; imported on first use, it may import readers) and
    ``<package>.facts`` (``raw_facts``, ``split_ranges``; light)."""

    def __init__(self, name: str, title: str, summary_columns: Sequence[tuple[str, str]], package: str):
        self.name, self.title, self.package = name, title, package
        self.summary_columns = tuple(summary_columns)

    def _module(self, part: str) -> Any:
        import importlib

        return importlib.import_module(f"{self.package}.{part}")

    def plan(self, root: str | Path, out: str | Path, **options: Any) -> list[Job]:
        return list(self._module("build").plan_jobs(root, out, **options))

    def open_sequence(self, job: Job) -> SequencePlan:
        return self._module("build").open_sequence(job)

    def describe_store(self, job: Job, store: ShardStore) -> SequenceResult:
        return self._module("build").describe_store(job, store)

    def raw_facts(self, attrs: Mapping[str, Any]) -> RawFacts | None:
        return self._module("facts").raw_facts(attrs)

    def split_ranges(self, manifest: Manifest) -> list[RawUse]:
        return list(self._module("facts").split_ranges(manifest))

    def rebuild_selection(self, sequence: str, attrs: Mapping[str, Any]) -> str:
        own = getattr(self._module("facts"), "rebuild_selection", None)  # optional in a facts module
        return own(sequence, attrs) if own is not None else f"-s {sequence}"

    def __repr__(self) -> str:
        return f"<dataset {self.name} ({self.package})>"
