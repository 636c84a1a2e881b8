"""The keys of a ``params.yaml`` section and their documentation, read from the dataclasses' source.

The attribute docstrings (a string right after a field) are read with :mod:`ast` from the module
source, without importing it, nor its package (``ckmtool.config`` itself pulls in numpy, numba and
pandas; the torch stages' sections torch): ``--help`` and ``--help-keys`` import none of them.
The stages' flags of single keys are made from the same source (:func:`flags`: the ``FLAGS`` table
of a section's module names the keys and their flags; help, type and choices are the fields').
"""

from __future__ import annotations

import ast
import functools
import importlib.util
import re
from dataclasses import dataclass
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1]
"""The ``ckmtool`` package folder (its modules are found without importing their packages)."""
CONFIG_MODULE = "ckmtool.config"
"""The module of ``SECTIONS`` (the section -> dataclass table) and ``RUNS_KEY``."""


def _module_file(module: str) -> Path:
    """The source file of ``module``; a ``ckmtool`` module is found by its path, so that no package
    ``__init__`` runs (``importlib.util.find_spec`` would import ``ckmtool.env`` for
    ``ckmtool.env.observation``, and gymnasium and torch with it)."""
    parts = module.split(".")
    if parts[0] == "ckmtool":
        path = _PACKAGE.joinpath(*parts[1:])
        for candidate in (path.with_suffix(".py"), path / "__init__.py"):
            if candidate.is_file():
                return candidate
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise LookupError(f"module {module} not found")
    return Path(spec.origin)


@functools.cache
def _module_tree(module: str) -> tuple[ast.Module, str]:
    return ast.parse(_module_file(module).read_text()), module


@functools.cache
def sections() -> dict[str, tuple[str, str]]:
    """``{section: (module, class name)}`` of ``ckmtool.config.SECTIONS``, read with :mod:`ast`: a
    class of the config module itself, or a ``"module:Class"`` entry."""
    tree, _ = _module_tree(CONFIG_MODULE)
    for node in tree.body:
        target = node.target if isinstance(node, ast.AnnAssign) else None
        if isinstance(node, ast.Assign) and len(node.targets) == 1:
            target = node.targets[0]
        if isinstance(target, ast.Name) and target.id == "SECTIONS" and isinstance(node.value, ast.Dict):
            out = {}
            for key, value in zip(node.value.keys, node.value.values, strict=True):
                if isinstance(value, ast.Name):
                    out[key.value] = (CONFIG_MODULE, value.id)
                else:
                    module, name = value.value.split(":")
                    out[key.value] = (module, name)
            return out
    raise LookupError(f"{CONFIG_MODULE}.SECTIONS is not a literal table")


def raw_params(path: str | Path) -> dict:
    """The parameter file as a raw mapping, for ``--help`` (read by :func:`ckmtool.yamlio.load_file`;
    the sections are checked when a stage runs, by ``ckmtool.config.read_params_file``); ``{}``
    when it is missing, unreadable or not a mapping."""
    from ckmtool import yamlio
    from ckmtool.errors import UserError

    try:
        data = yamlio.load_file(path)
    except (UserError, OSError):
        return {}
    return data if isinstance(data, dict) else {}


def policy_run_names(raw: dict) -> list[str] | None:
    """The run names of a raw parameter mapping's ``train_policy_runs`` (``ckmtool.config.RUNS_KEY``),
    None when it has none."""
    runs = raw.get(_module_constant(CONFIG_MODULE, "RUNS_KEY"))
    return [str(name) for name in runs] if isinstance(runs, dict) else None


def _section_source(section: str) -> tuple[str, str]:
    """``(module, class name)`` of a section's dataclass (ckmtool.config.SECTIONS), without importing it."""
    return sections()[section]


def _find_class(module: str, name: str) -> tuple[ast.ClassDef, str] | None:
    """The class ``name`` as seen from ``module``: defined there or imported with ``from x import``."""
    tree, _ = _module_tree(module)
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == name:
            return node, module
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                if (alias.asname or alias.name) == name:
                    return _find_class(node.module, alias.name)
    return None


def _annotation_names(annotation: ast.expr) -> list[str]:
    return [n.id for n in ast.walk(annotation) if isinstance(n, ast.Name)]


_SENTENCE_END = re.compile(r"(?<!Fig)(?<!Sec)(?<!eq)(?<!e\.g)(?<!i\.e)\.\s+(?=[A-Z(])")


def _first_sentence(doc: str) -> str:
    text = " ".join(doc.split())
    m = _SENTENCE_END.search(text)
    return text if m is None else text[: m.start() + 1]


