"""Typed, validated parameter objects and the ``params.yaml`` loader.

``params.yaml`` has one section per stage plus a shared ``base`` section, an optional ``profiles``
section whose entries overlay the stage sections (``--profile small``), and the list of policy runs
``train_policy_runs`` (:func:`policy_runs`). Every section maps onto a frozen dataclass below; unknown
keys and wrong types are rejected with a message that names the key. Derived quantities (noise power
in watts, ...) are properties, never stored fields. The dataclass defaults are the paper profile, i.e.
the top level of the project's ``params.yaml`` (``tests/test_config.py`` checks this).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ckmtool import yamlio
from ckmtool.channel import ChannelParams
from ckmtool.channel.params import ChannelOptions
from ckmtool.channel.sionna_backend import SionnaSettings
from ckmtool.errors import UserError
from ckmtool.profiles import combine, deep_merge
from ckmtool.scene import DEFAULT_SIZE_M, SceneParams
from ckmtool.units import dbm_to_watt
from ckmtool.yamlio import short_repr


class ConfigError(UserError):
    """A parameter file or override is invalid."""


def check_range(key: str, value, *, gt=None, ge=None, le=None) -> None:
    """Refuse ``value`` unless ``value > gt``, ``value >= ge`` and ``value <= le`` (None: that bound
    is not checked); one :class:`ConfigError` ``<key> must be <op> <bound>, got <value>``. The one
    range check of the parameter sections (and of :data:`BOUNDS`)."""
    for op, bound, ok in (
        (">", gt, lambda v, b: v > b),
        (">=", ge, lambda v, b: v >= b),
        ("<=", le, lambda v, b: v <= b),
    ):
        if bound is not None and not ok(value, bound):
            raise ConfigError(f"{key} must be {op} {bound}, got {short_repr(value)}")


@dataclass(frozen=True)
class Bound:
    """The resource bound of one parameter key (:data:`BOUNDS`)."""

    most: int | None = None
    """Largest value (of each entry, for a list)."""
    items: int | None = None
    """Most entries of a list."""


BOUNDS: dict[str, Bound] = {
    # base: the mission and the world model
    "base.scenario.n_users": Bound(1000),
    "base.kinematics.t_max_slots": Bound(100_000),
    "base.scene.n_buildings": Bound(1000),
    "base.scene.n_plants": Bound(1000),
    "base.channel_model.shadow_features": Bound(16_384),
    "base.channel_model.chunk_pairs": Bound(262_144),
    "base.channel_model.workers": Bound(1024),
    # gen_data (the rows, n_uav_positions x users_per_batch, are bounded by gen-data's memory check)
    "gen_data.trajectory_steps": Bound(1_000_000),
    "gen_data.users_per_batch": Bound(10_000),
    "gen_data.sionna_max_depth": Bound(64),
    "gen_data.sionna_samples_per_src": Bound(100_000_000),
    # train_ckm (the field CKM's grids are bounded together: MAX_GRID_VALUES)
    "train_ckm.model.epochs": Bound(100_000),
    "train_ckm.model.batch_size": Bound(1_048_576),
    "train_ckm.model.field.grid_cells_m": Bound(items=16),
    "train_ckm.model.field.grid_features": Bound(1024),
    "train_ckm.model.field.hidden": Bound(8192, items=64),
    "train_ckm.model.architecture.width": Bound(8192),
    "train_ckm.model.architecture.n_blocks": Bound(256),
    "train_ckm.model.architecture.scene_dim": Bound(8192),
    "train_ckm.model.architecture.max_buildings": Bound(10_000),
    "train_ckm.model.architecture.max_plants": Bound(10_000),
    # eval_ckm
    "eval_ckm.ceps_m": Bound(items=1000),
    "eval_ckm.replicate_seeds": Bound(items=1000),
    "eval_ckm.knn_neighbors": Bound(10_000),
    "eval_ckm.ann_hidden": Bound(8192, items=64),
    "eval_ckm.prediction_samples": Bound(1_000_000),
    "eval_ckm.reference_neighbors": Bound(10_000),
    "eval_ckm.reference_draws": Bound(10_000),
    "eval_ckm.sionna_positions": Bound(1_000_000),
    "eval_ckm.sionna_samples_per_src": Bound(100_000_000),
    # train_policy (the roll-out, n_envs x n_steps, is bounded together: MAX_ROLLOUT)
    "train_policy.episodes": Bound(100_000_000),
    "train_policy.n_envs": Bound(4096),
    "train_policy.n_steps": Bound(100_000),
    "train_policy.batch_size": Bound(1_048_576),
    "train_policy.n_epochs": Bound(10_000),
    "train_policy.net_arch_pi": Bound(8192, items=64),
    "train_policy.net_arch_vf": Bound(8192, items=64),
    "train_policy.imitation_missions": Bound(10_000_000),
    "train_policy.dagger_rounds": Bound(10_000),
    "train_policy.dagger_missions": Bound(10_000_000),
    "train_policy.imitation_epochs": Bound(100_000),
    "train_policy.dagger_epochs": Bound(100_000),
    "train_policy.imitation_batch_size": Bound(1_048_576),
    "train_policy.critic_warmup_episodes": Bound(100_000_000),
    "train_policy.checkpoint_every_episodes": Bound(100_000_000),
    # evaluate (the episodes are bounded by evaluate's memory check)
    "evaluate.batch": Bound(4096),
    "evaluate.policies": Bound(items=1000),
    "evaluate.policy_seeds": Bound(items=1000),
    "evaluate.compensated": Bound(items=1000),
    # validate_world
    "validate_world.n_cities": Bound(1000),
    "validate_world.n_pairs": Bound(10_000_000),
    "validate_world.n_uavs": Bound(100_000),
    "validate_world.max_depth": Bound(64),
    "validate_world.samples_per_src": Bound(100_000_000),
}
"""Upper bounds of the parameters that size allocations, threads or loops (``<key>: Bound(most,
items)``), checked when a section is built (:func:`build`), before any work. They lie far above
any real use (10x to 1000x the paper's values) and only stop a typo or a hostile value before it
reaches the allocator; a value above one is refused with one line, ``<key> must be <= <most>, got
<value>``. Counts that a memory estimate bounds (gen_data.n_uav_positions, evaluate.n_episodes)
are refused by that estimate instead (:func:`ckmtool.pipeline.support.check_memory`)."""

MAX_GRID_VALUES = 2**27
"""Most learned values of a field CKM's grids, ``sum over train_ckm.model.field.grid_cells_m of
(ceil(x / cell) + 1) (ceil(y / cell) + 1) x grid_features`` over the scene's extent (512 MiB of
float32, four times that with Adam's state; the default grids hold ~36 000)."""
MAX_ROLLOUT = 2**24
"""Most transitions of one PPO roll-out, ``train_policy.n_envs x n_steps`` (the default: 1280)."""


@dataclass(frozen=True)
class Scenario:
    """Geometry of the mission (paper Sec. IV-A)."""

    size_m: tuple[float, float, float] = DEFAULT_SIZE_M
    """Extent of the cuboid (x, y, z). [m]"""
    altitude_m: tuple[float, float] = (250.0, 750.0)
    """Allowed UAV altitude [H_min, H_max]. [m]"""
    n_users: int = 15
    """Number of ground users (GUs) per mission (at most 1000)."""
    user_height_m: tuple[float, float] = (0.0, 250.0)
    """Range of GU heights; the paper's users are between 0 and 250 m. Use [1.5, 1.5] for street level. [m]"""
    scene_file: str | None = None
    """A user scene (YAML or scene.parquet) instead of a random city; see README "Your own scene"."""

    def __post_init__(self):
        lo, hi = self.altitude_m
        if not lo < hi:
            raise ConfigError(f"altitude_m: H_min must be < H_max, got [{lo}, {hi}]")
        if lo < 0 or hi > self.size_m[2]:
            raise ConfigError(f"altitude_m must lie within [0, {self.size_m[2]}] m, got [{lo}, {hi}]")
        check_range("n_users", self.n_users, gt=0)
        ulo, uhi = self.user_height_m
        if not 0 <= ulo <= uhi <= self.size_m[2]:
            raise ConfigError(f"user_height_m must satisfy 0 <= low <= high, got [{ulo}, {uhi}]")


@dataclass(frozen=True)
class Radio:
    """Radio parameters (paper Sec. IV-A)."""

    frequency_hz: float = 2.0e9
    """Carrier frequency. [Hz]"""
    p_max_dbm: float = 26.0
    """Maximum UAV transmit power per user. [dBm]"""
    p_min_dbm: float = -70.0
    """Received-power threshold for a link. [dBm]"""
    noise_dbm: float = -104.0
    """Noise power sigma^2 in the user's band. [dBm]"""
    bandwidth_hz: float = 1.0e6
    """Bandwidth per user (FDMA). [Hz]"""
    payload_bits: float = 26.0e6
    """Data each user must receive. [bit]"""

    def __post_init__(self):
        for name in ("frequency_hz", "bandwidth_hz", "payload_bits"):
            check_range(name, getattr(self, name), gt=0)
        if not self.p_min_dbm < self.p_max_dbm:
            raise ConfigError(
                f"p_min_dbm ({self.p_min_dbm}) must be < p_max_dbm ({self.p_max_dbm}): "
                "the received-power threshold must lie below the transmit power"
            )

    @property
    def noise_w(self) -> float:
        """Noise power. [W]"""
        return float(dbm_to_watt(self.noise_dbm))

    @property
    def p_max_w(self) -> float:
        """Maximum transmit power. [W]"""
        return float(dbm_to_watt(self.p_max_dbm))

    def bits_per_slot(self, rx_power_w, slot_s: float):
        """Shannon bits of one user in one slot, ``B log2(1 + P_R / sigma^2) dt``. [bit]

        Parameters
        ----------
        rx_power_w : float or ndarray
            Received power ``P_R``. [W]
        slot_s : float
            Slot length ``dt``. [s]

        Returns
        -------
        float or ndarray
            Bits delivered at that received power (same shape as ``rx_power_w``). [bit]
        """
        return self.bandwidth_hz * np.log2(1.0 + rx_power_w / self.noise_w) * slot_s

    def rx_power_w(self, bits, slot_s: float):
        """The received power a slot's bits reveal, ``sigma^2 (2^(b / (B dt)) - 1)``: inverse of
        :meth:`bits_per_slot` (what a base station learns from the achieved rate). [W]"""
        return self.noise_w * np.expm1(
            np.asarray(bits, dtype=float) / (self.bandwidth_hz * slot_s) * np.log(2.0)
        )


@dataclass(frozen=True)
class Kinematics:
    """UAV motion limits (paper eqs. (1)-(2), Sec. IV-A)."""

    v_max_mps: float = 50.0
    """Maximum speed. [m/s]"""
    a_max_mps2: float = 20.0
    """Maximum acceleration magnitude. [m/s^2]"""
    slot_s: float = 1.0
    """Time slot Delta t (choice: the paper's eq. (1) has no Delta t, i.e. 1 s). [s]"""
    t_max_slots: int = 160
    """Episode length T_max (at most 100000). [slots]"""

    def __post_init__(self):
        for name in ("v_max_mps", "a_max_mps2", "slot_s", "t_max_slots"):
            check_range(name, getattr(self, name), gt=0)


TRUTHS: tuple[str, ...] = ("world", "ckm")
"""Who decides delivery: ``world`` -- the world channel model at the true positions (default);
``ckm`` -- the paper's setting (Sec. III-D: "the original position and a tag indicating flag=0 are
inputted into the CKM to calculate the communication rate"), a CKM at the true positions, flag 0
(:class:`ckmtool.knowledge.CkmChannel`)."""
TRUTH_LABELS = {
    "world": "truth: world model",
    "ckm": "truth: CKM at the true positions (paper Sec. III-D)",
}
"""How summaries and figure titles name each truth mode."""


@dataclass(frozen=True)
class BaseParams:
    """Shared parameters (``base`` section)."""

    seed: int = 0
    """Master seed (the city, the measurement campaign, the user split); every stage derives its
    generators from it."""
    scenario: Scenario = field(default_factory=Scenario)
    """Mission geometry (Scenario)."""
    radio: Radio = field(default_factory=Radio)
    """Radio parameters (Radio)."""
    kinematics: Kinematics = field(default_factory=Kinematics)
    """UAV motion limits (Kinematics)."""
    channel: ChannelOptions = field(default_factory=ChannelOptions)
    """Switches of the world channel model (ChannelOptions)."""
    scene: SceneParams = field(default_factory=SceneParams)
    """The random city (ckmtool.scene.SceneParams); unused with ``scenario.scene_file``."""
    channel_model: ChannelParams = field(default_factory=ChannelParams)
    """Constants of the world channel model (ckmtool.channel.ChannelParams; docs/channel.md)."""

    def __post_init__(self):
        if not 0 <= self.seed < 2**63:  # numpy's SeedSequence takes non-negative integers only
            raise ConfigError(f"base.seed must be an integer in [0, 2^63), got {self.seed}")
        # A random city drawn in another box than the UAV's flight area would be silently wrong (the
        # scene-file case is checked against scenario.size_m when the file is read).
        if self.scenario.scene_file is None and tuple(self.scene.size_m) != tuple(self.scenario.size_m):
            raise ConfigError(
                f"base.scene.size_m {list(self.scene.size_m)} must equal base.scenario.size_m "
                f"{list(self.scenario.size_m)} (the random city fills the mission cuboid)"
            )
        h_min, tallest = self.scenario.altitude_m[0], self.scene.building_height_m[1]
        if self.scenario.scene_file is None and tallest >= h_min:
            raise ConfigError(
                f"base.scene.building_height_m reaches {tallest:g} m, not below the UAV's minimum altitude "
                f"base.scenario.altitude_m[0] = {h_min:g} m (UAV positions would lie inside buildings)"
            )


GEN_DATA_BACKENDS = ("embedded", "sionna")
"""Labelling backends of ``gen-data`` (``gen_data.backend``)."""


@dataclass(frozen=True)
class GenDataParams:
    """Data collection (``gen_data`` section): random UAV flights over random users."""

    n_uav_positions: int = 20000
    """UAV positions in total, over all trajectories. Rows = n_uav_positions x users_per_batch, bounded
    by gen-data's memory estimate (ckmtool.pipeline.gen_data.check_memory). [count]"""
    trajectory_steps: int = 20
    """UAV positions per trajectory (at most 1000000); each trajectory flies over a new batch of
    users. [count]"""
    users_per_batch: int = 15
    """Ground users drawn anew for every trajectory (at most 10000). [count]"""
    damaged: bool = True
    """Also simulate a damaged city (paper Fig. 8) and write pathloss_damaged.parquet."""
    damaged_fraction: float = 0.3
    """Share of the tallest buildings that are damaged. [0-1]"""
    damaged_n_uav_positions: int = 4000
    """UAV positions of the (smaller) data set collected in the damaged city."""
    backend: str = "embedded"
    """Who labels the links: ``embedded`` (the world model) or ``sionna`` (Sionna RT, needs ``make
    sionna``). Sionna RT traces the buildings (``ckmtool.datagen.with_traced_gain``)."""
    sionna_max_depth: int = SionnaSettings.max_depth
    """backend sionna: largest number of interactions of a path (at most 64). [count]"""
    sionna_samples_per_src: int = SionnaSettings.samples_per_src
    """backend sionna: rays shot per UAV position (at most 100000000). [count]"""
    sionna_trace_source: bool = True
    """backend sionna: a scene file written by ``import-scene`` from a Sionna RT scene is traced from
    that scene's own meshes (its damaged city, which the meshes cannot hold, from its prisms)."""

    def __post_init__(self):
        for name in (
            "n_uav_positions",
            "trajectory_steps",
            "users_per_batch",
            "damaged_n_uav_positions",
            "sionna_samples_per_src",
        ):
            check_range(f"gen_data.{name}", getattr(self, name), gt=0)
        if self.backend not in GEN_DATA_BACKENDS:
            raise ConfigError(
                f"gen_data.backend must be one of {GEN_DATA_BACKENDS}, got {short_repr(self.backend)}"
            )
        check_range("gen_data.sionna_max_depth", self.sionna_max_depth, ge=0)
        if not 0 <= self.damaged_fraction <= 1:
            raise ConfigError(f"gen_data.damaged_fraction must be in [0, 1], got {self.damaged_fraction}")

    def sionna_settings(self) -> SionnaSettings:
        """The Sionna RT solver settings of ``backend: sionna``."""
        return SionnaSettings(max_depth=self.sionna_max_depth, samples_per_src=self.sionna_samples_per_src)


SECTIONS: dict[str, type | str] = {
    "base": BaseParams,
    "gen_data": GenDataParams,
    # "module:Class" entries are imported on first use (they need torch; the loader must not).
    "train_ckm": "ckmtool.ckm.params:TrainCkmParams",
    "eval_ckm": "ckmtool.ckm.params:EvalCkmParams",
    "train_policy": "ckmtool.policy:TrainPolicyParams",
    "evaluate": "ckmtool.evaluation:EvaluateParams",
    "validate_world": "ckmtool.world_validation:ValidateWorldParams",
}
"""Known ``params.yaml`` sections and the dataclass each maps to."""

FLAGS: dict[str, str] = {
    "base.seed": "--seed",
    "gen_data.n_uav_positions": "--n-uav-positions",
    "gen_data.trajectory_steps": "--trajectory-steps",
    "gen_data.users_per_batch": "--users-per-batch",
    "gen_data.damaged": "--damaged",
    "gen_data.damaged_fraction": "--damaged-fraction",
    "gen_data.backend": "--backend",
}
"""The keys of ``base`` and ``gen_data`` with a flag of their own (``base.seed``: every stage's
``--seed``), in the order of ``--help``; each flag's help, type and choices are its field's
(:func:`ckmtool.pipeline.params_doc.flags`). Every other key is set with ``--set``."""

RUNS_KEY = "train_policy_runs"
"""Top-level ``params.yaml`` key of the policy runs: ``<run name>: {knowledge: ..., cep: ...}``. It is
the one list of runs: ``dvc.yaml`` loops over it (``foreach``) and the ``Makefile`` reads it."""

SWEEPS_KEY = "sweeps"
"""Top-level ``params.yaml`` key of named sweep specs, ``<name>: <spec>`` (:mod:`ckmtool.sweep`, run by
``ckmtool sweep <name>``); no stage reads it."""


def policy_runs(raw: dict) -> dict[str, tuple[str, float]]:
    """The policy runs of a raw params mapping: ``{run name: (knowledge, cep_m)}``, in file order.

    Each name must be the run's folder name ``<knowledge>-cep<cep>`` (``TrainPolicyParams.run_name``),
    so that ``dvc.yaml`` can name the output folder after it. Whether ``knowledge`` is a known
    variant is checked when the run is trained (``TrainPolicyParams``). A file without the key has
    no runs.
    """
    runs = raw.get(RUNS_KEY)
    if runs is None:
        return {}
    if not isinstance(runs, dict):
        raise ConfigError(f"{RUNS_KEY} must map run names to {{knowledge, cep}}, got {type(runs).__name__}")
    out = {}
    for name, spec in runs.items():
        where = f"{RUNS_KEY}.{name}"
        if not isinstance(spec, dict) or set(spec) != {"knowledge", "cep"}:
            raise ConfigError(
                f"{where}: expected a mapping with exactly the keys cep and knowledge, got {short_repr(spec)}"
            )
        knowledge = _coerce(spec["knowledge"], str, f"{where}.knowledge")
        cep_m = _coerce(spec["cep"], float, f"{where}.cep")
        check_range(f"{where}.cep", cep_m, ge=0)
        if name != f"{knowledge}-cep{cep_m:g}":
            raise ConfigError(
                f"{where}: the run name must be {knowledge}-cep{cep_m:g} (<knowledge>-cep<cep>)"
            )
        out[name] = (knowledge, cep_m)
    return out


def section_class(name: str) -> type:
    """The dataclass of a section, importing it if it was registered lazily."""
    cls = SECTIONS[name]
    if isinstance(cls, str):
        import importlib

        module, attr = cls.split(":")
        cls = getattr(importlib.import_module(module), attr)
        SECTIONS[name] = cls
    return cls


# ---------------------------------------------------------------------------------------------- loading


def _coerce(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        return build(tp, value, where)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], where)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list of {len(args)} numbers, got {short_repr(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {short_repr(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{where}: expected an integer, got {short_repr(value)}")
        return int(value)
    if tp is float:
        if isinstance(value, str):
            # PyYAML (YAML 1.1) reads "2.0e9" as a string; accept plain numeric strings.
            try:
                value = float(value)
            except ValueError:
                raise ConfigError(f"{where}: expected a number, got {short_repr(value)}") from None
        if isinstance(value, bool) or not isinstance(value, int | float | np.number):
            raise ConfigError(f"{where}: expected a number, got {short_repr(value)}")
        try:
            value = float(value)
        except OverflowError:  # an integer beyond the float range
            value = float("inf")
        if not np.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {short_repr(value)}")
        return value
    raise TypeError(f"unsupported parameter type {tp} at {where}")  # programming error


@functools.cache
def _fields(cls: type) -> tuple[dict, frozenset[str]]:
    """``(type hints, field names)`` of a dataclass (resolving the hints is slow: once per class)."""
    return typing.get_type_hints(cls), frozenset(f.name for f in dataclasses.fields(cls))


def build(cls: type, data: dict | None, where: str = ""):
    """Instantiate dataclass ``cls`` from a mapping, rejecting unknown keys and wrong types."""
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(f"{where or cls.__name__}: expected a mapping of keys, got {short_repr(data)}")
    hints, names = _fields(cls)
    unknown = sorted(map(str, set(data) - names))
    if unknown:
        raise ConfigError(
            f"{where or cls.__name__}: unknown key(s) {short_repr(unknown, 200)}; known: {sorted(names)}"
        )
    for name, value in data.items():  # a list's length before its entries are read
        bound = BOUNDS.get(f"{where}.{name}")
        if bound is not None and bound.items is not None and isinstance(value, list | tuple):
            if len(value) > bound.items:
                raise ConfigError(f"{where}.{name} must have at most {bound.items} entries, got {len(value)}")
    kwargs = {k: _coerce(v, hints[k], f"{where}.{k}" if where else k) for k, v in data.items()}
    try:
        obj = cls(**kwargs)
    except ValueError as exc:  # ConfigError included: prefix the section unless the message names it
        text = str(exc)
        if isinstance(exc, ConfigError) and (not where or text.startswith(where)):
            raise
        raise ConfigError(text if not where or text.startswith(where) else f"{where}: {text}") from None
    for name, value in kwargs.items():
        bound = BOUNDS.get(f"{where}.{name}")
        if bound is not None:
            check_bound(f"{where}.{name}", value, bound)
    return obj


def check_bound(key: str, value, bound: Bound) -> None:
    """Refuse a value above its :data:`BOUNDS` entry (each entry of a list, and the list's length)."""
    if isinstance(value, list | tuple):
        if bound.items is not None and len(value) > bound.items:
            raise ConfigError(f"{key} must have at most {bound.items} entries, got {len(value)}")
        for i, entry in enumerate(value):
            if bound.most is not None and entry is not None:
                check_range(f"{key}[{i}]", entry, le=bound.most)
    elif bound.most is not None and value is not None:
        check_range(key, value, le=bound.most)


def to_dict(obj) -> dict:
    """Plain (JSON/YAML-able) dict of a parameter dataclass."""
    return json_safe(dataclasses.asdict(obj))


def json_safe(value):
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_params_file(path: str | Path) -> dict:
    """Read ``params.yaml`` as a raw mapping (one clear error if missing or malformed; read by
    :func:`ckmtool.yamlio.load_file`: no aliases, no duplicate keys, UTF-8, at most 1 MiB)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"parameter file not found: {path}")
    try:
        data = yamlio.load_file(path)
    except yamlio.YamlInputError as exc:
        raise ConfigError(str(exc)) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping of sections")
    known = [*SECTIONS, "profiles", RUNS_KEY, SWEEPS_KEY]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"{path}: unknown section(s) {short_repr(unknown, 200)}; known: {sorted(known)}")
    policy_runs(data)  # validated here, so that every stage rejects a malformed list
    return data


def _profiles(raw: dict) -> dict[str, dict]:
    """The ``profiles`` section: named overlays, each a mapping of known sections."""
    profiles = raw.get("profiles")
    if profiles is None:
        return {}
    if not isinstance(profiles, dict):
        raise ConfigError(f"profiles must map profile names to section overlays, got {short_repr(profiles)}")
    for name, overlay in profiles.items():
        if overlay is None:
            continue
        if not isinstance(overlay, dict):
            raise ConfigError(f"profiles.{name} must map sections to keys, got {short_repr(overlay)}")
        unknown = sorted(map(str, set(overlay) - set(SECTIONS)))
        if unknown:
            raise ConfigError(
                f"profiles.{name}: unknown section(s) {short_repr(unknown, 200)}; known: {sorted(SECTIONS)}"
            )
    return {str(k): v or {} for k, v in profiles.items()}


def profile_overlay(raw: dict, profile: str) -> dict:
    """The overlay of ``--profile`` on ``raw`` (:func:`ckmtool.profiles.combine`: one profile, or
    several joined by ``+``, a later one's keys winning)."""
    try:
        return combine(_profiles(raw), profile)
    except UserError as exc:
        raise ConfigError(str(exc)) from None


def check_cep(cep_m: float, base: BaseParams, key: str) -> None:
    """Refuse a CEP larger than the scene (its longest horizontal side): reported positions would be
    noise, clipped to the walls, not a positioning error of the mission (``--cep 1e9``)."""
    limit = max(base.scenario.size_m[:2])
    if cep_m > limit:
        raise ConfigError(
            f"{key} = {cep_m:g} m is larger than the scene ({limit:g} m, base.scenario.size_m): "
            "a positioning error must be smaller than the mission area"
        )


def check_grid(field_arch, size_m) -> None:
    """Refuse field-CKM grids (``train_ckm.model.field``) of more than :data:`MAX_GRID_VALUES`
    learned values over a scene of extent ``size_m`` (cells too fine for the scene), before any
    tensor is allocated."""
    lx, ly = float(size_m[0]), float(size_m[1])
    nodes = sum((math.ceil(lx / c) + 1) * (math.ceil(ly / c) + 1) for c in field_arch.grid_cells_m)
    values = nodes * field_arch.grid_features
    if values > MAX_GRID_VALUES:
        raise ConfigError(
            f"train_ckm.model.field: grids of cells {list(field_arch.grid_cells_m)} m x "
            f"{field_arch.grid_features} features over a {lx:g} m x {ly:g} m scene hold {values:,} values, "
            f"more than {MAX_GRID_VALUES:,} (MAX_GRID_VALUES): use coarser grid_cells_m"
        )


def _cross_checks(base: BaseParams, section: str, stage) -> None:
    """Checks of a stage section against ``base`` (the scene's extent)."""
    if section == "train_policy":
        check_cep(stage.cep_m, base, "train_policy.cep_m")
        if stage.n_envs * stage.n_steps > MAX_ROLLOUT:
            raise ConfigError(
                f"train_policy: a roll-out of n_envs x n_steps = {stage.n_envs} x {stage.n_steps} "
                f"transitions is more than {MAX_ROLLOUT:,} (MAX_ROLLOUT)"
            )
    elif section == "train_ckm":
        check_cep(stage.model.cep_m, base, "train_ckm.model.cep_m")
        if stage.model.arch == "field":
            check_grid(stage.model.field, base.scenario.size_m)
    elif section == "eval_ckm":
        check_cep(max(stage.ceps_m), base, "eval_ckm.ceps_m")
    elif section == "evaluate":
        from ckmtool.runs import RunName

        for name in (*stage.policies, *stage.compensated, stage.dynamic_pec, stage.dynamic_os):
            cep_m = RunName.parse(name).cep_m
            if cep_m is not None:
                check_cep(cep_m, base, f"evaluate run {name}")


def _build_layer(merged: dict, section: str, where: str = "", base: BaseParams | None = None):
    """``(base, stage)`` of one merged mapping, cross-checked; errors are prefixed with ``where``
    (``base``: the ``base`` section already built from the same mapping)."""
    try:
        base = base or build(BaseParams, merged.get("base"), "base")
        stage = base if section == "base" else build(section_class(section), merged.get(section), section)
        _cross_checks(base, section, stage)
    except ConfigError as exc:
        raise ConfigError(f"{where}{exc}") from None
    except UserError as exc:  # a nested check of a library class (e.g. a scene parameter)
        raise ConfigError(f"{where}{section}: {exc}") from None
    return base, stage


def resolve(raw: dict, section: str, *, profile: str | None = None, overrides: dict | None = None):
    """Typed ``(base, section)`` parameters from a raw params mapping.

    ``profile`` overlays ``raw['profiles'][profile]`` on the sections; ``overrides`` maps dotted keys
    (``"gen_data.n_uav_positions"``, ``"base.seed"``) to values set on top (CLI flags).

    Every layer is validated on its own before it is merged (``base`` and ``section`` only): the top
    level, then the top level under each profile, so that a bad value cannot hide behind a profile
    that overrides it, nor a bad profile behind the one selected; then the overrides on top.
    """
    return resolver(raw, section, profile=profile)(overrides)


def resolver(raw: dict, section: str, *, profile: str | None = None):
    """:func:`resolve` in two steps: the layers of ``raw`` are validated here, once; the function
    returned resolves one set of ``overrides`` on top of them (a sweep resolves thousands)."""
    top = copy.deepcopy({k: v for k, v in raw.items() if k not in ("profiles", RUNS_KEY, SWEEPS_KEY)})
    profiles = _profiles(raw)
    chosen, merged = _build_layer(top, section), top
    for name, overlay in profiles.items():
        with_profile = deep_merge(top, overlay)
        built = _build_layer(with_profile, section, f"profiles.{name}: ")
        if name == profile:  # one profile: built once
            chosen, merged = built, with_profile
    if profile and profile not in profiles:  # several joined by +, or an unknown one (an error)
        merged = deep_merge(top, profile_overlay(raw, profile))
        chosen = _build_layer(merged, section, f"profile {profile}: ")
    merged = {k: merged[k] for k in ("base", section) if k in merged}  # all _build_layer reads

    def apply(overrides: dict | None = None):
        overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
        if not overrides:
            return chosen
        layer = dict(merged)  # copied on write: only the mappings on an override's path
        for dotted, value in overrides.items():
            keys = dotted.split(".")
            node = layer
            for depth, k in enumerate(keys[:-1]):
                child = node.get(k)
                if child is None:
                    child = {}
                elif not isinstance(child, dict):
                    raise ConfigError(f"{dotted}: {'.'.join(keys[: depth + 1])} is a value, not a section")
                node[k] = node = dict(child)
            node[keys[-1]] = copy.deepcopy(value)
        same_base = chosen[0] if not any(k.split(".")[0] == "base" for k in overrides) else None
        return _build_layer(layer, section, base=same_base)

    return apply
