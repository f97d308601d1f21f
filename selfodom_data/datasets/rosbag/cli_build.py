"""``selfodom-data build rosbag BAG... --config rig.yaml --out SHARDS``: thin wrapper over :mod:`.build`."""

from __future__ import annotations

from pathlib import Path

import typer

from selfodom_data.cli import build_app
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


@build_app.command("rosbag")
def build_rosbag_cmd(
    bags: list[Path] = typer.Argument(..., help="ROS1 .bag files, ROS2 bag folders, or .mcap / .db3 files."),
    config: Path = typer.Option(..., "--config", "-c", help="The rig file: topics, calibration, clock."),
    out: Path = typer.Option(..., "--out", "-o", help="Shard root (SHARDS/rosbag/<seq>.zarr + index.json)."),
    sequence: list[str] = typer.Option(
        None, "--sequence", "-s", help="Sequence id of each bag, in order (default: the bag's name)."
    ),
    split: str = typer.Option("train", "--split", help="Split of every store (train, test or any name)."),
    width: int = typer.Option(None, help="Output width in pixels (default: the rig file's, else 376)."),
    height: int = typer.Option(None, help="Output height in pixels (default: the rig file's, else 240)."),
    depth_model: Path = typer.Option(
        None, "--depth-model", help=MODEL_HELP + " Labels every store after building."
    ),
    label_batch_size: int = typer.Option(8, help="Batch size of the labelling pass."),
    label_eps_mode: EpsMode = typer.Option(EpsMode.frame, help="Labelling: " + EPS_HELP),
    label_min_points: int = typer.Option(200, help="Labelling: fewer depth pixels -> sequence median."),
    label_device: Device = typer.Option(Device.cpu, help="Labelling device."),
    label_output: Output | None = typer.Option(None, help="Labelling: " + OUTPUT_HELP),
    workers: int = typer.Option(1, help="Bags built at once, one process each."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Rebuild sequences that are already complete."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show progress bars."),
    allow_leakage: bool = ALLOW_LEAKAGE_OPTION,
    manifest: Path = MANIFEST_OPTION,
) -> None:
    """Build windowed zarr shards from your own recordings (undistorted grey camera, LIDAR depth, IMU,
    ground-truth poses when the bag has them)."""
    from selfodom_data.build import BuildError
    from selfodom_data.datasets.rosbag.build import build_rosbag
    from selfodom_data.datasets.rosbag.rig import RosbagError
    from selfodom_data.shards import ShardError

    mf = manifest_or_fail(manifest)
    with build_reported((RosbagError, BuildError, ShardError, FileExistsError, ValueError)):
        build_rosbag(
            bags,
            out,
            rig=config,
            sequences=sequence or None,
            split=split,
            width=width,
            height=height,
            depth_model=depth_model,
            overwrite=overwrite,
            workers=workers,
            progress=progress,
            label_kwargs=label_kwargs(
                label_batch_size, label_eps_mode, label_min_points, label_device, label_output
            ),
            manifest=mf,
            allow_leakage=allow_leakage,
        )
