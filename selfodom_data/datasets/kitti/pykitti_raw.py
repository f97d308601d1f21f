"""pykitti's raw-drive loader without the rest of the package (the build's start-up cost).

``pykitti/__init__.py`` (0.3.1) imports its ``tracking`` loader, which imports pandas: 0.27-0.55 s of every
``build kitti`` start, for a loader the toolkit never uses. :func:`raw_loader` imports ``pykitti.raw`` (and
the ``pykitti.utils`` it needs) under a package object that is never executed, then takes that object out
of ``sys.modules``: the submodules are pykitti's own, unchanged, and a later ``import pykitti`` runs the
whole package as usual (it finds ``pykitti.raw`` already loaded and binds the same class).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import threading
from typing import Any

_LOCK = threading.Lock()


def raw_loader() -> Any:
    """The ``pykitti.raw`` class (``raw(base_path, date, drive, dataset="sync")``)."""
    with _LOCK:
        mod = sys.modules.get("pykitti.raw")
        if mod is None and "pykitti" in sys.modules:  # the full package is loaded: use it
            mod = importlib.import_module("pykitti.raw")
        if mod is None:
            spec = importlib.util.find_spec("pykitti")
            if spec is None or spec.submodule_search_locations is None:
                raise ModuleNotFoundError("pykitti is not installed (pip install pykitti)")
            sys.modules["pykitti"] = importlib.util.module_from_spec(spec)  # __path__ only, not executed
            try:
                mod = importlib.import_module("pykitti.raw")
            finally:
                del sys.modules["pykitti"]
        return mod.raw
