"""TorchScript depth model -> per-frame scale factor ε and metric pseudo depth labels.

For frame i with model depth D_i (any unit) and projected LIDAR depth L_i (metres, 0 = no return)::

    v_i   = { pixels with lo <= L_i <= hi  and  D_i finite and > 0 }       lo = 1e-3 m, hi = 80 m
    ε_i   = median(L_i[v_i]) / median(D_i[v_i])                           (metres per model unit)
    pseudo_depth_i = float32(ε_i) * D_i                                   (float32 metres; 0 where D_i is bad)

Frames with fewer than ``min_points`` pixels in v_i take the sequence median (median of ε over the
frames that have enough points) and are flagged (``eps_valid`` false). ``eps_mode="sequence"`` gives
every frame that sequence median. See ``docs/labels.md``.

The maths (``frame_ratios``, ``finalize_eps``, ``compute_eps``) is pure numpy; ``label_store`` does the
I/O: it reads the store in 64-frame blocks, runs the model in batches, and writes the labels through
``selfodom_data.shards.label_writer`` (atomic: old labels or none survive a crash, never half).
"""

from __future__ import annotations

import hashlib
import time
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data.shards import (
    FRAMES_PER_SHARD,
    LABELS_GROUP,
    ShardError,
    ShardStore,
    clean_label_partials,
    create_label_arrays,
    label_writer,
    open_stores,
    read_index,
    toolkit_version,
)

LIDAR_MIN_M = 1e-3
LIDAR_MAX_M = 80.0
LABEL_FORMAT_VERSION = 1
OUTPUTS = ("depth", "disparity")
EPS_MODES = ("frame", "sequence")
# label attributes that must match for an existing label set to be reused (besides the model sha256)
_PARAM_KEYS = ("output", "eps_mode", "min_points", "lidar_min_m", "lidar_max_m", "label_format_version")


class LabelError(RuntimeError):
    """A depth model or a labelling request is unusable (message names the file and the problem)."""


class BadDepthWarning(UserWarning):
    """The depth model returned NaN/inf or non-positive depth for some pixels (counted and excluded)."""


# ------------------------------------------------------------------------------------------------ maths
def valid_lidar(lidar: np.ndarray, lo: float = LIDAR_MIN_M, hi: float = LIDAR_MAX_M) -> np.ndarray:
    """Mask of pixels with a LIDAR return within [lo, hi] metres (inclusive; NaN is never valid)."""
    lidar = np.asarray(lidar)
    return (lidar >= lo) & (lidar <= hi)


def valid_depth(pred: np.ndarray) -> np.ndarray:
    """Mask of usable model depths: finite and strictly positive."""
    pred = np.asarray(pred)
    return np.isfinite(pred) & (pred > 0)


def frame_ratios(lidar: np.ndarray, pred: np.ndarray, lo: float = LIDAR_MIN_M,
                 hi: float = LIDAR_MAX_M) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame median ratio before any fallback.

    ``lidar`` (N,H,W) metres, ``pred`` (N,H,W) model depth. Returns ``ratio`` (N,) float64 =
    median(lidar[v]) / median(pred[v]) (NaN where v is empty) and ``n_points`` (N,) int64 = |v|, with
    v = lidar within [lo, hi] and pred finite and > 0.
    """
    lidar = np.asarray(lidar)
    pred = np.asarray(pred)
    if lidar.shape != pred.shape or lidar.ndim != 3:
        raise ValueError(f"lidar {lidar.shape} and pred {pred.shape} must both be (N,H,W)")
    n = lidar.shape[0]
    ratio = np.full(n, np.nan, dtype=np.float64)
    n_points = np.zeros(n, dtype=np.int64)
    for i in range(n):
        v = valid_lidar(lidar[i], lo, hi) & valid_depth(pred[i])
        k = int(np.count_nonzero(v))
        n_points[i] = k
        if k:
            ratio[i] = float(np.median(lidar[i][v].astype(np.float64))) / float(
                np.median(pred[i][v].astype(np.float64)))
    return ratio, n_points


def finalize_eps(ratio: np.ndarray, n_points: np.ndarray, min_points: int,
                 mode: str = "frame") -> tuple[np.ndarray, np.ndarray, float]:
    """Apply the ``min_points`` rule and the eps mode to per-frame ratios.

    Returns ``eps`` (N,) float32, ``valid`` (N,) bool (frames with >= min_points points) and the
    sequence median ε (float, median of ``ratio`` over valid frames). ``mode="frame"``: valid frames keep
    their own ratio, the others take the sequence median. ``mode="sequence"``: every frame takes it.
    Raises ValueError when no frame has ``min_points`` points.
    """
    if mode not in EPS_MODES:
        raise ValueError(f"eps mode {mode!r} not one of {EPS_MODES}")
    ratio = np.asarray(ratio, dtype=np.float64)
    valid = (np.asarray(n_points) >= max(int(min_points), 1)) & np.isfinite(ratio)
    if not valid.any():
        raise ValueError(f"no frame has >= {min_points} pixels with a LIDAR return in range and a valid "
                         f"model depth (best frame: {int(np.max(n_points, initial=0))})")
    seq = float(np.median(ratio[valid]))
    eps = np.full(ratio.shape, seq, dtype=np.float64) if mode == "sequence" else np.where(valid, ratio, seq)
    return eps.astype(np.float32), valid, seq


def compute_eps(lidar: np.ndarray, pred: np.ndarray, min_points: int = 200, lo: float = LIDAR_MIN_M,
                hi: float = LIDAR_MAX_M, mode: str = "frame") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ε for every frame of a sequence: ``(eps (N,) float32, valid (N,) bool, n_points (N,) int64)``.

    ``lidar`` (N,H,W) metres (0 = no return), ``pred`` (N,H,W) model depth in any unit. See the module
    docstring for the definition; ``pseudo_depth = eps[:, None, None] * pred`` (float32).
    """
    ratio, n_points = frame_ratios(lidar, pred, lo, hi)
    eps, valid, _ = finalize_eps(ratio, n_points, min_points, mode)
    return eps, valid, n_points


