"""The scale-factor report: ε statistics and the pseudo labels' accuracy against LIDAR per sequence and
per split, as tables and JSON (the PNG: :func:`selfodom_data.viz.report_plot.plot_report`).

Sources: the stored labels (``labels/eps``, ``labels/eps_valid``, ``labels/pseudo_depth``), or any depth
model file (TorchScript or ONNX) run over the shards without writing anything (``depth_model=``; the same
``compute_eps`` maths, and the labels it would write: ε·D, or D with ``eps_mode="none"``).

Per row: frames; median over frames of the LIDAR returns per frame (pixels with a return within
[1e-3, 80] m); ε mean μ, standard deviation σ (population, ddof=0), median, min, max over the frames
with ``eps_valid`` (flagged frames carry the substituted sequence median and would bias σ, so they are
left out); flagged frames; outliers = valid frames with |ε − μ| > 3σ; bad depth = model depth values
that were NaN/inf or <= 0 (excluded from the medians). Label accuracy (:mod:`.accuracy`): AbsRel,
δ<1.25, the median signed relative error of the pixels under / over 10 m, and a warning when the labels are
too poor to carry the scale (AbsRel > 0.20 or |near bias| > 0.10).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data.shards import FRAMES_PER_SHARD, ShardStore, select_stores

from . import accuracy as acc
from .eps import LIDAR_MAX_M, LIDAR_MIN_M, finalize_eps, frame_ratios, valid_depth, valid_lidar
from .label import check_eps_mode
from .model import LabelError, load_depth_model
from .predict import iter_predictions

STAT_KEYS = (
    "frames",
    "median_returns",
    "eps_mean",
    "eps_std",
    "eps_median",
    "eps_min",
    "eps_max",
    "flagged",
    "outliers",
    "bad_depth",
)
LABEL_HINT = "make them with `selfodom-data label SHARDS --depth-model depth.ts`"


class ReportError(RuntimeError):
    """Nothing to report (no labels and no model), or bad report input."""


def eps_stats(eps: np.ndarray, valid: np.ndarray, returns: np.ndarray, bad_depth: int = 0) -> dict[str, Any]:
    """Statistics of one set of frames. ``eps`` (N,), ``valid`` (N,) bool, ``returns`` (N,) counts.

    Moments are over valid frames only; NaN when there is none.
    """
    eps = np.asarray(eps, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    e = eps[valid]
    nan = float("nan")
    if len(e):
        mu, sd = float(e.mean()), float(e.std())
        out = int(np.count_nonzero(np.abs(e - mu) > 3 * sd))
        med, lo, hi = float(np.median(e)), float(e.min()), float(e.max())
    else:
        mu = sd = med = lo = hi = nan
        out = 0
    return {
        "frames": int(len(eps)),
        "median_returns": float(np.median(returns)) if len(returns) else nan,
        "eps_mean": mu,
        "eps_std": sd,
        "eps_median": med,
        "eps_min": lo,
        "eps_max": hi,
        "flagged": int(np.count_nonzero(~valid)),
        "outliers": out,
        "bad_depth": int(bad_depth),
    }


@dataclass
class SequenceReport:
    dataset: str
    sequence: str
    split: str
    stats: dict[str, Any]
    model_file: str | None
    model_sha256: str | None
    eps: np.ndarray = field(repr=False)
    eps_valid: np.ndarray = field(repr=False)
    returns: np.ndarray = field(repr=False)
    time_s: np.ndarray = field(repr=False)  # seconds since the first frame
    frames_acc: dict[str, np.ndarray] = field(default_factory=dict, repr=False)  # per-frame label accuracy
    accuracy: dict[str, Any] = field(default_factory=dict)  # accuracy_stats of the sequence
    reference: str = "lidar"  # the metric reference of lidar_depth (reference_of)

    @property
    def name(self) -> str:
        return f"{self.dataset}/{self.sequence}"


@dataclass
class Report:
    root: Path
    source: str  # "labels" or "model"
    sequences: list[SequenceReport]
    splits: dict[str, dict[str, Any]]
    missing_labels: list[str]
    model_file: str | None = None
    model_sha256: str | None = None
    min_points: int | None = None
    eps_mode: str | None = None
    warnings: list[str] = field(default_factory=list)  # rows whose labels are too poor to carry the scale

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready numbers (NaN -> null), the same as the table."""
        return _nan_to_none(
            {
                "root": str(self.root),
                "source": self.source,
                "model_file": self.model_file,
                "model_sha256": self.model_sha256,
                "min_points": self.min_points,
                "eps_mode": self.eps_mode,
                "lidar_range_m": [LIDAR_MIN_M, LIDAR_MAX_M],
                "accuracy_thresholds": {
                    "near_far_m": acc.NEAR_FAR_M,
                    "absrel_max": acc.ABSREL_MAX,
                    "near_bias_max": acc.NEAR_BIAS_MAX,
                },
                "sequences": [
                    {
                        "dataset": s.dataset,
                        "sequence": s.sequence,
                        "split": s.split,
                        "model_file": s.model_file,
                        "model_sha256": s.model_sha256,
                        **s.stats,
                        "reference": s.reference,
                        "accuracy": s.accuracy,
                    }
                    for s in self.sequences
                ],
                "splits": [{"split": k, **v} for k, v in self.splits.items()],
                "missing_labels": self.missing_labels,
                "warnings": self.warnings,
            }
        )


