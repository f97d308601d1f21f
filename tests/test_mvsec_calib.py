"""MVSEC calibration parsing (yaml / zip), fisheye rectification maps against the equidistant formula,
hood rows, velodyne row-layout detection and the small pure helpers of the builder. No rendering."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from selfodom_data.datasets.mvsec import facts as mvsec_facts
from selfodom_data.datasets.mvsec.build import frame_range, nearest_within
from selfodom_data.datasets.mvsec.calibration import find_calibration, load_calibration
from selfodom_data.datasets.mvsec.reader import MvsecError, detect_scan_layout
from selfodom_data.datasets.mvsec.rectification import (
    hood_rows_rectified,
    raw_to_rectified_points,
    rectify_maps,
)
from selfodom_data.geometry import scale_intrinsics
from selfodom_data.manifest import load_manifest
from selfodom_data.synth import mvsec as synth


def equidistant_project(K: np.ndarray, D: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Kannala-Brandt / OpenCV fisheye projection of camera points (P,3), written from the formula:
    theta = atan(r), theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)."""
    a, b = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    r = np.hypot(a, b)
    th = np.arctan(r)
    thd = th * (1 + D[0] * th**2 + D[1] * th**4 + D[2] * th**6 + D[3] * th**8)
    s = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0)
    return np.stack([K[0, 0] * s * a + K[0, 2], K[1, 1] * s * b + K[1, 2]], axis=1)


@pytest.fixture(scope="module")
def calib_yaml(tmp_path_factory):
    return synth.write_calibration(tmp_path_factory.mktemp("calib"), "outdoor_day")


def test_yaml_values_round_trip(calib_yaml):
    c = load_calibration(calib_yaml)
    cam0 = c.cam("cam0")
    assert cam0.distortion_model == "equidistant" and cam0.resolution == (346, 260)
    np.testing.assert_allclose(cam0.intrinsics, synth.CAM0_INTRINSICS)
    np.testing.assert_allclose(cam0.D, synth.CAM0_DISTORTION)
    np.testing.assert_allclose(cam0.R_rect, synth.R_RECT0)
    np.testing.assert_allclose(cam0.P_rect, synth.P_RECT0)
    np.testing.assert_allclose(cam0.T_cam_imu, synth.T_CAM0_IMU)
    np.testing.assert_allclose(c.T_cam0_lidar, synth.T_CAM0_LIDAR)
    # VI-Sensor IMU -> cam0 composes the chain cam2 <- imu, cam1 <- cam2, cam0 <- cam1
    T = c.T_cam0_visensor_imu()
    inv = np.linalg.inv
    expect = inv(np.array(synth.T_CAM1_CAM0)) @ inv(np.array(synth.T_CAM2_CAM1)) @ np.array(synth.T_CAM2_IMU)
    np.testing.assert_allclose(T, expect, atol=1e-12)


def test_zip_equals_yaml(tmp_path, calib_yaml):
    z = synth.write_calibration(tmp_path, "outdoor_day", as_zip=True)
    assert z.name == "outdoor_day_calib.zip"
    assert find_calibration(tmp_path, "outdoor_day") == z
    a, b = load_calibration(calib_yaml), load_calibration(z, "outdoor_day")
    assert "outdoor_day_calib.zip:outdoor_day_calib/camchain-imucam-outdoor_day.yaml" in b.source
    np.testing.assert_array_equal(a.cam("cam0").P_rect, b.cam("cam0").P_rect)
    np.testing.assert_array_equal(a.T_cam0_lidar, b.T_cam0_lidar)


def test_zip_without_camchain(tmp_path):
    p = tmp_path / "outdoor_day_calib.zip"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("readme.txt", "nothing")
    with pytest.raises(MvsecError, match=f"{p}: no camchain-imucam-"):
        load_calibration(p)


@pytest.mark.parametrize(
    "key", ["cam0.projection_matrix", "cam0.rectification_matrix", "cam0.T_cam_imu", "T_cam0_lidar"]
)
def test_missing_key_names_file_and_key(tmp_path, key):
    p = synth.write_calibration(tmp_path, "outdoor_day", drop_keys=[key])
    c = load_calibration(p)
    with pytest.raises(MvsecError) as e:
        if key == "T_cam0_lidar":
            _ = c.T_cam0_lidar
        else:
            c.cam("cam0").require(key.split(".")[1])
    assert str(e.value) == f"{p}: calibration key {key} missing"


def test_missing_camera_and_bad_matrix(tmp_path):
    p = tmp_path / "camchain-imucam-outdoor_day.yaml"
    p.write_text("cam1: {intrinsics: [1, 2, 3, 4]}\n")
    with pytest.raises(MvsecError, match=f"{p}: calibration key cam0 missing"):
        load_calibration(p).cam("cam0")
    p.write_text("cam0: {intrinsics: [1, 2, 3]}\n")
    with pytest.raises(MvsecError, match=f"{p}: cam0.intrinsics: expected 4 numbers"):
        load_calibration(p)


