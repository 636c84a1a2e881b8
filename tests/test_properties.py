"""Property-based tests (hypothesis) of the two readers of user input: the parameter loader and the
scene reader. Whatever they are given, they return a valid object or raise one clear
:class:`~ckmtool.errors.UserError` (``ConfigError`` is one); any other exception is a bug.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ckmtool.config import BaseParams, ConfigError, policy_runs, read_params_file, resolve
from ckmtool.errors import UserError
from ckmtool.pipeline.params_doc import section_keys
from ckmtool.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
PROJECT = yaml.safe_load((ROOT / "params.yaml").read_text())
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SECTIONS = ("gen_data", "evaluate", "eval_ckm", "train_policy")
"""Sections resolved (train_ckm's model keys are covered through eval_ckm-like nesting in base)."""

# ------------------------------------------------------------------------------------------ values
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["", "abc", "1e3", "2.0e9", "paper", "pec", "world", "none", "..", "/etc"]),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(["a", "kind", "x"]), inner, max_size=3)
    ),
    max_leaves=6,
)
ALL_KEYS = sorted({key for s in ("base", *SECTIONS) for key, _ in section_keys(s)})
keys = st.one_of(st.sampled_from(ALL_KEYS), st.sampled_from(["gen_data.nope", "base.radio", "base.x.y"]))


def _nested(overrides: dict) -> dict:
    """``{"a.b": v}`` as ``{"a": {"b": v}}`` (a later key that clashes with a value is dropped)."""
    out: dict = {}
    for dotted, value in overrides.items():
        node, parts = out, dotted.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                break
        else:
            node[parts[-1]] = value
    return out


def _valid(base, stage, section) -> None:
    """What a returned configuration must satisfy (the loader's contract)."""
    assert isinstance(base, BaseParams)
    assert type(stage).__name__.lower().replace("params", "") == section.replace("_", "")
    lo, hi = base.scenario.altitude_m
    assert 0 <= lo < hi <= base.scenario.size_m[2]
    assert base.radio.p_min_dbm < base.radio.p_max_dbm
    assert 0 <= base.seed < 2**63


@FAST
@given(
    section=st.sampled_from(SECTIONS),
    overrides=st.dictionaries(keys, values, max_size=4),
    overlay=st.dictionaries(keys, values, max_size=3),
    use_profile=st.booleans(),
)
def test_parameter_loader_returns_a_valid_config_or_one_config_error(
    section, overrides, overlay, use_profile
):
    raw = {**PROJECT, "profiles": {**PROJECT["profiles"], "random": _nested(overlay)}}
    try:
        base, stage = resolve(raw, section, profile="random" if use_profile else None, overrides=overrides)
    except UserError as exc:  # ConfigError is a UserError: one clear line
        assert str(exc).strip() and "\n" not in str(exc).strip()
        return
    _valid(base, stage, section)


@FAST
@given(overlay=st.dictionaries(keys, values, max_size=4), runs=values)
def test_parameter_file_sections_and_runs_are_checked(overlay, runs):
    """A whole file of random sections (top level, not an overlay) and a random list of runs."""
    raw = {**_nested(overlay), "train_policy_runs": runs}
    try:
        policy_runs(raw)
        base, stage = resolve(raw, "gen_data")
    except UserError:
        return
    _valid(base, stage, "gen_data")


@settings(max_examples=40, deadline=None)
@given(text=st.text(max_size=200))
def test_parameter_file_text_is_yaml_or_one_config_error(text):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "params.yaml"
        path.write_text(text)
        try:
            raw = read_params_file(path)
        except ConfigError:
            return
    assert isinstance(raw, dict)


# ------------------------------------------------------------------------------------------ scenes
coordinate = st.one_of(
    st.floats(min_value=-100, max_value=1100, allow_nan=False),
    st.integers(min_value=-10, max_value=1010),
    st.sampled_from([math.nan, math.inf, "x", None, True]),
)
box = st.one_of(st.lists(coordinate, min_size=5, max_size=5), st.lists(coordinate, max_size=7))
boxes = st.one_of(st.lists(box, max_size=5), scalars)
scene_data = st.fixed_dictionaries(
    {},
    optional={
        "size_m": st.one_of(
            st.just([1000, 1000, 750]), st.lists(st.one_of(coordinate, st.floats()), max_size=4), scalars
        ),
        "seed": st.one_of(st.integers(min_value=-5, max_value=2**64), scalars),
        "buildings": boxes,
        "plants": boxes,
        "towers": values,
    },
)


def _valid_scene(scene: Scene) -> None:
    lx, ly, lz = scene.size_m
    assert min(scene.size_m) > 0 and 0 <= scene.seed < 2**63
    for arr in (scene.buildings, scene.plants):
        assert arr.shape[1] == 5 and np.isfinite(arr).all()
        assert (arr[:, 0] >= 0).all() and (arr[:, 2] <= lx).all() and (arr[:, 1] >= 0).all()
        assert (arr[:, 3] <= ly).all() and (arr[:, 4] > 0).all() and (arr[:, 4] <= lz).all()
        assert (arr[:, 0] < arr[:, 2]).all() and (arr[:, 1] < arr[:, 3]).all()
    from ckmtool.scene import first_overlap

    assert first_overlap(scene.buildings) is None and first_overlap(scene.plants) is None
    assert first_overlap(scene.plants, scene.buildings) is None


@FAST
@given(data=scene_data)
def test_scene_reader_returns_a_valid_scene_or_one_clear_error(data):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "city.yaml"
        path.write_text(yaml.safe_dump(data))
        try:
            scene = Scene.from_file(path)
        except UserError as exc:
            message = str(exc).strip()
            assert message.startswith(f"scene file {path}") and "\n" not in message
            return
    assert {"size_m", "seed"} <= set(data)  # never defaulted silently
    _valid_scene(scene)


@FAST
@given(
    buildings=st.lists(
        st.lists(st.floats(min_value=-50, max_value=1050), min_size=5, max_size=5), max_size=6
    ),
    plants=st.lists(st.lists(st.floats(min_value=-50, max_value=1050), min_size=5, max_size=5), max_size=4),
)
def test_box_tables_give_a_valid_scene_or_one_clear_error(buildings, plants):
    try:
        scene = Scene(buildings=np.array(buildings).reshape(-1, 5), plants=np.array(plants).reshape(-1, 5))
    except UserError as exc:
        assert "\n" not in str(exc).strip()
        return
    _valid_scene(scene)


def test_a_valid_scene_file_round_trips():
    """The property tests above must also see valid scenes: a hand-made one is read back exactly."""
    data = {"size_m": [1000, 1000, 750], "seed": 3, "buildings": [[100, 100, 200, 200, 30.0]], "plants": []}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "city.yaml"
        path.write_text(yaml.safe_dump(data))
        scene = Scene.from_file(path)
    _valid_scene(scene)
    assert scene.to_dict() == {**data, "size_m": [1000.0, 1000.0, 750.0]}


@pytest.mark.parametrize("section", SECTIONS)
def test_the_project_file_itself_is_valid(section):
    for profile in (None, "small", "fast"):
        _valid(*resolve(PROJECT, section, profile=profile), section)
