"""One writer per SHARDS root: build and label take an advisory lock; a second writer exits with one line
naming the holder's pid and command, or waits (``--wait-lock``); readers never block; a killed holder
leaves no lock behind; two concurrent builds into one root leave a complete, correct index."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from synthetic_shards import make_shards

from selfodom_data.shards import (
    RootLockedError,
    ShardStore,
    open_stores,
    read_index,
    root_lock,
    verify_shards,
)
from selfodom_data.shards.lock import holder

REPO = Path(__file__).resolve().parent.parent
DRIVE = "2011_09_26_drive_0052"
CLI = [
    sys.executable,
    "-c",
    "import sys; from selfodom_data.cli import app; sys.argv[0] = 'selfodom-data'; app()",
]
HOLD = """
import sys, time
from selfodom_data.shards import root_lock
with root_lock(sys.argv[1], command="holder for the test"):
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "SELFODOM_LOCK_WAIT": ""}


def hold(root: Path, seconds: float) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(root), str(seconds)], stdout=subprocess.PIPE, env=env()
    )
    assert p.stdout is not None and p.stdout.readline().strip() == b"held"
    return p


def test_second_writer_refuses_or_waits_and_readers_never_block(tmp_path):
    root = tmp_path / "sh"
    make_shards(root, {"a": "train"}, n_frames=6, height=8, width=12)
    p = hold(root, 60)
    try:
        with pytest.raises(RootLockedError) as e:
            with root_lock(root, wait=0):
                pass
        msg = str(e.value)
        assert "\n" not in msg and f"pid {p.pid} on " in msg and "(holder for the test)" in msg
        assert msg.endswith("wait for it or rerun with selfodom-data --wait-lock SECONDS")
        t0 = time.monotonic()
        with pytest.raises(RootLockedError, match=f"pid {p.pid} "):
            with root_lock(root, wait=0.5):
                pass
        assert time.monotonic() - t0 >= 0.5
        # readers: no lock taken
        assert len(open_stores(root)) == 1 and ShardStore(root / "kitti" / "a.zarr").window(0, 3)
        res = verify_shards(root)
        assert res.clean and any(f"pid {p.pid}" in n for n in res.notes)
        assert holder(root)["command"] == "holder for the test"
    finally:
        p.kill()
        p.wait()
    # killed with SIGKILL: the kernel dropped the lock; the stale file names a dead process
    assert holder(root) is None
    with root_lock(root, wait=0) as lock_file:
        assert json.loads(lock_file.read_text())["pid"] == os.getpid()
        with root_lock(root, wait=0):  # re-entrant in one process (a build's label pass)
            pass
    assert not (root / ".lock").exists()  # removed by a clean release


def test_label_refuses_while_a_writer_holds_the_root(tmp_path):
    from label_fixtures import ConstDepth, save

    root = tmp_path / "sh"
    make_shards(root, {"a": "train"}, n_frames=6, height=8, width=12, labels=None)
    model = tmp_path / "m.ts"
    save(ConstDepth(1.0), model)
    p = hold(root, 60)
    try:
        cmd = [*CLI, "label", str(root), "--depth-model", str(model)]
        r = subprocess.run([*cmd, "--no-progress"], capture_output=True, text=True, env=env(), timeout=300)
        assert r.returncode == 1, r.stderr
        line = r.stderr.strip().splitlines()[-1]
        assert line.startswith(f"error: {root}: another writer holds the SHARDS root: pid {p.pid} ")
        assert not ShardStore(root / "kitti" / "a.zarr").has_labels
    finally:
        os.kill(p.pid, signal.SIGTERM)
        p.wait()


@pytest.mark.slow
def test_two_concurrent_builds_into_one_root(kitti_raw_sample, tmp_path):
    """Two builds of the real drive into one root, started together: one builds, the other waits for it
    (``--wait-lock``) and then skips the complete store; a third without waiting exits naming the holder."""
    root = tmp_path / "sh"
    base = CLI
    build = ["build", "kitti", str(kitti_raw_sample), "--out", str(root), "--drive", DRIVE]
    build += ["--width", "208", "--height", "64", "--no-progress"]
    p = hold(root, 600)  # held first, so that all three overlap
    try:
        waiting = [
            subprocess.Popen(
                [*base, "--wait-lock", "inf", *build], env=env(), stderr=subprocess.PIPE, text=True
            )
            for _ in range(2)
        ]
        r = subprocess.run([*base, *build], capture_output=True, text=True, env=env(), timeout=300)
        assert r.returncode == 1 and f"another writer holds the SHARDS root: pid {p.pid} " in r.stderr
        time.sleep(1.0)
        assert all(w.poll() is None for w in waiting)  # both wait
    finally:
        p.kill()
        p.wait()
    errs = [w.communicate(timeout=600)[1] for w in waiting]
    assert [w.returncode for w in waiting] == [0, 0], errs
    assert all("waiting for the writer" in e for e in errs)
    (entry,) = read_index(root)
    assert (entry.sequence, entry.frames) == (DRIVE, 20)
    assert verify_shards(root).clean
    assert not (root / ".lock").exists()
