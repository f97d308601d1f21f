"""Atomic file operations of the data wing: write aside, fsync, rename into place."""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from .schema import ShardError


def os_reason(e: OSError) -> str:
    """``No space left on device (ENOSPC)``: the reason of an OSError in one short phrase."""
    name = errno.errorcode.get(e.errno or 0, "")
    return f"{e.strerror or e}" + (f" ({name})" if name else "")


@contextlib.contextmanager
def disk_errors(target: str | Path, what: str, kept: str) -> Iterator[None]:
    """Turn an OSError (a full disk, EFBIG, EIO...) inside the block into a one-line ShardError:
    ``<target>: cannot write <what> (<reason>); <kept>`` (what was kept, and what to do)."""
    try:
        yield
    except OSError as e:
        raise ShardError(f"{target}: cannot write {what} ({os_reason(e)}); {kept}") from e


def fsync_dir(path: Path) -> None:
    """fsync a directory (its entries), ignoring file systems that do not support it."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to a hidden sibling, fsync it and ``os.replace`` it onto ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with disk_errors(path, "the file", "the previous version is intact"):
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "w") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return path


def swap_in_dir(tmp: Path, final: Path) -> Path:
    """Move the finished directory ``tmp`` to ``final``; an existing ``final`` is renamed aside first and
    removed after, so ``final`` is always either the old or the new directory, never a mix."""
    fsync_dir(tmp)
    if final.exists():
        old = final.parent / f".{final.name}.old-{os.getpid()}"
        os.rename(final, old)
        os.rename(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, final)
    fsync_dir(final.parent)
    return final
