"""KITTI build on the real drive 0052: contents vs independent computations, atomicity, resume, bad input."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from selfodom_data.build import run_job
from selfodom_data.cli import app
from selfodom_data.datasets.kitti.build import SequenceJob, build_kitti
from selfodom_data.datasets.kitti.calibration import KittiInputError
from selfodom_data.shards import ShardError, ShardStore, open_stores, read_index

DRIVE = "2011_09_26_drive_0052"
REPO = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------------------------------ helpers
def make_raw(root: Path, sample: Path, drives: list[str], n: int = 3) -> Path:
    """A tiny raw root: each drive = the first ``n`` frames of the real 0052 (symlinks) + its calibration."""
    src = sample / "2011_09_26" / f"{DRIVE}_sync"
    for name in drives:
        date_dir = root / name[:10]
        date_dir.mkdir(parents=True, exist_ok=True)
        for f in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
            if not (date_dir / f).exists():
                (date_dir / f).symlink_to(sample / "2011_09_26" / f)
        sync = date_dir / f"{name}_sync"
        for sensor, ext in (("image_02", "png"), ("velodyne_points", "bin"), ("oxts", "txt")):
            (sync / sensor / "data").mkdir(parents=True)
            for i in range(n):
                name_i = f"{i:010d}.{ext}"
                (sync / sensor / "data" / name_i).symlink_to(src / sensor / "data" / name_i)
        lines = (src / "oxts" / "timestamps.txt").read_text().splitlines(keepends=True)[:n]
        (sync / "oxts" / "timestamps.txt").write_text("".join(lines))
    return root


def tree(path: Path) -> dict[str, bytes]:
    """Every file under ``path`` (hidden ones included) -> its bytes."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def build(root, out, drives, **kw):
    kw.setdefault("progress", False)
    kw.setdefault("summary", False)
    return build_kitti(root, out, drives=drives, **kw)


def replace(path: Path, data: bytes | str) -> None:
    """Replace a (symlinked) file by a real one with new content."""
    path.unlink()
    path.write_bytes(data.encode() if isinstance(data, str) else data)


# ---------------------------------------------------------------------------------- real drive 0052
@pytest.fixture(scope="module")
def built_0052(kitti_raw_sample, tmp_path_factory):
    out = tmp_path_factory.mktemp("shards")
    res = build_kitti(kitti_raw_sample, out, drives=[DRIVE], progress=False, summary=False)
    return out, res[0], ShardStore(res[0].path)


def test_real_build_layout_attrs_and_warnings(built_0052):
    out, res, s = built_0052
    assert res.status == "built" and res.frames == 20 and res.windows == 16
    a = s.attrs
    assert (a["dataset"], a["sequence"], a["split"], a["source"], a["camera"]) == (
        "kitti",
        DRIVE,
        "unassigned",
        f"{DRIVE}_sync",
        "image_02",
    )
    assert (a["height"], a["width"], a["window_length"], a["imu_samples_per_interval"]) == (256, 832, 5, 11)
    assert a["imu_source"] == "oxts_sync_10hz"  # the sample has no _extract drive
    assert a["timestamp_source"] == "oxts/timestamps.txt"  # ... and no image_02/timestamps.txt
    assert a["pose_source"] == "oxts"
    assert any("58 of 78 frames" in w and w.endswith("image_02/data/0000000020.png") for w in a["warnings"])
    assert any("10 Hz" in w for w in res.warnings)
    np.testing.assert_array_equal(s["frame_index"], np.arange(20))
    np.testing.assert_array_equal(s["window_start"], np.arange(16))
    assert [e.sequence for e in read_index(out)] == [DRIVE]
    assert [x.sequence for x in open_stores(out, split="unassigned")] == [DRIVE]
    assert s.array("image").shape == (20, 256, 832, 3) and s.array("image").dtype == np.uint8
    assert s.array("lidar_depth").shape == (20, 256, 832)
    assert 10000 < res.info["lidar_points_median"] < 20000


