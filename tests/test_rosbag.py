"""ROS bag builds (``selfodom-data build rosbag``) of a synthetic recording against its exact truth: the ROS1
bag and the same recording as mcap give byte-identical stores; header stamps, IMU, poses, the undistorted
image and LIDAR depth match the truth to the KITTI tests' tolerances; the clock choice, a recording
without ground truth, CompressedImage + equidistant + tf, and bad inputs (one line naming the file, no
store)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import yaml
from image_checks import best_shift
from typer.testing import CliRunner

from selfodom_data.geometry import inverse, rebase
from selfodom_data.shards import ShardStore, read_index

N = 10


def tree_hashes(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def rec():
    from selfodom_data.synth.rig import record

    return record(N, seed=3, scale=0.5, lidar=True, stereo=False)


@pytest.fixture(scope="module")
def bags(rec, tmp_path_factory):
    from selfodom_data.datasets.rosbag.build import build_rosbag
    from selfodom_data.datasets.rosbag.synth import write_rosbag
    from selfodom_data.synth.rig import rig_world

    raw = tmp_path_factory.mktemp("bags")
    ros1, mcap = write_rosbag(raw, "run", recording=rec, formats=("ros1", "mcap"))
    outs = {}
    for name, bag in (("ros1", ros1), ("mcap", mcap)):
        outs[name] = tmp_path_factory.mktemp(f"shards_{name}")
        build_rosbag([bag], outs[name], rig=raw / "rig.yaml", progress=False, summary=False)
    truth = dict(np.load(raw / "synth_truth" / "run.npz"))
    world, traj = rig_world(rec.seed, rec.duration)
    return raw, outs, ShardStore(outs["ros1"] / "rosbag" / "run.zarr"), truth, world, traj


def render(world, store: ShardStore, truth, k: int):
    T = truth["T_world_imu_cam"][k] @ inverse(store["T_cam_imu"])
    rgb, depth = world.render_camera(T, store["intrinsics"], store.attrs["width"], store.attrs["height"])
    return rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114]), depth


def test_ros1_and_mcap_builds_are_byte_identical(bags):
    _, outs, s, _, _, _ = bags
    a, b = tree_hashes(outs["ros1"]), tree_hashes(outs["mcap"])
    assert len(a) > 20 and a == b
    assert [(e.dataset, e.sequence, e.split) for e in read_index(outs["ros1"])] == [
        ("rosbag", "run", "train")
    ]


def test_header_clock_windows_and_attrs(bags):
    _, _, s, truth, _, _ = bags
    t = (truth["t0_ns"] + np.round(truth["t_cam"] * 1e9).astype(np.int64)) / 1e9
    np.testing.assert_allclose(s["timestamp"], t, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(s["window_start"], np.arange(N - 5 + 1))
    a = s.attrs
    assert a["raw_source"] == "rosbag/run" and a["raw_unit"] == "s" and a["stamps"] == "header"
    assert a["has_ground_truth"] and a["pose_source"] == "/ground_truth/pose"
    assert a["lidar_source"] == "/velodyne_points" and "lidar" in a["depth_reference"]
    np.testing.assert_allclose(s["T_cam_imu"], truth["T_cam0_imu"], atol=1e-12)


def test_imu_matches_the_analytic_readings(bags):
    _, _, s, truth, _, traj = bags
    imu, it, valid = s["imu"], s["imu_timestamp"], s["imu_valid"]
    assert imu.shape == (N - 1, 11, 6) and valid.all()
    exact = traj.imu((it - truth["t0_ns"] / 1e9).ravel())
    R = truth["T_traj_imu"][:3, :3].T
    exact = np.concatenate([exact[:, :3] @ R.T, exact[:, 3:] @ R.T], axis=1).reshape(imu.shape)
    err = np.abs(imu - exact).max(axis=(0, 1))
    assert np.all(err[:3] < 5e-3) and np.all(err[3:] < 1e-4), err


def test_pose_matches_truth(bags):
    _, _, s, truth, _, _ = bags
    expect = rebase(truth["T_world_imu_cam"] @ inverse(s["T_cam_imu"])[None])
    np.testing.assert_allclose(s["pose"], expect, atol=1e-5)
    assert np.linalg.norm(expect[-1, :3, 3]) > 1.0


def test_lidar_depth_matches_the_rendered_truth(bags):
    """Scans at every other image (10 Hz): the odd frames take a scan 50 ms away, moved through the pose."""
    _, _, s, truth, world, _ = bags
    lid = s["lidar_depth"]
    rel = {0: [], 1: []}
    for k in range(N):
        _, true = render(world, s, truth, k)
        m = (lid[k] > 0) & (true > 0)
        assert m.sum() > 500
        rel[k % 2].append((lid[k][m] - true[m]) / true[m])
    for parity, r in rel.items():
        r = np.concatenate(r)
        assert np.median(np.abs(r)) < 0.01 and np.percentile(np.abs(r), 90) < 0.04, parity
    assert s.attrs["depth_time_offset_max_s"] == pytest.approx(0.05, abs=1e-6)


def test_image_is_the_declared_camera(bags):
    _, _, s, truth, world, _ = bags
    for k in (0, N - 1):
        g, _ = render(world, s, truth, k)
        shift, corr = best_shift(s["image"][k, ..., 0], g)
        assert shift == (0, 0) and corr > 0.5, (k, shift, corr)


def _rig(raw: Path, tmp: Path, **change) -> Path:
    doc = yaml.safe_load((raw / "rig.yaml").read_text())
    for k, v in change.items():
        if v is None:
            doc.pop(k, None)
        else:
            doc[k] = v
    p = tmp / "rig.yaml"
    p.write_text(yaml.safe_dump(doc))
    (tmp / "camchain-imucam.yaml").write_text((raw / "camchain-imucam.yaml").read_text())
    return p


def test_bag_clock_is_the_receive_time(bags, tmp_path):
    from selfodom_data.datasets.rosbag.build import build_rosbag
    from selfodom_data.datasets.rosbag.synth import LATENCY_NS

    raw, _, s, _, _, _ = bags
    r = build_rosbag(
        [raw / "run.bag"],
        tmp_path / "s",
        rig=_rig(raw, tmp_path, stamps="bag"),
        progress=False,
        summary=False,
    )
    b = ShardStore(r[0].path)
    lag = b["timestamp"] - s["timestamp"]
    assert b.attrs["stamps"] == "bag" and np.all(np.abs(lag - LATENCY_NS["image"] / 1e9) <= 0.0031)


def test_without_ground_truth_it_builds_for_training_and_says_so(bags, tmp_path):
    from selfodom_data.datasets.rosbag.build import build_rosbag

    raw, _, s, _, _, _ = bags
    rig = _rig(raw, tmp_path, ground_truth=None)
    res = build_rosbag([raw / "run.bag"], tmp_path / "s", rig=rig, progress=False, summary=False)
    b = ShardStore(res[0].path)
    assert b.n_frames == N and not b.attrs["has_ground_truth"]
    np.testing.assert_array_equal(b["pose"], np.tile(np.eye(4), (N, 1, 1)))
    assert "evaluation needs poses" in b.attrs["pose_source"]
    assert any("evaluation needs poses" in w for w in res[0].warnings)
    assert (b["lidar_depth"] > 0).any() and "no ground truth" in b.attrs["depth_motion"]


def test_compressed_equidistant_tf_recording(tmp_path):
    from selfodom_data.datasets.rosbag.build import build_rosbag
    from selfodom_data.datasets.rosbag.synth import write_rosbag
    from selfodom_data.synth.rig import record, rig_world

    rec = record(4, seed=5, scale=0.5, camera_model="equidistant", lidar=False, stereo=False)
    (bag,) = write_rosbag(tmp_path, "fish", recording=rec, formats=("db3",), compressed=True, gt="tf")
    res = build_rosbag([bag], tmp_path / "s", rig=tmp_path / "rig.yaml", progress=False, summary=False)
    s = ShardStore(res[0].path)
    assert (
        s.attrs["camera_message"] == "sensor_msgs/msg/CompressedImage"
        and "equidistant" in s.attrs["rectification"]
    )
    assert not s["lidar_depth"].any() and s.attrs["lidar_source"] == "none"
    truth = dict(np.load(tmp_path / "synth_truth" / "fish.npz"))
    np.testing.assert_allclose(
        s["pose"], rebase(truth["T_world_imu_cam"] @ inverse(s["T_cam_imu"])[None]), atol=1e-5
    )
    world, _ = rig_world(rec.seed, rec.duration)
    g, _ = render(world, s, truth, 1)
    assert best_shift(s["image"][1, ..., 0], g)[0] == (0, 0)


def _cli(*args):
    from selfodom_data.cli import app

    return CliRunner().invoke(app, list(map(str, args)))


@pytest.mark.parametrize("case", ["missing_topic", "wrong_type", "unsorted", "no_T_cam_imu", "truncated"])
def test_bad_input_is_one_line_and_leaves_no_store(bags, rec, tmp_path, case):
    from selfodom_data.datasets.rosbag.synth import write_bag

    raw = bags[0]
    bag, rig = raw / "run.bag", _rig(raw, tmp_path)
    if case == "missing_topic":
        rig = _rig(raw, tmp_path, imu={"topic": "/imu9"})
        want = f"{bag}: no topic /imu9 (imu in rig.yaml"
    elif case == "wrong_type":
        rig = _rig(raw, tmp_path, imu={"topic": "/cam0/image_raw"})
        want = f"{bag}: topic /cam0/image_raw is sensor_msgs/msg/Image, the imu must be sensor_msgs/msg/Imu"
    elif case == "unsorted":

        def swap_imu_stamps(msgs):  # header stamps of IMU messages 8 and 9 swapped, bag order kept
            imu = [m for _, topic, _, m in msgs if topic == "/imu0"]
            imu[7].header, imu[8].header = imu[8].header, imu[7].header

        bag = write_bag(tmp_path / "unsorted.bag", "ros1", rec, edit=swap_imu_stamps)
        want = f"{bag}: /imu0: header stamps not sorted (message 9"
    elif case == "no_T_cam_imu":
        cc = tmp_path / "camchain-imucam.yaml"
        doc = yaml.safe_load(cc.read_text())
        del doc["cam0"]["T_cam_imu"]
        cc.write_text(yaml.safe_dump(doc))
        want = f"{cc}: calibration key cam0.T_cam_imu missing"
    else:
        data = bag.read_bytes()
        bag = tmp_path / "truncated.bag"
        bag.write_bytes(data[: len(data) // 2])
        want = f"{bag}: "
    r = _cli("build", "rosbag", bag, "--config", rig, "--out", tmp_path / "out", "--no-progress")
    assert r.exit_code == 1, r.output
    err = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and want in err[0], r.output
    assert not list((tmp_path / "out").rglob("zarr.json"))
