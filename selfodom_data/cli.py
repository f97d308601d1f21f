"""``selfodom-data``: build, synth, label, report, inspect. Thin: options in, library calls out.

Each command lives in ``selfodom_data/commands/<name>.py`` (a dataset's own commands, ``build <name>`` and
``synth <name>``, in its sub-package: ``selfodom_data/datasets/<name>/cli_*.py``) and registers itself on
the apps below; heavy libraries (open3d, torch, h5py, pykitti, rosbags) are imported inside the command
functions so that ``--help`` stays fast.
"""

from __future__ import annotations

import importlib
import pkgutil

import typer

app = typer.Typer(
    help="SelfOdom data toolkit: raw datasets -> zarr shards with metric pseudo labels.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)
build_app = typer.Typer(help="Build shards from a raw dataset.", no_args_is_help=True)
synth_app = typer.Typer(
    help="Write synthetic datasets in the exact raw layout (known ground truth).", no_args_is_help=True
)
app.add_typer(build_app, name="build")
app.add_typer(synth_app, name="synth")


@app.callback()
def main(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log debug messages."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Log warnings and errors only."),
) -> None:
    """SelfOdom data toolkit: raw datasets -> zarr shards with metric pseudo labels."""
    configure_logging(verbose, quiet)


def configure_logging(verbose: bool = False, quiet: bool = False) -> None:
    """One stderr handler for the library loggers (``selfodom_data.*``): INFO by default."""
    import logging

    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    logger = logging.getLogger("selfodom_data")
    logger.setLevel(level)
    if not any(getattr(h, "_selfodom", False) for h in logger.handlers):
        h = logging.StreamHandler()
        h.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        h._selfodom = True  # type: ignore[attr-defined]
        logger.addHandler(h)


def fail(msg: str, code: int = 1) -> None:
    """Print a one-line error and exit (used by every command for bad input)."""
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def _register() -> None:
    from selfodom_data import commands, datasets

    for mod in sorted(m.name for m in pkgutil.iter_modules(commands.__path__)):
        importlib.import_module(f"selfodom_data.commands.{mod}")
    for package in datasets.REGISTRY.values():
        path = importlib.import_module(package).__path__
        for mod in sorted(m.name for m in pkgutil.iter_modules(path) if m.name.startswith("cli_")):
            importlib.import_module(f"{package}.{mod}")


_register()

if __name__ == "__main__":  # pragma: no cover
    app()
