"""The science benchmark's drives: varied motion with exact derivatives, IMU noise, disjoint sets."""

from __future__ import annotations

import numpy as np
import pytest

from selfodom_data.synth.benchmark import BENCHMARK_SETS, MIN_SPEED_SHIFT, drive_set_names
from selfodom_data.synth.imu_noise import IMU_NOISE, add_imu_noise
from selfodom_data.synth.kitti import CAMERA_PERIOD
from selfodom_data.synth.motion import REGIMES, ProfileTrajectory, Ramps
from selfodom_data.synth.scene import RoadPolyline


def _drive_seed(seed: int, number: int) -> int:  # as selfodom_data.synth.kitti._write_drive draws it
    return int(np.random.SeedSequence([seed, number]).generate_state(1)[0])


def test_ramps_value_rate_and_integral_agree():
    f = Ramps(2.0, (1.0, 4.0), (2.0, 1.5), (3.0, -4.0))
    t = np.linspace(-2, 8, 2001)
    v = f.value(t)
    assert v[0] == pytest.approx(2.0) and v[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(np.gradient(v, t), f.rate(t), atol=2e-3)
    cum = np.concatenate([[0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    np.testing.assert_allclose(cum - np.interp(0.0, t, cum), f.integral(t), atol=1e-4)
    assert f.integral(np.array([0.0]))[0] == 0.0


@pytest.mark.parametrize("regime", ["wide", "urban"])
def test_profile_trajectory_is_self_consistent(regime):
    tr = ProfileTrajectory(7, REGIMES[regime], duration=40.0)
    t, h = np.linspace(-5, 45, 301), 1e-5
    np.testing.assert_allclose((tr.position(t + h) - tr.position(t - h)) / (2 * h), tr.velocity(t), atol=1e-6)
    np.testing.assert_allclose(
        (tr.velocity(t + h) - tr.velocity(t - h)) / (2 * h), tr.acceleration(t), atol=1e-5
    )
    R, dR = tr.rotation(t), (tr.rotation(t + h) - tr.rotation(t - h)) / (2 * h)
    W = np.einsum("nji,njk->nik", R, dR)
    np.testing.assert_allclose(
        np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], 1), tr.angular_velocity(t), atol=1e-6
    )
    np.testing.assert_allclose(tr.position(np.array([0.0]))[0, :2], 0.0, atol=1e-12)


def test_profiles_vary_speed_stop_and_turn_within_bounds():
    reg = REGIMES["wide"]
    tr = ProfileTrajectory(11, reg, duration=40.0)
    t = np.arange(0, 40, CAMERA_PERIOD)
    v = np.linalg.norm(tr.velocity(t), axis=1)
    yaw_rate = np.degrees(np.abs(tr.euler_rates(t)[2]))
    assert v.min() < 0.05  # a stop
    assert v.max() - v.min() > 6.0  # speed varies widely
    assert yaw_rate.max() <= reg.corner_rate[1] + 1e-9
    assert (v * np.radians(yaw_rate)).max() <= reg.lateral + 1e-6
    assert yaw_rate[v < 1.0].max() < 1e-9  # no turning while (nearly) standing


def test_benchmark_sets_are_disjoint_and_the_report_speed_is_shifted():
    numbers = [n for s in BENCHMARK_SETS for n in s.numbers]
    seeds = [s.seed for s in BENCHMARK_SETS]
    assert len(set(numbers)) == len(numbers) and len(set(seeds)) == len(seeds)
    assert {s.split for s in BENCHMARK_SETS} == {"train", "dev", "report"}
    speeds = {}
    for s in BENCHMARK_SETS:
        v = []
        for n in s.numbers:
            tr = ProfileTrajectory(
                _drive_seed(s.seed, n), REGIMES[s.regime], duration=s.frames * CAMERA_PERIOD
            )
            tf = np.arange(s.frames) * CAMERA_PERIOD
            v.append(np.linalg.norm(np.diff(tr.position(tf), axis=0), axis=1) / CAMERA_PERIOD)
        speeds[s.split] = np.concatenate(v)
    shift = np.median(speeds["report"]) / np.median(speeds["train"]) - 1
    assert abs(shift) >= MIN_SPEED_SHIFT
    assert speeds["train"].min() <= np.median(speeds["report"]) <= speeds["train"].max()
    assert drive_set_names(BENCHMARK_SETS[0])[0] == "2011_09_26_drive_9101"


def test_imu_noise_has_the_declared_bias_and_spread():
    noise = IMU_NOISE["mems"]
    assert noise is not None
    rng = np.random.default_rng(0)
    exact = np.zeros((20000, 6))
    meas, bias = add_imu_noise(exact, 100.0, noise, rng)
    np.testing.assert_allclose(meas.mean(0), bias, atol=4 * 10 * noise.accel_density / np.sqrt(20000))
    np.testing.assert_allclose(meas[:, 3:].std(0), noise.gyro_density * 10.0, rtol=0.03)
    again, b2 = add_imu_noise(exact, 10.0, noise, rng, bias)
    assert np.array_equal(b2, bias)


def test_road_polyline_coordinates_on_a_circle():
    th = np.linspace(0, 1.5 * np.pi, 2000)  # a 270 degree turn of radius 20 m, counter-clockwise
    x, y = 20 * np.sin(th), 20 * (1 - np.cos(th))
    s = 20 * th
    road = RoadPolyline(x, y, s)
    q = np.array([np.pi / 2, np.pi])
    px, py = 17 * np.sin(q), 20 - 17 * np.cos(q)  # 3 m to the left (inside the turn)
    sq, lat = road.coords(px, py)
    np.testing.assert_allclose(sq, 20 * q, atol=0.2)
    np.testing.assert_allclose(lat, 3.0, atol=0.02)


def test_synth_kitti_writes_noisy_imu_and_exact_truth(tmp_path):
    from selfodom_data.datasets.kitti.reader import read_extract_oxts
    from selfodom_data.synth.kitti import IMU_COLUMNS, write_kitti_raw

    write_kitti_raw(
        tmp_path,
        drives=["2011_09_26_drive_9101"],
        n_frames=3,
        width=64,
        height=32,
        motion="wide",
        imu_noise="mems",
    )
    truth = np.load(tmp_path / "synth_truth" / "2011_09_26_drive_9101.npz")
    _, packets, _ = read_extract_oxts(tmp_path / "2011_09_26" / "2011_09_26_drive_9101_extract" / "oxts")
    meas = packets[:, IMU_COLUMNS]
    np.testing.assert_allclose(meas, truth["imu_measured"], atol=1e-9)  # the files hold the noisy readings
    err = meas - truth["imu"]
    assert np.abs(err.mean(0) - truth["imu_bias"]).max() < 0.1
    assert err[:, 3:].std() > 0.01  # gyro noise is there
    assert "speed" in truth