def test_real_build_K_images_timestamps(built_0052, kitti_raw_sample):
    import pykitti

    _, _, s = built_0052
    K = s["intrinsics"]
    sx, sy = 832 / 1242, 256 / 375
    # KITTI P_rect (pixel c centred at u = c+1) -> pixel centres at 0-based integers, then x' = (x+0.5)s-0.5
    expect = np.array(
        [
            [721.5377 * sx, 0, (609.5593 - 1 + 0.5) * sx - 0.5],
            [0, 721.5377 * sy, (172.854 - 1 + 0.5) * sy - 0.5],
            [0, 0, 1],
        ]
    )
    np.testing.assert_allclose(K, expect, rtol=1e-12)
    src = kitti_raw_sample / "2011_09_26" / f"{DRIVE}_sync" / "image_02" / "data"
    for i in (0, 19):
        img = cv2.imread(str(src / f"{i:010d}.png"))[:, :, ::-1]
        np.testing.assert_array_equal(
            s.array("image")[i], cv2.resize(img, (832, 256), interpolation=cv2.INTER_AREA)
        )
    ds = pykitti.raw(str(kitti_raw_sample), "2011_09_26", "0052")
    ref = np.array([(t - ds.timestamps[0]).total_seconds() for t in ds.timestamps[:20]])
    np.testing.assert_allclose(s["timestamp"] - s["timestamp"][0], ref, atol=2e-5)  # pykitti keeps 10 us


def test_real_build_lidar_depth_vs_independent_projection(built_0052, kitti_raw_sample):
    from projection_reference import independent_depth, independent_resize

    from selfodom_data.datasets.kitti.reader import read_velodyne

    _, _, s = built_0052
    velo = kitti_raw_sample / "2011_09_26" / f"{DRIVE}_sync" / "velodyne_points" / "data" / "0000000007.bin"
    src = independent_depth(read_velodyne(velo), kitti_raw_sample / "2011_09_26")
    ref = independent_resize(src, 832, 256)
    got = s.array("lidar_depth")[7]
    np.testing.assert_array_equal(got > 0, ref > 0)
    np.testing.assert_allclose(got, ref, rtol=1e-6)


def test_real_build_pose_imu_vs_pykitti(built_0052, kitti_raw_sample):
    import pykitti

    _, _, s = built_0052
    ds = pykitti.raw(str(kitti_raw_sample), "2011_09_26", "0052")
    Tci = ds.calib.T_cam2_imu
    Twc = np.stack([o.T_w_imu @ np.linalg.inv(Tci) for o in ds.oxts[:20]])
    expect = np.linalg.inv(Twc[0]) @ Twc
    np.testing.assert_allclose(s["pose"], expect, atol=1e-8)
    np.testing.assert_allclose(s["T_cam_imu"], Tci, atol=1e-12)
    # 10 Hz fallback with oxts stamps as frame clock: sample k of 11 = (1 - k/10) a_i + (k/10) a_{i+1}
    pk = np.array(
        [[o.packet.ax, o.packet.ay, o.packet.az, o.packet.wx, o.packet.wy, o.packet.wz] for o in ds.oxts[:20]]
    )
    imu, ts = s["imu"], s["timestamp"]
    assert imu.shape == (19, 11, 6) and imu.dtype == np.float32 and s["imu_valid"].all()
    w = np.arange(11) / 10
    np.testing.assert_allclose(
        imu, (1 - w)[None, :, None] * pk[:-1, None] + w[None, :, None] * pk[1:, None], rtol=1e-5, atol=1e-5
    )
    np.testing.assert_array_equal(s["imu_timestamp"][:, 0], ts[:-1])
    np.testing.assert_array_equal(s["imu_timestamp"][:, -1], ts[1:])


def test_summary_table_printed(kitti_raw_sample, tmp_path, capsys):
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE], n=2)
    build_kitti(raw, tmp_path / "out", drives=[DRIVE], progress=False)
    text = capsys.readouterr().out
    assert "KITTI build" in text and "oxts_sync_10hz" in text and DRIVE in text and "10 Hz" in text


