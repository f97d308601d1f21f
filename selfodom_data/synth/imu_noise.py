"""IMU measurement noise for synthetic drives: a constant per-drive bias plus white noise per sample.

The default synthetic drives carry exact IMU readings. The benchmark drives use :data:`IMU_NOISE` ``mems``,
the order of a low-cost automotive MEMS IMU, so that integrating the gyroscope alone drifts by a few
degrees per 100 m and a visual-inertial network has something to correct (with exact readings, gyro dead
reckoning would be a perfect rotation estimate and no network could beat it).

Units: gyroscope rad/s, accelerometer m/s^2; densities per sqrt(Hz) (white-noise sample sigma =
density * sqrt(rate)); biases are drawn once per drive, per axis, from N(0, sigma).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["ImuNoise", "IMU_NOISE", "add_imu_noise"]


@dataclass(frozen=True)
class ImuNoise:
    name: str
    gyro_density: float  # rad/s/sqrt(Hz)
    gyro_bias: float  # rad/s, sigma of the per-drive constant bias
    accel_density: float  # m/s^2/sqrt(Hz)
    accel_bias: float  # m/s^2

    def to_dict(self) -> dict[str, float | str]:
        return asdict(self)


IMU_NOISE: dict[str, ImuNoise | None] = {
    "none": None,
    # ~0.23 deg/s/sqrt(Hz) gyro noise, ~0.17 deg/s bias: a low-cost MEMS IMU (not the KITTI OXTS RT3003,
    # whose fibre-optic-grade gyros drift by hundredths of a degree per minute)
    "mems": ImuNoise("mems", gyro_density=0.004, gyro_bias=0.003, accel_density=0.02, accel_bias=0.05),
}


def add_imu_noise(
    imu: np.ndarray, rate_hz: float, noise: ImuNoise, rng: np.random.Generator, bias: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``imu`` (M,6) exact [ax ay az wx wy wz] (body frame) -> (measured (M,6), bias (6,)).

    ``bias`` (6,): reuse a drive's bias (another packet stream of the same IMU), else drawn from ``rng``."""
    if bias is None:
        bias = np.concatenate([rng.normal(0.0, noise.accel_bias, 3), rng.normal(0.0, noise.gyro_bias, 3)])
    sig = np.sqrt(rate_hz) * np.array([noise.accel_density] * 3 + [noise.gyro_density] * 3)
    return imu + bias + rng.normal(size=imu.shape) * sig, bias
