"""The ordinary install: a wheel (not ``-e``) carries the manifest and the pipelines; it works anywhere."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _tracked_copy(dst: Path) -> Path:
    """The files git tracks (what a clean clone has), else the tree without caches and build outputs."""
    try:
        names = subprocess.run(
            ["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.split("\n")
    except (OSError, subprocess.CalledProcessError):
        shutil.copytree(
            REPO, dst, ignore=shutil.ignore_patterns(".git", "__pycache__", "*.egg-info", "build")
        )
        return dst
    for n in filter(None, names):
        if (REPO / n).is_file():
            (dst / n).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / n, dst / n)
    return dst


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = _tracked_copy(tmp / "src")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"), str(src)],
        check=True,
        capture_output=True,
    )
    (whl,) = (tmp / "dist").glob("selfodom-*.whl")
    subprocess.run(
        [*pip, "install", "--no-deps", "--target", str(tmp / "site"), str(whl)],
        check=True,
        capture_output=True,
    )
    return tmp / "site"


def _run(site: Path, code: str, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(site))
    return subprocess.run(
        [sys.executable, "-c", code, *args], cwd=cwd, env=env, capture_output=True, text=True
    )


@pytest.mark.slow
def test_wheel_ships_manifest_and_pipelines_identically(site, tmp_path):
    assert (site / "selfodom_data" / "data_manifest.yaml").read_bytes() == (
        REPO / "data_manifest.yaml"
    ).read_bytes()
    for p in (REPO / "pipelines").glob("*.yaml"):
        assert (site / "selfodom_model" / "pipelines" / p.name).read_bytes() == p.read_bytes()
    r = _run(
        site,
        "import selfodom_data, selfodom_data.manifest as m; print(selfodom_data.__file__); "
        "print(m.packaged_manifest_path())",
        tmp_path,
    )
    assert r.returncode == 0, r.stderr
    pkg, manifest = r.stdout.split()
    assert Path(pkg).is_relative_to(site) and Path(manifest) == site / "selfodom_data" / "data_manifest.yaml"


@pytest.mark.slow
def test_wheel_builds_kitti_from_another_folder(site, kitti_raw_sample, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    r = _run(
        site,
        "import sys; from selfodom_data.cli import app; sys.argv[0] = 'selfodom-data'; app()",
        elsewhere,
        "build",
        "kitti",
        str(kitti_raw_sample),
        "--out",
        "shards",
        "--drive",
        "2011_09_26_drive_0052",
        "--width",
        "104",
        "--height",
        "32",
        "--no-progress",
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert (elsewhere / "shards" / "kitti" / "2011_09_26_drive_0052.zarr" / "zarr.json").is_file()


@pytest.mark.slow
def test_wheel_finds_the_bundled_demo_config_from_another_folder(site, tmp_path):
    code = (
        "from selfodom_model.training.config import config_file, load_config; p = config_file('demo'); "
        "print(p); print(load_config(p).window)"
    )
    r = _run(site, code, tmp_path)
    assert r.returncode == 0, r.stderr
    path, window = r.stdout.split()
    assert Path(path) == site / "selfodom_model" / "pipelines" / "demo.yaml" and window == "3"
    r = _run(site, "from selfodom_model.training.config import config_file; config_file('nope')", tmp_path)
    listed = "not a bundled pipeline: demo, kitti_vio, kitti_vo, mvsec_vio, vio, vo"
    assert r.returncode == 1 and listed in r.stderr
