"""``selfodom-data build rosbag BAG... --config rig.yaml --out SHARDS``: thin wrapper over :mod:`.build`."""

from __future__ import annotations

from pathlib import Path

import typer

from selfodom_data.commands.build_options import BuildRun, build_command
from selfodom_data.commands.label import build_reported


@build_command("rosbag", unit="Bags", depth_pixels="depth")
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
    *,
    run: BuildRun,
) -> None:
    """Build windowed zarr shards from your own recordings (undistorted grey camera, LIDAR depth, IMU,
    ground-truth poses when the bag has them)."""
    from selfodom_data.build import BuildError
    from selfodom_data.datasets.rosbag.build import build_rosbag
    from selfodom_data.datasets.rosbag.rig import RosbagError
    from selfodom_data.shards import ShardError

    with build_reported((RosbagError, BuildError, ShardError, FileExistsError, ValueError)):
        build_rosbag(
            bags,
            out,
            rig=config,
            sequences=sequence or None,
            split=split,
            width=width,
            height=height,
            **run.kwargs(),
        )
