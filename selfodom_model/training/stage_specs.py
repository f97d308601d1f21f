"""One table of what each training stage does (:data:`STAGE_SPECS`); the trainer asks it, never a name.

=============== ========= ======================= ===================== ================================
stage           loss      depths                  networks trained      start
=============== ========= ======================= ===================== ================================
depth-pretrain  refine    DepthNet                PoseNet + DepthNet    fresh (ImageNet encoders)
coarse          forward   pseudo labels (fixed)   PoseNet               t_z bias search (coarse_t_init)
fine            refine    DepthNet, or the labels PoseNet + DepthNet    PoseNet from coarse's export;
                          (fine_depth_source)     (PoseNet alone on     DepthNet range and scale
                                                  the labels)           (fine_max_depth, fine_depth_init)
=============== ========= ======================= ===================== ================================

A :class:`StageSpec` names the Config keys that set its values (learning rates, epochs, warm-up, depth
source), so what a stage does under a Config is one call away (:meth:`StageSpec.label_depths`,
:meth:`StageSpec.lrs`, ...). ``Config.stage = all`` runs :data:`RUNS` ``["all"]`` = coarse then fine.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["StageSpec", "STAGE_SPECS", "RUNS", "stage_spec"]

NETWORKS = ("posenet", "depthnet")


@dataclass(frozen=True)
class StageSpec:
    """What one training stage does; ``*_key`` fields name the Config option that gives the value."""

    name: str
    loss: str  # "forward" (coarse: the labels as target and source depth) | "refine" (fwd + bwd + smooth)
    depths: str  # "labels" | "network" | a Config key whose value "pseudo" means the labels, else DepthNet
    lr_keys: tuple[str, str | None]  # PoseNet's, DepthNet's lr (None, or a None value: = the PoseNet's)
    epochs_key: str
    pose_from: str | None = None  # the stage whose exported PoseNet this one starts from (same run or file)
    pose_speed_start: bool = False  # PoseNet head t_z bias = the labels' implied speed (coarse_t_init)
    depth_start: bool = False  # a fresh DepthNet: depth_init, or fine_max_depth + fine_depth_init
    pose_warmup_key: str | None = None  # steps at the stage's start with the PoseNet's lr at 0
    scale_reference: bool = False  # its last validation ratio is what later stages' drift is measured by
    drift_check: bool = False  # warn when its validation ratio leaves the reference (fine_drift_warn)
    anchor_key: str | None = None  # a scale-only loss term: none | depth | pose (fine_scale_anchor)
    exports: tuple[str, ...] = ("depth", "pose")  # RUN/<stage>/export/{depth,pose}.ts at its end

    def label_depths(self, cfg: Any) -> bool:
        """Whether the stage's depths are the shards' pseudo labels (the DepthNet is then neither run
        nor trained) rather than the DepthNet's."""
        if self.depths in ("labels", "network"):
            return self.depths == "labels"
        return bool(getattr(cfg, self.depths) == "pseudo")

    def trains(self, cfg: Any) -> tuple[str, ...]:
        """The networks the stage optimises, one Adam parameter group each, PoseNet first."""
        return NETWORKS[:1] if self.label_depths(cfg) else NETWORKS

    def lr(self, cfg: Any) -> float:
        """The PoseNet's learning rate."""
        return float(getattr(cfg, self.lr_keys[0]))

    def lrs(self, cfg: Any) -> list[float]:
        """Learning rates of :meth:`trains`' parameter groups."""
        pose = self.lr(cfg)
        if self.label_depths(cfg):
            return [pose]
        depth = getattr(cfg, self.lr_keys[1]) if self.lr_keys[1] else None
        return [pose, pose if depth is None else float(depth)]

    def anchor(self, cfg: Any) -> str:
        """The stage's scale anchor: ``none``, ``depth`` (the DepthNet's log scale against the pseudo
        labels' on the LIDAR pixels) or ``pose`` (the translation's log scale against the frozen PoseNet it
        started from). ``none`` when the depths are the labels (their scale is fixed already) or the
        weight is 0."""
        if self.anchor_key is None or self.label_depths(cfg) or float(cfg.fine_anchor_weight) <= 0:
            return "none"
        return str(getattr(cfg, self.anchor_key))

    def needs_labels(self, cfg: Any) -> bool:
        """Whether the stage's batches carry the pseudo labels (its depths, or the depth anchor)."""
        return self.label_depths(cfg) or self.anchor(cfg) == "depth"

    def epochs(self, cfg: Any) -> int:
        return int(getattr(cfg, self.epochs_key))

    def pose_warmup(self, cfg: Any) -> int:
        """Steps at the stage's start with the PoseNet frozen (0: none; only while a DepthNet trains)."""
        if self.pose_warmup_key is None or self.label_depths(cfg):
            return 0
        return int(getattr(cfg, self.pose_warmup_key))


STAGE_SPECS: dict[str, StageSpec] = {
    s.name: s
    for s in (
        StageSpec(
            name="coarse",
            loss="forward",
            depths="labels",
            lr_keys=("lr_coarse", None),
            epochs_key="epochs_coarse",
            pose_speed_start=True,
            scale_reference=True,
        ),
        StageSpec(
            name="fine",
            loss="refine",
            depths="fine_depth_source",
            lr_keys=("lr_fine", "lr_fine_depth"),
            epochs_key="epochs_fine",
            pose_from="coarse",
            depth_start=True,
            pose_warmup_key="fine_pose_warmup",
            drift_check=True,
            anchor_key="fine_scale_anchor",
        ),
        StageSpec(
            name="depth-pretrain",
            loss="refine",
            depths="network",
            lr_keys=("lr_depth_pretrain", None),
            epochs_key="epochs_depth_pretrain",
        ),
    )
}

RUNS: dict[str, tuple[str, ...]] = {"all": ("coarse", "fine"), **{name: (name,) for name in STAGE_SPECS}}


def stage_spec(name: str) -> StageSpec:
    """The spec of a training stage; ValueError naming the stages for an unknown one."""
    try:
        return STAGE_SPECS[name]
    except KeyError:
        raise ValueError(f"unknown stage {name!r} (one of {', '.join(STAGE_SPECS)})") from None