# ------------------------------------------------------------------------------ determinism, workers
def test_byte_identical_rebuild_and_workers(kitti_raw_sample, tmp_path):
    drives = [DRIVE, "2011_09_26_drive_0053"]
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, drives, n=3)
    r1 = build(raw, tmp_path / "a", drives, workers=1)
    r2 = build(raw, tmp_path / "b", drives, workers=2, progress=True)
    assert [r.status for r in r1 + r2] == ["built"] * 4
    ta, tb = tree(tmp_path / "a" / "kitti"), tree(tmp_path / "b" / "kitti")
    assert len(ta) > 20 and ta == tb
    assert (tmp_path / "a" / "index.json").read_bytes() == (tmp_path / "b" / "index.json").read_bytes()
    import zarr

    from selfodom_data.shards import enable_zarrs

    old = zarr.config.get("codec_pipeline.path")
    try:
        if enable_zarrs():  # a caller that turned zarrs on still gets the same bytes
            build(raw, tmp_path / "c", drives[:1])
            tc = tree(tmp_path / "c" / "kitti")
            assert tc == {k: v for k, v in ta.items() if k.startswith(f"{DRIVE}.zarr")}
    finally:
        zarr.config.set({"codec_pipeline.path": old})


def test_serial_worker_writes_the_same_bytes_and_reports_every_stage(kitti_raw_sample, tmp_path):
    """A worker with one core builds serially (threads=1): the same store as the three-thread pipeline;
    both report the dataset's own stages (projection, resize) beside read+decode and write."""
    from selfodom_data.build.runner import threads_per_worker

    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE], n=3)
    cv2_threads = cv2.getNumThreads()
    jobs = {}
    for name, threads in (("piped", 3), ("serial", 1)):
        job = SequenceJob(
            sequence=DRIVE, drive=DRIVE, split="train", start=None, end=None, raw_root=str(raw),
            out=str(tmp_path / name), width=208, height=64, window=3, stride=1, imu_samples=11,
        )  # fmt: skip
        jobs[name] = run_job(job, threads=threads)
        assert jobs[name].status == "built", jobs[name].error
        st = jobs[name].stages
        assert {"read_decode", "projection", "resize", "write"} <= set(st)
        assert min(st[k] for k in ("read_decode", "projection", "resize", "write")) > 0, st
    assert tree(tmp_path / "piped" / "kitti") == tree(tmp_path / "serial" / "kitti")
    assert cv2.getNumThreads() == cv2_threads  # the build held OpenCV at one thread, then restored it
    assert [threads_per_worker(w, 2) for w in (1, 2, 3)] == [3, 1, 1]
    assert [threads_per_worker(w, 16) for w in (1, 2, 8, 9)] == [3, 3, 3, 1]


# ----------------------------------------------------------------------------- atomicity and resume
def test_crash_mid_build_leaves_no_store_and_rerun_completes(kitti_raw_sample, tmp_path, monkeypatch):
    from selfodom_data import shards

    b = "2011_09_26_drive_0053"
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE, b], n=3)
    out = tmp_path / "out"
    build(raw, out, [DRIVE])
    before = tree(out / "kitti")
    orig = shards.ShardWriter.write

    def crash(self, name, value):
        if name == "imu":  # images and depth of the partial store are already on disk
            assert any(".partial-" in p.name for p in (out / "kitti").iterdir())
            raise RuntimeError("simulated crash")
        return orig(self, name, value)

    monkeypatch.setattr(shards.ShardWriter, "write", crash)
    with pytest.raises(RuntimeError, match="simulated crash"):
        build(raw, out, [b])
    assert tree(out / "kitti") == before  # no partial left, the earlier store untouched
    assert [e.sequence for e in read_index(out)] == [DRIVE]
    assert [s.sequence for s in open_stores(out)] == [DRIVE]
    monkeypatch.setattr(shards.ShardWriter, "write", orig)
    res = build(raw, out, [DRIVE, b])
    assert [r.status for r in res] == ["skipped", "built"]
    after = tree(out / "kitti")
    assert {k: v for k, v in after.items() if k.startswith(f"{DRIVE}.zarr")} == before
    assert sorted(e.sequence for e in read_index(out)) == [DRIVE, b]


_KILL_SCRIPT = textwrap.dedent("""
    import sys, time, pathlib
    import selfodom_data.shards as sh
    import selfodom_data.shards.writer as shw
    import selfodom_data.datasets.kitti.build as bk
    raw, out, drive, marker, where = sys.argv[1:6]
    def hang():
        pathlib.Path(marker).write_text("x")
        time.sleep(300)
    if where == "write":
        orig = sh.ShardWriter.write
        def write(self, name, value):
            if name == "pose":
                hang()
            return orig(self, name, value)
        sh.ShardWriter.write = write
    else:  # after the rename of the store, before index.json is rewritten
        shw.rebuild_index = lambda root: hang()
    bk.build_kitti(raw, out, drives=[drive], progress=False, summary=False)
""")


