"""The one table of stage specs: what each stage does under a Config, and no stage-name checks elsewhere."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from selfodom_model.training import STAGES, Config
from selfodom_model.training.stage_specs import RUNS, STAGE_SPECS, stage_spec

TRAINING = Path(__file__).resolve().parents[1] / "selfodom_model" / "training"


def test_the_table_under_the_default_config_and_ours1():
    cfg = Config()
    coarse, fine, pre = (stage_spec(s) for s in ("coarse", "fine", "depth-pretrain"))
    assert STAGES == ("all", "coarse", "fine", "depth-pretrain") and RUNS["all"] == ("coarse", "fine")
    assert (coarse.loss, coarse.label_depths(cfg), coarse.trains(cfg), coarse.lrs(cfg)) == (
        "forward",
        True,
        ("posenet",),
        [1e-4],
    )
    assert (fine.loss, fine.label_depths(cfg), fine.trains(cfg), fine.lrs(cfg)) == (
        "refine",
        False,
        ("posenet", "depthnet"),
        [1e-5, 1e-4],
    )
    assert (fine.pose_from, fine.pose_warmup(cfg), coarse.pose_warmup(cfg)) == ("coarse", 0, 0)
    assert (fine.anchor(cfg), fine.needs_labels(cfg), coarse.anchor(cfg)) == ("depth", True, "none")
    assert (pre.label_depths(cfg), pre.lrs(cfg), pre.epochs(cfg)) == (False, [1e-4, 1e-4], 100)
    assert coarse.scale_reference and fine.drift_check and not pre.drift_check
    ours1 = Config(fine_depth_source="pseudo")
    assert (fine.label_depths(ours1), fine.trains(ours1), fine.pose_warmup(ours1)) == (True, ("posenet",), 0)
    assert Config(lr_fine_depth=None).stage_lrs("fine") == [1e-5, 1e-5]  # None: the PoseNet's lr
    assert all(s.exports == ("depth", "pose") for s in STAGE_SPECS.values())
    with pytest.raises(ValueError, match="unknown stage 'bogus'"):
        stage_spec("bogus")


def _stage_name_checks(path: Path) -> list[str]:
    """Comparisons of anything with a stage name (``x == "fine"``, ``"coarse" in ...``)."""
    names = set(STAGE_SPECS)
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Compare):
            parts = [node.left, *node.comparators]
            if any(isinstance(p, ast.Constant) and p.value in names for p in parts):
                out.append(f"{path.name}:{node.lineno}")
    return out


def test_no_stage_name_checks_outside_the_table():
    found = [
        c for f in sorted(TRAINING.glob("*.py")) if f.name != "stage_specs.py" for c in _stage_name_checks(f)
    ]
    assert not found, found


def test_the_scan_finds_a_stage_name_check(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text('if stage == "fine" or "coarse" in done:\n    pass\n')
    assert len(_stage_name_checks(probe)) == 2
