"""``selfodom-data label SHARDS --depth-model depth.ts|.onnx``: ε and metric pseudo depth into every store."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from selfodom_data.cli import app, fail
from selfodom_data.commands import MANIFEST_OPTION, manifest_or_fail

if TYPE_CHECKING:
    from selfodom_data.shards import Overlap


class Device(StrEnum):
    cpu = "cpu"
    cuda = "cuda"


class Output(StrEnum):
    depth = "depth"
    disparity = "disparity"


class EpsMode(StrEnum):
    frame = "frame"
    sequence = "sequence"
    none = "none"


#: Help texts shared by label, report and the builders' label pass.
MODEL_HELP = (
    "Depth model file: TorchScript, or ONNX (*.onnx, needs `pip install selfodom\\[onnx]`) with its declared "
    "contract in FILE.yaml or the model's metadata (docs/labels.md)."
)
OUTPUT_HELP = (
    "What a TorchScript model without contract returns (default depth); models with a contract declare it."
)
EPS_HELP = (
    "frame: ε per frame; sequence: one ε per sequence; none: a metric model's own metres "
    "(ε kept as a diagnostic)."
)

#: ``--allow-leakage``: the same option on build and label (docs/labels.md, "Split leakage").
ALLOW_LEAKAGE_OPTION = typer.Option(
    False,
    "--allow-leakage",
    help="Go on (with a warning) although a training store uses raw frames of a test split.",
)


def report_allowed_leakage(overlaps: Sequence[Overlap]) -> None:
    """Print the allowed overlaps of the split-leakage guard as one warning line."""
    if overlaps:
        from selfodom_data.shards.leakage import leakage_message

        msg = leakage_message(overlaps).split("; override with")[0]
        typer.secho(f"warning: {msg} (allowed by --allow-leakage)", fg=typer.colors.YELLOW, err=True)


def print_allowed_leakage(caught: Sequence[warnings.WarningMessage]) -> None:
    """Print the ``LeakageWarning`` s of an allowed leak (recorded with ``warnings.catch_warnings``)."""
    from selfodom_data.shards import LeakageWarning

    for w in caught:
        if issubclass(w.category, LeakageWarning):
            msg = str(w.message).removesuffix(" (allowed)")
            typer.secho(f"warning: {msg} (allowed by --allow-leakage)", fg=typer.colors.YELLOW, err=True)


@contextmanager
def build_reported(
    errors: tuple[type[Exception], ...], hint: Callable[[], str] | None = None
) -> Iterator[None]:
    """Around a ``build <dataset>`` call: the allowed leaks it warned about are printed (also when it fails),
    and ``errors`` end the command with one line (``hint()`` appended)."""
    from selfodom_data.shards import LeakageWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LeakageWarning)
        try:
            yield
        except errors as e:
            print_allowed_leakage(caught)
            fail(str(e) + (hint() if hint is not None else ""))
    print_allowed_leakage(caught)


@app.command("label")
def label_cmd(
    shards: Path = typer.Argument(..., help="SHARDS root (with index.json)."),
    depth_model: Path = typer.Option(..., "--depth-model", help=MODEL_HELP),
    sequence: list[str] | None = typer.Option(None, "--sequence", help="Only this sequence (repeatable)."),
    batch_size: int = typer.Option(8, "--batch-size", min=1),
    device: Device = typer.Option(Device.cpu, "--device"),
    output: Output | None = typer.Option(None, "--output", help=OUTPUT_HELP),
    eps_mode: EpsMode = typer.Option(EpsMode.frame, "--eps-mode", help=EPS_HELP),
    min_points: int = typer.Option(
        200, "--min-points", min=1, help="Fewer LIDAR pixels -> frame takes the sequence median (flagged)."
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Relabel even if the same model labelled it."),
    progress: bool = typer.Option(True, "--progress/--no-progress"),
    allow_leakage: bool = ALLOW_LEAKAGE_OPTION,
    manifest: Path = MANIFEST_OPTION,
) -> None:
    """Run a depth model over the shards and store eps, eps_valid and pseudo_depth (float32 metres).

    Refuses (before labelling) when a training store to label uses raw frames of a test store or of a
    test entry of the manifest, unless --allow-leakage."""
    import warnings

    from selfodom_data.labels import BadDepthWarning, LabelError, label_shards
    from selfodom_data.shards import LeakageWarning, ShardError, check_split_leakage, write_split_ranges
    from selfodom_data.shards.split_ranges import split_ranges_path

    mf = manifest_or_fail(manifest)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LeakageWarning)  # printed below, once
            overlaps = check_split_leakage(
                shards, sequences=sequence or None, reference=mf.split_ranges(), allow=allow_leakage
            )
        report_allowed_leakage(overlaps)
        write_split_ranges(split_ranges_path(shards).parent, mf.split_ranges())  # for the trainer's guard
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", BadDepthWarning)
            results = label_shards(
                shards,
                depth_model,
                sequence or None,
                batch_size=batch_size,
                device=device.value,
                output=output.value if output else None,
                eps_mode=eps_mode.value,
                min_points=min_points,
                overwrite=overwrite,
                progress=progress,
            )
    except (ShardError, LabelError) as e:
        fail(str(e))
    except OSError as e:  # outside the labels group (the index, the model file): one line
        fail(f"{e.filename or shards}: {e.strerror or e} (errno {e.errno})")
    for w in caught:
        typer.secho(f"warning: {w.message}", fg=typer.colors.YELLOW, err=True)
    for r in results:
        name = f"{r.dataset}/{r.sequence}"
        if r.skipped:
            typer.echo(
                f"{name}: skipped, labels from {r.model_file} ({r.model_sha256[:12]}) with the same "
                f"settings exist (--overwrite to redo)"
            )
        else:
            diag = " (diagnostic: labels are the model's metres)" if r.eps_mode == "none" else ""
            typer.echo(
                f"{name}: {r.n_frames} frames, sequence ε {r.sequence_eps:.4g}{diag}, "
                f"flagged {r.n_flagged}, bad depth values {r.n_bad_pixels}, "
                f"{r.frames_per_s:.1f} frames/s"
            )
