"""`selfodom-train` end to end in a fresh process: flags and key=value overrides land in RUN/config.yaml,
the exports load with plain torch, and no reader library (pykitti, h5py, open3d, cv2) was imported."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
import yaml
from synthetic_shards import make_shards

from selfodom_model.training import Config, ConfigError, load_config, parse_overrides, pipeline_path

REPO = Path(__file__).resolve().parent.parent
FORBIDDEN = ("pykitti", "h5py", "open3d", "cv2")

SCRIPT = textwrap.dedent("""
    import json, sys
    from selfodom_model.train_cli import app
    try:
        app(sys.argv[2:], standalone_mode=False)
    finally:
        bad = sorted(m for m in sys.modules if m.split(".")[0] in {forbidden!r})
        open(sys.argv[1], "w").write(json.dumps(bad))
""")


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.slow
def test_cli_run_saves_resolved_config_exports_and_imports_no_readers(tmp_path):
    shards = tmp_path / "shards"
    make_shards(shards, {"a": "train"}, n_frames=5, height=64, width=96, labels=None)
    run = tmp_path / "run"
    script = tmp_path / "cli_run.py"
    script.write_text(SCRIPT.format(forbidden=set(FORBIDDEN)))
    mods = tmp_path / "mods.json"
    args = [
        str(shards),
        "--config",
        str(REPO / "pipelines" / "demo.yaml"),
        "--stage",
        "depth-pretrain",
        "--out",
        str(run),
        "--no-lstm",
        "--window",
        "3",
        "height=64",
        "width=64",
        "epoch_size=2",
        "epochs_depth_pretrain=1",
        "lr_depth_pretrain=2e-4",
        "progress=false",
        "threads=1",
    ]
    p = subprocess.run(
        [sys.executable, str(script), str(mods), *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    assert json.loads(mods.read_text()) == []
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["lstm"] is False and saved["window"] == 3 and saved["lr_depth_pretrain"] == 2e-4
    assert saved["stage"] == "depth-pretrain" and saved["pose_hidden"] == 128  # from demo.yaml
    assert (saved["height"], saved["width"]) == (64, 64) and saved["shards"] == str(shards)
    cfg = load_config(run / "config.yaml")
    assert cfg.epoch_size == 2 and cfg.lstm is False
    torch.set_grad_enabled(False)
    for d in (run / "export", run / "depth-pretrain" / "export"):
        depth = torch.jit.load(str(d / "depth.ts"))
        y = depth(torch.rand(2, 3, 64, 64))
        assert y.shape == (2, 1, 64, 64) and float(y.min()) >= 0.1 - 1e-4 and float(y.max()) <= 100 + 1e-3
        pose = torch.jit.load(str(d / "pose.ts"))
        assert pose(torch.rand(1, 3, 3, 64, 64), torch.randn(1, 2, 5, 6)).shape == (1, 2, 6)
    torch.set_grad_enabled(True)
    assert "run folder" in p.stdout and "depth-pretrain" in p.stdout


def test_config_files_overrides_and_errors(tmp_path):
    vio = load_config(pipeline_path("kitti_vio"))
    vo = load_config(pipeline_path("kitti_vo"))
    mv = load_config(pipeline_path("mvsec_vio"))
    demo = load_config(pipeline_path("demo"))
    assert vio.use_imu and not vo.use_imu and mv.dataset == "mvsec" and mv.use_imu
    for c in (vio, vo, mv):  # the paper's settings, and the fine stage that keeps the metric scale
        assert (c.window, c.batch_size, c.epoch_size, c.lr_coarse, c.lr_depth_pretrain) == (
            5,
            4,
            1000,
            1e-4,
            1e-4,
        )
        assert (c.epochs_coarse, c.epochs_fine, c.imagenet_weights, c.val_fraction) == (50, 150, "auto", 0.05)
        assert (c.lr_fine, c.lr_fine_depth, c.fine_pose_warmup, c.coarse_t_init) == (1e-5, 1e-4, 0, "search")
        paper = load_config(pipeline_path("kitti_vio"), {"paper_recipe": "true"})
        assert (paper.lr_fine, paper.stage_lrs("fine"), paper.fine_depth_init) == (
            1e-5,
            [1e-5, 1e-5],
            "paper",
        )
        assert c.betas == [0.9, 0.999] and (c.lambda_pho, c.lambda_gc, c.lambda_refine, c.lambda_smooth) == (
            1.0,
            0.5,
            1.0,
            0.1,
        )
        assert c.bidirectional and c.pose_hidden == 1024 and c.stage == "all"
    assert (demo.height, demo.width, demo.window) == (64, 208, 3)
    c = load_config(
        pipeline_path("kitti_vio"),
        parse_overrides(
            [
                "lr_coarse=3e-5",
                "use_imu=false",
                "betas=[0.8,0.99]",
                "height=128",
                "width=416",
                "sequences=00,02",
                "init_from=none",
            ]
        ),
    )
    assert c.lr_coarse == 3e-5 and c.use_imu is False and c.betas == [0.8, 0.99]
    assert (c.height, c.width) == (128, 416) and c.sequences == ["00", "02"] and c.init_from is None
    with pytest.raises(ConfigError, match="did you mean 'lr_coarse'"):
        load_config(None, {"lr_corse": 1})
    with pytest.raises(ConfigError, match="window"):
        load_config(None, {"window": "five"})
    with pytest.raises(ConfigError, match="stage"):
        load_config(None, {"stage": "medium"})
    with pytest.raises(ConfigError, match="height"):
        load_config(None, {"height": 64})
    bad = tmp_path / "bad.yaml"
    bad.write_text("epochs_coarse: [1\n")
    with pytest.raises(ConfigError, match="bad.yaml: not valid YAML"):
        load_config(bad)
    from selfodom_model.training import save_config

    save_config(c, tmp_path / "c.yaml")
    assert load_config(tmp_path / "c.yaml") == c
    assert Config().stages() == ["coarse", "fine"] and Config(stage="fine").stages() == ["fine"]


def test_pipeline_path_prefers_the_package_data(tmp_path, monkeypatch):
    """A wheel ships the pipelines as package data (selfodom_model/pipelines/): found first; the source tree
    (no package data) falls back to the repository's pipelines/."""
    from selfodom_model.training import config as config_module

    assert pipeline_path("demo") == REPO / "pipelines" / "demo.yaml"
    assert pipeline_path("demo.yaml") == REPO / "pipelines" / "demo.yaml"
    packaged = tmp_path / "selfodom_model" / "pipelines"
    packaged.mkdir(parents=True)
    (packaged / "demo.yaml").write_text("window: 7\n")
    monkeypatch.setattr(config_module, "packaged_pipelines", lambda: packaged)
    assert pipeline_path("demo") == packaged / "demo.yaml" and load_config(pipeline_path("demo")).window == 7
    assert pipeline_path("kitti_vo") == REPO / "pipelines" / "kitti_vo.yaml"  # not packaged: the repository's
    with pytest.raises(ConfigError, match="nope.yaml: bundled pipeline config not found"):
        pipeline_path("nope")


