"""EuRoC MAV in the ASL folder layout: :mod:`.reader` (``mav0/cam0``, ``cam1``, ``imu0``,
``state_groundtruth_estimate0``, each ``sensor.yaml`` with ``T_BS``), :mod:`.facts` (manifest section),
:mod:`.build` (plan the jobs, open one sequence: the rectified cam0, IMU, ground truth, stereo depth from the
rectified pair), :mod:`.synth` (a synthetic folder with exact truth); the commands ``build euroc`` and
``synth euroc`` (``cli_*.py``). See ``docs/euroc.md``."""

from selfodom_data.datasets.base import PackageDataset

from .facts import DATASET as NAME
from .facts import SUMMARY_COLUMNS

DATASET = PackageDataset(NAME, "EuRoC build", SUMMARY_COLUMNS, __name__)