def scale_depth(pred: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """``float32(eps_i) * pred_i`` as float32 metres, 0 where ``pred`` is not finite and positive."""
    pred = np.asarray(pred, dtype=np.float32)
    e = np.asarray(eps, dtype=np.float32).reshape(-1, *([1] * (pred.ndim - 1)))
    return np.where(valid_depth(pred), pred * e, np.float32(0)).astype(np.float32)


def _short(e: BaseException, line: int) -> str:
    """``Type: one line`` of an exception message (TorchScript errors carry long tracebacks)."""
    lines = [x for x in str(e).strip().splitlines() if x.strip()]
    return f"{type(e).__name__}: {lines[line].strip()}" if lines else type(e).__name__


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ------------------------------------------------------------------------------------------------ model
@dataclass
class DepthModel:
    """A loaded TorchScript depth model: (B,3,H,W) float [0,1] -> (B,1,H,W) depth or disparity."""

    path: Path
    module: Any
    sha256: str
    device: str
    output: str

    def predict(self, images: np.ndarray) -> np.ndarray:
        """``images`` (B,H,W,C) uint8, C in {1,3} -> model depth (B,H,W) float32 (disparity inverted).

        Raises LabelError when the model fails or its output is not (B,1,H,W).
        """
        import torch

        b, h, w, c = images.shape
        x = torch.from_numpy(np.ascontiguousarray(images)).to(self.device)
        x = x.permute(0, 3, 1, 2).float().div_(255.0)
        if c == 1:
            x = x.expand(b, 3, h, w)
        x = x.contiguous()
        try:
            with torch.inference_mode():
                y = self.module(x)
        except Exception as e:  # noqa: BLE001 - any model failure becomes one clear message
            raise LabelError(f"{self.path}: model failed on input {tuple(x.shape)}: {_short(e, -1)}") from e
        if not isinstance(y, torch.Tensor):
            raise LabelError(f"{self.path}: model returned {type(y).__name__}, expected a tensor (B,1,H,W)")
        if tuple(y.shape) != (b, 1, h, w):
            raise LabelError(f"{self.path}: model output shape {tuple(y.shape)} does not match the expected "
                             f"{(b, 1, h, w)} for input {tuple(x.shape)}")
        d = y[:, 0].float().cpu().numpy()
        if self.output == "disparity":
            with np.errstate(divide="ignore", invalid="ignore"):
                d = np.where(d > 0, 1.0 / d, np.nan).astype(np.float32)
        return d


def load_depth_model(model_path: str | Path, device: str = "cpu", output: str = "depth") -> DepthModel:
    """Load a TorchScript depth model file (``torch.jit.load``) onto ``device`` in eval mode."""
    import torch

    path = Path(model_path)
    if output not in OUTPUTS:
        raise LabelError(f"output {output!r} not one of {OUTPUTS}")
    if not path.is_file():
        raise LabelError(f"{path}: depth model file not found")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise LabelError(f"{path}: device {device!r} requested but CUDA is not available (use --device cpu)")
    if not (device == "cpu" or device.startswith("cuda")):
        raise LabelError(f"device {device!r} not one of cpu, cuda")
    try:
        with warnings.catch_warnings():  # torch >= 2.10 marks TorchScript deprecated; it is our file format
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(str(path), map_location=device)
    except Exception as e:  # noqa: BLE001
        raise LabelError(f"{path}: not a TorchScript model ({_short(e, 0)})") from e
    module.eval()
    return DepthModel(path=path, module=module, sha256=file_sha256(path), device=device, output=output)


# ------------------------------------------------------------------------------------------- prediction
@dataclass
class Block:
    """Model depths of frames ``start:start+len(depth)`` with the matching LIDAR depths."""

    start: int
    depth: np.ndarray  # (b,H,W) float32 model depth (raw, bad pixels as returned)
    lidar: np.ndarray  # (b,H,W) float32 metres
    n_bad: np.ndarray  # (b,) int64 pixels with NaN/inf/non-positive depth


def iter_predictions(store: ShardStore, model: DepthModel, batch_size: int = 8, progress: bool = True,
                     block: int = FRAMES_PER_SHARD, desc: str | None = None) -> Iterator[Block]:
    """Run ``model`` over every frame of ``store`` in 64-frame aligned blocks (``batch_size`` per call).

    The next block is read from disk in a background thread while the model runs.
    """
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    if batch_size < 1:
        raise LabelError(f"batch size must be >= 1, got {batch_size}")
    n = store.n_frames
    img_arr, lid_arr = store.array("image"), store.array("lidar_depth")

    def read(s: int) -> tuple[np.ndarray, np.ndarray]:
        e = min(s + block, n)
        return img_arr[s:e], lid_arr[s:e]

    starts = list(range(0, n, block))
    bar = tqdm(total=n, unit="frame", desc=desc or f"label {store.sequence}", disable=not progress,
               dynamic_ncols=True, leave=True)
    try:
        with ThreadPoolExecutor(max_workers=1) as pool:
            fut = pool.submit(read, starts[0]) if starts else None
            for k, s in enumerate(starts):
                images, lidar = fut.result()
                fut = pool.submit(read, starts[k + 1]) if k + 1 < len(starts) else None
                depth = np.empty(lidar.shape, dtype=np.float32)
                for b in range(0, len(images), batch_size):
                    chunk = images[b:b + batch_size]
                    try:
                        depth[b:b + len(chunk)] = model.predict(chunk)
                    except LabelError as e:
                        raise LabelError(f"{e} (store {store.path}, frames {s + b}..{s + b + len(chunk) - 1})"
                                         ) from e.__cause__
                    bar.update(len(chunk))
                n_bad = (~valid_depth(depth)).reshape(len(depth), -1).sum(axis=1).astype(np.int64)
                yield Block(start=s, depth=depth, lidar=np.asarray(lidar, dtype=np.float32), n_bad=n_bad)
    finally:
        bar.close()


# --------------------------------------------------------------------------------------------- labelling
@dataclass
class LabelResult:
    """Outcome of labelling one sequence store."""

    store: Path
    dataset: str
    sequence: str
    n_frames: int
    skipped: bool
    model_sha256: str
    model_file: str
    output: str
    eps_mode: str
    min_points: int
    eps: np.ndarray = field(repr=False)         # (N,) float32
    eps_valid: np.ndarray = field(repr=False)   # (N,) bool
    n_points: np.ndarray | None = field(default=None, repr=False)  # (N,) int64 (None when skipped)
    sequence_eps: float = float("nan")
    n_flagged: int = 0
    n_bad_pixels: int = 0      # NaN/inf/non-positive model depths (excluded, pseudo_depth 0 there)
    n_bad_frames: int = 0      # frames where every model depth was bad
    seconds: float = 0.0
    frames_per_s: float = 0.0

    @property
    def eps_median(self) -> float:
        return float(np.median(self.eps)) if len(self.eps) else float("nan")


def _label_params(output: str, eps_mode: str, min_points: int) -> dict[str, Any]:
    return {"output": output, "eps_mode": eps_mode, "min_points": int(min_points),
            "lidar_min_m": LIDAR_MIN_M, "lidar_max_m": LIDAR_MAX_M,
            "label_format_version": LABEL_FORMAT_VERSION}


def _existing_matches(store: ShardStore, sha: str, params: dict[str, Any]) -> bool:
    if not store.has_labels:
        return False
    try:
        a = store.label_attrs
        shape_ok = tuple(store.label("pseudo_depth").shape) == tuple(store.array("lidar_depth").shape)
    except (ShardError, KeyError):
        return False
    return shape_ok and a.get("model_sha256") == sha and all(a.get(k) == v for k, v in params.items())


def _check_args(eps_mode: str, min_points: int, output: str) -> None:
    if eps_mode not in EPS_MODES:
        raise LabelError(f"eps mode {eps_mode!r} not one of {EPS_MODES}")
    if output not in OUTPUTS:
        raise LabelError(f"output {output!r} not one of {OUTPUTS}")
    if int(min_points) < 1:
        raise LabelError(f"min points must be >= 1, got {min_points}")


def _warn_bad(model: DepthModel, store: ShardStore, n_bad: int, n_bad_frames: int, n_pix: int) -> None:
    if n_bad:
        warnings.warn(f"{model.path.name} on {store.path}: {n_bad} of {n_pix} depth values NaN/inf or <= 0 "
                      f"({n_bad_frames} frames entirely bad); excluded from the medians, pseudo_depth 0 "
                      "there",
                      BadDepthWarning, stacklevel=3)


def _open_store(store_path: str | Path | ShardStore) -> ShardStore:
    if isinstance(store_path, ShardStore):
        return store_path
    p = Path(store_path)
    if not p.exists():
        raise ShardError(f"{p}: shard store not found")
    return ShardStore(p)


def label_with_model(store: ShardStore | str | Path, model: DepthModel, *, batch_size: int = 8,
                     eps_mode: str = "frame", min_points: int = 200, overwrite: bool = False,
                     progress: bool = True) -> LabelResult:
    """``label_store`` with an already loaded model (``label_shards`` loads the model once)."""
    store = _open_store(store)
    _check_args(eps_mode, min_points, model.output)
    params = _label_params(model.output, eps_mode, min_points)
    common = dict(store=store.path, dataset=store.dataset, sequence=store.sequence, n_frames=store.n_frames,
                  model_sha256=model.sha256, model_file=model.path.name, output=model.output,
                  eps_mode=eps_mode, min_points=int(min_points))
    if not overwrite and _existing_matches(store, model.sha256, params):
        a = store.label_attrs
        valid = store.label("eps_valid")[...]
        return LabelResult(**common, skipped=True, eps=store.label("eps")[...], eps_valid=valid,
                           sequence_eps=float(a.get("sequence_eps", float("nan"))),
                           n_flagged=int((~valid).sum()), n_bad_pixels=int(a.get("n_bad_pixels", 0)),
                           n_bad_frames=int(a.get("n_bad_frames", 0)))
    n = store.n_frames
    if n == 0:
        raise LabelError(f"{store.path}: store has no frames")
    lid_shape = tuple(store.array("lidar_depth").shape)
    img_shape = tuple(store.array("image").shape)
    if len(img_shape) != 4 or img_shape[3] not in (1, 3) or lid_shape != img_shape[:3]:
        raise LabelError(f"{store.path}: image {img_shape} and lidar_depth {lid_shape} do not match")
    _, h, w = lid_shape
    clean_label_partials(store.path)
    t0 = time.perf_counter()
    ratio = np.full(n, np.nan)
    n_points = np.zeros(n, dtype=np.int64)
    n_bad = np.zeros(n, dtype=np.int64)
    base_attrs = {"model_sha256": model.sha256, "model_file": model.path.name, **params,
                  "toolkit_version": toolkit_version(), "n_frames": n, "height": h, "width": w}
    from concurrent.futures import Future, ThreadPoolExecutor

    with label_writer(store, base_attrs) as g, ThreadPoolExecutor(max_workers=1) as writer:
        arrs = create_label_arrays(g, n, h, w)
        pd = arrs["pseudo_depth"]
        pending: list[int] = []  # block starts written unscaled (fallback or sequence ε unknown yet)
        last: Future | None = None  # write-behind: one block is compressed/written while the model runs

        def put(sl: slice, value: np.ndarray) -> None:
            nonlocal last
            if last is not None:
                last.result()
            last = writer.submit(pd.__setitem__, sl, value)

        for blk in iter_predictions(store, model, batch_size, progress):
            sl = slice(blk.start, blk.start + len(blk.depth))
            r, k = frame_ratios(blk.lidar, blk.depth)
            ratio[sl], n_points[sl], n_bad[sl] = r, k, blk.n_bad
            ok = (k >= min_points) & np.isfinite(r)
            if eps_mode == "frame" and ok.all():
                put(sl, scale_depth(blk.depth, r))
            else:  # store raw depth now, scale in the second pass once the sequence median is known
                put(sl, np.where(valid_depth(blk.depth), blk.depth, np.float32(0)))
                pending.append(blk.start)
        if last is not None:
            last.result()
        try:
            eps, valid, seq = finalize_eps(ratio, n_points, min_points, eps_mode)
        except ValueError as e:
            raise LabelError(f"{store.path}: {e} (model {model.path.name}, {int(n_bad.sum())} bad depth "
                             f"values, --min-points {min_points})") from e
        for s in pending:
            sl = slice(s, min(s + FRAMES_PER_SHARD, n))
            pd[sl] = scale_depth(pd[sl], eps[sl])
        arrs["eps"][...] = eps
        arrs["eps_valid"][...] = valid
        n_bad_frames = int((n_bad == h * w).sum())
        g.attrs.update({"sequence_eps": seq, "n_flagged": int((~valid).sum()),
                        "n_bad_pixels": int(n_bad.sum()), "n_bad_frames": n_bad_frames,
                        "median_points": float(np.median(n_points))})
    dt = time.perf_counter() - t0
    _warn_bad(model, store, int(n_bad.sum()), n_bad_frames, n * h * w)
    return LabelResult(**common, skipped=False, eps=eps, eps_valid=valid, n_points=n_points,
                       sequence_eps=seq, n_flagged=int((~valid).sum()), n_bad_pixels=int(n_bad.sum()),
                       n_bad_frames=n_bad_frames, seconds=dt, frames_per_s=n / dt if dt > 0 else float("inf"))


def label_store(store_path: str | Path | ShardStore, model_path: str | Path, *, batch_size: int = 8,
                device: str = "cpu", output: str = "depth", eps_mode: str = "frame", min_points: int = 200,
                overwrite: bool = False, progress: bool = True) -> LabelResult:
    """Compute ε and pseudo depth for one sequence store and write them to ``<store>/labels`` atomically.

    Skipped (``result.skipped``) when labels from the same model file (sha256) with the same
    ``output``/``eps_mode``/``min_points`` exist, unless ``overwrite``; any other existing labels are
    replaced. Raises ShardError (bad store) or LabelError (bad model, no usable frame).
    """
    store = _open_store(store_path)
    _check_args(eps_mode, min_points, output)
    model = load_depth_model(model_path, device=device, output=output)
    return label_with_model(store, model, batch_size=batch_size, eps_mode=eps_mode, min_points=min_points,
                            overwrite=overwrite, progress=progress)


def select_stores(root: str | Path, sequences: Sequence[str] | None = None) -> list[ShardStore]:
    """Stores of ``root/index.json``, optionally only ``sequences`` (``seq`` or ``dataset/seq``)."""
    entries = read_index(root)
    if sequences:
        wanted = list(sequences)
        known = {e.sequence for e in entries} | {f"{e.dataset}/{e.sequence}" for e in entries}
        unknown = [s for s in wanted if s not in known]
        if unknown:
            raise ShardError(f"{Path(root) / 'index.json'}: no sequence {unknown} "
                             f"(have {sorted(e.sequence for e in entries)})")
        stores = [s for s in open_stores(root)
                  if s.sequence in wanted or f"{s.dataset}/{s.sequence}" in wanted]
    else:
        stores = open_stores(root)
    if not stores:
        raise ShardError(f"{Path(root) / 'index.json'}: index lists no sequences")
    return stores


def label_shards(root: str | Path, model_path: str | Path, sequences: Sequence[str] | None = None, *,
                 batch_size: int = 8, device: str = "cpu", output: str = "depth", eps_mode: str = "frame",
                 min_points: int = 200, overwrite: bool = False, progress: bool = True) -> list[LabelResult]:
    """``label_store`` for every store listed in ``root/index.json`` (or only ``sequences``)."""
    _check_args(eps_mode, min_points, output)
    stores = select_stores(root, sequences)
    model = load_depth_model(model_path, device=device, output=output)
    return [label_with_model(s, model, batch_size=batch_size, eps_mode=eps_mode, min_points=min_points,
                             overwrite=overwrite, progress=progress) for s in stores]


__all__ = [
    "LABELS_GROUP", "LIDAR_MAX_M", "LIDAR_MIN_M", "BadDepthWarning", "Block", "DepthModel", "LabelError",
    "LabelResult", "compute_eps", "file_sha256", "finalize_eps", "frame_ratios", "iter_predictions",
    "label_shards", "label_store", "label_with_model", "load_depth_model", "scale_depth", "select_stores",
    "valid_depth", "valid_lidar",
]
