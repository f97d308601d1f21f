"""Trainer configuration: one flat dataclass, loaded from YAML, overridden by ``key=value`` pairs.

Every option of a training run lives in :class:`Config`. A run resolves it once (defaults <- YAML file
<- command-line flags <- ``key=value`` overrides) and saves the result to ``RUN/config.yaml``, which
loads back into the same Config (``load_config(RUN/config.yaml)``). The bundled configs (``kitti_vio``,
``kitti_vo``, ``mvsec_vio``, the generic ``vio`` and ``vo``, ``demo``) are found by :func:`pipeline_path`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import logging
import re
import types
import typing
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import yaml

from selfodom_model.atomic import atomic_write_text

from .stage_specs import RUNS, STAGE_SPECS, stage_spec

logger = logging.getLogger(__name__)

STAGES = tuple(RUNS)  # all (= coarse then fine), coarse, fine, depth-pretrain
TRAIN_STAGES = tuple(STAGE_SPECS)
# The smallest training height and width the networks take, found by trying (tests/test_trainer_defects.py):
# ResNet18's 1/32 feature map (ceil(H/32)) must be >= 2 pixels for the DepthNet decoder's reflection padding.
MIN_SIZE = 33
# paper_recipe=true: the paper's values of the keys where the toolkit's defaults differ (docs/reproduce.md);
# a key set explicitly (YAML or override) keeps its value.
PAPER_RECIPE: dict[str, Any] = {
    "lr_fine": 1e-5,
    "lr_fine_depth": None,
    "fine_pose_warmup": 0,
    "coarse_t_init": "paper",
    "fine_depth_init": "paper",
    "fine_max_depth": "paper",
}
INTERNAL = ("explicit",)  # Config fields that are not options (never in YAML, overrides or config.yaml)
PIPELINES_DIR = Path(__file__).resolve().parents[2] / "pipelines"  # the repository's (source tree)


class ConfigError(ValueError):
    """A config file or override is malformed (unknown key, wrong type, bad value)."""


@dataclass
class Config:
    """All options of a training run (units: metres, seconds, pixels; learning rates per stage)."""

    # ---------------------------------------------------------------- data
    shards: str = ""  # SHARDS root (set from the command line)
    dataset: str = "auto"  # a dataset of the shards' index.json | auto (= every dataset in the shards)
    split: str = "train"  # shard split(s) the windows are drawn from ("train,unassigned")
    sequences: list[str] | None = None  # restrict to these sequence ids (None = all of the split)
    window: int = 5  # n: frames per window (paper: 3, 5 or 7)
    height: int | None = None  # training resolution; None = the shards' resolution
    width: int | None = None  # (images resized on the fly, K scaled to match)
    workers: int = 4  # DataLoader worker processes (0 = load in the main process)
    augment: bool = True  # photometric jitter of the network input only
    augment_prob: float = 0.5  # probability that a window is jittered at all
    brightness: float = 0.2  # multiplicative brightness factor in [1-b, 1+b]
    contrast: float = 0.2  # contrast factor in [1-c, 1+c] around the window mean
    gamma: float = 0.2  # gamma in [1-g, 1+g]
    val_sequences: list[str] | None = (
        None  # sequences of the split held out for validation (never trained on)
    )
    val_fraction: float = 0.0  # fraction of frames at the end of every other sequence held out likewise
    val_windows: int = 64  # validation windows per diagnostic (evenly spaced, fixed)
    allow_leakage: bool = False  # train although raw frames of a training store lie in a test store's range
    # ---------------------------------------------------------------- model
    use_imu: bool = True  # VIO (True) or VO (False, `--no-imu`)
    imu_frame: str = "camera"  # camera: rotate IMU readings by R_cam_imu; imu: keep body frame
    attention: bool = True  # soft attention fusion (`--no-attention`)
    lstm: bool = True  # pose LSTM over the window (`--no-lstm`)
    bidirectional: bool = True  # bidirectional pose LSTM (2x1024 = the paper's 2048-d output)
    pose_hidden: int = 1024  # pose LSTM / MLP hidden size (paper: 1024)
    imu_normalize: bool = True  # standardise IMU channels with train-split mean/std (fresh runs)
    min_depth: float = 0.1  # DepthNet output range (metres)
    max_depth: float = 100.0
    imagenet_weights: str | None = None  # auto (torch.hub cache/download) | PATH | none: both encoders
    depth_init: str | None = None  # DepthNet weights for `fine` (checkpoint or state dict)
    init_from: str | None = None  # weights-only init of both nets (RUN dir or checkpoint)
    # ---------------------------------------------------------------- schedule
    stage: str = "all"  # all (= coarse then fine) | coarse | fine | depth-pretrain
    epochs_depth_pretrain: int = 100
    epochs_coarse: int = 50
    epochs_fine: int = 60
    epoch_size: int = 1000  # windows per epoch (all ranks together)
    batch_size: int = 4  # windows per optimiser step and rank
    lr_depth_pretrain: float = 1e-4
    lr_coarse: float = 1e-4
    lr_fine: float = 1e-5  # PoseNet in fine (the paper's; with the depth anchor, chosen on dev: science.md)
    lr_fine_depth: float | None = 1e-4  # DepthNet in fine (paper: = lr_fine); None = lr_fine
    fine_pose_warmup: int = 0  # first fine steps with the PoseNet frozen, DepthNet only (paper: 0)
    coarse_t_init: str = "search"  # search: head t_z bias = the speed the labels imply | paper: 0
    fine_depth_init: str = "labels"  # labels: fresh DepthNet at the data's median depth | paper: as built
    fine_max_depth: str = "auto"  # auto: 2 f t (points beyond move < 0.5 px) | paper: max_depth | metres
    fine_depth_source: str = "network"  # network: DepthNet from scratch (paper's Ours) | pseudo: the
    # depths stay the pseudo labels, PoseNet only (paper's Ours1, the ablation without DepthNet)
    fine_scale_anchor: str = "depth"  # none | depth | pose: a scale-only term in fine (chosen on dev:
    # docs/science.md, "The fine stage and its scale anchor"; paper_recipe=true turns it off)
    fine_anchor_weight: float = 0.1  # its weight (the refine loss is blind to a common scale of D and t)
    paper_recipe: bool = False  # true: the paper's values of the six fine/coarse start keys above
    # (PAPER_RECIPE) except where a key is set explicitly, and no fine_scale_anchor whatever is set (the
    # paper's loss exactly); fine_depth_source=pseudo alone sets lr_fine to the paper's 1e-5 likewise
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])  # Adam
    weight_decay: float = 0.0
    grad_clip: float = 0.0  # max gradient norm; 0 = off
    # ---------------------------------------------------------------- loss weights
    lambda_pho: float = 1.0  # λ3: photometric term of the forward/backward loss
    lambda_gc: float = 0.5  # λ4: geometric consistency term
    lambda_refine: float = 1.0  # λ5: weight of (forward + backward) in the refine loss
    lambda_smooth: float = 0.1  # λ6: edge-aware smoothness in the refine loss
    # ---------------------------------------------------------------- system
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    bf16: bool = True  # bf16 autocast of the networks on CUDA (losses stay float32)
    threads: int = 0  # torch CPU threads; 0 = chosen from the usable CPUs and the load (training/threads.py)
    ddp_find_unused: bool = False  # DistributedDataParallel(find_unused_parameters=...)
    # ---------------------------------------------------------------- output and logging
    out: str = ""  # run folder; "" = runs/<date-time>
    resume: bool = False  # continue RUN/checkpoints/last.pt
    export: bool = True  # TorchScript exports at the end of every stage
    log_every: int = 10  # optimiser steps between metrics.jsonl lines
    diag_every: int = 0  # steps between validation diagnostics (0: at every epoch end only)
    fine_drift_warn: float = 0.05  # warn when fine's validation ratio leaves coarse's by more than this
    image_every: int = 250  # steps between TensorBoard images
    tensorboard: bool = True  # write TensorBoard events when tensorboard is installed
    progress: bool = True  # tqdm progress bar
    # ---------------------------------------------------------------- not an option
    explicit: frozenset[str] = field(default_factory=frozenset, repr=False, compare=False)
    # the keys set explicitly (YAML, flags, overrides; in Python, values that differ from the defaults):
    # a recipe (paper_recipe, fine_depth_source=pseudo) leaves them as they are

    def __post_init__(self) -> None:
        changed = {
            f.name for f in fields(self) if f.name not in INTERNAL and getattr(self, f.name) != _default(f)
        }
        self.explicit = frozenset(self.explicit) | changed

    # ---------------------------------------------------------------- helpers
    def epochs(self, stage: str) -> int:
        return stage_spec(stage).epochs(self)

    def label_depths(self, stage: str) -> bool:
        """Whether ``stage``'s depths are the shards' pseudo labels (coarse; fine with
        ``fine_depth_source=pseudo``) rather than DepthNet's, which is then neither run nor trained."""
        return stage_spec(stage).label_depths(self)

    def stage_lrs(self, stage: str) -> list[float]:
        """Learning rates of the stage's parameter groups: [PoseNet] when the depths are the labels
        (:meth:`label_depths`), [PoseNet, DepthNet] else."""
        return stage_spec(stage).lrs(self)

    def lr(self, stage: str) -> float:
        """The stage's PoseNet learning rate."""
        return stage_spec(stage).lr(self)

    def stages(self) -> list[str]:
        """The stages this config runs, in order."""
        return list(RUNS[self.stage])

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in INTERNAL:
            d.pop(k)
        return d

    def _apply_recipe(self, values: dict[str, Any]) -> None:
        """Set ``values`` on the keys not set explicitly (idempotent: ``validate`` may run again)."""
        for k, v in values.items():
            if k not in self.explicit:
                setattr(self, k, v)

    def validate(self) -> Config:
        """Check value ranges; raises ConfigError with the offending key."""

        def bad(key: str, why: str) -> None:
            raise ConfigError(f"config {key}={getattr(self, key)!r}: {why}")

        if self.stage not in STAGES:
            bad("stage", f"must be one of {', '.join(STAGES)}")
        if self.imu_frame not in ("camera", "imu"):
            bad("imu_frame", "must be camera or imu")
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", str(self.dataset)):
            bad("dataset", "must be auto or the name of a dataset in the shards (index.json lists them)")
        if self.window < 2:
            bad("window", "a window needs at least 2 frames")
        if (self.height is None) != (self.width is None):
            bad("height", "set both height and width, or neither")
        for k in ("height", "width"):
            v = getattr(self, k)
            if v is not None and v < MIN_SIZE:
                bad(k, f"too small for the networks: they need at least {MIN_SIZE} pixels")
        for k in ("epoch_size", "batch_size"):
            if getattr(self, k) < 1:
                bad(k, "must be >= 1")
        if self.paper_recipe:  # the paper's settings of what the toolkit changed (docs/reproduce.md)
            self._apply_recipe(PAPER_RECIPE)
            if self.fine_scale_anchor != "none":  # the recipe is the paper's loss exactly, whatever is set
                if "fine_scale_anchor" in self.explicit:  # said only when the user asked for an anchor
                    logger.warning(
                        "paper_recipe=true: fine_scale_anchor=%s is not used (the paper's loss has none)",
                        self.fine_scale_anchor,
                    )
                self.fine_scale_anchor = "none"
        if self.fine_depth_source == "pseudo":  # the paper ran Ours1 at Ours3's fine rate
            self._apply_recipe({"lr_fine": PAPER_RECIPE["lr_fine"]})
        if self.coarse_t_init not in ("search", "paper"):
            bad("coarse_t_init", "must be search or paper")
        if self.fine_depth_source not in ("network", "pseudo"):
            bad("fine_depth_source", "must be network or pseudo")
        if self.fine_scale_anchor not in ("none", "depth", "pose"):
            bad("fine_scale_anchor", "must be none, depth or pose")
        if self.fine_anchor_weight < 0:
            bad("fine_anchor_weight", "must be >= 0")
        if self.fine_depth_init not in ("labels", "paper"):
            bad("fine_depth_init", "must be labels or paper")
        if self.fine_max_depth not in ("auto", "paper"):
            try:
                if float(self.fine_max_depth) <= self.min_depth:
                    bad("fine_max_depth", "must be above min_depth")
            except ValueError:
                bad("fine_max_depth", "must be auto, paper or a depth in metres")
        if not 0.0 <= self.val_fraction < 1.0:
            bad("val_fraction", "must be in [0, 1)")
        for k in (
            "epochs_depth_pretrain",
            "epochs_coarse",
            "epochs_fine",
            "workers",
            "log_every",
            "diag_every",
            "fine_pose_warmup",
            "val_windows",
        ):
            if getattr(self, k) < 0:
                bad(k, "must be >= 0")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            bad("betas", "must be two numbers in [0, 1)")
        if not 0 < self.min_depth < self.max_depth:
            bad("min_depth", "need 0 < min_depth < max_depth")
        return self