def test_stray_text_before_yaml_is_skipped(tmp_path, calib_yaml):
    p = tmp_path / "camchain-imucam-outdoor_night.yaml"
    p.write_text("Calibration results: [ unterminated\n" + calib_yaml.read_text())
    with pytest.warns(UserWarning, match="stray line"):
        c = load_calibration(p)
    np.testing.assert_allclose(c.cam("cam0").P_rect, synth.P_RECT0)


@pytest.mark.parametrize("size", [(346, 260), (173, 130), (320, 256)])
def test_rectify_maps_follow_the_equidistant_model(calib_yaml, size):
    """map(u, v) = fisheye(R^T K_out^-1 (u, v, 1)) for every output pixel, K_out = scaled projection."""
    cam = load_calibration(calib_yaml).cam("cam0")
    w, h = size
    mx, my, K_out = rectify_maps(cam, w, h)
    np.testing.assert_allclose(K_out, scale_intrinsics(np.array(synth.P_RECT0)[:, :3], w / 346, h / 260))
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1) @ np.linalg.inv(K_out).T
    raw = equidistant_project(cam.K, cam.D, rays @ cam.R_rect)  # R^T x for row vectors
    np.testing.assert_allclose(mx.ravel(), raw[:, 0], atol=2e-3)
    np.testing.assert_allclose(my.ravel(), raw[:, 1], atol=2e-3)
    # and the forward direction: raw pixels -> rectified output pixels inverts the map
    pts = np.stack([mx[::17, ::13].ravel(), my[::17, ::13].ravel()], 1)
    back = raw_to_rectified_points(cam, pts, w, h)
    np.testing.assert_allclose(back[:, 0], u[::17, ::13].ravel(), atol=1e-3)
    np.testing.assert_allclose(back[:, 1], v[::17, ::13].ravel(), atol=1e-3)


def test_non_fisheye_camera_rejected(calib_yaml):
    cam2 = load_calibration(calib_yaml).cam("cam2")
    with pytest.raises(MvsecError, match="cam2.distortion_model is 'radtan'"):
        rectify_maps(cam2, 346, 260)


@pytest.mark.parametrize("size", [(346, 260), (173, 130)])
def test_hood_rows_cover_every_raw_hood_pixel(calib_yaml, size):
    cam = load_calibration(calib_yaml).cam("cam0")
    w, h = size
    start, stop = hood_rows_rectified(cam, 190, w, h)
    assert stop == h and 0 < start < h
    u, v = np.meshgrid(np.arange(346.0), np.arange(190.0, 260.0))
    rect = raw_to_rectified_points(cam, np.stack([u.ravel(), v.ravel()], 1), w, h)
    inside = (rect[:, 0] >= -0.5) & (rect[:, 0] < w - 0.5) & (rect[:, 1] < h - 0.5)
    assert np.floor(rect[inside, 1] + 0.5).min() >= start  # every hood pixel lands at or below start
    # and the range is tight: raw row 190 reaches row start (within a pixel)
    row = raw_to_rectified_points(cam, np.stack([np.arange(346.0), np.full(346, 190.0)], 1), w, h)
    assert row[:, 1].min() < start + 1


def test_scan_layout_detection():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(100, 3)) * 10
    xyzi = np.concatenate([xyz, rng.uniform(0, 255, (100, 1))], 1)
    assert detect_scan_layout(xyzi) == ("xyzi", None)
    inter = np.zeros((200, 4))
    inter[0::2, :3], inter[0::2, 3], inter[1::2, 0] = xyz, 1.0, rng.uniform(0, 255, 100)
    layout, why = detect_scan_layout(inter)
    assert layout == "interleaved" and "point_step 32" in why
    const = np.concatenate([xyz, np.full((100, 1), 1.0)], 1)
    layout, why = detect_scan_layout(const)
    assert layout == "xyz" and "constant" in why


def test_nearest_within():
    src = np.array([0.0, 0.033, 0.070, 0.200])
    j, ok = nearest_within(src, np.array([0.0, 0.05, 0.13, 0.19, 0.26]), 0.025)
    assert j.tolist() == [0, 1, 2, 3, 3]
    assert ok.tolist() == [True, True, False, True, False]


def test_frame_range_manifest_and_clamp():
    seqs = mvsec_facts.sequences(load_manifest())
    day1, night3 = seqs["outdoor_day1"], seqs["outdoor_night3"]
    assert frame_range(day1, 6000, synthetic=False) == (500, 5134)
    assert frame_range(day1, 3000, synthetic=False) == (500, 2999)  # clamped to the file
    assert frame_range(day1, 12, synthetic=True) == (0, 11)  # synthetic: never trimmed
    assert frame_range(night3, 6000, synthetic=False, frames="all") == (0, 5999)
    assert frame_range(night3, 6000, synthetic=False, frames=(10, 20)) == (10, 20)
