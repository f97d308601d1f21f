"""The SelfOdom trainer: one run of the stages of a Config, with checkpoints, resume and exports.

Stages (``Config.stage``; ``all`` = ``coarse`` then ``fine``):

- ``depth-pretrain``: PoseNet and DepthNet from scratch, refine loss, lr 1e-4, no labels: the
  scale-ambiguous self-supervised baseline whose exported ``depth.ts`` feeds ``selfodom-data label``.
- ``coarse``: depths fixed to the shards' ``pseudo_depth`` labels (metric), PoseNet only, forward loss,
  lr 1e-4. Refuses to start without labels.
- ``fine``: PoseNet from ``coarse`` (the same run, ``RUN/coarse/export/pose.ts`` or ``init_from``),
  DepthNet from scratch (or ``depth_init``), refine loss, lr 1e-5.

Files of a run folder ``RUN``: ``config.yaml`` (resolved config), ``checkpoints/last.pt`` (every epoch,
on SIGINT/SIGTERM, at the end of every stage; see :mod:`selfodom_model.training.checkpoint`),
``metrics.jsonl``, ``<stage>/export/{depth.ts,pose.ts}`` and the latest stage's copies in ``export/``,
``tb/`` (TensorBoard, when installed). Under ``torchrun`` only rank 0 writes.

A run (:meth:`Trainer.run`): check the inputs, open the run folder, build the networks (fresh, from
``init_from`` or from the checkpoint to resume), then per stage (:meth:`Trainer._run_stage`): an optimiser,
the loader, and epochs of steps (:meth:`Trainer._run_epoch`, :meth:`Trainer._train_step`) with their log
lines, a checkpoint at every epoch end and the exports at the end of the stage.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import logging
import math
import random
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from selfodom_data.shards import ShardError
from selfodom_model.atomic import atomic_write
from selfodom_model.networks import DepthNet, PoseNet

from . import checkpoint as ck
from .config import MIN_SIZE, Config, config_from_dict, save_config
from .data import EpochSampler, WindowDataset, check_labels, imu_statistics, make_loader
from .distributed import (
    DistInfo,
    any_rank,
    barrier,
    broadcast_object,
    gather_objects,
    resolve_device,
    setup_distributed,
    wants_cuda,
)
from .errors import TrainError, TrainingInterrupted
from .imagenet import resolve_imagenet_weights
from .runlog import MetricsLog, StopFlag
from .stage_specs import StageSpec, stage_spec
from .stage_start import auto_max_depth, init_depth_scale, metric_depth_median, search_forward_speed
from .stages import stage_loss, steps_per_epoch, translation_ratio
from .validation import evaluation_indices, validate
from .weights import build_depthnet, build_posenet, load_strict, read_weights, weights_record

__all__ = ["train", "Trainer", "RunResult", "seed_everything"]

logger = logging.getLogger(__name__)

BAR_TERMS = ("loss", "pho", "gc", "smooth", "ratio")  # shown in the progress bar


@dataclass
class RunResult:
    run_dir: Path
    checkpoint: Path | None
    exports: dict[str, dict[str, Path]] = field(default_factory=dict)
    summary: dict[str, dict[str, float]] = field(default_factory=dict)  # stage -> last epoch means
    steps: int = 0
    posenet: PoseNet | None = None  # the trained networks (on the training device)
    depthnet: DepthNet | None = None


def train(cfg: Config, on_step: Callable[[int], None] | None = None) -> RunResult:
    """Run the stages of ``cfg`` (see the module docstring). Raises LabelsMissingError, TrainError,
    ShardError, CheckpointError with one-line messages, TrainingInterrupted on SIGINT/SIGTERM.

    ``on_step(step)`` is called after every optimiser step (progress hooks, tests)."""
    return Trainer(dataclasses.replace(cfg).validate(), on_step=on_step).run()


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _to_vis(x: torch.Tensor) -> torch.Tensor:
    x = x.detach().float().cpu()
    return (x - x.min()) / (x.max() - x.min() + 1e-8)


@dataclass
class _Stage:
    """What the steps of one stage share."""

    spec: StageSpec
    opt: torch.optim.Optimizer
    pose_model: torch.nn.Module  # PoseNet, DDP-wrapped under torchrun
    depth_model: torch.nn.Module | None  # DepthNet (None in coarse: depths are the labels)
    sampler: EpochSampler
    loader: DataLoader
    n_epochs: int
    val: WindowDataset  # validation windows (held out, or training windows without augmentation)
    val_indices: np.ndarray  # the fixed windows of val evaluated by every diagnostic
    val_held_out: bool  # whether val is held out of training

    @property
    def name(self) -> str:
        return self.spec.name


@dataclass
class _Window:
    """Terms summed since the last metrics line (and since the last bar update's time origin)."""

    sums: dict[str, float] = field(default_factory=dict)
    count: int = 0
    windows: int = 0  # training windows of all ranks
    t0: float = field(default_factory=time.perf_counter)

    def add(self, terms: dict[str, float], windows: int) -> None:
        self.windows += windows
        for k, v in terms.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.count += 1

    def rate(self) -> float:
        return self.windows / max(time.perf_counter() - self.t0, 1e-9)


class Trainer:
    """One run: builds the networks, runs the stages of ``cfg``, checkpoints, exports."""

    def __init__(self, cfg: Config, on_step: Callable[[int], None] | None = None):
        self.cfg = cfg
        self.on_step = on_step
        self.dist: DistInfo = setup_distributed(wants_cuda(cfg))
        self.device = resolve_device(cfg, self.dist.local_rank)
        if self.device.type == "cuda":
            torch.cuda.set_device(self.device)
        self._set_threads()
        self.amp = self.device.type == "cuda" and cfg.bf16
        self.step = 0
        self.stages_done: list[str] = []
        self.summary: dict[str, dict[str, float]] = {}
        self.exports: dict[str, dict[str, Path]] = {}
        self.imu_samples = 11
        self.best: dict[str, Any] = {}  # stage, loss, epoch, step of RUN/checkpoints/best.pt
        self.val_ref: float | None = None  # coarse's last validation ratio (fine's drift reference)
        self.depth_kept: dict[str, Any] | None = None  # a trained DepthNet loaded by init_from (kept)
        self.pose_ref: PoseNet | None = None  # frozen PoseNet of fine_scale_anchor=pose

    def _set_threads(self) -> None:
        """torch's CPU threads: ``threads=N``, or with 0 the choice of :mod:`.threads` (kept in the run's
        config.yaml, so that a resumed run computes with the same count)."""
        import os

        from .threads import set_torch_threads

        self.cfg.threads = set_torch_threads(self.cfg.threads, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))

    # ------------------------------------------------------------------------------------------- run
    def run(self) -> RunResult:
        cfg = self.cfg
        if not cfg.shards:
            raise TrainError("no SHARDS folder given")
        check_labels(cfg)  # before anything is written
        leaks = self._check_leakage()
        self.run_dir = self._run_dir()  # the path only: nothing is created yet
        ckpt_path = self.run_dir / "checkpoints" / "last.pt"
        if self.dist.start > 1 and not cfg.resume and cfg.out and ckpt_path.is_file():
            logger.warning("torchrun restarted the group (start %d): resuming %s", self.dist.start, ckpt_path)
            cfg.resume = True  # an elastic restart continues from the last checkpoint, on every rank alike
        # the ImageNet weights of fresh networks (resume and init_from bring their own): resolved before
        # the run folder exists, so an offline machine without the cached file gets its error first
        fresh = not cfg.resume and not cfg.init_from
        imagenet = resolve_imagenet_weights(cfg.imagenet_weights) if fresh else None
        resume_ckpt = self._resume_checkpoint(ckpt_path) if cfg.resume else None
        probe = self._open_run()
        if leaks:
            self.log.write({"event": "leakage", "allowed": True, "overlaps": leaks})
        self._build_networks(probe, resume_ckpt, ckpt_path, imagenet)
        del probe
        if resume_ckpt is not None and all(st in self.stages_done for st in cfg.stages()):
            st = str(resume_ckpt["stage"])
            logger.warning(
                "%s: nothing to resume: the run finished stage(s) %s (%s: epoch %s of %d, step %d); "
                "raise epochs_%s=N to train on, or start a new --out",
                ckpt_path,
                ", ".join(self.stages_done),
                st,
                resume_ckpt["epoch"],
                cfg.epochs(st),
                self.step,
                st.replace("-", "_"),
            )
        ckpt_file = None
        with StopFlag() as self.stop:
            for stage in cfg.stages():
                if stage in self.stages_done:
                    self._export_if_missing(stage, resume_ckpt)
                    continue
                here = resume_ckpt if resume_ckpt is not None and resume_ckpt["stage"] == stage else None
                if resume_ckpt is not None and here is None:
                    self._restore_rng(resume_ckpt)  # the checkpoint ended the previous stage
                ckpt_file = self._run_stage(stage, here)
                resume_ckpt = None
        self.log.close()
        barrier(self.dist)
        final = ckpt_file or (ckpt_path if ckpt_path.exists() else None)
        return RunResult(
            run_dir=self.run_dir,
            checkpoint=final,
            exports=self.exports,
            summary=self.summary,
            steps=self.step,
            posenet=self.posenet,
            depthnet=self.depthnet,
        )

    def _check_leakage(self) -> list[str]:
        """The split-leakage guard over the shards' index (no test store is opened) and the manifest's
        test ranges that build and label recorded in ``SHARDS/split_ranges.json``: raises LeakageError,
        or with ``allow_leakage`` returns the overlaps (recorded in metrics.jsonl)."""
        import warnings

        from selfodom_data.shards import (
            SPLIT_RANGES_NAME,
            LeakageWarning,
            check_split_leakage,
            read_split_ranges,
        )

        cfg = self.cfg
        splits = [s.strip() for s in cfg.split.split(",") if s.strip()] if cfg.split else None
        reference = read_split_ranges(cfg.shards)
        if reference is None:
            logger.warning(
                "%s: no %s (written by `selfodom-data build` and `label`): the split-leakage guard checks "
                "the test stores present only, not the manifest's test ranges",
                cfg.shards,
                SPLIT_RANGES_NAME,
            )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LeakageWarning)  # logged by the guard and recorded below
            overlaps = check_split_leakage(
                cfg.shards,
                train_splits=splits,
                sequences=cfg.sequences,
                reference=reference or (),
                allow=cfg.allow_leakage,
            )
        return [o.message for o in overlaps]

    def _run_dir(self) -> Path:
        out = self.cfg.out or str(Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S"))
        return Path(broadcast_object(out, self.dist))

    def _resume_checkpoint(self, ckpt_path: Path) -> dict[str, Any]:
        if self.dist.main:  # a checkpoint being written when the run was killed: never renamed, never read
            for p in ck.remove_stale_temporaries(ckpt_path.parent):
                logger.info("removed %s (a checkpoint the killed run did not finish writing)", p)
        if not ckpt_path.is_file():
            raise TrainError(f"{ckpt_path}: nothing to resume (no checkpoint in {self.run_dir})")
        ckpt = ck.load_file(ckpt_path)
        if not ck.is_trainer_checkpoint(ckpt):
            raise TrainError(f"{ckpt_path}: not a selfodom trainer checkpoint; use init_from=... instead")
        logger.debug(
            "resuming %s: stage %s, epoch %s, step %s", ckpt_path, ckpt["stage"], ckpt["epoch"], ckpt["step"]
        )
        return ckpt

    def _open_run(self) -> WindowDataset:
        """Fix the resolution and dataset facts once (saved in config.yaml), open the run log. Returns the
        probe dataset (fine-stage windows) that they came from."""
        cfg = self.cfg
        probe = self._dataset(labels=False)
        if min(probe.size) < MIN_SIZE:  # the shards' own resolution (a set height/width: Config.validate)
            h, w = probe.size
            raise TrainError(
                f"{cfg.shards}: training size {h}x{w} (the shards' resolution) is too small for the "
                f"networks: they need at least {MIN_SIZE} pixels a side (set height and width)"
            )
        cfg.height, cfg.width = probe.size
        self.imu_samples = int(probe[0]["imu"].shape[1]) if len(probe) else 11
        self.log = MetricsLog(self.run_dir, self.dist.main, cfg.tensorboard)
        if self.dist.main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            save_config(cfg, self.run_dir / "config.yaml")
            if self.log.tb_note:
                logger.info(self.log.tb_note)
        return probe

    def _build_networks(
        self,
        probe: WindowDataset,
        resume_ckpt: dict[str, Any] | None,
        ckpt_path: Path,
        imagenet: Path | None = None,
    ) -> None:
        """PoseNet and DepthNet from the checkpoint to resume, ``init_from``, or fresh (IMU statistics of
        the training split; ``imagenet``: the resolved ImageNet state dict of both encoders)."""
        cfg = self.cfg
        seed_everything(cfg.seed)
        self.posenet = build_posenet(cfg, imagenet).to(self.device)
        self.depthnet = build_depthnet(cfg, imagenet).to(self.device)
        if resume_ckpt is not None:
            load_strict(self.posenet, resume_ckpt["posenet"], f"{ckpt_path} posenet")
            load_strict(self.depthnet, resume_ckpt["depthnet"], f"{ckpt_path} depthnet")
            self.step = int(resume_ckpt["step"])
            self.best = dict(resume_ckpt.get("best") or {})
            self.val_ref = resume_ckpt.get("val_ref")
            self.depth_kept = resume_ckpt.get("depth_kept")
            if resume_ckpt.get("depth_range"):  # fine_max_depth=auto may have changed it
                self.depthnet.min_depth, self.depthnet.max_depth = (
                    float(v) for v in resume_ckpt["depth_range"]
                )
            # the checkpoint's own stage counts as done only while its epochs reach the (new) config's
            self.stages_done = [
                s
                for s in resume_ckpt.get("stages_done", [])
                if s != resume_ckpt["stage"] or int(resume_ckpt["epoch"]) >= cfg.epochs(s)
            ]
        elif cfg.init_from:
            load_strict(self.posenet, read_weights(cfg.init_from, "posenet"), f"{cfg.init_from} posenet")
            with contextlib.suppress(ck.CheckpointError):
                load_strict(
                    self.depthnet, read_weights(cfg.init_from, "depthnet"), f"{cfg.init_from} depthnet"
                )
                self.depth_kept = self._loaded_depth(cfg.init_from)
        elif cfg.use_imu and cfg.imu_normalize:
            mean, std = imu_statistics(probe, cfg.imu_frame)
            self.posenet.set_imu_normalization(mean, std)
        if self.dist.rank > 0:  # ranks share the initial weights (DDP broadcasts) but not dropout draws
            seed_everything(cfg.seed + 1_000_003 * self.dist.rank)

    def _loaded_depth(self, path: str) -> dict[str, Any] | None:
        """A DepthNet just loaded from ``path``: when it was trained (a trainer checkpoint whose stages
        trained one; any other file holding DepthNet weights is taken as trained), its range (the file's,
        where recorded) is set and what was kept is returned; None for an untrained one (a coarse run's),
        which the stage then starts like a fresh one."""
        rec = weights_record(path, "depthnet")
        if rec["kind"] == "trainer":
            run_cfg = config_from_dict(rec["config"])
            stages = [s for s in rec["stages"] if "depthnet" in stage_spec(s).trains(run_cfg)]
            if not stages:
                return None
        else:
            stages = []
        if rec.get("depth_range"):
            self.depthnet.min_depth, self.depthnet.max_depth = (float(v) for v in rec["depth_range"])
        return {
            "from": str(rec["file"]),
            "trained_in": ",".join(stages) or rec["kind"],
            "min_depth": float(self.depthnet.min_depth),
            "max_depth": float(self.depthnet.max_depth),
        }

    @property
    def held_out(self) -> bool:
        """Whether validation windows are held out of training (``val_sequences``, ``val_fraction``)."""
        return bool(self.cfg.val_sequences) or self.cfg.val_fraction > 0

    def _dataset(self, labels: bool, part: str | None = None, lidar: bool = False) -> WindowDataset:
        """Training windows (``part`` None), or the ``val`` part (no augmentation, LIDAR); ``labels``:
        with the pseudo depth labels (a stage whose depths are the labels, or the depth anchor);
        ``lidar``: training windows with the LIDAR depth too (the depth anchor's pixels)."""
        cfg = self.cfg
        size = (cfg.height, cfg.width) if cfg.height is not None and cfg.width is not None else None
        val = part == "val"
        return WindowDataset(
            cfg.shards,
            split=cfg.split,
            n=cfg.window,
            use_imu=cfg.use_imu,
            imu_frame=cfg.imu_frame,
            size=size,
            with_labels=labels,
            with_lidar=val or lidar,
            augment=cfg.augment and not val,
            augment_prob=cfg.augment_prob,
            brightness=cfg.brightness,
            contrast=cfg.contrast,
            gamma=cfg.gamma,
            dataset=None if cfg.dataset == "auto" else cfg.dataset,
            sequences=cfg.sequences,
            part=part or ("train" if self.held_out else "all"),
            val_sequences=cfg.val_sequences,
            val_fraction=cfg.val_fraction,
        )

    def _wrap(self, net: torch.nn.Module) -> torch.nn.Module:
        if not self.dist.enabled:
            return net
        from torch.nn.parallel import DistributedDataParallel as DDP

        ids = [self.device.index] if self.device.type == "cuda" else None
        return DDP(net, device_ids=ids, find_unused_parameters=self.cfg.ddp_find_unused)

    def _autocast(self) -> Any:
        return torch.autocast("cuda", dtype=torch.bfloat16) if self.amp else contextlib.nullcontext()

    def _restore_rng(self, ckpt: dict[str, Any]) -> None:
        ranks = ckpt.get("rng_ranks")
        st = ranks[self.dist.rank] if ranks and len(ranks) == self.dist.world else ckpt["rng"]
        ck.set_rng_state(st)

    # ----------------------------------------------------------------------------------------- stage
    def _run_stage(self, stage: str, ckpt: dict[str, Any] | None) -> Path | None:
        """Train ``stage`` from its start, or from ``ckpt`` (resume); checkpoint and export at its end."""
        spec = stage_spec(stage)
        ds = self._dataset(spec.needs_labels(self.cfg), lidar=spec.anchor(self.cfg) == "depth")
        if ckpt is None:
            self._stage_init(spec, ds)
        opt = self._make_optimizer(spec)
        start_epoch, skip_batches = (0, 0) if ckpt is None else self._resume_stage(spec, ckpt, opt)
        self.pose_ref = self._reference_posenet(spec) if spec.anchor(self.cfg) == "pose" else None
        st = self._stage(spec, ds, opt)
        self._check_warmup(st)
        path = None
        for epoch in range(start_epoch, st.n_epochs):
            path = self._run_epoch(st, epoch, skip_batches)
            skip_batches = 0
        if stage not in self.stages_done:  # zero epochs requested (or all done before resume)
            self.stages_done.append(stage)
            path = self._save(stage, st.n_epochs, 0, opt)
        self._export(spec)
        return path

    def _reference_posenet(self, spec: StageSpec) -> PoseNet:
        """The frozen PoseNet the pose anchor compares with: the one this stage started from
        (``init_from``, else ``RUN/<pose_from>/export/pose.ts``), also when the stage is resumed."""
        cfg = self.cfg
        src = cfg.init_from or (
            str(self.run_dir / spec.pose_from / "export" / "pose.ts") if spec.pose_from else ""
        )
        if not src or not Path(src).exists():
            raise TrainError(
                f"fine_scale_anchor=pose: no PoseNet to anchor to ({src or 'no init_from'}); "
                "run the coarse stage into this run folder first, or pass init_from=RUN"
            )
        with torch.random.fork_rng(devices=[]):  # building draws initial weights: keep the run's RNG stream
            ref = build_posenet(cfg).to(self.device)
        load_strict(ref, read_weights(src, "posenet"), f"{src} (reference PoseNet)")
        ref.eval()
        for p in ref.parameters():
            p.requires_grad_(False)
        return ref

    def _stage_init(self, spec: StageSpec, ds: WindowDataset) -> None:
        """Weights a stage starts from when it is not resumed (:mod:`.stage_start`)."""
        cfg = self.cfg
        if spec.pose_from and spec.pose_from not in self.stages_done and not cfg.init_from:
            src = self.run_dir / spec.pose_from / "export" / "pose.ts"
            if not src.is_file():
                raise TrainError(
                    f"{self.run_dir}: the {spec.name} stage starts from the {spec.pose_from} PoseNet; run "
                    f"--stage {spec.pose_from} (or all) into this run folder first, or pass init_from=RUN"
                )
            load_strict(self.posenet, read_weights(src, "posenet"), f"{src}")
        if spec.depth_start and not spec.label_depths(cfg):  # (labels: no DepthNet to start)
            if cfg.depth_init:  # a loaded DepthNet keeps its scale and range
                load_strict(self.depthnet, read_weights(cfg.depth_init, "depthnet"), f"{cfg.depth_init}")
                kept = self._loaded_depth(cfg.depth_init)
                self._log_init(spec.name, "DepthNet from depth_init", kept or {"from": cfg.depth_init})
            elif self.depth_kept is not None:
                self._log_init(spec.name, "DepthNet kept from init_from", self.depth_kept)
            else:
                self._fresh_depth_start(spec, ds)
        if spec.pose_speed_start and cfg.coarse_t_init == "search" and not cfg.init_from:
            self._pose_speed_start(spec, ds)

    def _pose_speed_start(self, spec: StageSpec, ds: WindowDataset) -> None:
        """The PoseNet head's t_z bias = the forward speed the labels imply (``coarse_t_init=search``)."""
        info = search_forward_speed(ds, self.cfg, self.device)
        with torch.no_grad():
            self.posenet.head.bias[2] = info["t_z"]
        self._log_init(spec.name, "t_z bias from the labels' implied speed", info)
        ratio = info["implied_over_gt"]
        if math.isfinite(ratio) and abs(ratio - 1.0) > 0.1:
            logger.warning(
                "%s: the pseudo labels imply %.3f m/frame, %.0f %% of the shards' ground-truth speed "
                "(%.3f): labels this far off in shape cap the metric scale (see selfodom-data report)",
                spec.name,
                abs(info["t_z"]),
                100 * ratio,
                info["gt_speed"],
            )

    def _fresh_depth_start(self, spec: StageSpec, ds: WindowDataset) -> None:
        """The fresh DepthNet's range (``fine_max_depth``) and metric scale (``fine_depth_init``)."""
        cfg = self.cfg
        if cfg.fine_max_depth != "paper":
            if cfg.fine_max_depth == "auto":
                speed = self._pose_speed(ds)
                focal = float(ds.K(0)[0, 0])
                max_depth = auto_max_depth(focal, speed, cfg.max_depth)
                info: dict[str, Any] = {"max_depth": max_depth, "focal_px": focal, "speed_m": speed}
            else:
                max_depth, info = float(cfg.fine_max_depth), {"max_depth": float(cfg.fine_max_depth)}
            self.depthnet.max_depth = max_depth
            self._log_init(spec.name, "DepthNet max_depth", info)
        if cfg.fine_depth_init == "labels":
            labelled = all(m.has_labels for m in ds.meta)
            src = self._dataset(labels=True) if labelled else self._dataset(labels=False, part="all")
            if not labelled:
                src.with_lidar = True
            d_star, key = metric_depth_median(src, seed=cfg.seed)
            idx = evaluation_indices(len(ds), 16)
            images = torch.stack([ds[int(i)]["image"][0] for i in idx]).to(self.device)
            scale: dict[str, Any] = {**init_depth_scale(self.depthnet, images, d_star), "from": key}
            self._log_init(spec.name, "DepthNet scale from the data's median depth", scale)

    @torch.no_grad()
    def _pose_speed(self, ds: WindowDataset, n: int = 16) -> float:
        """Median |t| (m per frame) the PoseNet predicts on ``n`` training windows (eval mode)."""
        was = self.posenet.training
        self.posenet.eval()
        out = []
        for i in evaluation_indices(len(ds), n):
            x = ds[int(i)]
            imu = x["imu"][None].to(self.device) if self.cfg.use_imu else None
            out.append(self.posenet(x["image"][None].to(self.device), imu)[0, :, :3].norm(dim=-1))
        self.posenet.train(was)
        return float(torch.cat(out).median())

    def _log_init(self, stage: str, what: str, info: dict[str, Any]) -> None:
        logger.info(
            "%s: %s: %s",
            stage,
            what,
            ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in info.items()),
        )
        self.log.write({"event": "init", "stage": stage, "step": self.step, "what": what, **info})

    def _make_optimizer(self, spec: StageSpec) -> torch.optim.Optimizer:
        """Adam over the networks the stage trains (PoseNet, and DepthNet unless the stage's depths are the
        labels), one parameter group each, at the stage's learning rates (:meth:`StageSpec.lrs`)."""
        cfg = self.cfg
        lrs = spec.lrs(cfg)
        nets = {"posenet": self.posenet, "depthnet": self.depthnet}
        groups: list[dict[str, Any]] = [
            {"params": list(nets[name].parameters()), "lr": lr}
            for name, lr in zip(spec.trains(cfg), lrs, strict=True)
        ]
        b1, b2 = cfg.betas
        return torch.optim.Adam(groups, lr=lrs[0], betas=(b1, b2), weight_decay=cfg.weight_decay)

    def _resume_stage(
        self, spec: StageSpec, ckpt: dict[str, Any], opt: torch.optim.Optimizer
    ) -> tuple[int, int]:
        """Optimiser and RNG state from ``ckpt``; returns (epoch, batches of that epoch already done)."""
        opt.load_state_dict(ckpt["optimizer"])
        for g, lr in zip(opt.param_groups, spec.lrs(self.cfg), strict=False):
            g["lr"] = lr  # the (possibly overridden) config decides the lr
        self._restore_rng(ckpt)
        return int(ckpt["epoch"]), int(ckpt.get("batch_in_epoch", 0))

    def _stage(self, spec: StageSpec, ds: WindowDataset, opt: torch.optim.Optimizer) -> _Stage:
        """Wrap the networks for the stage (train modes, DDP) and make its sampler and loader."""
        cfg = self.cfg
        pose_model = self._wrap(self.posenet)
        labels = spec.label_depths(cfg)
        depth_model = None if labels else self._wrap(self.depthnet)
        self.posenet.train()
        self.depthnet.train(not labels)
        sampler = EpochSampler(
            len(ds), cfg.epoch_size, seed=cfg.seed, rank=self.dist.rank, world_size=self.dist.world
        )
        loader = make_loader(
            ds,
            sampler,
            cfg.batch_size,
            cfg.workers,
            pin_memory=self.device.type == "cuda",
            seed=cfg.seed * 100_003 + len(self.stages_done),
        )
        val, held_out = self._validation_set(labels)
        indices = evaluation_indices(len(val), cfg.val_windows)
        return _Stage(
            spec, opt, pose_model, depth_model, sampler, loader, spec.epochs(cfg), val, indices, held_out
        )

    def _validation_set(self, labels: bool) -> tuple[WindowDataset, bool]:
        """The held-out windows, or (none configured, or none long enough) the training windows without
        augmentation, with a warning in the second case; and whether they are held out."""
        if self.held_out:
            try:
                return self._dataset(labels, "val"), True
            except ShardError as e:
                logger.warning("no validation windows (%s); the diagnostics use training windows", e)
        ds = self._dataset(labels, "all")
        ds.augment, ds.with_lidar = False, True
        return ds, False

    # ----------------------------------------------------------------------------------------- epoch
    def _run_epoch(self, st: _Stage, epoch: int, skip_batches: int) -> Path | None:
        """One epoch of ``st`` (its first ``skip_batches`` batches already done); returns the checkpoint."""
        cfg = self.cfg
        st.sampler.set_epoch(epoch, skip=skip_batches * cfg.batch_size)
        n_batches = skip_batches + len(st.loader)
        done = skip_batches
        epoch_sums = _Window()
        window = _Window()
        bar = self._progress_bar(st, epoch, n_batches, done)
        for batch in st.loader:
            self._pose_warmup(st, epoch * n_batches + done)
            terms = self._train_step(st.name, batch, st.pose_model, st.depth_model, st.opt, self.pose_ref)
            self.step += 1
            done += 1
            n_windows = int(batch["image"].shape[0]) * self.dist.world
            window.add(terms, n_windows)
            epoch_sums.add(terms, n_windows)
            if bar is not None:
                bar.set_postfix_str(
                    " ".join(f"{k}={v:.4g}" for k, v in terms.items() if k in BAR_TERMS)
                    + f" win/s={window.rate():.1f}"
                )
                bar.update(1)
            if window.count >= max(cfg.log_every, 1) or done == n_batches:
                self._log_step(st, epoch, window)
                window = _Window()
            if cfg.diag_every > 0 and self.step % cfg.diag_every == 0 and done < n_batches:
                self._validate(st, epoch)
            if self.on_step is not None:
                self.on_step(self.step)
            if self._stop_requested():
                if bar is not None:
                    bar.close()
                self._interrupt(st, epoch, done)
        if bar is not None:
            bar.close()
        return self._end_epoch(st, epoch, epoch_sums)

    def _warn(self, stage: str, msg: str) -> None:
        """A warning to the log and as a ``warning`` line of ``metrics.jsonl``."""
        logger.warning(msg)
        self.log.write({"event": "warning", "stage": stage, "step": self.step, "message": msg})

    def _check_warmup(self, st: _Stage) -> None:
        """Warn when the PoseNet warm-up covers every step of the stage (its PoseNet would never train)."""
        warmup = st.spec.pose_warmup(self.cfg)
        total = steps_per_epoch(self.cfg, self.dist.world) * st.n_epochs
        if 0 < total <= warmup:
            msg = (
                f"{st.name}: {st.spec.pose_warmup_key}={warmup} covers all {total} steps of the stage "
                f"({st.spec.epochs_key}={st.n_epochs}): the PoseNet never trains; lower "
                f"{st.spec.pose_warmup_key} or raise {st.spec.epochs_key}"
            )
            self._warn(st.name, msg)

    def _pose_warmup(self, st: _Stage, stage_step: int) -> None:
        """Fine: the PoseNet's lr is 0 for the first ``fine_pose_warmup`` steps of the stage (the DepthNet
        learns the metric depth of the coarse poses first), then ``lr_fine`` (:meth:`StageSpec.pose_warmup`).
        """
        warmup = st.spec.pose_warmup(self.cfg)
        if warmup > 0:
            st.opt.param_groups[0]["lr"] = st.spec.lr(self.cfg) if stage_step >= warmup else 0.0

    def _progress_bar(self, st: _Stage, epoch: int, total: int, done: int) -> Any:
        if not (self.dist.main and self.cfg.progress):
            return None
        from tqdm import tqdm

        return tqdm(
            total=total,
            initial=done,
            desc=f"{st.name} {epoch + 1}/{st.n_epochs}",
            unit="step",
            dynamic_ncols=True,
            leave=True,
        )

    def _log_step(self, st: _Stage, epoch: int, window: _Window) -> None:
        """A ``step`` line of metrics.jsonl: the means of the terms since the last one."""
        rec: dict[str, Any] = {
            "event": "step",
            "stage": st.name,
            "epoch": epoch,
            "step": self.step,
            "lr": st.opt.param_groups[0]["lr"],
            **({"lr_depth": st.opt.param_groups[1]["lr"]} if len(st.opt.param_groups) > 1 else {}),
            "windows_per_s": window.rate(),
        }
        rec.update({k: v / window.count for k, v in window.sums.items()})
        self.log.write(rec)

    def _end_epoch(self, st: _Stage, epoch: int, sums: _Window) -> Path | None:
        """Epoch means and the validation into the summary, the stage done after its last epoch, a
        checkpoint (and ``best.pt`` when the validation loss improved), a log line."""
        last = {k: v / max(sums.count, 1) for k, v in sums.sums.items()}
        val = self._validate(st, epoch + 1)
        last.update({f"val_{k}": v for k, v in val.items() if isinstance(v, float)})
        self.summary[st.name] = last
        if epoch + 1 == st.n_epochs:
            self.stages_done.append(st.name)
            if st.spec.scale_reference and "ratio" in val:
                self.val_ref = float(val["ratio"])
        improved = self.best.get("stage") != st.name or val["loss"] < self.best["loss"]
        if improved:
            self.best = {"stage": st.name, "loss": val["loss"], "epoch": epoch + 1, "step": self.step}
        path = self._save(st.name, epoch + 1, 0, st.opt, best=improved)
        self.log.write({"event": "epoch", "stage": st.name, "epoch": epoch + 1, "step": self.step, **last})
        return path

    def _validate(self, st: _Stage, epoch: int) -> dict[str, Any]:
        """Diagnostics on the validation windows (:mod:`.validation`), a ``val`` line in metrics.jsonl and
        TensorBoard, and the warning when ``fine`` drifts from coarse's metric scale."""
        depth = None if st.spec.label_depths(self.cfg) else self.depthnet
        val = validate(st.name, st.val, st.val_indices, self.posenet, depth, self.cfg, self.device)
        self.log.write(
            {
                "event": "val",
                "stage": st.name,
                "epoch": epoch,
                "step": self.step,
                "held_out": st.val_held_out,
                **val,
            }
        )
        if st.spec.drift_check and self.val_ref and "ratio" in val:
            drift = val["ratio"] / self.val_ref - 1.0
            if abs(drift) > self.cfg.fine_drift_warn:
                msg = (
                    f"{st.name} step {self.step}: validation translation ratio {val['ratio']:.3f} is "
                    f"{drift:+.1%} from the coarse stage's {self.val_ref:.3f} (more than fine_drift_warn="
                    f"{self.cfg.fine_drift_warn:g}): the {st.name} stage is losing the metric scale"
                )
                self._warn(st.name, msg)
        return val

    def _interrupt(self, st: _Stage, epoch: int, done: int) -> None:
        """Checkpoint in the middle of the epoch (``done`` batches) and raise TrainingInterrupted."""
        path = self._save(st.name, epoch, done, st.opt)
        self.log.write(
            {
                "event": "interrupt",
                "stage": st.name,
                "epoch": epoch,
                "step": self.step,
                "signal": self.stop.requested,
            }
        )
        raise TrainingInterrupted(path, self.stop.requested or "signal")

    def _stop_requested(self) -> bool:
        flag = any_rank(self.stop.requested is not None, self.dist, self.device)
        if flag and self.stop.requested is None:  # another rank got the signal
            self.stop.requested = "SIGTERM"
        return flag

    # ------------------------------------------------------------------------------------------ step
    def _train_step(
        self,
        stage: str,
        batch: dict[str, torch.Tensor],
        pose_model: torch.nn.Module,
        depth_model: torch.nn.Module | None,
        opt: torch.optim.Optimizer,
        reference: torch.nn.Module | None = None,
    ) -> dict[str, float]:
        cfg = self.cfg
        want_images = (
            self.log.tb is not None and cfg.image_every > 0 and (self.step + 1) % cfg.image_every == 0
        )
        L, terms = stage_loss(
            stage,
            batch,
            pose_model,
            depth_model,
            cfg,
            self.device,
            autocast=self._autocast(),
            return_images=want_images,
            reference=reference,
        )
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
            self.log.images(
                stage,
                self.step + 1,
                {
                    "depth": _to_vis(1.0 / L["depths"][0, 0]),
                    "target": L["images"][0, 1].cpu(),
                    "warped": warped[0, 0].cpu(),
                },
            )
        return out

    # ------------------------------------------------------------------------------ checkpoint, export
    def _save(
        self, stage: str, epoch: int, batch_in_epoch: int, opt: torch.optim.Optimizer, best: bool = False
    ) -> Path | None:
        """``checkpoints/last.pt`` (and a copy as ``best.pt`` with ``best``); rank 0 writes."""
        rng = ck.get_rng_state()
        ranks = gather_objects(rng, self.dist)
        if not self.dist.main:
            return None
        state = {
            "format": ck.CHECKPOINT_FORMAT,
            "posenet": self.posenet.state_dict(),
            "depthnet": self.depthnet.state_dict(),
            "optimizer": opt.state_dict(),
            "config": self.cfg.to_dict(),
            "stage": stage,
            "epoch": epoch,
            "batch_in_epoch": batch_in_epoch,
            "step": self.step,
            "stages_done": list(self.stages_done),
            "rng": rng,
            "rng_ranks": ranks,
            "world_size": self.dist.world,
            "posenet_config": dict(self.posenet.config),
            "best": dict(self.best),
            "val_ref": self.val_ref,
            "depth_range": [self.depthnet.min_depth, self.depthnet.max_depth],
            **({"depth_kept": dict(self.depth_kept)} if self.depth_kept is not None else {}),
        }
        path = ck.save_checkpoint(state, self.run_dir / "checkpoints" / "last.pt")
        if best:
            atomic_write(self.run_dir / "checkpoints" / "best.pt", functools.partial(shutil.copyfile, path))
        return path

    def _export_if_missing(self, stage: str, resume_ckpt: dict[str, Any] | None) -> None:
        """A resumed run interrupted between the stage's last checkpoint and its export."""
        spec = stage_spec(stage)
        d = self.run_dir / stage / "export"
        if (
            resume_ckpt is not None
            and resume_ckpt["stage"] == stage
            and self.cfg.export
            and not all((d / f"{kind}.ts").is_file() for kind in spec.exports)
        ):
            self._export(spec)

    def _export(self, spec: StageSpec) -> None:
        """``RUN/<stage>/export/{depth,pose}.ts`` (the stage's :attr:`StageSpec.exports`) and their copies
        in ``RUN/export/`` (rank 0)."""
        cfg = self.cfg
        if not cfg.export:
            return
        if self.dist.main:
            from .export import export_depth_model, export_pose_model

            H, W = cfg.height, cfg.width
            if H is None or W is None:  # pragma: no cover - fixed by _open_run
                raise TrainError("the training resolution is not known")
            d = self.run_dir / spec.name / "export"
            written: dict[str, Path] = {}
            for kind in spec.exports:
                if kind == "depth":
                    written[kind] = export_depth_model(self.depthnet, d / "depth.ts", H, W)
                else:
                    written[kind] = export_pose_model(
                        self.posenet,
                        d / "pose.ts",
                        H,
                        W,
                        window=self.cfg.window,
                        imu_samples=self.imu_samples,
                    )
                src = written[kind]
                atomic_write(self.run_dir / "export" / src.name, functools.partial(shutil.copyfile, src))
            self.exports[spec.name] = written
        barrier(self.dist)
