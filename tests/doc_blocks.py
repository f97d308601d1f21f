"""The fenced blocks of README.md and docs/*.md, and the static checks of the docs test (test_docs.py).

Conventions (README.md, "Docs that run"):

- Every fence names its language. ```bash and ```python blocks are run by the docs test, in document
  order per file, in a scratch folder; ```text is what the reader sees (output, layouts), not run;
  yaml/json blocks must parse.
- ``<!-- docs: not-run (reason) -->`` on the line just before a fence: the block is not run (full
  datasets, a GPU, the network, the test suite itself); its ``selfodom-*`` commands are checked instead
  (subcommands, flags, ``selfodom-train`` ``key=value`` overrides) and its Python compiles, its imports
  resolve and the keyword arguments of the calls into them exist.
- ``<!-- docs: output -->`` on the line just before a ```text fence: the expected output of the last
  runnable block before it. Its lines must appear in that order in the output; ``...`` stands for any
  text within a line.

Every bash block is checked statically as well, run or not, so the fast lane catches a renamed flag.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import re
import shlex
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
SHELL_LANGS = {"sh", "shell", "console", "zsh", "bash-session", "shell-session"}
NOT_RUN = "not-run"
OUTPUT = "output"
_FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>```+|~~~+)\s*(?P<lang>[^\s`]*)")
_MARKER = re.compile(r"^\s*<!--\s*docs:\s*(?P<body>.*?)\s*-->\s*$")
MARKER_PLACE = "a docs marker must stand on the line just before a fence"
_MARKER_BODY = re.compile(r"^(?P<kind>not-run|output)(?:\s*\((?P<reason>.*)\))?$")


def doc_files() -> list[Path]:
    """README.md and every docs/*.md there is (whatever other pages are added)."""
    return [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


@dataclass
class Block:
    path: Path
    line: int  # 1-based line of the opening fence
    lang: str
    text: str
    marker: str | None = None  # "not-run" | "output" | None
    reason: str | None = None

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(REPO)}:{self.line}"

    @property
    def runs(self) -> bool:
        return self.lang in ("bash", "python") and self.marker != NOT_RUN


def parse_blocks(path: Path) -> tuple[list[Block], list[str]]:
    """The fenced blocks of a Markdown file and the convention errors (untagged fences, bad markers)."""
    lines = path.read_text().split("\n")
    blocks: list[Block] = []
    errors: list[str] = []
    rel = path.relative_to(REPO)
    i = 0
    marker_line: int | None = None
    marker: tuple[str, str | None] | None = None
    while i < len(lines):
        m = _MARKER.match(lines[i])
        if m:
            body = _MARKER_BODY.match(m.group("body"))
            if body is None:
                errors.append(f"{rel}:{i + 1}: unknown docs marker {lines[i].strip()!r}")
            elif body.group("kind") == NOT_RUN and not (body.group("reason") or "").strip():
                errors.append(f"{rel}:{i + 1}: `<!-- docs: not-run (reason) -->` needs its reason")
            else:
                marker, marker_line = (body.group("kind"), body.group("reason")), i
            i += 1
            continue
        f = _FENCE.match(lines[i])
        if not f:
            if marker is not None and marker_line is not None and i == marker_line + 1:
                errors.append(f"{rel}:{marker_line + 1}: {MARKER_PLACE}")
                marker = None
            i += 1
            continue
        indent, fence, lang = f.group("indent"), f.group("fence"), f.group("lang").lower()
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            j += 1
        if j >= len(lines):
            errors.append(f"{rel}:{i + 1}: fence never closed")
            break
        body_lines = [ln[len(indent) :] if ln.startswith(indent) else ln.lstrip() for ln in lines[i + 1 : j]]
        has_marker = marker is not None and marker_line == i - 1
        b = Block(
            path,
            i + 1,
            lang,
            "\n".join(body_lines) + "\n",
            marker[0] if has_marker and marker else None,
            marker[1] if has_marker and marker else None,
        )
        if marker is not None and not has_marker:
            errors.append(f"{rel}:{(marker_line or 0) + 1}: {MARKER_PLACE}")
        marker = None
        if not lang:
            errors.append(
                f"{b.where}: fence without a language: ```bash / ```python are run (or marked "
                "`<!-- docs: not-run (reason) -->`), ```text is shown only"
            )
        elif lang in SHELL_LANGS:
            errors.append(f"{b.where}: ```{lang} is neither run nor checked: write ```bash")
        if b.marker == OUTPUT and lang != "text":
            errors.append(f"{b.where}: `<!-- docs: output -->` belongs before a ```text block")
        if b.marker == NOT_RUN and lang not in ("bash", "python"):
            errors.append(f"{b.where}: only ```bash and ```python blocks are run; drop the not-run marker")
        blocks.append(b)
        i = j + 1
    return blocks, errors


# ------------------------------------------------------------------------------------------- shell
_HEREDOC = re.compile(r"<<-?\s*(['\"]?)(\w+)\1")
WRAPPERS = {"nice", "time", "timeout", "env", "command", "exec", "nohup"}


def shell_commands(text: str) -> Iterator[list[str]]:
    """The simple commands of a bash block (continuations joined, comments and heredoc bodies dropped,
    split at ``&&``, ``||``, ``|``, ``;``), each as its words."""
    lines = text.split("\n")
    logical: list[str] = []
    cur = ""
    heredoc: str | None = None
    for ln in lines:
        if heredoc is not None:
            if ln.strip() == heredoc:
                heredoc = None
            continue
        if ln.rstrip().endswith("\\"):
            cur += ln.rstrip()[:-1] + " "
            continue
        cur += ln
        h = _HEREDOC.search(cur)
        if h:
            heredoc = h.group(2)
            cur = cur[: h.start()]
        logical.append(cur)
        cur = ""
    if cur:
        logical.append(cur)
    for ln in logical:
        try:
            words = shlex.split(ln, comments=True)
        except ValueError:
            words = ln.split()
        cmd: list[str] = []
        for w in words:
            if w in ("&&", "||", "|", ";", "&"):
                if cmd:
                    yield cmd
                cmd = []
            else:
                cmd.append(w)
        if cmd:
            yield cmd


def strip_wrappers(words: list[str]) -> list[str]:
    """``FOO=1 nice -n 10 timeout 60 selfodom-data ...`` -> ``selfodom-data ...``; ``python3 -m
    selfodom_model.train_cli`` and ``torchrun ... -m selfodom_model.train_cli`` -> ``selfodom-train``."""
    w = list(words)
    while w:
        if re.match(r"^[A-Za-z_][A-Za-z0-9_]*=", w[0]):
            w = w[1:]
        elif w[0] in WRAPPERS:
            w = w[1:]
            while w and (w[0].startswith("-") or re.match(r"^\d+(\.\d+)?[smh]?$", w[0])):
                w = w[1:]  # the wrapper's options and numbers (nice -n 10, timeout 60)
        else:
            break
    if w and (w[0] in ("torchrun",) or re.match(r"^python(3(\.\d+)?)?$", w[0])) and "-m" in w:
        mod = w[w.index("-m") + 1] if w.index("-m") + 1 < len(w) else ""
        if mod in MODULE_PROGRAMS:
            return [MODULE_PROGRAMS[mod], *w[w.index("-m") + 2 :]]
    return w


MODULE_PROGRAMS = {
    "selfodom_model.train_cli": "selfodom-train",
    "selfodom_model.eval_cli": "selfodom-eval",
    "selfodom_data.cli": "selfodom-data",
}
PROGRAMS = {
    "selfodom-data": "selfodom_data.cli",
    "selfodom-train": "selfodom_model.train_cli",
    "selfodom-eval": "selfodom_model.eval_cli",
}


def click_command(program: str) -> Any:
    """The click command object of a console script (``typer.main.get_command`` of its app)."""
    import typer.main

    return typer.main.get_command(importlib.import_module(PROGRAMS[program]).app)


def _options(cmd: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"--help": None}
    for p in cmd.params:
        if type(p).__name__.endswith("Argument"):
            continue
        for o in [*p.opts, *p.secondary_opts]:
            out[o] = p
    return out


def _takes_value(p: Any) -> bool:
    return p is not None and not getattr(p, "is_flag", False) and not getattr(p, "count", False)


def config_keys() -> set[str]:
    import dataclasses

    from selfodom_model.training import Config

    return {f.name for f in dataclasses.fields(Config)}


def check_command(words: list[str]) -> list[str]:
    """Problems of one ``selfodom-*`` command line (empty when it names real subcommands and flags)."""
    w = strip_wrappers(words)
    if not w or w[0] not in PROGRAMS:
        return []
    prog = w[0]
    cmd = click_command(prog)
    name = prog
    rest = w[1:]
    problems: list[str] = []
    while hasattr(cmd, "commands"):
        opts = _options(cmd)
        while rest and rest[0].startswith("-") and rest[0].split("=")[0] in opts:
            rest = rest[1:]
        if not rest or rest[0] in ("--help", "-h"):
            return problems
        sub = rest[0].strip("[]")
        if sub not in cmd.commands:
            return [f"`{name}` has no command {sub!r} (has {', '.join(sorted(cmd.commands))})"]
        cmd, name, rest = cmd.commands[sub], f"{name} {sub}", rest[1:]
    opts = _options(cmd)
    keys = config_keys() if prog == "selfodom-train" else None
    i = 0
    while i < len(rest):
        tok = rest[i].strip("[]()")
        i += 1
        if tok.startswith("-") and tok not in ("-", "--") and not re.match(r"^-\d", tok):
            flag = tok.split("=", 1)[0]
            bad = [f for f in flag.split("/") if f not in opts]  # --eigen-crop/--no-eigen-crop
            if bad:
                problems += [f"`{name}` has no option {f} (has {', '.join(sorted(opts))})" for f in bad]
                continue
            if "/" in flag:
                continue
            value_next = i < len(rest) and not rest[i].lstrip("[").startswith("-")
            if "=" not in tok and _takes_value(opts[flag]) and value_next:
                i += 1  # the option's value
            continue
        m = re.match(r"^([a-z_][a-z0-9_]*)=", tok)
        if keys is not None and m and m.group(1) not in keys:
            problems.append(f"`{name}`: {m.group(1)!r} is not a config key (selfodom_model.training.Config)")
    return problems


def check_shell(block: Block) -> list[str]:
    return [f"{block.where}: {p}" for words in shell_commands(block.text) for p in check_command(words)]


# ------------------------------------------------------------------------------------------ python
def check_python(block: Block) -> list[str]:
    """The block compiles; every import resolves (module and names); attributes of imported modules and
    keyword arguments of calls into imported callables exist."""
    try:
        tree = ast.parse(block.text, filename=block.where)
    except SyntaxError as e:
        return [f"{block.where}: does not compile: {e}"]
    problems: list[str] = []
    bound: dict[str, Any] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                try:
                    mod = importlib.import_module(a.name)
                except Exception as e:  # noqa: BLE001
                    problems.append(f"{block.where}: import {a.name}: {type(e).__name__}: {e}")
                    continue
                if a.asname:
                    bound[a.asname] = mod
                else:
                    bound[a.name.split(".")[0]] = importlib.import_module(a.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            try:
                mod = importlib.import_module(node.module)
            except Exception as e:  # noqa: BLE001
                problems.append(f"{block.where}: from {node.module} import ...: {type(e).__name__}: {e}")
                continue
            for a in node.names:
                if a.name == "*":
                    continue
                if hasattr(mod, a.name):
                    bound[a.asname or a.name] = getattr(mod, a.name)
                    continue
                try:
                    bound[a.asname or a.name] = importlib.import_module(f"{node.module}.{a.name}")
                except ImportError:
                    problems.append(f"{block.where}: cannot import {a.name!r} from {node.module}")
    assigns = [n for n in ast.walk(tree) if isinstance(n, ast.Assign)]
    assigned = {t.id for n in assigns for t in n.targets if isinstance(t, ast.Name)}
    for name in assigned:
        bound.pop(name, None)  # rebound in the block: no longer the imported object

    def resolve(expr: ast.expr) -> tuple[bool, Any]:
        if isinstance(expr, ast.Name) and expr.id in bound:
            return True, bound[expr.id]
        if isinstance(expr, ast.Attribute):
            ok, base = resolve(expr.value)
            if ok and inspect.ismodule(base):
                if not hasattr(base, expr.attr):
                    try:
                        return True, importlib.import_module(f"{base.__name__}.{expr.attr}")
                    except ImportError:
                        problems.append(f"{block.where}:{expr.lineno}: {base.__name__} has no {expr.attr!r}")
                        return False, None
                return True, getattr(base, expr.attr)
        return False, None

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            resolve(node)
        if not isinstance(node, ast.Call):
            continue
        ok, fn = resolve(node.func)
        if not ok or not callable(fn) or not str(getattr(fn, "__module__", "")).startswith("selfodom"):
            continue
        try:
            sig = inspect.signature(fn)
        except (TypeError, ValueError):
            continue
        params = sig.parameters.values()
        if any(p.kind is p.VAR_KEYWORD for p in params):
            continue
        names = {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        for kw in node.keywords:
            if kw.arg is not None and kw.arg not in names:
                problems.append(
                    f"{block.where}:{node.lineno}: {fn.__qualname__}() takes no argument {kw.arg!r} "
                    f"(has {', '.join(sorted(names))})"
                )
    return problems


def check_data(block: Block) -> list[str]:
    """yaml and json blocks parse."""
    if block.lang in ("yaml", "yml"):
        import yaml

        try:
            yaml.safe_load(block.text)
        except yaml.YAMLError as e:
            return [f"{block.where}: not YAML: {str(e).splitlines()[0]}"]
    if block.lang == "json":
        import json

        try:
            json.loads(block.text)
        except ValueError as e:
            return [f"{block.where}: not JSON: {e}"]
    return []


# ------------------------------------------------------------------------------------------ output
_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def output_lines(text: str) -> list[str]:
    """Output as the reader sees it: colour codes dropped, progress-bar redraws (\\r) as lines."""
    return [ln.rstrip() for ln in _ANSI.sub("", text).replace("\r", "\n").split("\n")]


def missing_output(expected: str, output: str) -> list[str]:
    """Lines of ``expected`` that do not appear, in order, in ``output`` (``...`` = any text)."""
    got = output_lines(output)
    pos = 0
    missing: list[str] = []
    for line in expected.split("\n"):
        if not line.strip() or line.strip() == "...":
            continue
        rx = re.compile(".*?".join(r"\s+".join(map(re.escape, p.split())) for p in line.split("...")))
        for k in range(pos, len(got)):
            if rx.search(got[k]):
                pos = k + 1
                break
        else:
            missing.append(line)
    return missing