def _kill_mid_build(raw: Path, out: Path, drive: str, where: str, tmp: Path) -> None:
    marker = tmp / f"marker-{where}"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen(
        [sys.executable, "-c", _KILL_SCRIPT, str(raw), str(out), drive, str(marker), where],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 120
        while not marker.exists():
            if p.poll() is not None:
                raise AssertionError(f"builder exited early: {p.stderr.read().decode()[-2000:]}")
            if time.monotonic() > deadline:
                raise AssertionError("builder did not reach the kill point")
            time.sleep(0.05)
        os.kill(p.pid, signal.SIGKILL)
    finally:
        p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL


def test_sigkill_mid_write_and_between_rename_and_index(kitti_raw_sample, tmp_path):
    b, c = "2011_09_26_drive_0053", "2011_09_26_drive_0054"
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE, b, c], n=3)
    out = tmp_path / "out"
    build(raw, out, [DRIVE])
    before = tree(out / f"kitti/{DRIVE}.zarr")

    _kill_mid_build(raw, out, b, "write", tmp_path)  # killed while writing the arrays of b
    partial = [p for p in (out / "kitti").iterdir() if ".partial-" in p.name]
    assert len(partial) == 1 and partial[0].name.startswith(f".{b}.zarr")
    assert [e.sequence for e in read_index(out)] == [DRIVE]
    assert [s.sequence for s in open_stores(out)] == [DRIVE]
    assert not (out / f"kitti/{b}.zarr").exists()
    with pytest.raises(ShardError):
        ShardStore(partial[0])

    _kill_mid_build(raw, out, c, "index", tmp_path)  # c renamed into place, index.json not yet rewritten
    assert (out / f"kitti/{c}.zarr/zarr.json").exists()
    assert [e.sequence for e in read_index(out)] == [DRIVE]
    c_json = (out / f"kitti/{c}.zarr/zarr.json").stat().st_mtime_ns

    res = build(raw, out, [DRIVE, b, c])
    assert [r.status for r in res] == ["skipped", "built", "skipped"]  # c is complete: not redone
    assert (out / f"kitti/{c}.zarr/zarr.json").stat().st_mtime_ns == c_json
    assert not [p for p in (out / "kitti").iterdir() if p.name.startswith(".")]
    assert tree(out / f"kitti/{DRIVE}.zarr") == before
    assert sorted(e.sequence for e in read_index(out)) == sorted([DRIVE, b, c])
    assert ShardStore(out / f"kitti/{b}.zarr").n_frames == 3


def test_overwrite_rebuilds_and_skip_reports_option_mismatch(kitti_raw_sample, tmp_path):
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE], n=2)
    out = tmp_path / "out"
    build(raw, out, [DRIVE])
    res = build(raw, out, [DRIVE], width=416, height=128)
    assert res[0].status == "skipped" and any("width 832 != 416" in w for w in res[0].warnings)
    res = build(raw, out, [DRIVE], width=416, height=128, overwrite=True)
    assert res[0].status == "built" and ShardStore(res[0].path).attrs["width"] == 416


# --------------------------------------------------------------------------------------- bad input
BAD = "2011_09_28_drive_0001"  # built next to a good store; its own date folder (own calibration)


def _bad_bin(sync: Path) -> Path:
    f = sync / "velodyne_points/data/0000000001.bin"
    replace(f, f.read_bytes()[:-7])
    return f


def _bad_png(sync: Path) -> Path:
    f = sync / "image_02/data/0000000002.png"
    replace(f, f.read_bytes()[:40000])
    return f


def _bad_calib(sync: Path) -> Path:
    f = sync.parent / "calib_cam_to_cam.txt"
    lines = f.read_text().splitlines(keepends=True)
    replace(f, "".join(ln for ln in lines if not ln.startswith("P_rect_02")))
    return f


def _bad_oxts(sync: Path) -> Path:
    f = sync / "oxts/data/0000000001.txt"
    replace(f, " ".join(f.read_text().split()[:29]) + "\n")
    return f


def _ts_lines(sync: Path, edit) -> Path:
    f = sync / "oxts/timestamps.txt"
    lines = f.read_text().splitlines()
    edit(lines)
    f.write_text("\n".join(lines) + "\n")
    return f


