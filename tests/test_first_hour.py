"""What a newcomer met in the first hour (issue 21): the offline ImageNet error, sequence names, the CPU
thread choice, the synth messages, the build's drive hint, the warnings' paths, --resume on a finished
run, one colour scale for depth pictures."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from synthetic_shards import make_shards
from typer.testing import CliRunner


# ------------------------------------------------------------------------------ offline ImageNet
def test_offline_imagenet_auto_is_one_error_line_and_leaves_no_run_folder(tmp_path, monkeypatch):
    """No cached file and no network (conftest refuses every download): exit 1, one `error:` line that
    says what to download and where to put it, and no run folder."""
    from selfodom_model.train_cli import app
    from selfodom_model.training.imagenet import IMAGENET_URL, imagenet_cache_path

    shards = tmp_path / "shards"
    make_shards(shards, {"a": "train", "b": "test"}, n_frames=6, height=16, width=32)
    run = tmp_path / "runs" / "x"
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, [str(shards), "--out", str(run), "--imagenet-weights", "auto", "threads=1"])
    assert r.exit_code == 1, r.output
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in r.output, r.output
    for needle in (
        IMAGENET_URL,
        str(imagenet_cache_path()),
        "imagenet_weights=PATH",
        "imagenet_weights=none",
    ):
        assert needle in errors[0]
    assert not run.exists() and not (tmp_path / "runs").exists()


# ------------------------------------------------------------------------------ sequence names
def test_sequence_names_by_id_dataset_and_end_of_id():
    from selfodom_data.shards import match_sequences, sequence_name_matches

    assert sequence_name_matches("kitti", "2011_09_26_drive_0052", "0052") == 1
    assert sequence_name_matches("kitti", "2011_09_26_drive_0052", "kitti/0052") == 1
    assert sequence_name_matches("kitti", "2011_09_26_drive_0052", "2011_09_26_drive_0052") == 2
    assert sequence_name_matches("kitti", "2011_09_26_drive_0052", "kitti/2011_09_26_drive_0052") == 2
    assert sequence_name_matches("kitti", "2011_09_26_drive_0052", "mvsec/0052") == 0
    assert sequence_name_matches("kitti", "2011_09_26_drive_0052", "052") == 0  # whole words only
    stores = [("kitti", "09"), ("kitti", "2011_09_26_drive_0052"), ("kitti", "2011_09_28_drive_0052")]
    assert match_sequences(stores, ["09"]) == ({0}, [], {})
    assert match_sequences(stores, ["2011_09_26_drive_0052"]) == ({1}, [], {})
    chosen, unknown, ambiguous = match_sequences(stores, ["0052", "77"])
    assert (
        chosen == set()
        and unknown == ["77"]
        and set(ambiguous["0052"])
        == {
            "kitti/2011_09_26_drive_0052",
            "kitti/2011_09_28_drive_0052",
        }
    )


def test_select_and_open_stores_take_the_short_id(tmp_path):
    from selfodom_data.shards import ShardError, ShardStore, open_stores, select_stores

    root = tmp_path / "shards"
    make_shards(root, {"2011_09_26_drive_0052": "unassigned", "09": "test"}, n_frames=4, height=8, width=16)
    for name in ("0052", "2011_09_26_drive_0052", "kitti/2011_09_26_drive_0052", "kitti/0052"):
        assert [s.sequence for s in select_stores(root, [name])] == ["2011_09_26_drive_0052"], name
        assert [s.sequence for s in open_stores(root, sequences=[name])] == ["2011_09_26_drive_0052"]
    with pytest.raises(
        ShardError, match=r"no sequence \['0053'\].*kitti/2011_09_26_drive_0052.*end of its id"
    ):
        select_stores(root, ["0053"])
    with pytest.raises(ShardError, match="did you mean .*2011_09_26_drive_0052.zarr"):
        ShardStore(root / "kitti" / "0052.zarr")


# ------------------------------------------------------------------------------ CPU threads
def test_thread_choice_from_usable_cpus_and_load():
    from selfodom_model.training.threads import choose_threads

    assert choose_threads(3, cpus=2, load=9.0) == 3  # threads=N is taken as it is
    assert choose_threads(0, cpus=2, load=0.0) == 2  # an idle machine: every usable CPU
    assert choose_threads(0, cpus=2, load=1.3) == 1  # another job on one of 2 cores: one thread
    assert choose_threads(0, cpus=2, load=10.0) == 1  # never below one
    assert choose_threads(0, cpus=16, load=0.2, local_processes=4) == 4  # torchrun: shared by the ranks
    assert choose_threads(0, cpus=16, load=8.0, local_processes=2) == 4
    assert choose_threads(0, cpus=1, load=0.0, local_processes=4) == 1


def test_usable_cpus_follow_affinity_and_cgroup_quota(tmp_path, monkeypatch):
    import os

    from selfodom_data import cpus
    from selfodom_data.build import runner
    from selfodom_model.training import threads as th

    n = len(os.sched_getaffinity(0))
    assert 1 <= cpus.usable_cpus() <= n
    (tmp_path / "cpu.max").write_text("150000 100000\n")
    assert cpus.cgroup_quota(tmp_path) == 1.5
    (tmp_path / "cpu.max").write_text("max 100000\n")
    assert cpus.cgroup_quota(tmp_path) is None
    monkeypatch.setattr(cpus, "cgroup_quota", lambda: 1.5)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    assert cpus.usable_cpus() == 2  # a 1.5-CPU quota caps 4 usable CPUs at 2
    # one count for both halves: the build's workers and the trainer's threads see the quota alike
    assert runner.usable_cpus is th.usable_cpus is cpus.usable_cpus


def test_trainer_sets_and_records_the_chosen_threads(tmp_path):
    from selfodom_model.training import Config
    from selfodom_model.training.threads import usable_cpus
    from selfodom_model.training.trainer import Trainer

    before = torch.get_num_threads()
    try:
        t = Trainer(Config(shards=str(tmp_path), device="cpu", threads=0))
        assert 1 <= t.cfg.threads <= usable_cpus() and torch.get_num_threads() == t.cfg.threads
        assert Trainer(Config(shards=str(tmp_path), device="cpu", threads=1)).cfg.threads == 1
    finally:
        torch.set_num_threads(before)


def test_an_omp_num_threads_of_the_user_is_kept(monkeypatch):
    from selfodom_model.training.threads import set_torch_threads

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        assert set_torch_threads(0) == 1 and set_torch_threads(2) == 2 == torch.get_num_threads()
    finally:
        torch.set_num_threads(before)


# ------------------------------------------------------------------------------ synth messages
def test_synth_says_wrote_then_skipped_and_names_overwrite(tmp_path, monkeypatch):
    import functools

    import tqdm

    from selfodom_data.cli import app

    # tqdm redraws at most every 0.1 s: on a fast machine the 2-frame bar jumped from 0/2 to 2/2
    monkeypatch.setattr(tqdm, "tqdm", functools.partial(tqdm.tqdm, mininterval=0))

    args = [
        "synth",
        "kitti",
        str(tmp_path),
        "--frames",
        "2",
        "--width",
        "32",
        "--height",
        "16",
        "--drives",
        "1",
    ]
    first = CliRunner().invoke(app, [*args, "--no-progress"])
    assert first.exit_code == 0, first.output
    assert first.output.startswith("wrote ") and "synth kitti" not in first.output  # no bar
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0 and again.output.startswith("skipped ") and "--overwrite" in again.output
    other = CliRunner().invoke(app, [*args, "--seed", "1", "--no-progress"])
    assert other.exit_code == 1 and "--overwrite" in other.output and "pass overwrite" not in other.output
    bar = CliRunner().invoke(app, [*args, "--overwrite"])
    assert bar.exit_code == 0 and "1/2" in bar.output  # the bar moves per frame


# ------------------------------------------------------------------------------ the real sample
def test_build_of_the_sample_suggests_the_drive_that_is_there(kitti_raw_sample, tmp_path):
    from selfodom_data.cli import app

    r = CliRunner().invoke(
        app, ["build", "kitti", str(kitti_raw_sample), "--out", str(tmp_path / "s"), "--no-progress"]
    )
    assert r.exit_code == 1
    err = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "--drive 2011_09_26_drive_0052" in err[0], r.output


def test_warnings_show_the_raw_root_and_the_store_keeps_the_token(kitti_raw_sample, tmp_path):
    from selfodom_data.datasets.kitti.build import build_kitti
    from selfodom_data.datasets.kitti.reader import RAW_ROOT_TOKEN
    from selfodom_data.shards import ShardStore

    (res,) = build_kitti(
        kitti_raw_sample,
        tmp_path / "s",
        drives=["2011_09_26_drive_0052"],
        width=64,
        height=32,
        progress=False,
        summary=False,
    )
    shown = [w for w in res.warnings if "_extract/oxts folder" in w]
    assert shown and all(str(kitti_raw_sample) in w and RAW_ROOT_TOKEN not in w for w in shown)
    assert f"no {kitti_raw_sample}/2011_09_26/2011_09_26_drive_0052_extract/oxts folder" in shown[0]
    stored = ShardStore(res.path).attrs["warnings"]
    assert any(w.startswith(f"no {RAW_ROOT_TOKEN}/2011_09_26/") for w in stored)  # bytes of the store kept


# ------------------------------------------------------------------------------ --resume when done
@pytest.mark.slow  # two short trainings: ~10 s on idle cores, minutes on busy ones
def test_resume_of_a_finished_run_says_what_it_found(tmp_path, caplog):
    from selfodom_model.training import Config, train

    shards = tmp_path / "shards"
    make_shards(shards, {"a": "train", "b": "test"}, n_frames=6, height=64, width=64)
    kw = dict(
        shards=str(shards),
        out=str(tmp_path / "run"),
        stage="depth-pretrain",
        window=3,
        batch_size=2,
        epoch_size=2,
        epochs_depth_pretrain=1,
        workers=0,
        pose_hidden=16,
        progress=False,
        export=False,
        tensorboard=False,
        threads=1,
    )
    train(Config(**kw))
    with caplog.at_level(logging.WARNING, logger="selfodom_model"):
        train(Config(**kw, resume=True))
    msg = " ".join(r.getMessage() for r in caplog.records)
    assert "nothing to resume" in msg and "depth-pretrain" in msg and "epoch 1 of 1" in msg
    assert "epochs_depth_pretrain=N" in msg


# ------------------------------------------------------------------------------ one colour scale
def test_depth_pictures_share_the_inspect_colour_scale(tmp_path):
    from matplotlib.colors import LogNorm

    from selfodom_data.viz.pictures import depth_range
    from selfodom_model.evaluate.plots import depth_colour_norm, depth_colour_range, save_depth_png

    rng = np.random.default_rng(0)
    gt = np.where(rng.random((32, 96)) < 0.1, rng.uniform(3, 50, (32, 96)), 0).astype(np.float32)
    gt[0, 0] = np.nan
    pred = rng.uniform(2, 90, (32, 96)).astype(np.float32)
    for maps in ((gt,), (np.zeros_like(gt), pred), (None, np.zeros_like(gt))):
        assert depth_colour_range(*maps) == depth_range(*maps)
    norm = depth_colour_norm(gt, pred)
    assert isinstance(norm, LogNorm) and (norm.vmin, norm.vmax) == depth_range(gt)
    assert norm(norm.vmin * 2) == pytest.approx(np.log(2) / np.log(norm.vmax / norm.vmin))  # log steps
    out = save_depth_png(rng.integers(0, 255, (32, 96, 3), dtype=np.uint8), gt, pred, tmp_path / "d.png")
    assert out.stat().st_size > 0
