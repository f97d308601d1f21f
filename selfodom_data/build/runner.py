"""One build runner for every dataset: jobs, the spawn pool, skip/resume, the writer and its threads, the
commit, the label pass, the summary.

A dataset (:class:`selfodom_data.datasets.base.Dataset`, found by ``job.dataset`` in the registry) plans
its jobs (a :class:`Job` subclass each) and opens one sequence as a
:class:`~selfodom_data.datasets.base.SequencePlan`; :func:`write_sequence` does the rest of one store:
the :class:`~selfodom_data.shards.ShardWriter`, a reader thread that decodes ``READ_AHEAD`` frames ahead,
the dataset's per-frame work in the calling thread, a writer thread that compresses each finished frame
(at most ``WRITE_BEHIND`` waiting), the frame table, the commit. Bad input raises; the runner records the
error and nothing of that store is left (the writer is atomic).

:func:`run_build` skips complete stores (unless ``overwrite``), builds the rest (one process per sequence
with ``workers > 1``, spawned: forked children deadlock in OpenCV once the parent used cv2's thread pool),
rebuilds ``index.json``, labels every built or kept store with ``depth_model``, prints the summary table
and raises the error of a single failed sequence (or :class:`BuildError` for several).
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import time
import warnings
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data.cpus import usable_cpus
from selfodom_data.datasets import get_dataset
from selfodom_data.datasets.base import TABLE_ARRAYS, SequencePlan
from selfodom_data.shards import (
    INDEX_NAME,
    ShardError,
    ShardStore,
    ShardWriter,
    read_index,
    rebuild_index,
    root_lock,
    store_path,
    write_split_ranges,
)
from selfodom_data.shards.leakage import (
    TEST_SPLITS,
    Overlap,
    RawUse,
    enforce,
    find_overlaps,
    store_use,
    trains,
)

from .progress import NullReporter, ProgressHub, Reporter, print_summary, render_summary

log = logging.getLogger(__name__)

PIPELINE_THREADS = 3  # reader, the calling thread, writer (see write_sequence)
READ_AHEAD = 4  # frames decoded ahead of the main thread
WRITE_BEHIND = 8  # frames waiting for the writer thread at most

#: Columns every dataset's summary starts with (key, header); datasets add their own after them.
COMMON_COLUMNS = [
    ("sequence", "sequence"),
    ("split", "split"),
    ("status", "status"),
    ("frames", "frames"),
    ("windows", "windows"),
]
TAIL_COLUMNS = [("fps", "frames/s"), ("labels", "labels"), ("n_notes", "notes")]


class BuildError(RuntimeError):
    """One or more sequences failed; the message lists each (sequence: reason) on one line."""


@dataclass(frozen=True)
class Job:
    """What one worker needs to build one sequence store (picklable); datasets subclass it."""

    dataset: str
    sequence: str
    split: str
    out: str
    overwrite: bool = False
    notes: tuple[str, ...] = ()

    @property
    def store(self) -> Path:
        return store_path(self.out, self.dataset, self.sequence)

    def planned_use(self) -> RawUse | None:
        """The raw frames this job will read, before it runs (None: unknown, not checked); datasets
        override it."""
        return None


@dataclass
class SequenceResult:
    """Outcome of one sequence: ``status`` is ``built``, ``skipped`` (already complete) or ``failed``.

    ``info`` holds the dataset's own summary columns (IMU source, dropped frames, ...)."""

    dataset: str
    sequence: str
    split: str
    status: str = "failed"
    frames: int = 0
    windows: int = 0
    path: str = ""
    seconds: float = 0.0
    labels: str = ""
    error: str | None = None
    warnings: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    stages: dict[str, float] = field(default_factory=dict)
    exception: BaseException | None = field(default=None, repr=False)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def row(self) -> dict[str, Any]:
        """Summary-table row: the common fields, ``info`` and ``fps`` / ``n_notes``."""
        return {
            "sequence": self.sequence,
            "split": self.split,
            "status": self.status,
            "frames": self.frames,
            "windows": self.windows,
            "labels": self.labels,
            **self.info,
            "fps": self.fps if self.status == "built" else "",
            "n_notes": len(self.warnings) + (1 if self.error else 0),
        }

    def notes(self) -> list[str]:
        """Error (if any) and warnings, one line each, prefixed by the sequence id."""
        lines = ([f"ERROR {self.error}"] if self.error else []) + self.warnings
        return [f"{self.sequence}: {x}" for x in lines]


