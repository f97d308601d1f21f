"""Training windows from shard stores: a torch Dataset over ``window_start``, a seeded epoch sampler, the
loader, and the facts of a split the trainer checks before a run (labels, bundled config, IMU statistics).

Reads only through :mod:`selfodom_data.shards` (numpy + zarr); poses, intrinsics and sparse depth are
resized / related with :mod:`selfodom_data.geometry`; images and IMU go through the input transforms
shared with evaluation (:mod:`selfodom_model.runtime.inputs`, re-exported here). Zarr stores are opened
lazily in each process (DataLoader worker) on first use; only paths and small metadata arrays live in the
parent.

A sample (one window of n frames, n-1 intervals) is a dict of tensors:

- ``image`` (n,3,H,W) float32 in [0,1], un-augmented (grey images repeated to 3 channels): the losses
- ``image_aug`` (n,3,H,W): the same with photometric jitter (one draw per window): the networks' input
- ``imu`` (n-1,m,6) float32 (ax,ay,az m/s^2, wx,wy,wz rad/s), rotated into the camera frame unless
  ``imu_frame="imu"``; ``imu_valid`` (n-1,) bool
- ``K`` (3,3) float32 at the training resolution (scaled when resized), ``T_cam_imu`` (4,4)
- ``gt_rel_pose`` (n-1,4,4) float32: ground truth ``T_i_ip1`` (pose of frame i+1 in frame i), metres
- ``pseudo_depth`` (n,1,H,W) metres when labels are requested; ``lidar_depth`` (n,1,H,W) when asked
- ``store`` / ``start``: which window this is

The trainer's loaders are ``compact``: ``image`` stays uint8 (n,C,H,W) as stored and ``image_aug`` is
replaced by ``jitter`` (3,) float32 (brightness, contrast, gamma factors); :func:`device_images` makes
both float images on the training device. A window then crosses the worker queue and the host-to-device
copy as 1 byte per pixel and channel instead of 8, and the jitter runs on the GPU.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset, Sampler

from selfodom_data.geometry import relative_poses, resize_sparse_depth, scale_intrinsics
from selfodom_data.shards import (
    ShardError,
    ShardStore,
    compute_window_starts,
    enable_zarrs,
    open_stores,
)
from selfodom_model.runtime.inputs import imu_to_frame, resize_images, to_float_images

from .config import Config, bundled_pipelines, pipeline_path
from .stage_specs import stage_spec

__all__ = [
    "LabelsMissingError",
    "label_help",
    "imu_to_frame",
    "jitter_params",
    "apply_jitter",
    "to_float_images",
    "resize_images",
    "resize_depth",
    "open_split",
    "StoreMeta",
    "read_meta",
    "window_starts",
    "WindowDataset",
    "EpochSampler",
    "zarrs_active",
    "worker_context",
    "make_loader",
    "check_labels",
    "default_pipeline",
    "imu_statistics",
    "relative_poses",
    "resize_sparse_depth",
    "scale_intrinsics",
]


class LabelsMissingError(ShardError):
    """A stage needs pseudo depth labels that the shards do not have."""


def label_help(shards: str | Path) -> str:
    return (
        f"make them with a depth model, e.g. `selfodom-train {shards} --stage depth-pretrain "
        f"--out RUN` then `selfodom-data label {shards} --depth-model RUN/export/depth.ts`"
    )


# ------------------------------------------------------------------------------------------- pure maths
def jitter_params(
    rng: np.random.Generator, prob: float, brightness: float, contrast: float, gamma: float
) -> tuple[float, float, float]:
    """One photometric draw (brightness, contrast, gamma factors; all 1 = identity)."""
    u = rng.random(4)
    if u[0] >= prob:
        return 1.0, 1.0, 1.0
    return (1.0 + brightness * (2 * u[1] - 1), 1.0 + contrast * (2 * u[2] - 1), 1.0 + gamma * (2 * u[3] - 1))


def apply_jitter(images: torch.Tensor, b: float, c: float, g: float) -> torch.Tensor:
    """Same jitter for every frame: gamma, then contrast about the window mean, then brightness; [0,1].

    Computed in numpy float64 (single-threaded), so a sample is bit-identical whichever process or
    thread count loads it."""
    if b == 1.0 and c == 1.0 and g == 1.0:
        return images.clone()
    x = np.clip(images.numpy().astype(np.float64), 0.0, 1.0) ** g
    mean = x.mean()
    x = np.clip(((x - mean) * c + mean) * b, 0.0, 1.0)
    return torch.from_numpy(x.astype(np.float32))


def jitter_images(x: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
    """:func:`apply_jitter` for a batch on any device, in float32: ``x`` (B,n,3,H,W) in [0,1],
    ``params`` (B,3) (brightness, contrast, gamma); windows whose factors are all 1 are returned as is."""
    p = params.to(x.dtype).reshape(-1, 3, 1, 1, 1, 1)
    b, c, g = p[:, 0], p[:, 1], p[:, 2]
    y = x.clamp(0.0, 1.0).pow(g)
    mean = y.mean(dim=(1, 2, 3, 4), keepdim=True)
    y = (((y - mean) * c + mean) * b).clamp(0.0, 1.0)
    same = (params == 1).all(dim=1).reshape(-1, 1, 1, 1, 1)
    return torch.where(same, x, y)


def device_images(
    batch: dict[str, torch.Tensor], device: torch.device, non_blocking: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """(images, network input) of a batch on ``device``, float32 (B,n,3,H,W) in [0,1]: from a compact
    batch (uint8 ``image`` + ``jitter``) the conversion and the jitter run on ``device``."""
    if batch["image"].dtype != torch.uint8:
        return (
            batch["image"].to(device, non_blocking=non_blocking),
            batch["image_aug"].to(device, non_blocking=non_blocking),
        )
    x = batch["image"].to(device, non_blocking=non_blocking).float().div_(255.0)
    if x.shape[2] == 1:
        x = x.expand(-1, -1, 3, -1, -1).contiguous()
    return x, jitter_images(x, batch["jitter"].to(device, non_blocking=non_blocking))


def resize_depth(d: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    """Dense depth (n,1,H,W) metres -> (n,1,h,w), bilinear, ``align_corners=False`` (matches the
    image resize and :func:`scale_intrinsics`)."""
    if tuple(d.shape[-2:]) == tuple(hw):
        return d
    return F.interpolate(d, size=hw, mode="bilinear", align_corners=False)


# -------------------------------------------------------------------------------------------- dataset
def open_split(
    root: str | Path, split: str | None, dataset: str | None = None, sequences: Sequence[str] | None = None
) -> list[ShardStore]:
    """Stores of one split, or of several given as ``"train,unassigned"``; None = every split."""
    seqs = list(sequences) if sequences else None
    if split is None:
        return open_stores(root, dataset=dataset, sequences=seqs)
    out: list[ShardStore] = []
    for sp in (x.strip() for x in split.split(",") if x.strip()):
        out += open_stores(root, split=sp, dataset=dataset, sequences=seqs)
    return out


@dataclass(frozen=True)
class StoreMeta:
    path: Path
    dataset: str
    sequence: str
    height: int
    width: int
    channels: int
    K: np.ndarray  # (3,3) at the store's resolution
    T_cam_imu: np.ndarray  # (4,4)
    has_labels: bool
    imu_ok: bool  # at least one valid IMU interval


def read_meta(store: ShardStore) -> StoreMeta:
    a = store.attrs
    img = store.array("image")
    valid = store["imu_valid"]
    return StoreMeta(
        path=store.path,
        dataset=a["dataset"],
        sequence=a["sequence"],
        height=int(img.shape[1]),
        width=int(img.shape[2]),
        channels=int(img.shape[3]),
        K=store.intrinsics,
        T_cam_imu=store["T_cam_imu"],
        has_labels=store.has_labels,
        imu_ok=bool(np.any(valid)) and str(a.get("imu_source", "")).lower() not in ("", "none"),
    )


def window_starts(store: ShardStore, n: int, require_imu: bool) -> np.ndarray:
    """Window starts of length ``n`` (the stored ones when n matches, else recomputed from
    ``frame_index`` with the stored stride), minus windows with an invalid IMU interval if asked."""
    a = store.attrs
    if int(a.get("window_length", -1)) == n:
        starts = store.window_start
    else:
        starts = compute_window_starts(store["frame_index"], n, int(a.get("window_stride", 1)))
    starts = np.asarray(starts, dtype=np.int64)
    if require_imu and len(starts):
        valid = np.asarray(store["imu_valid"], dtype=bool)
        # interval j invalid -> every window covering j (start in [j-n+2, j]) is dropped
        bad = np.concatenate([[0], np.cumsum(~valid)])  # bad[k] = invalid intervals before k
        ok = (bad[starts + n - 1] - bad[starts]) == 0
        starts = starts[ok]
    return starts


PARTS = ("all", "train", "val")


def split_windows(starts: np.ndarray, n: int, n_frames: int, fraction: float, part: str) -> np.ndarray:
    """Window starts of one store split at ``cut = floor(n_frames * (1 - fraction))``: the ``train`` part
    keeps the windows that end before the cut, the ``val`` part those that start at or after it (no window
    spans the cut, so no frame is in both)."""
    cut = int(np.floor(n_frames * (1.0 - fraction)))
    s = np.asarray(starts, dtype=np.int64)
    return s[s + n - 1 < cut] if part == "train" else s[s >= cut]


def no_stores_message(root: Path, split: str | None, dataset: str | None) -> str:
    """The one-line error for a split without stores: which splits the index has and how to use them."""
    from selfodom_data.shards import read_index

    what = f"split {split!r}" + (f", dataset {dataset!r}" if dataset else "")
    try:
        entries = read_index(root)
    except ShardError as e:
        return str(e)
    have: dict[str, int] = {}
    for entry in entries:
        have[entry.split] = have.get(entry.split, 0) + 1
    listed = (
        ", ".join(f"{k} ({v} sequence{'s' if v != 1 else ''})" for k, v in sorted(have.items())) or "none"
    )
    hint = ""
    if have:
        other = next((k for k in sorted(have) if k != split), None)
        if other:
            hint = f"; train on them with split={other} (several: split={','.join(sorted(have))})"
    return f"{root / 'index.json'}: no shard stores for {what}; the index has splits {listed}{hint}"


class WindowDataset(Dataset):
    """Windows of ``n`` frames from the shard stores of one split (see the module docstring).

    ``dataset[i]`` or ``dataset[(i, seed)]``: window i; ``seed`` fixes the photometric jitter (the
    :class:`EpochSampler` passes one per draw so augmentation is reproducible under workers and resume).
    """

    def __init__(
        self,
        root: str | Path,
        *,
        split: str | None = "train",
        n: int = 5,
        use_imu: bool = True,
        imu_frame: str = "camera",
        size: tuple[int, int] | None = None,
        with_labels: bool = False,
        with_lidar: bool = False,
        augment: bool = False,
        augment_prob: float = 0.5,
        brightness: float = 0.2,
        contrast: float = 0.2,
        gamma: float = 0.2,
        dataset: str | None = None,
        sequences: Sequence[str] | None = None,
        part: str = "all",
        val_sequences: Sequence[str] | None = None,
        val_fraction: float = 0.0,
    ):
        self.root = Path(root)
        stores = open_split(self.root, split, dataset, sequences)
        if not stores:
            raise ShardError(no_stores_message(self.root, split, dataset))
        if part not in PARTS:
            raise ValueError(f"part must be one of {PARTS}, got {part!r}")
        held = set(val_sequences or ())
        unknown = held - {s.sequence for s in stores}
        if unknown:
            raise ShardError(
                f"{self.root}: val_sequences {sorted(unknown)} are not sequences of split {split!r}"
            )
        self.part = part
        self.n = int(n)
        self.use_imu = bool(use_imu)
        self.imu_frame = imu_frame
        self.with_labels = with_labels
        self.with_lidar = with_lidar
        self.augment = augment
        self.aug = (float(augment_prob), float(brightness), float(contrast), float(gamma))
        self.meta: list[StoreMeta] = []
        items: list[np.ndarray] = []
        self.skipped_imu = 0
        for s in stores:
            if part == "train" and s.sequence in held:
                continue  # a validation sequence: never a training window
            if part == "val" and s.sequence not in held and val_fraction <= 0:
                continue
            m = read_meta(s)
            if with_labels and not m.has_labels:
                raise LabelsMissingError(f"{s.path}: no pseudo depth labels; {label_help(self.root)}")
            if with_labels:
                lab = s.label("pseudo_depth")
                if tuple(lab.shape) != (s.n_frames, m.height, m.width):
                    raise ShardError(
                        f"{s.path}: labels/pseudo_depth shape {tuple(lab.shape)} does not match "
                        f"the images ({s.n_frames}, {m.height}, {m.width})"
                    )
            all_starts = window_starts(s, self.n, require_imu=False)
            starts = window_starts(s, self.n, require_imu=self.use_imu) if self.use_imu else all_starts
            self.skipped_imu += len(all_starts) - len(starts)
            if part != "all" and s.sequence not in held and val_fraction > 0:
                starts = split_windows(starts, self.n, s.n_frames, val_fraction, part)
            items.append(np.stack([np.full(len(starts), len(self.meta), dtype=np.int64), starts], axis=1))
            self.meta.append(m)
        self.items = np.concatenate(items) if items else np.zeros((0, 2), np.int64)
        if len(self.items) == 0:
            why = " with valid IMU (try use_imu=false)" if self.use_imu and self.skipped_imu else ""
            where = (
                f" ({part} part: val_sequences {sorted(held)}, val_fraction {val_fraction})"
                if part != "all"
                else ""
            )
            raise ShardError(f"{self.root}: no windows of {self.n} frames{why} in split {split!r}{where}")
        sizes = {(m.height, m.width) for m in self.meta}
        if size is None and len(sizes) > 1:
            raise ShardError(
                f"{self.root}: stores have different image sizes {sorted(sizes)}; set height "
                "and width in the config to train on them together"
            )
        self.size: tuple[int, int] = (int(size[0]), int(size[1])) if size is not None else next(iter(sizes))
        self.compact = False  # float samples; make_loader takes compacted()
        self._stores: dict[int, ShardStore] = {}
        self._small: dict[int, dict[str, np.ndarray]] = {}
        self._pid: int | None = None

    # ---------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.items)

    def __getstate__(self) -> dict:
        d = dict(self.__dict__)
        d["_stores"], d["_pid"], d["_small"] = {}, None, {}
        return d

    def _store(self, si: int) -> ShardStore:
        if self._pid != os.getpid():  # first use in this process (a fresh worker): open lazily
            self._stores, self._small, self._pid = {}, {}, os.getpid()
            enable_zarrs()
        if si not in self._stores:
            self._stores[si] = ShardStore(self.meta[si].path)
        return self._stores[si]

    def compacted(self) -> WindowDataset:
        """A copy that yields compact samples (module docstring) when no resize is needed, else self."""
        # compact samples only where no resize is needed (a resize works on float images)
        if self.compact or any((m.height, m.width) != self.size for m in self.meta):
            return self
        out = copy.copy(self)
        out.compact = True
        out._stores, out._small, out._pid = {}, {}, None
        return out

    def _small_arrays(self, si: int) -> dict[str, np.ndarray]:
        """``imu``, ``imu_valid`` and ``pose`` of store ``si``, read once per process (a few MB for a
        long drive) instead of three zarr reads per window."""
        if si not in self._small:
            st = self._store(si)
            self._small[si] = {
                "imu": np.asarray(st["imu"]),
                "imu_valid": np.asarray(st["imu_valid"], dtype=bool),
                "pose": np.asarray(st["pose"]),
            }
        return self._small[si]

    def K(self, si: int) -> np.ndarray:
        """Intrinsics of store ``si`` at the training resolution."""
        m = self.meta[si]
        h, w = self.size
        if (h, w) == (m.height, m.width):
            return m.K
        return scale_intrinsics(m.K, w / m.width, h / m.height)

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        idx, seed = (key, None) if isinstance(key, int | np.integer) else (int(key[0]), int(key[1]))
        si, start = (int(v) for v in self.items[int(idx)])
        return self.load(si, start, seed)

    def load(self, si: int, start: int, seed: int | None = None) -> dict[str, torch.Tensor]:
        """The sample dict for the window of store ``si`` starting at frame ``start``."""
        store, m, n = self._store(si), self.meta[si], self.n
        small = self._small_arrays(si)
        sl, isl = slice(start, start + n), slice(start, start + n - 1)
        raw = store.frames("image", start, start + n)
        out: dict[str, torch.Tensor] = {}
        params = (1.0, 1.0, 1.0)
        if self.augment and seed is not None:
            params = jitter_params(np.random.default_rng(seed), *self.aug)
        if self.compact:
            out["image"] = torch.from_numpy(np.ascontiguousarray(raw.transpose(0, 3, 1, 2)))
            out["jitter"] = torch.tensor(params, dtype=torch.float32)
        else:
            images = resize_images(to_float_images(raw), self.size)
            out["image"] = images
            out["image_aug"] = apply_jitter(images, *params)  # a clone when the factors are all 1
        imu = imu_to_frame(small["imu"][isl], m.T_cam_imu, self.imu_frame)
        out["imu"] = torch.from_numpy(imu)
        out["imu_valid"] = torch.from_numpy(small["imu_valid"][isl].copy())
        out["K"] = torch.from_numpy(self.K(si).astype(np.float32))
        out["T_cam_imu"] = torch.from_numpy(np.asarray(m.T_cam_imu, dtype=np.float32))
        out["gt_rel_pose"] = torch.from_numpy(relative_poses(small["pose"][sl]).astype(np.float32))
        if self.with_labels:
            pseudo = torch.from_numpy(store.frames("labels/pseudo_depth", start, start + n))[:, None]
            out["pseudo_depth"] = resize_depth(pseudo, self.size)
        if self.with_lidar:
            lidar = store.frames("lidar_depth", start, start + n)
            if tuple(lidar.shape[1:]) != tuple(self.size):
                lidar = resize_sparse_depth(lidar, self.size)
            out["lidar_depth"] = torch.from_numpy(lidar)[:, None]
        out["store"] = torch.tensor(si)
        out["start"] = torch.tensor(start)
        return out


# -------------------------------------------------------------------------------------------- sampler
class EpochSampler(Sampler):
    """``epoch_size`` random windows per epoch, reproducible from ``(seed, epoch)`` alone.

    Draws cycle through random permutations of all windows (no repeats within an epoch unless
    ``epoch_size`` exceeds the number of windows). Each draw carries its own augmentation seed, so a
    sample does not depend on which worker loads it. DDP: like ``DistributedSampler`` the draws of an
    epoch are dealt round-robin to the ``world_size`` ranks (padded to a multiple of it), and
    ``set_epoch`` must be called every epoch. ``skip`` drops the first draws of this rank (resume
    mid-epoch).
    """

    def __init__(self, n_items: int, epoch_size: int, seed: int = 0, rank: int = 0, world_size: int = 1):
        if n_items < 1:
            raise ValueError("no windows to sample from")
        self.n_items, self.epoch_size, self.seed = int(n_items), int(epoch_size), int(seed)
        self.rank, self.world_size = int(rank), int(world_size)
        self.epoch = 0
        self.skip = 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.epoch, self.skip = int(epoch), int(skip)

    @property
    def per_rank(self) -> int:
        return math.ceil(self.epoch_size / self.world_size)

    def draws(self, epoch: int) -> tuple[np.ndarray, np.ndarray]:
        """All (window index, augmentation seed) draws of ``epoch`` for every rank, in order."""
        rng = np.random.default_rng([self.seed, epoch])
        total = self.per_rank * self.world_size
        reps = math.ceil(total / self.n_items)
        idx = np.concatenate([rng.permutation(self.n_items) for _ in range(reps)])[:total]
        seeds = rng.integers(0, 2**62, size=total, dtype=np.int64)
        return idx, seeds

    def __len__(self) -> int:
        return max(self.per_rank - self.skip, 0)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        idx, seeds = self.draws(self.epoch)
        mine = slice(self.rank, None, self.world_size)
        yield from list(zip(idx[mine].tolist(), seeds[mine].tolist(), strict=True))[self.skip :]


# --------------------------------------------------------------------------------------------- loader
def zarrs_active() -> bool:
    """True when this process reads zarr through the Rust ``zarrs`` pipeline."""
    import zarr

    return "zarrs" in str(zarr.config.get("codec_pipeline.path", ""))


def worker_context(workers: int) -> str | None:
    """Start method for DataLoader workers. ``fork`` (the Linux default) is cheapest, but a process that
    has already read through the ``zarrs`` pipeline must not fork (its Rust thread pool does not survive
    fork: the workers hang), so then ``forkserver`` is used; ``spawn`` where fork does not exist."""
    import multiprocessing as mp

    if workers <= 0:
        return None
    methods = mp.get_all_start_methods()
    if "fork" not in methods:
        return "spawn"
    return "forkserver" if zarrs_active() else None


def _worker_init(_: int) -> None:
    """Workers leave SIGINT/SIGTERM to the main process (which checkpoints and stops)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def make_loader(
    ds: WindowDataset,
    sampler: EpochSampler,
    batch_size: int,
    workers: int = 0,
    *,
    pin_memory: bool = False,
    seed: int = 0,
    compact: bool = True,
) -> DataLoader:
    """DataLoader over ``sampler`` draws; persistent workers (one start per stage: call
    ``sampler.set_epoch`` before each ``iter``), safe start method (:func:`worker_context`).
    ``compact``: uint8 images + jitter factors per window (:func:`device_images` finishes them)."""
    return DataLoader(
        ds.compacted() if compact else ds,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=workers,
        pin_memory=pin_memory,
        drop_last=False,
        worker_init_fn=_worker_init if workers > 0 else None,
        multiprocessing_context=worker_context(workers),
        persistent_workers=workers > 0,
        generator=torch.Generator().manual_seed(int(seed)),
    )


