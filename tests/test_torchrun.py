"""torchrun beyond one node on this machine (gloo, CPU, tiny sizes): two ``torchrun --nnodes 2
--nproc-per-node 1`` agents meeting at a c10d rendezvous on 127.0.0.1 train exactly as ``--nnodes 1
--nproc-per-node 2`` does (the same losses, step by step, the same weights); with ``--max-restarts 1`` a
rank killed (SIGKILL) mid-epoch restarts the group, which resumes from the last checkpoint and ends with
the same step count, losses and weights as the run that was never interrupted; killed before the first
checkpoint, the group starts the run again."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from synthetic_shards import make_shards

pytestmark = pytest.mark.slow

SCRIPT = textwrap.dedent("""
    import json, os, sys
    from selfodom_model.training import Config, train

    shards, out, res_dir = sys.argv[1], sys.argv[2], sys.argv[3]
    rank = int(os.environ["RANK"])
    attempt = int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0"))
    kill_at = int(os.environ.get("SELFODOM_TEST_KILL_AT", "0"))  # rank 1 of the first attempt dies there
    cfg = Config(shards=shards, out=out, stage="depth-pretrain", window=3, batch_size=1, epoch_size=4,
                 epochs_depth_pretrain=2, workers=0, pose_hidden=16, log_every=1, progress=False,
                 export=False, threads=1, val_fraction=0, tensorboard=False, imagenet_weights="none")

    def on_step(step):
        if kill_at and attempt == 0 and rank == 1 and step == kill_at:
            os.kill(os.getpid(), 9)

    res = train(cfg, on_step=on_step)
    json.dump({"rank": rank, "steps": res.steps, "group_rank": os.environ["GROUP_RANK"], "attempt": attempt},
              open(os.path.join(res_dir, f"rank{rank}.json"), "w"))
""")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_TMP: list[Path] = []  # the folder of this module's temporary files (torchrun's log folders among them)


@pytest.fixture(scope="module", autouse=True)
def _torchrun_tmp(tmp_path_factory):
    """torchrun writes a ``torchelastic_*`` log folder per agent into TMPDIR and leaves it: keep them in
    pytest's temporary tree (cleaned by pytest) instead of /tmp."""
    _TMP[:] = [tmp_path_factory.mktemp("tmpdir")]
    yield
    _TMP.clear()


def env(**extra: str) -> dict[str, str]:
    repo = str(Path(__file__).resolve().parent.parent)
    tmp = {"TMPDIR": str(_TMP[0])} if _TMP else {}
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": repo, **tmp, **extra}


def torchrun(*args: str) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", *args]


def job(tmp: Path, shards: Path, name: str) -> tuple[Path, Path, list[str]]:
    script = tmp / "run_ddp.py"
    script.write_text(SCRIPT)
    out, res = tmp / name / "run", tmp / name / "res"
    res.mkdir(parents=True)
    return out, res, [str(script), str(shards), str(out), str(res)]


def losses(run: Path) -> list[tuple[int, float]]:
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return [(r["step"], r["loss"]) for r in recs if r["event"] == "step"]


def last_losses(run: Path) -> list[tuple[int, float]]:
    """One loss per step, the last one logged (a restarted run logs the steps after its checkpoint again)."""
    return sorted(dict(losses(run)).items())


