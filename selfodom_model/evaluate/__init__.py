"""Evaluation: KITTI odometry devkit metric, ATE, depth metrics, trajectory files, plots, tables.

Pure maths in ``odometry``, ``ate``, ``align``, ``depth``, ``se3``; file formats in ``trajectory_io``;
model running in ``predict`` and ``depth_model``; pictures in ``plots``; tables in ``tables``.
Imports neither pykitti, h5py, open3d nor cv2.
"""
