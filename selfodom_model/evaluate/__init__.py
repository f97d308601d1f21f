"""Evaluation: KITTI odometry devkit metric, ATE, depth metrics, trajectory files, plots, tables.

Pure maths in ``odometry``, ``ate``, ``align``, ``depth`` (rigid transforms and quaternions from
``selfodom_data.geometry``); file formats in ``trajectory_io``; model running in ``predict`` and
``depth_model`` (weights, TorchScript and the networks' input transforms through
``selfodom_model.runtime``, shared with training); pictures in ``plots``; tables in ``tables``.
Imports neither pykitti, h5py, open3d nor cv2, nor the trainer (``selfodom_model.training``).
"""