def weights(run: Path) -> dict[str, torch.Tensor]:
    c = torch.load(run / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    return {
        **{f"p.{k}": v for k, v in c["posenet"].items()},
        **{f"d.{k}": v for k, v in c["depthnet"].items()},
    }


def same_weights(a: Path, b: Path) -> bool:
    wa, wb = weights(a), weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def two_agents(port: int, argv: list[str], environ: dict[str, str] | None = None) -> list[subprocess.Popen]:
    common = ["--nnodes=2", "--nproc-per-node=1", "--rdzv-backend=c10d", f"--rdzv-endpoint=127.0.0.1:{port}"]
    common += ["--rdzv-id=selfodom-test", "--local-addr=127.0.0.1"]
    return [
        subprocess.Popen(
            torchrun(*common, *argv),
            env=environ or env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for _ in range(2)
    ]


def finish(procs: list[subprocess.Popen]) -> None:
    outs = [p.communicate(timeout=900)[0] for p in procs]
    assert [p.returncode for p in procs] == [0] * len(procs), "\n----\n".join(o[-4000:] for o in outs)


def elastic_one_node(argv: list[str], environ: dict[str, str]) -> None:
    """One node x 2 processes with ``--max-restarts 1``; the run must end with exit status 0."""
    args = ["--nnodes=1", "--nproc-per-node=2", "--max-restarts=1", "--master-addr=127.0.0.1"]
    args += [f"--master-port={free_port()}"]
    p = subprocess.run(torchrun(*args, *argv), env=environ, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("torchrun") / "shards"
    make_shards(root, {"a": "train"}, n_frames=6, height=64, width=64, labels=None)
    return root


@pytest.fixture(scope="module")
def one_node(shards, tmp_path_factory) -> Path:
    """The reference: 2 processes on one node, 2 epochs of 2 steps."""
    out, _, argv = job(tmp_path_factory.mktemp("one"), shards, "one_node")
    args = ["--nnodes=1", "--nproc-per-node=2", "--master-addr=127.0.0.1", f"--master-port={free_port()}"]
    p = subprocess.run(torchrun(*args, *argv), env=env(), capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    assert [s for s, _ in losses(out)] == [1, 2, 3, 4]
    return out


def test_two_nodes_train_like_two_processes_on_one_node(shards, one_node, tmp_path):
    out, res, argv = job(tmp_path, shards, "two_nodes")
    finish(two_agents(free_port(), argv))
    ranks = [json.loads((res / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert sorted(r["group_rank"] for r in ranks) == ["0", "1"]  # one rank on each node (agent)
    assert [r["steps"] for r in ranks] == [4, 4]
    assert losses(out) == losses(one_node)  # step by step, bit for bit
    assert same_weights(out, one_node)


@pytest.mark.parametrize("nodes", [1, 2])
def test_elastic_restart_resumes_from_the_last_checkpoint(shards, one_node, tmp_path, nodes):
    """--max-restarts 1: rank 1 is killed (SIGKILL) at step 3, mid-epoch 2; torchrun restarts the group (on
    two nodes the other agent restarts for the membership change), the trainer sees the restart and resumes
    from the checkpoint of step 2 by itself (the script sets no resume), and the run finishes like the run
    that never failed."""
    out, res, argv = job(tmp_path, shards, f"elastic{nodes}")
    kill = env(SELFODOM_TEST_KILL_AT="3")
    if nodes == 1:
        elastic_one_node(argv, kill)
    else:
        finish(two_agents(free_port(), ["--max-restarts=1", *argv], environ=kill))
    ranks = [json.loads((res / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["steps"] for r in ranks] == [4, 4]  # the uninterrupted step count
    assert max(r["attempt"] for r in ranks) == 1  # the failed rank's agent restarted once
    steps = [s for s, _ in losses(out)]
    assert steps[:2] == [1, 2] and steps[-2:] == [3, 4] and len(steps) >= 4  # steps after step 2 ran again
    assert last_losses(out) == losses(one_node)  # bit for bit
    assert same_weights(out, one_node)


def test_elastic_restart_before_the_first_checkpoint_starts_over(shards, one_node, tmp_path):
    """Rank 1 killed at step 1, before the first checkpoint (end of epoch 1, step 2): the restarted group
    finds a run folder without ``last.pt`` and starts the run again from the beginning (nothing to resume is
    not an error here), ending like the run that never failed."""
    out, res, argv = job(tmp_path, shards, "elastic_early")
    elastic_one_node(argv, env(SELFODOM_TEST_KILL_AT="1"))
    ranks = [json.loads((res / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["steps"] for r in ranks] == [4, 4] and max(r["attempt"] for r in ranks) == 1
    assert list((out / "checkpoints").glob(".*.tmp-*")) == []  # no half-written checkpoint left
    assert last_losses(out) == losses(one_node)  # bit for bit
    assert same_weights(out, one_node)
