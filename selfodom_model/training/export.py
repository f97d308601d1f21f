"""TorchScript export of the trained networks (the model -> data interface).

- depth file: ``forward(image (B,3,H,W) float in [0,1]) -> depth (B,1,H,W)`` metres (or, with
  ``output="disparity"``, 1/depth in 1/m). Grey images are repeated to 3 channels by the caller.
- pose file: ``forward(images (B,n,3,H,W) in [0,1], imu (B,n-1,m,6) | None) -> (B,n-1,6)``
  ``(tx,ty,tz, rx,ry,rz)`` of ``T_i_ip1``.

Both are made with ``torch.jit.script`` (any batch size, image size and window length) from an eval-mode
CPU copy (the caller's module is left untouched); if scripting fails they fall back to ``torch.jit.trace``
at the given example size. Each export is checked against the eager model on an example input and
written atomically. A JSON metadata record (``selfodom.json`` extra file: kind, output, height, width,
min/max depth, network config) travels inside the file; read it with :func:`torchscript_metadata`.
Loading needs only torch (``torch.jit.load``), not selfodom; inside this wing every TorchScript file
(exports, depth models under evaluation, ``pose.ts`` weights) is loaded by
:func:`selfodom_model.runtime.torchscript.load_torchscript` (re-exported here with the metadata reader).
"""

from __future__ import annotations

import copy
import json
import warnings
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from selfodom_model.atomic import atomic_write
from selfodom_model.networks import DepthNet, PoseNet
from selfodom_model.runtime.torchscript import (
    META_FILE,
    ExportError,
    load_torchscript,
    quiet_jit,
    torchscript_metadata,
)

__all__ = [
    "export_depth_model",
    "export_pose_model",
    "load_torchscript",
    "torchscript_metadata",
    "ExportError",
    "META_FILE",
]


class _DepthOutput(nn.Module):
    """Wraps a DepthNet so that ``forward`` returns depth (m) or disparity (1/m)."""

    def __init__(self, net: DepthNet, disparity: bool):
        super().__init__()
        self.net = net
        self.disparity = disparity

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if self.disparity:
            return self.net.forward_disp(image)
        return self.net(image)


def _compile(module: nn.Module, example: tuple[torch.Tensor, ...]) -> tuple[torch.jit.ScriptModule, str]:
    with quiet_jit():
        try:
            return torch.jit.script(module), "script"
        except Exception as e:  # noqa: BLE001 - fall back to tracing at the example size
            err = f"{type(e).__name__}: {e}"
        warnings.warn(f"torch.jit.script failed ({err}); tracing at a fixed input size", stacklevel=3)
        with torch.no_grad():
            return torch.jit.trace(module, example, check_trace=False), "trace"


def _save_checked(
    ts: torch.jit.ScriptModule, eager: nn.Module, example: tuple, path: Path, meta: dict[str, Any]
) -> Path:
    with torch.no_grad(), torch.jit.optimized_execution(False):  # skip the JIT's profiling runs
        want = eager(*example)
        got = ts(*example)
    if got.shape != want.shape or not torch.allclose(got, want, rtol=1e-4, atol=1e-5):
        raise ExportError(
            f"{path}: exported model differs from the eager model "
            f"(max |diff| {float((got - want).abs().max()):.3g})"
        )

    def write(tmp: Path) -> None:
        with quiet_jit():
            torch.jit.save(ts, str(tmp), _extra_files={META_FILE: json.dumps(meta, sort_keys=True)})

    return atomic_write(path, write)


def export_depth_model(
    depthnet: DepthNet, path: str | Path, height: int, width: int, output: str = "depth"
) -> Path:
    """Write ``depthnet`` as a TorchScript file: (B,3,H,W) [0,1] -> depth (B,1,H,W) m (or disparity).

    ``height``/``width`` = the training resolution (recorded in the metadata and used for the check)."""
    if output not in ("depth", "disparity"):
        raise ValueError(f"output must be 'depth' or 'disparity', got {output!r}")
    net = copy.deepcopy(depthnet).cpu().eval()
    module = _DepthOutput(net, output == "disparity").eval()
    example = (torch.rand(1, 3, int(height), int(width), generator=torch.Generator().manual_seed(0)),)
    ts, how = _compile(module, example)
    meta = {
        "kind": "depth",
        "output": output,
        "units": "m" if output == "depth" else "1/m",
        "height": int(height),
        "width": int(width),
        "min_depth": net.min_depth,
        "max_depth": net.max_depth,
        "input": "(B,3,H,W) float in [0,1]",
        "compiled_with": how,
    }
    return _save_checked(ts, module, example, Path(path), meta)


def export_pose_model(
    posenet: PoseNet,
    path: str | Path,
    height: int = 64,
    width: int = 192,
    window: int = 3,
    imu_samples: int = 11,
) -> Path:
    """Write ``posenet`` as a TorchScript file: (images (B,n,3,H,W), imu (B,n-1,m,6)|None) -> (B,n-1,6).

    ``height``, ``width``, ``window`` and ``imu_samples`` set the example used for the equality check
    (and the trace if scripting fails); give the training values so the metadata records them."""
    net = copy.deepcopy(posenet).cpu().eval()
    g = torch.Generator().manual_seed(0)
    images = torch.rand(1, int(window), 3, int(height), int(width), generator=g)
    imu = torch.randn(1, int(window) - 1, int(imu_samples), 6, generator=g) if net.use_imu else None
    example = (images, imu) if imu is not None else (images,)
    ts, how = _compile(net, example)
    meta = {
        "kind": "pose",
        "output": "T_i_ip1 (tx,ty,tz,rx,ry,rz) m, axis-angle rad",
        "height": int(height),
        "width": int(width),
        "window": int(window),
        "imu_samples": int(imu_samples),
        "config": net.config,
        "compiled_with": how,
    }
    return _save_checked(ts, net, example, Path(path), meta)
