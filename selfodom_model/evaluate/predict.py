"""PoseNet over sliding windows -> global trajectories -> KITTI and TUM files.

Chaining policy (``chain_window_predictions``): a window starting at frame ``s`` of length ``n`` predicts
the ``n−1`` relative poses ``T_i_ip1`` (pose of camera i+1 in camera i) for intervals ``i = s .. s+n−2``.
With overlapping windows (stride < n−1) an interval is predicted by several windows. Policies:

* ``once`` (default): every interval predicted once, by the plain network output of one window: windows
  tile each gap-free run of frames with stride n−1 (starts a, a+n−1, a+2(n−1), ...), and the run's last
  window (start = run end − n + 1) covers the intervals left at its end (:func:`tile_windows`); the way
  the paper's numbers come from its network's predictions;
* ``mean``: average every prediction of the interval as 6-vectors (translation in metres,
  rotation as axis-angle, i.e. the mean in the tangent space so(3) × R³ at the identity, exact to first
  order for the small frame-to-frame rotations involved), then map back with Rodrigues;
* ``first``: the first window (smallest start) that contains the interval;
* ``center``: the window in which the interval sits closest to the window centre (ties: earlier window).

The trajectory is ``T_world_cam[0] = I`` (world = the first camera), ``T_world_cam[i+1] = T_world_cam[i]
@ T_i_ip1``. An interval covered by no window (a frame gap in the shard) raises, or with
``uncovered="identity"`` gets the identity and is reported.

For KITTI odometry sequences the trajectory of the stored camera (``image_02``) is also written in the
rectified cam0 frame, ``T_w_cam0 = inv(T_cam2_cam0) · T_w_cam2 · T_cam2_cam0``, which compares
directly with the official ``poses/XX.txt``. ``T_cam2_cam0`` is read from the shard attribute
``T_cam2_cam0`` (4x4, nested lists); when absent the identity is used with a warning.
"""

from __future__ import annotations

import json
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data.geometry import inverse_general, pose_mat_to_vec, pose_vec_to_mat
from selfodom_model.evaluate.trajectory_io import write_kitti_poses, write_tum

POLICIES = ("once", "mean", "first", "center")
KITTI_ODOMETRY_SEQUENCE = re.compile(r"^(0\d|1\d|2[01])$")


def tile_windows(window_starts: np.ndarray, k: int) -> np.ndarray:
    """Indices of the windows (``k`` intervals each) that ``policy="once"`` uses: walking the intervals in
    order, the window that starts at the first interval not yet covered, else (a run's end) the latest
    window that covers it. Together they cover every interval some window covers."""
    starts = np.asarray(window_starts, dtype=np.int64).reshape(-1)
    order = np.argsort(starts, kind="stable")
    s_sorted = starts[order]
    chosen: list[int] = []
    covered_to = -1  # intervals < covered_to + 1 handled
    i = int(s_sorted[0]) if len(s_sorted) else 0
    while len(s_sorted):
        j = int(np.searchsorted(s_sorted, i, side="right")) - 1  # latest start <= i
        if j >= 0 and s_sorted[j] + k > i:
            chosen.append(int(order[j]))
            covered_to = int(s_sorted[j]) + k - 1
            i = covered_to + 1
        else:
            nxt = int(np.searchsorted(s_sorted, i, side="left"))  # a gap: jump to the next window
            if nxt >= len(s_sorted):
                break
            i = max(int(s_sorted[nxt]), covered_to + 1)
    return np.array(chosen, dtype=np.int64)


