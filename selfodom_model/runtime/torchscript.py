"""The wing's one TorchScript loader, and the metadata record the exports carry.

Every TorchScript file this wing reads (exports, depth models under evaluation, ``pose.ts`` as weights)
goes through :func:`load_torchscript`. The exporters (:mod:`selfodom_model.training.export`) store a JSON
record as the extra file :data:`META_FILE` (kind, output, height, width, min/max depth, network config);
:func:`torchscript_metadata` reads it back.
"""

from __future__ import annotations

import contextlib
import json
import warnings
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "META_FILE",
    "ExportError",
    "quiet_jit",
    "is_torchscript",
    "load_torchscript",
    "torchscript_metadata",
]

META_FILE = "selfodom.json"


class ExportError(RuntimeError):
    """A TorchScript file is missing or unreadable, or an export failed or differs from the eager model."""


@contextlib.contextmanager
def quiet_jit() -> Iterator[None]:
    """TorchScript is deprecated upstream (recent torch warns) but it is the team's fixed file format."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*torch\.jit.*deprecated", category=DeprecationWarning)
        warnings.filterwarnings("ignore", message=r".*TorchScript.*", category=DeprecationWarning)
        yield


def is_torchscript(path: Path) -> bool:
    """Whether ``path`` is a TorchScript archive (a zip with ``constants.pkl`` and ``code/``)."""
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except (zipfile.BadZipFile, OSError):
        return False
    return any(n.endswith("/constants.pkl") for n in names) and any("/code/" in n for n in names)


def load_torchscript(
    path: str | Path,
    device: str | torch.device = "cpu",
    *,
    extra_files: dict[str, str] | None = None,
    error: type[Exception] = ExportError,
    missing: str = "TorchScript file not found",
    unreadable: str = "not a TorchScript file",
) -> torch.jit.ScriptModule:
    """Load a TorchScript file on ``device`` in eval mode, torch's deprecation warnings silenced.

    ``extra_files`` (name -> "") is filled with the stored extra files (e.g. :data:`META_FILE`). A
    missing or unreadable file raises ``error`` with a one-line message naming the file:
    ``"<path>: <missing>"`` or ``"<path>: <unreadable> (<torch's reason>)"``."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {missing}")
    try:
        with quiet_jit():
            m = torch.jit.load(
                str(path), map_location=device, _extra_files=extra_files if extra_files is not None else {}
            )
    except Exception as e:  # noqa: BLE001 - torch raises many types for a bad file
        raise error(f"{path}: {unreadable} ({type(e).__name__}: {str(e)[:120]})") from e
    return m.eval()


def torchscript_metadata(path: str | Path) -> dict[str, Any]:
    """The ``selfodom.json`` record stored by the exporters ({} for foreign TorchScript files)."""
    extra = {META_FILE: ""}
    load_torchscript(path, extra_files=extra)
    return json.loads(extra[META_FILE]) if extra[META_FILE] else {}
