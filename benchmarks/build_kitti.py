"""Benchmark of ``selfodom-data build kitti``: frames/s, time per stage, and the decode floor, in one run.

    python benchmarks/build_kitti.py [--frames 24] [--real-root ../shared/real_data/kitti_raw_sample]

Rows (all single process unless stated):
- real sample (drive 0052, 20 frames of 1242x375) and one synthetic drive at full KITTI size (1242x375):
  build frames/s, seconds per frame of each stage (read+decode, projection, resize, write), and the floor =
  reading and decoding the same PNGs and .bin files alone (cv2.imread + the .bin read) on this machine.
- the synthetic drive again with format 2's codecs (no per-chunk crc32c): the checksum's cost.
- ``--workers 2`` on two synthetic sequences against ``--workers 1`` (wall clock of the whole build).
- the write path of one frame (codec alone, zarr's writer, the streaming writer; formats 1, 2 and 3), from
  ``shard_codecs.py``: where the ``write`` stage's time goes.
- the command as a user runs it (``selfodom-data build kitti RAW --out S --drive D --no-progress``, a
  fresh process each time: interpreter start, imports, planning, the frames, index and summary) against the
  same floor, beside what interpreter start and the command's imports cost alone, and ``--workers 1``
  against ``--workers 2`` on two drives through the command (``--sections cli`` runs only this).
Goals: build within 1.5x of the floor (wall, one worker) on the 160 real frames and the synthetic full-size
drive (issue 14), through the command too (issue 20); workers=2 close to 2x on two sequences where there are
cores to spare, never slower than one worker.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from selfodom_data.build.runner import usable_cpus
from selfodom_data.datasets.kitti.build import build_kitti
from selfodom_data.datasets.kitti.reader import open_drive, read_image, read_velodyne

REAL = Path(__file__).resolve().parent.parent.parent / "shared" / "real_data" / "kitti_raw_sample"


def make_long_raw(root: Path, real: Path, n: int, drives: list[str]) -> Path:
    """Drives of ``n`` frames cycling through the 20 real frames of 0052 (symlinks), 10 Hz OXTS clock."""
    import datetime as dt

    src = real / "2011_09_26" / "2011_09_26_drive_0052_sync"
    date_dir = root / "2011_09_26"
    date_dir.mkdir(parents=True, exist_ok=True)
    for f in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        if not (date_dir / f).exists():
            (date_dir / f).symlink_to(real / "2011_09_26" / f)
    t0 = dt.datetime(2011, 9, 26, 14, 19, 35)
    for name in drives:
        sync = date_dir / f"{name}_sync"
        if sync.exists():
            continue
        for sensor, ext in (("image_02", "png"), ("velodyne_points", "bin"), ("oxts", "txt")):
            (sync / sensor / "data").mkdir(parents=True)
            for i in range(n):
                (sync / sensor / "data" / f"{i:010d}.{ext}").symlink_to(
                    src / sensor / "data" / f"{i % 20:010d}.{ext}"
                )
        stamps = [
            (t0 + dt.timedelta(microseconds=103600 * i)).strftime("%Y-%m-%d %H:%M:%S.%f") + "000"
            for i in range(n)
        ]
        (sync / "oxts" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    return root


def floor_seconds(raw: Path, drive: str, repeats: int = 2) -> tuple[float, int]:
    """Best-of-``repeats`` seconds to read + decode every PNG and .bin with every sensor (and the count)."""
    d = open_drive(raw, drive)
    frames, _ = d.select_frames()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for f in frames:
            read_image(d.image_files[int(f)])
            read_velodyne(d.velo_files[int(f)])
        best = min(best, time.perf_counter() - t0)
    return best, len(frames)


def timed_build(raw: Path, out: Path, drives: list[str], workers: int = 1, repeats: int = 2):
    """Best-of-``repeats`` build (fresh output each time); returns (wall s, results, process CPU s)."""
    best, best_res, best_cpu = float("inf"), None, 0.0
    for _ in range(repeats):
        shutil.rmtree(out, ignore_errors=True)
        t0, c0 = time.perf_counter(), time.process_time()
        res = build_kitti(raw, out, drives=drives, workers=workers, progress=False, summary=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if wall < best:
            best, best_res, best_cpu = wall, res, cpu
    return best, best_res, best_cpu


@contextlib.contextmanager
def format2_codecs():
    """Write format 2's chunks (no crc32c) inside the block: the checksum's cost, same run."""
    from selfodom_data.shards import schema

    orig = schema.compressors
    schema.compressors = lambda *a: orig(*a)[:1]
    try:
        yield
    finally:
        schema.compressors = orig


def _seconds(cmd: list[str], repeats: int, before: Any = None) -> float:
    """Best-of-``repeats`` wall seconds of a fresh process running ``cmd`` (``before()`` runs first), after
    one untimed run (page cache). Python writes its bytecode as on a user's machine
    (``PYTHONDONTWRITEBYTECODE`` unset: with it set, an editable install compiles its modules on every run,
    0.03-0.07 s here)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    best = float("inf")
    for i in range(repeats + 1):
        if before is not None:
            before()
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        if i:
            best = min(best, time.perf_counter() - t0)
    return best


