"""KITTI build on a synthetic drive (selfodom_data.synth.kitti) against its exact ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from selfodom_data.build import run_job
from selfodom_data.datasets.kitti.build import SequenceJob, build_kitti
from selfodom_data.datasets.kitti.reader import open_drive, read_velodyne
from selfodom_data.geometry import one_based_to_centre, rebase, resize_sparse_depth, scale_intrinsics
from selfodom_data.projection import project_to_depth
from selfodom_data.shards import ShardStore, read_index

DRIVE = "2011_09_26_drive_9001"  # a manifest synthetic drive (split train)
SRC_W, SRC_H, OUT_W, OUT_H, N = 414, 125, 276, 84, 8
# Renderer and builder both follow KITTI/monodepth2 (0-based pixel c centred at u = c + 1,
# docs/conventions.md), so truth pixel c is the builder's pixel c; a shift of 1 must be clearly worse.
SYNTH_PIXEL_SHIFT = 0


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from selfodom_data.synth.kitti import write_kitti_raw

    raw = tmp_path_factory.mktemp("synth_raw")
    write_kitti_raw(raw, drives=[DRIVE], n_frames=N, width=SRC_W, height=SRC_H, seed=0, gap=True)
    out = tmp_path_factory.mktemp("synth_shards")
    res = build_kitti(raw, out, width=OUT_W, height=OUT_H, progress=False, summary=False)  # no selection
    truth = dict(np.load(raw / "synth_truth" / f"{DRIVE}.npz"))
    return raw, out, res, ShardStore(res[0].path), truth


def shifted(depth: np.ndarray, k: int) -> np.ndarray:
    """Truth depth re-indexed to the builder's pixels: out[r, c] = depth[r + k, c + k] (0 outside)."""
    out = np.zeros_like(depth)
    h, w = depth.shape[-2:]
    out[..., : h - k, : w - k] = depth[..., k:, k:]
    return out


