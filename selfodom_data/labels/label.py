"""Label shard stores: ε, ``eps_valid`` and ``pseudo_depth`` into ``<store>/labels`` (atomic).

``label_store`` reads the store in 64-frame blocks, runs the model in batches (:mod:`.predict`), computes ε
(:mod:`.eps`) and writes the labels through :func:`selfodom_data.shards.label_writer` (old labels or none
survive a crash, never half).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data.shards import (
    FRAMES_PER_SHARD,
    ShardError,
    ShardStore,
    clean_label_partials,
    create_label_arrays,
    label_writer,
    root_lock,
    select_stores,
    toolkit_version,
)

from .eps import EPS_MODES, LIDAR_MAX_M, LIDAR_MIN_M, finalize_eps, frame_ratios, scale_depth, valid_depth
from .model import OUTPUTS, DepthModel, LabelError, load_depth_model
from .predict import iter_predictions

LABEL_FORMAT_VERSION = 1


class BadDepthWarning(UserWarning):
    """The depth model returned NaN/inf or non-positive depth for some pixels (counted and excluded)."""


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
    eps: np.ndarray = field(repr=False)  # (N,) float32
    eps_valid: np.ndarray = field(repr=False)  # (N,) bool
    n_points: np.ndarray | None = field(default=None, repr=False)  # (N,) int64 (None when skipped)
    sequence_eps: float = float("nan")
    n_flagged: int = 0
    n_bad_pixels: int = 0  # NaN/inf/non-positive model depths (excluded, pseudo_depth 0 there)
    n_bad_frames: int = 0  # frames where every model depth was bad
    seconds: float = 0.0
    frames_per_s: float = 0.0

    @property
    def eps_median(self) -> float:
        return float(np.median(self.eps)) if len(self.eps) else float("nan")


def _label_params(output: str, eps_mode: str, min_points: int) -> dict[str, Any]:
    return {
        "output": output,
        "eps_mode": eps_mode,
        "min_points": int(min_points),
        "lidar_min_m": LIDAR_MIN_M,
        "lidar_max_m": LIDAR_MAX_M,
        "label_format_version": LABEL_FORMAT_VERSION,
    }


def _existing_matches(store: ShardStore, sha: str, params: dict[str, Any]) -> bool:
    if not store.has_labels:
        return False
    try:
        a = store.label_attrs
        shape_ok = tuple(store.label("pseudo_depth").shape) == tuple(store.array("lidar_depth").shape)
    except (ShardError, KeyError):
        return False
    return shape_ok and a.get("model_sha256") == sha and all(a.get(k) == v for k, v in params.items())


def _check_args(eps_mode: str, min_points: int, output: str | None) -> None:
    if eps_mode not in EPS_MODES:
        raise LabelError(f"eps mode {eps_mode!r} not one of {EPS_MODES}")
    if output is not None and output not in OUTPUTS:
        raise LabelError(f"output {output!r} not one of {OUTPUTS}")
    if int(min_points) < 1:
        raise LabelError(f"min points must be >= 1, got {min_points}")


def check_eps_mode(model: DepthModel, eps_mode: str) -> None:
    """``eps_mode="none"`` keeps the model's own metres: only for a model that declares metric depth."""
    if eps_mode == "none" and not model.is_metric:
        where = model.sidecar.name if model.sidecar else f"{model.path.name}.yaml"
        raise LabelError(
            f"{model.path}: --eps-mode none needs a metric depth model (output_kind metric_depth in {where} "
            f"or its metadata); this one gives {model.kind}"
        )


def _warn_bad(model: DepthModel, store: ShardStore, n_bad: int, n_bad_frames: int, n_pix: int) -> None:
    if n_bad:
        warnings.warn(
            f"{model.path.name} on {store.path}: {n_bad} of {n_pix} depth values NaN/inf or <= 0 "
            f"({n_bad_frames} frames entirely bad); excluded from the medians, pseudo_depth 0 "
            "there",
            BadDepthWarning,
            stacklevel=3,
        )


def _open_store(store_path: str | Path | ShardStore) -> ShardStore:
    if isinstance(store_path, ShardStore):
        return store_path
    p = Path(store_path)
    if not p.exists():
        raise ShardError(f"{p}: shard store not found")
    return ShardStore(p)


