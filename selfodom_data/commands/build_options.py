"""The options every ``selfodom-data build <dataset>`` command shares, declared once.

A dataset's build command declares only its own options and takes the shared ones as one
:class:`BuildRun` (``run``), which it hands on to its builder as ``**run.kwargs()``::

    @build_command("kitti")
    def build_kitti_cmd(raw_root: Path = typer.Argument(...), ..., *, run: BuildRun) -> None:
        build_kitti(raw_root, out, ..., **run.kwargs())

:func:`build_command` adds the shared options to the command's signature (typer reads
``__signature__``), after the command's own, so ``--help`` lists them last and alike on every builder.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
)

__all__ = ["BuildRun", "build_command"]


@dataclass(frozen=True)
class BuildRun:
    """The shared options of a build, as ``run_build`` takes them (the manifest loaded)."""

    depth_model: Path | None
    overwrite: bool
    workers: int
    progress: bool
    label_kwargs: dict[str, object]
    manifest: Any  # selfodom_data.manifest.Manifest
    allow_leakage: bool

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``build_<dataset>(...)``."""
        return {f: getattr(self, f) for f in self.__dataclass_fields__}


def _shared_parameters(unit: str, depth_pixels: str) -> list[inspect.Parameter]:
    """The shared options as keyword-only parameters; ``unit``: what a worker builds (``Sequences``,
    ``Bags``); ``depth_pixels``: what the label pass counts (``LIDAR``, ``depth``)."""

    def opt(name: str, annotation: Any, default: Any) -> inspect.Parameter:
        return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation)

    return [
        opt(
            "depth_model",
            Path | None,
            typer.Option(None, "--depth-model", help=MODEL_HELP + " Labels every store after building."),
        ),
        opt("label_batch_size", int, typer.Option(8, help="Batch size of the labelling pass.")),
        opt("label_eps_mode", EpsMode, typer.Option(EpsMode.frame, help="Labelling: " + EPS_HELP)),
        opt(
            "label_min_points",
            int,
            typer.Option(200, help=f"Labelling: fewer {depth_pixels} pixels -> sequence median."),
        ),
        opt("label_device", Device, typer.Option(Device.cpu, help="Labelling device.")),
        opt("label_output", Output | None, typer.Option(None, help="Labelling: " + OUTPUT_HELP)),
        opt("workers", int, typer.Option(1, help=f"{unit} built at once, one process each.")),
        opt(
            "overwrite",
            bool,
            typer.Option(False, "--overwrite", help="Rebuild sequences that are already complete."),
        ),
        opt("progress", bool, typer.Option(True, "--progress/--no-progress", help="Show progress bars.")),
        opt("allow_leakage", bool, ALLOW_LEAKAGE_OPTION),
        opt("manifest", Path | None, MANIFEST_OPTION),
    ]


def build_command(
    name: str, *, unit: str = "Sequences", depth_pixels: str = "LIDAR"
) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """Register ``fn`` as ``selfodom-data build <name>`` with the shared options appended; ``fn`` takes
    them as ``run`` (a :class:`BuildRun`; a bad manifest exits with a one-line error before ``fn`` runs)."""

    def register(fn: Callable[..., None]) -> Callable[..., None]:
        shared = _shared_parameters(unit, depth_pixels)
        names = [p.name for p in shared]
        own = [p for p in inspect.signature(fn).parameters.values() if p.name != "run"]

        @functools.wraps(fn)
        def command(**options: Any) -> None:
            s = {k: options.pop(k) for k in names}
            run = BuildRun(
                depth_model=s["depth_model"],
                overwrite=s["overwrite"],
                workers=s["workers"],
                progress=s["progress"],
                label_kwargs=label_kwargs(
                    s["label_batch_size"],
                    s["label_eps_mode"],
                    s["label_min_points"],
                    s["label_device"],
                    s["label_output"],
                ),
                manifest=manifest_or_fail(s["manifest"]),
                allow_leakage=s["allow_leakage"],
            )
            fn(**options, run=run)

        command.__signature__ = inspect.Signature([*own, *shared])  # type: ignore[attr-defined]
        build_app.command(name)(command)
        return command

    return register
