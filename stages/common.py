"""What every stage shares: options, parameter resolution (``--set``), progress bars, error reporting.

A stage is a typer signature and one call into :mod:`ckmtool.pipeline`; this module does the rest,
the flags of its parameter keys included (:func:`stage`, :func:`key_options`): a key's flag is
declared once, in the ``FLAGS`` table of its section's module, and takes its help, type and
choices from the key's field (:func:`ckmtool.pipeline.params_doc.flags`).
"""

from __future__ import annotations

import functools
import inspect
import os
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer
import typer.core

from ckmtool.errors import UserError
from ckmtool.pipeline.params_doc import Flag, flags, key_lines, known_keys

# Only light modules at the top: every stage's --help imports this one (numpy, pandas, torch, the
# library's config and rich's progress bars are imported where they are used).

# ------------------------------------------------------------------------------------------ options
ParamsOpt = Annotated[
    Path,
    typer.Option("--params", help="Parameter file (YAML, sections base/<stage>/profiles).", dir_okay=False),
]
ProfileOpt = Annotated[
    str | None,
    typer.Option("--profile", help="Overlay a profile of the parameter file (e.g. 'small' for demo/CI)."),
]
OutOpt = Annotated[Path, typer.Option("--out", help="Artifacts root folder; the stage writes a sub-folder.")]


def set_help(*sections: str) -> str:
    """Help of ``--set``: short; the keys of ``sections`` are listed by ``--help-keys``."""
    return (
        f"Set any parameter of the sections {', '.join(sections)}: SECTION.KEY=VALUE (repeatable; VALUE "
        "is YAML, e.g. 0.5, true, [0, 5]); flags win over --set. The keys: --help-keys."
    )


def SetOpt(*sections: str):  # noqa: N802  (a type factory, used like the Opt aliases)
    """The ``--set`` option of a stage that reads ``sections`` (``base`` and its own)."""
    return Annotated[list[str] | None, typer.Option("--set", help=set_help(*sections), metavar="KEY=VALUE")]


def print_keys(ctx: typer.Context, value: bool) -> None:
    """``--help-keys``: the keys ``--set`` accepts (the command's :func:`stage` ``sections``), one a
    line with the first sentence of its docstring and its choices (:func:`key_lines`), then exit."""
    if not value or ctx.resilient_parsing:
        return
    for line in key_lines(getattr(ctx.command.callback, "sections", ())):
        typer.echo(line)
    raise typer.Exit()


HelpKeysOpt = Annotated[
    bool,
    typer.Option(
        "--help-keys",
        is_eager=True,
        callback=print_keys,
        help="List the keys --set accepts, one a line (what each is, its choices), and exit.",
    ),
]
"""The ``--help-keys`` flag of a stage with ``--set`` (the command never sees its value)."""


def parse_sets(items: list[str] | None, sections: tuple[str, ...]) -> dict:
    """``{"section.key": value}`` from ``--set`` items; unknown keys are a :class:`UserError`.

    Values are read by :func:`ckmtool.yamlio.load_text` (no aliases, no duplicate keys, bounded
    size and depth); messages quote at most a short prefix of what was given."""
    from ckmtool import yamlio

    known = known_keys(sections)
    out = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"--set {yamlio.short_repr(item)}: write SECTION.KEY=VALUE")
        if key not in known:
            shown = key if len(key) <= 80 else key[:77] + "..."
            raise UserError(
                f"--set {shown}: unknown key for this stage (--help-keys lists the accepted keys)"
            )
        try:
            out[key] = yamlio.load_text(text, f"--set {key}", lines=False) if text.strip() else ""
        except yamlio.YamlSyntaxError:
            raise UserError(f"--set {key}: cannot read value {yamlio.short_repr(text)}") from None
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
    from ckmtool.config import read_params_file, resolve

    raw = read_params_file(params_path)
    merged = parse_sets(sets, set_sections or ("base", section))
    merged.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return resolve(raw, section, profile=profile, overrides=merged)


def split_list(text: str | None, conv=str) -> list | None:
    """A comma-separated flag value as a list (None when the flag is not given)."""
    if text is None:
        return None
    try:
        return [conv(v.strip()) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"cannot parse list {text!r}") from None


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
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    disable = os.environ.get("CKMTOOL_NO_PROGRESS") == "1"
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    report = ProgressFile.from_env(tasks)
    with Progress(*columns, transient=False, disable=disable) as progress:
        updates = []
        for index, (description, total) in enumerate(tasks):
            task = progress.add_task(description, total=total)

            def update(done: int, new_total: int | None = None, task=task, total=total, index=index) -> None:
                # a count past the planned total raises the total: a bar never shows 42/40
                total = max(new_total or total, done)
                progress.update(task, completed=done, total=total)
                if report is not None:
                    report.update(index, done, total)

            updates.append(update)
        yield updates