BAD_INPUTS = {
    "odd_sized_bin": (_bad_bin, "not a whole number of points"),
    "unreadable_png": (_bad_png, "unreadable PNG"),
    "calib_missing_key": (_bad_calib, "missing key 'P_rect_02'"),
    "oxts_29_numbers": (_bad_oxts, "29 numbers, expected 30"),
    "empty_timestamp_line": (lambda s: _ts_lines(s, lambda ls: ls.__setitem__(1, "")), "line 2 is empty"),
    "unparsable_timestamp": (
        lambda s: _ts_lines(s, lambda ls: ls.__setitem__(2, "2011-09-26 14:19")),
        "line 3 is not a timestamp",
    ),
    "non_increasing_timestamps": (
        lambda s: _ts_lines(s, lambda ls: ls.__setitem__(2, ls[0])),
        "not increasing at line 3",
    ),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_names_the_file_and_keeps_earlier_store(case, kitti_raw_sample, tmp_path):
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE, BAD], n=3)
    out = tmp_path / "out"
    build(raw, out, [DRIVE])
    before = tree(out)
    corrupt, msg = BAD_INPUTS[case]
    bad_file = corrupt(raw / BAD[:10] / f"{BAD}_sync")
    with pytest.raises(KittiInputError) as e:
        build(raw, out, [BAD])
    text = str(e.value)
    assert str(bad_file) in text and msg in text and "\n" not in text
    assert tree(out) == before  # earlier store and index intact, nothing partial left
    assert ShardStore(out / f"kitti/{DRIVE}.zarr").n_frames == 3


def test_raw_root_without_drive(kitti_raw_sample, tmp_path):
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE], n=2)
    out = tmp_path / "out"
    build(raw, out, [DRIVE])
    before = tree(out)
    empty = tmp_path / "empty"
    (empty / "2011_09_26").mkdir(parents=True)
    with pytest.raises(KittiInputError, match=f"{empty}: no KITTI raw drive found"):
        build_kitti(empty, out, progress=False, summary=False)
    assert tree(out) == before


def test_cli_build_and_one_line_error(kitti_raw_sample, tmp_path):
    from typer.testing import CliRunner

    from selfodom_data.cli import app

    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE, BAD], n=2)
    out = tmp_path / "out"
    runner = CliRunner()
    r = runner.invoke(
        app,
        [
            "build",
            "kitti",
            str(raw),
            "--out",
            str(out),
            "--drive",
            DRIVE,
            "--width",
            "416",
            "--height",
            "128",
            "--window",
            "2",
            "--imu-samples",
            "5",
            "--no-progress",
        ],
    )
    assert r.exit_code == 0, r.output
    s = ShardStore(out / f"kitti/{DRIVE}.zarr")
    assert s.attrs["width"] == 416 and s.array("imu").shape == (1, 5, 6) and len(s["window_start"]) == 1
    bad = _bad_oxts(raw / BAD[:10] / f"{BAD}_sync")
    r = runner.invoke(app, ["build", "kitti", str(raw), "--out", str(out), "--drive", BAD, "--no-progress"])
    assert r.exit_code == 1
    err = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and str(bad) in err[0]


def test_selection_errors(kitti_raw_sample, tmp_path):
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE], n=2)
    with pytest.raises(KittiInputError, match="no manifest sequence or drive found"):
        build_kitti(raw, tmp_path / "o", progress=False, summary=False)
    with pytest.raises(KittiInputError, match="raw drive of sequence 09 not found"):
        build_kitti(raw, tmp_path / "o", sequences=["9"], progress=False, summary=False)
    with pytest.raises(KittiInputError, match="excluded"):
        build_kitti(raw, tmp_path / "o", sequences=["03"], progress=False, summary=False)
    with pytest.raises(KittiInputError, match="2011_09_26_drive_0099_sync: raw drive not found"):
        build_kitti(raw, tmp_path / "o", drives=["2011_09_26_drive_0099"], progress=False, summary=False)


def test_build_sequence_reports_instead_of_raising(kitti_raw_sample, tmp_path):
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE], n=2)
    job = SequenceJob(
        raw_root=str(raw),
        out=str(tmp_path / "o"),
        sequence="x",
        drive="2011_09_26_drive_0042",
        split="unassigned",
        start=None,
        end=None,
        width=64,
        height=32,
        window=2,
        stride=1,
        imu_samples=3,
    )
    res = run_job(job)
    assert res.status == "failed" and "raw drive not found" in res.error
    assert isinstance(res.exception, KittiInputError)
    assert math.isfinite(res.seconds)


