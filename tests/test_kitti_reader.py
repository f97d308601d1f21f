"""KITTI raw readers: calibration vs pykitti, timestamps, OXTS, velodyne, images, drive discovery."""

from __future__ import annotations

import numpy as np
import pytest

from selfodom_data.datasets.kitti.calibration import CalibrationError, load_calibration, read_calib_file
from selfodom_data.datasets.kitti.reader import (
    DriveNotFoundError,
    ImageError,
    OxtsError,
    TimestampError,
    VelodyneError,
    check_increasing,
    find_drives,
    normalize_drive_name,
    open_drive,
    read_extract_oxts,
    read_image,
    read_oxts_file,
    read_timestamps,
    read_velodyne,
)

DRIVE = "2011_09_26_drive_0052"


def test_calibration_equals_pykitti(kitti_raw_sample):
    import pykitti

    ds = pykitti.raw(str(kitti_raw_sample), "2011_09_26", "0052")
    c = load_calibration(kitti_raw_sample / "2011_09_26")
    np.testing.assert_allclose(c.T_cam2_imu, ds.calib.T_cam2_imu, atol=1e-12)
    np.testing.assert_allclose(c.T_cam2_velo, ds.calib.T_cam2_velo, atol=1e-12)
    np.testing.assert_allclose(c.P_rect_02, ds.calib.P_rect_20, atol=1e-12)
    np.testing.assert_allclose(c.K(2), ds.calib.K_cam2, atol=1e-12)
    np.testing.assert_allclose(c.R_rect_00, ds.calib.R_rect_00, atol=1e-12)
    np.testing.assert_allclose(c.T_cam0unrect_velo, ds.calib.T_cam0_velo_unrect, atol=1e-12)
    np.testing.assert_allclose(c.T_velo_imu, ds.calib.T_velo_imu, atol=1e-12)
    assert c.image_size_02 == (1242, 375)
    assert c.P_rect_02[0].tolist() == [721.5377, 0.0, 609.5593, 44.85728]


def test_calibration_missing_key_and_bad_count(tmp_path):
    f = tmp_path / "calib_cam_to_cam.txt"
    f.write_text("calib_time: 09-Jan-2012 13:57:47\nP_rect_02: 1 2 3\n")
    with pytest.raises(CalibrationError, match=r"calib_cam_to_cam\.txt: missing key 'P_rect_00'"):
        read_calib_file(f, {"P_rect_00": 12})
    with pytest.raises(CalibrationError, match=r"key 'P_rect_02' has 3 values, expected 12"):
        read_calib_file(f, {"P_rect_02": 12})
    with pytest.raises(CalibrationError, match="calibration file not found"):
        load_calibration(tmp_path / "nowhere")


def test_timestamps_parse_and_errors(tmp_path, kitti_raw_sample):
    t = read_timestamps(kitti_raw_sample / DRIVE[:10] / f"{DRIVE}_sync/oxts/timestamps.txt")
    assert len(t) == 78 and np.all(np.diff(t) > 0)
    # 2011-09-26 14:19:35.668269525 read as UTC POSIX seconds
    assert t[0] == pytest.approx(1317046775.668269525, abs=1e-6)
    f = tmp_path / "timestamps.txt"
    f.write_text("2011-09-26 14:19:35.5\r\n2011-09-26 14:19:35.600000001\r\n")
    np.testing.assert_allclose(read_timestamps(f) - 1317046775.0, [0.5, 0.600000001], atol=1e-6)
    for text, msg in [
        ("", "empty"),
        ("2011-09-26 14:19:35.1\n\n2011-09-26 14:19:35.3\n", "line 2 is empty"),
        ("2011-09-26 14:19:35.1\nyesterday\n", "line 2 is not a timestamp"),
        ("2011-13-26 14:19:35.1\n", "line 1 has an invalid date"),
    ]:
        f.write_text(text)
        with pytest.raises(TimestampError, match=msg) as e:
            read_timestamps(f)
        assert str(f) in str(e.value)
    with pytest.raises(TimestampError, match="not increasing at line 3"):
        check_increasing(np.array([1.0, 2.0, 2.0]), f)