PROGRESS_FILE_ENV = "CKMTOOL_PROGRESS_FILE"
"""When set, every progress display of a stage also writes its bars to this file as JSON
(``{"tasks": [{"description", "done", "total"}, ...]}``, replaced atomically at most once a second
and at each bar's end): how ``tools/reproduce.py`` follows the stages it runs side by side."""


class ProgressFile:
    """The bars of one progress display, mirrored to the file named by :data:`PROGRESS_FILE_ENV`."""

    def __init__(self, path: Path, tasks):
        self.path = path
        self.tasks = [{"description": d, "done": 0, "total": int(t)} for d, t in tasks]
        self._written = 0.0
        self._write()

    @classmethod
    def from_env(cls, tasks) -> ProgressFile | None:
        name = os.environ.get(PROGRESS_FILE_ENV)
        return cls(Path(name), tasks) if name else None

    def update(self, index: int, done: int, total: int) -> None:
        self.tasks[index].update(done=int(done), total=int(total))
        if done >= total or time.monotonic() - self._written >= 1.0:
            self._write()

    def _write(self) -> None:
        import json

        self._written = time.monotonic()
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        try:
            tmp.write_text(json.dumps({"tasks": self.tasks}))
            os.replace(tmp, self.path)
        except OSError:  # progress is advisory: a full disk or a removed folder must not fail a stage
            pass


# ------------------------------------------------------------------------------------------ errors
EXPECTED_ERRORS: tuple[type[BaseException], ...] = (
    UserError,
    # ckmtool.config.ConfigError is a UserError (not imported here: the module is heavy)
    OSError,  # file system (FileNotFoundError included)
)
"""What becomes one ``error:`` line and exit code 2; anything else is a bug and keeps its traceback."""


INTERRUPTED = "interrupted; rerun the same command to resume"
"""The one line printed on Ctrl-C (exit code 130, as a shell reports SIGINT)."""


def _remove_new_empty_folders(created: list[Path]) -> None:
    """Remove the folders a failed stage created itself (:func:`ckmtool.artifacts.record_created`)
    and left empty, deepest first: never a folder that was there before the stage started or that
    another process made meanwhile, never one with anything in it."""
    for folder in sorted(set(created), key=lambda p: len(p.parts), reverse=True):
        try:
            if not folder.is_symlink():
                folder.rmdir()  # only succeeds when empty
        except OSError:
            pass


def warning_lines(caught: list[warnings.WarningMessage]) -> list[str]:
    """One ``warning: ...`` line per kind of library warning (category and first line of the
    message), with its origin package and how often it was reported, in first-seen order."""
    counts: dict[tuple[str, str, str], int] = {}
    for w in caught:
        origin = (w.category.__module__ or "").split(".")[0]
        if origin in ("builtins", "warnings", ""):
            origin = Path(w.filename).parent.name or "python"
        text = str(w.message).strip().splitlines()[0] if str(w.message).strip() else ""
        key = (origin, w.category.__name__, text)
        counts[key] = counts.get(key, 0) + 1
    return [
        f"warning: {origin} {category}{f' ({n} times)' if n > 1 else ''}: {text}"
        for (origin, category, text), n in counts.items()
    ]