def test_training_reexports_resolve_to_their_modules():
    import importlib

    import selfodom_model.training as training

    for name in training.__all__:
        value = getattr(training, name)
        home = importlib.import_module(training._HOME[name], "selfodom_model.training")
        assert value is getattr(home, name), name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        training.nope  # noqa: B018


def test_version_comes_from_the_package_metadata():
    from importlib.metadata import version

    import selfodom_model

    assert selfodom_model.__version__ == version("selfodom")


@pytest.fixture()
def restore_logging():
    import logging

    from selfodom_model.cli_log import LOGGERS

    saved = {n: (logging.getLogger(n).level, list(logging.getLogger(n).handlers)) for n in LOGGERS}
    yield
    for n, (level, handlers) in saved.items():
        log = logging.getLogger(n)
        log.setLevel(level)
        log.handlers[:] = handlers


def test_cli_messages_go_through_logging_with_verbose_and_quiet(tmp_path, monkeypatch, restore_logging):
    from typer.testing import CliRunner

    from selfodom_model.train_cli import app

    shards = tmp_path / "shards"
    make_shards(shards, {"a": "train"}, n_frames=4, height=16, width=32, labels=None)
    monkeypatch.chdir(tmp_path)
    normal = CliRunner().invoke(app, [str(shards)])
    assert normal.exit_code == 1 and "config: " in normal.output and "kitti_vio.yaml" in normal.output
    quiet = CliRunner().invoke(app, [str(shards), "--quiet"])
    assert quiet.exit_code == 1 and "config: " not in quiet.output and "error: " in quiet.output
    verbose = CliRunner().invoke(app, [str(shards), "-v"])
    assert verbose.exit_code == 1 and "config: " in verbose.output
    import logging

    assert logging.getLogger("selfodom_model").level == logging.DEBUG
    assert len([h for h in logging.getLogger("selfodom_model").handlers if "Stderr" in type(h).__name__]) == 1


def test_atomic_write_replaces_whole_files_or_nothing(tmp_path):
    from selfodom_model.atomic import atomic_write, atomic_write_text

    p = atomic_write_text(tmp_path / "sub" / "a.txt", "one\n")
    assert p.read_text() == "one\n"

    def broken(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(p, broken)
    assert p.read_text() == "one\n" and sorted(x.name for x in p.parent.iterdir()) == ["a.txt"]
    atomic_write(p, lambda tmp: tmp.write_bytes(b"two"), fsync=True)
    assert p.read_bytes() == b"two"
