"""Synthetic KITTI raw drives: layout readable by pykitti, exact poses / IMU / depth, determinism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from selfodom_data.synth.kitti import (
    DATE,
    SynthKittiError,
    calib_texts,
    format_timestamp,
    kitti_calib,
    write_kitti_raw,
)
from selfodom_data.synth.scene import GRAVITY, Trajectory, make_world

W, H, N = 310, 94, 6
DRIVE = "2011_09_26_drive_9001"


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth_kitti")
    write_kitti_raw(root, drives=(DRIVE,), n_frames=N, width=W, height=H, seed=0, gap=True, n_azimuth=1024)
    return root


@pytest.fixture(scope="module")
def truth(synth) -> dict[str, np.ndarray]:
    with np.load(synth / "synth_truth" / f"{DRIVE}.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def ds(synth):
    pykitti = pytest.importorskip("pykitti")
    return pykitti.raw(str(synth), DATE, "9001")


def test_layout_loads_with_pykitti(synth, ds, truth):
    sync = synth / DATE / f"{DRIVE}_sync"
    for rel in (
        "image_02/timestamps.txt",
        "oxts/timestamps.txt",
        "oxts/dataformat.txt",
        "velodyne_points/timestamps.txt",
        "velodyne_points/timestamps_start.txt",
        "velodyne_points/timestamps_end.txt",
    ):
        lines = (sync / rel).read_text().splitlines()
        assert len(lines) == (N if "timestamps" in rel else 30), rel
    assert len(ds.timestamps) == N and len(ds.oxts) == N
    dts = np.diff([t.timestamp() for t in ds.timestamps])
    assert np.all((dts > 0.09) & (dts < 0.12))
    img = np.asarray(ds.get_cam2(3))
    assert img.shape == (H, W, 3) and img.dtype == np.uint8 and img.std() > 10
    velo = ds.get_velo(2)
    assert velo.ndim == 2 and velo.shape[1] == 4 and len(velo) > 10000
    assert velo[:, 3].min() >= 0 and velo[:, 3].max() <= 1
    np.testing.assert_allclose(ds.calib.K_cam2, truth["K_cam2"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ds.calib.T_cam2_imu, truth["T_cam2_imu"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ds.calib.P_rect_20, truth["P_rect_02"], rtol=0, atol=1e-12)
    assert ds.oxts[0].packet.navstat == 4 and isinstance(ds.oxts[0].packet.orimode, int)


def test_full_size_calibration_is_the_real_file(kitti_raw_sample):
    for name, text in calib_texts(1242, 375).items():
        assert text == (kitti_raw_sample / "2011_09_26" / name).read_text(), name


def test_scaled_calibration():
    c_full, c_small = kitti_calib(calib_texts()), kitti_calib(calib_texts(621, 150))
    np.testing.assert_allclose(c_small["K_cam2"][0], c_full["K_cam2"][0] * 0.5, rtol=2e-6)
    np.testing.assert_allclose(c_small["K_cam2"][1], c_full["K_cam2"][1] * 0.4, rtol=2e-6)
    np.testing.assert_allclose(c_small["T_cam2_imu"], c_full["T_cam2_imu"], atol=1e-6)
    assert "S_rect_02: 6.210000e+02 1.500000e+02" in calib_texts(621, 150)["calib_cam_to_cam.txt"]


def _rel(T: np.ndarray) -> np.ndarray:
    return np.linalg.inv(T[0]) @ T


def test_oxts_pose_matches_truth(ds, truth):
    T_py = np.stack([o.T_w_imu for o in ds.oxts])
    T_true = truth["T_world_imu"]
    # pykitti: absolute rotation, translation relative to the first packet
    np.testing.assert_allclose(T_py[:, :3, :3], T_true[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(T_py[:, :3, 3], T_true[:, :3, 3] - T_true[0, :3, 3], atol=1e-6)
    np.testing.assert_allclose(_rel(T_py), _rel(T_true), atol=1e-6)
    T_cam = T_py @ np.linalg.inv(ds.calib.T_cam2_imu)
    np.testing.assert_allclose(_rel(T_cam), _rel(truth["T_world_cam2"]), atol=1e-6)
    steps = np.linalg.norm(np.diff(T_true[:, :3, 3], axis=0), axis=1)
    assert np.all((steps > 0.4) & (steps < 1.2))  # ~5-10 m/s at ~10 Hz


def test_imu_matches_numerical_derivative():
    tr = Trajectory(3)
    t = np.linspace(-1.0, 8.0, 23)
    h = 1e-3
    # 5-point central differences (error ~ h^4 * derivative bound ~ 1e-11)
    off = np.array([-2, -1, 1, 2]) * h
    P = np.stack([tr.position(t + o) for o in off])
    P0 = tr.position(t)
    acc = (-P[0] + 16 * P[1] - 30 * P0 + 16 * P[2] - P[3]) / (12 * h * h)
    R = np.stack([tr.rotation(t + o) for o in off])
    dR = (R[0] - 8 * R[1] + 8 * R[2] - R[3]) / (12 * h)
    W_ = np.einsum("nji,njk->nik", tr.rotation(t), dR)  # R^T dR/dt = [w]_x
    w_num = np.stack([W_[:, 2, 1], W_[:, 0, 2], W_[:, 1, 0]], 1)
    f_num = np.einsum("nji,nj->ni", tr.rotation(t), acc + [0, 0, GRAVITY])
    imu = tr.imu(t)
    np.testing.assert_allclose(imu[:, :3], f_num, atol=1e-5)
    np.testing.assert_allclose(imu[:, 3:], w_num, atol=1e-8)
    np.testing.assert_allclose(W_ + np.transpose(W_, (0, 2, 1)), 0, atol=1e-8)  # skew: a proper rate
    # plausibility: gravity dominates, the car turns
    assert np.all(np.abs(imu[:, 2] - GRAVITY) < 2.0)
    assert np.abs(imu[:, 5]).max() > 0.01
    v = tr.velocity(t)
    np.testing.assert_allclose(v, (tr.position(t + h) - tr.position(t - h)) / (2 * h), atol=1e-5)


def test_extract_oxts(synth, truth):
    ext = synth / DATE / f"{DRIVE}_extract" / "oxts"
    stamps = (ext / "timestamps.txt").read_text().splitlines()
    files = sorted((ext / "data").glob("*.txt"))
    assert len(stamps) == len(files) == len(truth["imu"]) == len(truth["imu_t"])
    assert stamps == [format_timestamp(n) for n in truth["imu_t_ns"]]
    t = truth["imu_time"]
    dt = np.diff(t)
    assert (dt == 0).sum() == 2 and np.all(dt >= 0)  # two duplicated stamps
    assert dt.max() > 0.2 and np.isfinite(truth["imu_gap"]).all()  # the gap
    assert t[0] < -0.25 and t[-1] > truth["time"][-1] + 0.25
    rows = np.array([[float(x) for x in f.read_text().split()] for f in files])
    assert rows.shape[1] == 30
    np.testing.assert_allclose(rows[:, 11:14], truth["imu"][:, :3], atol=1e-12)
    np.testing.assert_allclose(rows[:, 17:20], truth["imu"][:, 3:], atol=1e-12)
    # sync packets are the readings at the camera stamps
    sync = np.array(
        [
            [float(x) for x in f.read_text().split()]
            for f in sorted((synth / DATE / f"{DRIVE}_sync" / "oxts" / "data").glob("*.txt"))
        ]
    )
    tr = Trajectory(int(truth["drive_seed"]))
    np.testing.assert_allclose(sync[:, 11:14], tr.imu(truth["time"])[:, :3], atol=1e-12)


def test_lidar_lands_on_true_depth(ds, truth):
    c = ds.calib
    P = c.P_rect_20 @ c.R_rect_00 @ c.T_cam0_velo_unrect  # independent of the writer's maths
    n_checked = 0
    for i in range(N):
        velo = ds.get_velo(i).astype(np.float64)
        X = np.c_[velo[:, :3], np.ones(len(velo))]
        uvw = X @ P.T
        front = uvw[:, 2] > 1.0
        # KITTI's P_rect is 1-based: 0-based pixel c is centred at u = c + 1 (docs/conventions.md)
        u = np.round(uvw[front, 0] / uvw[front, 2]).astype(int) - 1
        v = np.round(uvw[front, 1] / uvw[front, 2]).astype(int) - 1
        z = uvw[front, 2]
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        u, v, z = u[inside], v[inside], z[inside]
        d = truth["depth_cam2"][i][v, u]
        rel = np.abs(d - z) / z
        assert len(z) > 300
        assert np.mean(rel < 0.02) > 0.9, f"frame {i}: {np.mean(rel < 0.02):.3f}"
        assert np.median(rel) < 0.005
        n_checked += len(z)
    assert n_checked > 2000


def _interp_depth(D: np.ndarray, uc: np.ndarray, vc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear interpolation of inverse depth (exact on planes) where the 4 neighbours are one surface."""
    u0, v0 = np.floor(uc).astype(int), np.floor(vc).astype(int)
    q = np.stack([D[v0, u0], D[v0, u0 + 1], D[v0 + 1, u0], D[v0 + 1, u0 + 1]]).astype(np.float64)
    ok = (q > 0).all(0)
    ok[ok] &= (q[:, ok].max(0) - q[:, ok].min(0)) / q[:, ok].min(0) < 0.2
    a, b = uc - u0, vc - v0
    qi = 1.0 / np.where(q > 0, q, 1.0)
    inv = (1 - a) * (1 - b) * qi[0] + a * (1 - b) * qi[1] + (1 - a) * b * qi[2] + a * b * qi[3]
    return 1.0 / inv, ok