# Python warnings raised while building that are library noise, not notes about the data.
_NOISE = (DeprecationWarning, PendingDeprecationWarning, FutureWarning, ImportWarning, ResourceWarning)


def build_sequence(job: Job, reporter: Reporter, threads: int = PIPELINE_THREADS) -> SequenceResult:
    """Build one store: the job's dataset opens the sequence, :func:`write_sequence` writes it."""
    plan = get_dataset(job.dataset).open_sequence(job)
    return write_sequence(job, plan, reporter, threads)


def write_sequence(
    job: Job, plan: SequencePlan, reporter: Reporter, threads: int = PIPELINE_THREADS
) -> SequenceResult:
    """Write the store of one planned sequence (see the module docstring) and commit it.

    With ``threads >= 2`` three stages overlap: a reader thread runs ``plan.read_frame`` for the next
    frames, the calling thread ``plan.make_frame``, a writer thread compresses each finished frame at once
    (the shard writer streams: a shard file is written when its last frame is in), so the build ends one
    frame after the last decode. With ``threads == 1`` (a worker process that has one core of its own) the
    three run in turn in the calling thread: no thread hand-offs competing for that core. The bytes do not
    depend on timing, order or threads: the same as a serial build. The executors sit inside the
    ShardWriter block: on an error they finish before it cleans up. OpenCV's own thread pool is held at
    one thread meanwhile (the stages are the parallelism: measured, ``benchmarks/build_kitti.py``).
    """
    res = SequenceResult(job.dataset, job.sequence, job.split, warnings=list(plan.warnings))
    st: dict[str, float] = {"read_decode": 0.0, "write": 0.0}
    n = int(plan.n_frames)
    try:
        reporter.start(n, desc=plan.desc or f"{job.dataset} {job.sequence}")

        def read_frame(k: int) -> tuple[Any, float]:
            t = time.perf_counter()
            return plan.read_frame(k), time.perf_counter() - t

        def write_frame(k: int, img: np.ndarray, dep: np.ndarray) -> float:
            t = time.perf_counter()
            wr.write_frames(k, image=img[None], lidar_depth=dep[None])
            return time.perf_counter() - t

        with (
            _opencv_threads(1),
            ShardWriter(
                job.out,
                job.dataset,
                job.sequence,
                n_frames=n,
                height=plan.height,
                width=plan.width,
                channels=plan.channels,
                imu_samples=plan.imu_samples,
                attrs=plan.attrs,
                overwrite=job.overwrite,
            ) as wr,
        ):
            if threads <= 1:
                for k in range(n):
                    raw, dt = read_frame(k)
                    st["read_decode"] += dt
                    img, dep = plan.make_frame(k, raw)
                    st["write"] += write_frame(k, img, dep)
                    reporter.update(1)
            else:
                _pipelined(n, plan, reporter, read_frame, write_frame, st)
            t0 = time.perf_counter()
            extra = dict(plan.finish(wr.lidar_returns)) if plan.finish is not None else {}
            wr.write_arrays(**{k: plan.table[k] for k in TABLE_ARRAYS})
            if extra:
                wr.set_attrs(**extra)
            final = wr.commit()
            st["write"] += time.perf_counter() - t0
    finally:
        if plan.close is not None:
            plan.close()
    reporter.close(f"{n} frames")
    if plan.after_commit is not None:
        plan.after_commit(final)
    res.frames, res.windows, res.path = n, int(len(plan.table["window_start"])), str(final)
    res.info = dict(plan.info)
    res.stages = {**plan.stages, **st}  # the dataset's own stages, read now: it adds to them per frame
    return res


def _pipelined(
    n: int,
    plan: SequencePlan,
    reporter: Reporter,
    read_frame: Any,
    write_frame: Any,
    st: dict[str, float],
) -> None:
    """Frames 0..n-1 through the reader thread, the calling thread and the writer thread (overlapped)."""
    with (
        ThreadPoolExecutor(1, thread_name_prefix="build-read") as reader,
        ThreadPoolExecutor(1, thread_name_prefix="build-write") as writer,
    ):
        reads: dict[int, Future] = {}
        writes: deque[Future] = deque()
        for k in range(n):
            for j in range(k, min(n, k + READ_AHEAD)):
                if j not in reads:
                    reads[j] = reader.submit(read_frame, j)
            raw, dt = reads.pop(k).result()
            st["read_decode"] += dt
            img, dep = plan.make_frame(k, raw)
            while len(writes) >= WRITE_BEHIND:  # bounded memory: wait for the oldest frame's write
                st["write"] += writes.popleft().result()
            writes.append(writer.submit(write_frame, k, img, dep))
            reporter.update(1)
        while writes:
            st["write"] += writes.popleft().result()


