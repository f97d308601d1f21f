"""One writer per SHARDS root: an advisory lock (``flock``) on ``SHARDS/.lock`` taken by build and label.

The holder writes its pid, command line, host and start time into the file; a second writer either
waits for it (``wait`` seconds, ``inf`` for ever) or raises :class:`RootLockedError`, one line naming the
holder. The kernel drops the lock when the holder exits, however it exits (``kill -9`` included), so a
stale file never blocks anyone; the holder removes the file when it is done. Re-entrant within a process
(a build's label pass runs under the build's lock). Readers never take it: training, ``inspect``,
``report`` and ``verify`` read complete stores, which writers only ever rename into place.
``flock`` works on local file systems and on NFS (Linux maps it to a POSIX lock there).

The default wait comes from the environment variable ``SELFODOM_LOCK_WAIT`` (seconds; unset = 0: do not
wait), which ``selfodom-data --wait-lock SECONDS`` sets, so every writer command (and its spawned
workers) shares one policy.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import math
import os
import socket
import sys
import threading
import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

from .schema import ShardError

log = logging.getLogger(__name__)

LOCK_NAME = ".lock"
WAIT_ENV = "SELFODOM_LOCK_WAIT"
_held: dict[str, int] = {}  # lock file -> depth, for re-entry in this process
_guard = threading.Lock()


class RootLockedError(ShardError):
    """Another process holds the SHARDS root's write lock; the one-line message names it."""


def default_wait() -> float:
    """Seconds to wait for the lock when none is given: ``$SELFODOM_LOCK_WAIT`` (``inf``: for ever)."""
    v = os.environ.get(WAIT_ENV, "").strip()
    if not v:
        return 0.0
    try:
        return max(0.0, float(v))
    except ValueError:
        raise ShardError(f"{WAIT_ENV}={v!r}: not a number of seconds (or inf)") from None


def this_command() -> str:
    """The command line of this process, for the lock file (``selfodom-data build kitti raw ...``)."""
    argv = list(sys.argv) or ["python"]
    return " ".join([Path(argv[0]).name, *argv[1:]])


def holder(root: str | Path) -> dict | None:
    """What the lock file says of its holder (pid, command, host, since), or None when no live process on
    this host holds it. Does not take the lock (readers call it, e.g. ``verify``)."""
    p = Path(root) / LOCK_NAME
    try:
        info = json.loads(p.read_text() or "{}")
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict) or not info.get("pid"):
        return None
    if info.get("host") == socket.gethostname():
        try:
            os.kill(int(info["pid"]), 0)
        except ProcessLookupError:
            return None
        except (PermissionError, ValueError):
            pass
    return info


def _describe(info: dict | None) -> str:
    if not info:
        return "a process that has not written its name yet"
    return f"pid {info.get('pid')} on {info.get('host')} ({info.get('command')}), since {info.get('since')}"


@contextlib.contextmanager
def root_lock(root: str | Path, command: str | None = None, wait: float | None = None) -> Iterator[Path]:
    """Hold the write lock of ``root`` (created if missing) for the ``with`` block.

    ``wait``: seconds to wait for another holder (None: :func:`default_wait`; ``math.inf``: for ever);
    then :class:`RootLockedError` naming the holder's pid and command.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    path = root / LOCK_NAME
    key = str(path.resolve())
    with _guard:
        if key in _held:
            _held[key] += 1
            reentered = True
        else:
            reentered = False
    if reentered:
        try:
            yield path
        finally:
            with _guard:
                _held[key] -= 1
        return
    budget = default_wait() if wait is None else float(wait)
    fd = _acquire(path, budget)
    with _guard:
        _held[key] = 1
    try:
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": command or this_command(),
            "since": datetime.now().isoformat(timespec="seconds"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        yield path
    finally:
        with _guard:
            _held.pop(key, None)
        with contextlib.suppress(OSError):
            path.unlink()  # before the unlock: a waiter that wins the old file sees it unlinked and retries
        os.close(fd)


def _acquire(path: Path, budget: float) -> int:
    """An fd of ``path`` with an exclusive flock on it (the file at ``path``, not an unlinked one)."""
    deadline = time.monotonic() + budget
    told = False
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            info = holder(path.parent)
            if time.monotonic() >= deadline:
                hint = "" if budget > 0 else "; wait for it or rerun with selfodom-data --wait-lock SECONDS"
                raise RootLockedError(
                    f"{path.parent}: another writer holds the SHARDS root: {_describe(info)}{hint}"
                ) from None
            if not told:
                left = "" if math.isinf(budget) else f" (up to {budget:.0f} s)"
                log.warning("%s: waiting for the writer %s%s", path.parent, _describe(info), left)
                told = True
            time.sleep(0.2)
            continue
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # the holder removed the file as we locked it: take the new one
