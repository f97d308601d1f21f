"""KITTI raw -> one windowed zarr shard store per sequence (``selfodom-data build kitti``).

Pipeline per sequence (one process each with ``workers > 1``): open and check the drive
(:mod:`selfodom_data.kitti`), keep the frames in the manifest range that have every sensor, then per frame
decode the PNG and the velodyne scan, project the scan at the source resolution
(:func:`~selfodom_data.projection.project_to_depth`, KITTI/monodepth2 pixel convention), resize the image
(``cv2.INTER_AREA``) and the depth (:func:`~selfodom_data.projection.resize_sparse_depth`) to the output
size, and write 64-frame blocks through :class:`~selfodom_data.shards.ShardWriter`. Then the whole arrays:
timestamps, K, poses, IMU resampled by time (:func:`~selfodom_data.imu_sync.resample_imu`), windows; then
``commit()`` renames the store into place and rewrites ``index.json``. See ``docs/kitti.md``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data import manifest
from selfodom_data.calibration import KittiInputError
from selfodom_data.imu_sync import resample_imu
from selfodom_data.kitti import (
    DriveNotFoundError,
    ImageError,
    PoseFileError,
    find_drives,
    normalize_drive_name,
    open_drive,
    read_image,
    read_odometry_poses,
    read_velodyne,
)
from selfodom_data.poses import odometry_to_cam2, oxts_to_camera_poses
from selfodom_data.progress import NullReporter, ProgressHub, print_summary
from selfodom_data.projection import one_based_to_centre, project_to_resized_depth, scale_intrinsics
from selfodom_data.shards import (
    FRAMES_PER_SHARD,
    ShardStore,
    ShardWriter,
    compute_window_starts,
    read_index,
    rebuild_index,
    store_path,
)

DATASET = "kitti"
READ_AHEAD = 4  # frames decoded ahead of the main thread
#: Largest gap (s) between IMU samples inside an interval before it is marked invalid, per IMU source.
MAX_GAP = {"oxts_extract_100hz": 0.05, "oxts_sync_10hz": 0.25}
INTRINSICS_CONVENTION = ("pixel-centre: 0-based pixel (r, c) has its centre at (u, v) = (c, r); "
                         "K = scale_intrinsics(P_rect_02[:, :3] with cx-1, cy-1, sx, sy)")
DEPTH_CONVENTION = ("camera z of image_02 (m), 0 = no return; velodyne -> P_rect_02 R_rect_00 T_velo_cam "
                    "at source resolution, column floor(u+0.5)-1 (monodepth2), nearest wins; carried to the "
                    "output by c' = floor((c+0.5) out/in), nearest wins")


class BuildError(RuntimeError):
    """One or more sequences failed; the message lists each (sequence: reason) on one line."""


@dataclass(frozen=True)
class SequenceJob:
    """Everything one worker needs to build one sequence (picklable)."""

    raw_root: str
    out: str
    sequence: str
    drive: str
    split: str
    start: int | None
    end: int | None
    width: int
    height: int
    window: int
    stride: int
    imu_samples: int
    odometry_pose_file: str | None = None
    overwrite: bool = False
    imu_max_gap: float | None = None
    notes: tuple[str, ...] = ()


@dataclass
class SequenceResult:
    """Outcome of one sequence: ``status`` is ``built``, ``skipped`` (already complete) or ``failed``."""

    sequence: str
    drive: str
    split: str
    status: str = "failed"
    frames: int = 0
    windows: int = 0
    imu_source: str = ""
    timestamp_source: str = ""
    pose_source: str = ""
    lidar_points_median: float = 0.0
    imu_valid_fraction: float = 0.0
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    seconds: float = 0.0
    stages: dict[str, float] = field(default_factory=dict)
    path: str = ""
    labels: str = ""
    exception: BaseException | None = field(default=None, repr=False)

    def row(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("exception")
        d["fps"] = self.frames / self.seconds if self.seconds > 0 and self.status == "built" else ""
        d["n_notes"] = len(self.warnings) + (1 if self.error else 0)
        return d

    def notes(self) -> list[str]:
        """Error (if any) and warnings, one line each, prefixed by the sequence id."""
        lines = ([f"ERROR {self.error}"] if self.error else []) + self.warnings
        return [f"{self.sequence}: {x}" for x in lines]


SUMMARY_COLUMNS = [("sequence", "sequence"), ("split", "split"), ("status", "status"), ("frames", "frames"),
                   ("windows", "windows"), ("imu_source", "IMU source"), ("pose_source", "pose"),
                   ("lidar_points_median", "lidar px/frame"), ("fps", "frames/s"), ("labels", "labels"),
                   ("n_notes", "notes")]


# ------------------------------------------------------------------------------------------ planning
def plan_jobs(raw_root: str | Path, out: str | Path, *, sequences: Sequence[str] | None = None,
              drives: Sequence[str] | None = None, width: int | None = None, height: int | None = None,
              window: int | None = None, stride: int | None = None, imu_samples: int | None = None,
              odometry_poses: str | Path | None = None, overwrite: bool = False,
              imu_max_gap: float | None = None) -> list[SequenceJob]:
    """Select what to build (see ``docs/kitti.md``): the manifest sequences and synthetic drives found
    under RAW_ROOT when nothing is selected; else ``sequences`` (manifest ids) and ``drives`` (any raw
    drive, all frames, split ``unassigned`` unless it is a manifest synthetic drive)."""
    root = Path(raw_root)
    found = {d.name for d in find_drives(root)}  # raises when RAW_ROOT has no drive
    dflt = manifest.defaults()
    ow, oh = manifest.kitti_output_size()
    common = dict(raw_root=str(root), out=str(out), width=int(width or ow), height=int(height or oh),
                  window=int(window or dflt["window_length"]), stride=int(stride or dflt["window_stride"]),
                  imu_samples=int(imu_samples or dflt["imu_samples_per_interval"]), overwrite=overwrite,
                  imu_max_gap=imu_max_gap)
    seqs = manifest.kitti_sequences()
    synth = manifest.kitti_synthetic_drives()
    pose_dir = Path(odometry_poses) if odometry_poses else None
    if pose_dir is not None and not pose_dir.is_dir():
        raise PoseFileError(f"{pose_dir}: odometry poses folder not found")

    def seq_job(sid: str) -> SequenceJob:
        ks = seqs[sid]
        pf = str(pose_dir / f"{sid}.txt") if pose_dir is not None else None
        return SequenceJob(sequence=sid, drive=ks.drive, split=ks.split, start=ks.start, end=ks.end,
                           odometry_pose_file=pf, **common)

    def drive_job(name: str) -> SequenceJob:
        notes = ("--odometry-poses ignored: a --drive is not an odometry sequence; pose from OXTS",) \
            if pose_dir is not None else ()
        return SequenceJob(sequence=name, drive=name, split=synth.get(name, "unassigned"), start=None,
                           end=None, notes=notes, **common)

    jobs: list[SequenceJob] = []
    if not sequences and not drives:
        jobs = [seq_job(s) for s, ks in seqs.items() if ks.split != "excluded" and ks.drive in found]
        jobs += [drive_job(d) for d in synth if d in found]
        if not jobs:
            raise DriveNotFoundError(
                f"{root}: no manifest sequence or synthetic drive found (drives here: "
                f"{', '.join(sorted(found))}); pick one with --drive")
    for s in sequences or []:
        sid = f"{int(s):02d}" if str(s).isdigit() else str(s)
        if sid not in seqs:
            raise DriveNotFoundError(f"sequence {s!r}: not a KITTI odometry sequence of the manifest "
                                     f"({', '.join(seqs)})")
        ks = seqs[sid]
        if ks.split == "excluded":
            raise DriveNotFoundError(f"sequence {sid}: excluded in data_manifest.yaml "
                                     f"({ks.drive}: raw drive not public)")
        if ks.drive not in found:
            raise DriveNotFoundError(f"{root / ks.date / (ks.drive + '_sync')}: raw drive of sequence {sid} "
                                     f"not found")
        jobs.append(seq_job(sid))
    for d in drives or []:
        name = normalize_drive_name(d)
        if name not in found:
            raise DriveNotFoundError(f"{root / name[:10] / (name + '_sync')}: raw drive not found")
        jobs.append(drive_job(name))
    seen: set[str] = set()
    return [j for j in jobs if not (j.sequence in seen or seen.add(j.sequence))]


# -------------------------------------------------------------------------------------- one sequence
class _Stages:
    def __init__(self) -> None:
        self.t: dict[str, float] = {"read_decode": 0.0, "projection": 0.0, "resize": 0.0, "write": 0.0,
                                    "setup": 0.0, "imu_pose": 0.0}

    def add(self, name: str, t0: float) -> float:
        now = time.perf_counter()
        self.t[name] += now - t0
        return now


def build_sequence(job: SequenceJob, reporter: Any = None) -> SequenceResult:
    """Build (or skip) one sequence store. Never raises for bad input: the result carries the error."""
    res = SequenceResult(sequence=job.sequence, drive=job.drive, split=job.split, warnings=list(job.notes))
    t_start = time.perf_counter()
    try:
        # (ShardWriter writes with zarr's own codec pipeline even when zarrs is enabled: identical bytes)
        _build(job, res, reporter or NullReporter())
        res.status = "built"
    except Exception as e:  # noqa: BLE001 - reported per sequence, re-raised by build_kitti
        res.status, res.error = "failed", str(e).splitlines()[0] if str(e) else type(e).__name__
        try:
            import pickle

            pickle.dumps(e)
            res.exception = e
        except Exception:  # noqa: BLE001
            res.exception = RuntimeError(res.error)
    res.seconds = time.perf_counter() - t_start
    return res


def _build(job: SequenceJob, res: SequenceResult, reporter: Any) -> None:
    import cv2

    st = _Stages()
    t0 = time.perf_counter()
    drive = open_drive(job.raw_root, job.drive)
    frames, warnings = drive.select_frames(job.start, job.end)
    res.warnings += warnings
    calib = drive.calib
    n = len(frames)
    W, H = job.width, job.height

    # frame clock, IMU and poses first: cheap, and they fail fast on bad input before any pixel work
    ts = drive.timestamps[frames]
    res.timestamp_source = drive.timestamp_source
    imu_t_all, imu_all, imu_source, w = drive.imu_series()
    res.warnings += w
    max_gap = job.imu_max_gap if job.imu_max_gap is not None else MAX_GAP[imu_source]
    imu, imu_t, imu_valid = resample_imu(imu_t_all, imu_all, ts, job.imu_samples, max_gap)
    if n > 1 and not imu_valid.all():
        res.warnings.append(f"{int((~imu_valid).sum())} of {n - 1} IMU intervals invalid "
                            f"(outside the IMU span or a gap > {max_gap} s)")
    T_cam_imu = calib.T_cam2_imu
    if job.odometry_pose_file:
        Tw0 = read_odometry_poses(job.odometry_pose_file)
        idx = frames - int(job.start or 0)
        if idx.max() >= len(Tw0):
            raise PoseFileError(f"{job.odometry_pose_file}: {len(Tw0)} poses, but raw frame "
                                f"{int(frames.max())} needs line {int(idx.max()) + 1}")
        pose, pose_source = odometry_to_cam2(Tw0[idx], calib.P_rect_02), "odometry_poses"
    else:
        pose, pose_source = oxts_to_camera_poses(drive.oxts_rows(frames), T_cam_imu), "oxts"
    res.pose_source, res.imu_source = pose_source, imu_source
    windows = compute_window_starts(frames, job.window, job.stride)
    t0 = st.add("imu_pose", t0)

    first = read_image(drive.image_files[int(frames[0])])
    Hs, Ws = first.shape[:2]
    if (Ws, Hs) != calib.image_size_02:
        res.warnings.append(f"{drive.image_files[int(frames[0])]}: image is {Ws}x{Hs} but S_rect_02 says "
                            f"{calib.image_size_02[0]}x{calib.image_size_02[1]}; using the image size")
    sx, sy = W / Ws, H / Hs
    K = scale_intrinsics(one_based_to_centre(calib.K(2)), sx, sy)
    P_velo = calib.P_rect_02 @ calib.T_rect0_velo  # (3,4) velodyne -> image_02 pixels (monodepth2 P_velo2im)
    attrs = {
        "dataset": DATASET, "sequence": job.sequence, "source": f"{job.drive}_sync", "split": job.split,
        "camera": drive.camera, "height": H, "width": W, "imu_source": imu_source,
        "timestamp_source": drive.timestamp_source, "pose_source": pose_source,
        "window_length": job.window, "window_stride": job.stride, "imu_samples_per_interval": job.imu_samples,
        "raw_drive": job.drive, "frame_range": [int(frames[0]), int(frames[-1])],
        "manifest_range": [job.start, job.end], "source_size": [int(Ws), int(Hs)],
        "K_source": calib.K(2), "T_cam2_cam0": calib.T_camN_cam0(2), "P_rect_02": calib.P_rect_02,
        "intrinsics_convention": INTRINSICS_CONVENTION,
        "depth_convention": DEPTH_CONVENTION, "imu_max_gap_s": max_gap,
        "imu_columns": ["ax", "ay", "az", "wx", "wy", "wz"],
        "timestamp_clock": "POSIX seconds (local time as UTC)",
    }
    t0 = st.add("setup", t0)
    reporter.start(n, desc=f"kitti {job.sequence}")
    counts = np.zeros(n, dtype=np.int64)

    def read_frame(k: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Decode image and scan of stored frame k (cv2/numpy release the GIL: runs in a reader thread)."""
        t = time.perf_counter()
        f = int(frames[k])
        img = first if k == 0 else read_image(drive.image_files[f])
        if img.shape[:2] != (Hs, Ws):
            raise ImageError(f"{drive.image_files[f]}: image is {img.shape[1]}x{img.shape[0]}, the "
                             f"drive's first frame is {Ws}x{Hs}")
        return img, read_velodyne(drive.velo_files[f]), time.perf_counter() - t

    def write_block(b0: int, img_blk: np.ndarray, dep_blk: np.ndarray) -> float:
        t = time.perf_counter()
        wr.write_frames(b0, image=img_blk, lidar_depth=dep_blk)
        return time.perf_counter() - t

    # Three stages overlap: a reader thread decodes the next frames, the main thread projects and
    # resizes, a writer thread compresses the previous 64-frame block. Blocks are written in order
    # and their content does not depend on timing, so the bytes are the same as a serial build.
    # The executors sit inside the ShardWriter block: on an error they finish before it cleans up.
    with ShardWriter(job.out, DATASET, job.sequence, n_frames=n, height=H, width=W, channels=3,
                     imu_samples=job.imu_samples, attrs=attrs, overwrite=job.overwrite) as wr, \
            ThreadPoolExecutor(1, thread_name_prefix="kitti-read") as reader, \
            ThreadPoolExecutor(1, thread_name_prefix="kitti-write") as writer:
        reads: dict[int, Future] = {}
        pending: Future | None = None
        for b0 in range(0, n, FRAMES_PER_SHARD):
            b1 = min(n, b0 + FRAMES_PER_SHARD)
            img_blk = np.zeros((b1 - b0, H, W, 3), dtype=np.uint8)
            dep_blk = np.zeros((b1 - b0, H, W), dtype=np.float32)
            for k in range(b0, b1):
                for j in range(k, min(n, k + READ_AHEAD)):
                    if j not in reads:
                        reads[j] = reader.submit(read_frame, j)
                img, pts, dt = reads.pop(k).result()
                st.t["read_decode"] += dt
                t0 = time.perf_counter()
                # == resize_sparse_depth(project_to_depth(pts, P_velo, Hs, Ws), W, H), one scatter
                dep_blk[k - b0] = project_to_resized_depth(pts, P_velo, Hs, Ws, H, W)
                counts[k] = int(np.count_nonzero(dep_blk[k - b0]))
                t0 = st.add("projection", t0)
                img_blk[k - b0] = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
                st.add("resize", t0)
                reporter.update(1)
            if pending is not None:
                st.t["write"] += pending.result()
            pending = writer.submit(write_block, b0, img_blk, dep_blk)
        if pending is not None:
            st.t["write"] += pending.result()
        t0 = time.perf_counter()
        wr.write("timestamp", ts)
        wr.write("frame_index", frames)
        wr.write("intrinsics", K)
        wr.write("pose", pose)
        wr.write("imu", imu)
        wr.write("imu_timestamp", imu_t)
        wr.write("imu_valid", imu_valid)
        wr.write("T_cam_imu", T_cam_imu)
        wr.write("window_start", windows)
        res.lidar_points_median = float(np.median(counts)) if n else 0.0
        wr.set_attrs(warnings=list(res.warnings), lidar_pixels_median=res.lidar_points_median)
        final = wr.commit()
        st.add("write", t0)
    reporter.close(f"{n} frames")
    res.frames, res.windows, res.path = n, int(len(windows)), str(final)
    res.imu_valid_fraction = float(imu_valid.mean()) if len(imu_valid) else 1.0
    res.stages = st.t


