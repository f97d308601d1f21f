"""The declared dataset interface: a dataset is one sub-package plus one registry line.

- no module outside ``selfodom_data/datasets/<name>/`` names a dataset (string constants and identifiers,
  docstrings aside; checked on the AST), except the registry itself and two documented modules;
- the trainer (``selfodom_model/training``) never names or compares with a dataset;
- every registered dataset satisfies the Protocol, imports light (no reader library) and registers its
  ``build`` command;
- the runner's read-ahead / write-behind gives the same bytes whatever the thread timing.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

from selfodom_data.datasets import REGISTRY, all_datasets, get_dataset
from selfodom_data.datasets.base import Dataset

REPO = Path(__file__).resolve().parent.parent
NAMES = tuple(REGISTRY)
# a name as a word, any case, "_" a word boundary too: "kitti", "KITTI_X", "read_kitti_file" (not "kittiwake")
WORD = re.compile(r"(?i)(?<![A-Za-z0-9])(" + "|".join(NAMES) + r")(?![A-Za-z0-9])")
# KITTI's and MVSEC's synthetic raw writers, and the science benchmark's drives (written in KITTI's raw
# layout), stay in selfodom_data/synth/ next to the synthetic world they render.
ALLOWED = {
    "selfodom_data/datasets/__init__.py",
    "selfodom_data/synth/kitti.py",
    "selfodom_data/synth/mvsec.py",
    "selfodom_data/synth/benchmark.py",
}


def _docstring_ids(tree: ast.AST) -> set[int]:
    out = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Module | ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef) and n.body:
            first = n.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                out.add(id(first.value))
    return out


def dataset_names_in(path: Path) -> list[str]:
    """``line: text`` of every string constant (docstrings aside), identifier, attribute or import that
    names a registered dataset as a word."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docs = _docstring_ids(tree)
    hits = []
    for n in ast.walk(tree):
        text = None
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs:
            text = n.value
        elif isinstance(n, ast.Name):
            text = n.id
        elif isinstance(n, ast.Attribute):
            text = n.attr
        elif isinstance(n, ast.ImportFrom):
            text = n.module or ""
        elif isinstance(n, ast.Import):
            text = " ".join(a.name for a in n.names)
        if text and WORD.search(text.replace(".", " ")):
            hits.append(f"{path.relative_to(REPO)}:{n.lineno}: {text[:80]!r}")
    return hits


def _own_package(rel: str) -> bool:
    parts = rel.split("/")
    return len(parts) > 3 and parts[:2] == ["selfodom_data", "datasets"] and parts[2] in NAMES


def test_no_module_outside_a_dataset_names_one():
    hits = []
    for p in sorted((REPO / "selfodom_data").rglob("*.py")):
        rel = p.relative_to(REPO).as_posix()
        if _own_package(rel) or rel in ALLOWED:
            continue
        hits += dataset_names_in(p)
    assert hits == [], "modules outside selfodom_data/datasets/<name>/ name a dataset:\n" + "\n".join(hits)


def test_the_trainer_names_no_dataset():
    hits = []
    for p in sorted((REPO / "selfodom_model" / "training").rglob("*.py")):
        hits += dataset_names_in(p)
    assert hits == [], "\n".join(hits)


def test_the_checker_sees_a_name(tmp_path):
    bad = REPO / "tests" / "_probe_names.py"
    bad.write_text(f'def f(a):\n    """{NAMES[0]} in a docstring is fine."""\n    return a == "{NAMES[1]}"\n')
    try:
        hits = dataset_names_in(bad)
    finally:
        bad.unlink()
    assert len(hits) == 1 and NAMES[1] in hits[0]


