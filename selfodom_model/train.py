"""The SelfOdom trainer: stages, training loop, checkpoints and resume, exports, DDP.

Stages (``Config.stage``; ``all`` = ``coarse`` then ``fine``):

- ``depth-pretrain``: PoseNet and DepthNet from scratch, refine loss, lr 1e-4, no labels: the
  scale-ambiguous self-supervised baseline whose exported ``depth.ts`` feeds ``selfodom-data label``.
- ``coarse``: depths fixed to the shards' ``pseudo_depth`` labels (metric), PoseNet only, forward loss,
  lr 1e-4. Refuses to start without labels.
- ``fine``: PoseNet from ``coarse`` (the same run, ``RUN/coarse/export/pose.ts`` or ``init_from``),
  DepthNet from scratch (or ``depth_init``), refine loss, lr 1e-5.

Files of a run folder ``RUN``: ``config.yaml`` (resolved config), ``checkpoints/last.pt`` (every epoch,
on SIGINT/SIGTERM, at the end of every stage; see :mod:`selfodom_model.checkpoint`), ``metrics.jsonl``,
``<stage>/export/{depth.ts,pose.ts}`` and the latest stage's copies in ``export/``, ``tb/`` (TensorBoard,
when installed). Under ``torchrun`` only rank 0 writes.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import shutil
import signal
import threading
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from selfodom_data.shards import ShardError, ShardStore

from . import checkpoint as ck
from .config import Config, config_from_dict, pipeline_path, save_config
from .data import (
    EpochSampler,
    LabelsMissingError,
    WindowDataset,
    imu_to_frame,
    label_help,
    make_loader,
    open_split,
    read_meta,
)
from .losses import forward_loss, refine_loss
from .networks import DepthNet, PoseNet

__all__ = ["train", "load_posenet", "TrainError", "TrainingInterrupted", "RunResult", "check_labels",
           "default_pipeline", "build_posenet", "build_depthnet"]


class TrainError(RuntimeError):
    """A run cannot start or continue (missing inputs, incompatible checkpoint)."""


class TrainingInterrupted(RuntimeError):
    """SIGINT/SIGTERM arrived; a checkpoint was written and the run can be resumed."""

    def __init__(self, checkpoint: Path | None, signame: str):
        self.checkpoint = checkpoint
        self.signame = signame
        super().__init__(f"training interrupted by {signame}; checkpoint {checkpoint} "
                         "(continue with --resume)")


@dataclass
class RunResult:
    run_dir: Path
    checkpoint: Path | None
    exports: dict[str, dict[str, Path]] = field(default_factory=dict)
    summary: dict[str, dict[str, float]] = field(default_factory=dict)  # stage -> last epoch means
    steps: int = 0
    posenet: PoseNet | None = None     # the trained networks (on the training device)
    depthnet: DepthNet | None = None


# ------------------------------------------------------------------------------------ distributed
@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def setup_distributed(use_cuda: bool) -> DistInfo:
    """Join the torchrun process group (env://) when WORLD_SIZE > 1: nccl on CUDA, gloo on CPU."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo", init_method="env://")
    return DistInfo(rank=dist.get_rank(), world=dist.get_world_size(),
                    local_rank=int(os.environ.get("LOCAL_RANK", "0")))


def resolve_device(cfg: Config, local_rank: int = 0) -> torch.device:
    want = cfg.device
    if want == "auto":
        want = "cuda" if torch.cuda.is_available() else "cpu"
    if want.startswith("cuda"):
        if not torch.cuda.is_available():
            raise TrainError(f"config device={cfg.device!r}: CUDA is not available on this machine")
        if want == "cuda":
            want = f"cuda:{local_rank}"
    return torch.device(want)


def _broadcast(obj: Any, d: DistInfo) -> Any:
    if not d.enabled:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def _barrier(d: DistInfo) -> None:
    if d.enabled:
        dist.barrier()


# ---------------------------------------------------------------------------------------- networks
def build_posenet(cfg: Config) -> PoseNet:
    return PoseNet(use_imu=cfg.use_imu, use_attention=cfg.attention, use_lstm=cfg.lstm,
                   bidirectional=cfg.bidirectional, imagenet_weights=cfg.imagenet_weights,
                   hidden=cfg.pose_hidden)


def build_depthnet(cfg: Config) -> DepthNet:
    # One output scale: the losses use full resolution only (and DDP then has no unused parameters).
    return DepthNet(min_depth=cfg.min_depth, max_depth=cfg.max_depth, imagenet_weights=cfg.imagenet_weights,
                    num_scales=1)


def _jit_load(path: Path, extra: dict[str, str] | None = None) -> torch.jit.ScriptModule:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13 deprecates TorchScript loading
        return torch.jit.load(str(path), map_location="cpu", _extra_files=extra if extra is not None else {})


def _is_torchscript(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except (zipfile.BadZipFile, OSError):
        return False
    return any(n.endswith("/constants.pkl") for n in names) and any("/code/" in n for n in names)


def read_weights(path: str | Path, which: str) -> dict[str, torch.Tensor]:
    """``which`` ("posenet" | "depthnet") weights from a RUN folder, trainer checkpoint, plain state dict
    or an exported TorchScript file (``depth.ts`` / ``pose.ts``)."""
    p = Path(path)
    if p.is_dir():
        ts = p / "export" / ("pose.ts" if which == "posenet" else "depth.ts")
        p = ck.resolve_checkpoint(p) if (p / "checkpoints" / "last.pt").is_file() or not ts.is_file() else ts
    if not p.is_file():
        raise ck.CheckpointError(f"{p}: weights file not found")
    if _is_torchscript(p):
        sd = dict(_jit_load(p).state_dict())
        if which == "depthnet" and sd and all(k.startswith("net.") for k in sd):
            sd = {k[4:]: v for k, v in sd.items()}
        return sd
    sd = ck.extract_state_dict(ck.load_file(p), which)
    if sd is None:
        raise ck.CheckpointError(f"{p}: holds no {which} weights")
    return sd


def _load_strict(module: torch.nn.Module, sd: dict[str, torch.Tensor], what: str) -> None:
    missing = ck.load_weights(module, sd, what)
    if missing:
        raise ck.CheckpointError(f"{what}: {len(missing)} tensors of the network are not in the file "
                                 f"(e.g. {missing[:3]}); do the network options (use_imu, lstm, attention, "
                                 f"pose_hidden, ...) match?")


def posenet_kwargs_from_state_dict(sd: dict[str, torch.Tensor]) -> dict[str, Any]:
    """PoseNet constructor options inferred from a state dict's keys and shapes (foreign files)."""
    lstm = "pose_lstm.weight_hh_l0" in sd
    kw: dict[str, Any] = {
        "use_imu": "imu_encoder.weight_hh_l0" in sd, "use_attention": "attention.weight" in sd,
        "use_lstm": lstm, "bidirectional": "pose_lstm.weight_hh_l0_reverse" in sd,
        "visual_dim": int(sd["visual_fc.weight"].shape[0]),
        "hidden": int(sd["pose_lstm.weight_hh_l0"].shape[1] if lstm else sd["pose_mlp.0.weight"].shape[0]),
    }
    if kw["use_imu"]:
        kw["imu_hidden"] = int(sd["imu_encoder.weight_hh_l0"].shape[1])
    if lstm:
        kw["lstm_layers"] = sum(1 for k in sd if k.startswith("pose_lstm.weight_hh_l") and "reverse" not in k)
    return kw


def load_posenet(run_or_ckpt: str | Path, device: str | torch.device = "cpu") -> tuple[PoseNet, Config]:
    """PoseNet (eval mode) and the training Config from a RUN folder (``checkpoints/last.pt``), a trainer
    checkpoint, an exported ``pose.ts`` or a plain PoseNet state dict (options inferred from its keys;
    the Config is then the default one with those options).

    The Config tells how to feed the network: ``window``, ``height``/``width`` (the training resolution),
    ``use_imu`` and ``imu_frame`` (IMU rotated into the camera frame with
    ``selfodom_model.data.imu_to_frame``).
    """
    p = Path(run_or_ckpt)
    if p.is_dir():
        p = ck.resolve_checkpoint(p)
    if not p.is_file():
        raise ck.CheckpointError(f"{p}: checkpoint file or run folder not found")
    if _is_torchscript(p):
        meta_extra = {"selfodom.json": ""}
        ts = _jit_load(p, meta_extra)
        meta = json.loads(meta_extra["selfodom.json"] or "{}")
        sd = dict(ts.state_dict())
        kw = meta.get("config") or posenet_kwargs_from_state_dict(sd)
        cfg = Config()
        if meta.get("height"):
            cfg.height, cfg.width, cfg.window = int(meta["height"]), int(meta["width"]), int(meta["window"])
    else:
        obj = ck.load_file(p)
        sd = ck.extract_state_dict(obj, "posenet")
        if sd is None:
            raise ck.CheckpointError(f"{p}: holds no PoseNet weights")
        if ck.is_trainer_checkpoint(obj):
            cfg = config_from_dict(obj["config"])
            kw = obj.get("posenet_config") or posenet_kwargs_from_state_dict(sd)
        else:
            cfg = Config()
            kw = posenet_kwargs_from_state_dict(sd)
    kw = {k: v for k, v in kw.items() if k in ("use_imu", "use_attention", "use_lstm", "bidirectional",
                                              "hidden", "dropout", "visual_dim", "imu_hidden",
                                              "lstm_layers", "init_scale")}
    net = PoseNet(**kw)
    _load_strict(net, sd, str(p))
    cfg.use_imu, cfg.attention, cfg.lstm = net.use_imu, net.use_attention, net.use_lstm
    cfg.bidirectional, cfg.pose_hidden = net.bidirectional, net.hidden
    return net.to(device).eval(), cfg


# ------------------------------------------------------------------------------------- shards checks
def check_labels(cfg: Config) -> None:
    """Raise LabelsMissingError (one line, with the command that makes labels) when a stage of ``cfg``
    needs pseudo depth labels and some store of the split has none."""
    if "coarse" not in cfg.stages():
        return
    stores = open_split(cfg.shards, cfg.split, None if cfg.dataset == "auto" else cfg.dataset, cfg.sequences)
    missing = [s.sequence for s in stores if not s.has_labels]
    if missing:
        shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
        raise LabelsMissingError(
            f"{cfg.shards}: the coarse stage needs pseudo depth labels and {len(missing)} of {len(stores)} "
            f"{cfg.split} sequences have none ({shown}); {label_help(cfg.shards)}")


def default_pipeline(shards: str | Path, split: str = "train") -> Path:
    """The bundled config that fits the shards: MVSEC -> mvsec_vio, KITTI with valid IMU -> kitti_vio,
    else kitti_vo."""
    stores = open_split(shards, split)
    if not stores:
        raise ShardError(f"{shards}: no {split} sequences in index.json")
    datasets = {s.dataset for s in stores}
    if datasets == {"mvsec"}:
        return pipeline_path("mvsec_vio")
    imu = any(read_meta(s).imu_ok for s in stores)
    return pipeline_path("kitti_vio" if imu else "kitti_vo")


def imu_statistics(ds: WindowDataset, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and std (6,) of the valid IMU intervals of the dataset's stores (network frame)."""
    chunks = []
    for m in ds.meta:
        s = ShardStore(m.path)
        valid = np.asarray(s["imu_valid"], dtype=bool)
        if valid.any():
            chunks.append(imu_to_frame(s["imu"][valid], m.T_cam_imu, frame).reshape(-1, 6))
    if not chunks:
        return np.zeros(6), np.array([9.81] * 3 + [1.0] * 3)
    x = np.concatenate(chunks).astype(np.float64)
    return x.mean(0), np.maximum(x.std(0), 1e-2)


# --------------------------------------------------------------------------------------- logging
class MetricsLog:
    """``metrics.jsonl`` lines and (optional) TensorBoard scalars/images; inactive off rank 0."""

    def __init__(self, run_dir: Path, active: bool, tensorboard: bool):
        self.active = active
        self.path = run_dir / "metrics.jsonl"
        self.tb = None
        self.tb_note = ""
        if active and tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(run_dir / "tb"))
            except Exception as e:  # noqa: BLE001 - tensorboard is optional
                self.tb_note = (f"tensorboard not available ({type(e).__name__}); "
                                "logging to metrics.jsonl only")

    def write(self, record: dict[str, Any]) -> None:
        if not self.active:
            return
        record = {"time": round(time.time(), 3), **record}
        with open(self.path, "a") as f:
            f.write(json.dumps(record) + "\n")
        if self.tb is not None and record.get("event") == "step":
            for k, v in record.items():
                if isinstance(v, int | float) and k not in ("time", "step", "epoch"):
                    self.tb.add_scalar(f"{record['stage']}/{k}", v, record["step"])

    def images(self, tag: str, step: int, imgs: dict[str, torch.Tensor]) -> None:
        if self.tb is None:
            return
        for k, v in imgs.items():
            self.tb.add_image(f"{tag}/{k}", v.clamp(0, 1), step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


class StopFlag:
    """SIGINT/SIGTERM -> ``requested`` (a second SIGINT interrupts at once). Main thread only."""

    def __init__(self) -> None:
        self.requested: str | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum, frame) -> None:  # noqa: ARG002
        if self.requested is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = signal.Signals(signum).name

    def __enter__(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _to_vis(x: torch.Tensor) -> torch.Tensor:
    x = x.detach().float().cpu()
    return (x - x.min()) / (x.max() - x.min() + 1e-8)


# --------------------------------------------------------------------------------------- trainer
class Trainer:
    """One run: builds the networks, runs the stages of ``cfg``, checkpoints, exports."""

    def __init__(self, cfg: Config, on_step: Callable[[int], None] | None = None):
        self.cfg = cfg
        self.on_step = on_step
        want_cuda = cfg.device.startswith("cuda") or (cfg.device == "auto" and torch.cuda.is_available())
        self.dist = setup_distributed(want_cuda)
        self.device = resolve_device(cfg, self.dist.local_rank)
        if self.device.type == "cuda":
            torch.cuda.set_device(self.device)
        if cfg.threads > 0:
            torch.set_num_threads(cfg.threads)
        self.amp = self.device.type == "cuda" and cfg.bf16
        self.step = 0
        self.stages_done: list[str] = []
        self.summary: dict[str, dict[str, float]] = {}
        self.exports: dict[str, dict[str, Path]] = {}

    # -------------------------------------------------------------------------------------------
    def _run_dir(self) -> Path:
        out = self.cfg.out or str(Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S"))
        return Path(_broadcast(out, self.dist))

    def _autocast(self):
        return torch.autocast("cuda", dtype=torch.bfloat16) if self.amp else contextlib.nullcontext()

    def _dataset(self, stage: str, cfg: Config) -> WindowDataset:
        size = (cfg.height, cfg.width) if cfg.height is not None else None
        return WindowDataset(cfg.shards, split=cfg.split, n=cfg.window, use_imu=cfg.use_imu,
                             imu_frame=cfg.imu_frame, size=size, with_labels=stage == "coarse",
                             augment=cfg.augment, augment_prob=cfg.augment_prob, brightness=cfg.brightness,
                             contrast=cfg.contrast, gamma=cfg.gamma,
                             dataset=None if cfg.dataset == "auto" else cfg.dataset, sequences=cfg.sequences)

    def _wrap(self, net: torch.nn.Module) -> torch.nn.Module:
        if not self.dist.enabled:
            return net
        from torch.nn.parallel import DistributedDataParallel as DDP

        ids = [self.device.index] if self.device.type == "cuda" else None
        return DDP(net, device_ids=ids, find_unused_parameters=self.cfg.ddp_find_unused)

    # -------------------------------------------------------------------------------------------
    def run(self) -> RunResult:
        cfg = self.cfg
        if not cfg.shards:
            raise TrainError("no SHARDS folder given")
        check_labels(cfg)  # before anything is written
        self.run_dir = self._run_dir()
        ckpt_path = self.run_dir / "checkpoints" / "last.pt"
        resume_ckpt = None
        if cfg.resume:
            if not ckpt_path.is_file():
                raise TrainError(f"{ckpt_path}: nothing to resume (no checkpoint in {self.run_dir})")
            resume_ckpt = ck.load_file(ckpt_path)
            if not ck.is_trainer_checkpoint(resume_ckpt):
                raise TrainError(f"{ckpt_path}: not a selfodom trainer checkpoint; use init_from=... instead")
        # resolution and dataset facts are fixed once (saved in config.yaml)
        probe = self._dataset("fine", cfg)
        cfg.height, cfg.width = probe.size
        self.imu_samples = int(probe[0]["imu"].shape[1]) if len(probe) else 11
        self.log = MetricsLog(self.run_dir, self.dist.main, cfg.tensorboard)
        if self.dist.main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            save_config(cfg, self.run_dir / "config.yaml")
            if self.log.tb_note:
                print(self.log.tb_note)
        seed_everything(cfg.seed)
        self.posenet = build_posenet(cfg).to(self.device)
        self.depthnet = build_depthnet(cfg).to(self.device)
        if resume_ckpt is not None:
            _load_strict(self.posenet, resume_ckpt["posenet"], f"{ckpt_path} posenet")
            _load_strict(self.depthnet, resume_ckpt["depthnet"], f"{ckpt_path} depthnet")
            self.step = int(resume_ckpt["step"])
            # the checkpoint's own stage counts as done only while its epochs reach the (new) config's
            self.stages_done = [s for s in resume_ckpt.get("stages_done", [])
                                if s != resume_ckpt["stage"] or int(resume_ckpt["epoch"]) >= cfg.epochs(s)]
        else:
            if cfg.init_from:
                _load_strict(self.posenet, read_weights(cfg.init_from, "posenet"), f"{cfg.init_from} posenet")
                with contextlib.suppress(ck.CheckpointError):
                    _load_strict(self.depthnet, read_weights(cfg.init_from, "depthnet"),
                                 f"{cfg.init_from} depthnet")
            elif cfg.use_imu and cfg.imu_normalize:
                mean, std = imu_statistics(probe, cfg.imu_frame)
                self.posenet.set_imu_normalization(mean, std)
        if self.dist.rank > 0:  # ranks share the initial weights (DDP broadcasts) but not dropout draws
            seed_everything(cfg.seed + 1_000_003 * self.dist.rank)
        del probe
        ckpt_file = None
        with StopFlag() as self.stop:
            for stage in cfg.stages():
                if stage in self.stages_done:
                    if (resume_ckpt is not None and resume_ckpt["stage"] == stage and cfg.export
                            and not (self.run_dir / stage / "export" / "pose.ts").is_file()):
                        self._export(stage)  # interrupted between the last checkpoint and the export
                    continue
                here = resume_ckpt if resume_ckpt is not None and resume_ckpt["stage"] == stage else None
                if resume_ckpt is not None and here is None:
                    self._restore_rng(resume_ckpt)  # the checkpoint ended the previous stage
                ckpt_file = self._run_stage(stage, here)
                resume_ckpt = None
        self.log.close()
        _barrier(self.dist)
        final = ckpt_file or (ckpt_path if ckpt_path.exists() else None)
        return RunResult(run_dir=self.run_dir, checkpoint=final, exports=self.exports, summary=self.summary,
                         steps=self.step, posenet=self.posenet, depthnet=self.depthnet)

    # -------------------------------------------------------------------------------------------
    def _restore_rng(self, ckpt: dict[str, Any]) -> None:
        ranks = ckpt.get("rng_ranks")
        st = ranks[self.dist.rank] if ranks and len(ranks) == self.dist.world else ckpt["rng"]
        ck.set_rng_state(st)

    def _stage_init(self, stage: str) -> None:
        """Weights a stage starts from when it is not resumed."""
        cfg = self.cfg
        if stage == "fine" and "coarse" not in self.stages_done and not cfg.init_from:
            src = self.run_dir / "coarse" / "export" / "pose.ts"
            if not src.is_file():
                raise TrainError(f"{self.run_dir}: the fine stage starts from the coarse PoseNet; run "
                                 f"--stage coarse (or all) into this run folder first, or pass init_from=RUN")
            _load_strict(self.posenet, read_weights(src, "posenet"), f"{src}")
        if stage == "fine" and cfg.depth_init:
            _load_strict(self.depthnet, read_weights(cfg.depth_init, "depthnet"), f"{cfg.depth_init}")

    def _save(self, stage: str, epoch: int, batch_in_epoch: int, opt: torch.optim.Optimizer) -> Path | None:
        rng = ck.get_rng_state()
        ranks = [rng]
        if self.dist.enabled:
            ranks = [None] * self.dist.world
            dist.all_gather_object(ranks, rng)
        if not self.dist.main:
            return None
        state = {
            "format": ck.CHECKPOINT_FORMAT, "posenet": self.posenet.state_dict(),
            "depthnet": self.depthnet.state_dict(), "optimizer": opt.state_dict(),
            "config": self.cfg.to_dict(), "stage": stage, "epoch": epoch, "batch_in_epoch": batch_in_epoch,
            "step": self.step, "stages_done": list(self.stages_done), "rng": rng, "rng_ranks": ranks,
            "world_size": self.dist.world, "posenet_config": dict(self.posenet.config),
        }
        return ck.save_atomic(state, self.run_dir / "checkpoints" / "last.pt")

    def _export(self, stage: str) -> None:
        if not self.cfg.export:
            return
        if self.dist.main:
            from .export import export_depth_model, export_pose_model

            H, W = self.cfg.height, self.cfg.width
            d = self.run_dir / stage / "export"
            depth = export_depth_model(self.depthnet, d / "depth.ts", H, W)
            pose = export_pose_model(self.posenet, d / "pose.ts", H, W, window=self.cfg.window,
                                     imu_samples=self.imu_samples)
            top = self.run_dir / "export"
            top.mkdir(parents=True, exist_ok=True)
            for src in (depth, pose):
                tmp = top / f".{src.name}.tmp-{os.getpid()}"
                shutil.copyfile(src, tmp)
                os.replace(tmp, top / src.name)
            self.exports[stage] = {"depth": depth, "pose": pose}
        _barrier(self.dist)

    def _stop_requested(self) -> bool:
        flag = self.stop.requested is not None
        if self.dist.enabled:
            dev = self.device if self.device.type == "cuda" else torch.device("cpu")
            t = torch.tensor([1.0 if flag else 0.0], device=dev)
            dist.all_reduce(t)
            flag = bool(t.item() > 0)
            if flag and self.stop.requested is None:
                self.stop.requested = "SIGTERM"
        return flag

    # -------------------------------------------------------------------------------------------
    def _run_stage(self, stage: str, ckpt: dict[str, Any] | None) -> Path | None:
        cfg = self.cfg
        ds = self._dataset(stage, cfg)
        if ckpt is None:
            self._stage_init(stage)
        params = list(self.posenet.parameters())
        if stage != "coarse":
            params += list(self.depthnet.parameters())
        opt = torch.optim.Adam(params, lr=cfg.lr(stage), betas=tuple(cfg.betas),
                               weight_decay=cfg.weight_decay)
        start_epoch, skip_batches = 0, 0
        if ckpt is not None:
            opt.load_state_dict(ckpt["optimizer"])
            for g in opt.param_groups:  # the (possibly overridden) config decides the lr
                g["lr"] = cfg.lr(stage)
            start_epoch, skip_batches = int(ckpt["epoch"]), int(ckpt.get("batch_in_epoch", 0))
            self._restore_rng(ckpt)
        pose_model = self._wrap(self.posenet)
        depth_model = self._wrap(self.depthnet) if stage != "coarse" else None
        self.posenet.train()
        self.depthnet.train(stage != "coarse")
        sampler = EpochSampler(len(ds), cfg.epoch_size, seed=cfg.seed, rank=self.dist.rank,
                               world_size=self.dist.world)
        n_epochs = cfg.epochs(stage)
        path = None
        loader = make_loader(ds, sampler, cfg.batch_size, cfg.workers, pin_memory=self.device.type == "cuda",
                             seed=cfg.seed * 100_003 + len(self.stages_done))
        for epoch in range(start_epoch, n_epochs):
            sampler.set_epoch(epoch, skip=skip_batches * cfg.batch_size)
            n_batches = skip_batches + len(loader)
            done = skip_batches
            skip_batches = 0
            sums: dict[str, float] = {}
            epoch_sums: dict[str, float] = {}
            count = epoch_count = 0
            t_last = time.perf_counter()
            win_since = 0
            bar = None
            if self.dist.main and cfg.progress:
                from tqdm import tqdm

                bar = tqdm(total=n_batches, initial=done, desc=f"{stage} {epoch + 1}/{n_epochs}",
                           unit="step", dynamic_ncols=True, leave=True)
            for batch in loader:
                terms = self._train_step(stage, batch, pose_model, depth_model, opt)
                self.step += 1
                done += 1
                bsz = int(batch["image"].shape[0]) * self.dist.world
                win_since += bsz
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + v
                    epoch_sums[k] = epoch_sums.get(k, 0.0) + v
                count += 1
                epoch_count += 1
                if bar is not None:
                    rate = win_since / max(time.perf_counter() - t_last, 1e-9)
                    bar.set_postfix_str(" ".join(f"{k}={_fmt(v)}" for k, v in terms.items()
                                                 if k in ("loss", "pho", "gc", "smooth", "ratio"))
                                        + f" win/s={rate:.1f}")
                    bar.update(1)
                if count >= max(cfg.log_every, 1) or done == n_batches:
                    dt = time.perf_counter() - t_last
                    rec = {"event": "step", "stage": stage, "epoch": epoch, "step": self.step,
                           "lr": opt.param_groups[0]["lr"], "windows_per_s": win_since / max(dt, 1e-9)}
                    rec.update({k: v / count for k, v in sums.items()})
                    self.log.write(rec)
                    sums, count, win_since, t_last = {}, 0, 0, time.perf_counter()
                if self.on_step is not None:
                    self.on_step(self.step)
                if self._stop_requested():
                    path = self._save(stage, epoch, done, opt)
                    if bar is not None:
                        bar.close()
                    self.log.write({"event": "interrupt", "stage": stage, "epoch": epoch, "step": self.step,
                                    "signal": self.stop.requested})
                    raise TrainingInterrupted(path, self.stop.requested or "signal")
            if bar is not None:
                bar.close()
            last = {k: v / max(epoch_count, 1) for k, v in epoch_sums.items()}
            self.summary[stage] = last
            if epoch + 1 == n_epochs:
                self.stages_done.append(stage)
            path = self._save(stage, epoch + 1, 0, opt)
            self.log.write({"event": "epoch", "stage": stage, "epoch": epoch + 1, "step": self.step, **last})
        if stage not in self.stages_done:  # zero epochs requested (or all done before resume)
            self.stages_done.append(stage)
            path = self._save(stage, n_epochs, 0, opt)
        self._export(stage)
        return path

    def _train_step(self, stage: str, batch: dict[str, torch.Tensor], pose_model: torch.nn.Module,
                    depth_model: torch.nn.Module | None, opt: torch.optim.Optimizer) -> dict[str, float]:
        cfg = self.cfg
        want_images = (self.log.tb is not None and cfg.image_every > 0
                       and (self.step + 1) % cfg.image_every == 0)
        L, terms = stage_loss(stage, batch, pose_model, depth_model, cfg, self.device,
                              autocast=self._autocast(), return_images=want_images)
        if not torch.isfinite(L["total"]):
            raise TrainError(f"{stage} step {self.step + 1}: loss is {float(L['total'])} (not finite)")
        opt.zero_grad(set_to_none=True)
        L["total"].backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_([p for g in opt.param_groups for p in g["params"]], cfg.grad_clip)
        opt.step()
        out = {k: float(v.detach()) for k, v in terms.items()}
        out.update(translation_ratio(L["poses"].detach(), batch["gt_rel_pose"].to(self.device)))
        if want_images:
            warped = L["warped"] if "warped" in L else L["warped_fwd"]
            self.log.images(stage, self.step + 1, {
                "depth": _to_vis(1.0 / L["depths"][0, 0]), "target": batch["image"][0, 1],
                "warped": warped[0, 0].cpu()})
        return out


def stage_loss(stage: str, batch: dict[str, torch.Tensor], posenet: torch.nn.Module,
               depthnet: torch.nn.Module | None, cfg: Config, device: torch.device | str = "cpu",
               autocast: Any = None, return_images: bool = False
               ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The loss of one batch in ``stage``: networks on the augmented images (bf16 under ``autocast``),
    losses in float32 on the un-augmented ones. coarse: forward loss with depths = ``pseudo_depth``;
    fine / depth-pretrain: refine loss with DepthNet depths. Returns (loss dict of
    :mod:`selfodom_model.losses` plus ``poses`` and ``depths``, the terms shown in logs)."""
    dev = torch.device(device)
    nb = dev.type == "cuda"
    images = batch["image"].to(dev, non_blocking=nb)
    net_in = batch["image_aug"].to(dev, non_blocking=nb)
    K = batch["K"].to(dev, non_blocking=nb)
    imu = batch["imu"].to(dev, non_blocking=nb) if cfg.use_imu else None
    B, n, C, H, W = images.shape
    with autocast if autocast is not None else contextlib.nullcontext():
        poses = posenet(net_in, imu)
        if stage == "coarse":
            if "pseudo_depth" not in batch:
                raise TrainError("the coarse stage needs batches with pseudo_depth (labels)")
            depths = batch["pseudo_depth"].to(dev, non_blocking=nb)
        else:
            if depthnet is None:
                raise TrainError(f"the {stage} stage needs a DepthNet")
            depths = depthnet(net_in.reshape(B * n, C, H, W)).reshape(B, n, 1, H, W)
    poses, depths = poses.float(), depths.float()
    kw = dict(lambda_pho=cfg.lambda_pho, lambda_gc=cfg.lambda_gc, return_images=return_images)
    if stage == "coarse":
        L = forward_loss(images, depths, poses, K, **kw)
        terms = {"loss": L["total"], "pho": L["pho"], "gc": L["gc"], "valid": L["valid_frac"]}
    else:
        L = refine_loss(images, depths, poses, K, lambda_fb=cfg.lambda_refine,
                        lambda_smooth=cfg.lambda_smooth, **kw)
        terms = {"loss": L["total"], "fwd": L["fwd"], "bwd": L["bwd"], "pho": L["pho_fwd"] + L["pho_bwd"],
                 "gc": L["gc_fwd"] + L["gc_bwd"], "smooth": L["smooth"], "valid": L["valid_frac_fwd"]}
    L = dict(L)
    L["poses"], L["depths"] = poses, depths
    return L, terms


def translation_ratio(poses: torch.Tensor, gt_rel: torch.Tensor, min_motion: float = 1e-3
                      ) -> dict[str, float]:
    """Median of |t_pred| / |t_gt| over the intervals of a batch that move more than ``min_motion`` m
    (the metric-scale diagnostic: 1 = metric, anything else = scale off by that factor)."""
    tp = poses[..., :3].float().norm(dim=-1)
    tg = gt_rel[..., :3, 3].float().norm(dim=-1)
    ok = tg > min_motion
    if not bool(ok.any()):
        return {}
    return {"ratio": float((tp[ok] / tg[ok]).median())}


def train(cfg: Config, on_step: Callable[[int], None] | None = None) -> RunResult:
    """Run the stages of ``cfg`` (see the module docstring). Raises LabelsMissingError, TrainError,
    ShardError, CheckpointError with one-line messages, TrainingInterrupted on SIGINT/SIGTERM.

    ``on_step(step)`` is called after every optimiser step (progress hooks, tests)."""
    import dataclasses

    return Trainer(dataclasses.replace(cfg).validate(), on_step=on_step).run()


def steps_per_epoch(cfg: Config, world: int = 1) -> int:
    return math.ceil(math.ceil(cfg.epoch_size / world) / cfg.batch_size)