def interval_predictions(
    rel_poses: np.ndarray, window_starts: np.ndarray, n_frames: int, policy: str = "once"
) -> tuple[np.ndarray, np.ndarray]:
    """Per-interval relative poses (N−1,4,4) and a (N−1,) bool mask of intervals some window covers."""
    R = np.asarray(rel_poses, dtype=np.float64)
    starts = np.asarray(window_starts, dtype=np.int64).reshape(-1)
    if R.ndim != 4 or R.shape[2:] != (4, 4) or len(R) != len(starts):
        raise ValueError(
            f"rel_poses must be (W,n-1,4,4) with W = len(window_starts) = {len(starts)}, got {R.shape}"
        )
    if policy not in POLICIES:
        raise ValueError(f"unknown chaining policy {policy!r} (choose from {', '.join(POLICIES)})")
    n_int = max(int(n_frames) - 1, 0)
    k = R.shape[1]
    if len(starts) and (starts.min() < 0 or starts.max() + k > n_int):
        raise ValueError(f"a window ({starts.max()} + {k} intervals) exceeds the {n_frames} frames")
    out = np.tile(np.eye(4), (n_int, 1, 1))
    covered = np.zeros(n_int, dtype=bool)
    if policy == "once":
        use = np.sort(tile_windows(starts, k))
        return interval_predictions(R[use], starts[use], n_frames, "first")
    if policy == "mean":
        acc = np.zeros((n_int, 6))
        cnt = np.zeros(n_int)
        vec = pose_mat_to_vec(R)  # (W,k,6)
        for w, s in enumerate(starts):
            acc[s : s + k] += vec[w]
            cnt[s : s + k] += 1
        covered = cnt > 0
        out[covered] = pose_vec_to_mat(acc[covered] / cnt[covered, None])
        return out, covered
    centre = (k - 1) / 2.0
    best = np.full(n_int, np.inf)
    for w in np.argsort(starts, kind="stable"):
        first = int(starts[w])
        for j in range(k):
            i = first + j
            score = 0.0 if policy == "first" else abs(j - centre)
            if score < best[i] - 1e-9:  # strict: earlier windows win ties
                best[i] = score
                out[i] = R[w, j]
                covered[i] = True
    return out, covered


def chain_window_predictions(
    rel_poses: np.ndarray,
    window_starts: np.ndarray,
    n_frames: int,
    policy: str = "once",
    uncovered: str = "error",
) -> np.ndarray:
    """Compose window predictions into a global trajectory (N,4,4) ``T_world_cam``, world = frame 0.

    ``rel_poses`` (W,n−1,4,4): ``T_i_ip1`` of each window's intervals; ``window_starts`` (W,): first
    frame of each window; ``policy``: see the module docstring. ``uncovered``: ``error`` or
    ``identity`` for intervals no window covers.
    """
    rel, covered = interval_predictions(rel_poses, window_starts, n_frames, policy)
    if not covered.all():
        missing = np.nonzero(~covered)[0]
        if uncovered == "error":
            raise ValueError(
                f"{len(missing)} frame intervals are covered by no window (first: {missing[0]} "
                f"-> {missing[0] + 1})"
            )
        if uncovered != "identity":
            raise ValueError(f"uncovered must be 'error' or 'identity', got {uncovered!r}")
    N = int(n_frames)
    T = np.empty((N, 4, 4))
    T[0] = np.eye(4)
    for i in range(N - 1):
        T[i + 1] = T[i] @ rel[i]
    return T


def to_cam0(poses_cam2: np.ndarray, T_cam2_cam0: np.ndarray) -> np.ndarray:
    """``inv(T2) · T_w_cam2 · T2`` with ``T2 = T_cam2_cam0``: the trajectory of cam0 in the frame of
    cam0 at the first frame (when ``T_w_cam2[0] = I``)."""
    T2 = np.asarray(T_cam2_cam0, dtype=np.float64)
    return inverse_general(T2)[None] @ np.asarray(poses_cam2, dtype=np.float64) @ T2[None]


def cam2_cam0_from_attrs(attrs: dict[str, Any], where: str = "") -> tuple[np.ndarray, bool]:
    """``T_cam2_cam0`` from shard attrs (4x4 or 3x4 nested lists) -> (matrix, found)."""
    if attrs.get("camera") in ("image_00", "cam0"):
        return np.eye(4), True
    v = attrs.get("T_cam2_cam0")
    if v is None:
        warnings.warn(
            f"{where}: shard has no attribute 'T_cam2_cam0'; writing the cam0 trajectory with "
            f"the identity (compare with the official poses only approximately: ~6 cm offset)",
            stacklevel=2,
        )
        return np.eye(4), False
    M = np.asarray(v, dtype=np.float64)
    if M.shape == (3, 4):
        M = np.vstack([M, [0, 0, 0, 1]])
    if M.shape != (4, 4):
        raise ValueError(f"{where}: attribute T_cam2_cam0 has shape {M.shape}, expected 4x4")
    return M, True


