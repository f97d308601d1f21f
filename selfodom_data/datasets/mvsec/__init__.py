"""MVSEC: :mod:`.reader` (HDF5), :mod:`.calibration` (camchain), :mod:`.rectification` (DAVIS fisheye),
:mod:`.clocks`, :mod:`.facts` (manifest section, raw source of a store), :mod:`.build` (plan the jobs,
open one sequence); the commands ``build mvsec`` and ``synth mvsec`` (``cli_*.py``)."""

from selfodom_data.datasets.base import PackageDataset

from .facts import DATASET as NAME
from .facts import SUMMARY_COLUMNS

DATASET = PackageDataset(NAME, "MVSEC build", SUMMARY_COLUMNS, __name__)