def _nan_to_none(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_nan_to_none(v) for v in x]
    return x


def reference_of(store: ShardStore) -> str:
    """The metric reference of a store's ``lidar_depth`` in a few words: its ``depth_reference`` attribute
    up to the first ``:`` (``stereo``, ``lidar``, ``none``), else ``lidar`` (with its ``lidar_source``)."""
    a = store.attrs
    ref = a.get("depth_reference")
    if ref:
        return str(ref).split(":")[0]
    src = a.get("lidar_source")
    return f"lidar ({src})" if src else "lidar"


def _time(store: ShardStore) -> np.ndarray:
    t = np.asarray(store["timestamp"], dtype=np.float64)
    return t - t[0] if len(t) else t


def _split_stats(seqs: list[SequenceReport]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for split in sorted({s.split for s in seqs}):
        ss = [s for s in seqs if s.split == split]
        out[split] = {
            "sequences": len(ss),
            **eps_stats(
                np.concatenate([s.eps for s in ss]),
                np.concatenate([s.eps_valid for s in ss]),
                np.concatenate([s.returns for s in ss]),
                sum(int(s.stats["bad_depth"]) for s in ss),
            ),
            "accuracy": acc.accuracy_stats(acc.concat_frames([s.frames_acc for s in ss])),
        }
    return out


def _warnings(seqs: list[SequenceReport], splits: dict[str, dict[str, Any]]) -> list[str]:
    rows = [(f"{s.name} ({s.split})", s.accuracy) for s in seqs]
    rows += [(f"split {k}", v["accuracy"]) for k, v in splits.items()]
    return [
        f"{name}: pseudo labels too poor to carry the metric scale ({acc.verdict(a)}); "
        "see docs/labels.md 'Label accuracy'"
        for name, a in rows
        if a.get("too_poor")
    ]


def _stored_pass(st: ShardStore) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """LIDAR returns per frame (in [1e-3, 80] m) and per-frame accuracy of the stored pseudo_depth,
    read in 64-frame blocks."""
    lid_arr, pd_arr = st.array("lidar_depth"), st.label("pseudo_depth")
    n = st.n_frames
    ret = np.zeros(n, dtype=np.int64)
    rows = []
    for s in range(0, n, FRAMES_PER_SHARD):
        lid = np.asarray(lid_arr[s : s + FRAMES_PER_SHARD])
        ret[s : s + len(lid)] = valid_lidar(lid).reshape(len(lid), -1).sum(axis=1)
        frames = acc.accuracy_frames(lid, np.asarray(pd_arr[s : s + FRAMES_PER_SHARD]))
        rows.append(frames)
    return ret, acc.concat_frames(rows) if rows else acc.stack_frames([])


def report_shards(
    root: str | Path,
    *,
    sequences: Sequence[str] | None = None,
    split: str | None = None,
    depth_model: str | Path | None = None,
    batch_size: int = 8,
    device: str = "cpu",
    output: str | None = None,
    eps_mode: str = "frame",
    min_points: int = 200,
    progress: bool = True,
) -> Report:
    """ε statistics of the shards under ``root`` (labels, or ``depth_model`` run without writing).

    Raises ShardError (no index / unknown sequence), ReportError (no sequence has labels and no model),
    LabelError (bad model).
    """
    root = Path(root)
    stores = select_stores(root, sequences)
    if split is not None:
        stores = [s for s in stores if s.split == split]
        if not stores:
            raise ReportError(f"{root / 'index.json'}: no sequence in split {split!r}")
    seqs: list[SequenceReport] = []
    missing: list[str] = []
    if depth_model is None:
        for st in stores:
            if not st.has_labels:
                missing.append(f"{st.dataset}/{st.sequence}")
                continue
            a = st.label_attrs
            eps, valid = st.label("eps")[...], st.label("eps_valid")[...]
            ret, frames = _stored_pass(st)
            stats = eps_stats(eps, valid, ret, int(a.get("n_bad_pixels", 0)))
            seqs.append(
                SequenceReport(
                    st.dataset,
                    st.sequence,
                    st.split,
                    stats,
                    a.get("model_file"),
                    a.get("model_sha256"),
                    eps,
                    valid,
                    ret,
                    _time(st),
                    frames,
                    acc.accuracy_stats(frames),
                    reference_of(st),
                )
            )
        if not seqs:
            raise ReportError(
                f"{root}: no pseudo labels in {len(missing)} sequence(s) ({', '.join(missing)}); {LABEL_HINT}"
            )
        shas = {s.model_sha256 for s in seqs}
        files = {s.model_file for s in seqs}
        attrs = [st.label_attrs for st in stores if st.has_labels]
        mins = {a.get("min_points") for a in attrs}
        modes = {a.get("eps_mode") for a in attrs}
        return _report(
            root,
            "labels",
            seqs,
            missing,
            model_file=files.pop() if len(files) == 1 else None,
            model_sha256=shas.pop() if len(shas) == 1 else None,
            min_points=mins.pop() if len(mins) == 1 else None,
            eps_mode=modes.pop() if len(modes) == 1 else None,
        )
    model = load_depth_model(depth_model, device=device, output=output)
    check_eps_mode(model, eps_mode)
    for st in stores:
        seqs.append(_model_pass(st, model, batch_size, eps_mode, min_points, progress))
    return _report(
        root,
        "model",
        seqs,
        [],
        model_file=model.path.name,
        model_sha256=model.sha256,
        min_points=int(min_points),
        eps_mode=eps_mode,
    )


def _report(root: Path, source: str, seqs: list[SequenceReport], missing: list[str], **meta: Any) -> Report:
    """The report of ``seqs``: split rows and the "too poor" warnings added."""
    splits = _split_stats(seqs)
    return Report(root, source, seqs, splits, missing, **meta, warnings=_warnings(seqs, splits))


def _model_pass(
    st: ShardStore, model: Any, batch_size: int, eps_mode: str, min_points: int, progress: bool
) -> SequenceReport:
    """ε and label accuracy of one store with ``model`` (nothing written): the labels ``label`` would
    write (ε·D, or D for eps_mode none) compared with the LIDAR. Frames whose ε is known only at the end
    (flagged frames; every frame in sequence mode) keep their valid (LIDAR, D) pixel pairs until then."""
    n = st.n_frames
    ratio, n_points = np.full(n, np.nan), np.zeros(n, dtype=np.int64)
    ret, bad = np.zeros(n, dtype=np.int64), 0
    rows: list[dict[str, float] | None] = [None] * n
    pending: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for blk in iter_predictions(st, model, batch_size, progress, desc=f"report {st.sequence}"):
        sl = slice(blk.start, blk.start + len(blk.depth))
        r, k = frame_ratios(blk.lidar, blk.depth)
        ratio[sl], n_points[sl] = r, k
        ret[sl] = valid_lidar(blk.lidar).reshape(len(blk.lidar), -1).sum(axis=1)
        bad += int(blk.n_bad.sum())
        for j in range(len(blk.depth)):
            i = blk.start + j
            v = valid_lidar(blk.lidar[j]) & valid_depth(blk.depth[j])
            lid, d = blk.lidar[j][v], blk.depth[j][v]
            if eps_mode == "none":
                rows[i] = acc.frame_accuracy(lid, d)
            elif eps_mode == "frame" and k[j] >= min_points and np.isfinite(r[j]):
                rows[i] = acc.frame_accuracy(lid, d * np.float32(r[j]))
            else:
                pending[i] = (lid, d)
    try:
        eps, valid, _ = finalize_eps(ratio, n_points, min_points, eps_mode)
    except ValueError as e:
        raise LabelError(f"{st.path}: {e} (model {model.path.name}, {bad} bad depth values)") from e
    for i, (lid, d) in pending.items():
        rows[i] = acc.frame_accuracy(lid, d * eps[i])
    frames = acc.stack_frames([r for r in rows if r is not None])
    return SequenceReport(
        st.dataset,
        st.sequence,
        st.split,
        eps_stats(eps, valid, ret, bad),
        model.path.name,
        model.sha256,
        eps,
        valid,
        ret,
        _time(st),
        frames,
        acc.accuracy_stats(frames),
        reference_of(st),
    )


def write_json(report: Report, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report.to_dict(), indent=2) + "\n")
    return path


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


