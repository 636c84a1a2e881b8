"""Map architectures: what a CKM network is, as one protocol, and the registry of them by name.

A :class:`ckmtool.ckm.model.Ckm` holds one architecture object and asks it everything that differs
from one network to another; training (:func:`ckmtool.ckm.training.train_ckm`) does the same. The
gain a map predicts is always ::

    gain_db = base_db + label_mean_db + label_std_db * network(x)

with ``(x, base_db) = architecture.row_inputs(...)``: the network learns the standardised residual of
the gain above the fixed term ``base_db`` (0 dB for the paper's MLP, ``-FSPL(d)`` for the field CKM,
whose labels are therefore "relative to free space").

The built-in architectures are ``paper`` (:class:`ckmtool.ckm.model.CkmArchitecture`) and ``field``
(:class:`ckmtool.ckm.field.FieldArchitecture`). Another one is a class that follows
:class:`MapArchitecture` (most of it comes from :class:`ArchitectureDefaults`), registered with
:func:`register_architecture` (or, for a block of code, :func:`registered_architecture`):
``train_ckm.model.arch`` then accepts its name (the map is built with
the class's defaults) and :meth:`Ckm.load <ckmtool.ckm.model.Ckm.load>` rebuilds it from ``ckm.json``,
whose ``arch`` entry names it and whose ``architecture`` entry is its :meth:`~MapArchitecture.to_json`.
A folder of an architecture that is not registered is refused with one line.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
import torch
from torch import nn

from ckmtool.artifacts import ArtifactError
from ckmtool.errors import UserError
from ckmtool.predictor import noise_flag
from ckmtool.registry import Registry

MAX_EXTENT_M = 1.0e6
"""Largest scene extent in ``scene_sizes_m`` (1000 km), and largest length in ``architecture``. [m]"""
MAX_WIDTH = 1_000_000
"""Largest layer width, scene dimension, number of encoded boxes or grid features in ``architecture``."""
MAX_LAYERS = 1_000
"""Largest number of residual blocks, hidden layers or grid levels in ``architecture``."""
WIDE_LABEL_MEAN_DB = (-300.0, 300.0)
"""Range of ``label_mean_db`` of a map whose label may exceed 0 dB (a gain above a fixed term). [dB]"""
CKM_JSON_VERSION = 2
"""``ckm.json`` format version of an architecture that does not name its own: the layout with the
``arch`` entry (and ``frequency_hz`` where the map has one)."""


@runtime_checkable
class MapArchitecture(Protocol):
    """The shape of a CKM network and everything that depends on it.

    The network :meth:`build` returns is a ``torch.nn.Module`` with two methods:
    ``prepare(stack)``, the per-scene tensor of :meth:`stack` turned into what the rows need (once per
    call), and ``forward_rows(x, prepared, index=None) -> [n]``, the standardised residual of rows
    ``x [n, k]`` (row ``i`` of scene ``index[i]`` of the stack; ``None``: one scene for all rows).
    :class:`RowNet` wraps a module of the row inputs alone.
    """

    arch: ClassVar[str]
    """The architecture's name: ``train_ckm.model.arch`` and the ``arch`` entry of ``ckm.json``."""
    format_version: ClassVar[int]
    """``format_version`` of a ``ckm.json`` of this architecture; another is refused on load."""
    label_mean_db_range: ClassVar[tuple[float, float]]
    """Range of ``label_mean_db`` (the mean of ``gain - base_db`` over the training rows). [dB]"""
    needs_frequency: ClassVar[bool]
    """Whether the map needs the carrier frequency (``frequency_hz``) of its data."""
    one_extent: ClassVar[bool]
    """Whether the network is laid over one scene extent (a map of several extents is refused)."""
    config_section: ClassVar[str | None]
    """The ``train_ckm.model`` key that holds this architecture's shape; None: its defaults."""

    def build(self, size_m=None) -> nn.Module:
        """A freshly initialised network for a scene of extent ``size_m`` [m] (None: any; an
        untrained map). Uses torch's global RNG: seed it, or fork it, first."""
        ...

    def scene_inputs(self, scene) -> Any:
        """What the rows of ``scene`` need, computed once per scene (cached by ``scene_id``)."""
        ...

    def stack(self, scene_inputs) -> torch.Tensor | None:
        """The per-scene tensor of a list of :meth:`scene_inputs` (the network's ``prepare`` input)."""
        ...

    def row_inputs(self, uav_m, gu_m, flag, scene, prepared, frequency_hz=None) -> tuple:
        """The network inputs ``x [n, k]`` (float32) and the fixed gain term ``base_db [n]`` of UAV
        positions ``uav_m``, user positions ``gu_m`` (as reported) and noise flags ``flag`` (a scalar
        or ``[n]``) in ``scene``, whose :meth:`scene_inputs` are ``prepared``. [m, dB]"""
        ...

    def augment(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Training-time change of the row inputs of one epoch (in place allowed)."""
        ...

    def scene_misfit(self, scene) -> str | None:
        """Why an unseen scene of a trained extent cannot be served (``"has ... but ..."``), or None."""
        ...

    def describe_features(self) -> dict:
        """The ``features`` entry of ``ckm.json``: what the inputs are, in words."""
        ...

    def check_sizes(self, *, where: str) -> None:
        """Raise :class:`~ckmtool.artifacts.ArtifactError` when a size could not belong to a trained
        map (see :func:`check_limits`); the network is shaped from them before its weights are read."""
        ...

    def config_record(self) -> dict:
        """The entries this architecture adds to ``training.config`` (and the checkpoint fingerprint)."""
        ...

    def shape_summary(self) -> str:
        """The shape in a few words, for ``repr(ckm)``."""
        ...

    def to_json(self) -> dict:
        """The ``architecture`` entry of ``ckm.json`` (JSON values; tuples are written as lists)."""
        ...

    @classmethod
    def from_json(cls, d: dict) -> MapArchitecture:
        """The architecture of a ``ckm.json`` ``architecture`` entry (of :attr:`format_version`)."""
        ...


class ArchitectureDefaults:
    """Defaults of every :class:`MapArchitecture` member but ``arch``, :meth:`build` and
    :meth:`row_inputs`, for a frozen dataclass whose fields are its shape (a subclass)."""

    format_version: ClassVar[int] = CKM_JSON_VERSION
    label_mean_db_range: ClassVar[tuple[float, float]] = WIDE_LABEL_MEAN_DB
    needs_frequency: ClassVar[bool] = False
    one_extent: ClassVar[bool] = False
    config_section: ClassVar[str | None] = None

    def scene_inputs(self, scene) -> None:
        """Nothing per scene."""
        return None

    @staticmethod
    def stack(scene_inputs) -> None:
        """No per-scene tensor."""
        return None

    def augment(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """No augmentation (and no draw from ``rng``)."""
        return x

    def scene_misfit(self, scene) -> None:
        """Any scene of a trained extent."""
        return None

    def describe_features(self) -> dict:
        """The class's docstring, first line."""
        doc = (type(self).__doc__ or "").strip().splitlines()
        return {"inputs": doc[0] if doc else type(self).__name__}

    def check_sizes(self, *, where: str) -> None:
        """No limit beyond the class's own checks."""

    def config_record(self) -> dict:
        """``arch`` and the shape under the architecture's name."""
        return {"arch": self.arch, self.arch: self.to_json()}

    def shape_summary(self) -> str:
        """``key=value`` of every entry of :meth:`to_json`."""
        return ", ".join(f"{k}={v}" for k, v in self.to_json().items())

    def to_json(self) -> dict:
        """The dataclass's fields (``dataclasses.asdict``)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict):
        """The dataclass of ``d``'s entries, JSON lists back to tuples."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def takes_cep(arch) -> bool:
    """Whether a map of architecture ``arch`` takes the query's error scale as an input (a field map
    with ``error_input: cep``) rather than the paper's binary noise flag."""
    return getattr(arch, "error_input", "flag") == "cep"


def error_input_value(arch, kind: str, cep_m: float, convention: str, *, noisy: bool | None = None) -> float:
    """The error input of a ``kind`` map of architecture ``arch`` for positions of CEP ``cep_m``: the
    architecture's ``error_value`` (a field map: the noise flag or the CEP input), else the noise
    flag (:func:`ckmtool.predictor.noise_flag`) of positions that are ``noisy`` (default: CEP > 0)."""
    value = getattr(arch, "error_value", None)
    if value is None:
        return noise_flag(kind, cep_m > 0 if noisy is None else noisy)
    return value(kind, cep_m, convention)


class RowNet(nn.Module):
    """A network of the row inputs alone (no per-scene tensor): ``net(x [n, k])`` gives ``[n]`` or
    ``[n, 1]``. Its weights are named ``net.<name>`` in ``model.pt``."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def prepare(self, stack) -> None:
        return None

    def forward_rows(self, x: torch.Tensor, prepared=None, index=None) -> torch.Tensor:
        return self.net(x).reshape(len(x))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_rows(x)


def check_limits(where: str, *, widths: dict, layers: dict) -> None:
    """Refuse a width above :data:`MAX_WIDTH` or a layer count above :data:`MAX_LAYERS` (one
    :class:`~ckmtool.artifacts.ArtifactError` naming the ``architecture`` entry)."""
    for name, value in widths.items():
        if value > MAX_WIDTH:
            raise ArtifactError(f"{where}: ckm.json architecture {name} = {value} is above {MAX_WIDTH}")
    for name, value in layers.items():
        if value > MAX_LAYERS:
            raise ArtifactError(
                f"{where}: ckm.json architecture {name} has {value} layers, above {MAX_LAYERS}"
            )


# ------------------------------------------------------------------------------------------ registry
_MEMBERS = (
    "arch",
    "build",
    "scene_inputs",
    "stack",
    "row_inputs",
    "augment",
    "scene_misfit",
    "describe_features",
    "check_sizes",
    "config_record",
    "shape_summary",
    "to_json",
    "from_json",
    "format_version",
    "label_mean_db_range",
    "needs_frequency",
    "one_extent",
    "config_section",
)
"""The members of :class:`MapArchitecture` a registered class must have."""


def _check_architecture(cls) -> None:
    name = getattr(cls, "arch", None)
    if not isinstance(name, str) or not name or len(name.split()) != 1 or name != name.strip():
        raise UserError(f"a map architecture needs a name (class attribute arch, one word), got {name!r}")
    missing = [m for m in _MEMBERS if not hasattr(cls, m)]
    if missing:
        raise UserError(f"map architecture {name!r} lacks {', '.join(missing)} (MapArchitecture)")


_REGISTRY: Registry[type] = Registry("map architecture", lambda cls: cls.arch, _check_architecture)


def register_architecture(cls: type, *, builtin: bool = False) -> type:
    """Make the :class:`MapArchitecture` class ``cls`` known by its name ``cls.arch``; returns it (a
    class decorator). ``train_ckm.model.arch`` then accepts the name and :meth:`Ckm.load
    <ckmtool.ckm.model.Ckm.load>` reads its folders. ``builtin``: one of ckmtool's own (``paper``,
    ``field``), which cannot be unregistered.

    Raises
    ------
    UserError
        No name (``arch``, one word), a member of :class:`MapArchitecture` missing, or a name that is
        registered already.
    """
    return _REGISTRY.add(cls, builtin=builtin)


def unregister_architecture(name: str) -> type:
    """Remove an architecture added by :func:`register_architecture`; returns its class (the
    built-in ones stay). A map folder of it no longer loads (one error line)."""
    return _REGISTRY.remove(name)


def registered_architecture(cls: type):
    """``with registered_architecture(cls):`` the architecture is registered inside the block only."""
    return _REGISTRY.registered(cls)


def architecture_names() -> tuple[str, ...]:
    """The registered architectures' names, in the order of registration (the built-ins first)."""
    return tuple(_REGISTRY)


def find_architecture(name: str) -> type | None:
    """The class registered as ``name``, or None."""
    return _REGISTRY.get(name)


def architecture_class(name: str) -> type:
    """The class registered as ``name``, or one :class:`~ckmtool.errors.UserError` naming the known ones."""
    return _REGISTRY.require(name, "arch must be one of {known}, got {name}")
