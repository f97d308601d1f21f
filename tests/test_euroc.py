"""EuRoC build on a synthetic ASL folder (selfodom_data.datasets.euroc.synth) against its exact truth:
frame clock, IMU, poses, the rectified image, stereo depth (median |rel err| <= 3 % on the kept pixels; eps
from it within 2 % of eps from the true depth), ``--depth none``, and bad inputs (one line, no store)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from image_checks import best_shift
from typer.testing import CliRunner

from selfodom_data.geometry import inverse, rebase
from selfodom_data.labels.eps import frame_ratios
from selfodom_data.shards import ShardStore, read_index

SEQ, N, SCALE = "MH_01_easy", 8, 0.5


@pytest.fixture(scope="module")
def euroc(tmp_path_factory):
    from selfodom_data.datasets.euroc.build import build_euroc
    from selfodom_data.datasets.euroc.synth import write_euroc
    from selfodom_data.synth.rig import rig_world

    raw = tmp_path_factory.mktemp("euroc_raw")
    write_euroc(raw, [SEQ], n_frames=N, scale=SCALE)
    out = tmp_path_factory.mktemp("euroc_shards")
    res = build_euroc(raw, out, progress=False, summary=False)
    truth = dict(np.load(raw / "synth_truth" / f"{SEQ}.npz"))
    world, traj = rig_world(int(truth["seed"]), float(truth["t_cam"][-1]))
    return raw, out, res, ShardStore(res[0].path), truth, world, traj


def render(world, store: ShardStore, truth, k: int):
    """Grey image and depth of the stored camera at frame k (its declared K and T_cam_imu)."""
    T = truth["T_world_imu_cam"][k] @ inverse(store["T_cam_imu"])
    rgb, depth = world.render_camera(T, store["intrinsics"], store.attrs["width"], store.attrs["height"])
    return rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114]), depth


def test_clock_attrs_and_raw_source(euroc):
    _, out, res, s, truth, _, _ = euroc
    assert res[0].status == "built" and s.n_frames == N
    assert [(e.dataset, e.sequence, e.split) for e in read_index(out)] == [("euroc", SEQ, "train")]
    t = (truth["t0_ns"] + np.round(truth["t_cam"] * 1e9).astype(np.int64)) / 1e9
    np.testing.assert_allclose(s["timestamp"], t, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(s["window_start"], np.arange(N - 5 + 1))
    a = s.attrs
    assert (
        a["raw_source"] == f"synthetic/{SEQ}" and a["raw_unit"] == "s" and a["lidar_source"] == "stereo_sgbm"
    )
    assert "SGBM" in a["depth_reference"] and abs(a["stereo_baseline_m"] - 0.11) < 0.005
    # T_cam_imu = the rectification rotation applied to the truth T_cam0_imu
    R = np.asarray(a["T_store_cam0"])
    np.testing.assert_allclose(R[:3, :3] @ R[:3, :3].T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(s["T_cam_imu"], R @ truth["T_cam0_imu"], atol=1e-12)


def test_imu_matches_the_analytic_readings(euroc):
    _, _, _, s, truth, _, traj = euroc
    imu, it, valid = s["imu"], s["imu_timestamp"], s["imu_valid"]
    assert imu.shape == (N - 1, 11, 6) and valid.all()
    t_rel = it - truth["t0_ns"] / 1e9  # seconds from the first image = trajectory time
    exact = traj.imu(t_rel.ravel())
    R = truth["T_traj_imu"][:3, :3].T  # trajectory -> IMU frame
    exact = np.concatenate([exact[:, :3] @ R.T, exact[:, 3:] @ R.T], axis=1).reshape(imu.shape)
    err = np.abs(imu - exact).max(axis=(0, 1))
    assert np.all(err[:3] < 5e-3) and np.all(err[3:] < 1e-4), err  # linear interpolation of 200 Hz


def test_pose_matches_truth(euroc):
    _, _, _, s, truth, _, _ = euroc
    expect = rebase(truth["T_world_imu_cam"] @ inverse(s["T_cam_imu"])[None])
    np.testing.assert_allclose(s["pose"], expect, atol=1e-5)
    assert np.linalg.norm(expect[-1, :3, 3]) > 1.0


def test_image_is_the_declared_camera(euroc):
    _, _, _, s, truth, world, _ = euroc
    for k in (0, N - 1):
        g, _ = render(world, s, truth, k)
        shift, corr = best_shift(s["image"][k, ..., 0], g)
        assert shift == (0, 0) and corr > 0.5, (k, shift, corr)  # fine texture: blur and resampling


def test_stereo_depth_accuracy_and_eps(euroc):
    _, _, _, s, truth, world, _ = euroc
    lid = s["lidar_depth"]
    rels, eps = [], {"exact": ([], []), "smooth": ([], [])}
    for k in range(N):
        _, true = render(world, s, truth, k)
        kept = (lid[k] > 0) & (true > 0)
        assert kept.mean() > 0.1
        rels.append(lid[k][kept] / true[kept] - 1.0)
        # depth models off by an unknown scale: exact up to it, and with a smooth 5 % relative error
        yy, xx = np.mgrid[0 : true.shape[0], 0 : true.shape[1]]
        wobble = 1.0 + 0.05 * np.sin(xx / 23.0 + k) * np.cos(yy / 31.0)
        for name, pred in (("exact", 0.37 * true), ("smooth", 0.37 * true * wobble)):
            p = np.where(true > 0, pred, 0).astype(np.float32)[None]
            eps[name][0].append(frame_ratios(lid[k][None], p)[0][0])
            eps[name][1].append(frame_ratios(true[None], p)[0][0])
    rel = np.abs(np.concatenate(rels))
    assert np.median(rel) <= 0.03, np.median(rel)
    for name, (e_stereo, e_true) in eps.items():
        # eps = median(reference) / median(model), per frame: every frame within 2 %
        ratio = np.asarray(e_stereo) / np.asarray(e_true)
        assert np.all(np.abs(ratio - 1.0) < 0.02), (name, ratio)


def test_depth_none_builds_an_undistorted_store(euroc, tmp_path):
    from selfodom_data.datasets.euroc.build import build_euroc

    raw, *_ = euroc
    res = build_euroc(raw, tmp_path / "s", depth="none", progress=False, summary=False)
    s = ShardStore(res[0].path)
    assert not s["lidar_depth"].any() and s.attrs["lidar_source"] == "none"
    assert "eps-mode none" in s.attrs["depth_reference"]
    np.testing.assert_allclose(np.asarray(s.attrs["T_store_cam0"]), np.eye(4))


def _cli(*args):
    from selfodom_data.cli import app

    return CliRunner().invoke(app, list(map(str, args)))


@pytest.mark.parametrize("case", ["unsorted_imu", "no_cam1_yaml", "no_T_BS", "missing_image"])
def test_bad_input_is_one_line_and_leaves_no_store(euroc, tmp_path, case):
    raw, *_ = euroc
    bad = tmp_path / "raw"
    shutil.copytree(raw / SEQ, bad / SEQ)
    mav = bad / SEQ / "mav0"
    if case == "unsorted_imu":
        p = mav / "imu0" / "data.csv"
        lines = p.read_text().splitlines()
        lines[5], lines[6] = lines[6], lines[5]
        p.write_text("\n".join(lines) + "\n")
        want = f"{p}: timestamps not strictly increasing"
    elif case == "no_cam1_yaml":
        p = mav / "cam1" / "sensor.yaml"
        p.unlink()
        want = f"{p}: sensor.yaml not found"
    elif case == "no_T_BS":
        p = mav / "cam0" / "sensor.yaml"
        p.write_text("\n".join(ln for ln in p.read_text().splitlines() if not ln.startswith(("T_BS", "  "))))
        want = f"{p}: key T_BS missing"
    else:
        p = next((mav / "cam0" / "data").glob("*.png"))
        p.unlink()
        want = f"{p}: image listed in"
    r = _cli("build", "euroc", bad, "--out", tmp_path / "out", "--no-progress")
    assert r.exit_code == 1, r.output
    err = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and want in err[0], r.output
    assert not list((tmp_path / "out").rglob("zarr.json"))


def test_label_report_names_the_metric_reference(euroc):
    from rich.console import Console

    from selfodom_data.labels.report import report_shards, report_tables

    _, out, *_ = euroc
    model = Path(__file__).parent / "data" / "identity_depth.ts"
    rep = report_shards(out, depth_model=model, min_points=10, progress=False)
    assert [s.reference for s in rep.sequences] == ["stereo"]
    assert rep.to_dict()["sequences"][0]["reference"] == "stereo"
    con = Console(record=True, width=200)
    for t in report_tables(rep):
        con.print(t)
    text = con.export_text()  # export_text clears the recording: read it once
    assert "stereo" in text and "reference" in text, text
