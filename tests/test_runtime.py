"""selfodom_model.runtime: what training and evaluation share (input transforms, weights, TorchScript), and
evaluation that runs without the trainer: no module of ``selfodom_model/evaluate`` or
``selfodom_model/runtime`` imports ``selfodom_model.training``, and ``selfodom-eval predict`` / ``depth``
run end to end with no ``selfodom_model.training`` module loaded."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_shards import make_shards

from selfodom_model.networks import DepthNet, PoseNet
from selfodom_model.runtime.inputs import imu_to_frame, resize_images, to_float_images
from selfodom_model.runtime.weights import CHECKPOINT_FORMAT, CheckpointError, PoseFeed, load_posenet

PACKAGE = Path(__file__).resolve().parents[1] / "selfodom_model"
OFF_THE_TRAINER = ("evaluate", "runtime")


def _imports(path: Path) -> list[str]:
    """Absolute module names a file imports (relative imports resolved against its package)."""
    pkg = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1])
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            out.append(base)
            out += [f"{base}.{a.name}" for a in node.names]
    return out


@pytest.mark.parametrize("folder", OFF_THE_TRAINER)
def test_no_module_imports_the_trainer(folder):
    files = sorted((PACKAGE / folder).glob("*.py"))
    assert files
    bad = [
        f"{f.name}: {m}"
        for f in files
        for m in _imports(f)
        if m == "selfodom_model.training" or m.startswith("selfodom_model.training.")
    ]
    assert not bad, bad


def test_import_scan_sees_relative_and_absolute_imports(tmp_path):
    """The scan above would notice an offender (it resolves ``from ..training import x``)."""
    mod = PACKAGE / "evaluate" / "_probe_for_scan.py"
    try:
        mod.write_text("from ..training import config\nimport selfodom_model.training.data\n")
        got = _imports(mod)
    finally:
        mod.unlink()
    assert "selfodom_model.training.config" in got and "selfodom_model.training.data" in got


def _checkpoint(path: Path, net: PoseNet, config: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": CHECKPOINT_FORMAT,
            "posenet": net.state_dict(),
            "config": config,
            "posenet_config": net.config,
        },
        path,
    )
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Shards with a test store, a trainer-format run folder (window 3 at 16x32) and a depth.ts."""
    from selfodom_model.training.export import export_depth_model

    root = tmp_path_factory.mktemp("runtime")
    shards = root / "shards"
    make_shards(shards, {"s0": "train", "t0": "test"}, n_frames=9, height=64, width=64)
    torch.manual_seed(0)
    net = PoseNet(use_imu=True, hidden=16, visual_dim=16, imu_hidden=8, lstm_layers=1, init_scale=1.0)
    run = root / "run"
    _checkpoint(
        run / "checkpoints" / "last.pt", net, {"window": 3, "height": 16, "width": 32, "imu_frame": "imu"}
    )
    depth = export_depth_model(DepthNet(min_depth=0.5, max_depth=50.0), root / "depth.ts", 64, 64)
    return shards, run, depth, net


def test_evaluation_runs_without_the_trainer(files, tmp_path):
    shards, run, depth, _ = files
    code = f"""
import json, sys
from typer.testing import CliRunner
from selfodom_model.eval_cli import app
run, shards = {str(run)!r}, {str(shards)!r}
pred, dj = {str(tmp_path / "pred")!r}, {str(tmp_path / "d.json")!r}
r1 = CliRunner().invoke(app, ["predict", run, shards, "--out", pred])
r2 = CliRunner().invoke(app, ["depth", {str(depth)!r}, shards, "--json", dj])
loaded = sorted(m for m in sys.modules if m.startswith("selfodom_model.training"))
print(json.dumps({{"codes": [r1.exit_code, r2.exit_code], "out": r1.output + r2.output, "loaded": loaded}}))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["codes"] == [0, 0], doc["out"]
    assert doc["loaded"] == [], doc["loaded"]
    summary = json.loads((tmp_path / "pred" / "predict.json").read_text())
    assert (summary["window"], summary["size"], summary["imu_frame"]) == (3, [16, 32], "imu")
    assert (tmp_path / "pred" / "t0.txt").is_file() and (tmp_path / "d.json").is_file()


def test_pose_feed_from_each_kind_of_file(files, tmp_path):
    from selfodom_model.training.export import export_pose_model

    _, run, _, net = files
    got, feed = load_posenet(run)
    assert isinstance(feed, PoseFeed) and feed.path == run / "checkpoints" / "last.pt"
    assert (feed.window, feed.size, feed.imu_frame, feed.config["window"]) == (3, (16, 32), "imu", 3)
    assert not got.training and all(torch.equal(v, net.state_dict()[k]) for k, v in got.state_dict().items())
    ts = export_pose_model(net, tmp_path / "pose.ts", height=24, width=40, window=4, imu_samples=11)
    _, feed = load_posenet(ts)
    assert (feed.window, feed.size, feed.imu_frame, feed.config) == (4, (24, 40), "camera", {})
    plain = tmp_path / "plain.pt"
    torch.save(net.state_dict(), plain)
    got, feed = load_posenet(plain)  # a foreign state dict records nothing: the shards' own values
    assert (feed.window, feed.size) == (None, None) and got.hidden == 16 and got.use_imu
    with pytest.raises(CheckpointError, match="bad.pt: holds no PoseNet weights"):
        torch.save({"x": torch.zeros(3)}, tmp_path / "bad.pt")
        load_posenet(tmp_path / "bad.pt")


def test_input_transforms():
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (2, 8, 12, 1), dtype=np.uint8)
    x = to_float_images(grey)
    assert x.shape == (2, 3, 8, 12) and x.dtype == torch.float32
    assert torch.equal(x[:, 0], x[:, 2]) and float(x.max()) <= 1.0
    torch.testing.assert_close(x[:, 0], torch.from_numpy(grey[..., 0] / 255.0).float())
    assert resize_images(x, (8, 12)) is x and resize_images(x, (4, 6)).shape == (2, 3, 4, 6)
    imu = rng.normal(size=(3, 5, 6))
    T = np.eye(4)
    T[:3, :3] = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]  # camera <- IMU (x fwd, y left, z up)
    cam = imu_to_frame(imu, T, "camera")
    np.testing.assert_allclose(cam[..., :3], imu[..., :3] @ T[:3, :3].T, rtol=1e-6)
    np.testing.assert_allclose(cam[..., 3:], imu[..., 3:] @ T[:3, :3].T, rtol=1e-6)
    assert np.array_equal(imu_to_frame(imu, T, "imu"), imu.astype(np.float32))
    with pytest.raises(ValueError, match="imu_frame"):
        imu_to_frame(imu, T, "world")
