"""EuRoC (ASL folders) -> one shard store per sequence (grey, C = 1). Details and choices: ``docs/euroc.md``.

The dataset half of a build (the runner owns the writer, its threads and the commit):

- frames: every cam0 image inside the ground-truth span at its own stamp (20 Hz; the image clock), with
  its cam1 partner of the same stamp when the depth comes from stereo (dropped without one, counted);
- camera: cam0 undistorted and rectified with the stereo rectification of the pair (``--depth stereo``:
  ``x_rect = R1 x_cam0``, :mod:`selfodom_data.stereo`) or only undistorted (``--depth none``: the cam0
  intrinsics), straight onto the output grid; pose, ``T_cam_imu``, intrinsics and depth all refer to
  that stored camera;
- ``lidar_depth``: the metric reference. ``stereo``: OpenCV SGBM on the rectified pair at the full
  752x480, kept where confident (left-right check, disparity >= 4 px), carried to the output grid as
  sparse depth; ``none``: empty (label with a metric depth model and ``--eps-mode none``);
- ``imu``: ``imu0`` (200 Hz) resampled to ``m`` samples per frame interval; ``T_cam_imu`` from the
  ``sensor.yaml`` ``T_BS`` of cam0 and imu0;
- ``pose``: ``state_groundtruth_estimate0`` interpolated at the frame times, moved to the stored camera
  and re-based on the first frame; windows by time (no image step above 1.5 x the median period).

The store records its raw source (``raw_source`` = ``euroc/<sequence>``, ``raw_unit`` = ``s``) and its
metric reference (``depth_reference``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data.build import Job, SequenceResult, run_build
from selfodom_data.clocks import median_rate_hz
from selfodom_data.datasets.base import SequencePlan
from selfodom_data.frame_table import image_clock_table
from selfodom_data.geometry import inside_span, inverse, resize_sparse_depth, scale_intrinsics
from selfodom_data.manifest import Manifest, load_manifest
from selfodom_data.shards import ShardStore
from selfodom_data.shards.leakage import RawUse
from selfodom_data.undistort import distortion_model, rectify_image, undistort_rectify_maps

from .facts import DATASET
from .reader import CAMERAS, GT, IMU, MAV, SYNTH_MARKER, EurocError, EurocSequence, find_sequences

DEPTHS = ("stereo", "none")
STEREO_TEXT = (
    "stereo: OpenCV SGBM (8-path HH, 5 px blocks) on the rectified cam0/cam1 pair at full resolution, kept "
    "where the left-right check agrees within 1 px and the disparity is >= 4 px; z = f B / d"
)


@dataclass(frozen=True, kw_only=True)
class EurocJob(Job):
    """Everything one worker needs to build one EuRoC sequence (picklable)."""

    dataset: str = DATASET
    root: str  # the sequence folder (holds mav0/)
    width: int
    height: int
    depth: str = "stereo"
    window: int = 5
    stride: int = 1
    imu_samples: int = 11
    synthetic: bool = False
    config: dict[str, Any] = field(default_factory=dict)  # the manifest's section of this dataset

    @property
    def raw_source(self) -> str:
        return f"{'synthetic' if self.synthetic else DATASET}/{self.sequence}"

    def planned_use(self) -> RawUse | None:
        """The whole recording (frame times; unknown until read)."""
        label = f"{self.dataset}/{self.sequence} (to be built at {self.store})"
        return RawUse(label, self.split, self.raw_source, 0.0, math.inf, "s", planned=True)


def _info(
    depth: str, rate: float | None, no_pair: int, no_pose: int, px: float, imu_bad: int
) -> dict[str, Any]:
    return {
        "depth": depth,
        "frame_rate_hz": round(rate, 2) if rate else "",
        "dropped_no_pair": no_pair,
        "dropped_no_pose": no_pose,
        "depth_px_median": px,
        "imu_invalid": imu_bad,
    }


def open_sequence(job: EurocJob) -> SequencePlan:
    """Plan one store; raises :class:`EurocError` on bad input (nothing written)."""
    from selfodom_data.stereo import stereo_depth, stereo_rectification

    cfg = job.config
    stereo = job.depth == "stereo"
    seq = EurocSequence.open(job.root, CAMERAS if stereo else CAMERAS[:1])
    W, H = job.width, job.height
    c0 = seq.cameras["cam0"]
    w0, h0 = c0.require("resolution")
    t0 = seq.image_t["cam0"]
    gt_csv = Path(job.root) / MAV / GT / "data.csv"
    if stereo:
        c1 = seq.cameras["cam1"]
        T_rl = c1.require("T_cam_imu") @ inverse(c0.require("T_cam_imu"))
        rect = stereo_rectification(c0, c1, T_rl)
        R_store, K_native = rect.R_left, rect.K
        pair = {int(round(t * 1e9)): j for j, t in enumerate(seq.image_t["cam1"])}
        j1 = np.array([pair.get(int(round(t * 1e9)), -1) for t in t0], dtype=np.int64)
    else:
        R_store, K_native = np.eye(3), c0.K
        j1 = np.zeros(len(t0), dtype=np.int64)
    has_pair = j1 >= 0
    has_pose = inside_span(seq.gt_t, t0)
    keep = has_pair & has_pose
    idx = np.flatnonzero(keep)
    if len(idx) < 2:
        raise EurocError(
            f"{gt_csv}: {len(idx)} cam0 image(s) inside the ground-truth span with a cam1 partner "
            f"(images {t0[0]:.3f}..{t0[-1]:.3f} s, ground truth {seq.gt_t[0]:.3f}..{seq.gt_t[-1]:.3f} s)"
        )
    t_f = t0[idx]
    K_out = scale_intrinsics(K_native, W / w0, H / h0)
    T_store_c0 = np.eye(4)
    T_store_c0[:3, :3] = R_store
    T_ci = T_store_c0 @ c0.require("T_cam_imu")
    imu_gap = float(cfg["imu_max_gap_periods"]) / float(cfg["imu_rate_hz"])
    table, gap = image_clock_table(
        t_f,
        idx,
        K=K_out,
        T_cam_imu=T_ci,
        imu_t=seq.imu_t,
        imu=seq.imu,
        imu_samples=job.imu_samples,
        imu_max_gap=imu_gap,
        window=job.window,
        stride=job.stride,
        gap_periods=float(cfg["window_gap_periods"]),
        gt_t=seq.gt_t,
        T_world_body=seq.T_world_imu,
    )
    out_maps = undistort_rectify_maps(c0, R_store, K_out, W, H)
    n = len(idx)
    source = "synthetic" if seq.synthetic else DATASET
    attrs = {
        "source": source,
        "split": job.split,
        "camera": "cam0 (rectified stereo left)" if stereo else "cam0 (undistorted)",
        "imu_source": f"{IMU}/data.csv",
        "timestamp_source": "cam0/data.csv",
        "pose_source": f"{GT}/data.csv",
        "window_length": job.window,
        "window_stride": job.stride,
        "raw_source": f"{source}/{job.sequence}",
        "raw_unit": "s",
        "clock": "image",
        "lidar_source": "stereo_sgbm" if stereo else "none",
        "depth_reference": STEREO_TEXT
        if stereo
        else "none: no metric reference (label with a metric depth model and --eps-mode none)",
        "rectification": (
            f"cv2 {distortion_model(c0)} undistortion; "
            + ("stereo-rectified with cam1 (x_rect = R1 x_cam0)" if stereo else "no rotation (R = I)")
            + "; pose, T_cam_imu, intrinsics and lidar_depth in the stored camera frame"
        ),
        "T_store_cam0": T_store_c0,
        "source_size": [int(w0), int(h0)],
        "stereo_baseline_m": rect.baseline_m if stereo else None,
        "frame_rate_hz": median_rate_hz(t_f),
        "window_max_gap_s": gap,
        "imu_max_gap_s": imu_gap,
        "imu_columns": ["ax", "ay", "az", "wx", "wy", "wz"],
        "candidates": int(len(t0)),
        "dropped_no_pair": int((~has_pair).sum()),
        "dropped_no_pose": int((has_pair & ~has_pose).sum()),
        "timestamp_clock": "seconds (EuRoC nanosecond stamps / 1e9)",
    }

    def read_frame(k: int) -> tuple[np.ndarray, np.ndarray | None]:
        i = int(idx[k])
        return seq.image("cam0", i), seq.image("cam1", int(j1[i])) if stereo else None

    def make_frame(k: int, raw: tuple[np.ndarray, np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
        left, right = raw
        image = rectify_image(left, *out_maps)[..., None]
        if right is None:
            return image, np.zeros((H, W), dtype=np.float32)
        return image, resize_sparse_depth(stereo_depth(rect, left, right), (H, W))

    info = _info(
        job.depth, median_rate_hz(t_f), int((~has_pair).sum()), int((has_pair & ~has_pose).sum()), 0.0, 0
    )
    info["imu_invalid"] = int((~table["imu_valid"]).sum())
    notes: list[str] = []
    if not stereo:
        notes.append(
            "no metric reference (--depth none): label with a metric depth model and --eps-mode none"
        )

    def finish(depth_px: np.ndarray) -> dict[str, Any]:
        med = float(np.median(depth_px)) if len(depth_px) else 0.0
        info["depth_px_median"] = med
        if stereo and not depth_px.any():
            raise EurocError(
                f"{sensor_csv(job.root, 'cam1')}: stereo matching kept no pixel in any of the {n} frames "
                "(check the cam0/cam1 calibration: T_BS of both sensor.yaml)"
            )
        return {"depth_pixels_median": med, "warnings": list(notes)}

    return SequencePlan(
        n_frames=n,
        height=H,
        width=W,
        channels=1,
        imu_samples=job.imu_samples,
        attrs=attrs,
        table=table,
        read_frame=read_frame,
        make_frame=make_frame,
        finish=finish,
        info=info,
        warnings=notes,
    )


def sensor_csv(root: str | Path, sensor: str) -> Path:
    return Path(root) / MAV / sensor / "data.csv"


def describe_store(job: EurocJob, store: ShardStore) -> SequenceResult:
    """The summary row of an already complete store."""
    a = store.attrs
    r = SequenceResult(
        DATASET,
        job.sequence,
        a.get("split", job.split),
        frames=store.n_frames,
        windows=int(store.array("window_start").shape[0]),
        path=str(store.path),
        info=_info(
            "stereo" if a.get("lidar_source") == "stereo_sgbm" else "none",
            a.get("frame_rate_hz"),
            int(a.get("dropped_no_pair", 0)),
            int(a.get("dropped_no_pose", 0)),
            float(a.get("depth_pixels_median", 0.0)),
            0,
        ),
    )
    if (a.get("width"), a.get("height")) != (job.width, job.height):
        r.warnings.append(
            f"existing store is {a.get('width')}x{a.get('height')}, requested {job.width}x{job.height}"
        )
    return r


def plan_jobs(
    root: str | Path,
    out: str | Path,
    sequences: Sequence[str] | None = None,
    *,
    width: int | None = None,
    height: int | None = None,
    depth: str = "stereo",
    split: str | None = None,
    overwrite: bool = False,
    manifest: Manifest | None = None,
) -> list[EurocJob]:
    """One job per sequence folder under ``root`` (or ``root`` itself), or only ``sequences``. The split:
    ``split``, else the manifest's (``unassigned`` for names it does not list)."""
    mf = manifest or load_manifest()
    if depth not in DEPTHS:
        raise ValueError(f"depth must be one of {DEPTHS}, got {depth!r}")
    found = find_sequences(root)
    if sequences:
        missing = [s for s in sequences if s not in found]
        if missing:
            raise EurocError(
                f"{Path(root) / missing[0] / MAV}: sequence {missing[0]} not found "
                f"(present: {', '.join(found) or 'none'})"
            )
        names = list(dict.fromkeys(sequences))
    else:
        names = list(found)
        if not names:
            raise EurocError(f"{root}: no EuRoC sequence (a folder with mav0/) found")
    ow, oh = mf.output_size(DATASET)
    W, H = int(width or ow), int(height or oh)
    if W < 8 or H < 8:
        raise ValueError(f"output size {W}x{H} too small")
    d = mf.defaults()
    return [
        EurocJob(
            sequence=s,
            split=split or mf.split_of(DATASET, s),
            out=str(out),
            overwrite=overwrite,
            root=str(found[s]),
            width=W,
            height=H,
            depth=depth,
            window=d["window_length"],
            stride=d["window_stride"],
            imu_samples=d["imu_samples_per_interval"],
            synthetic=(found[s] / MAV / SYNTH_MARKER).is_file(),
            config=mf.section(DATASET),
        )
        for s in names
    ]


