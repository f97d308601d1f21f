"""The instrument's numbers on hand-made motions with known answers (seconds)."""

from __future__ import annotations

import numpy as np
import pytest

from selfodom_data.geometry import relative_poses, rigid, rot_y, so3_exp
from selfodom_model.evaluate.motion import chain, constant_speed_poses, gyro_poses, motion_metrics

SPEEDS = np.array([0.0, 0.0, 0.3, 0.5, 0.7, 0.9, 1.1, 1.3, 0.8, 0.4])  # m per interval; a stop first


def truth(yaw_deg: float = 2.0) -> np.ndarray:
    """(K,4,4) relative camera poses: forward (camera +z) at SPEEDS, turning about camera -y."""
    return np.stack([rigid(rot_y(np.radians(-yaw_deg)), np.array([0.0, 0.0, v])) for v in SPEEDS])


def test_perfect_prediction_scores_one():
    G = truth()
    m = motion_metrics(G, G)
    assert m.pairs == 10 and m.moving == 8
    assert m.ratio_median == pytest.approx(1.0) and m.ratio_p10 == pytest.approx(1.0)
    assert m.corr == pytest.approx(1.0) and m.slope == pytest.approx(1.0)
    assert m.intercept == pytest.approx(0.0, abs=1e-12)
    assert m.rot_err_deg_mean == pytest.approx(0.0, abs=1e-6)


def test_scaled_prediction_keeps_correlation_and_shows_the_scale():
    G = truth()
    P = G.copy()
    P[:, :3, 3] *= 2.0
    m = motion_metrics(P, G)
    assert m.ratio_median == pytest.approx(2.0) and m.slope == pytest.approx(2.0)
    assert m.corr == pytest.approx(1.0)


def test_constant_speed_predictor_tracks_nothing():
    G = truth()
    c = float(np.median(SPEEDS[SPEEDS > 0]))  # the "training median": 0.75
    m = motion_metrics(constant_speed_poses(len(G), c), G)
    moving = SPEEDS[SPEEDS > 0.05]
    assert m.ratio_median == pytest.approx(float(np.median(c / moving)))
    assert m.corr == 0.0 and m.slope == pytest.approx(0.0, abs=1e-12)
    assert m.intercept == pytest.approx(c)
    assert m.rot_err_deg_mean == pytest.approx(2.0, abs=1e-9)  # it never turns


def test_rotation_error_per_frame():
    G = truth(yaw_deg=2.0)
    P = truth(yaw_deg=2.5)
    m = motion_metrics(P, G)
    assert m.rot_err_deg_mean == pytest.approx(0.5, abs=1e-9)
    assert m.rot_err_deg_median == pytest.approx(0.5, abs=1e-9)


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError, match="differ in shape"):
        motion_metrics(truth()[:5], truth())


def test_chain_inverts_relative_poses():
    G = truth()
    T = chain(G)
    assert T.shape == (11, 4, 4)
    np.testing.assert_allclose(relative_poses(T), G, atol=1e-12)


def test_gyro_poses_integrate_a_constant_rate_into_the_camera_frame():
    # KITTI-like extrinsic: body x forward, y left, z up -> camera x right, y down, z forward
    R_cam_imu = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    T_cam_imu = rigid(R_cam_imu, np.array([0.1, -0.2, 0.3]))
    K, m, dt = 4, 11, 0.01
    t = np.arange(K)[:, None] * (m - 1) * dt + np.arange(m)[None] * dt
    imu = np.zeros((K, m, 6))
    imu[..., 5] = np.radians(10.0)  # 10 deg/s yaw left (about body z up)
    imu[..., 2] = 9.81
    T = gyro_poses(imu, t, T_cam_imu, speed=0.7)
    expect = rot_y(np.radians(-1.0))  # 0.1 s at 10 deg/s, about camera -y
    for Ti in T:
        np.testing.assert_allclose(Ti[:3, :3], expect, atol=1e-12)
        np.testing.assert_allclose(Ti[:3, 3], [0.0, 0.0, 0.7])


def test_gyro_poses_match_a_varied_synthetic_drive():
    """Integrating the exact IMU of a turning, pitching, rolling drive gives its relative rotations."""
    from selfodom_data.synth.motion import REGIMES, ProfileTrajectory

    traj = ProfileTrajectory(3, REGIMES["wide"], duration=20.0)
    tf = np.arange(0.0, 20.0, 0.1)
    m = 11
    t = tf[:-1, None] + np.linspace(0.0, 0.1, m)[None]
    imu = traj.imu(t.reshape(-1)).reshape(len(tf) - 1, m, 6)
    T = gyro_poses(imu, t, np.eye(4), speed=0.0)
    R_true = relative_poses(traj.pose(tf))[:, :3, :3]
    err = np.degrees(np.arccos(np.clip((np.einsum("kji,kji->k", T[:, :3, :3], R_true) - 1) / 2, -1, 1)))
    yaw = np.degrees(np.abs(traj.euler_rates(tf)[2])).max()
    assert yaw > 5.0  # the drive turns
    assert err.max() < 2e-3  # degrees per interval: trapezoid rates on 10 ms steps


def test_rotations_compose_in_time_order():
    """Roll, then pitch: the steps are right-multiplied in time order (they do not commute)."""
    t = np.array([[0.0, 0.1, 0.2, 0.3]])
    imu = np.zeros((1, 4, 6))
    imu[0, :, 3:6] = [[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0]]
    T = gyro_poses(imu, t, np.eye(4), speed=0.0)
    expect = (
        so3_exp(np.array([0.1, 0, 0])) @ so3_exp(np.array([0.05, 0.05, 0])) @ so3_exp(np.array([0, 0.1, 0]))
    )
    np.testing.assert_allclose(T[0, :3, :3], expect, atol=1e-12)
    wrong = (
        so3_exp(np.array([0, 0.1, 0])) @ so3_exp(np.array([0.05, 0.05, 0])) @ so3_exp(np.array([0.1, 0, 0]))
    )
    assert np.abs(T[0, :3, :3] - wrong).max() > 1e-4


def _drive(k: int = 400, scale: float = 1.0) -> np.ndarray:
    """(k+1,4,4) a 0.8 m/frame drive with a slow turn (320 m: 100-300 m devkit segments)."""
    rel = np.stack([rigid(rot_y(np.radians(-0.2)), np.array([0.0, 0.0, 0.8 * scale])) for _ in range(k)])
    return chain(rel)


def test_score_sequences_perfect_scaled_and_the_gt_column():
    from selfodom_model.evaluate.motion import score_sequences

    G = _drive()
    perfect = score_sequences({"a": (G, G)})
    assert perfect["mean"]["t_rel"] == pytest.approx(0.0, abs=1e-9)
    assert perfect["mean"]["ate_se3"] == pytest.approx(0.0, abs=1e-9)
    assert perfect["sequences"]["a"]["lengths"] == [100, 200, 300]
    half = score_sequences({"a": (G, _drive(scale=0.5))})
    assert half["mean"]["t_rel"] == pytest.approx(50.0, rel=0.02)  # half the distance on every segment
    assert half["mean"]["t_rel_gt"] == pytest.approx(0.0, abs=1e-6)  # the GT column removes the scale
    assert half["sequences"]["a"]["gt_scale"] == pytest.approx(2.0)
    assert half["motion"]["ratio_median"] == pytest.approx(0.5)
    both = score_sequences({"a": (G, G), "b": (G, _drive(scale=0.5))})
    assert both["mean"]["t_rel"] == pytest.approx(25.0, rel=0.02)  # the plain mean over sequences