# -------------------------------------------------------------------------------------- type coercion
def _default(f: dataclasses.Field) -> Any:
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def _field_types() -> dict[str, Any]:
    hints = typing.get_type_hints(Config)
    return {f.name: hints[f.name] for f in fields(Config) if f.name not in INTERNAL}


def _coerce(key: str, value: Any, tp: Any) -> Any:
    """Convert ``value`` (YAML-parsed or a string) to the field type ``tp``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null", "~", "")):
            return None
        return _coerce(key, value, args[0])
    if origin is list:
        (item,) = typing.get_args(tp)
        if isinstance(value, str):
            value = yaml.safe_load(value) if value.strip().startswith("[") else value.split(",")
        if not isinstance(value, list | tuple):
            value = [value]
        return [_coerce(key, v, item) for v in value]
    try:
        if tp is bool:
            if isinstance(value, bool):
                return value
            s = str(value).strip().lower()
            if s in ("1", "true", "yes", "on"):
                return True
            if s in ("0", "false", "no", "off"):
                return False
            raise ValueError(value)
        if tp is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError(value)
            return int(float(value)) if isinstance(value, str) and "e" in value.lower() else int(value)
        if tp is float:
            if isinstance(value, bool):
                raise ValueError(value)
            return float(value)
        if tp is str:
            if isinstance(value, dict | list):
                raise ValueError(value)
            return str(value)
    except (TypeError, ValueError):
        raise ConfigError(f"config {key}: cannot read {value!r} as {tp.__name__}") from None
    return value  # pragma: no cover


def _unknown(key: str, where: str) -> ConfigError:
    names = list(_field_types())
    close = difflib.get_close_matches(key, names, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ConfigError(f"{where}: unknown config option {key!r}{hint}")


def update_config(cfg: Config, values: dict[str, Any], where: str = "overrides") -> Config:
    """Return a copy of ``cfg`` with ``values`` applied (coerced to the field types); their keys count as
    explicit (``Config.explicit``: a recipe leaves them as they are)."""
    types_ = _field_types()
    new = dataclasses.replace(cfg)
    for key, value in values.items():
        k = key.replace("-", "_")
        if k not in types_:
            raise _unknown(key, where)
        setattr(new, k, _coerce(k, value, types_[k]))
        new.explicit = new.explicit | {k}
    return new


def parse_overrides(pairs: list[str] | None) -> dict[str, Any]:
    """``["lr_coarse=1e-4", "use_imu=false"]`` -> dict (values parsed later by field type)."""
    out: dict[str, Any] = {}
    for p in pairs or []:
        if "=" not in p:
            raise ConfigError(f"override {p!r}: expected key=value")
        k, v = p.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def read_yaml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: config file not found")
    try:
        doc = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{p}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{p}: expected a mapping of option: value")
    return doc


def load_config(
    path: str | Path | None = None, overrides: dict[str, Any] | None = None, base: Config | None = None
) -> Config:
    """Defaults (or ``base``) <- YAML file ``path`` <- ``overrides``; validated."""
    cfg = base or Config()
    if path is None:
        return update_config(cfg, overrides or {}).validate()
    with _naming(path):  # a bad value in the file: the one-line error starts with the file
        cfg = update_config(cfg, read_yaml(path), where=str(path))
    if overrides:  # a range error may then come from an override: not said to be the file's
        return update_config(cfg, overrides).validate()
    with _naming(path):
        return cfg.validate()


@contextlib.contextmanager
def _naming(path: str | Path) -> Iterator[None]:
    """Prefix a ConfigError raised inside the block with ``path`` (when it does not name it already)."""
    try:
        yield
    except ConfigError as e:
        if str(path) in str(e):
            raise
        raise ConfigError(f"{path}: {e}") from None


def save_config(cfg: Config, path: str | Path) -> Path:
    """Write the resolved config as YAML (atomically: temporary file + rename)."""
    text = "# resolved selfodom-train config (load with selfodom_model.training.load_config)\n"
    text += yaml.safe_dump(cfg.to_dict(), sort_keys=False, default_flow_style=None)
    return atomic_write_text(path, text)


def config_from_dict(d: dict[str, Any]) -> Config:
    """Rebuild a Config from ``to_dict()`` output, ignoring keys this version does not know."""
    known = set(_field_types())
    return update_config(Config(), {k: v for k, v in d.items() if k in known}, where="checkpoint config")


def packaged_pipelines() -> Traversable:
    """The package-data folder ``selfodom_model/pipelines/`` (present in an installed wheel)."""
    return resources.files("selfodom_model") / "pipelines"


def pipeline_path(name: str) -> Path:
    """Path of a bundled pipeline config (``kitti_vio`` -> ``kitti_vio.yaml``).

    Looks first in the package data (:func:`packaged_pipelines`, what a wheel ships), then in the
    repository's top-level ``pipelines/`` (:data:`PIPELINES_DIR`: source tree, editable install)."""
    fname = name if name.endswith(".yaml") else f"{name}.yaml"
    packaged = packaged_pipelines() / fname
    if packaged.is_file():
        return Path(str(packaged))
    p = PIPELINES_DIR / fname
    if not p.is_file():
        raise ConfigError(
            f"{p}: bundled pipeline config not found (nor in the package data selfodom_model/pipelines/)"
        )
    return p


def config_file(arg: str | Path) -> Path:
    """``--config`` argument -> YAML file: an existing file, else a bundled pipeline by name (``demo``,
    ``kitti_vio``, ...: :func:`pipeline_path`), so ``--config demo`` works from any folder."""
    p = Path(arg)
    if p.is_file():
        return p
    if p.parent == Path(".") and p.suffix in ("", ".yaml"):
        try:
            return pipeline_path(p.name)
        except ConfigError:
            pass
    raise ConfigError(
        f"{p}: config file not found (and not a bundled pipeline: {', '.join(bundled_pipelines())})"
    )


def bundled_pipelines() -> list[str]:
    """Names of the bundled pipeline configs (package data, else the repository's ``pipelines/``)."""
    packaged = packaged_pipelines()
    names = [t.name for t in packaged.iterdir() if t.name.endswith(".yaml")] if packaged.is_dir() else []
    names = names or [q.name for q in PIPELINES_DIR.glob("*.yaml")]
    return sorted(n[: -len(".yaml")] for n in names)