def build_euroc(
    root: str | Path,
    out: str | Path,
    sequences: Sequence[str] | None = None,
    *,
    width: int | None = None,
    height: int | None = None,
    depth: str = "stereo",
    split: str | None = None,
    depth_model: str | Path | None = None,
    overwrite: bool = False,
    workers: int = 1,
    progress: bool = True,
    summary: bool = True,
    label_kwargs: dict[str, Any] | None = None,
    manifest: Manifest | None = None,
    allow_leakage: bool = False,
) -> list[SequenceResult]:
    """Build one store per EuRoC sequence under ``out`` (``SHARDS/euroc/<seq>.zarr``); see the module
    docstring. ``depth_model``: label each built store afterwards (``label_kwargs``). The split-leakage
    guard refuses training stores of a test recording (``allow_leakage``: warn)."""
    mf = manifest or load_manifest()
    jobs = plan_jobs(
        root,
        out,
        sequences,
        width=width,
        height=height,
        depth=depth,
        split=split,
        overwrite=overwrite,
        manifest=mf,
    )
    return run_build(
        jobs,
        out,
        workers=workers,
        overwrite=overwrite,
        depth_model=depth_model,
        label_kwargs=label_kwargs,
        progress=progress,
        summary=summary,
        leakage_reference=mf.split_ranges(),
        allow_leakage=allow_leakage,
    )
