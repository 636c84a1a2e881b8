"""The command a stage was run with, so that an error's "run X" hint names a command that works.

A message such as ``run `ckmtool train-ckm --kind robust --train-seed 1``` must repeat the options that
chose the artifacts and the parameters of the failing command (``--params``, ``--profile``,
``--out``): pasted without them, it would train a paper-size map into ``artifacts/``. The command
line sets the :class:`Invocation` of the stage it runs (:func:`invoked`); the library renders every
hint with :func:`hint`, which repeats those options. Outside a command (the library called from
Python) the invocation is empty and the hints are the bare commands.

This module imports nothing heavy: the library's lowest layers may use it.
"""

from __future__ import annotations

import shlex
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path

DEFAULT_PARAMS = Path("params.yaml")
"""The stages' default ``--params`` (not repeated in a hint)."""
DEFAULT_OUT = Path("artifacts")
"""The stages' default ``--out`` (not repeated in a hint)."""


@dataclass(frozen=True)
class Invocation:
    """The options of a command that every stage shares: which parameter file, profile and
    artifacts root it ran on. ``None`` (or the stages' default) is left out of a hint."""

    params: Path | None = None
    """``--params``: the parameter file."""
    profile: str | None = None
    """``--profile``: the profile of the parameter file."""
    out: Path | None = None
    """``--out`` of the pipeline stages: the artifacts root."""

    def options(self, *, out: Path | str | None = None) -> list[str]:
        """``--params P --profile X --out O`` (each when set and not the default); ``out`` replaces
        the invocation's artifacts root (a hint about another root)."""
        out = Path(out) if out is not None else self.out
        items = []
        if self.params is not None and Path(self.params) != DEFAULT_PARAMS:
            items += ["--params", str(self.params)]
        if self.profile:
            items += ["--profile", self.profile]
        if out is not None and Path(out) != DEFAULT_OUT:
            items += ["--out", str(out)]
        return items

    def command(self, stage: str, *args: object, out: Path | str | None = None) -> str:
        """The shell command ``ckmtool <stage> <options> <args>``, quoted where needed."""
        words = ["ckmtool", stage, *self.options(out=out), *(str(a) for a in args)]
        return shlex.join(words)

    def hint(self, stage: str, *args: object, out: Path | str | None = None) -> str:
        """:meth:`command` in backquotes, as the messages write a command."""
        return f"`{self.command(stage, *args, out=out)}`"


_CURRENT: ContextVar[Invocation | None] = ContextVar("ckmtool_invocation", default=None)
_NONE = Invocation()


def current() -> Invocation:
    """The invocation of the command that is running (empty outside one)."""
    return _CURRENT.get() or _NONE


@contextmanager
def invoked(invocation: Invocation) -> Iterator[Invocation]:
    """Make ``invocation`` the :func:`current` one while the block runs."""
    token = _CURRENT.set(invocation)
    try:
        yield invocation
    finally:
        _CURRENT.reset(token)


def hint(stage: str, *args: object, out: Path | str | None = None) -> str:
    """The command a message tells the user to run, with the current invocation's ``--params``,
    ``--profile`` and ``--out`` (``out`` for another artifacts root): see :meth:`Invocation.hint`."""
    return current().hint(stage, *args, out=out)