def test_oxts_velodyne_image_readers(tmp_path, kitti_raw_sample):
    sync = kitti_raw_sample / DRIVE[:10] / f"{DRIVE}_sync"
    row = read_oxts_file(sync / "oxts/data/0000000000.txt")
    assert row.shape == (30,) and row[0] == pytest.approx(49.014323937889) and 9 < row[13] < 10.5
    bad = tmp_path / "0000000000.txt"
    bad.write_text(" ".join(["1.0"] * 29) + "\n")
    with pytest.raises(OxtsError, match="29 numbers, expected 30"):
        read_oxts_file(bad)
    pts = read_velodyne(sync / "velodyne_points/data/0000000000.bin")
    assert pts.dtype == np.float32 and pts.shape[1] == 4 and len(pts) > 100000
    b = tmp_path / "x.bin"
    b.write_bytes(np.zeros(33, np.float32).tobytes()[:-2])
    with pytest.raises(VelodyneError, match="not a whole number of points"):
        read_velodyne(b)
    img = read_image(sync / "image_02/data/0000000000.png")
    assert img.shape == (375, 1242, 3) and img.dtype == np.uint8
    import cv2

    bgr = cv2.imread(str(sync / "image_02/data/0000000000.png"))
    np.testing.assert_array_equal(img, bgr[:, :, ::-1])  # RGB order
    p = tmp_path / "x.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    with pytest.raises(ImageError, match="unreadable PNG"):
        read_image(p)


def test_extract_oxts_keeps_duplicates_and_warns_on_count_mismatch(tmp_path, kitti_raw_sample):
    src = kitti_raw_sample / DRIVE[:10] / f"{DRIVE}_sync/oxts"
    d = tmp_path / "oxts"
    (d / "data").mkdir(parents=True)
    lines = (src / "timestamps.txt").read_text().splitlines()[:5]
    lines[3] = lines[2]  # duplicate stamp: allowed in extract OXTS
    (d / "timestamps.txt").write_text("\n".join(lines[:4]) + "\n")
    for i in range(5):
        (d / "data" / f"{i:010d}.txt").write_text((src / f"data/{i:010d}.txt").read_text())
    t, rows, w = read_extract_oxts(d)
    assert len(t) == 4 and rows.shape == (4, 30) and t[2] == t[3]
    assert w and "5 OXTS files but 4 timestamps" in w[0]


def test_drive_discovery(tmp_path, kitti_raw_sample):
    names = [d.name for d in find_drives(kitti_raw_sample)]
    assert DRIVE in names and "2011_09_30_drive_0033" in names
    with pytest.raises(DriveNotFoundError, match="no KITTI raw drive found"):
        find_drives(tmp_path)
    assert normalize_drive_name("2011_09_26_drive_0052_sync/") == DRIVE
    with pytest.raises(DriveNotFoundError, match="not a KITTI raw drive name"):
        normalize_drive_name("drive52")


def test_open_drive_frames_with_every_sensor(kitti_raw_sample):
    d = open_drive(kitti_raw_sample, DRIVE)
    assert d.timestamp_source == "oxts/timestamps.txt"  # the sample has no image_02/timestamps.txt
    frames, warnings = d.select_frames()
    assert frames.tolist() == list(range(20))
    assert len(warnings) == 1 and "58 of 78 frames" in warnings[0]
    assert warnings[0].endswith("image_02/data/0000000020.png")
    f2, _ = d.select_frames(5, 9)
    assert f2.tolist() == [5, 6, 7, 8, 9]
    t, imu, source, w = d.imu_series()
    assert source == "oxts_sync_10hz" and imu.shape == (78, 6) and w
    np.testing.assert_array_equal(imu[0], d.oxts[0, [11, 12, 13, 17, 18, 19]])
    # a metadata-only drive (timestamps, no data/ payload) is a clear error
    with pytest.raises(DriveNotFoundError, match="no frame in .* has every sensor"):
        open_drive(kitti_raw_sample, "2011_09_26_drive_0001").select_frames()


def test_oxts_folder_parse_names_the_bad_file(tmp_path):
    """The one-pass parse of an OXTS folder equals the per-file reader, and a bad file is still named."""
    from selfodom_data.datasets.kitti.reader import OxtsError, read_oxts_dir, read_oxts_file

    rng = np.random.default_rng(0)
    rows = rng.normal(size=(5, 30))
    d = tmp_path / "data"
    d.mkdir()
    for i, r in enumerate(rows):
        (d / f"{i:010d}.txt").write_text(" ".join(f"{x:.17g}" for x in r) + "\n")
    nums, got = read_oxts_dir(d)
    np.testing.assert_array_equal(nums, np.arange(5))
    np.testing.assert_array_equal(got, [read_oxts_file(p) for p in sorted(d.glob("*.txt"))])
    np.testing.assert_array_equal(got, rows)
    bad = d / "0000000003.txt"
    bad.write_text(" ".join(["nan"] + ["1"] * 29))
    with pytest.raises(OxtsError, match=r"0000000003\.txt: OXTS line has non-finite values"):
        read_oxts_dir(d)
    bad.write_text(" ".join(["1"] * 29))
    with pytest.raises(OxtsError, match=r"0000000003\.txt: OXTS line has 29 numbers, expected 30"):
        read_oxts_dir(d)
    bad.write_text(" ".join(["1"] * 15) + "\n" + " ".join(["1"] * 15))
    with pytest.raises(OxtsError, match=r"0000000003\.txt: OXTS file has 2 non-empty lines"):
        read_oxts_dir(d)
