"""``selfodom-eval``: KITTI odometry metric, ATE, depth metrics, and PoseNet trajectory prediction.

Thin: options in, a call into ``selfodom_model.evaluate`` out; heavy imports inside the commands. Result
tables go to stdout; messages through ``logging`` (stderr; ``selfodom-eval --verbose|--quiet COMMAND``).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import NoReturn

import typer

from .cli_log import configure_logging

app = typer.Typer(
    help="SelfOdom evaluation: KITTI odometry devkit metric, ATE, depth metrics, prediction.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)
logger = logging.getLogger(__name__)


@app.callback()
def _options(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Also show debug messages."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Only warnings and errors (and the tables)."),
) -> None:
    """SelfOdom evaluation: KITTI odometry devkit metric, ATE, depth metrics, prediction."""
    configure_logging(verbose, quiet)


def fail(msg: str, code: int = 1) -> NoReturn:
    """One-line error and exit (same behaviour as ``selfodom_data.cli.fail``, without importing the data
    CLI, whose command modules may load readers that ``selfodom_model`` must not import)."""
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def _split_list(values: list[str] | None) -> list[str] | None:
    if not values:
        return None
    out = [v for item in values for v in item.replace(",", " ").split()]
    return out or None


def _show_table(header: list[str], rows: list[list[str]], title: str) -> str:
    """The result table on the terminal (rich), then as Markdown on stdout; returns the Markdown."""
    from selfodom_model.evaluate import tables

    tables.print_table(header, rows, title=title)
    md = tables.markdown_table(header, rows)
    typer.echo(md)
    return md


def _errors() -> tuple[type[Exception], ...]:
    from selfodom_data.shards import ShardError
    from selfodom_model.evaluate.depth import DepthInputError
    from selfodom_model.evaluate.trajectory_io import TrajectoryFormatError

    return (TrajectoryFormatError, DepthInputError, ShardError, ValueError, FileNotFoundError)


@app.command("kitti-odom", context_settings={"allow_extra_args": True})
def kitti_odom(
    ctx: typer.Context,
    pred_dir: Path = typer.Argument(..., help="folder with <sequence>.txt (KITTI format, 12 numbers/line)"),
    gt_dir: Path = typer.Argument(..., help="folder with the ground truth <sequence>.txt (e.g. poses/)"),
    sequences: list[str] = typer.Option(
        None, "--sequences", "-s", help="--sequences 09 10, -s 09 -s 10 or -s 09,10 (default: all)"
    ),
    align: str = typer.Option("none", help="none (devkit, headline) | scale | 7dof (diagnostics)"),
    json_file: Path = typer.Option(None, "--json", help="write all numbers to this JSON file"),
    plot_dir: Path = typer.Option(None, "--plot-dir", help="write x-z trajectory and error-vs-length PNGs"),
    markdown: Path = typer.Option(None, "--markdown", help="also write the table as Markdown to this file"),
) -> None:
    """KITTI odometry devkit metric (t_rel %, r_rel deg/100m over 100..800 m segments), ATE, RPE."""
    from selfodom_model.evaluate import runner, tables

    extra = [a for a in ctx.args if not a.startswith("-")]
    if len(extra) != len(ctx.args):
        fail(f"unexpected arguments {ctx.args}")
    if extra and not sequences:
        fail(f"unexpected arguments {extra} (sequence ids go after --sequences)")
    wanted = list(sequences or []) + extra or None
    try:
        results, avg = runner.kitti_odometry_from_dirs(pred_dir, gt_dir, _split_list(wanted), align)
    except _errors() as e:
        fail(str(e))
    doc = runner.kitti_odometry_json(results, avg, prediction=str(pred_dir), ground_truth=str(gt_dir))
    header, rows = tables.odometry_rows(doc["sequences"], avg)
    md = _show_table(header, rows, f"KITTI odometry (align: {align})")
    if markdown:
        markdown.parent.mkdir(parents=True, exist_ok=True)
        markdown.write_text(f"KITTI odometry, align: {align}\n\n" + md)
    if plot_dir:
        from selfodom_model.evaluate import plots

        for r in results:
            plots.plot_trajectory_xz(r, plot_dir / f"{r.name}_traj_xz.png")
            plots.plot_error_vs_length(r, plot_dir / f"{r.name}_err_vs_length.png")
        logger.info("plots written to %s", plot_dir)
    if json_file:
        runner.write_json(json_file, doc)
        logger.info("json written to %s", json_file)


@app.command("ate")
def ate(
    pred: Path = typer.Argument(..., help="estimate: KITTI (12 numbers/line) or TUM (t x y z qx qy qz qw)"),
    gt: Path = typer.Argument(..., help="ground truth, same formats"),
    align: str = typer.Option("none", help="none | se3 | sim3"),
    max_diff: float = typer.Option(0.01, help="max timestamp difference for association (s, TUM only)"),
    json_file: Path = typer.Option(None, "--json", help="write the numbers to this JSON file"),
) -> None:
    """Position RMSE after timestamp association (TUM) or index pairing (KITTI) and alignment."""
    from selfodom_model.evaluate import runner

    try:
        doc = runner.ate_from_files(pred, gt, align, max_diff)
    except _errors() as e:
        fail(str(e))
    header = ["align", "pairs", "ATE RMSE (m)", "mean", "median", "max", "scale"]
    rows = [
        [
            align,
            str(doc["pairs"]),
            f"{doc['ate_rmse']:.4f}",
            f"{doc['mean']:.4f}",
            f"{doc['median']:.4f}",
            f"{doc['max']:.4f}",
            f"{doc['scale']:.4f}",
        ]
    ]
    _show_table(header, rows, f"ATE ({doc['associated_by']} association)")
    if json_file:
        runner.write_json(json_file, doc)


@app.command("depth")
def depth(
    depth_model: Path = typer.Argument(
        ..., help="TorchScript model ((B,3,H,W) [0,1] -> depth (B,1,H,W) m), or a RUN folder / checkpoint .pt"
    ),
    shards: Path = typer.Argument(..., help="SHARDS root (with index.json)"),
    split: str = typer.Option("test", help="split to evaluate"),
    sequences: list[str] = typer.Option(None, "--sequences", "-s", help="restrict to these sequence ids"),
    eigen_crop: bool = typer.Option(True, "--eigen-crop/--no-eigen-crop", help="Garg/Eigen crop (fractions)"),
    batch_size: int = typer.Option(8, min=1),
    device: str = typer.Option("cpu"),
    json_file: Path = typer.Option(None, "--json"),
    png_dir: Path = typer.Option(None, "--png-dir", help="write colour-mapped depth PNGs for a few frames"),
    n_png: int = typer.Option(4, "--n-png", help="PNGs per sequence"),
    checkpoint: str | None = typer.Option(
        None,
        "--checkpoint",
        help="best | last: the DepthNet of which checkpoint of a RUN folder (default: best.pt where present)",
    ),
) -> None:
    """Abs Rel, Sq Rel, RMSE, RMSE log, δ<1.25^k against lidar_depth: metric and median-scaled; ε μ/σ."""
    from selfodom_model.evaluate import runner, tables
    from selfodom_model.evaluate.depth_model import evaluate_depth_model

    try:
        doc = evaluate_depth_model(
            depth_model,
            shards,
            split=split,
            sequences=_split_list(sequences),
            eigen_crop=eigen_crop,
            batch_size=batch_size,
            device=device,
            png_dir=png_dir,
            n_png=n_png,
            checkpoint=checkpoint,
        )
    except _errors() as e:
        fail(str(e))
    if doc["checkpoint"] != str(depth_model) or doc["checkpoint_note"]:
        note = f" ({doc['checkpoint_note']})" if doc["checkpoint_note"] else ""
        typer.echo(f"checkpoint: {doc['checkpoint']}{note}")
    ov = doc["overall"]
    header, rows = tables.depth_rows({"metric (none)": ov["metric"], "median": ov["median_scaled"]})
    crop = "on" if eigen_crop else "off"
    _show_table(header, rows, f"depth, split {split}, {ov['images']} images, eigen crop {crop}")
    eps = ov["eps"]
    if eps["mu"] is not None:
        typer.echo(
            f"ε = median(lidar)/median(pred): μ {eps['mu']:.4f}, σ {eps['sigma']:.4f}, median "
            f"{eps['median']:.4f}, std/median {eps['std_over_median']:.4f}"
        )
    if ov["skipped_no_gt"]:
        logger.warning("%s frames without valid LIDAR pixels were skipped", ov["skipped_no_gt"])
    if json_file:
        runner.write_json(json_file, doc)


@app.command("predict")
def predict(
    run_or_checkpoint: Path = typer.Argument(..., help="run folder or checkpoint .pt"),
    shards: Path = typer.Argument(..., help="SHARDS root"),
    split: str = typer.Option("test"),
    out: Path = typer.Option(..., "--out", help="PRED_DIR for <seq>.txt, <seq>.tum, gt/, cam0/"),
    sequences: list[str] = typer.Option(None, "--sequences", "-s"),
    policy: str = typer.Option(
        "once",
        help="once: each interval predicted by one window (tiling, the default) | mean | first | center",
    ),
    stride: int = typer.Option(1, min=1, help="window stride (frames)"),
    batch_size: int = typer.Option(8, min=1),
    device: str = typer.Option("cpu"),
    checkpoint: str | None = typer.Option(
        None,
        "--checkpoint",
        help="best | last: which checkpoint of a RUN folder (default: best.pt where present, else last.pt)",
    ),
) -> None:
    """Run PoseNet over sliding windows of every sequence and write KITTI and TUM trajectories."""
    from selfodom_model.evaluate.predict import run_predict
    from selfodom_model.runtime.weights import CheckpointError

    errors: tuple[type[Exception], ...] = (*_errors(), CheckpointError)
    try:
        summary = run_predict(
            run_or_checkpoint,
            shards,
            out,
            split=split,
            sequences=_split_list(sequences),
            stride=stride,
            batch_size=batch_size,
            device=device,
            policy=policy,
            checkpoint=checkpoint,
        )
    except errors as e:
        fail(str(e))
    note = f" ({summary['checkpoint_note']})" if summary["checkpoint_note"] else ""
    typer.echo(f"checkpoint: {summary['checkpoint']}{note}")
    for name, s in summary["sequences"].items():
        typer.echo(f"{name}: {s['frames']} frames, {s['windows']} windows -> {s['files']['kitti']}")


if __name__ == "__main__":  # pragma: no cover
    app()
