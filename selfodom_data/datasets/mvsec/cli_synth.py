"""``selfodom-data synth mvsec OUT``: synthetic MVSEC HDF5 + calibration with known truth."""

from __future__ import annotations

from pathlib import Path

import typer

from selfodom_data.cli import fail, synth_app


@synth_app.command("mvsec")
def synth_mvsec_cmd(
    out: Path = typer.Argument(..., help="Output folder (the ROOT of `selfodom-data build mvsec`)."),
    sequence: list[str] = typer.Option(
        None, "--sequence", "-s", help="Sequence name(s) (repeatable; default: outdoor_day1)."
    ),
    n_frames: int = typer.Option(40, "--n-frames", min=3, help="GT depth frames (20 Hz) per sequence."),
    night: bool = typer.Option(
        False,
        "--night",
        help="Night rendering (low exposure, strong noise, saturated lamps) for every sequence.",
    ),
    seed: int = typer.Option(0, help="World seed of the first sequence (sequence i uses seed + i)."),
    calib_zip: bool = typer.Option(False, "--calib-zip", help="Write <scene>_calib.zip instead of the yaml."),
    scan_layout: str = typer.Option("xyzi", help="velodyne/scans rows: xyzi or interleaved (point_step 32)."),
    image_rate: float = typer.Option(
        None,
        "--image-rate",
        min=1.0,
        help="DAVIS image rate in Hz (default: the real rate, 45 by day, 10.5 at night).",
    ),
    visensor: bool = typer.Option(
        True,
        "--visensor/--no-visensor",
        help="Render the VI-Sensor-left images (752x480, 20 Hz; slowest part).",
    ),
    progress: bool = typer.Option(True, "--progress/--no-progress"),
) -> None:
    """Render synthetic MVSEC sequences in the released layout (and synth_truth/<seq>.npz)."""
    from selfodom_data.synth.mvsec import write_mvsec

    try:
        paths = write_mvsec(
            out,
            sequence or ["outdoor_day1"],
            n_frames=n_frames,
            night=night,
            seed=seed,
            calib="zip" if calib_zip else "yaml",
            scan_layout=scan_layout,
            visensor=visensor,
            image_rate_hz=image_rate,
            progress=progress,
        )
    except (ValueError, OSError) as e:
        fail(str(e))
    for p in paths:
        typer.echo(str(p))