def report_errors(func):
    """Turn expected failures (:data:`EXPECTED_ERRORS`) into one ``error: ...`` line on stderr, exit 2,
    and Ctrl-C into :data:`INTERRUPTED`, exit 130; either way the folders the stage itself created
    and left empty are removed (no half-made output; :func:`_remove_new_empty_folders`)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        from ckmtool.artifacts import git_commit, record_created

        git_commit()  # the commit of the code that runs, before the stage starts (kept for the process)
        with record_created() as created:
            try:
                return func(*args, **kwargs)
            except EXPECTED_ERRORS as exc:
                _remove_new_empty_folders(created)
                message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                typer.echo(f"error: {message}", err=True)
                raise typer.Exit(code=2) from None
            except KeyboardInterrupt:
                _remove_new_empty_folders(created)
                typer.echo(INTERRUPTED, err=True)
                raise typer.Exit(code=130) from None

    return wrapper


def collect_warnings(func):
    """Collect the library warnings a stage raises (e.g. scikit-learn's ``ConvergenceWarning`` in
    eval-ckm's ANN baseline) instead of printing them through the progress bars; a stage that
    succeeds ends with one :func:`warning_lines` line per kind on stderr, a failing one prints only
    its error line. The warning filters stay as they are (``python -W error`` still raises)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with warnings.catch_warnings(record=True) as caught:
            result = func(*args, **kwargs)
        for line in warning_lines(caught):
            typer.echo(line, err=True)
        return result

    return wrapper


def with_invocation(func, artifacts: str | None = "out"):
    """Run a command under its :class:`ckmtool.invocation.Invocation` (its ``params``, ``profile``
    and the artifacts root, the parameter named ``artifacts``; None: the command has none), so that
    the library's "run X" hints repeat them (:func:`ckmtool.invocation.hint`)."""
    from ckmtool.invocation import Invocation, invoked

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        root = kwargs.get(artifacts) if artifacts else None
        invocation = Invocation(
            params=kwargs.get("params"),
            profile=kwargs.get("profile"),
            out=Path(root) if root is not None else None,
        )
        with invoked(invocation):
            return func(*args, **kwargs)

    return wrapper


LIST_HELP = "Comma-separated ('' = [])."
"""What the help of a list key's flag adds (a list flag takes ``a,b,c``; ``''`` is the empty list)."""


def _option(flag: Flag) -> inspect.Parameter:
    """The typer parameter of a key's flag: ``--flag VALUE`` (a bool key: ``--flag/--no-flag``), not
    given by default (None: the parameter file's value)."""
    decls, tp, text = flag.flag, flag.type, flag.help
    if tp is bool:
        decls = f"{flag.flag}/--no-{flag.flag.removeprefix('--')}"
    if flag.item is not None:  # before a closing unit: "CEP values ... Comma-separated (...). [m]"
        head, sep, unit = text.rpartition(" [")
        text = f"{head} {LIST_HELP} [{unit}" if sep and unit.endswith("]") else f"{text} {LIST_HELP}"
    annotation = Annotated[tp | None, typer.Option(decls, help=text)]
    return inspect.Parameter(
        flag.name, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=None, annotation=annotation
    )


def key_options(section: str | None) -> tuple[Flag, ...]:
    """The flags of a stage of ``section``: ``base``'s (``--seed``), then its section's, in the order
    of their ``FLAGS`` tables; none without a section."""
    return (*flags("base"), *flags(section)) if section and section != "base" else ()


def _flag_value(flag: Flag, value):
    """A flag's value as its key takes it: a list key's ``a,b,c`` split into items."""
    return split_list(value, flag.item) if flag.item is not None else value


def stage(
    section: str | None = None,
    *,
    sections: tuple[str, ...] = (),
    keyed: dict[str, str] | None = None,
    after: str = "out",
    artifacts: str | None = "out",
):
    """Decorator of a stage command: :func:`report_errors` inside :func:`collect_warnings`, run
    :func:`with_invocation` (``artifacts``: the parameter that is the artifacts root, None for none).

    With a ``section`` (the ``params.yaml`` section the stage runs), the command gets one option per
    key of :func:`key_options`, inserted after its parameter ``after``, and receives the keys given
    as ``overrides`` (``{"section.key": value}``, a keyword-only parameter of the command); ``keyed``
    names the hand-written options that set a key too (parameter name -> key, e.g. gen-data's
    ``--scene``: a path). Both are recorded as ``flags`` (parameter name -> key, for the effective
    defaults of :class:`StageCommand`), and ``sections`` (what ``--set`` reads, listed by
    ``--help-keys``) as ``sections``."""

    def decorate(func):
        options = key_options(section)
        keyed_ = dict(keyed or {})
        inner = func
        if section is not None:

            @functools.wraps(func)
            def inner(*args, **kwargs):
                overrides = {}
                for flag in options:
                    value = kwargs.pop(flag.name, None)
                    if value is not None:
                        overrides[flag.key] = _flag_value(flag, value)
                for name, key in keyed_.items():
                    value = kwargs.get(name)
                    if value is not None:  # paths as strings: the parameter types are YAML types
                        overrides[key] = str(value) if isinstance(value, Path) else value
                return func(*args, overrides=overrides, **kwargs)

        wrapped = collect_warnings(report_errors(with_invocation(inner, artifacts)))
        if section is not None:
            own = [p for p in inspect.signature(func).parameters.values() if p.name != "overrides"]
            at = [p.name for p in own].index(after) + 1
            added = [_option(flag) for flag in options]
            clash = {p.name for p in added} & {p.name for p in own}
            if clash:
                raise TypeError(f"{func.__module__}: options {sorted(clash)} are declared twice")
            wrapped.__signature__ = inspect.Signature([*own[:at], *added, *own[at:]])
            wrapped.__annotations__ = {
                **func.__annotations__,
                **{p.name: p.annotation for p in added},
            }
            wrapped.__annotations__.pop("overrides", None)
        wrapped.flags = {**{flag.name: flag.key for flag in options}, **keyed_}
        wrapped.sections = tuple(sections)
        return wrapped

    return decorate


# ------------------------------------------------------------------------------------------ --help
def _option_value(args: list[str], name: str) -> str | None:
    """The value of ``--name VALUE`` / ``--name=VALUE`` in raw command-line ``args`` (last wins)."""
    value = None
    for i, arg in enumerate(args):
        if arg == name and i + 1 < len(args):
            value = args[i + 1]
        elif arg.startswith(name + "="):
            value = arg[len(name) + 1 :]
    return value


def _lookup(mapping, key: str):
    """``mapping["a"]["b"]`` for ``key`` ``"a.b"``; ``KeyError`` when a level is missing."""
    node = mapping
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(key)
        node = node[part]
    return node


def _show(value) -> str:
    if isinstance(value, list | tuple):
        return ",".join(_show(v) for v in value) if value else "''"  # an empty list: the flag's ''
    if value is None:
        return "none"
    return str(value).lower() if isinstance(value, bool) else str(value)


def effective_default(raw: dict, key: str, profile: str | None) -> str:
    """What a key is when its flag is not given: the profile's value, the top-level value of the
    parameter file, else the dataclass default (read without importing the section's module)."""
    from ckmtool.errors import UserError
    from ckmtool.pipeline.params_doc import field_default
    from ckmtool.profiles import combine

    layers = [raw]
    if profile:
        profiles = raw.get("profiles")
        try:
            layers.append(combine(profiles if isinstance(profiles, dict) else {}, profile))
        except UserError:  # an unknown profile: the command itself says so when it runs
            pass
    value, found = None, False
    for layer in layers:
        try:
            value, found = _lookup(layer, key), True
        except KeyError:
            pass
    return _show(value if found else field_default(key))


def describe_defaults(command, args: list[str]) -> None:
    """Fill each flag's ``[default: ...]`` with its effective value (:func:`effective_default`)
    from the ``--params`` file (``params.yaml``) and ``--profile`` named in ``args``, with the other
    profiles' values where they differ, and append the accepted values of enumerated keys."""
    from ckmtool.pipeline.params_doc import choices, policy_run_names, raw_params

    flags = getattr(command.callback, "flags", {})
    path = Path(_option_value(args, "--params") or "params.yaml")
    profile = _option_value(args, "--profile")
    raw = raw_params(path)
    if not raw:
        path = Path("built-in defaults")
    profiles = raw.get("profiles")
    profiles = sorted(map(str, profiles)) if isinstance(profiles, dict) else []
    names = [profile] if profile else profiles
    for param in command.params:
        if param.name == "profile" and getattr(param, "_ckmtool_help", None) is None:
            param._ckmtool_help = param.help or ""
            param.help = (
                f"{param.help} Choices: {', '.join(profiles) or 'none'} (the profiles of {path.name}; "
                "several join with +, e.g. fast+city)."
            )
        key = flags.get(param.name)
        if key is None or getattr(param, "_ckmtool_help", None) is not None:
            continue
        value = effective_default(raw, key, profile)
        where = f"{path.name}" + (f" --profile {profile}" if profile else "")
        others = [(n, effective_default(raw, key, n)) for n in names if not profile]
        others = [f"{n}: {v}" for n, v in others if v != value]
        param.show_default = f"{value} from {where}" + (f"; --profile {', '.join(others)}" if others else "")
        param._ckmtool_help = param.help or ""
        accepted = choices(key)
        if accepted:
            param.help = f"{param.help} Choices: {', '.join(accepted)}."
        if key == "evaluate.policies":
            runs = ", ".join(policy_run_names(raw) or ["none"])
            param.help = (
                f"{param.help} Accepted: planner, greedy, planner-<knowledge>-cep<k>, "
                f"greedy-<knowledge>-cep<k> (knowledge: {', '.join(choices('train_policy.knowledge'))}) "
                f"and trained runs <knowledge>-cep<k> (folders under <out>/policy/; train_policy_runs: {runs})."
            )


class StageCommand(typer.core.TyperCommand):
    """A stage's click command whose ``--help`` shows the effective defaults (:func:`describe_defaults`)."""

    def parse_args(self, ctx, args):
        ctx.meta["ckmtool.args"] = list(args)  # --help is eager: read --params/--profile from the text
        return super().parse_args(ctx, args)

    def format_help(self, ctx, formatter):
        describe_defaults(self, ctx.meta.get("ckmtool.args", []))
        return super().format_help(ctx, formatter)


MAX_THREADS = 1024
"""Most torch CPU threads of a stage (``--threads``); far above any machine's cores."""


def set_threads(threads: int) -> None:
    """torch CPU threads of a stage (``--threads``, 1 to :data:`MAX_THREADS`), checked before torch
    is asked for them."""
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise UserError(f"--threads must be an integer >= 1, got {threads!r}")
    if threads > MAX_THREADS:
        raise UserError(f"--threads must be <= {MAX_THREADS}, got {threads}")
    import torch

    torch.set_num_threads(threads)