def _skipped(job: SequenceJob) -> SequenceResult:
    s = ShardStore(store_path(job.out, DATASET, job.sequence))
    a = s.attrs
    res = SequenceResult(sequence=job.sequence, drive=job.drive, split=a.get("split", job.split),
                         status="skipped", frames=s.n_frames, windows=int(s.array("window_start").shape[0]),
                         imu_source=a.get("imu_source", ""), timestamp_source=a.get("timestamp_source", ""),
                         pose_source=a.get("pose_source", ""),
                         lidar_points_median=float(a.get("lidar_pixels_median", 0.0)), path=str(s.path))
    res.warnings.append("already complete (use --overwrite to rebuild)")
    want = {"width": job.width, "height": job.height, "window_length": job.window,
            "imu_samples_per_interval": job.imu_samples}
    diff = [f"{k} {a.get(k)} != {v}" for k, v in want.items() if a.get(k) != v]
    if diff:
        res.warnings.append(f"existing store differs from the requested options ({', '.join(diff)})")
    return res


# ------------------------------------------------------------------------------------------ the build
def build_kitti(raw_root: str | Path, out: str | Path, *, sequences: Sequence[str] | None = None,
                drives: Sequence[str] | None = None, width: int | None = None, height: int | None = None,
                window: int | None = None, stride: int | None = None, imu_samples: int | None = None,
                odometry_poses: str | Path | None = None, workers: int = 1, overwrite: bool = False,
                depth_model: str | Path | None = None, label_batch_size: int = 8,
                imu_max_gap: float | None = None, progress: bool = True,
                summary: bool = True, label_kwargs: dict[str, Any] | None = None) -> list[SequenceResult]:
    """Build KITTI shard stores under ``out`` (``SHARDS/kitti/<sequence>.zarr`` + ``index.json``).

    Sequences already complete in ``index.json`` are skipped unless ``overwrite``. ``workers`` > 1 builds
    that many sequences at once, one process each. With ``depth_model`` (a TorchScript depth model) each
    built store is labelled afterwards (``selfodom_data.labels.label_store``, with ``label_kwargs`` such as
    ``eps_mode``, ``min_points``, ``device``, ``output``). Prints a summary table
    (``summary``), then raises the sequence's error (one failure) or :class:`BuildError` (several).
    """
    jobs = plan_jobs(raw_root, out, sequences=sequences, drives=drives, width=width, height=height,
                     window=window, stride=stride, imu_samples=imu_samples, odometry_poses=odometry_poses,
                     overwrite=overwrite, imu_max_gap=imu_max_gap)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rebuild_index(out)  # repairs an index left stale by a crash between store rename and index write
    done = {e.sequence for e in read_index(out) if e.dataset == DATASET}
    results: dict[str, SequenceResult] = {}
    todo = []
    for j in jobs:
        if j.sequence in done and not overwrite:
            results[j.sequence] = _skipped(j)
        else:
            todo.append(j)
    workers = max(1, min(int(workers), len(todo) or 1))
    import multiprocessing as mp

    # spawn, not fork: a forked child deadlocks in OpenCV once the parent has used cv2's thread pool
    ctx = mp.get_context("spawn")
    with ProgressHub(enabled=progress, unit="frame", processes=workers > 1, context=ctx) as hub:
        if workers == 1:
            for j in todo:
                results[j.sequence] = build_sequence(j, hub.reporter(j.sequence))
        else:
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as ex:
                futs = {j.sequence: ex.submit(build_sequence, j, hub.reporter(j.sequence)) for j in todo}
                for sid, fut in futs.items():
                    results[sid] = fut.result()
    rebuild_index(out)  # parallel commits may race on index.json; the final scan is authoritative
    ordered = [results[j.sequence] for j in jobs]
    if depth_model is not None:
        _label(ordered, depth_model, label_batch_size, overwrite, progress, label_kwargs or {})
    if summary:
        print_summary([r.row() for r in ordered], SUMMARY_COLUMNS, title=f"KITTI build -> {out}",
                      notes=[x for r in ordered for x in r.notes()])
    failed = [r for r in ordered if r.status == "failed"]
    if len(failed) == 1:
        raise failed[0].exception or BuildError(f"sequence {failed[0].sequence}: {failed[0].error}")
    if failed:
        raise BuildError(f"{len(failed)} of {len(ordered)} sequences failed: "
                         + "; ".join(f"{r.sequence}: {r.error}" for r in failed))
    return ordered


def _worker_init() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)  # one core per sequence process (a fresh spawned process: safe)


def _label(results: list[SequenceResult], depth_model: str | Path, batch_size: int, overwrite: bool,
           progress: bool, label_kwargs: dict[str, Any]) -> None:
    from selfodom_data.labels import label_store

    for r in results:
        if r.status == "failed":
            continue
        try:
            lr = label_store(r.path, depth_model, batch_size=batch_size, overwrite=overwrite,
                             progress=progress, **label_kwargs)
            r.labels = "kept" if getattr(lr, "skipped", False) else "labelled"
        except Exception as e:  # noqa: BLE001 - a failed label run leaves the built store intact
            r.status, r.error = "failed", f"labels: {e}"
            r.exception = e if isinstance(e, KittiInputError | BuildError) else BuildError(r.error)