def test_default_selection_attrs_clock_windows(synth):
    _, out, res, s, truth = synth
    assert [r.sequence for r in res] == [DRIVE] and res[0].status == "built"
    assert [(e.sequence, e.split) for e in read_index(out)] == [(DRIVE, "train")]
    a = s.attrs
    assert a["imu_source"] == "oxts_extract_100hz" and a["timestamp_source"] == "image_02/timestamps.txt"
    assert a["pose_source"] == "oxts" and (a["width"], a["height"]) == (OUT_W, OUT_H)
    np.testing.assert_allclose(s["timestamp"], truth["timestamp"], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(s["frame_index"], np.arange(N))
    np.testing.assert_array_equal(s["window_start"], np.arange(N - 5 + 1))
    np.testing.assert_allclose(s["T_cam_imu"], truth["T_cam2_imu"], atol=1e-12)
    K = scale_intrinsics(one_based_to_centre(truth["K_cam2"]), OUT_W / SRC_W, OUT_H / SRC_H)
    np.testing.assert_allclose(s["intrinsics"], K, rtol=1e-12)


def test_lidar_depth_agrees_with_truth_depth(synth):
    raw, _, _, s, truth = synth
    lid = s["lidar_depth"]
    assert (lid > 0).sum(axis=(1, 2)).min() > 0.2 * OUT_W * OUT_H
    # truth carried to the output by the same rule (nearest of the source pixels of each output pixel)
    carried = shifted(truth["depth_cam2"], SYNTH_PIXEL_SHIFT)
    tru = np.stack([resize_sparse_depth(d, (OUT_H, OUT_W)) for d in carried])
    m = (lid > 0) & (tru > 0)
    rel = (lid[m] - tru[m]) / tru[m]
    assert np.median(np.abs(rel)) < 0.01 and np.percentile(np.abs(rel), 90) < 0.04
    assert np.percentile(rel, 5) > -0.02  # the nearest of all pixels is never much farther than a return
    # at the source resolution every return sits on the true surface of its pixel's ray
    d = open_drive(raw, DRIVE)
    M = d.calib.P_rect_02 @ d.calib.T_rect0_velo
    errs = {0: [], 1: []}
    for i in range(0, N, 3):
        src = project_to_depth(read_velodyne(d.velo_files[i]), M, SRC_H, SRC_W)
        for k in errs:
            t = shifted(truth["depth_cam2"][i], k)
            mm = (src > 0) & (t > 0)
            errs[k].append(np.abs(src[mm] - t[mm]) / t[mm])
    e = {k: np.concatenate(v) for k, v in errs.items()}
    assert np.median(e[SYNTH_PIXEL_SHIFT]) < 0.005
    assert np.median(e[SYNTH_PIXEL_SHIFT]) < np.median(e[1 - SYNTH_PIXEL_SHIFT])  # the convention shows


def test_imu_matches_analytic_readings_and_gap(synth):
    from selfodom_data.synth.scene import Trajectory

    _, _, _, s, truth = synth
    imu, it, valid = s["imu"], s["imu_timestamp"], s["imu_valid"]
    assert imu.shape == (N - 1, 11, 6)
    np.testing.assert_array_equal(it[:, 0], s["timestamp"][:-1])
    np.testing.assert_array_equal(it[:, -1], s["timestamp"][1:])
    t_rel = it - truth["timestamp"][0] + truth["time"][0]  # trajectory time
    exact = Trajectory(int(truth["drive_seed"])).imu(t_rel.ravel()).reshape(imu.shape)
    err = np.abs(imu[valid] - exact[valid]).max(axis=(0, 1))
    assert np.all(err[:3] < 5e-3) and np.all(err[3:] < 1e-4), err  # linear interpolation of 100 Hz
    # the removed stretch of extract OXTS (truth imu_gap, trajectory time) invalidates overlapping intervals
    g0, g1 = truth["imu_gap"]
    t0, t1 = truth["time"][:-1], truth["time"][1:]
    np.testing.assert_array_equal(valid, ~((t0 < g1) & (t1 > g0)))
    assert (~valid).sum() >= 1 and valid.sum() >= 1


def test_pose_matches_truth(synth):
    _, _, _, s, truth = synth
    expect = rebase(truth["T_world_cam2"])
    np.testing.assert_allclose(s["pose"], expect, atol=1e-5)
    assert np.linalg.norm(expect[-1, :3, 3]) > 1.0  # the camera really moved


def test_odometry_pose_source(synth, tmp_path):
    """Official-style cam0 poses (from the truth) -> image_02 poses through the x-offset T2."""
    raw, _, _, _, truth = synth
    P = truth["P_rect_02"]
    T2 = np.eye(4)
    T2[0, 3] = P[0, 3] / P[0, 0]
    Twc0 = truth["T_world_cam2"] @ T2  # T_world_cam0 = T_world_cam2 · T_cam2_cam0
    Twc0 = np.linalg.inv(Twc0[0]) @ Twc0
    (tmp_path / "poses").mkdir()
    (tmp_path / "poses" / "09.txt").write_text(
        "".join(" ".join(f"{v:.12e}" for v in T[:3].ravel()) + "\n" for T in Twc0)
    )
    job = SequenceJob(
        raw_root=str(raw),
        out=str(tmp_path / "out"),
        sequence="09",
        drive=DRIVE,
        split="test",
        start=0,
        end=None,
        width=OUT_W,
        height=OUT_H,
        window=3,
        stride=2,
        imu_samples=6,
        odometry_pose_file=str(tmp_path / "poses" / "09.txt"),
    )
    res = run_job(job)
    assert res.status == "built", res.error
    s = ShardStore(res.path)
    assert s.attrs["pose_source"] == "odometry_poses"
    np.testing.assert_allclose(s["pose"], rebase(truth["T_world_cam2"]), atol=1e-8)
    np.testing.assert_array_equal(s["window_start"], [0, 2, 4])
    assert s.array("imu").shape == (N - 1, 6, 6)