# --------------------------------------------------------------------------------------- model running
def _default_vec_to_mat() -> Callable[[np.ndarray], np.ndarray]:
    """PoseNet 6-vectors -> matrices with the model's own ``selfodom_model.geometry.pose_vec_to_mat``
    (torch, float64: exact rotations), on numpy arrays."""
    import torch

    from selfodom_model.geometry import pose_vec_to_mat as torch_vec_to_mat

    def conv(vec: np.ndarray) -> np.ndarray:
        v = torch.as_tensor(np.asarray(vec, dtype=np.float64)).reshape(-1, 6)
        with torch.no_grad():
            m = torch_vec_to_mat(v)
        return m.double().cpu().numpy().reshape(*np.shape(vec)[:-1], 4, 4)

    return conv


@dataclass
class SequencePrediction:
    dataset: str
    sequence: str
    timestamps: np.ndarray
    poses: np.ndarray  # (N,4,4) T_world_cam of the stored camera, world = first camera
    gt: np.ndarray  # (N,4,4) shard ground truth, re-anchored to its first pose
    windows: int
    uncovered: int  # intervals no window covers (identity used)
    imu_invalid: int  # intervals with imu_valid False that were predicted with the stored IMU
    attrs: dict[str, Any]


def predict_store(
    posenet: Any,
    store: Any,
    *,
    window: int | None = None,
    stride: int = 1,
    batch_size: int = 8,
    device: str = "cpu",
    use_imu: bool | None = None,
    policy: str = "once",
    size: tuple[int, int] | None = None,
    imu_frame: str = "camera",
    vec_to_mat: Callable[[np.ndarray], np.ndarray] | None = None,
    progress: bool = True,
) -> SequencePrediction:
    """Run ``posenet`` over every window of ``store`` (a ``selfodom_data.shards.ShardStore``).

    ``window``: frames per window (default: the shard's ``window_length``); windows are recomputed with
    ``compute_window_starts(frame_index, window, stride)`` so they never span a frame gap, and no window
    is dropped for an invalid IMU interval (the shard's IMU values are passed as stored; the count of
    such intervals is returned). Inputs are prepared with the transforms training uses
    (``selfodom_model.runtime.inputs``): images uint8 -> float [0,1] (grey repeated to 3 channels), resized to
    ``size`` (H,W) when given; IMU (B,n−1,m,6) rotated into the camera frame when
    ``imu_frame="camera"``; passed only when ``use_imu`` (default: ``posenet.use_imu``).
    """
    import torch

    from selfodom_data.shards import compute_window_starts
    from selfodom_model.runtime.inputs import imu_to_frame, resize_images, to_float_images

    n = int(window or store.attrs["window_length"])
    N = store.n_frames
    starts = compute_window_starts(store["frame_index"], n, stride)
    if len(starts) == 0:
        raise ValueError(f"{store.path}: no window of {n} gap-free frames ({N} frames)")
    if policy == "once":  # only the tiling windows are run
        starts = np.sort(starts[tile_windows(starts, n - 1)])
    if use_imu is None:
        use_imu = bool(getattr(posenet, "use_imu", False))
    vec_to_mat = vec_to_mat or _default_vec_to_mat()
    T_cam_imu = store["T_cam_imu"]
    img_arr, imu_arr = store.array("image"), store.array("imu")
    rel = np.zeros((len(starts), n - 1, 4, 4))
    posenet.eval()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(starts), desc=f"predict {store.sequence}", unit="win", dynamic_ncols=True)
    with torch.no_grad():
        for b0 in range(0, len(starts), batch_size):
            bs = starts[b0 : b0 + batch_size]
            lo, hi = int(bs.min()), int(bs.max()) + n
            frames = to_float_images(np.asarray(img_arr[lo:hi]))  # (F,3,H,W)
            if size is not None:
                frames = resize_images(frames, (int(size[0]), int(size[1])))
            x = torch.stack([frames[s - lo : s - lo + n] for s in bs]).to(device)  # (B,n,3,H,W)
            imu_t = None
            if use_imu:
                imus = imu_to_frame(np.asarray(imu_arr[lo : hi - 1]), T_cam_imu, imu_frame)
                imu_t = torch.from_numpy(np.stack([imus[s - lo : s - lo + n - 1] for s in bs])).to(device)
            out = posenet(x, imu_t)
            vec = out.detach().double().cpu().numpy()
            if vec.shape != (len(bs), n - 1, 6):
                raise ValueError(
                    f"{store.path}: PoseNet returned {vec.shape}, expected {(len(bs), n - 1, 6)}"
                )
            rel[b0 : b0 + len(bs)] = vec_to_mat(vec)
            if bar is not None:
                bar.update(len(bs))
    if bar is not None:
        bar.close()
    _, covered = interval_predictions(rel, starts, N, policy)
    poses = chain_window_predictions(rel, starts, N, policy, uncovered="identity")
    gt = store["pose"]
    gt = inverse_general(gt[0])[None] @ gt
    imu_bad = int((~np.asarray(store["imu_valid"], dtype=bool)).sum()) if use_imu else 0
    return SequencePrediction(
        store.dataset,
        store.sequence,
        store["timestamp"],
        poses,
        gt,
        len(starts),
        int((~covered).sum()),
        imu_bad,
        dict(store.attrs),
    )


