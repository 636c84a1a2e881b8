"""The keys of a ``params.yaml`` section and their documentation, read from the dataclasses' source.

The attribute docstrings (a string right after a field) are read with :mod:`ast` from the module
source, without importing it, nor its package (``ckmtool.config`` itself pulls in numpy, numba and
pandas; the torch stages' sections torch): ``--help`` and ``--help-keys`` import none of them.
"""

from __future__ import annotations

import ast
import functools
import importlib.util
import re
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


_SENTENCE_END = re.compile(r"(?<!Fig)(?<!eq)(?<!e\.g)(?<!i\.e)\.\s+(?=[A-Z(])")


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


def field_default(key: str):
    """The dataclass default of a dotted key (``train_policy.cep_m`` -> 5.0), read with ast; None when
    the default is not a literal (e.g. a named constant)."""
    section, *path = key.split(".")
    module, name = _section_source(section)
    for i, attr in enumerate(path):
        found = _find_class(module, name)
        if found is None:
            return None
        cls, module = found
        node = next(
            (
                n
                for n in cls.body
                if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name) and n.target.id == attr
            ),
            None,
        )
        if node is None:
            return None
        if i < len(path) - 1:  # a nested section: follow its annotation
            names = [c for c in _annotation_names(node.annotation) if c[:1].isupper()]
            if not names:
                return None
            name = names[0]
            continue
        try:
            return ast.literal_eval(node.value) if node.value is not None else None
        except (ValueError, TypeError, SyntaxError):  # not a literal: field(...), a named constant
            return None
    return None
