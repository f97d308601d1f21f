"""Your own recordings: ROS1 ``.bag``, ROS2 ``.db3`` and ``.mcap`` through ``rosbags`` (no ROS install).
:mod:`.rig` (the rig file: topics, Kalibr calibration, LIDAR extrinsic, clock), :mod:`.messages`
(Image / CompressedImage, Imu, PointCloud2, PoseStamped / Odometry / tf -> numpy), :mod:`.reader` (open a
bag, check topics and types, read stamp series), :mod:`.build` (plan the jobs, open one recording),
:mod:`.synth` (a synthetic recording as ROS1 and mcap bags with exact truth); the commands
``build rosbag`` and ``synth rosbag`` (``cli_*.py``). See ``docs/own_data.md``."""

from selfodom_data.datasets.base import PackageDataset

from .facts import DATASET as NAME
from .facts import SUMMARY_COLUMNS

DATASET = PackageDataset(NAME, "ROS bag build", SUMMARY_COLUMNS, __name__)