def class_keys(module: str, name: str, prefix: str = "") -> list[tuple[str, str]]:
    """``(dotted key, first sentence of its docstring)`` of every leaf field of a dataclass.

    A field whose annotation names another class with fields (e.g. ``Scenario``) is expanded.
    """
    found = _find_class(module, name)
    if found is None:
        return []
    cls, where = found
    out: list[tuple[str, str]] = []
    body = cls.body
    for i, node in enumerate(body):
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        key = f"{prefix}{node.target.id}"
        nested = []
        for candidate in _annotation_names(node.annotation):
            if candidate[:1].isupper() and candidate not in ("Any",):
                nested = class_keys(where, candidate, prefix=key + ".")
                if nested:
                    break
        if nested:
            out += nested
            continue
        doc = ""
        nxt = body[i + 1] if i + 1 < len(body) else None
        if (
            isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            doc = _first_sentence(nxt.value.value)
        out.append((key, doc))
    return out


def section_keys(section: str) -> list[tuple[str, str]]:
    """``("<section>.<key>", doc)`` for every settable key of a ``params.yaml`` section."""
    module, name = _section_source(section)
    return class_keys(module, name, prefix=f"{section}.")


def known_keys(sections) -> frozenset[str]:
    """Every settable dotted key of ``sections`` (what ``--set`` and a sweep's grid accept)."""
    return frozenset(key for s in sections for key, _ in section_keys(s))


def key_lines(sections) -> list[str]:
    """One line per settable key of ``sections``: the key, the first sentence of its docstring and
    the accepted values of an enumerated key (what ``<stage> --help-keys`` prints)."""
    entries = []
    for s in sections:
        for key, doc in section_keys(s):
            accepted = choices(key)
            entries.append(
                (key, " ".join([doc, f"Choices: {', '.join(accepted)}." if accepted else ""]).strip())
            )
    width = max((len(key) for key, _ in entries), default=0)
    return [f"{key:<{width}}  {doc}".rstrip() for key, doc in entries]


# ------------------------------------------------------------------------------------------ choices
CHOICES: dict[str, tuple[str, str]] = {
    "gen_data.backend": ("ckmtool.config", "GEN_DATA_BACKENDS"),
    "train_policy.knowledge": ("ckmtool.knowledge", "KNOWLEDGE"),
    "train_policy.convention": ("ckmtool.positioning", "CONVENTIONS"),
    "train_policy.reward_shaping": ("ckmtool.policy", "SHAPING"),
    "train_policy.user_order": ("ckmtool.env.observation", "USER_ORDERS"),
    "train_policy.imitation_expert": ("ckmtool.imitation", "EXPERTS"),
    "train_policy.dagger_select": ("ckmtool.imitation", "SELECTIONS"),
    "train_policy.heading_frame": ("ckmtool.env.frames", "HEADING_FRAMES"),
    "train_policy.truth": ("ckmtool.config", "TRUTHS"),
    "train_policy.compensation": ("ckmtool.compensation", "COMPENSATIONS"),
    "train_ckm.model.kind": ("ckmtool.ckm.model", "KINDS"),
    "train_ckm.model.arch": ("ckmtool.ckm.model", "ARCHS"),
    "train_ckm.model.convention": ("ckmtool.positioning", "CONVENTIONS"),
    "eval_ckm.convention": ("ckmtool.positioning", "CONVENTIONS"),
    "eval_ckm.methods": ("ckmtool.ckm.params", "METHODS"),
    "eval_ckm.los_preset": ("ckmtool.baselines", "LOS_PRESETS"),
    "evaluate.truth": ("ckmtool.config", "TRUTHS"),
    "evaluate.compensation": ("ckmtool.compensation", "COMPENSATIONS"),
}
"""The enumerated keys: ``dotted key -> (module, constant)``, the constant the section's check
validates against (a tuple of names, or a dict whose keys are the names). Read with :mod:`ast`
(:func:`choices`), so ``--help`` imports neither torch nor stable-baselines3."""


def _module_constant(module: str, name: str):
    """The literal value of a module-level ``name = ...`` (or ``name: T = ...``), read with ast."""
    tree, _ = _module_tree(module)
    for node in tree.body:
        targets = (
            [node.target]
            if isinstance(node, ast.AnnAssign)
            else (node.targets if isinstance(node, ast.Assign) else [])
        )
        if any(isinstance(t, ast.Name) and t.id == name for t in targets) and node.value is not None:
            return ast.literal_eval(node.value)
    raise LookupError(f"{module}.{name} is not a module-level literal")


def choices(key: str) -> tuple[str, ...]:
    """The accepted values of an enumerated key (:data:`CHOICES`), or ``()`` for a free one."""
    if key not in CHOICES:
        return ()
    value = _module_constant(*CHOICES[key])
    return tuple(value.keys() if isinstance(value, dict) else value)


def _field(key: str) -> tuple[ast.AnnAssign, str] | None:
    """``(the field's node, its docstring)`` of a dotted key (nested sections followed through their
    annotations), read with ast; None when the key names no field."""
    section, *path = key.split(".")
    if section not in sections() or not path:
        return None
    module, name = _section_source(section)
    for i, attr in enumerate(path):
        found = _find_class(module, name)
        if found is None:
            return None
        cls, module = found
        index = next(
            (
                j
                for j, n in enumerate(cls.body)
                if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name) and n.target.id == attr
            ),
            None,
        )
        if index is None:
            return None
        node = cls.body[index]
        if i < len(path) - 1:  # a nested section: follow its annotation
            names = [c for c in _annotation_names(node.annotation) if c[:1].isupper()]
            if not names:
                return None
            name = names[0]
            continue
        nxt = cls.body[index + 1] if index + 1 < len(cls.body) else None
        doc = ""
        if (
            isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            doc = nxt.value.value
        return node, doc
    return None


def field_default(key: str):
    """The dataclass default of a dotted key (``train_policy.cep_m`` -> 5.0), read with ast; None when
    the default is not a literal (e.g. a named constant)."""
    found = _field(key)
    if found is None or found[0].value is None:
        return None
    try:
        return ast.literal_eval(found[0].value)
    except (ValueError, TypeError, SyntaxError):  # not a literal: field(...), a named constant
        return None


# ------------------------------------------------------------------------------------------ flags
FLAGS_TABLE = "FLAGS"
"""The module-level table of a section module that gives some of its keys a flag of their own:
``{dotted key: "--flag"}`` (ckmtool.config's for ``base`` and ``gen_data``, ckmtool.ckm.params's for
``train_ckm`` and ``eval_ckm``, ...). A key is declared there once; its help, type and choices are
its field's (:func:`flags`)."""

_UNIT = re.compile(r"\s(\[[^\]]+\])$")
"""A docstring's closing unit, e.g. ``[m]``, ``[count]``."""
_FLAG_TYPES = {"int": int, "float": float, "str": str, "bool": bool}


@dataclass(frozen=True)
class Flag:
    """A flag of a stage that sets one parameter key (:func:`flags`)."""

    key: str
    """The dotted ``params.yaml`` key, e.g. ``train_ckm.model.epochs``."""
    flag: str
    """The flag, e.g. ``--epochs`` (a bool key also gets ``--no-<name>``)."""
    type: type
    """``int``, ``float``, ``str`` or ``bool``; a list key (``tuple[T, ...]``) takes a comma-separated
    ``str`` whose items are ``item``s."""
    help: str
    """The first sentence of the field's docstring, with its closing unit (e.g. ``[m]``)."""
    item: type | None = None
    """The item type of a list key (None for a single value)."""

    @property
    def name(self) -> str:
        """The command's parameter name (``--batch-size`` -> ``batch_size``)."""
        return self.flag.removeprefix("--").replace("-", "_")


def _flag_type(annotation: ast.expr, key: str) -> tuple[type, type | None]:
    """``(type, item type)`` of a flag from its field's annotation: ``T`` or ``T | None`` (a single
    value), ``tuple[T, ...]`` (a list); anything else is a programming error."""
    text = ast.unparse(annotation).removesuffix(" | None")
    if text in _FLAG_TYPES:
        return _FLAG_TYPES[text], None
    m = re.fullmatch(r"tuple\[(\w+), \.\.\.\]", text)
    if m and m.group(1) in ("int", "float", "str"):
        return str, _FLAG_TYPES[m.group(1)]
    raise TypeError(f"{key}: no flag for a key of type {text}")


def flag_help(doc: str) -> str:
    """The help of a flag: the first sentence of its field's docstring, ``literals`` unquoted, and
    the docstring's closing unit when the first sentence has none."""
    text = " ".join(doc.split())
    first = _first_sentence(text)
    unit = _UNIT.search(text)
    if unit and not first.endswith(unit.group(1)):
        first = f"{first} {unit.group(1)}"
    return first.replace("``", "")


@functools.cache
def flags(section: str) -> tuple[Flag, ...]:
    """The flags of a section's keys, in the order of its module's :data:`FLAGS_TABLE`; ``()`` when
    its module has none."""
    module, _ = _section_source(section)
    try:
        table = _module_constant(module, FLAGS_TABLE)
    except LookupError:
        return ()
    out = []
    for key, flag in table.items():
        if key.split(".")[0] != section:
            continue
        found = _field(key)
        if found is None:
            raise LookupError(f"{module}.{FLAGS_TABLE}: {key} is not a key of section {section}")
        node, doc = found
        tp, item = _flag_type(node.annotation, key)
        out.append(Flag(key=key, flag=flag, type=tp, help=flag_help(doc), item=item))
    return tuple(out)
