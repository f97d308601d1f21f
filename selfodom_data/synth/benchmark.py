"""The science benchmark's synthetic drives: three disjoint sets (train, dev, report) that defeat shortcuts.

Every set is synthetic KITTI raw (``write_kitti_raw``) with :mod:`selfodom_data.synth.motion` profiles and the
``mems`` IMU noise of :mod:`selfodom_data.synth.imu_noise`; each set has its own generator seed and its own
drive numbers, so no drive, world or noise draw is shared between sets:

- **train** (``wide`` regime: plateaus of 2-14 m/s, acceleration and braking, a stop, curves and sharp
  corners): what the networks are trained on (the trainer's validation is the tail of each train drive);
- **dev** (``urban`` regime: 2-9 m/s, the same kinds of events): every setting and default is chosen here;
- **report** (``urban``, other seeds): the numbers in docs/science.md; never used to choose anything.

The report set's median speed must differ from the training median by at least
:data:`MIN_SPEED_SHIFT` (so that a constant-speed predictor at the training median is visibly wrong) while
staying inside the training range: :func:`write_benchmark` checks both and records every drive's statistics
in ``benchmark.json`` beside a user manifest (``benchmark_manifest.yaml``) that assigns the splits.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DriveSet",
    "BENCHMARK_SETS",
    "QUICK_SETS",
    "MIN_SPEED_SHIFT",
    "drive_set_names",
    "write_benchmark",
]

logger = logging.getLogger(__name__)

MIN_SPEED_SHIFT = 0.25  # |median(report) / median(train) - 1| at least this


@dataclass(frozen=True)
class DriveSet:
    """One set of benchmark drives (``split`` is also the shard split the manifest gives them)."""

    split: str
    regime: str
    numbers: tuple[int, ...]  # drive numbers: 2011_09_26_drive_<number>
    frames: int  # 10 Hz frames per drive
    seed: int  # generator seed of the set (worlds, trajectories, IMU noise)
    purpose: str


BENCHMARK_SETS: tuple[DriveSet, ...] = (
    DriveSet("train", "wide", tuple(range(9101, 9107)), 400, 101, "training"),
    DriveSet("dev", "urban", (9201, 9202), 400, 201, "choosing settings and defaults"),
    DriveSet("report", "urban", (9301, 9302), 500, 301, "the reported numbers; never used to choose"),
)
QUICK_SETS: tuple[DriveSet, ...] = (
    DriveSet("train", "wide", (9101, 9102), 48, 101, "training (quick: plumbing only)"),
    DriveSet("dev", "urban", (9201,), 40, 201, "choosing settings (quick)"),
    DriveSet("report", "urban", (9301,), 40, 301, "reported numbers (quick)"),
)


def drive_set_names(ds: DriveSet) -> list[str]:
    return [f"2011_09_26_drive_{n:04d}" for n in ds.numbers]


def _frame_speeds(truth_npz: Path) -> np.ndarray:
    """(N-1,) speed (m/s) between consecutive camera frames of a drive's truth file."""
    d = np.load(truth_npz)
    return np.linalg.norm(np.diff(d["T_world_cam2"][:, :3, 3], axis=0), axis=1) / np.diff(d["time"])


def _drive_stats(truth_npz: Path) -> dict[str, float]:
    d = np.load(truth_npz)
    T = d["T_world_cam2"]
    step = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)  # m per frame
    dt = np.diff(d["time"])
    v = step / dt
    R = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1))) / dt
    return {
        "frames": int(len(T)),
        "path_m": float(step.sum()),
        "speed_median": float(np.median(v)),
        "speed_min": float(v.min()),
        "speed_max": float(v.max()),
        "turn_rate_max_deg_s": float(ang.max()),
        "stopped_frames": int((v < 0.5).sum()),
    }


def write_benchmark(
    out: str | Path,
    *,
    width: int = 416,
    height: int = 128,
    quick: bool = False,
    imu_noise: str = "mems",
    sets: tuple[DriveSet, ...] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Write the benchmark drives under ``out`` (KITTI raw layout + synth_truth), ``benchmark_manifest.yaml``
    and ``benchmark.json``; returns the summary. Reruns skip drives already written with the same
    parameters. Raises ValueError when the report set's speed is not shifted as required (full sets)."""
    import yaml

    from selfodom_data.manifest import packaged_manifest_path
    from selfodom_data.synth.kitti import write_kitti_raw

    out = Path(out)
    chosen = sets or (QUICK_SETS if quick else BENCHMARK_SETS)
    drives: dict[str, dict[str, Any]] = {}
    for ds in chosen:
        names = drive_set_names(ds)
        write_kitti_raw(
            out,
            drives=names,
            n_frames=ds.frames,
            width=width,
            height=height,
            seed=ds.seed,
            motion=ds.regime,
            imu_noise=imu_noise,
            progress=progress,
        )
        for n in names:
            drives[n] = {"split": ds.split, **_drive_stats(out / "synth_truth" / f"{n}.npz")}
    truth = out / "synth_truth"
    med = {  # pooled over every frame pair of the set
        ds.split: float(
            np.median(np.concatenate([_frame_speeds(truth / f"{n}.npz") for n in drive_set_names(ds)]))
        )
        for ds in chosen
    }
    lo = min(d["speed_min"] for d in drives.values() if d["split"] == "train")
    hi = max(d["speed_max"] for d in drives.values() if d["split"] == "train")
    shift = med["report"] / med["train"] - 1.0 if "report" in med and "train" in med else float("nan")
    inside = all(
        lo - 1e-6 <= d["speed_median"] <= hi for d in drives.values() if d["split"] in ("dev", "report")
    )
    summary: dict[str, Any] = {
        "sets": [asdict(ds) for ds in chosen],
        "imu_noise": imu_noise,
        "image_size": [width, height],
        "speed_median_by_set": med,  # m/s, pooled over the frame pairs of each set
        "train_speed_range": [lo, hi],
        "report_speed_shift": shift,
        "drives": drives,
    }
    doc = yaml.safe_load(packaged_manifest_path().read_text())
    doc["kitti"]["drives"] = {n: {"split": d["split"]} for n, d in drives.items()}
    (out / "benchmark_manifest.yaml").write_text(
        "# the science benchmark's drives and their splits (selfodom_data.synth.benchmark)\n"
        + yaml.safe_dump(doc, sort_keys=False)
    )
    (out / "benchmark.json").write_text(json.dumps(summary, indent=1) + "\n")
    ok = abs(shift) >= MIN_SPEED_SHIFT and inside
    if not ok:
        msg = (
            f"{out}: the report set's median speed {med.get('report', float('nan')):.2f} m/s is "
            f"{shift:+.0%} from the training median {med.get('train', float('nan')):.2f} m/s "
            f"(need at least {MIN_SPEED_SHIFT:.0%}, inside the training range {lo:.1f}-{hi:.1f} m/s)"
        )
        if not quick and sets is None:
            raise ValueError(msg)
        logger.warning(msg)
    return summary