def cli_rows(
    raw: Path, drives: list[str], work: Path, repeats: int = 3, long: tuple[Path, str] | None = None
) -> tuple[list[dict], list[dict]]:
    """The command as users run it (a fresh process each time) against the decode floor of the same run;
    ``long``: (raw root, drive) of a longer drive for a second row (the fixed start-up cost amortised)."""
    exe = shutil.which("selfodom-data")
    if exe is None:
        raise SystemExit("selfodom-data is not on PATH: pip install -e . first")
    py = sys.executable
    out = work / "cli"
    fresh = lambda: shutil.rmtree(out, ignore_errors=True)  # noqa: E731
    start = _seconds([py, "-c", "pass"], repeats)
    mods = "selfodom_data.cli, selfodom_data.datasets.kitti.build, cv2, zarr"
    loader = "from selfodom_data.datasets.kitti.pykitti_raw import raw_loader; raw_loader()"  # as open_drive
    imports = _seconds([py, "-c", f"import {mods}; {loader}"], repeats)
    rows = []
    for root, drive, what in [(raw, drives[0], "synthetic"), *([(*long, "real frames")] if long else [])]:
        floor, n = floor_seconds(root, drive, repeats)
        cmd = [exe, "build", "kitti", str(root), "--out", str(out), "--no-progress", "--drive", drive]
        one = _seconds(cmd, repeats, fresh)
        rows.append(
            {
                "case": f"selfodom-data build kitti, {what}, {n} frames",
                "floor s": floor,
                "command s": one,
                "command/floor": one / floor,
                "interpreter start s": start,
                "imports s": imports - start,
                "rest s (frames, plan, index, summary)": one - imports,
                "rest/floor": (one - imports) / floor,
            }
        )
    base = [exe, "build", "kitti", str(raw), "--out", str(out), "--no-progress"]
    two = list(base)
    for d in drives:
        two += ["--drive", d]
    w1 = _seconds(two, repeats, fresh)
    w2 = _seconds([*two, "--workers", "2"], repeats, fresh)
    fresh()
    n = len(open_drive(raw, drives[0]).select_frames()[0])
    return rows, [speed_row(f"selfodom-data build kitti, 2 drives x {n} frames", w1, w2)]


def speed_row(case: str, w1: float, w2: float) -> dict:
    """One row of the workers comparison (wall seconds with 1 and 2 workers, the usable CPUs)."""
    return {"case": case, "workers=1 s": w1, "workers=2 s": w2, "speed-up": w1 / w2, "cpus": usable_cpus()}


def stage_row(name: str, res, wall: float, floor: float, n: int, cpu: float) -> dict:
    st = res.stages
    per = {k: 1e3 * v / n for k, v in st.items()}
    return {
        "case": name,
        "frames": n,
        "build f/s": n / wall,
        "floor f/s": n / floor,
        "build/floor (wall)": wall / floor,
        "build CPU/floor": cpu / floor,
        "read+decode ms": per["read_decode"],
        "projection ms": per["projection"],
        "resize ms": per["resize"],
        "write ms": per["write"],
        "setup+imu+pose ms": per["setup"] + per["imu_pose"],
    }


