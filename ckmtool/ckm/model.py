"""The CKM network (residual MLP) and the :class:`Ckm` object that binds it to its metadata.

Network (paper, Sec. III-A: "multiple residual blocks, consisting of Dense layers with ReLU
activations, Batch Normalization, and shortcut connections ... The final output layer ... produces
a single value"):

    scene encoding [E] --Linear--> [scene_dim]            (projected once per scene)
    [7 position/flag inputs, projected scene] --Linear--> [width]
    n_blocks x ( Linear -> BatchNorm1d -> ReLU -> Linear -> BatchNorm1d, + shortcut, ReLU )
    Linear --> [1]    (standardised gain; de-standardised with the stored label mean/std)

**(choice)** The scene encoding (560 values with the default 64 building and 48 plant slots) goes
through its own Linear layer of ``scene_dim`` (default 32) outputs before the concatenation. Since
the encoding is constant within a scene, this is a rank-``scene_dim`` factorisation of the scene
part of the first layer: it cuts that part's weights from 560 x 256 to 560 x 32 + 32 x 256, keeps
the 7 position inputs from being drowned by 560 mostly constant ones at initialisation, and lets
inference project the scene once per call instead of once per row. ``scene_dim = 0`` concatenates
the raw encoding instead; ``max_buildings = max_plants = 0`` gives the paper's bare 7-input model.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ckmtool.artifacts import (
    NUMBER,
    OBJECT,
    SEED,
    SIZE_M,
    TEXT,
    ArtifactError,
    Shape,
    atomic_write_bytes,
    check_entries,
    check_seal,
    file_sha256,
    make_dirs,
    optional,
    refuse_linked_files,
    seal,
)
from ckmtool.ckm.architecture import (
    MAX_EXTENT_M,
    WIDE_LABEL_MEAN_DB,
    ArchitectureDefaults,
    MapArchitecture,
    architecture_names,
    check_limits,
    error_input_value,
    find_architecture,
    register_architecture,
)
from ckmtool.ckm.features import (
    N_GEOMETRY_FEATURES,
    N_POSITION_FEATURES,
    encoding_length,
    encoding_overflow,
    position_features,
    scene_encoding,
)
from ckmtool.ckm.field import FieldArchitecture, _check_int
from ckmtool.errors import UserError
from ckmtool.positioning import CONVENTIONS, error_sigma_m, gauss_hermite_2d
from ckmtool.predictor import DEFAULT_CONTEXT, QueryContext

FORMAT = "ckmtool.ckm"
KINDS = ("robust", "plain")
ARCHS = ("paper", "field")
"""The built-in CKM architectures: ``paper`` (the residual MLP, this module) and ``field``
(ckmtool.ckm.field), registered in this order when this module is imported. A literal, read without
importing torch (``ckmtool.pipeline.params_doc``); the registry
(:func:`ckmtool.ckm.architecture.architecture_names`) holds them and any architecture registered since."""
PREDICT_BATCH_ROWS = 8192
"""Rows per forward pass in :meth:`Ckm.predict_gain_db`: bounds memory, and activations of this many
rows stay in cache (on one CPU thread 8192 rows ran 1.7x faster than 65536, benchmarks/ckm_inference.py)."""


@dataclass(frozen=True)
class CkmArchitecture(ArchitectureDefaults):
    """Shape of the ``paper`` CKM network (residual MLP) and of its scene encoding, a
    :class:`ckmtool.ckm.architecture.MapArchitecture`."""

    # class attributes, not fields (no annotation): the architecture protocol
    arch = "paper"
    format_version = 1  # the original ckm.json layout, plus the arch key
    label_mean_db_range = (-300.0, 0.0)  # the label is the gain of a passive channel (below 0 dB)
    needs_frequency = False
    one_extent = False  # positions are normalised by each scene's extent
    config_section = "architecture"

    width: int = 256
    """Hidden width of the residual MLP."""
    n_blocks: int = 3
    """Number of residual blocks."""
    scene_dim: int = 32
    """Outputs of the scene-encoding projection; 0 feeds the raw encoding to the first layer."""
    max_buildings: int = 64
    """Building slots in the scene encoding (extra buildings are dropped, shortest first)."""
    max_plants: int = 48
    """Plant slots in the scene encoding (extra plants are dropped, smallest first)."""
    geometry_features: bool = True
    """Append log-distance, horizontal distance and elevation sine to the paper's 7 inputs (choice)."""

    def __post_init__(self):
        _check_int("width", self.width, 1)
        _check_int("n_blocks", self.n_blocks, 1)
        for name in ("scene_dim", "max_buildings", "max_plants"):
            _check_int(name, getattr(self, name), 0)

    @property
    def n_position_features(self) -> int:
        """Position inputs: the paper's 7, plus 3 derived link features with ``geometry_features``."""
        return N_POSITION_FEATURES + (N_GEOMETRY_FEATURES if self.geometry_features else 0)

    @property
    def encoding_dim(self) -> int:
        """Length E of the scene encoding."""
        return encoding_length(self.max_buildings, self.max_plants)

    def build(self, size_m=None) -> ResidualMlp:
        """A freshly initialised network (uses torch's global RNG: seed it, or fork it, first).

        ``size_m`` is not needed (positions are normalised in the features); it is accepted so that
        every architecture builds alike (:meth:`FieldArchitecture.build` needs it).
        """
        return ResidualMlp(
            self.encoding_dim,
            width=self.width,
            n_blocks=self.n_blocks,
            scene_dim=self.scene_dim,
            n_position=self.n_position_features,
        )

    # -------------------------------------------------------------- the architecture protocol
    def scene_inputs(self, scene) -> np.ndarray:
        """What the rows of ``scene`` need: its fixed-length encoding ``[E]``."""
        return scene_encoding(scene, self.max_buildings, self.max_plants)

    @staticmethod
    def stack(scene_inputs) -> torch.Tensor:
        """The scene encodings ``[s, E]`` the network projects (:meth:`ResidualMlp.prepare`)."""
        return torch.from_numpy(np.stack(list(scene_inputs)))

    def row_inputs(self, uav_m, gu_m, flag, scene, prepared, frequency_hz=None):
        """Position features ``[n, 7 or 10]`` (float32) and the fixed gain term ``[n]`` (0 dB here)."""
        pos = position_features(uav_m, gu_m, flag, scene.size_m, geometry=self.geometry_features)
        return pos, np.zeros(len(pos))

    def augment(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """No training-time augmentation (and no draw from ``rng``)."""
        return x

    def scene_misfit(self, scene) -> str | None:
        """A scene of more buildings or plants than the encoding has slots (the map would see a
        truncated city), or None."""
        over_b, over_p = encoding_overflow(scene, self.max_buildings, self.max_plants)
        if self.encoding_dim and (over_b or over_p):
            return (
                f"has {scene.n_buildings} buildings and {len(scene.plants)} plants but the CKM encodes "
                f"at most {self.max_buildings} and {self.max_plants}"
            )
        return None

    def describe_features(self) -> dict:
        """The ``features`` entry of ``ckm.json``: normalised positions and the scene encoding."""
        return {
            "positions": "uav_xyz / size_m, gu_xyz / size_m, noise flag",
            "scene_encoding": "boxes / (Lx, Ly, Lx, Ly, Lz), sorted by (x_min, y_min), zero-padded",
            "encoding_dim": self.encoding_dim,
        }

    def check_sizes(self, *, where: str) -> None:
        """Widths and residual blocks (:data:`~ckmtool.ckm.architecture.MAX_WIDTH`, ``MAX_LAYERS``)."""
        widths = {k: getattr(self, k) for k in ("width", "scene_dim", "max_buildings", "max_plants")}
        check_limits(where, widths=widths, layers={"n_blocks": self.n_blocks})

    def config_record(self) -> dict:
        """The shape's fields at the top of ``training.config``, without ``arch``: the layout written
        before the architecture was nested and before ``arch`` existed (paper checkpoints still resume)."""
        return self.to_json()

    def shape_summary(self) -> str:
        return f"width={self.width}, n_blocks={self.n_blocks}"

    @classmethod
    def from_json(cls, d: dict) -> CkmArchitecture:
        """The shape of a ``ckm.json``; one without ``geometry_features`` predates them (the paper's 7 inputs)."""
        return cls(**{"geometry_features": False, **d})


for _builtin in (CkmArchitecture, FieldArchitecture):  # the order of ARCHS
    register_architecture(_builtin, builtin=True)


class ResidualBlock(nn.Module):
    """Linear -> BN -> ReLU -> Linear -> BN, plus the input (identity shortcut), then ReLU."""

    def __init__(self, width: int):
        super().__init__()
        self.fc1 = nn.Linear(width, width)
        self.bn1 = nn.BatchNorm1d(width)
        self.fc2 = nn.Linear(width, width)
        self.bn2 = nn.BatchNorm1d(width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = torch.relu(self.bn1(self.fc1(x)))
        return torch.relu(self.bn2(self.fc2(h)) + x)


class ResidualMlp(nn.Module):
    """Residual MLP from CKM features to the standardised gain (see module docstring)."""

    def __init__(
        self,
        encoding_dim: int,
        *,
        width: int = 256,
        n_blocks: int = 3,
        scene_dim: int = 32,
        n_position: int = N_POSITION_FEATURES,
    ):
        super().__init__()
        self.encoding_dim = int(encoding_dim)
        self.n_position = int(n_position)
        use_proj = scene_dim > 0 and encoding_dim > 0
        self.scene_proj = nn.Linear(encoding_dim, scene_dim) if use_proj else None
        scene_width = scene_dim if use_proj else encoding_dim
        self.input = nn.Linear(self.n_position + scene_width, width)
        self.blocks = nn.Sequential(*[ResidualBlock(width) for _ in range(n_blocks)])
        self.head = nn.Linear(width, 1)

    def project_scene(self, encoding: torch.Tensor) -> torch.Tensor:
        """Scene encodings ``[s, E]`` -> what the first layer sees ``[s, scene_dim]`` (or ``[s, E]``)."""
        return encoding if self.scene_proj is None else self.scene_proj(encoding)

    def forward_projected(
        self, pos: torch.Tensor, scene: torch.Tensor, index: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Standardised gain ``[n]`` from position features ``[n, 7]`` and projected scenes.

        ``scene`` is ``[s, ·]`` from :meth:`project_scene`; row ``i`` uses ``scene[index[i]]``, or
        the single row of ``scene`` when ``index`` is None (one scene for the whole batch).
        """
        if index is not None:
            scene = scene[index]
        elif scene.shape[0] != pos.shape[0]:
            scene = scene.expand(pos.shape[0], -1)
        h = self.input(torch.cat([pos, scene], dim=1))
        return self.head(self.blocks(h)).squeeze(1)

    def prepare(self, encodings: torch.Tensor) -> torch.Tensor:
        """The architecture-neutral name of :meth:`project_scene` (see ``ckmtool.ckm.training``)."""
        return self.project_scene(encodings)

    def forward_rows(self, x: torch.Tensor, prepared: torch.Tensor, index: torch.Tensor | None = None):
        """The architecture-neutral name of :meth:`forward_projected`."""
        return self.forward_projected(x, prepared, index)

    def forward_parts(
        self, pos: torch.Tensor, encoding: torch.Tensor, index: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Like :meth:`forward_projected`, with raw scene encodings ``[s, E]``."""
        return self.forward_projected(pos, self.project_scene(encoding), index)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Standardised gain ``[n]`` from the flat features ``[n, 7 + E]`` of ``build_features``."""
        pos, enc = x[:, : self.n_position], x[:, self.n_position :]
        if enc.shape[1] != self.encoding_dim:
            raise UserError(
                f"features need {self.n_position} + {self.encoding_dim} columns, got {x.shape[1]}"
            )
        return self.forward_projected(pos, self.project_scene(enc), torch.arange(len(x)))


def state_dict_hash(state: dict) -> str:
    """Content hash of a state dict (names, shapes and values)."""
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().cpu().contiguous()
        h.update(f"{name}:{tuple(t.shape)}:{t.dtype}|".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()[:16]


# ------------------------------------------------------------------ ckm.json: entries and ranges
LABEL_STD_DB = 300.0
"""Largest ``label_std_db``: a spread of gains wider than the whole gain range is no data set's. [dB]"""
MAX_CEP_M = 1.0e5
"""Largest ``cep_m`` of a CKM (100 km, more than any scene). [m]"""
MAX_FREQUENCY_HZ = 1.0e12
"""Largest carrier ``frequency_hz`` (1 THz). [Hz]"""
# the largest scene extent (MAX_EXTENT_M) and the bounds of the architecture's sizes (MAX_WIDTH,
# MAX_LAYERS) are in ckmtool.ckm.architecture, the smallest grid cell (MIN_GRID_CELL_M) in ckmtool.ckm.field


INFO_ENTRIES = {
    "format": TEXT,
    "format_version": Shape("an integer", lambda v: isinstance(v, int) and not isinstance(v, bool)),
    "arch": TEXT,
    "kind": TEXT,
    "cep_m": NUMBER,
    "convention": TEXT,
    "architecture": OBJECT,
    "features": OBJECT,
    "label_mean_db": NUMBER,
    "label_std_db": NUMBER,
    "scene_ids": Shape(
        "a list of strings", lambda v: isinstance(v, list) and all(isinstance(s, str) for s in v)
    ),
    "scene_sizes_m": Shape(
        f"a list of {SIZE_M.name}", lambda v: isinstance(v, list) and all(SIZE_M.test(s) for s in v)
    ),
    "data_hash": TEXT,
    "training": {
        "config": OBJECT,
        "source": {
            "data_file": TEXT,
            "data_sha256": TEXT,
            "split_seed": SEED,
            "train_seed": SEED,
            "split_fractions": Shape(
                "three shares in (0, 1] [train, validation, test]",
                lambda v: (
                    isinstance(v, list) and len(v) == 3 and all(NUMBER.test(x) and 0 < x <= 1 for x in v)
                ),
            ),
            "init_from": optional(TEXT),
        },
    },
    "frequency_hz": optional(NUMBER),
    "model_sha256": TEXT,
    "info_sha256": TEXT,
}
"""The entries of ``ckm.json`` and their shapes (:func:`check_info`); ``training.source`` is what
train-ckm records of the data set (read by :func:`ckmtool.knowledge.load_ckm` and eval-ckm)."""
INFO_REQUIRED = ("architecture", "label_mean_db", "label_std_db", "kind", "cep_m", "convention")
INFO_REQUIRED += ("scene_ids", "scene_sizes_m", "data_hash", "training")
"""What a ``ckm.json`` must hold (besides ``format``, ``format_version``, ``model_sha256``)."""


def check_info(meta: dict, *, where: str) -> dict:
    """``meta``, a ``ckm.json`` object, if its entries have their shapes and make physical sense, else
    one :class:`~ckmtool.artifacts.ArtifactError` naming the entry and its range.

    Every number is finite; ``label_mean_db`` lies in the ``label_mean_db_range`` of its architecture
    (the widest, :data:`~ckmtool.ckm.architecture.WIDE_LABEL_MEAN_DB`, for one not registered),
    ``label_std_db`` in (0, :data:`LABEL_STD_DB`] dB, ``cep_m`` in [0, :data:`MAX_CEP_M`] m, each
    scene extent in (0, :data:`MAX_EXTENT_M`] m, ``frequency_hz`` in (0, :data:`MAX_FREQUENCY_HZ`] Hz;
    ``kind`` is one of :data:`KINDS`, ``convention`` a known CEP convention. The sizes of
    ``architecture`` are checked by :func:`check_architecture` once it is built.
    """
    check_entries(meta, INFO_ENTRIES, where=where, what="ckm.json", required=INFO_REQUIRED)
    arch = meta.get("arch", CkmArchitecture.arch)  # a ckm.json without arch predates the field CKM

    def refuse(name: str, rule: str) -> None:
        raise ArtifactError(f"{where}: ckm.json entry {name!r} = {meta[name]!r} {rule}")

    if meta["kind"] not in KINDS:
        refuse("kind", f"is not a CKM kind (one of {', '.join(KINDS)})")
    if meta["convention"] not in CONVENTIONS:
        refuse("convention", f"is not a CEP convention (one of {', '.join(CONVENTIONS)})")
    cls = find_architecture(arch)
    low, high = cls.label_mean_db_range if cls is not None else WIDE_LABEL_MEAN_DB
    if not low <= meta["label_mean_db"] <= high:
        refuse("label_mean_db", f"is outside [{low:g}, {high:g}] dB, the gains of a {arch} CKM's labels")
    if not 0 < meta["label_std_db"] <= LABEL_STD_DB:
        refuse("label_std_db", f"is outside (0, {LABEL_STD_DB:g}] dB")
    if not 0 <= meta["cep_m"] <= MAX_CEP_M:
        refuse("cep_m", f"is outside [0, {MAX_CEP_M:g}] m")
    if any(v > MAX_EXTENT_M for size in meta["scene_sizes_m"] for v in size):
        refuse("scene_sizes_m", f"has an extent above {MAX_EXTENT_M:g} m")
    freq = meta.get("frequency_hz")
    if freq is not None and not 0 < freq <= MAX_FREQUENCY_HZ:
        refuse("frequency_hz", f"is outside (0, {MAX_FREQUENCY_HZ:g}] Hz")
    return meta


def check_architecture(arch: MapArchitecture, *, where: str) -> None:
    """Refuse an architecture whose sizes could not belong to a trained map (its
    :meth:`~ckmtool.ckm.architecture.MapArchitecture.check_sizes`, e.g. a width above
    :data:`~ckmtool.ckm.architecture.MAX_WIDTH`): the network is shaped from them before its weights
    are compared with ``model.pt``."""
    arch.check_sizes(where=where)


def _check_fits(arch, sizes, state, *, where: str) -> None:
    """Refuse weights (a state dict) whose names or shapes differ from those of ``arch``'s network,
    compared on torch's ``meta`` device (no memory allocated) before the network is built."""
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ArtifactError(f"{where}: model.pt is not a state dict of tensors")
    with torch.device("meta"):
        shaped = arch.build(tuple(sizes[0]) if sizes else None)
    want = {k: tuple(v.shape) for k, v in shaped.state_dict().items()}
    got = {k: tuple(v.shape) for k, v in state.items()}
    if want != got:
        odd = sorted(set(want) ^ set(got)) or sorted(k for k in want if want[k] != got[k])
        raise ArtifactError(
            f"{where}: the weights in model.pt do not fit the architecture in ckm.json "
            f"(first difference: {odd[0]})"
        )


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


class Ckm:
    """A channel knowledge map: the trained network plus everything needed to use and trust it.

    Parameters
    ----------
    architecture : MapArchitecture
        Network (and scene-input) shape (:mod:`ckmtool.ckm.architecture`): ``paper``
        (:class:`CkmArchitecture`, the residual MLP), ``field`` (:mod:`ckmtool.ckm.field`) or a
        registered one.
    model : torch.nn.Module, optional
        The network; a fresh (untrained) one is built when omitted.
    label_mean_db, label_std_db : float
        Label standardisation: ``gain_db = base + mean + std * network output``, with ``base`` the
        architecture's fixed term (0 for ``paper``, ``-FSPL(d)`` for ``field``). [dB]
    kind : {'robust', 'plain'}
        ``robust``: trained with CEP noise on half of the inputs (flag = 1); ``plain``: clean inputs
        only (the paper's "ordinary CKM"), whose predictions ignore the flag (always 0).
    cep_m, convention : float, str
        Positioning-error model used in training (robust) or for the noisy validation score (plain).
    scene_ids : sequence of str
        ``Scene.scene_id`` of every scene in the training and validation data.
    scene_sizes_m : sequence of [3] floats
        Scene extents seen in training (positions are normalised by them; a ``field`` CKM's grids
        cover exactly one extent). [m]
    data_hash : str
        Hash of the training and validation tables.
    training : dict
        Training parameters and results (config, seed, epochs run, best scores, ...).
    frequency_hz : float, optional
        Carrier frequency of the training data; required by an architecture that ``needs_frequency``
        (``field``: free-space term and Fresnel scale of its city features). [Hz]
    """

    def __init__(
        self,
        architecture: MapArchitecture | None = None,
        model: torch.nn.Module | None = None,
        *,
        label_mean_db: float = 0.0,
        label_std_db: float = 1.0,
        kind: str = "plain",
        cep_m: float = 0.0,
        convention: str = "paper",
        scene_ids=(),
        scene_sizes_m=(),
        data_hash: str = "",
        training: dict | None = None,
        frequency_hz: float | None = None,
    ):
        self.architecture = architecture or CkmArchitecture()
        if not isinstance(self.architecture, MapArchitecture):
            raise UserError(
                f"unknown CKM architecture {type(self.architecture).__name__} (not a MapArchitecture)"
            )
        if kind not in KINDS:
            raise UserError(f"unknown CKM kind {kind!r}; choose one of {', '.join(KINDS)}")
        if convention not in CONVENTIONS:
            raise UserError(f"unknown CEP convention {convention!r}; choose one of {', '.join(CONVENTIONS)}")
        if not (np.isfinite(label_std_db) and label_std_db > 0 and np.isfinite(label_mean_db)):
            raise UserError(
                f"label normalisation must be finite with std > 0, got {label_mean_db}, {label_std_db}"
            )
        self.scene_sizes_m = tuple(sorted({tuple(float(v) for v in s) for s in scene_sizes_m}))
        arch = self.architecture
        if arch.needs_frequency and (
            frequency_hz is None or not np.isfinite(frequency_hz) or frequency_hz <= 0
        ):
            raise UserError(f"a {self.arch} CKM needs its carrier frequency_hz > 0, got {frequency_hz!r}")
        if arch.one_extent and len(self.scene_sizes_m) > 1:
            raise UserError(
                f"a {self.arch} CKM's grids cover one scene extent, got {[list(s) for s in self.scene_sizes_m]}"
            )
        self.frequency_hz = None if frequency_hz is None else float(frequency_hz)
        self.model = model if model is not None else self.architecture.build(self.grid_size_m)
        self.model.eval()
        self.label_mean_db = float(label_mean_db)
        self.label_std_db = float(label_std_db)
        self.kind = kind
        self.cep_m = float(cep_m)
        self.convention = convention
        self.scene_ids = tuple(sorted(set(scene_ids)))
        self.data_hash = data_hash
        self.training = dict(training or {})
        self._scenes: dict[str, tuple] = {}

    @property
    def arch(self) -> str:
        """Architecture name (``"paper"``, ``"field"`` or a registered one)."""
        return self.architecture.arch

    @property
    def grid_size_m(self) -> tuple[float, float, float] | None:
        """The scene extent the network was built for (the only one of a ``one_extent`` map). [m]"""
        return self.scene_sizes_m[0] if self.scene_sizes_m else None

    # ------------------------------------------------------------------ scenes
    def trained_on(self, scene) -> bool:
        """Whether ``scene`` (by content hash) was in the training or validation data."""
        return scene.scene_id in self.scene_ids

    def check_compatible(self, scene, *, require_trained: bool = False) -> None:
        """Raise ``ValueError`` when this CKM cannot be trusted on ``scene``.

        A scene seen in training is always fine. Otherwise the scene is refused when its extent
        differs from every training scene's (positions would be normalised differently, and a field
        CKM's grids would not cover it), or when the architecture cannot serve it (``scene_misfit``:
        for a ``paper`` CKM, more buildings or plants than the encoding has slots, so the map would see
        a truncated city; a ``field`` CKM computes its city features from any number of boxes). An
        unseen scene that fits is accepted
        (the map then generalises), unless ``require_trained`` is set: callers that must refuse "a
        CKM from another scene or data set" pass ``require_trained=True``.
        """
        if self.trained_on(scene):
            return
        trained = ", ".join(self.scene_ids) or "none"
        if require_trained:
            raise UserError(f"CKM was not trained on scene {scene.scene_id} (trained on: {trained})")
        size = tuple(float(v) for v in scene.size_m)
        if self.scene_sizes_m and size not in self.scene_sizes_m:
            raise UserError(
                f"scene {scene.scene_id} has size {size} m but the CKM was trained on sizes "
                f"{list(self.scene_sizes_m)} m"
            )
        misfit = self.architecture.scene_misfit(scene)
        if misfit:
            raise UserError(
                f"scene {scene.scene_id} {misfit}, and it was not trained on this scene (trained on: {trained})"
            )

    def _scene_inputs(self, scene) -> tuple:
        """``(per-scene inputs, their stack for the network)`` of ``scene``, checked and cached by id."""
        key = scene.scene_id
        hit = self._scenes.get(key)
        if hit is None:
            self.check_compatible(scene)
            prepared = self.architecture.scene_inputs(scene)
            hit = (prepared, self.architecture.stack([prepared]))
            if len(self._scenes) >= 64:  # a handful of scenes in practice; bound it anyway
                self._scenes.clear()
            self._scenes[key] = hit
        return hit

    # ------------------------------------------------------------------ inference
    @property
    def name(self) -> str:
        """Method name of the map (:class:`ckmtool.predictor.GainPredictor`): its kind."""
        return self.kind

    def error_value(self, cep_m: float) -> float:
        """The map's error input for positions of CEP ``cep_m`` (0: exact): the architecture's
        ``error_value`` (a field map's CEP input), else the noise flag
        (:func:`ckmtool.predictor.noise_flag`)."""
        return error_input_value(self.architecture, self.kind, cep_m, self.convention)

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """Predicted channel gain for UAV-GU position pairs in ``ctx.scene``. [dB, n]

        The :class:`ckmtool.predictor.GainPredictor` call of a bare CKM.

        Parameters
        ----------
        uav_m : array_like [n, 3] or [3]
            UAV positions (one position is broadcast). [m]
        gu_m : array_like [n, 3] or [3]
            Ground-user positions as known to the UAV (true or reported). [m]
        ctx : QueryContext
            ``ctx.scene`` is the city (required); what the map needs of it (the paper encoding, or
            the field CKM's prepared boxes) is computed once and cached by ``scene_id``, and a scene
            the CKM cannot be trusted on raises ``ValueError`` (see :meth:`check_compatible`).
            ``ctx.cep_m`` sets the error input (:meth:`error_value`: a robust field map's CEP
            input, or the noise flag, 1 when ``gu_m`` is a noisy fix and the map is robust; a
            ``plain`` CKM never saw either in training and always gets 0).
        """
        scene = ctx.scene
        if scene is None:
            raise UserError("Ckm.predict_gain_db needs the city: pass ctx=QueryContext(scene=...)")
        if self.exact_serves(ctx.cep_m):
            return self._exact_average_db(uav_m, gu_m, scene, float(ctx.cep_m))
        return self._network_db(self.model, uav_m, gu_m, self.error_value(ctx.cep_m), scene)

    def _network_db(self, net, uav_m, gu_m, flag, scene) -> np.ndarray:
        """The gain [dB] that network ``net`` (the map's, or its exact part) predicts for the rows."""
        prepared, stack = self._scene_inputs(scene)
        x, base_db = self.architecture.row_inputs(uav_m, gu_m, flag, scene, prepared, self.frequency_hz)
        x = torch.from_numpy(x)
        out = np.empty(len(x), dtype=np.float64)
        if net.training:
            net.eval()
        with torch.inference_mode():
            proj = net.prepare(stack)
            for start in range(0, len(x), PREDICT_BATCH_ROWS):
                chunk = x[start : start + PREDICT_BATCH_ROWS]
                out[start : start + len(chunk)] = net.forward_rows(chunk, proj).numpy()
        return out * self.label_std_db + self.label_mean_db + base_db

    # ------------------------------------------------------------------ the exact-position part
    @property
    def exact_max_cep_m(self) -> float | None:
        """The largest query CEP [m, the map's convention] its exact part serves (``field.exact_average``
        of a robust map; -1 before its validation users chose), None without one."""
        if self.kind != "robust" or getattr(self.model, "exact", None) is None:
            return None
        return float(self.model.exact_max_cep_m)

    def exact_serves(self, cep_m: float) -> bool:
        """Whether a query at ``cep_m`` is answered by the exact part's average over the error."""
        limit = self.exact_max_cep_m
        return limit is not None and float(cep_m) <= limit

    def _exact_average_db(self, uav_m, gu_m, scene, cep_m: float) -> np.ndarray:
        """The exact-position network's gain averaged over the position error of a report at CEP
        ``cep_m``. [dB, n]

        ``E[G(q, w + n)]``, ``n ~ N(0, sigma^2 I)`` horizontally (``sigma`` of the map's
        convention), by the Gauss-Hermite product rule of ``field_quadrature`` nodes per axis (as the
        field's own average), each node clipped to the scene; a node inside a building keeps its
        weight (docs/ckm.md, "Exact-position part"). CEP 0 reads the network at the report itself.
        """
        gu = np.asarray(gu_m, dtype=np.float64).reshape(-1, 3)
        uav = np.asarray(uav_m, dtype=np.float64).reshape(-1, 3)
        n = max(len(gu), len(uav))
        gu, uav = np.broadcast_to(gu, (n, 3)), np.broadcast_to(uav, (n, 3))
        sigma = error_sigma_m(cep_m, self.convention) if cep_m > 0 else 0.0
        if sigma == 0.0:
            return self._network_db(self.model.exact, uav, gu, 0.0, scene)
        nodes, weights = gauss_hermite_2d(self.architecture.field_quadrature)
        k = len(weights)
        pts = np.repeat(gu[:, None, :], k, axis=1)
        pts[:, :, :2] += sigma * nodes[None]
        pts[:, :, :2] = np.clip(pts[:, :, :2], 0.0, np.asarray(scene.size_m[:2], dtype=np.float64))
        gain = self._network_db(self.model.exact, np.repeat(uav, k, axis=0), pts.reshape(-1, 3), 0.0, scene)
        return gain.reshape(n, k) @ weights

    # ------------------------------------------------------------------ persistence
    def metadata(self) -> dict:
        """Everything in ``ckm.json`` except the weights' file hash."""
        arch = self.architecture
        meta = {
            "format": FORMAT,
            "format_version": arch.format_version,
            "arch": self.arch,
            "kind": self.kind,
            "cep_m": self.cep_m,
            "convention": self.convention,
            "architecture": arch.to_json(),
            "features": arch.describe_features(),
            "label_mean_db": self.label_mean_db,
            "label_std_db": self.label_std_db,
            "scene_ids": list(self.scene_ids),
            "scene_sizes_m": [list(s) for s in self.scene_sizes_m],
            "data_hash": self.data_hash,
            "training": self.training,
            "weights_hash": state_dict_hash(self.model.state_dict()),
            "torch_version": torch.__version__,
        }
        if self.frequency_hz is not None:
            meta["frequency_hz"] = self.frequency_hz
        return meta

    def save(self, directory: str | Path) -> Path:
        """Write ``model.pt`` (state_dict) and ``ckm.json`` (metadata) into ``directory``; atomic per file.

        ``ckm.json`` is written last and records the SHA-256 of ``model.pt``, so a directory whose
        two files do not belong together is refused by :meth:`load`; it is sealed (its own SHA-256,
        ``info_sha256``), so an edited one is refused too. A map whose metadata makes no physical
        sense (:func:`check_info`, e.g. ``label_mean_db = 1e308``) is refused before anything is written.
        """
        check_info(self.metadata(), where=f"CKM {directory}")
        check_architecture(self.architecture, where=f"CKM {directory}")
        directory = make_dirs(directory)
        model_path = directory / "model.pt"
        # Serialised in memory: torch.save to a path names the zip's records after that (temporary,
        # random) file name, so the bytes and model_sha256 would differ from run to run.
        buffer = io.BytesIO()
        torch.save(self.model.state_dict(), buffer)
        atomic_write_bytes(model_path, lambda p: p.write_bytes(buffer.getvalue()))
        meta = seal(self.metadata() | {"model_sha256": file_sha256(model_path)})
        atomic_write_bytes(directory / "ckm.json", lambda p: p.write_text(json.dumps(meta, indent=2) + "\n"))
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> Ckm:
        """Load a CKM written by :meth:`save` (of any registered architecture, from ``ckm.json``).

        Anything else raises ``ValueError`` with one clear line: a folder holding a symbolic link, an
        architecture that is not registered (:func:`~ckmtool.ckm.architecture.register_architecture`), a
        ``ckm.json`` without its seal (written by an older ckmtool: retrain), edited (it does not
        match its ``info_sha256``) or out of physical sense (:func:`check_info`), weights of another
        shape. The weights are read with ``weights_only=True`` (no code runs) after their SHA-256
        matched the one in ``ckm.json``, and the network is built only once their shapes matched it.
        """
        directory = Path(directory)
        meta_path, model_path = directory / "ckm.json", directory / "model.pt"
        where = f"CKM {directory}"
        if not directory.is_dir():
            raise UserError(f"not a ckmtool CKM: {directory} is not a directory")
        refuse_linked_files(directory, where=where)
        if not meta_path.is_file():
            raise UserError(f"not a ckmtool CKM: {meta_path} missing")
        try:
            meta = json.loads(meta_path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise UserError(
                f"not a ckmtool CKM: {meta_path} is not valid JSON ({_first_line(exc)})"
            ) from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise UserError(f"not a ckmtool CKM: {meta_path} has no format '{FORMAT}'")
        if "info_sha256" not in meta:
            raise UserError(
                f"{where} was written by an older ckmtool (its ckm.json is not sealed: no info_sha256); "
                "retrain it"
            )
        check_seal(meta, where=where, info_name="ckm.json")
        version, arch_name = meta.get("format_version"), meta.get("arch", CkmArchitecture.arch)
        arch_cls = find_architecture(arch_name) if isinstance(arch_name, str) else None
        if arch_cls is None:
            raise UserError(
                f"{meta_path}: unknown CKM architecture {arch_name!r} (known: {', '.join(architecture_names())}; "
                "another must be registered first, ckmtool.ckm.architecture.register_architecture)"
            )
        if version != arch_cls.format_version:
            versions = sorted({find_architecture(n).format_version for n in architecture_names()})
            if version not in versions:
                raise UserError(
                    f"{meta_path}: CKM format version {version!r} is not supported "
                    f"(this ckmtool reads versions {', '.join(map(str, versions))})"
                )
            raise UserError(
                f"{meta_path}: a {arch_name} CKM must have format version {arch_cls.format_version}, got {version}"
            )
        check_info(meta, where=where)
        if not model_path.is_file():
            raise UserError(f"not a complete ckmtool CKM: {model_path} missing")
        if meta.get("model_sha256") != file_sha256(model_path):
            raise UserError(
                f"{model_path} does not belong to {meta_path} (SHA-256 mismatch: corrupt or foreign)"
            )
        try:
            state = torch.load(model_path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises many types for a bad file
            raise UserError(f"cannot read CKM weights {model_path}: {_first_line(exc)}") from None
        try:
            arch = arch_cls.from_json(meta["architecture"])
            sizes = meta["scene_sizes_m"]
            check_architecture(arch, where=where)
            _check_fits(arch, sizes, state, where=f"{directory} is not a valid ckmtool CKM")
            model = arch.build(tuple(sizes[0]) if sizes else None)
            model.load_state_dict(state)
            ckm = cls(
                arch,
                model,
                label_mean_db=meta["label_mean_db"],
                label_std_db=meta["label_std_db"],
                kind=meta["kind"],
                cep_m=meta["cep_m"],
                convention=meta["convention"],
                scene_ids=meta["scene_ids"],
                scene_sizes_m=sizes,
                data_hash=meta["data_hash"],
                training=meta["training"],
                frequency_hz=meta.get("frequency_hz"),
            )
        except KeyError as exc:
            raise UserError(f"{meta_path} lacks the key {exc}") from None
        except ArtifactError:  # the checks above: already one line naming the folder
            raise
        except (TypeError, ValueError, RuntimeError, AttributeError, OverflowError) as exc:
            raise UserError(f"{directory} is not a valid ckmtool CKM: {_first_line(exc)}") from None
        return ckm

    def __repr__(self) -> str:
        return (
            f"Ckm(arch={self.arch}, kind={self.kind}, cep_m={self.cep_m}, convention={self.convention}, "
            f"{self.architecture.shape_summary()}, scenes={list(self.scene_ids)})"
        )
