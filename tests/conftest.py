"""Shared fixtures: the real KITTI sample (skipped when absent) and tiny synthetic data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
REAL_DATA = Path(os.environ.get("SELFODOM_REAL_DATA", REPO.parent / "shared" / "real_data"))
KITTI_RAW_SAMPLE = REAL_DATA / "kitti_raw_sample"
ODOMETRY_POSES = REAL_DATA / "kitti_odometry_poses"


@pytest.fixture(scope="session")
def kitti_raw_sample() -> Path:
    """Root of the real KITTI raw sample (drive 2011_09_26_drive_0052 + OXTS of 0033/0034)."""
    if not (KITTI_RAW_SAMPLE / "2011_09_26" / "calib_cam_to_cam.txt").exists():
        pytest.skip(f"real KITTI sample not found at {KITTI_RAW_SAMPLE}")
    return KITTI_RAW_SAMPLE


@pytest.fixture(scope="session")
def odometry_poses() -> Path:
    if not (ODOMETRY_POSES / "09.txt").exists():
        pytest.skip(f"KITTI odometry poses not found at {ODOMETRY_POSES}")
    return ODOMETRY_POSES


@pytest.fixture(autouse=True)
def _no_downloads(tmp_path_factory, monkeypatch):
    """No test downloads anything: an empty torch.hub cache, and a downloader that refuses."""
    import torch

    monkeypatch.setenv("TORCH_HOME", str(tmp_path_factory.mktemp("torch_home")))

    def refuse(url, *args, **kwargs):
        raise OSError(f"tests may not download ({url})")

    monkeypatch.setattr(torch.hub, "download_url_to_file", refuse)


def pytest_terminal_summary(terminalreporter) -> None:
    """The number of generated bad inputs the property-based tests tried (tests/test_bad_inputs.py)."""
    import sys

    mod = sys.modules.get("bad_input_cases")
    if mod is None or not mod.CASES:
        return
    rows = ", ".join(f"{k} {n} ({mod.ERRORS[k]} refused)" for k, n in sorted(mod.CASES.items()))
    terminalreporter.write_line(f"bad-input cases tried: {sum(mod.CASES.values())}: {rows}")
