"""The split-leakage guard: the pure rule, the manifest's own splits (quiet), a ``--drive … --split train``
store overlapping test sequence 09's raw frames (refused, one line naming both), build and label commands.

Stores are tiny (12 frames, ShardWriter via ``label_fixtures.make_store``) with the attributes the KITTI
builder writes (``raw_drive``, ``frame_index``); the build test plans jobs on a raw root of empty drive
folders (the guard refuses before any frame is read).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from label_fixtures import make_store
from typer.testing import CliRunner

from selfodom_data.build.runner import check_build_leakage, planned_use
from selfodom_data.datasets.kitti import facts as kitti_facts
from selfodom_data.manifest import load_manifest
from selfodom_data.shards import (
    LeakageError,
    LeakageWarning,
    RawUse,
    ShardStore,
    check_split_leakage,
    find_overlaps,
)
from selfodom_data.shards.leakage import overlap, raw_source, store_use, trains

D09 = "2011_09_30_drive_0033"  # odometry 09 (test): frames 0..1590
D10 = "2011_09_30_drive_0034"  # odometry 10 (test): frames 0..1200
#: The 32 raw drives of monodepth2's eigen_zhou train list (facts report B3).
EIGEN_ZHOU_TRAIN = [
    f"2011_{d}"
    for d in (
        "09_26_drive_0001 09_26_drive_0005 09_26_drive_0011 09_26_drive_0014 09_26_drive_0015 "
        "09_26_drive_0017 09_26_drive_0018 09_26_drive_0019 09_26_drive_0022 09_26_drive_0028 "
        "09_26_drive_0032 09_26_drive_0035 09_26_drive_0039 09_26_drive_0051 09_26_drive_0057 "
        "09_26_drive_0061 09_26_drive_0070 09_26_drive_0079 09_26_drive_0087 09_26_drive_0091 "
        "09_26_drive_0095 09_26_drive_0104 09_26_drive_0113 09_28_drive_0001 09_29_drive_0004 "
        "09_29_drive_0026 09_30_drive_0020 09_30_drive_0028 09_30_drive_0033 09_30_drive_0034 "
        "10_03_drive_0034 10_03_drive_0042"
    ).split()
]


def kitti_store(root, seq, drive, frames, split):
    return make_store(
        root,
        seq,
        n=len(frames),
        frame_index=np.asarray(frames),
        split=split,
        attrs={"raw_drive": drive, "source": f"{drive}_sync"},
    )


# ------------------------------------------------------------------------------------------- pure rule
def test_overlap_rule():
    test = RawUse("sequence kitti/09", "test", D09, 0, 1590)
    tr = RawUse("store a", "train", D09, frames=np.arange(1585, 1600), times=np.zeros(15))
    o = overlap(tr, test)
    assert (o.first, o.last, o.count, o.unit) == (1585, 1590, 6, "frame")
    assert (
        "train store a uses raw frames 1585..1590 of 2011_09_30_drive_0033 (6 frames) inside test "
        in o.message
    )
    assert overlap(RawUse("b", "train", D09, frames=np.arange(1591, 1594)), test) is None  # after the range
    assert overlap(RawUse("c", "train", D10, frames=np.arange(5)), test) is None  # other drive
    planned = overlap(RawUse("job", "train", D09, 0, math.inf, planned=True), test)
    assert (planned.first, planned.last, planned.count) == (0, 1590, 1591) and "would use" in planned.message
    mv_test = RawUse("store n3", "test", "mvsec/outdoor_night3", 100.0, 200.0, "s")
    mv = RawUse(
        "store n3b",
        "train",
        "mvsec/outdoor_night3",
        frames=np.arange(3),
        times=np.array([50.0, 150.0, 250.0]),
    )
    m = overlap(mv, mv_test)
    assert (m.first, m.last, m.count, m.unit) == (
        150.0,
        150.0,
        1,
        "s",
    ) and "frame times 150.000..150.000 s" in m.message
    assert trains("train", None) and trains("val", None) and not trains("unassigned", None)
    assert not trains("test", None) and trains("unassigned", ["train", "unassigned"])
    K = {"dataset": "kitti"}
    assert raw_source({**K, "raw_drive": D09}) == D09 and raw_source({**K, "source": f"{D09}_sync"}) == D09
    assert raw_source({"raw_drive": D09}) is None  # no dataset, no raw_source attribute: not checked
    # a store that names its raw source itself (any dataset, e.g. a ROS bag recording)
    own = {"dataset": "anything", "raw_source": "rosbag/run1", "raw_unit": "s"}
    assert raw_source(own) == "rosbag/run1"
    assert raw_source({"source": "synthetic", "dataset": "kitti"}) is None
    assert (
        raw_source({"dataset": "mvsec", "source": "mvsec", "sequence": "outdoor_day1"})
        == "mvsec/outdoor_day1"
    )


def test_manifest_own_splits_are_quiet_and_eigen_train_hits_09_10():
    mf = load_manifest()
    ranges = mf.split_ranges()
    train = [u for u in ranges if trains(u.split, None)]
    test = mf.split_ranges(["test"])
    assert {u.label.split()[1] for u in test} >= {"kitti/09", "kitti/10", "mvsec/outdoor_night3"}
    assert find_overlaps(train, test) == []
    # an Eigen-style list of raw drives, all frames, as training drives: exactly 09 and 10 leak
    assert len(EIGEN_ZHOU_TRAIN) == 32
    eigen = [RawUse(f"drive {d}", "train", d, 0, math.inf, planned=True) for d in EIGEN_ZHOU_TRAIN]
    hits = find_overlaps(eigen, test)
    assert sorted(o.test.label.split()[1] for o in hits) == ["kitti/09", "kitti/10"]
    assert {o.train.source for o in hits} == {D09, D10}


# --------------------------------------------------------------------------------------- stores + guard
def test_drive_store_overlapping_09_is_refused(tmp_path):
    root = tmp_path / "sh"
    kitti_store(root, "09", D09, np.arange(0, 12), "test")
    kitti_store(root, "00", "2011_10_03_drive_0027", np.arange(0, 12), "train")
    make_store(root, "fixture", seed=1)  # no raw source: not checked
    mf = load_manifest()
    assert check_split_leakage(root, reference=mf.split_ranges()) == []  # the manifest's own splits: quiet
    leak = kitti_store(root, D09, D09, np.arange(5, 17), "train")  # build kitti --drive ... --split train
    with pytest.raises(LeakageError) as e:
        check_split_leakage(root)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(
        f"split leakage: train store kitti/{D09} ({leak}) uses raw frames 5..11 of {D09} (7 frames) inside "
        f"test store kitti/09 ({root / 'kitti' / '09.zarr'}) (frames 0..11)"
    )
    assert msg.endswith(
        "override with --allow-leakage (training: allow_leakage=true, recorded in the run's metadata)"
    )
    # the manifest alone catches it too (test store not built), naming the manifest entry
    (root / "kitti" / "09.zarr").rename(tmp_path / "09_aside.zarr")
    from selfodom_data.shards import rebuild_index

    rebuild_index(root)
    with pytest.raises(
        LeakageError,
        match=r"\(12 frames\) inside test sequence kitti/09 \(data_manifest\.yaml "
        r"kitti\.sequences\.09\) \(frames 0\.\.1590\)",
    ):
        check_split_leakage(root, reference=mf.split_ranges())
    # not a training split for this run -> quiet; allowed -> warning + the list for the run's metadata
    assert check_split_leakage(root, train_splits=["val"], reference=mf.split_ranges()) == []
    with pytest.warns(LeakageWarning, match=r"split leakage: .* \(allowed\)"):
        got = check_split_leakage(root, reference=mf.split_ranges(), allow=True)
    assert len(got) == 1 and got[0].count == 12 and got[0].train.label.endswith(f"({leak})")
    with pytest.raises(LeakageError, match=r"the run trains on test split\(s\) \['test'\] of "):
        check_split_leakage(root, train_splits=["train", "test"])


def test_mvsec_by_time_and_by_manifest_frames(tmp_path):
    attrs = {"source": "mvsec"}
    a = ShardStore(make_store(tmp_path / "a", "outdoor_night3", dataset="mvsec", split="test", attrs=attrs))
    b = ShardStore(
        make_store(
            tmp_path / "b",
            "outdoor_night3",
            dataset="mvsec",
            split="train",
            attrs=attrs,
            frame_index=np.arange(20, 32),
        )
    )
    ua, ub = store_use(a), store_use(b)
    assert ua.unit == "s" and ua.source == "mvsec/outdoor_night3"
    assert [o.count for o in find_overlaps([ub], [ua])] == [12]  # same clock: every frame time
    hits = find_overlaps([ub], load_manifest().split_ranges(["test"]))
    assert [(o.first, o.last, o.count) for o in hits] == [(25, 31, 7)]  # manifest GT frames 25..5428


# ----------------------------------------------------------------------------------------------- build
def fake_raw(root, drives):
    for d in drives:
        (root / d[:10] / f"{d}_sync").mkdir(parents=True)
    return root


def test_build_guard_on_planned_jobs(tmp_path):
    from selfodom_data.datasets.kitti.build import plan_jobs
    from selfodom_data.datasets.mvsec.build import MvsecJob

    mf = load_manifest()
    seqs = kitti_facts.sequences(mf)
    raw = fake_raw(tmp_path / "raw", [s.drive for s in seqs.values() if s.split != "excluded"])
    out = tmp_path / "out"
    jobs = plan_jobs(raw, out, manifest=mf)  # every manifest sequence: quiet
    assert len(jobs) == 10 and check_build_leakage(jobs, out, reference=mf.split_ranges()) == []
    leak = plan_jobs(raw, out, drives=[D09], split="train", manifest=mf)
    with pytest.raises(
        LeakageError, match=rf"train kitti/{D09} \(to be built at .*\) would use raw frames 0\.\.1590"
    ):
        check_build_leakage(leak, out, reference=mf.split_ranges())
    assert not out.exists()  # refused before anything was written
    # the same drive as a test store is not leakage; kept training stores are checked against new test jobs
    assert check_build_leakage(plan_jobs(raw, out, drives=[D09], split="test", manifest=mf), out) == []
    kitti_store(out, "old", D10, np.arange(1195, 1207), "train")
    with pytest.raises(
        LeakageError, match=r"train store kitti/old .* raw frames 1195\.\.1200 .* test kitti/10 \(to be"
    ):
        check_build_leakage(plan_jobs(raw, out, sequences=["10"], manifest=mf), out)
    # MVSEC: a job of the test recording as train (a user manifest) against the packaged manifest
    job = MvsecJob(
        sequence="outdoor_night3",
        split="train",
        out=str(out),
        root=str(raw),
        width=8,
        height=8,
        config=mf.section("mvsec"),
    )
    u = planned_use(job)
    assert (u.source, u.start, u.end) == ("mvsec/outdoor_night3", 25, 5428)
    with pytest.raises(LeakageError, match="inside test sequence mvsec/outdoor_night3"):
        check_build_leakage([job], out, reference=mf.split_ranges())


def test_cli_build_and_label_refuse(tmp_path):
    from selfodom_data.cli import app

    runner = CliRunner()
    raw = fake_raw(tmp_path / "raw", [D09])
    out = tmp_path / "out"
    args = [
        "build",
        "kitti",
        str(raw),
        "--out",
        str(out),
        "--drive",
        D09,
        "--split",
        "train",
        "--no-progress",
    ]
    res = runner.invoke(app, args)
    assert res.exit_code == 1
    line = res.output.strip()
    assert "\n" not in line and line.startswith(f"error: split leakage: train kitti/{D09}")
    assert "inside test sequence kitti/09 (data_manifest.yaml kitti.sequences.09)" in line
    assert not (out / "kitti").exists()
    res = runner.invoke(app, [*args, "--allow-leakage"])  # goes on (and fails on the empty drive folder)
    assert "warning: split leakage:" in res.output and "(allowed by --allow-leakage)" in res.output
    assert res.exit_code == 1 and "error: split leakage" not in res.output
    # label: a training store inside 09's frames is refused before labelling
    root = tmp_path / "sh"
    kitti_store(root, D09, D09, np.arange(0, 12), "train")
    model = tmp_path / "m.ts"
    from label_fixtures import ConstDepth, save

    save(ConstDepth(1.0), model)
    res = runner.invoke(app, ["label", str(root), "--depth-model", str(model), "--no-progress"])
    assert res.exit_code == 1 and "error: split leakage: train store kitti/" in res.output
    assert not ShardStore(root / "kitti" / f"{D09}.zarr").has_labels
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = runner.invoke(
            app,
            [
                "label",
                str(root),
                "--depth-model",
                str(model),
                "--allow-leakage",
                "--min-points",
                "50",
                "--no-progress",
            ],
        )
    assert res.exit_code == 0, res.output
    assert (
        "(allowed by --allow-leakage)" in res.output and ShardStore(root / "kitti" / f"{D09}.zarr").has_labels
    )
