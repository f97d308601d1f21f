"""The new datasets end to end at tiny sizes: synthetic ROS bag and EuRoC folder -> shards -> labels ->
``selfodom-train`` (the pipeline picked from the shards) -> ``selfodom-eval predict`` + ``ate``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

REPO = Path(__file__).resolve().parent.parent
MODEL = REPO / "tests" / "data" / "identity_depth.ts"  # depth = 2 + 30 * mean(image) m, exact anywhere
TINY = [
    "--stage",
    "coarse",
    "--window",
    "3",
    "height=64",
    "width=96",
    "epochs_coarse=1",
    "epoch_size=2",
    "batch_size=1",
    "pose_hidden=16",
    "imagenet_weights=none",
    "val_fraction=0",
    "workers=0",
    "threads=1",
    "progress=false",
    "tensorboard=false",
    "export=false",
]


def _data(*args) -> str:
    from selfodom_data.cli import app

    r = CliRunner().invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r.output


def _shards(kind: str, root: Path) -> Path:
    raw, shards = root / "raw", root / "shards"
    if kind == "rosbag":
        _data("synth", "rosbag", raw, "--frames", 8, "--scale", 0.25, "--format", "ros1")
        _data("build", "rosbag", raw / "synth.bag", "--config", raw / "rig.yaml", "--out", shards,
              "--width", 96, "--height", 64, "--no-progress")  # fmt: skip
    else:
        _data("synth", "euroc", raw, "-s", "MH_01_easy", "--frames", 8, "--scale", 0.5, "--no-progress")
        _data("build", "euroc", raw, "--out", shards, "--width", 96, "--height", 64, "--no-progress")
    _data("label", shards, "--depth-model", MODEL, "--min-points", 10, "--no-progress")
    return shards


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["rosbag", "euroc"])
def test_train_predict_and_ate_on_the_new_datasets(kind, tmp_path):
    from selfodom_model.eval_cli import app as eval_app
    from selfodom_model.train_cli import app as train_app

    shards = _shards(kind, tmp_path)
    run = tmp_path / "run"
    r = CliRunner().invoke(train_app, [str(shards), "--out", str(run), *TINY])  # no --config: from the shards
    assert r.exit_code == 0, r.output
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["dataset"] == "auto" and cfg["use_imu"] is True  # the generic vio.yaml: IMU in the shards
    assert (run / "checkpoints" / "last.pt").is_file() or list(run.rglob("*.pt"))
    pred = tmp_path / "pred"
    r = CliRunner().invoke(
        eval_app, ["predict", str(run), str(shards), "--split", "train", "--out", str(pred)]
    )
    assert r.exit_code == 0, r.output
    seq = "synth" if kind == "rosbag" else "MH_01_easy"
    est, gt = pred / f"{seq}.tum", pred / "gt" / f"{seq}.tum"
    assert est.is_file() and gt.is_file()
    out = tmp_path / "ate.json"
    r = CliRunner().invoke(eval_app, ["ate", str(est), str(gt), "--align", "se3", "--json", str(out)])
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    assert doc["pairs"] == 8 and np.isfinite(doc["ate_rmse"]) and doc["ate_rmse"] >= 0, doc
