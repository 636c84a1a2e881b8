"""The one way the toolkit reads YAML: parameter files, scene files, sweep specs and ``--set`` values.

PyYAML's safe loader builds plain data only, but it still accepts inputs that cost far more than
they say. This loader refuses, each with one line that names the input (and the line where it can):

* **aliases** (``*name``, and so ``<<: *name`` merges): none of the toolkit's files needs them, and
  nine levels of ten aliases expand a few hundred bytes into 10^9 values (a "billion laughs");
  anchors alone (``&name``) are inert and accepted;
* **duplicate keys** in a mapping (PyYAML keeps the last silently): ``line N: duplicate key 'k'
  (first at line M)``;
* bytes that are **not UTF-8**: ``<path> is not UTF-8 text (byte N)``;
* inputs larger than :data:`MAX_BYTES` or nested deeper than :data:`MAX_DEPTH`;
* scalars Python will not convert (an integer of more than 4300 digits).

Syntax errors give ``<label> is not valid YAML: <the parser's first line>``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.constructor import SafeConstructor
from yaml.events import AliasEvent, MappingStartEvent, SequenceStartEvent
from yaml.nodes import MappingNode
from yaml.resolver import Resolver

from ckmtool.errors import UserError

__all__ = ["MAX_BYTES", "MAX_DEPTH", "YamlInputError", "YamlSyntaxError", "load_file", "load_text"]

MAX_BYTES = 2**20
"""Largest YAML input read, 1 MiB: the project's ``params.yaml`` is ~13 KB, a scene file of 20 000
buildings ~0.8 MB; reading 1 MiB takes up to ~3 s (PyYAML builds the values in Python). [byte]"""
MAX_DEPTH = 64
"""Deepest nesting of sequences and mappings (the deepest parameter key has four levels)."""


class YamlInputError(UserError):
    """A YAML input the loader refuses (too large, not UTF-8, an alias, a duplicate key, ...)."""


class YamlSyntaxError(YamlInputError):
    """A YAML input that does not parse."""


if getattr(
    yaml, "__with_libyaml__", False
):  # libyaml's parser (PyYAML's wheels ship it); the composer stays Python
    from yaml._yaml import CParser as _Parser
else:  # pragma: no cover - a PyYAML built without libyaml
    from yaml.parser import Parser
    from yaml.reader import Reader
    from yaml.scanner import Scanner

    class _Parser(Reader, Scanner, Parser):
        def __init__(self, stream):
            Reader.__init__(self, stream)
            Scanner.__init__(self)
            Parser.__init__(self)


class _Refused(yaml.YAMLError):
    """Raised inside the loader; :func:`load_text` turns it into a :class:`YamlInputError`."""

    def __init__(self, line: int | None, message: str):
        super().__init__(message)
        self.line, self.message = line, message


def _line(mark) -> int | None:
    return None if mark is None else mark.line + 1


class _Loader(Composer, _Parser, SafeConstructor, Resolver):
    """PyYAML's safe loader with the composer and mapping constructor that refuse (module docstring)."""

    def __init__(self, stream):
        _Parser.__init__(self, stream)
        Composer.__init__(self)
        SafeConstructor.__init__(self)
        Resolver.__init__(self)
        self._depth = 0

    def compose_node(self, parent, index):
        if self.check_event(AliasEvent):
            event = self.peek_event()
            raise _Refused(
                _line(event.start_mark),
                f"YAML aliases (*{event.anchor}) are not accepted; write the value out",
            )
        nests = self.check_event(SequenceStartEvent, MappingStartEvent)
        if nests:
            self._depth += 1
            if self._depth > MAX_DEPTH:
                raise _Refused(_line(self.peek_event().start_mark), f"nested deeper than {MAX_DEPTH} levels")
        try:
            return super().compose_node(parent, index)
        finally:
            if nests:
                self._depth -= 1

    def construct_mapping(self, node, deep=False):
        if isinstance(node, MappingNode):
            self.flatten_mapping(node)
        first: dict = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                seen = first.get(key)
            except TypeError:  # unhashable: the constructor below says so
                continue
            if seen is not None:
                raise _Refused(
                    _line(key_node.start_mark),
                    f"duplicate key {short_repr(key)} (first at line {seen})",
                )
            first[key] = _line(key_node.start_mark) or 0
        return super().construct_mapping(node, deep=deep)


def short_repr(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters (``...`` marks the cut), for error messages about
    values of any size; a long string or list is not rendered in full before it is cut."""
    if isinstance(value, str) and len(value) > limit:
        value = value[: limit + 1]
    elif isinstance(value, list | tuple) and len(value) > limit:
        value = type(value)(value[: limit + 1])
    try:
        text = _bounded_repr(value, limit)
    except RecursionError:
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _bounded_repr(value: Any, limit: int) -> str:
    """A repr that stops once it is longer than ``limit`` (nested lists and dicts are walked lazily)."""
    if isinstance(value, list | tuple | dict):
        opening, closing = {list: "[]", tuple: "()", dict: "{}"}.get(type(value), "[]")
        items = value.items() if isinstance(value, dict) else value
        parts, size = [], 0
        for item in items:
            if isinstance(value, dict):
                text = f"{_bounded_repr(item[0], limit)}: {_bounded_repr(item[1], limit)}"
            else:
                text = _bounded_repr(item, limit)
            parts.append(text)
            size += len(text) + 2
            if size > limit:
                parts.append("...")
                break
        if isinstance(value, tuple) and len(parts) == 1 and parts[0] != "...":
            return f"({parts[0]},)"
        return opening[0] + ", ".join(parts) + closing[-1]
    if isinstance(value, str) and len(value) > limit:
        return repr(value[: limit + 1])
    return repr(value)


def load_text(text: str, label: str, *, lines: bool = True) -> Any:
    """The data of YAML ``text``; ``label`` names it in messages (a path, ``--set key``), and
    ``lines`` adds ``line N`` where the input has lines."""
    if len(text) > MAX_BYTES:
        raise YamlInputError(f"{label} is larger than {MAX_BYTES // 2**20} MiB, the most a YAML input may be")
    text = text.removeprefix("\ufeff")
    loader = _Loader(text)
    try:
        return loader.get_single_data()
    except _Refused as exc:
        where = f" line {exc.line}" if lines and exc.line is not None else ""
        raise YamlInputError(f"{label}{where}: {exc.message}") from None
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if lines and mark is not None else ""
        raise YamlSyntaxError(f"{label} is not valid YAML: {first}{where}") from None
    except (ValueError, OverflowError) as exc:  # a scalar Python will not convert (int digit limit)
        first = str(exc).strip().splitlines()[0].split(";")[0] if str(exc).strip() else type(exc).__name__
        raise YamlInputError(f"{label}: cannot read a value ({first[:120]})") from None
    finally:
        loader.dispose()


def load_file(path: str | Path, label: str | None = None) -> Any:
    """The data of the YAML file ``path`` (:func:`load_text`); ``label`` defaults to the path.

    Refuses a file larger than :data:`MAX_BYTES` before reading it, and bytes that are not UTF-8
    (``<label> is not UTF-8 text (byte N)``, N counted from 0). A missing file is the caller's to check.
    """
    path = Path(path)
    label = str(path) if label is None else label
    with path.open("rb") as handle:
        data = handle.read(MAX_BYTES + 1)
    if len(data) > MAX_BYTES:
        raise YamlInputError(f"{label} is larger than {MAX_BYTES // 2**20} MiB, the most a YAML input may be")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise YamlInputError(f"{label} is not UTF-8 text (byte {exc.start})") from None
    return load_text(text, label)
