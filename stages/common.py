"""What every stage shares: options, parameter resolution (``--set``), progress bars, error reporting.

A stage is a typer signature and one call into :mod:`ckmtool.pipeline`; this module does the rest.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ckmtool.config import ConfigError, read_params_file, resolve
from ckmtool.errors import UserError
from ckmtool.pipeline.params_doc import section_keys

# ------------------------------------------------------------------------------------------ options
ParamsOpt = Annotated[
    Path,
    typer.Option("--params", help="Parameter file (YAML, sections base/<stage>/profiles).", dir_okay=False),
]
ProfileOpt = Annotated[
    str | None,
    typer.Option("--profile", help="Overlay a profile from params.yaml (e.g. 'small' for demo/CI)."),
]
OutOpt = Annotated[Path, typer.Option("--out", help="Artifacts root folder; the stage writes a sub-folder.")]
TruthOpt = Annotated[
    str | None,
    typer.Option(
        help="Who decides delivery: world (the world model) or ckm (the CKM at the true positions)."
    ),
]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Master seed (base.seed).")]


def set_help(*sections: str) -> str:
    """Help of ``--set``: the accepted keys of ``sections`` with the first line of their docstring."""
    keys = [f"{key} ({doc})" if doc else key for s in sections for key, doc in section_keys(s)]
    return (
        "Set any parameter, SECTION.KEY=VALUE (repeatable; VALUE is YAML, e.g. 0.5, true, [0, 5]); "
        "flags win over --set. Keys: " + "; ".join(keys)
    )


def SetOpt(*sections: str):  # noqa: N802  (a type factory, used like the Opt aliases)
    """The ``--set`` option of a stage that reads ``sections`` (``base`` and its own)."""
    return Annotated[list[str] | None, typer.Option("--set", help=set_help(*sections), metavar="KEY=VALUE")]


def parse_sets(items: list[str] | None, sections: tuple[str, ...]) -> dict:
    """``{"section.key": value}`` from ``--set`` items; unknown keys are a :class:`UserError`."""
    import yaml

    known = {key for s in sections for key, _ in section_keys(s)}
    out = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"--set {item!r}: write SECTION.KEY=VALUE")
        if key not in known:
            raise UserError(f"--set {key}: unknown key for this stage (see --help for the accepted keys)")
        try:
            out[key] = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError:
            raise UserError(f"--set {key}: cannot read value {text!r}") from None
    return out


def load_params(
    params_path: Path,
    section: str,
    *,
    profile: str | None,
    overrides: dict | None = None,
    sets: list[str] | None = None,
    set_sections: tuple[str, ...] | None = None,
):
    """Typed ``(base, stage)`` parameters of ``section`` from the parameter file.

    ``sets`` (``--set`` items, keys of ``set_sections``, default ``base`` and ``section``) are applied
    first, then ``overrides`` (the stage's flags: ``{"section.key": value or None}``).
    """
    raw = read_params_file(params_path)
    merged = parse_sets(sets, set_sections or ("base", section))
    merged.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return resolve(raw, section, profile=profile, overrides=merged)


def echo_written(written: dict | list, label: str | None = None) -> None:
    """The ``wrote <name>: <path>`` lines of a stage."""
    items = written.items() if isinstance(written, dict) else ((label, p) for p in written)
    for name, path in items:
        typer.echo(f"wrote {name}: {path}")


# ------------------------------------------------------------------------------------------ progress
@contextmanager
def progress_bar(description: str, total: int) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar; yields ``update(done, total)`` for the library's progress callbacks."""
    with progress_bars((description, total)) as (update,):
        yield update


@contextmanager
def progress_bars(*tasks: tuple[str, int]) -> Iterator[list[Callable[[int, int], None]]]:
    """Several bars in one rich display (one live display at a time); yields one ``update`` per task.

    This is the ``progress`` callable of :mod:`ckmtool.pipeline.support`.
    """
    disable = os.environ.get("CKMTOOL_NO_PROGRESS") == "1"
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, transient=False, disable=disable) as progress:
        updates = []
        for description, total in tasks:
            task = progress.add_task(description, total=total)

            def update(done: int, new_total: int | None = None, task=task, total=total) -> None:
                progress.update(task, completed=done, total=new_total or total)

            updates.append(update)
        yield updates


# ------------------------------------------------------------------------------------------ errors
EXPECTED_ERRORS: tuple[type[BaseException], ...] = (
    UserError,
    ConfigError,
    OSError,  # file system (FileNotFoundError included)
)
"""What becomes one ``error:`` line and exit code 2; anything else is a bug and keeps its traceback."""


INTERRUPTED = "interrupted; rerun the same command to resume"
"""The one line printed on Ctrl-C (exit code 130, as a shell reports SIGINT)."""


def _folders(root: Path | None) -> set[Path]:
    if root is None or not root.is_dir():
        return set()
    return {root, *(p for p in root.rglob("*") if p.is_dir())}


def _remove_new_empty_folders(root: Path | None, before: set[Path]) -> None:
    """Remove the folders a failed stage created and left empty (deepest first)."""
    for folder in sorted(_folders(root) - before, key=lambda p: len(p.parts), reverse=True):
        try:
            folder.rmdir()  # only succeeds when empty
        except OSError:
            pass
    if root is not None and root not in before and root.is_dir() and not any(root.iterdir()):
        root.rmdir()


def report_errors(func):
    """Turn expected failures (:data:`EXPECTED_ERRORS`) into one ``error: ...`` line on stderr, exit 2,
    and Ctrl-C into :data:`INTERRUPTED`, exit 130; either way the empty folders the stage created
    under its ``out`` folder are removed (no half-made output)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        out = kwargs.get("out")
        root = Path(out) if out is not None else None
        before = _folders(root) | ({root} if root is not None and root.exists() else set())
        try:
            return func(*args, **kwargs)
        except EXPECTED_ERRORS as exc:
            _remove_new_empty_folders(root, before)
            message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            typer.echo(f"error: {message}", err=True)
            raise typer.Exit(code=2) from None
        except KeyboardInterrupt:
            _remove_new_empty_folders(root, before)
            typer.echo(INTERRUPTED, err=True)
            raise typer.Exit(code=130) from None

    return wrapper


def set_threads(threads: int) -> None:
    """torch CPU threads of a stage (``--threads``, at least 1)."""
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise UserError(f"--threads must be an integer >= 1, got {threads!r}")
    import torch

    torch.set_num_threads(threads)
