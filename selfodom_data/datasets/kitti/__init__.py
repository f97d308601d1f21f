"""KITTI raw: :mod:`.reader` (drives, files, OXTS, timestamps), :mod:`.calibration`, :mod:`.poses`
(OXTS and odometry ground truth), :mod:`.facts` (manifest section, raw source of a store) and :mod:`.build`
(plan the jobs, open one sequence); the commands ``build kitti`` and ``synth kitti`` (``cli_*.py``)."""

from selfodom_data.datasets.base import PackageDataset

from .facts import DATASET as NAME
from .facts import SUMMARY_COLUMNS

DATASET = PackageDataset(NAME, "KITTI build", SUMMARY_COLUMNS, __name__)