@contextlib.contextmanager
def _opencv_threads(n: int) -> Iterator[None]:
    """Hold OpenCV's thread pool at ``n`` threads inside the block (restored after)."""
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def threads_per_worker(workers: int, cpus: int) -> int:
    """Pipeline threads of each of ``workers`` sequence processes on ``cpus`` CPUs: the three-stage
    pipeline (:data:`PIPELINE_THREADS`) where every worker has at least two CPUs, else serial (1), so the
    processes never ask for more threads than there are cores."""
    return PIPELINE_THREADS if cpus >= 2 * max(1, workers) else 1


def run_job(job: Job, reporter: Reporter | None = None, threads: int = PIPELINE_THREADS) -> SequenceResult:
    """Build one sequence; never raises for bad input (the result carries the error and the exception).

    Warnings raised while building are re-emitted and listed in ``result.warnings``."""
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            res = build_sequence(job, reporter or NullReporter(), threads)
            res.status = "built"
        except Exception as e:  # noqa: BLE001 - reported per sequence, re-raised by run_build
            res = SequenceResult(job.dataset, job.sequence, job.split, warnings=list(job.notes))
            res.status, res.error = "failed", str(e).splitlines()[0] if str(e) else type(e).__name__
            res.exception = _picklable(e, res.error)
    for w in caught:
        if not issubclass(w.category, _NOISE):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
            res.warnings.append(str(w.message))
    res.seconds = time.perf_counter() - t0
    return res


def _picklable(e: BaseException, text: str) -> BaseException:
    try:
        pickle.loads(pickle.dumps(e))
        return e
    except Exception:  # noqa: BLE001
        return BuildError(text)


def _worker_init() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)  # one core per sequence process (a fresh spawned process: safe)


def complete_store(job: Job) -> ShardStore | None:
    """The job's store when it exists and is complete, else None."""
    try:
        return ShardStore(job.store) if job.store.exists() else None
    except ShardError:
        return None


def run_build(
    jobs: Sequence[Job],
    out: str | Path,
    *,
    workers: int = 1,
    overwrite: bool = False,
    depth_model: str | Path | None = None,
    label_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
    summary: bool = True,
    leakage_reference: Sequence[RawUse] = (),
    allow_leakage: bool = False,
) -> list[SequenceResult]:
    """Build ``jobs`` into ``out`` (see the module docstring); one result per job, in job order.

    The summary's title and the datasets' own columns (keys of ``SequenceResult.info``) come from the
    jobs' datasets. Before anything is written, the split-leakage guard (:func:`check_build_leakage`)
    checks the jobs against the stores in ``out`` and ``leakage_reference`` (the manifest's split
    ranges): ``LeakageError`` unless ``allow_leakage`` (then a ``LeakageWarning``).
    """
    check_build_leakage(jobs, out, reference=leakage_reference, allow=allow_leakage)
    dsets = [get_dataset(d) for d in dict.fromkeys(j.dataset for j in jobs)]
    title = " + ".join(d.title for d in dsets) or "build"
    columns = list(dict.fromkeys(c for d in dsets for c in d.summary_columns))
    out = Path(out)
    with root_lock(out):  # one writer per SHARDS root (selfodom_data.shards.lock); readers never wait
        out.mkdir(parents=True, exist_ok=True)
        write_split_ranges(out, leakage_reference)  # the trainer's guard reads the manifest's ranges here
        rebuild_index(out)  # repairs an index left stale by a crash between store rename and index write
        results: dict[int, SequenceResult] = {}
        todo: list[int] = []
        for i, j in enumerate(jobs):
            st = None if overwrite else complete_store(j)
            if st is not None:
                results[i] = get_dataset(j.dataset).describe_store(j, st)
                results[i].status = "skipped"
                results[i].warnings.insert(0, "already complete (use --overwrite to rebuild)")
            else:
                todo.append(i)
        workers = max(1, min(int(workers), len(todo) or 1))
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        with ProgressHub(enabled=progress, unit="frame", processes=workers > 1, context=ctx) as hub:
            if workers == 1:
                for i in todo:
                    results[i] = run_job(jobs[i], hub.reporter(jobs[i].sequence))
            else:
                from concurrent.futures import ProcessPoolExecutor

                threads = threads_per_worker(workers, usable_cpus())
                log.info("%d worker processes, %d pipeline thread(s) each", workers, threads)
                with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as ex:
                    futs = {
                        i: ex.submit(run_job, jobs[i], hub.reporter(jobs[i].sequence), threads) for i in todo
                    }
                    for i, fut in futs.items():
                        results[i] = fut.result()
        rebuild_index(out)  # parallel commits may race on index.json; the final scan is authoritative
        ordered = [results[i] for i in range(len(jobs))]
        if depth_model is not None:
            label_results(
                ordered, depth_model, overwrite=overwrite, progress=progress, **(label_kwargs or {})
            )
        cols = [*COMMON_COLUMNS, *columns, *TAIL_COLUMNS]
        notes = [x for r in ordered for x in r.notes()]
        if summary:
            print_summary([r.row() for r in ordered], cols, title=f"{title} -> {out}", notes=notes)
        else:
            for n in notes:
                log.info(n)
        failed = [r for r in ordered if r.status == "failed"]
        if len(failed) == 1:
            raise failed[0].exception or BuildError(f"sequence {failed[0].sequence}: {failed[0].error}")
        if failed:
            raise BuildError(
                f"{len(failed)} of {len(ordered)} sequences failed: "
                + "; ".join(f"{r.sequence}: {r.error}" for r in failed)
            )
        return ordered


