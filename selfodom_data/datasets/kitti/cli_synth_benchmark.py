"""``selfodom-data synth benchmark OUT``: the science benchmark's train, dev and report drives."""

from __future__ import annotations

from pathlib import Path

import typer

from selfodom_data.cli import fail, synth_app


@synth_app.command("benchmark")
def synth_benchmark(
    out: Path = typer.Argument(
        ..., help="Output root (KITTI raw layout, synth_truth/, benchmark_manifest.yaml)."
    ),
    width: int = typer.Option(416, "--width", help="Rendered width (2x the benchmark's 208x64 shards)."),
    height: int = typer.Option(128, "--height", help="Rendered height."),
    quick: bool = typer.Option(False, "--quick", help="Tiny sets (plumbing only: proves nothing)."),
    imu_noise: str = typer.Option("mems", "--imu-noise", help="IMU noise model: mems | none."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Varied-speed, turning synthetic drives in three disjoint sets: train, dev (choose settings here) and
    report (the numbers you publish; never choose on it). See docs/science.md."""
    from selfodom_data.synth.benchmark import write_benchmark
    from selfodom_data.synth.kitti import SynthKittiError

    try:
        s = write_benchmark(
            out, width=width, height=height, quick=quick, imu_noise=imu_noise, progress=progress
        )
    except (SynthKittiError, ValueError) as e:
        fail(str(e))
    med = s["speed_median_by_set"]
    typer.echo(
        "median speed (m/s): "
        + ", ".join(f"{k} {v:.2f}" for k, v in med.items())
        + f"; report vs train {s['report_speed_shift']:+.0%}"
    )
    typer.echo(f"splits in {out / 'benchmark_manifest.yaml'}, drive statistics in {out / 'benchmark.json'}")
