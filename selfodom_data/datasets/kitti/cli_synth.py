"""``selfodom-data synth kitti OUT``: synthetic KITTI raw drives with exact ground truth."""

from __future__ import annotations

from pathlib import Path

import typer

from selfodom_data.cli import fail, synth_app


@synth_app.command("kitti")
def synth_kitti(
    out: Path = typer.Argument(..., help="Output root (gets 2011_09_26/ and synth_truth/)."),
    frames: int = typer.Option(40, "--frames", help="Camera frames per drive (10 Hz)."),
    width: int = typer.Option(1242, "--width", help="Rectified image width (P_rect/S_rect scaled to it)."),
    height: int = typer.Option(375, "--height", help="Rectified image height."),
    drives: int = typer.Option(2, "--drives", help="Number of drives: 2011_09_26_drive_9001, _9002, ..."),
    seed: int = typer.Option(0, "--seed", help="World / trajectory / jitter seed."),
    gap: bool = typer.Option(False, "--gap/--no-gap", help="Cut a 0.25 s hole into the 100 Hz extract OXTS."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace drives that already exist."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar (per frame)."),
    motion: str = typer.Option(
        "gentle",
        "--motion",
        help="gentle (near-constant speed) | wide | urban (speed changes, stops, corners).",
    ),
    imu_noise: str = typer.Option(
        "none", "--imu-noise", help="IMU readings: none (exact) | mems (noise, bias)."
    ),
) -> None:
    """Render synthetic drives in the exact KITTI raw layout (sync + extract OXTS) from an open3d world.

    A rerun with the same options skips the drives already written (and says so)."""
    from selfodom_data.synth.kitti import (
        SynthKittiError,
        drive_names,
        drives_already_written,
        synth_params,
        write_kitti_raw,
    )

    if drives < 1 or drives > 999:
        fail(f"--drives must be between 1 and 999, got {drives}")
    names = drive_names(drives)
    try:
        params = synth_params(frames, width, height, seed, gap, motion=motion, imu_noise=imu_noise)
        skipped = set() if overwrite else drives_already_written(out, names, params)
        paths = write_kitti_raw(
            out,
            drives=names,
            n_frames=frames,
            width=width,
            height=height,
            seed=seed,
            gap=gap,
            overwrite=overwrite,
            progress=progress,
            motion=motion,
            imu_noise=imu_noise,
        )
    except SynthKittiError as e:
        fail(str(e))
    for p in paths:
        drive = p.name[: -len("_sync")]
        truth = out / "synth_truth" / f"{drive}.npz"
        if drive in skipped:
            typer.echo(f"skipped {p}: already written with these options (--overwrite rewrites it)")
        else:
            typer.echo(f"wrote {p}  (truth: {truth})")
