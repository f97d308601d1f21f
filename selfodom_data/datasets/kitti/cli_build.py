"""``selfodom-data build kitti RAW_ROOT --out SHARDS``: thin wrapper over :mod:`.build`."""

from __future__ import annotations

from pathlib import Path

import typer

from selfodom_data.cli import fail
from selfodom_data.commands.build_options import BuildRun, build_command
from selfodom_data.commands.label import build_reported


@build_command("kitti")
def build_kitti_cmd(
    raw_root: Path = typer.Argument(..., help="KITTI raw root: <date>/<date>_drive_NNNN_sync/ folders."),
    out: Path = typer.Option(..., "--out", "-o", help="Shard root (SHARDS/kitti/<seq>.zarr + index.json)."),
    sequence: list[str] = typer.Option(
        None, "--sequence", "-s", help="Odometry sequence id(s) of the manifest, e.g. 09 (repeatable)."
    ),
    drive: list[str] = typer.Option(
        None,
        "--drive",
        "-d",
        help="Any raw drive, e.g. 2011_09_26_drive_0052 (repeatable): its "
        "manifest entry (kitti.drives) gives split and frames, else all "
        "frames, split --split or 'unassigned'.",
    ),
    split: str = typer.Option(
        None,
        "--split",
        help="Split of the --drive stores (train, test or any name); recorded in the store and index.json.",
    ),
    width: int = typer.Option(None, help="Output width in pixels (default: manifest, 832)."),
    height: int = typer.Option(None, help="Output height in pixels (default: manifest, 256)."),
    window: int = typer.Option(None, help="Window length n in frames (default: manifest, 5)."),
    imu_samples: int = typer.Option(
        None, help="IMU samples per frame interval m, endpoints included (default: manifest, 11)."
    ),
    odometry_poses: Path = typer.Option(
        None,
        help="Folder with the official odometry poses/XX.txt (cam0) used as ground truth instead of OXTS.",
    ),
    *,
    run: BuildRun,
) -> None:
    """Build windowed zarr shards from KITTI raw drives (images, LIDAR depth, IMU, poses)."""
    from selfodom_data.build import BuildError
    from selfodom_data.datasets.kitti.build import build_kitti
    from selfodom_data.datasets.kitti.calibration import KittiInputError
    from selfodom_data.shards import ShardError

    if split is not None and not drive:
        fail("--split applies to --drive stores; the manifest sets the split of odometry sequences")
    hint = None if sequence or drive else (lambda: _drive_hint(raw_root))
    with build_reported((KittiInputError, BuildError, ShardError, FileExistsError), hint):
        build_kitti(
            raw_root,
            out,
            sequences=sequence or None,
            drives=drive or None,
            split=split,
            width=width,
            height=height,
            window=window,
            imu_samples=imu_samples,
            odometry_poses=odometry_poses,
            **run.kwargs(),
        )


def _drive_hint(raw_root: Path) -> str:
    """For a build of the manifest's sequences that failed: the raw drives here that could be built."""
    from selfodom_data.datasets.kitti.reader import complete_drives

    names = complete_drives(raw_root)
    if not names:
        return ""
    return (
        f" (raw drives here with calibration and images: {', '.join(names)}; "
        f"build one with --drive {names[-1]})"
    )
