"""``selfodom-data build euroc ROOT --out SHARDS``: thin wrapper over :mod:`.build`."""

from __future__ import annotations

from enum import StrEnum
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


class Depth(StrEnum):
    stereo = "stereo"
    none = "none"


@build_app.command("euroc")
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
    depth_model: Path = typer.Option(
        None, "--depth-model", help=MODEL_HELP + " Labels every store after building."
    ),
    label_batch_size: int = typer.Option(8, help="Batch size of the labelling pass."),
    label_eps_mode: EpsMode = typer.Option(EpsMode.frame, help="Labelling: " + EPS_HELP),
    label_min_points: int = typer.Option(200, help="Labelling: fewer depth pixels -> sequence median."),
    label_device: Device = typer.Option(Device.cpu, help="Labelling device."),
    label_output: Output | None = typer.Option(None, help="Labelling: " + OUTPUT_HELP),
    workers: int = typer.Option(1, help="Sequences built at once, one process each."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Rebuild sequences that are already complete."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show progress bars."),
    allow_leakage: bool = ALLOW_LEAKAGE_OPTION,
    manifest: Path = MANIFEST_OPTION,
) -> None:
    """Build windowed zarr shards from EuRoC MAV folders (rectified cam0 grey, stereo depth, IMU, poses)."""
    from selfodom_data.build import BuildError
    from selfodom_data.datasets.euroc.build import build_euroc
    from selfodom_data.datasets.euroc.reader import EurocError
    from selfodom_data.shards import ShardError

    mf = manifest_or_fail(manifest)
    with build_reported((EurocError, BuildError, ShardError, FileExistsError, ValueError)):
        build_euroc(
            root,
            out,
            sequences=sequence or None,
            width=width,
            height=height,
            depth=depth.value,
            split=split,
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
