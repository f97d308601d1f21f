"""``selfodom-train SHARDS``: train SelfOdom on shard stores. Thin: options in, ``train(cfg)`` out.

Config resolution: defaults <- YAML (``--config``, else the bundled pipeline that fits the shards, or
``RUN/config.yaml`` with ``--resume``) <- named flags <- ``key=value`` overrides. Multi-GPU/multi-node:
``torchrun --nproc_per_node N -m selfodom_model.train_cli SHARDS ...``. Messages go through ``logging``
(stderr; ``--verbose`` / ``--quiet``); the run summary is printed to stdout.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import NoReturn

import typer

from .cli_log import configure_logging

logger = logging.getLogger(__name__)

app = typer.Typer(
    help="Train SelfOdom (PoseNet + DepthNet) on selfodom shards: depth-pretrain, coarse, fine.",
    add_completion=False,
    pretty_exceptions_show_locals=False,
)


def _fail(msg: str, code: int = 1) -> NoReturn:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


@app.command()
def main(
    shards: Path = typer.Argument(..., help="SHARDS folder (with index.json)."),
    overrides: list[str] = typer.Argument(None, help="Config overrides key=value (e.g. epochs_coarse=30)."),
    config: Path | None = typer.Option(
        None, "--config", "-c", help="YAML config (default: the pipelines/ config that fits)."
    ),
    out: Path | None = typer.Option(None, "--out", "-o", help="Run folder (default runs/<date-time>)."),
    stage: str | None = typer.Option(None, "--stage", help="all | coarse | fine | depth-pretrain."),
    resume: bool = typer.Option(False, "--resume", help="Continue RUN/checkpoints/last.pt (needs --out)."),
    imagenet_weights: str | None = typer.Option(
        None, "--imagenet-weights", help="auto (torch.hub cache, downloaded once) | PATH | none."
    ),
    depth_init: Path | None = typer.Option(None, "--depth-init", help="DepthNet weights for the fine stage."),
    init_from: Path | None = typer.Option(None, "--init-from", help="Weights-only init (RUN or checkpoint)."),
    no_imu: bool = typer.Option(False, "--no-imu", help="Visual only (VO)."),
    no_lstm: bool = typer.Option(False, "--no-lstm", help="No pose LSTM (per-interval MLP)."),
    no_attention: bool = typer.Option(False, "--no-attention", help="No soft-attention fusion."),
    window: int | None = typer.Option(None, "--window", help="Frames per window n (3, 5, 7)."),
    device: str | None = typer.Option(None, "--device", help="auto | cpu | cuda."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Also show debug messages."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Only warnings and errors (and the summary)."),
) -> None:
    """Train on SHARDS; `selfodom-train SHARDS` alone runs coarse+fine with the fitting pipeline config."""
    configure_logging(verbose, quiet)
    from selfodom_data.shards import ShardError

    from .networks.resnet import ImageNetWeightsError
    from .training import (
        CheckpointError,
        Config,
        ConfigError,
        TrainError,
        TrainingInterrupted,
        config_file,
        default_pipeline,
        load_config,
        parse_overrides,
        train,
    )

    try:
        base = Config()
        yaml_path = config_file(config) if config is not None else None
        if resume:
            if out is None:
                _fail("--resume needs --out RUN (the run folder to continue)")
            saved = out / "config.yaml"
            if config is None and saved.is_file():
                base, yaml_path = load_config(saved), None
        elif config is None:
            yaml_path = default_pipeline(shards)
        flags: dict[str, object] = {}
        if stage is not None:
            flags["stage"] = stage
        if no_imu:
            flags["use_imu"] = False
        if no_lstm:
            flags["lstm"] = False
        if no_attention:
            flags["attention"] = False
        if window is not None:
            flags["window"] = window
        if device is not None:
            flags["device"] = device
        paths = {"imagenet_weights": imagenet_weights, "depth_init": depth_init, "init_from": init_from}
        for k, v in paths.items():
            if v is not None:
                flags[k] = str(v)
        flags.update(parse_overrides(overrides))
        flags.update(shards=str(shards), out=str(out) if out is not None else "", resume=resume)
        cfg = load_config(yaml_path, flags, base=base)
        if yaml_path is not None and config is None:
            logger.info("config: %s", yaml_path)
        result = train(cfg)
    except TrainingInterrupted as e:
        typer.secho(str(e), fg=typer.colors.YELLOW, err=True)
        raise typer.Exit(130) from None
    except (ConfigError, ShardError, TrainError, CheckpointError, ImageNetWeightsError) as e:
        _fail(str(e))
    else:
        import os

        if int(os.environ.get("RANK", "0")) == 0:
            typer.echo(f"run folder: {result.run_dir}")
            for st, s in result.summary.items():
                typer.echo(f"  {st}: " + ", ".join(f"{k}={v:.4g}" for k, v in s.items()))
            for st, ex in result.exports.items():
                typer.echo(f"  {st} exports: {ex['depth']}  {ex['pose']}")


if __name__ == "__main__":  # pragma: no cover - torchrun -m selfodom_model.train_cli
    app()
