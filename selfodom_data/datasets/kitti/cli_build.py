"""``selfodom-data build kitti RAW_ROOT --out SHARDS``: thin wrapper over :mod:`.build`."""

from __future__ import annotations

from pathlib import Path

import typer

from selfodom_data.cli import build_app, fail
from selfodom_data.commands import MANIFEST_OPTION, label_kwargs, manifest_or_fail
from selfodom_data.commands.label import (
    ALLOW_LEAKAGE_OPTION,
    EPS_HELP,
    MODEL_HELP,
    OUTPUT_HELP,
    Device,
    EpsMode,
    Output,
    build_reported,
)


@build_app.command("kitti")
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
    workers: int = typer.Option(1, help="Sequences built at once, one process each."),
    overwrite: bool = typer.Option(False, help="Rebuild sequences that are already complete."),
    depth_model: Path = typer.Option(
        None, "--depth-model", help=MODEL_HELP + " Labels every store after building."
    ),
    label_batch_size: int = typer.Option(8, help="Batch size of the labelling pass."),
    label_eps_mode: EpsMode = typer.Option(EpsMode.frame, help="Labelling: " + EPS_HELP),
    label_min_points: int = typer.Option(200, help="Labelling: fewer LIDAR pixels -> sequence median."),
    label_device: Device = typer.Option(Device.cpu, help="Labelling device."),
    label_output: Output | None = typer.Option(None, help="Labelling: " + OUTPUT_HELP),
    progress: bool = typer.Option(True, help="Show progress bars."),
    allow_leakage: bool = ALLOW_LEAKAGE_OPTION,
    manifest: Path = MANIFEST_OPTION,
) -> None:
    """Build windowed zarr shards from KITTI raw drives (images, LIDAR depth, IMU, poses)."""
    from selfodom_data.build import BuildError
    from selfodom_data.datasets.kitti.build import build_kitti
    from selfodom_data.datasets.kitti.calibration import KittiInputError
    from selfodom_data.shards import ShardError

    if split is not None and not drive:
        fail("--split applies to --drive stores; the manifest sets the split of odometry sequences")
    mf = manifest_or_fail(manifest)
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
            workers=workers,
            overwrite=overwrite,
            depth_model=depth_model,
            progress=progress,
            label_kwargs=label_kwargs(
                label_batch_size, label_eps_mode, label_min_points, label_device, label_output
            ),
            manifest=mf,
            allow_leakage=allow_leakage,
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
