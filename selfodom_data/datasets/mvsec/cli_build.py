"""``selfodom-data build mvsec ROOT --out SHARDS``: thin wrapper over :mod:`.build`."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path

import typer

from selfodom_data.commands.build_options import BuildRun, build_command
from selfodom_data.commands.label import build_reported


class PoseSource(StrEnum):
    pose = "pose"
    odometry = "odometry"


class LidarSource(StrEnum):
    depth = "depth"
    scans = "scans"


class ImuSource(StrEnum):
    davis = "davis"
    visensor = "visensor"


class Camera(StrEnum):
    davis = "davis"
    visensor = "visensor"


class Clock(StrEnum):
    auto = "auto"
    image = "image"
    depth = "depth"


@build_command("mvsec")
def build_mvsec_cmd(
    root: Path = typer.Argument(
        ...,
        help="Folder with <seq>_data.hdf5, <seq>_gt.hdf5 and the calibration "
        "(camchain-imucam-<scene>.yaml or <scene>_calib.zip).",
    ),
    out: Path = typer.Option(..., "--out", "-o", help="Shard root (SHARDS/mvsec/<seq>.zarr + index.json)."),
    sequence: list[str] = typer.Option(
        None,
        "--sequence",
        "-s",
        help="Sequence, e.g. outdoor_night3 (repeatable; default: every manifest sequence present).",
    ),
    width: int = typer.Option(None, help="Output width in pixels (default: manifest, 346)."),
    height: int = typer.Option(None, help="Output height in pixels (default: manifest, 260)."),
    calib: Path = typer.Option(None, help="Calibration yaml or <scene>_calib.zip (default: found in ROOT)."),
    camera: Camera = typer.Option(
        Camera.davis,
        "--camera",
        help="davis: left DAVIS 346x260 (events camera frames); visensor: left VI-Sensor 752x480 grey 20 Hz "
        "(default output 376x240, its 200 Hz IMU and lidar_depth from velodyne/scans).",
    ),
    clock: Clock = typer.Option(
        Clock.auto,
        "--clock",
        help="Frame clock. depth: one frame per 20 Hz GT depth tick (nearest image within 25 ms); image: one "
        "frame per camera image at its own stamp, depth moved to it through the GT pose; auto: image when "
        "the images are slower than 0.9x the depth rate (DAVIS at night) or for the VI-Sensor.",
    ),
    pose_source: PoseSource = typer.Option(
        PoseSource.pose, "--pose-source", help="davis/left/pose (Cartographer) or odometry (LOAM)."
    ),
    lidar_source: LidarSource = typer.Option(
        None,
        "--lidar-source",
        help="lidar_depth from depth_image_rect or velodyne/scans (default: depth for davis, scans for "
        "visensor).",
    ),
    imu: ImuSource = typer.Option(
        None, "--imu", help="davis/left/imu (1 kHz) or visensor/imu (200 Hz) (default: the camera's own)."
    ),
    all_frames: bool = typer.Option(False, "--all-frames", help="Do not trim to the manifest frame range."),
    *,
    run: BuildRun,
) -> None:
    """Build windowed zarr shards from MVSEC HDF5 files (rectified DAVIS-left or VI-Sensor-left grey,
    lidar depth at the frame time, IMU, poses)."""
    from selfodom_data.build import BuildError
    from selfodom_data.datasets.mvsec.build import build_mvsec
    from selfodom_data.datasets.mvsec.reader import MvsecError
    from selfodom_data.shards import ShardError

    with build_reported((MvsecError, BuildError, ShardError, FileExistsError, ValueError)):
        build_mvsec(
            root,
            out,
            sequences=sequence or None,
            width=width,
            height=height,
            calib=calib,
            camera=camera.value,
            clock=clock.value,
            pose_source=pose_source.value,
            imu=imu.value if imu else None,
            lidar=None
            if lidar_source is None
            else "depth_rect"
            if lidar_source == LidarSource.depth
            else "scans",
            frames="all" if all_frames else "manifest",
            **run.kwargs(),
        )
