"""Byte identity of everything the toolkit writes, across refactors: record once, compare later.

Drives only the command-line tools (``selfodom-data``, ``selfodom-train``, ``selfodom-eval``), so the same
script runs against any version of the code. It writes, under ``--work``:

- ``kitti_real``: shards of the real KITTI sample (drive 2011_09_26_drive_0052, 20 frames) at 208x64;
- ``synth``: two synthetic KITTI drives (12 frames, 416x128) and their shards at 208x64;
- ``mvsec``: one synthetic MVSEC sequence (20 depth frames) and its shards;
- labels of all three from the small TorchScript depth model ``tests/data/identity_depth.ts``
  (arithmetic on the image, no convolution, so it is exact on any CPU);
- a tiny training run (coarse, 2 epochs of 4 windows) on the synthetic shards and the trajectory files
  ``selfodom-eval predict`` writes from it.

and prints one row per group: files, sha256 of the sorted (path, file sha256) list, and with
``--compare`` whether it equals the recorded value. ``--record F`` writes the JSON; ``--compare F``
exits 1 on any difference and lists the first differing files.

Run: ``python benchmarks/identity.py --compare tests/data/identity_v1.json`` (about 2 minutes).

Machines: the ``kitti_real`` group and its labels are the same on any machine (``tests/test_identity.py``
checks them, and that every array decodes to the values the 0.1 code wrote: ``kitti_real_values``). The
synthetic groups (and the trajectories trained on them) depend on the CPU through open3d's ray casting:
compare them on the machine that recorded them, or ``--record`` on yours first. The recorded file was
written on an AMD EPYC 2-core machine with shard format 3 (re-recorded deliberately for the per-chunk
crc32c; the trajectories trained on the stores did not change).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
REAL = Path(os.environ.get("SELFODOM_REAL_DATA", REPO.parent / "shared" / "real_data")) / "kitti_raw_sample"
# depth = 2 + 30 * mean_c(image) (m): exact float arithmetic, no convolution. A file, not code: a
# scripted module carries its Python source, so re-formatting this script would change the model's sha256.
MODEL = REPO / "tests" / "data" / "identity_depth.ts"
GROUPS = ("kitti_real_shards", "synth_shards", "mvsec_shards", "labels", "trajectories")


def sh(*args: str) -> None:
    r = subprocess.run(list(args), capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(
            f"command failed ({r.returncode}): {' '.join(args)}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
        )


def file_hashes(root: Path, include_labels: bool | None) -> dict[str, str]:
    """sha256 of every file under ``root`` (relative path -> hex); ``include_labels`` None = all,
    True = only ``labels/`` files, False = everything except them."""
    out = {}
    for p in sorted(root.rglob("*")):
        if not p.is_file():
            continue
        rel = p.relative_to(root).as_posix()
        in_labels = "/labels/" in f"/{rel}"
        if include_labels is None or in_labels == include_labels:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def digest(files: dict[str, str]) -> str:
    return hashlib.sha256("\n".join(f"{k} {v}" for k, v in sorted(files.items())).encode()).hexdigest()


def run(work: Path) -> dict[str, dict[str, str]]:
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    data, train, evaluate = "selfodom-data", "selfodom-train", "selfodom-eval"
    model = Path(shutil.copyfile(MODEL, work / "depth.ts"))
    groups: dict[str, dict[str, str]] = {g: {} for g in GROUPS}
    if (REAL / "2011_09_26" / "calib_cam_to_cam.txt").exists():
        sh(
            data,
            "build",
            "kitti",
            str(REAL),
            "--out",
            str(work / "kitti_real"),
            "--drive",
            "2011_09_26_drive_0052",
            "--width",
            "208",
            "--height",
            "64",
            "--no-progress",
        )
        sh(data, "label", str(work / "kitti_real"), "--depth-model", str(model), "--no-progress")
        groups["kitti_real_shards"] = file_hashes(work / "kitti_real", False)
        groups["labels"].update(
            {f"kitti_real/{k}": v for k, v in file_hashes(work / "kitti_real", True).items()}
        )
    sh(data, "synth", "kitti", str(work / "raw"), "--frames", "12", "--width", "416", "--height", "128")
    sh(
        data,
        "build",
        "kitti",
        str(work / "raw"),
        "--out",
        str(work / "synth"),
        "--width",
        "208",
        "--height",
        "64",
        "--no-progress",
    )
    sh(data, "label", str(work / "synth"), "--depth-model", str(model), "--no-progress")
    groups["synth_shards"] = file_hashes(work / "synth", False)
    groups["labels"].update({f"synth/{k}": v for k, v in file_hashes(work / "synth", True).items()})
    sh(data, "synth", "mvsec", str(work / "mvsec_raw"), "--n-frames", "20", "--no-progress")
    sh(data, "build", "mvsec", str(work / "mvsec_raw"), "--out", str(work / "mvsec"), "--no-progress")
    sh(data, "label", str(work / "mvsec"), "--depth-model", str(model), "--no-progress")
    groups["mvsec_shards"] = file_hashes(work / "mvsec", False)
    groups["labels"].update({f"mvsec/{k}": v for k, v in file_hashes(work / "mvsec", True).items()})
    sh(
        train,
        str(work / "synth"),
        "--config",
        str(REPO / "pipelines" / "demo.yaml"),
        "--stage",
        "coarse",
        "--out",
        str(work / "run"),
        "epochs_coarse=2",
        "epoch_size=4",
        "batch_size=2",
        "progress=false",
        "tensorboard=false",
        "export=false",
        "threads=1",
        "workers=0",
        "val_fraction=0",  # the 0.1 code trained on every window (demo.yaml now holds 10 % out)
        "coarse_t_init=paper",  # ... and started the coarse head at zero translation
    )
    sh(
        evaluate,
        "predict",
        str(work / "run"),
        str(work / "synth"),
        "--split",
        "test",
        "--out",
        str(work / "pred"),
        "--policy",
        "mean",
    )
    groups["trajectories"] = {
        k: v for k, v in file_hashes(work / "pred", None).items() if k.endswith((".txt", ".tum"))
    }
    return groups


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/selfodom_identity"))
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--record", type=Path, help="write the hashes to this JSON file")
    g.add_argument("--compare", type=Path, help="compare with the hashes recorded in this JSON file")
    args = ap.parse_args()
    groups = run(args.work)
    recorded = json.loads(args.compare.read_text())["groups"] if args.compare else {}
    bad = 0
    print(f"{'group':<20} {'files':>5}  {'sha256 (first 16)':<18} {'same as recorded' if recorded else ''}")
    for name, files in groups.items():
        same = ""
        if recorded:
            want = recorded.get(name, {})
            ok = want == files
            bad += not ok
            same = "yes" if ok else "NO"
            if not ok:
                diff = sorted(k for k in set(want) | set(files) if want.get(k) != files.get(k))
                same += f" ({len(diff)} files differ, e.g. {diff[:3]})"
        print(f"{name:<20} {len(files):>5}  {digest(files)[:16]:<18} {same}")
    if args.record:
        args.record.parent.mkdir(parents=True, exist_ok=True)
        # groups this script does not produce (kitti_real_values: recorded once with the 0.1 code) are kept
        kept = json.loads(args.record.read_text())["groups"] if args.record.exists() else {}
        out = {**{k: v for k, v in kept.items() if k not in groups}, **groups}
        args.record.write_text(json.dumps({"groups": out}, indent=1, sort_keys=True) + "\n")
        print(f"wrote {args.record}")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