_COLUMNS = (
    ("frames", "frames"),
    ("median_returns", "LIDAR px/frame"),
    ("eps_mean", "ε μ"),
    ("eps_std", "ε σ"),
    ("eps_median", "ε median"),
    ("eps_min", "ε min"),
    ("eps_max", "ε max"),
    ("flagged", "flagged"),
    ("outliers", "outliers ±3σ"),
    ("bad_depth", "bad depth"),
)


def report_tables(report: Report) -> list[Any]:
    """rich Tables: one row per sequence, one per split."""
    from rich.table import Table

    src = f"model {report.model_file}" if report.source == "model" else "stored labels"
    t1 = Table(title=f"ε per sequence — {src} ({report.root})")
    for h in ("sequence", "split", *(c for _, c in _COLUMNS), "model"):
        t1.add_column(h, justify="left" if h in ("sequence", "split", "model") else "right")
    for s in report.sequences:
        t1.add_row(
            s.name,
            s.split,
            *(_fmt(s.stats[k]) for k, _ in _COLUMNS),
            f"{s.model_file} {str(s.model_sha256)[:12]}",
        )
    t2 = Table(title="ε per split")
    for h in ("split", "sequences", *(c for _, c in _COLUMNS)):
        t2.add_column(h, justify="left" if h == "split" else "right")
    for k, v in report.splits.items():
        t2.add_row(k, str(v["sequences"]), *(_fmt(v[c]) for c, _ in _COLUMNS))
    t3 = Table(
        title=f"pseudo-label accuracy vs the metric reference (LIDAR, stereo: column 'reference'; near < "
        f"{acc.NEAR_FAR_M:g} m <= far; too poor: AbsRel > {acc.ABSREL_MAX} or |bias near| > "
        f"{acc.NEAR_BIAS_MAX})"
    )
    for h, _ in _ACC_COLUMNS:
        t3.add_column(h, justify="left" if h in ("sequence / split", "reference", "labels") else "right")
    refs: dict[str, set[str]] = {s.split: set() for s in report.sequences}
    for s in report.sequences:
        refs[s.split].add(s.reference)
    rows = [(s.name, s.reference, s.accuracy) for s in report.sequences]
    rows += [
        (f"split {k}", ", ".join(sorted(refs.get(k, ()))), v["accuracy"]) for k, v in report.splits.items()
    ]
    for name, ref, a in rows:
        verdict = "TOO POOR: " + acc.verdict(a) if a.get("too_poor") else "ok"
        t3.add_row(name, ref, *(_fmt_acc(k, a.get(k)) for _, k in _ACC_COLUMNS[2:-1]), verdict)
    return [t1, t2, t3]


_ACC_COLUMNS = (
    ("sequence / split", ""),
    ("reference", ""),
    ("frames", "label_frames"),
    ("AbsRel", "absrel"),
    ("δ<1.25", "delta1"),
    (f"bias < {acc.NEAR_FAR_M:g} m", "bias_near"),
    (f"bias >= {acc.NEAR_FAR_M:g} m", "bias_far"),
    ("labels", ""),
)


def _fmt_acc(key: str, v: Any) -> str:
    if isinstance(v, float) and math.isfinite(v) and key.startswith("bias"):
        return f"{v:+.1%}"
    if isinstance(v, float) and math.isfinite(v):
        return f"{v:.3f}"
    return _fmt(v)


__all__ = [
    "LABEL_HINT",
    "LabelError",
    "Report",
    "ReportError",
    "SequenceReport",
    "eps_stats",
    "report_shards",
    "report_tables",
    "write_json",
]
