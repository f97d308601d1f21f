"""DDP: two CPU processes under torchrun (gloo) train in lockstep; only rank 0 writes."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap

import pytest
import torch
from synthetic_shards import make_shards

SCRIPT = textwrap.dedent("""
    import json, os, sys
    import torch
    from selfodom_model.training import Config, train

    shards, out, res_dir = sys.argv[1:4]
    cfg = Config(shards=shards, out=out, stage="depth-pretrain", window=3, batch_size=1, epoch_size=4,
                 epochs_depth_pretrain=1, workers=0, pose_hidden=32, log_every=1, progress=False,
                 export=False, augment=True, augment_prob=1.0)
    res = train(cfg)
    rank = int(os.environ["RANK"])
    sums = {n: float(p.detach().double().sum()) for n, p in
            list(res.posenet.named_parameters()) + list(res.depthnet.named_parameters())}
    json.dump({"rank": rank, "steps": res.steps, "sums": sums,
               "backend": torch.distributed.get_backend() if torch.distributed.is_initialized() else None},
              open(os.path.join(res_dir, f"rank{rank}.json"), "w"))
""")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_torchrun_two_processes_gloo(tmp_path):
    shards = tmp_path / "shards"
    make_shards(shards, {"a": "train"}, n_frames=6, height=64, width=64, labels=None)
    script = tmp_path / "ddp_run.py"
    script.write_text(SCRIPT)
    out, res_dir = tmp_path / "run", tmp_path / "res"
    res_dir.mkdir()
    env = dict(os.environ, OMP_NUM_THREADS="1", TMPDIR=str(tmp_path))  # torchrun leaves a log folder there
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nnodes=1",
        "--nproc_per_node=2",
        "--master_addr=127.0.0.1",
        f"--master_port={_free_port()}",
        str(script),
        str(shards),
        str(out),
        str(res_dir),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    r0, r1 = (json.loads((res_dir / f"rank{r}.json").read_text()) for r in (0, 1))
    assert r0["backend"] == "gloo"
    assert r0["steps"] == r1["steps"] == 2  # 4 windows per epoch dealt to 2 ranks, batch 1
    assert r0["sums"] == r1["sums"]  # gradients all-reduced: identical weights on both ranks
    # rank 0 alone writes: one metrics line per step, one checkpoint
    recs = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs if r["event"] == "step"] == [1, 2]
    c = torch.load(out / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    assert c["world_size"] == 2 and len(c["rng_ranks"]) == 2 and c["step"] == 2
    assert not torch.equal(c["rng_ranks"][0]["torch"], c["rng_ranks"][1]["torch"])  # own dropout streams
    assert (
        abs(
            sum(float(v.double().sum()) for k, v in c["posenet"].items() if k in r0["sums"])
            - sum(v for k, v in r0["sums"].items() if k in c["posenet"])
        )
        < 1e-6
    )
