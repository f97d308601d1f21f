"""``selfodom-data synth euroc OUT``: synthetic EuRoC sequences (ASL folders) with exact truth."""

from __future__ import annotations

from pathlib import Path

import typer

from selfodom_data.cli import fail, synth_app


@synth_app.command("euroc")
def synth_euroc_cmd(
    out: Path = typer.Argument(..., help="Output root (the ROOT of `selfodom-data build euroc`)."),
    sequence: list[str] = typer.Option(
        None,
        "--sequence",
        "-s",
        help="Sequence name(s) (repeatable; default: MH_01_easy and V1_03_difficult).",
    ),
    frames: int = typer.Option(20, "--frames", min=2, help="Stereo frames (20 Hz) per sequence."),
    scale: float = typer.Option(
        1.0, "--scale", min=0.1, max=1.0, help="Camera size factor (1: EuRoC's 752x480; 0.5: 376x240)."
    ),
    camera_model: str = typer.Option("radtan", "--camera-model", help="radtan (EuRoC) or equidistant."),
    seed: int = typer.Option(0, help="World seed of the first sequence (sequence i uses seed + i)."),
    progress: bool = typer.Option(True, "--progress/--no-progress"),
) -> None:
    """Render synthetic EuRoC sequences (stereo 20 Hz, IMU 200 Hz, ground truth) and synth_truth/<seq>.npz."""
    from selfodom_data.datasets.euroc.synth import write_euroc

    try:
        paths = write_euroc(
            out,
            sequence or ["MH_01_easy", "V1_03_difficult"],
            n_frames=frames,
            seed=seed,
            scale=scale,
            camera_model=camera_model,
            progress=progress,
        )
    except (ValueError, OSError) as e:
        fail(str(e))
    for p in paths:
        typer.echo(str(p))
