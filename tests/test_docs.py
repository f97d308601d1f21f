"""The docs run: every ```bash and ```python block of README.md and docs/*.md.

Fast (every file, whatever pages exist): fences name their language, markers are well formed, every
``selfodom-*`` command of every bash block names real subcommands, flags and config keys, every Python
block compiles and its imports and keyword arguments exist, yaml/json blocks parse, and the README starts
with its two commands (the second is the test command that .ci/run runs).

Slow: the runnable blocks are executed, in document order per file, in a scratch folder that looks like
the repository (its tracked top-level entries linked in). README.md runs from an empty one; every
docs/*.md runs in a copy of the folder that the README's first command leaves (``data/synth`` and
``shards/`` at the demo's size), which is where its commands are meant to be typed. ``pip`` and
``apt-get`` are not run (the checkout under test is installed already; their arguments are checked).
``<!-- docs: output -->`` text blocks are compared with the output of the block before them.
Conventions: tests/doc_blocks.py.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from doc_blocks import (
    NOT_RUN,
    OUTPUT,
    REPO,
    Block,
    check_data,
    check_python,
    check_shell,
    doc_files,
    missing_output,
    parse_blocks,
    shell_commands,
)

FILES = doc_files()
BLOCK_TIMEOUT_S = 1800  # one block; the quickstart's longest (training) takes minutes on busy cores


def _rel(p: Path) -> str:
    return str(p.relative_to(REPO))


def test_fences_and_markers_follow_the_convention():
    errors = [e for f in FILES for e in parse_blocks(f)[1]]
    for f in FILES:
        blocks, _ = parse_blocks(f)
        for k, b in enumerate(blocks):
            if b.marker == OUTPUT and not any(p.runs for p in blocks[:k]):
                errors.append(f"{b.where}: `<!-- docs: output -->` with no runnable block before it")
    assert not errors, "\n".join(errors)


@pytest.mark.parametrize("path", FILES, ids=_rel)
def test_commands_and_snippets_match_the_code(path):
    blocks, _ = parse_blocks(path)
    problems: list[str] = []
    for b in blocks:
        if b.lang == "bash":
            problems += check_shell(b)
        elif b.lang == "python":
            problems += check_python(b)
        else:
            problems += check_data(b)
    assert not problems, "\n".join(problems)


def test_readme_starts_with_the_install_and_the_test_command():
    blocks, _ = parse_blocks(REPO / "README.md")
    first, second = blocks[0], blocks[1]
    assert first.lang == second.lang == "bash"
    assert len(first.text.strip().splitlines()) == 1 and len(second.text.strip().splitlines()) == 1
    main = first.text.strip()
    assert main.startswith("pip install torch==") and "pip install -e . " in main, main
    assert "[dev]" not in main, "the first command installs only what the main job needs"
    assert first.marker is None, "the first command runs in the docs test (its pip part is checked only)"
    assert second.marker == NOT_RUN and "[dev]" in second.text
    test_cmd = second.text.strip().split("&&")[-1].strip()
    assert test_cmd == "python3 -m pytest -q"
    ci = [ln.strip() for ln in (REPO / ".ci" / "run").read_text().splitlines()]
    assert test_cmd in ci, ".ci/run must run the README's test command, exactly (one line of its own)"


def test_blocks_left_to_the_quickstart_are_what_it_runs():
    """A block marked not-run because "docs/quickstart.md runs these commands" (the README's pipeline, the
    demo of docs/training.md): every one of its commands is one that the quickstart runs."""
    from doc_blocks import strip_wrappers

    left = [
        b
        for f in FILES
        for b in parse_blocks(f)[0]
        if b.marker == NOT_RUN and "docs/quickstart.md runs" in (b.reason or "")
    ]
    assert any(b.path.name == "README.md" for b in left), "README.md: the pipeline block the quickstart runs"
    quick = {
        tuple(strip_wrappers(w))
        for b in parse_blocks(REPO / "docs" / "quickstart.md")[0]
        if b.runs and b.lang == "bash"
        for w in shell_commands(b.text)
    }
    missing = [
        f"{b.where}: {' '.join(w)}"
        for b in left
        for w in shell_commands(b.text)
        if tuple(strip_wrappers(w)) not in quick
    ]
    assert not missing, "commands that docs/quickstart.md does not run:\n" + "\n".join(missing)


def test_readme_lists_every_page_of_docs():
    readme = (REPO / "README.md").read_text()
    missing = [p.name for p in sorted((REPO / "docs").glob("*.md")) if f"docs/{p.name}" not in readme]
    assert not missing, f"README.md's Documentation list lacks {missing}"


def test_pip_lines_name_real_extras():
    import tomllib

    extras = set(tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"])
    bad = []
    for f in FILES:
        for b in parse_blocks(f)[0]:
            if b.lang != "bash":
                continue
            for words in shell_commands(b.text):
                if words[:2] != ["pip", "install"] and words[:4] != ["python3", "-m", "pip", "install"]:
                    continue
                for w in words:
                    if w.startswith(".[") and w.endswith("]"):
                        bad += [f"{b.where}: no extra {x!r}" for x in w[2:-1].split(",") if x not in extras]
    assert not bad, "\n".join(bad)


# ------------------------------------------------------------------------------------------- running
PRELUDE = """set -euo pipefail
pip() { echo "[docs test] not run here: pip $*"; }
apt-get() { echo "[docs test] not run here: apt-get $*"; }
"""


def _tracked_top_level() -> list[str]:
    try:
        out = subprocess.run(
            ["git", "-C", str(REPO), "ls-files"], capture_output=True, text=True, check=True
        ).stdout
        names = sorted({ln.split("/", 1)[0] for ln in out.splitlines() if ln})
    except (OSError, subprocess.CalledProcessError):
        names = sorted(p.name for p in REPO.iterdir() if not p.name.startswith("."))
    return [n for n in names if (REPO / n).exists()]


def _scratch(path: Path) -> Path:
    """An empty folder that looks like the repository (its tracked top-level entries linked in)."""
    path.mkdir(parents=True, exist_ok=True)
    for name in _tracked_top_level():
        if not (path / name).exists():
            (path / name).symlink_to(REPO / name)
    return path


def _env(tmp: Path) -> dict[str, str]:
    env = dict(os.environ)
    bindir = str(Path(sys.executable).parent)
    env.update(
        PATH=bindir + os.pathsep + env.get("PATH", ""),
        PYTHONPATH=str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else ""),
        MPLBACKEND="Agg",
        TORCH_HOME=str(tmp / "torch_home"),  # an empty hub cache: nothing cached, nothing downloaded
        COLUMNS="160",
        NO_COLOR="1",
        PYTHONUNBUFFERED="1",
    )
    return env


def _run_block(b: Block, cwd: Path, env: dict[str, str], k: int) -> str:
    if b.lang == "bash":
        argv = ["bash", "-c", PRELUDE + b.text]
    else:
        script = cwd / f".docs_block_{k}.py"
        script.write_text(b.text)
        argv = [sys.executable, str(script)]
    t0 = time.perf_counter()
    try:
        # one stream, in the order the reader sees it on a terminal (stderr lines between stdout lines)
        p = subprocess.run(
            argv,
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            timeout=BLOCK_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"{b.where}: still running after {BLOCK_TIMEOUT_S} s\n{e.stdout}")
    out = p.stdout
    print(f"docs test: {b.where} ran in {time.perf_counter() - t0:.1f} s (load {os.getloadavg()[0]:.1f})")
    if p.returncode != 0:
        pytest.fail(
            f"{b.where}: exit {p.returncode}\n--- block ---\n{b.text}--- output (tail) ---\n{out[-6000:]}"
        )
    return out


def _run_doc(blocks: list[Block], cwd: Path, env: dict[str, str], last_output: str = "") -> str:
    """Run the runnable blocks in order, checking every output block against the output before it."""
    for k, b in enumerate(blocks):
        if b.runs:
            last_output = _run_block(b, cwd, env, k)
        elif b.marker == OUTPUT:
            missing = missing_output(b.text, last_output)
            assert not missing, (
                f"{b.where}: expected output not found (in this order):\n"
                + "\n".join(missing)
                + f"\n--- got (tail) ---\n{last_output[-6000:]}"
            )
    return last_output


def _split_readme() -> tuple[list[Block], list[Block]]:
    """README blocks up to and including its first runnable one (the main job), and the rest."""
    blocks = parse_blocks(REPO / "README.md")[0]
    first = next(k for k, b in enumerate(blocks) if b.runs)
    return blocks[: first + 1], blocks[first + 1 :]


@pytest.fixture(scope="session")
def readme_state(tmp_path_factory) -> tuple[Path, str]:
    """The folder that the README's first command leaves (run here at the size it states) and its output."""
    tmp = tmp_path_factory.mktemp("docs_readme_state")
    cwd = _scratch(tmp / "repo")
    head, _ = _split_readme()
    out = _run_doc(head, cwd, _env(tmp))
    return cwd, out


def _copy_state(state: Path, dst: Path) -> Path:
    shutil.copytree(state, dst, symlinks=True)
    return dst


RUNNABLE = [f for f in FILES if any(b.runs for b in parse_blocks(f)[0])]


@pytest.mark.slow
@pytest.mark.parametrize("path", RUNNABLE, ids=_rel)
def test_doc_runs(path, readme_state, tmp_path):
    state, head_output = readme_state
    cwd = _copy_state(state, tmp_path / "repo")
    env = _env(tmp_path)
    if path.name == "README.md" and path.parent == REPO:
        _, rest = _split_readme()
        _run_doc(rest, cwd, env, head_output)
    else:
        _run_doc(parse_blocks(path)[0], cwd, env)
