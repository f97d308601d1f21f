"""``selfodom-data synth rosbag OUT``: a synthetic recording as ROS1 and mcap bags with exact truth."""

from __future__ import annotations

from pathlib import Path

import typer

from selfodom_data.cli import fail, synth_app


@synth_app.command("rosbag")
def synth_rosbag_cmd(
    out: Path = typer.Argument(
        ..., help="Output folder (bags, camchain-imucam.yaml, rig.yaml, synth_truth/)."
    ),
    name: str = typer.Option(
        "synth", "--name", help="Recording name: <name>.bag, mcap/<name>/, db3/<name>/."
    ),
    frames: int = typer.Option(20, "--frames", min=2, help="Camera frames (20 Hz)."),
    scale: float = typer.Option(0.5, "--scale", min=0.1, max=1.0, help="Camera size factor of 752x480."),
    camera_model: str = typer.Option("radtan", "--camera-model", help="radtan or equidistant (Kalibr)."),
    formats: list[str] = typer.Option(["ros1", "mcap"], "--format", help="ros1, mcap, db3 (repeatable)."),
    compressed: bool = typer.Option(False, "--compressed", help="sensor_msgs/CompressedImage (png) images."),
    ground_truth: str = typer.Option("pose", "--ground-truth", help="pose, odometry, tf or none."),
    lidar: bool = typer.Option(True, "--lidar/--no-lidar", help="A 32-beam LIDAR at 10 Hz."),
    seed: int = typer.Option(0, help="World seed."),
) -> None:
    """Render a synthetic recording (camera 20 Hz, IMU 200 Hz, LIDAR 10 Hz, ground truth) as ROS bags."""
    from selfodom_data.datasets.rosbag.synth import write_rosbag

    try:
        paths = write_rosbag(
            out,
            name,
            n_frames=frames,
            seed=seed,
            scale=scale,
            camera_model=camera_model,
            formats=tuple(formats),
            compressed=compressed,
            gt=ground_truth,
            lidar=lidar,
        )
    except (ValueError, OSError) as e:
        fail(str(e))
    for p in paths:
        typer.echo(str(p))
    typer.echo(str(out / "rig.yaml"))
