"""The SelfOdom trainer, in rooms:

- :mod:`.config`: the flat run :class:`Config` (YAML <- flags <- ``key=value``), bundled pipelines
- :mod:`.data`: :class:`WindowDataset` over shard windows, :class:`EpochSampler`, the loader, split checks
- :mod:`.distributed`: torchrun process group, device, collectives
- :mod:`.weights`: networks from a Config, :func:`load_posenet` with its Config (reading weights from any
  file, the input transforms and the TorchScript loader live in :mod:`selfodom_model.runtime`, shared
  with evaluation, and are re-exported here)
- :mod:`.stage_specs`: the one table of what each stage does (loss, depths, networks, lrs, starts)
- :mod:`.stages`: the loss of a batch in each stage, the translation-ratio diagnostic
- :mod:`.trainer`: :class:`Trainer` and :func:`train` (the entry point)
- :mod:`.runlog`: ``metrics.jsonl`` / TensorBoard, the stop-signal flag
- :mod:`.checkpoint`: trainer checkpoints and RNG state; :mod:`.export`: TorchScript exports

The main names are re-exported here, lazily (``from selfodom_model.training import Config, train``): a
name's module is imported on first use, so ``from selfodom_model.training import load_posenet`` loads
without the trainer.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the same names as _EXPORTS, for type checkers
    from .checkpoint import CHECKPOINT_FORMAT as CHECKPOINT_FORMAT
    from .checkpoint import CheckpointError as CheckpointError
    from .checkpoint import load_file as load_file
    from .checkpoint import resolve_checkpoint as resolve_checkpoint
    from .checkpoint import save_checkpoint as save_checkpoint
    from .config import STAGES as STAGES
    from .config import Config as Config
    from .config import ConfigError as ConfigError
    from .config import config_file as config_file
    from .config import config_from_dict as config_from_dict
    from .config import load_config as load_config
    from .config import parse_overrides as parse_overrides
    from .config import pipeline_path as pipeline_path
    from .config import save_config as save_config
    from .config import update_config as update_config
    from .data import EpochSampler as EpochSampler
    from .data import LabelsMissingError as LabelsMissingError
    from .data import WindowDataset as WindowDataset
    from .data import check_labels as check_labels
    from .data import default_pipeline as default_pipeline
    from .data import imu_to_frame as imu_to_frame
    from .data import make_loader as make_loader
    from .data import open_split as open_split
    from .errors import TrainError as TrainError
    from .errors import TrainingInterrupted as TrainingInterrupted
    from .export import META_FILE as META_FILE
    from .export import ExportError as ExportError
    from .export import export_depth_model as export_depth_model
    from .export import export_pose_model as export_pose_model
    from .export import load_torchscript as load_torchscript
    from .export import torchscript_metadata as torchscript_metadata
    from .stages import stage_loss as stage_loss
    from .stages import translation_ratio as translation_ratio
    from .trainer import RunResult as RunResult
    from .trainer import Trainer as Trainer
    from .trainer import train as train
    from .weights import build_depthnet as build_depthnet
    from .weights import build_posenet as build_posenet
    from .weights import load_posenet as load_posenet
    from .weights import load_strict as load_strict
    from .weights import read_weights as read_weights

_EXPORTS: dict[str, tuple[str, ...]] = {
    ".checkpoint": (
        "CHECKPOINT_FORMAT",
        "CheckpointError",
        "load_file",
        "resolve_checkpoint",
        "save_checkpoint",
    ),
    ".config": (
        "STAGES",
        "Config",
        "ConfigError",
        "config_file",
        "config_from_dict",
        "load_config",
        "parse_overrides",
        "pipeline_path",
        "save_config",
        "update_config",
    ),
    ".data": (
        "EpochSampler",
        "LabelsMissingError",
        "WindowDataset",
        "check_labels",
        "default_pipeline",
        "imu_to_frame",
        "make_loader",
        "open_split",
    ),
    ".errors": (
        "TrainError",
        "TrainingInterrupted",
    ),
    ".export": (
        "META_FILE",
        "ExportError",
        "export_depth_model",
        "export_pose_model",
        "load_torchscript",
        "torchscript_metadata",
    ),
    ".stages": (
        "stage_loss",
        "translation_ratio",
    ),
    ".trainer": (
        "RunResult",
        "Trainer",
        "train",
    ),
    ".weights": (
        "build_depthnet",
        "build_posenet",
        "load_posenet",
        "load_strict",
        "read_weights",
    ),
}
_HOME = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_HOME)


def __getattr__(name: str) -> Any:
    module = _HOME.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