def test_lidar_matches_depth_subpixel(ds, truth):
    """Exactness: the pinhole of K_cam2 + pykitti's T_cam2_velo reproduces the rendered depth to float
    precision; the full P_rect_02 (whose 2.7 mm z-offset pykitti ignores) to ~1e-3."""
    c = ds.calib
    P_py = np.c_[c.K_cam2, np.zeros(3)] @ c.T_cam2_velo
    P_rect = c.P_rect_20 @ c.R_rect_00 @ c.T_cam0_velo_unrect
    for i in (0, N - 1):
        velo = ds.get_velo(i).astype(np.float64)
        X = np.c_[velo[:, :3], np.ones(len(velo))]
        for P, tol in ((P_py, 1e-5), (P_rect, 2e-3)):
            uvw = X @ P.T
            uvw = uvw[uvw[:, 2] > 1.0]
            uc, vc = uvw[:, 0] / uvw[:, 2] - 1.0, uvw[:, 1] / uvw[:, 2] - 1.0  # 1-based -> 0-based
            inside = (uc >= 0) & (uc < W - 1) & (vc >= 0) & (vc < H - 1)
            d, ok = _interp_depth(truth["depth_cam2"][i], uc[inside], vc[inside])
            rel = np.abs(d[ok] - uvw[inside, 2][ok]) / uvw[inside, 2][ok]
            assert ok.sum() > 1000 and np.mean(ok) > 0.8
            assert np.percentile(rel, 90) < tol, (i, tol, np.percentile(rel, 90))


