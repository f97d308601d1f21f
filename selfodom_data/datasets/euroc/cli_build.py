"""``selfodom-data build euroc ROOT --out SHARDS``: thin wrapper over :mod:`.build`."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path

import typer

from selfodom_data.commands.build_options import BuildRun, build_command
from selfodom_data.commands.label import build_reported


class Depth(StrEnum):
    stereo = "stereo"
    none = "none"


@build_command("euroc", depth_pixels="depth")
def build_euroc_cmd(
    root: Path = typer.Argument(..., help="EuRoC root: <seq>/mav0/ folders (or one sequence folder)."),
    out: Path = typer.Option(..., "--out", "-o", help="Shard root (SHARDS/euroc/<seq>.zarr + index.json)."),
    sequence: list[str] = typer.Option(
        None, "--sequence", "-s", help="Sequence, e.g. MH_01_easy (repeatable; default: every one in ROOT)."
    ),
    width: int = typer.Option(None, help="Output width in pixels (default: manifest, 376)."),
    height: int = typer.Option(None, help="Output height in pixels (default: manifest, 240)."),
    depth: Depth = typer.Option(
        Depth.stereo,
        "--depth",
        help="Metric reference in lidar_depth: stereo (SGBM on the rectified cam0/cam1 pair, sparse where "
        "confident) or none (label with a metric depth model and --label-eps-mode none).",
    ),
    split: str = typer.Option(None, "--split", help="Split of every store (default: the manifest's)."),
    *,
    run: BuildRun,
) -> None:
    """Build windowed zarr shards from EuRoC MAV folders (rectified cam0 grey, stereo depth, IMU, poses)."""
    from selfodom_data.build import BuildError
    from selfodom_data.datasets.euroc.build import build_euroc
    from selfodom_data.datasets.euroc.reader import EurocError
    from selfodom_data.shards import ShardError

    with build_reported((EurocError, BuildError, ShardError, FileExistsError, ValueError)):
        build_euroc(
            root,
            out,
            sequences=sequence or None,
            width=width,
            height=height,
            depth=depth.value,
            split=split,
            **run.kwargs(),
        )