def write_prediction(out_dir: str | Path, pred: SequencePrediction) -> dict[str, str]:
    """Write ``<seq>.txt`` (KITTI), ``<seq>.tum`` (TUM), ``gt/<seq>.{txt,tum}`` (shard GT, same camera)
    and, for KITTI odometry sequences, ``cam0/<seq>.txt`` (and ``gt_cam0``). Returns the paths written."""
    out = Path(out_dir)
    s = pred.sequence
    files = {
        "kitti": str(write_kitti_poses(out / f"{s}.txt", pred.poses)),
        "tum": str(write_tum(out / f"{s}.tum", pred.timestamps, pred.poses)),
        "gt_kitti": str(write_kitti_poses(out / "gt" / f"{s}.txt", pred.gt)),
        "gt_tum": str(write_tum(out / "gt" / f"{s}.tum", pred.timestamps, pred.gt)),
    }
    if pred.dataset == "kitti" and KITTI_ODOMETRY_SEQUENCE.match(s):
        T2, _ = cam2_cam0_from_attrs(pred.attrs, where=f"{pred.dataset}/{s}")
        files["cam0"] = str(write_kitti_poses(out / "cam0" / f"{s}.txt", to_cam0(pred.poses, T2)))
        files["gt_cam0"] = str(write_kitti_poses(out / "gt_cam0" / f"{s}.txt", to_cam0(pred.gt, T2)))
    return files


def run_predict(
    run_or_ckpt: str | Path,
    shards: str | Path,
    out_dir: str | Path,
    *,
    split: str = "test",
    sequences: list[str] | None = None,
    stride: int = 1,
    batch_size: int = 8,
    device: str = "cpu",
    policy: str = "once",
    progress: bool = True,
    checkpoint: str | None = None,
) -> dict[str, Any]:
    """Load a trained PoseNet (``selfodom_model.runtime.weights.load_posenet``: of a RUN folder
    ``checkpoint`` best | last, None = best where present) and predict every selected store.

    Window length, resolution and ``imu_frame`` come from what the file records of its training (a
    trainer checkpoint's config, an export's metadata: :class:`~selfodom_model.runtime.weights.PoseFeed`);
    the shard's ``window_length`` and resolution when it records none; ``use_imu`` is the network's.
    """
    from selfodom_data.shards import open_stores
    from selfodom_model.runtime.weights import load_posenet

    if policy not in POLICIES:
        raise ValueError(f"unknown chaining policy {policy!r} (choose from {', '.join(POLICIES)})")
    posenet, feed = load_posenet(run_or_ckpt, checkpoint=checkpoint)
    posenet = posenet.to(device)
    window, size, imu_frame = feed.window, feed.size, feed.imu_frame
    stores = open_stores(shards, split=split, sequences=sequences)
    if not stores:
        raise ValueError(
            f"{shards}: no sequences with split {split!r}" + (f" among {sequences}" if sequences else "")
        )
    summary: dict[str, Any] = {
        "checkpoint": str(feed.path),
        "checkpoint_note": feed.note.strip(" ()"),
        "shards": str(shards),
        "split": split,
        "policy": policy,
        "stride": stride,
        "window": window,
        "size": size,
        "imu_frame": imu_frame,
        "use_imu": bool(getattr(posenet, "use_imu", False)),
        "sequences": {},
    }
    for st in stores:
        p = predict_store(
            posenet,
            st,
            window=int(window) if window else None,
            stride=stride,
            batch_size=batch_size,
            device=device,
            policy=policy,
            size=size,
            imu_frame=imu_frame,
            progress=progress,
        )
        summary["sequences"][f"{p.dataset}/{p.sequence}"] = {
            "frames": len(p.poses),
            "windows": p.windows,
            "uncovered_intervals": p.uncovered,
            "imu_invalid_intervals": p.imu_invalid,
            "files": write_prediction(out_dir, p),
        }
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / "predict.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
