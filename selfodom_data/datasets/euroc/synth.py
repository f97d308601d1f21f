"""Synthetic EuRoC sequences in the ASL folder layout, from the synthetic rig (:mod:`..synth.rig`).

Writes ``<out>/<seq>/mav0/{cam0,cam1}/data/<stamp>.png`` + ``data.csv`` + ``sensor.yaml`` (the rig's
EuRoC intrinsics, radial-tangential distortion and ``T_BS``), ``imu0`` (200 Hz, gyro then acc, exact),
``state_groundtruth_estimate0`` (200 Hz ``T_world_imu``, quaternion w x y z; velocity and biases 0),
``body.yaml``, a marker ``mav0/selfodom_synthetic.yaml`` and the truth ``<out>/synth_truth/<seq>.npz``
(every array of ``RigRecording.truth``). Numbers are written with 17 significant digits (exact round
trip); stamps are integer nanoseconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from selfodom_data.geometry import quat_wxyz_from_R
from selfodom_data.synth.rig import CAM_HZ, IMU_HZ, RigRecording, record, stamps_ns

from .reader import GT, IMU, MAV, SYNTH_MARKER


def _yaml(doc: dict, comment: str | None = None) -> str:
    head = "%YAML:1.0\n" + (f"# {comment}\n" if comment else "")
    return head + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def _T_BS(T: np.ndarray) -> dict:
    return {"cols": 4, "rows": 4, "data": [float(x) for x in np.asarray(T).ravel()]}


def _csv(path: Path, header: str, stamps: np.ndarray, values: np.ndarray) -> None:
    lines = [header] + [
        f"{int(t)}," + ",".join(repr(float(v)) for v in row) for t, row in zip(stamps, values, strict=True)
    ]
    path.write_text("\n".join(lines) + "\n")


def write_sequence(out: str | Path, sequence: str, rec: RigRecording) -> dict[str, Path]:
    """Write one recording as ``<out>/<sequence>/`` (and its truth); returns the paths."""
    import cv2

    from selfodom_data.geometry import inverse

    seq = Path(out) / sequence
    mav = seq / MAV
    cam_ns = stamps_ns(rec.t_cam)
    for name, cam in rec.cameras.items():
        d = mav / name
        (d / "data").mkdir(parents=True, exist_ok=True)
        for t, img in zip(cam_ns, rec.images[name], strict=True):
            cv2.imwrite(str(d / "data" / f"{int(t)}.png"), img)
        (d / "data.csv").write_text(
            "#timestamp [ns],filename\n" + "".join(f"{int(t)},{int(t)}.png\n" for t in cam_ns)
        )
        w, h = cam.require("resolution")
        model = "radial-tangential" if cam.distortion_model == "radtan" else str(cam.distortion_model)
        doc = {
            "sensor_type": "camera",
            "comment": f"synthetic VI-Sensor {name}",
            "T_BS": _T_BS(inverse(cam.require("T_cam_imu"))),
            "rate_hz": int(CAM_HZ),
            "resolution": [int(w), int(h)],
            "camera_model": "pinhole",
            "intrinsics": [float(x) for x in cam.require("intrinsics")],
            "distortion_model": model,
            "distortion_coefficients": [float(x) for x in cam.D],
        }
        (d / "sensor.yaml").write_text(_yaml(doc, "General sensor definitions."))
    imu_dir = mav / IMU
    imu_dir.mkdir(parents=True, exist_ok=True)
    imu_doc = {
        "sensor_type": "imu",
        "comment": "synthetic IMU (exact readings)",
        "T_BS": _T_BS(np.eye(4)),
        "rate_hz": int(IMU_HZ),
        "gyroscope_noise_density": 0.0,
        "gyroscope_random_walk": 0.0,
        "accelerometer_noise_density": 0.0,
        "accelerometer_random_walk": 0.0,
    }
    (imu_dir / "sensor.yaml").write_text(_yaml(imu_doc, "Default imu sensor yaml file"))
    header = (
        "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
        "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
    )
    _csv(
        imu_dir / "data.csv",
        header,
        stamps_ns(rec.t_imu),
        np.concatenate([rec.imu[:, 3:], rec.imu[:, :3]], 1),
    )
    gt_dir = mav / GT
    gt_dir.mkdir(parents=True, exist_ok=True)
    (gt_dir / "sensor.yaml").write_text(_yaml({"sensor_type": "visual-inertial", "T_BS": _T_BS(np.eye(4))}))
    T = rec.T_world_imu_gt
    gt = np.concatenate([T[:, :3, 3], quat_wxyz_from_R(T[:, :3, :3]), np.zeros((len(T), 9))], axis=1)
    header = (
        "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
        "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
        "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
        "b_a_RS_S_z [m s^-2]"
    )
    _csv(gt_dir / "data.csv", header, stamps_ns(rec.t_gt), gt)
    (mav / "body.yaml").write_text(_yaml({"comment": "The nominal body frame (the IMU)"}))
    (mav / SYNTH_MARKER).write_text(yaml.safe_dump({"selfodom_synthetic": 1, "seed": int(rec.seed)}))
    truth_dir = Path(out) / "synth_truth"
    truth_dir.mkdir(parents=True, exist_ok=True)
    truth = truth_dir / f"{sequence}.npz"
    arrays: dict[str, Any] = {k: np.asarray(v) for k, v in rec.truth.items()}
    np.savez_compressed(truth, **arrays)
    return {"sequence": seq, "truth": truth}


def write_euroc(
    out: str | Path,
    sequences: Sequence[str] = ("MH_01_easy",),
    *,
    n_frames: int = 20,
    seed: int = 0,
    scale: float = 1.0,
    camera_model: str = "radtan",
    recording: RigRecording | None = None,
    progress: bool = False,
) -> list[Path]:
    """Write synthetic EuRoC sequences under ``out``; sequence ``i`` uses world seed ``seed + i``
    (``recording``: write that one instead of rendering, for every sequence). Returns the folders."""
    from tqdm import tqdm

    paths = []
    for i, s in enumerate(tqdm(list(sequences), desc="synth", unit="seq", disable=not progress)):
        rec = recording or record(
            n_frames, seed=seed + i, scale=scale, camera_model=camera_model, lidar=False
        )
        paths.append(write_sequence(out, s, rec)["sequence"])
    return paths