def planned_use(job: Job) -> RawUse | None:
    """The raw frames a build job will read, before it runs (:meth:`Job.planned_use`; None: unknown)."""
    return job.planned_use()


def check_build_leakage(
    jobs: Sequence[Job],
    out: str | Path,
    *,
    reference: Sequence[RawUse] = (),
    allow: bool = False,
    test_splits: Sequence[str] = TEST_SPLITS,
) -> list[Overlap]:
    """The split-leakage guard of a build, after planning and before anything is written.

    Sides: the jobs (planned ranges; a complete store that the build will skip counts with its real
    frames), the complete stores already under ``out`` that the build keeps, and the ``reference`` (the
    manifest's ranges, ``Manifest.split_ranges()``). Only overlaps that involve a job of this build count:
    a training job inside a test range, or a test job covering a kept training store. Raises
    ``LeakageError`` (one line, both names) unless ``allow``; returns the overlaps (warned when allowed).
    """
    out = Path(out)
    jobs_uses: list[RawUse] = []
    built: set[tuple[str, str]] = set()
    for j in jobs:
        built.add((j.dataset, j.sequence))
        st = None if j.overwrite else complete_store(j)
        u = store_use(st) if st is not None else planned_use(j)
        if u is not None:
            jobs_uses.append(u)
    kept: list[RawUse] = []
    if (out / INDEX_NAME).exists():
        for e in read_index(out):
            if (e.dataset, e.sequence) in built:
                continue
            try:
                u = store_use(ShardStore(out / e.path))
            except ShardError:
                continue
            if u is not None:
                kept.append(u)
    ref_test = [r for r in reference if r.split in test_splits]
    train_jobs = [u for u in jobs_uses if trains(u.split, None, test_splits)]
    test_jobs = [u for u in jobs_uses if u.split in test_splits]
    kept_train = [u for u in kept if trains(u.split, None, test_splits)]
    kept_test = [u for u in kept if u.split in test_splits]
    overlaps = find_overlaps(train_jobs, test_jobs + kept_test + ref_test) + find_overlaps(
        kept_train, test_jobs
    )
    return enforce(overlaps, allow)


def label_results(
    results: Sequence[SequenceResult],
    depth_model: str | Path,
    *,
    overwrite: bool,
    progress: bool,
    **label_kwargs: Any,
) -> None:
    """The label pass of a build: label every built or kept store (``selfodom_data.labels.label_store``);
    a failed label run marks the sequence failed and leaves the store intact."""
    from selfodom_data.labels import label_store

    for r in results:
        if r.status == "failed":
            continue
        try:
            lr = label_store(r.path, depth_model, overwrite=overwrite, progress=progress, **label_kwargs)
            r.labels = "kept" if lr.skipped else "labelled"
        except Exception as e:  # noqa: BLE001 - a failed label run leaves the built store intact
            r.status, r.error = "failed", f"labels: {e}"
            r.exception = BuildError(r.error)


def format_summary(
    results: Sequence[SequenceResult], columns: Sequence[tuple[str, str]] = (), title: str = "build"
) -> str:
    """The summary table (and notes) as plain text (for logs and tests)."""
    return render_summary(
        [r.row() for r in results],
        [*COMMON_COLUMNS, *columns, *TAIL_COLUMNS],
        title=title,
        notes=[x for r in results for x in r.notes()],
    )
