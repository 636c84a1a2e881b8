"""The code dependencies of each ``dvc.yaml`` stage: exactly the project files its command imports.

A stage's module is the one that defines the ``ckmtool`` sub-command of its ``cmd`` (``stages.cli``);
a static scan of its ``import`` statements (function-level and type-checking imports included)
follows every ``ckmtool``/``stages`` module from it, with the packages whose ``__init__`` runs on
the way. ``dvc.yaml`` lists exactly those files (no folders), so editing a module marks out of date
only the stages that can run it; ``tests/test_dvc.py`` checks the lists against this scan::

    python tools/dvc_deps.py           # print the stages whose code deps differ
    python tools/dvc_deps.py --write   # rewrite the code deps in dvc.yaml (comments and order kept)
"""

from __future__ import annotations

import argparse
import ast
import re
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ckmtool", "stages")


def module_file(name: str) -> Path | None:
    path = ROOT.joinpath(*name.split("."))
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    return None


def _imported_names(name: str):
    path = module_file(name)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module
            yield base
            yield from (f"{base}.{a.name}" for a in node.names)  # the names may be sub-modules


def module_closure(start: str) -> set[str]:
    """Files (relative to the project) of every project module ``start`` imports, directly or not,
    with the packages whose ``__init__`` runs on the way."""
    seen, todo = set(), [start]
    while todo:
        name = todo.pop()
        if name in seen or name.split(".")[0] not in PACKAGES or module_file(name) is None:
            continue
        seen.add(name)
        parts = name.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))
        todo.extend(_imported_names(name))
    return {module_file(n).relative_to(ROOT).as_posix() for n in seen}


def command_modules() -> dict[str, str]:
    """``{ckmtool sub-command: module that defines it}``, from the CLI itself."""
    sys.path.insert(0, str(ROOT))
    from stages.cli import app

    return {info.name: info.callback.__module__ for info in app.registered_commands}


def stage_module(cmd: str, commands: dict[str, str] | None = None) -> str:
    """The module that defines the ``ckmtool`` sub-command of ``cmd``."""
    words = shlex.split(cmd)
    if words[0] != "ckmtool":
        raise SystemExit(f"cmd must call ckmtool: {cmd}")
    return (commands or command_modules())[words[1]]


def stage_code_deps(cmd: str, commands: dict[str, str] | None = None) -> list[str]:
    """The sorted code files of the stage whose command is ``cmd``."""
    return sorted(module_closure(stage_module(cmd, commands)))


def is_code_dep(path: str) -> bool:
    return path.split("/")[0] in PACKAGES


def rewrite(text: str, commands: dict[str, str]) -> tuple[str, list[str]]:
    """``dvc.yaml`` text with each stage's code deps replaced by its closure; the changed stages."""
    lines = text.splitlines(keepends=True)
    out, changed, cmd, stage = [], [], None, None
    i = 0
    while i < len(lines):
        line = lines[i]
        if m := re.match(r"^  ([A-Za-z0-9_-]+):\s*(#.*)?$", line):
            stage, cmd = m.group(1), None
        if m := re.match(r"^\s+cmd:\s*(.+?)\s*$", line):
            cmd = m.group(1)
            if cmd in (">-", ">", "|", "|-") and i + 1 < len(lines):  # a folded command: its first line
                cmd = lines[i + 1].strip()
        if re.match(r"^\s+deps:\s*$", line) and cmd is not None:
            out.append(line)
            i += 1
            kept, code, indent = [], [], None
            while i < len(lines) and (m := re.match(r"^(\s+)- (\S+)\s*(#.*)?$", lines[i])):
                indent = m.group(1)
                if is_code_dep(m.group(2)):
                    code.append(m.group(2))
                else:
                    kept.append(lines[i])  # artifact deps as they are, comments included
                i += 1
            want = stage_code_deps(cmd, commands)
            if sorted(code) != want:
                changed.append(stage)
            out.extend(kept + [f"{indent}- {d}\n" for d in want])
            continue
        out.append(line)
        i += 1
    return "".join(out), changed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="rewrite dvc.yaml")
    args = ap.parse_args()
    path = ROOT / "dvc.yaml"
    text, changed = rewrite(path.read_text(), command_modules())
    if args.write and changed:
        path.write_text(text)
    print(("rewrote: " if args.write else "differ: ") + (", ".join(changed) or "none"))


if __name__ == "__main__":
    main()