def label_with_model(
    store: ShardStore | str | Path,
    model: DepthModel,
    *,
    batch_size: int = 8,
    eps_mode: str = "frame",
    min_points: int = 200,
    overwrite: bool = False,
    progress: bool = True,
) -> LabelResult:
    """``label_store`` with an already loaded model (``label_shards`` loads the model once)."""
    store = _open_store(store)
    _check_args(eps_mode, min_points, None)
    check_eps_mode(model, eps_mode)
    params = {**_label_params(model.output, eps_mode, min_points), **model.label_attrs()}
    common: dict[str, Any] = dict(
        store=store.path,
        dataset=store.dataset,
        sequence=store.sequence,
        n_frames=store.n_frames,
        model_sha256=model.sha256,
        model_file=model.path.name,
        output=model.output,
        eps_mode=eps_mode,
        min_points=int(min_points),
    )
    if not overwrite and _existing_matches(store, model.sha256, params):
        a = store.label_attrs
        valid = store.label("eps_valid")[...]
        return LabelResult(
            **common,
            skipped=True,
            eps=store.label("eps")[...],
            eps_valid=valid,
            sequence_eps=float(a.get("sequence_eps", float("nan"))),
            n_flagged=int((~valid).sum()),
            n_bad_pixels=int(a.get("n_bad_pixels", 0)),
            n_bad_frames=int(a.get("n_bad_frames", 0)),
        )
    n = store.n_frames
    if n == 0:
        raise LabelError(f"{store.path}: store has no frames")
    lid_shape = tuple(store.array("lidar_depth").shape)
    img_shape = tuple(store.array("image").shape)
    if len(img_shape) != 4 or img_shape[3] not in (1, 3) or lid_shape != img_shape[:3]:
        raise LabelError(f"{store.path}: image {img_shape} and lidar_depth {lid_shape} do not match")
    _, h, w = lid_shape
    with root_lock(store.path.parent.parent):  # one writer per SHARDS root (re-entrant in a build)
        clean_label_partials(store.path)
        t0 = time.perf_counter()
        ratio = np.full(n, np.nan)
        n_points = np.zeros(n, dtype=np.int64)
        n_bad = np.zeros(n, dtype=np.int64)
        base_attrs = {
            "model_sha256": model.sha256,
            "model_file": model.path.name,
            **params,
            "toolkit_version": toolkit_version(),
            "n_frames": n,
            "height": h,
            "width": w,
        }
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
                if eps_mode == "none":  # metric model: the labels are its metres, ε only a diagnostic
                    put(sl, np.where(valid_depth(blk.depth), blk.depth, np.float32(0)))
                elif eps_mode == "frame" and ok.all():
                    put(sl, scale_depth(blk.depth, r))
                else:  # store raw depth now, scale in the second pass once the sequence median is known
                    put(sl, np.where(valid_depth(blk.depth), blk.depth, np.float32(0)))
                    pending.append(blk.start)
            if last is not None:
                last.result()
            try:
                eps, valid, seq = finalize_eps(ratio, n_points, min_points, eps_mode)
            except ValueError as e:
                raise LabelError(
                    f"{store.path}: {e} (model {model.path.name}, {int(n_bad.sum())} bad depth "
                    f"values, --min-points {min_points})"
                ) from e
            for s in pending:
                sl = slice(s, min(s + FRAMES_PER_SHARD, n))
                pd[sl] = scale_depth(pd[sl], eps[sl])
            arrs["eps"][...] = eps
            arrs["eps_valid"][...] = valid
            n_bad_frames = int((n_bad == h * w).sum())
            g.attrs.update(
                {
                    "sequence_eps": seq,
                    "n_flagged": int((~valid).sum()),
                    "n_bad_pixels": int(n_bad.sum()),
                    "n_bad_frames": n_bad_frames,
                    "median_points": float(np.median(n_points)),
                }
            )
    dt = time.perf_counter() - t0
    _warn_bad(model, store, int(n_bad.sum()), n_bad_frames, n * h * w)
    return LabelResult(
        **common,
        skipped=False,
        eps=eps,
        eps_valid=valid,
        n_points=n_points,
        sequence_eps=seq,
        n_flagged=int((~valid).sum()),
        n_bad_pixels=int(n_bad.sum()),
        n_bad_frames=n_bad_frames,
        seconds=dt,
        frames_per_s=n / dt if dt > 0 else float("inf"),
    )


def label_store(
    store_path: str | Path | ShardStore,
    model_path: str | Path,
    *,
    batch_size: int = 8,
    device: str = "cpu",
    output: str | None = None,
    eps_mode: str = "frame",
    min_points: int = 200,
    overwrite: bool = False,
    progress: bool = True,
) -> LabelResult:
    """Compute ε and pseudo depth for one sequence store and write them to ``<store>/labels`` atomically.

    ``model_path``: a TorchScript file or an ONNX file (``*.onnx``, with its declared contract); ``output``
    (``depth``/``disparity``) describes a TorchScript file without contract (None = depth). ``eps_mode``:
    ``frame``, ``sequence`` or ``none`` (metric models: pseudo_depth = the model's metres, ε a diagnostic).
    Skipped (``result.skipped``) when labels from the same model file (sha256) with the same
    ``output``/``eps_mode``/``min_points`` (and contract, sidecar sha256) exist, unless ``overwrite``; any
    other existing labels are replaced. Raises ShardError (bad store) or LabelError (bad model, no usable
    frame).
    """
    store = _open_store(store_path)
    _check_args(eps_mode, min_points, output)
    model = load_depth_model(model_path, device=device, output=output)
    return label_with_model(
        store,
        model,
        batch_size=batch_size,
        eps_mode=eps_mode,
        min_points=min_points,
        overwrite=overwrite,
        progress=progress,
    )


def label_shards(
    root: str | Path,
    model_path: str | Path,
    sequences: Sequence[str] | None = None,
    *,
    batch_size: int = 8,
    device: str = "cpu",
    output: str | None = None,
    eps_mode: str = "frame",
    min_points: int = 200,
    overwrite: bool = False,
    progress: bool = True,
) -> list[LabelResult]:
    """``label_store`` for every store listed in ``root/index.json`` (or only ``sequences``)."""
    _check_args(eps_mode, min_points, output)
    stores = select_stores(root, sequences)
    model = load_depth_model(model_path, device=device, output=output)
    return [
        label_with_model(
            s,
            model,
            batch_size=batch_size,
            eps_mode=eps_mode,
            min_points=min_points,
            overwrite=overwrite,
            progress=progress,
        )
        for s in stores
    ]