def test_camera_depth_is_camera_z():
    tr = Trajectory(1)
    world = make_world(1, tr, t_range=(-1.0, 6.0))
    K = np.array([[100.0, 0, 40.0], [0, 100.0, 30.0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # camera looking along world x
    T[:3, 3] = tr.position(0.0) + [0, 0, 0.7]
    rgb, depth, hits = world.render_camera(T, K, 80, 60, with_hits=True)
    assert rgb.shape == (60, 80, 3) and depth.shape == (60, 80)
    hit = depth > 0
    assert 0.3 < hit.mean() < 1.0 and (~hit[0]).any()  # ground and sky
    pts = hits.point.reshape(60, 80, 3)[hit]
    cam = (np.linalg.inv(T) @ np.c_[pts, np.ones(len(pts))].T).T
    np.testing.assert_allclose(cam[:, 2], depth[hit], rtol=1e-5)
    v, u = np.nonzero(hit)
    np.testing.assert_allclose(cam[:, 0] / cam[:, 2] * 100 + 40, u, atol=1e-3)
    np.testing.assert_allclose(cam[:, 1] / cam[:, 2] * 100 + 30, v, atol=1e-3)
    # generic raycast with unit directions: t = distance
    d = np.array([[1.0, 0, -0.5]]) / np.linalg.norm([1.0, 0, -0.5])
    t, col = world.raycast(np.array([[0.0, 0, 1.5]]), d)
    assert abs(t[0] - 1.5 / 0.5 * np.linalg.norm([1.0, 0, -0.5])) < 1e-4  # hits the ground plane
    assert col.shape == (1, 3) and 0 <= col.min() and col.max() <= 1
    # reflectance does not depend on whether colour is computed (lidar path skips colour)
    o, dirs = hits.origins, hits.dirs
    a, b = world.raycast_full(o, dirs), world.raycast_full(o, dirs, with_rgb=False)
    np.testing.assert_array_equal(a.reflectance, b.reflectance)
    np.testing.assert_array_equal(a.t_hit, b.t_hit)
    assert np.all(b.rgb == 0) and a.reflectance.max() <= 1 and a.reflectance[np.isfinite(a.t_hit)].min() > 0


def test_deterministic_and_seeded(tmp_path):
    kw = dict(drives=("2011_09_26_drive_9002",), n_frames=2, width=64, height=32, n_azimuth=256)
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    write_kitti_raw(a, seed=5, **kw)
    write_kitti_raw(b, seed=5, **kw)
    write_kitti_raw(c, seed=6, **kw)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) > 15
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    png = Path(DATE) / "2011_09_26_drive_9002_sync" / "image_02" / "data" / "0000000001.png"
    assert (a / png).read_bytes() != (c / png).read_bytes()


def test_refuses_to_overwrite(tmp_path):
    kw = dict(drives=("2011_09_26_drive_9001",), n_frames=2, width=64, height=32, n_azimuth=128)
    write_kitti_raw(tmp_path, **kw)
    png = tmp_path / DATE / "2011_09_26_drive_9001_sync" / "image_02" / "data" / "0000000000.png"
    before = png.read_bytes()
    mtime = png.stat().st_mtime_ns
    assert write_kitti_raw(tmp_path, **kw) == [png.parents[2]]  # same parameters: skipped, untouched
    assert png.stat().st_mtime_ns == mtime
    with pytest.raises(SynthKittiError, match="already exists with other"):
        write_kitti_raw(tmp_path, seed=1, **kw)
    with pytest.raises(SynthKittiError, match="other calibration"):
        write_kitti_raw(tmp_path, **{**kw, "drives": ("2011_09_26_drive_9003",), "width": 80})
    with pytest.raises(SynthKittiError, match="not of the form"):
        write_kitti_raw(tmp_path, **{**kw, "drives": ("drive_1",)})
    assert png.read_bytes() == before
    assert not list((tmp_path / DATE).glob(".*partial"))
    write_kitti_raw(tmp_path, seed=1, overwrite=True, **kw)
    assert png.read_bytes() != before


def test_cli(tmp_path):
    from typer.testing import CliRunner

    from selfodom_data.cli import app

    args = [
        "synth",
        "kitti",
        str(tmp_path),
        "--frames",
        "2",
        "--width",
        "64",
        "--height",
        "32",
        "--drives",
        "1",
    ]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    sync = tmp_path / DATE / "2011_09_26_drive_9001_sync"
    assert (sync / "velodyne_points" / "data" / "0000000001.bin").exists()
    assert (tmp_path / "synth_truth" / "2011_09_26_drive_9001.npz").exists()
    r = CliRunner().invoke(app, args)  # a rerun of the same command (the README's) succeeds
    assert r.exit_code == 0 and "skipped" in r.output, r.output
    r = CliRunner().invoke(app, [*args[:4], "3", *args[5:]])
    assert r.exit_code == 1 and "already exists" in r.output


def test_open_drive_loads_pykitti_raw_without_pandas(synth):
    """The reader takes pykitti's raw loader without the package ``__init__`` (which pulls pandas through
    ``pykitti.tracking``: 0.2-0.4 s of every build's start); a later ``import pykitti`` is the full package
    with the same class, and the file lists equal pykitti's own."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from selfodom_data.datasets.kitti.reader import open_drive\n"
        f"d = open_drive({str(synth)!r}, {DRIVE!r})\n"
        "assert 'pandas' not in sys.modules and 'pykitti.tracking' not in sys.modules\n"
        "import pykitti, pykitti.raw\n"
        "assert 'pandas' in sys.modules and pykitti.tracking.__name__ == 'tracking'\n"
        "assert pykitti.raw is sys.modules['pykitti.raw'].raw\n"
        f"ds = pykitti.raw({str(synth)!r}, {DATE!r}, '9001')\n"
        "assert [str(p) for p in d.image_files.values()] == ds.cam2_files\n"
        "assert [str(p) for p in d.velo_files.values()] == ds.velo_files\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