# ------------------------------------------------------------------------------------- split facts
def check_labels(cfg: Config) -> None:
    """Raise LabelsMissingError (one line, with the command that makes labels) when a stage of ``cfg``
    needs pseudo depth labels and some store of the split has none."""
    needing = [s for s in cfg.stages() if stage_spec(s).needs_labels(cfg)]
    if not needing:
        return
    stores = open_split(cfg.shards, cfg.split, None if cfg.dataset == "auto" else cfg.dataset, cfg.sequences)
    missing = [s.sequence for s in stores if not s.has_labels]
    if missing:
        shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
        raise LabelsMissingError(
            f"{cfg.shards}: the {needing[0]} stage needs pseudo depth labels and {len(missing)} of "
            f"{len(stores)} {cfg.split} sequences have none ({shown}); {label_help(cfg.shards)}"
        )


def default_pipeline(shards: str | Path, split: str = "train") -> Path:
    """The bundled config that fits the shards, by the datasets they hold and their IMU: for one dataset
    ``<dataset>_vio`` when some store has valid IMU intervals, else ``<dataset>_vo``, falling back to the
    other of the two where the dataset has only one; else (several datasets, or a dataset without a
    bundled config of its own) the generic ``vio`` / ``vo``."""
    stores = open_split(shards, split)
    if not stores:
        raise ShardError(f"{shards}: no {split} sequences in index.json")
    datasets = sorted({s.dataset for s in stores})
    imu = any(read_meta(s).imu_ok for s in stores)
    kinds = ("vio", "vo") if imu else ("vo", "vio")
    own = [f"{datasets[0]}_{k}" for k in kinds] if len(datasets) == 1 else []
    bundled = set(bundled_pipelines())
    return pipeline_path(next((n for n in own if n in bundled), kinds[0]))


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
