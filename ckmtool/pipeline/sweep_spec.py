"""A sweep's spec: reading, checking and counting its trials, with light imports only (YAML and the
parameter keys read from source), so that ``ckmtool sweep`` shows the trial count and its first
progress before the library is imported. The trials themselves: :mod:`ckmtool.sweep`."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ckmtool import yamlio
from ckmtool.errors import UserError
from ckmtool.pipeline.params_doc import known_keys

KINDS: dict[str, tuple[str, ...]] = {
    "policy": ("base", "train_policy", "evaluate"),
    "ckm": ("base", "train_ckm", "eval_ckm"),
}
"""Sweep kinds and the ``params.yaml`` sections their trials read (the keys a spec may set)."""
SPEC_KEYS = ("kind", "profile", "artifacts", "grid", "fixed", "over")
"""The keys of a spec."""
DEFAULT_OVER = {"policy": "base.seed", "ckm": "train_ckm.seed"}
"""The key the summary aggregates over, per kind: the training seed (a policy's PPO seed derives from
``base.seed``; a map's from ``train_ckm.seed``, ``base.seed`` being its user split)."""
SET_BY_SWEEP = {
    "policy": ("evaluate.policies", "evaluate.dynamic"),
    "ckm": ("eval_ckm.robust_ckm", "eval_ckm.plain_ckm"),
}
"""Keys a trial sets itself: a policy trial evaluates its own run (without the damaged-city pair,
which needs two runs); a ckm trial scores its own map (the other kind's map comes from the base
artifacts, at the params file's ``eval_ckm.<kind>_ckm``)."""
MAX_TRIALS = 10_000
"""Most trials a sweep runs unless ``--max-trials`` says more (:func:`check_trials`): a grid of six
axes of 100 values is 10^12 trials, refused at once instead of filling the memory with them."""


# ------------------------------------------------------------------------------------------ the spec
@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (:func:`parse_spec`)."""

    name: str
    """The spec's name (file stem or ``sweeps`` entry): the default folder ``<artifacts>/sweeps/<name>``."""
    kind: str
    """``policy`` or ``ckm`` (:data:`KINDS`)."""
    profile: str | None
    """Profile of ``params.yaml`` (None: the top level, the paper profile)."""
    artifacts: str
    """Base artifacts root the trials read their inputs from (relative to the working folder)."""
    axes: tuple[tuple[tuple[str, ...], tuple[tuple, ...]], ...]
    """Grid axes, ``(keys, values)``: each value a tuple with one entry per key."""
    fixed: tuple[tuple[str, Any], ...]
    """Overrides of every trial, ``(key, value)``."""
    over: str
    """The key the summary aggregates over."""

    @property
    def grid_keys(self) -> tuple[str, ...]:
        return tuple(k for keys, _ in self.axes for k in keys)

    @property
    def keys(self) -> tuple[str, ...]:
        """Every key the spec sets, fixed ones first (the order of the trials' parameter columns)."""
        return (*(k for k, _ in self.fixed), *self.grid_keys)


_short = yamlio.short_repr


def _fail(where: str, message: str):
    raise UserError(f"sweep spec {where}: {message}")


def read_spec(source: str | Path, params_path: str | Path) -> tuple[dict, str, str]:
    """The raw spec of ``source``: a YAML file, else the entry ``sweeps.<source>`` of the parameter
    file. Returns ``(mapping, name, where)``, ``where`` naming it in messages."""
    path = Path(source)
    if path.is_file():
        return yamlio.load_file(path, f"sweep spec {path}"), path.stem, str(path)
    from ckmtool.config import SWEEPS_KEY, ConfigError, read_params_file  # a named spec: the whole file

    specs = read_params_file(params_path).get(SWEEPS_KEY) or {}
    if not isinstance(specs, dict):
        raise ConfigError(f"{params_path}: {SWEEPS_KEY} must map sweep names to specs")
    if str(source) not in specs:
        known = ", ".join(sorted(map(str, specs))) or "none"
        raise UserError(
            f"sweep spec {source}: no such file, and no {SWEEPS_KEY}.{source} in {params_path} (defined: {known})"
        )
    return specs[str(source)], str(source), f"{params_path}: {SWEEPS_KEY}.{source}"


def parse_spec(data, name: str, where: str) -> SweepSpec:
    """Check a raw spec (unknown or missing keys, keys that no section of the kind accepts, empty or
    malformed value lists, a key set twice); any fault is one :class:`UserError` naming ``where``."""
    if not isinstance(data, dict):
        _fail(where, f"expected a mapping with the keys {', '.join(SPEC_KEYS)}, got {type(data).__name__}")
    unknown = sorted(map(str, set(data) - set(SPEC_KEYS)))
    if unknown:
        _fail(where, f"unknown key(s) {unknown}; known: {list(SPEC_KEYS)}")
    kind = data.get("kind")
    if kind not in KINDS:
        _fail(where, f"kind must be one of {', '.join(KINDS)}, got {_short(kind)}")
    for key in ("profile", "artifacts", "over"):
        if data.get(key) is not None and not isinstance(data[key], str):
            _fail(where, f"{key} must be a string, got {_short(data[key])}")
    known = known_keys(KINDS[kind])
    seen: set[str] = set()

    def check_key(key, context: str) -> str:
        if not isinstance(key, str) or key not in known:
            _fail(where, f"{context}: {_short(key)} is not a parameter key of {', '.join(KINDS[kind])}")
        if key in SET_BY_SWEEP[kind]:
            _fail(where, f"{context}: {key} is set by the sweep itself (a {kind} trial scores its own run)")
        if key in seen:
            _fail(where, f"{context}: {key} is set twice")
        seen.add(key)
        return key

    fixed = data.get("fixed") or {}
    if not isinstance(fixed, dict):
        _fail(where, f"fixed must map parameter keys to values, got {_short(fixed)}")
    fixed_items = tuple((check_key(k, "fixed"), v) for k, v in fixed.items())
    grid = data.get("grid") or {}
    if not isinstance(grid, dict):
        _fail(where, f"grid must map parameter keys to lists of values, got {_short(grid)}")
    axes = []
    for axis, values in grid.items():
        keys = tuple(check_key(k.strip(), f"grid {axis}") for k in str(axis).split(","))
        if not isinstance(values, list) or not values:
            _fail(where, f"grid {axis}: expected a non-empty list of values, got {_short(values)}")
        if len(keys) > 1:
            bad = [v for v in values if not isinstance(v, list) or len(v) != len(keys)]
            if bad:
                _fail(
                    where,
                    f"grid {axis}: each value must be a list of {len(keys)} values, got {_short(bad[0])}",
                )
            points = tuple(tuple(v) for v in values)
        else:
            points = tuple((v,) for v in values)
        texts = [_canonical(p) for p in points]
        if len(set(texts)) < len(texts):
            _fail(where, f"grid {axis}: a value is listed twice")
        axes.append((keys, points))
    over = data.get("over") or DEFAULT_OVER[kind]
    if over not in known:
        _fail(where, f"over: {_short(over)} is not a parameter key of {', '.join(KINDS[kind])}")
    return SweepSpec(
        name=name,
        kind=kind,
        profile=data.get("profile"),
        artifacts=data.get("artifacts") or "artifacts",
        axes=tuple(axes),
        fixed=fixed_items,
        over=over,
    )


def _canonical(value) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def count_trials(spec: SweepSpec) -> int:
    """The number of trials of ``spec``, the product of its axis lengths (no trial is made)."""
    return math.prod(len(points) for _, points in spec.axes)


def check_trials(spec: SweepSpec, max_trials: int = MAX_TRIALS) -> int:
    """:func:`count_trials`, refused (one :class:`UserError`) above ``max_trials``."""
    if isinstance(max_trials, bool) or not isinstance(max_trials, int) or max_trials < 1:
        raise UserError(f"--max-trials must be an integer >= 1, got {max_trials!r}")
    n = count_trials(spec)
    if n > max_trials:
        sizes = " x ".join(str(len(points)) for _, points in spec.axes)
        raise UserError(
            f"sweep {spec.name}: {sizes} grid values give {n:,} trials, more than {max_trials:,} "
            f"(--max-trials {max_trials}): shorten the grid, or raise --max-trials"
        )
    return n