def print_table(rows: list[dict], title: str) -> None:
    cols = list(rows[0])
    print(f"\n{title}")
    print("| " + " | ".join(cols) + " |")
    print("|" + "|".join("---" for _ in cols) + "|")
    for r in rows:
        print("| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r.values()) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=200, help="frames per synthetic drive")
    ap.add_argument("--real-root", type=Path, default=REAL)
    ap.add_argument("--long", type=int, default=160, help="frames per sequence of the workers comparison")
    ap.add_argument("--workdir", type=Path, default=None, help="keep the data here (default: a temp dir)")
    ap.add_argument("--sections", default="inproc,cli,write", help="of inproc (stages, workers), cli, write")
    args = ap.parse_args()
    sections = set(args.sections.split(","))
    cv2.setNumThreads(1)  # per-core numbers
    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench_kitti_"))
    real = (args.real_root / "2011_09_26" / "calib_cam_to_cam.txt").exists()
    rows: list[dict] = []
    speed: list[dict] = []
    cli: list[dict] = []
    cli_speed: list[dict] = []
    try:
        from selfodom_data.synth.kitti import write_kitti_raw

        syn = work / "synth"
        drives = ["2011_09_26_drive_9001", "2011_09_26_drive_9002"]
        if not (syn / "2011_09_26" / f"{drives[1]}_sync").exists():
            t0 = time.perf_counter()
            write_kitti_raw(syn, drives=drives, n_frames=args.frames, overwrite=True)
            print(f"synthetic drives written in {time.perf_counter() - t0:.1f} s")
        if "inproc" in sections:
            rows, speed = inproc_rows(args, work, syn, drives, real)
        if "cli" in sections:
            long = None
            if real:
                long = (make_long_raw(work / "long", args.real_root, 400, ["2011_09_26_drive_0154"]),
                        "2011_09_26_drive_0154")  # fmt: skip
            cli, cli_speed = cli_rows(syn, drives, work, long=long)
    finally:
        if args.workdir is None:
            shutil.rmtree(work, ignore_errors=True)
    if rows:
        print_table(
            rows,
            "Build vs decode floor (one process, reader/main/writer threads overlap; best of 2; "
            "stage ms per frame summed over threads; CPU = process CPU time)",
        )
        print_table(speed, "--workers 2 vs 1 in one process (wall clock incl. worker start, best of 2)")
    if cli:
        print_table(cli, "The command as users run it (fresh process, best of 3) vs the decode floor")
        print_table(cli_speed, "--workers 2 vs 1 through the command (best of 3)")
    if real and "write" in sections:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from shard_codecs import frames, write_paths

        tmp = Path(tempfile.mkdtemp(prefix="bench_write_"))
        try:
            wrows = write_paths(frames(args.real_root, 64, tmp), tmp)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        print_table(wrows, "Write path of one real frame at 832x256 (image + lidar_depth), ms, one thread")
    print(f"\nnumpy {np.__version__}, opencv {cv2.__version__}")


def inproc_rows(
    args: argparse.Namespace, work: Path, syn: Path, drives: list[str], real: bool
) -> tuple[list[dict], list[dict]]:
    """Stage rows of the in-process build (real sample, synthetic, format 2, 160 real frames) and the
    ``workers`` comparison in one process."""
    rows, speed = [], []
    if real:
        drive = "2011_09_26_drive_0052"
        floor, n = floor_seconds(args.real_root, drive)
        wall, res, cpu = timed_build(args.real_root, work / "real", [drive])
        rows.append(stage_row("real 0052 1242x375 -> 832x256", res[0], wall, floor, n, cpu))
    floor, n = floor_seconds(syn, drives[0])
    wall, res, cpu = timed_build(syn, work / "s1", drives[:1])
    rows.append(stage_row("synthetic 1242x375 -> 832x256", res[0], wall, floor, n, cpu))
    with format2_codecs():
        wall, res, cpu = timed_build(syn, work / "s2", drives[:1])
    rows.append(stage_row("  the same, format 2 (no chunk crc32c)", res[0], wall, floor, n, cpu))
    w1, _, _ = timed_build(syn, work / "w1", drives, workers=1)
    w2, _, _ = timed_build(syn, work / "w2", drives, workers=2)
    speed.append(speed_row(f"2 synthetic sequences x {n} frames", w1, w2))
    if real:
        long_drives = ["2011_09_26_drive_0152", "2011_09_26_drive_0153"]
        raw = make_long_raw(work / "long", args.real_root, args.long, long_drives)
        floor, n = floor_seconds(raw, long_drives[0])
        wall, res, cpu = timed_build(raw, work / "l0", long_drives[:1])
        rows.append(stage_row(f"real frames x {n} (3 blocks of 64)", res[0], wall, floor, n, cpu))
        w1, _, _ = timed_build(raw, work / "l1", long_drives, workers=1)
        w2, _, _ = timed_build(raw, work / "l2", long_drives, workers=2)
        speed.append(speed_row(f"2 real-frame sequences x {args.long} frames", w1, w2))
    return rows, speed


if __name__ == "__main__":
    main()