def test_depth_model_labels_each_built_store(kitti_raw_sample, tmp_path):
    torch = pytest.importorskip("torch")

    class Const(torch.nn.Module):
        def forward(self, x):
            return torch.full((x.shape[0], 1, x.shape[2], x.shape[3]), 5.0) + 0.0 * x[:, :1]

    import warnings

    model = tmp_path / "depth.ts"
    with warnings.catch_warnings():  # torch >= 2.10 marks TorchScript deprecated; it is the file format
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(Const()).save(str(model))
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [DRIVE], n=2)
    out = tmp_path / "out"
    res = build(raw, out, [DRIVE], width=208, height=64, depth_model=model, label_kwargs={"batch_size": 2})
    assert res[0].labels == "labelled"
    s = ShardStore(out / f"kitti/{DRIVE}.zarr")
    assert s.has_labels and s.label("pseudo_depth").shape == (2, 64, 208)
    # eps = LIDAR / model depth scale: the LIDAR is ~5-40 m, the constant model says 5 m
    assert np.all(s.label("eps")[...] > 0.5)
    res = build(raw, out, [DRIVE], width=208, height=64, depth_model=model)
    assert res[0].status == "skipped" and res[0].labels == "kept"


# ------------------------------------------------------------------------------- splits of --drive stores
def test_drive_split_option_and_user_manifest(kitti_raw_sample, tmp_path):
    """``--split`` names the split of ad-hoc drives (store attr + index.json); a user manifest can list
    drives with a split and a frame range; the packaged manifest is used otherwise."""
    a, b = "2011_09_26_drive_0052", "2011_09_26_drive_0053"
    raw = make_raw(tmp_path / "raw", kitti_raw_sample, [a, b], n=4)
    out = tmp_path / "out"
    build(raw, out, [a], width=64, height=32, split="train")
    assert {e.sequence: e.split for e in read_index(out)} == {a: "train"}
    assert ShardStore(out / "kitti" / f"{a}.zarr").attrs["split"] == "train"
    build(raw, out, [b], width=64, height=32)  # no entry, no --split
    assert {e.sequence: e.split for e in read_index(out)} == {a: "train", b: "unassigned"}

    doc = yaml.safe_load((REPO / "data_manifest.yaml").read_text())
    doc["kitti"]["drives"] = {b: {"split": "eigen_test", "start": 1, "end": 2}}
    user = tmp_path / "my_manifest.yaml"
    user.write_text(yaml.safe_dump(doc))
    out2 = tmp_path / "out2"
    res = CliRunner().invoke(
        app,
        [
            "build",
            "kitti",
            str(raw),
            "--out",
            str(out2),
            "--width",
            "64",
            "--height",
            "32",
            "--manifest",
            str(user),
            "--no-progress",
        ],
    )
    assert res.exit_code == 0, res.output
    st = ShardStore(out2 / "kitti" / f"{b}.zarr")  # found under RAW without selection: a manifest drive
    assert st.split == "eigen_test" and st["frame_index"].tolist() == [1, 2]
    assert [e.sequence for e in read_index(out2)] == [b]
    res = CliRunner().invoke(
        app,
        [
            "build",
            "kitti",
            str(raw),
            "--out",
            str(out2),
            "--drive",
            a,
            "--split",
            "test",
            "--manifest",
            str(user),
            "--width",
            "64",
            "--height",
            "32",
            "--no-progress",
        ],
    )
    assert res.exit_code == 0, res.output
    assert {e.sequence: e.split for e in read_index(out2)} == {b: "eigen_test", a: "test"}
    bad = tmp_path / "bad.yaml"
    bad.write_text("kitti: [1, 2")
    res = CliRunner().invoke(app, ["build", "kitti", str(raw), "--out", str(out2), "--manifest", str(bad)])
    assert res.exit_code == 1 and "bad.yaml: not valid YAML" in res.output
    res = CliRunner().invoke(
        app, ["build", "kitti", str(raw), "--out", str(out2), "-s", "09", "--split", "x"]
    )
    assert res.exit_code == 1 and "--split applies to --drive stores" in res.output