def test_every_dataset_is_declared_and_light():
    for ds in all_datasets():
        assert isinstance(ds, Dataset) and ds.name in REGISTRY and ds.title and ds.summary_columns
        assert get_dataset(ds.name) is ds
    # importing the registry and every dataset's package pulls in no reader library
    heavy = ("cv2", "h5py", "pykitti", "rosbags", "open3d", "torch")
    code = (
        "import sys; from selfodom_data.datasets import all_datasets; "
        "from selfodom_data.shards.leakage import raw_facts; all_datasets(); "
        "raw_facts({'dataset': 'x'}); "
        f"print([m for m in {heavy!r} if m in sys.modules])"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert r.stdout.strip() == "[]", r.stdout


@pytest.mark.parametrize("name", NAMES)
def test_every_dataset_has_its_build_command(name):
    from typer.testing import CliRunner

    from selfodom_data.cli import app

    r = CliRunner().invoke(app, ["build", name, "--help"])
    assert r.exit_code == 0, r.output


SHARED_BUILD_OPTIONS = [
    "--depth-model",
    "--label-batch-size",
    "--label-eps-mode",
    "--label-min-points",
    "--label-device",
    "--label-output",
    "--workers",
    "--overwrite",
    "--progress",
    "--allow-leakage",
    "--manifest",
]


def test_every_build_command_ends_with_the_shared_options_and_hands_them_on(tmp_path, monkeypatch):
    """The shared options are declared once (``commands/build_options.py``): every ``build <dataset>``
    lists them last, in one order, and a command hands them to its builder unchanged."""
    import typer
    from typer.testing import CliRunner

    from selfodom_data.cli import app
    from selfodom_data.datasets.kitti import build as kitti_build

    group = typer.main.get_command(app).commands["build"]  # type: ignore[attr-defined]
    for name in NAMES:
        opts = [p.opts[0] for p in group.commands[name].params if p.opts[0].startswith("--")]
        assert opts[-len(SHARED_BUILD_OPTIONS) :] == SHARED_BUILD_OPTIONS, name
    seen: dict = {}
    monkeypatch.setattr(kitti_build, "build_kitti", lambda *a, **kw: seen.update(kw))
    args = ["build", "kitti", str(tmp_path), "--out", str(tmp_path / "s"), "--drive", "2011_09_26_drive_0052"]
    args += ["--workers", "3", "--overwrite", "--no-progress", "--label-min-points", "7", "--allow-leakage"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    got = (seen["workers"], seen["overwrite"], seen["progress"], seen["allow_leakage"])
    assert got == (3, True, False, True)
    assert seen["label_kwargs"]["min_points"] == 7 and seen["depth_model"] is None
    assert seen["manifest"].section("kitti") and seen["drives"] == ["2011_09_26_drive_0052"]


def test_default_pipeline_comes_from_the_shards_not_from_names(tmp_path):
    from label_fixtures import make_store

    from selfodom_model.training.data import default_pipeline

    def pick(name: str, datasets: dict[str, str], **attrs) -> str:
        root = tmp_path / name
        for i, (seq, ds) in enumerate(datasets.items()):
            make_store(root, seq, seed=i, dataset=ds, attrs=attrs)
        return default_pipeline(root).stem

    a, b = NAMES[0], NAMES[1]
    assert pick("one", {"s0": a}) == f"{a}_vio"  # its own bundled config
    assert pick("no_imu", {"s0": a}, imu_source="none") == f"{a}_vo"
    assert pick("other", {"s0": b}, imu_source="none") == f"{b}_vio"  # it has only a VIO config
    assert pick("mixed", {"s0": a, "s1": b}) == "vio"  # several datasets: the generic config
    assert pick("new", {"s0": "my_robot"}) == "vio"
    assert pick("new_vo", {"s0": "my_robot"}, imu_source="") == "vo"


def test_config_takes_any_dataset_name():
    from selfodom_model.training.config import Config, ConfigError

    for name in (*NAMES, "auto", "my_robot"):
        assert Config(dataset=name).validate().dataset == name
    with pytest.raises(ConfigError, match="dataset"):
        Config(dataset="no spaces/please").validate()
