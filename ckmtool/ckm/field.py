"""The ``field`` CKM: free-space loss + an MLP on city features + a gated, learned field of the user position.

Gain of a link with UAV ``q``, ground user ``w`` (as reported) and noise flag ``f``::

    G(q, w, f) = -FSPL(d) + mu + sigma * ( MLP_res(x) + gate(x) * field(w_xy, f) )      [dB]

- ``FSPL(d) = 20 log10(4 pi d f_c / c)``, ``d = max(|q - w|, 1 m)`` (Friis; ITU-R P.525-4), the
  textbook free-space loss at the carrier frequency the map was trained for;
- ``mu, sigma``: mean and standard deviation of ``gain + FSPL`` over the training rows (the
  residual the network learns is standardised);
- ``x``: the link features (:attr:`FieldArchitecture.link_features`): the error input (``error_input:
  cep``, the default: the report's per-axis error sigma over :data:`SIGMA_INPUT_SCALE_M`, 0 for
  exact positions and for a plain map; ``flag``: the paper's noise flag), the three derived geometry
  features of :func:`ckmtool.ckm.features.position_features` (log-distance, horizontal distance,
  sine of the elevation), the azimuth (sine and cosine) of the UAV seen from the user, the user's
  and the UAV's height, the city features of :mod:`ckmtool.ckm.city` (LoS flag, buildings
  crossed, length inside buildings, roof clearance, foliage depth, ITU-R P.526 ``v`` and ``J(v)``
  of the dominant obstacle's roof and side edges) and (``rays: true``) the edge and wall rays of
  blocked links (:mod:`ckmtool.ckm.rays`), scaled to order one;
- ``MLP``: ``len(hidden)`` ReLU layers (default 2 x 128) with two outputs, the residual
  ``MLP_res`` and the gate logit; ``gate = 2 sigmoid(logit)`` in (0, 2) lets the link decide how
  much of the position field applies (e.g. more behind a building than in the open);
- ``field``: multi-resolution learned grids of the user's horizontal position, one per cell size in
  ``grid_cells_m`` (default 100 / 50 / 25 / 12.5 m), ``grid_features`` values per node (default 4),
  bilinear interpolation between the four nodes around ``w_xy``; the ``L x F`` interpolated values
  ``g`` go through one linear layer to a scalar. With ``error_input: cep`` they are first averaged
  over the position error (``E[g(w + n)]``, ``n ~ N(0, sigma^2 I)``, Gauss-Hermite product rule of
  ``field_quadrature`` nodes per axis): the field at a noisy fix is the exact-position field
  smoothed by the error. With ``flag``, ``g`` and ``f g`` go to the layer, so a noisy fix can weight
  the coarse levels differently. This is what geometry cannot give: shadowing and
  other effects tied to the place. With ``kriged_field`` (the default, with ``cep``) the grids are
  only how the field is learned: after training, ``field(w)`` is the training users' own field
  values kriged onto a lattice (:func:`fit_kriged_field`), read and averaged the same way.

Training (``ckmtool.ckm.training``): as the paper's robust CKM, a share of each batch
(``noisy_fraction``) gets CEP noise on the user position, with the label at the true position; the
noisy output therefore learns the posterior average of the gain given a reported position in one
forward pass (``error_input: cep``: each noisy row with its own CEP, uniform in (0,
``cep_max_m``], and told it). In training
only, the position given to the grids is jittered by ``jitter_m`` (Gaussian per horizontal axis) so
that grid nodes with few training users are smoothed **(choice, from the issue's prototype)**.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn

from ckmtool.artifacts import ArtifactError
from ckmtool.ckm.architecture import MAX_EXTENT_M, WIDE_LABEL_MEAN_DB, ArchitectureDefaults, check_limits
from ckmtool.ckm.city import CLEARANCE_CLIP_M, FEATURES, CityGeometry, city_features, lower_higher
from ckmtool.ckm.features import position_features
from ckmtool.ckm.kriging import ExponentialKriging, fit_exponential_variogram
from ckmtool.ckm.rays import (
    DEFAULT_WALL_MATERIAL,
    MIN_EDGE_POWER,
    RAY_FEATURES,
    SEARCH_RADIUS_M,
    TWO_WALL_FEATURES,
    UTD_FORMS,
    RayGeometry,
    ray_features,
)
from ckmtool.errors import UserError
from ckmtool.positioning import error_sigma_m, gauss_hermite_2d
from ckmtool.scene import DEFAULT_SIZE_M
from ckmtool.units import free_space_path_loss_db, wavelength_m

GRID_COLUMNS = (0, 1)
"""Columns of the row inputs that hold the user's horizontal position in metres (the grid input)."""
LINK_FEATURES = (
    "flag",
    "log_distance",
    "horizontal_distance",
    "sin_elevation",
    "sin_azimuth",
    "cos_azimuth",
    "gu_height",
    "uav_height",
    *FEATURES,
)
"""The MLP's inputs, after the grid position (columns 2 ..); ``rays: true`` appends :data:`RAY_FEATURES`."""
ERROR_INPUTS = ("flag", "cep")
"""What the map's first link input says about the reported position's error: ``flag`` (the paper's
noise flag: 1 for a noisy fix of a robust map) or ``cep`` (its scale,
:meth:`FieldArchitecture.error_value`)."""
SIGMA_INPUT_SCALE_M = 10.0
"""``error_input: cep``: the input is the error's per-axis sigma over this (order one over a sweep). [m]"""
_RAY_SCALE = np.array([0.05, 0.05, 0.1, 0.1, 1.0, 1.0, 1.0, 1.0, 0.05, 0.1, 1.0], dtype=np.float32)
"""Scale of the ray features (RAY_FEATURES order) to order one: dB / 20, counts / 10, v / 10."""
_TWO_WALL_SCALE = np.array([0.05, 0.1, 1.0, 1.0], dtype=np.float32)
"""Scale of TWO_WALL_FEATURES to order one: dB / 20, counts / 10."""
_CITY_SCALE = np.array(
    [1.0, 0.25, 0.01, 1.0 / CLEARANCE_CLIP_M, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05], dtype=np.float32
)
"""Scale of the city features (FEATURES order) to order one: counts / 4, metres / 100, v / 10, J / 20 dB."""
_MIN_DISTANCE_M = 1.0
MAX_QUADRATURE = 7
"""Most Gauss-Hermite nodes per axis of ``field_quadrature``."""
MIN_GRID_CELL_M = 0.01
"""Smallest grid cell of a ``field`` CKM. [m]"""
KRIGED_MAX_NODES = 250_000
"""Most nodes of the kriged field's lattice (1 MB of float32; :func:`kriged_lattice`)."""
KRIGED_NEIGHBORS = 16
"""Training users per kriged lattice node (the nearest)."""


def kriged_lattice(size_m, step_m: float) -> tuple[int, int, float]:
    """``(ny, nx, step)`` of the kriged field's lattice over a scene of extent ``size_m``: nodes at
    ``(i step, j step)`` from the origin to the far edge, ``step`` ``step_m`` or, where that would
    need more than :data:`KRIGED_MAX_NODES` nodes, coarser."""
    lx, ly = float(size_m[0]), float(size_m[1])
    step = max(float(step_m), math.sqrt(lx * ly / KRIGED_MAX_NODES))
    return math.ceil(ly / step) + 1, math.ceil(lx / step) + 1, step


def _check_positive(name: str, value) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise UserError(f"{name} must be a finite number > 0, got {value!r}")


def _check_int(name: str, value, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise UserError(f"{name} must be an integer >= {low}, got {value!r}")


@dataclass(frozen=True)
class FieldArchitecture(ArchitectureDefaults):
    """Shape of the ``field`` CKM (``train_ckm.model.field``; module docstring), a
    :class:`ckmtool.ckm.architecture.MapArchitecture`."""

    # class attributes, not fields (no annotation): the architecture protocol
    arch = "field"
    format_version = 2  # adds arch and frequency_hz to the paper layout (older ckmtools refuse it)
    label_mean_db_range = WIDE_LABEL_MEAN_DB  # the label is gain + FSPL: reflections may raise it above 0 dB
    needs_frequency = True  # free-space term and Fresnel scale of the city features
    one_extent = True  # the grids cover one scene extent
    config_section = "field"

    grid_cells_m: tuple[float, ...] = (100.0, 50.0, 25.0, 12.5)
    """Cell sizes of the learned position grids, one grid per value. [m]"""
    grid_features: int = 4
    """Values per grid node."""
    hidden: tuple[int, ...] = (128, 128)
    """Widths of the MLP's hidden ReLU layers."""
    jitter_m: float = 3.0
    """Training only: Gaussian jitter (per horizontal axis) of the position the grids see; 0 = off. [m]"""
    rays: bool = True
    """Append the propagation-geometry features of blocked links (:mod:`ckmtool.ckm.rays`)."""
    error_input: str = "cep"
    """``cep``: a robust map takes the query's error scale as an input, is trained over a range of
    CEPs (``train_ckm.model.cep_max_m``) and averages its field over the position error; ``flag``:
    the paper's binary noise flag, trained at one CEP."""
    field_quadrature: int = 3
    """``error_input: cep``: nodes per axis of the Gauss-Hermite rule of the field's average over the
    position error."""
    kriged_field: bool = True
    """``error_input: cep``: after training, the position field is the training users' own field
    values kriged onto a lattice (:func:`fit_kriged_field`), in place of the learned grids."""
    kriged_step_m: float = 2.5
    """``kriged_field``: node spacing of the kriged field's lattice (coarser where the scene would
    need more than :data:`KRIGED_MAX_NODES` nodes); a fraction of the training users' spacing. [m]"""
    ray_wedge: str = "wedge"
    """``rays``: the wedge whose UTD prices an edge ray in ``utd_loss_db`` (:data:`ckmtool.ckm.rays.UTD_FORMS`):
    ``wedge``, of its building's material (as the world model and Sionna RT price it), or ``pec``, a
    perfectly conducting one."""
    ray_wall_material: str = DEFAULT_WALL_MATERIAL
    """``rays``: the ITU-R P.2040 material of the walls a scene names none for."""
    ray_search_m: float = 1000.0
    """``rays``: edges farther than this from a link (ellipse ``r_a + r_b <= d_h + R``) are not searched. [m]"""
    ray_min_power: float = 1e-9
    """``rays``: edge rays whose knife-edge power is below this (over free space) are not leg-tested."""
    ray_two_walls: bool = False
    """``rays``: also the second-order wall reflections (:data:`ckmtool.ckm.rays.TWO_WALL_FEATURES`):
    a street canyon's, for labels whose world has them (the ``city`` profile)."""
    exact_average: bool = True
    """``error_input: cep``, robust maps: the map also holds its exact-position network (trained as
    the plain map of its seed is) and, for queries whose CEP is at most the one its validation users
    chose (below ``train_ckm.model.cep_m``), predicts that network's average over the position error
    (:meth:`ckmtool.ckm.model.Ckm.predict_gain_db`); larger errors go to the learned noisy output."""

    LEGACY = {
        "rays": False,
        "error_input": "flag",
        "field_quadrature": 3,
        "kriged_field": False,
        "kriged_step_m": 2.5,
        "ray_wedge": "pec",
        "ray_wall_material": DEFAULT_WALL_MATERIAL,
        "ray_search_m": SEARCH_RADIUS_M,
        "ray_min_power": MIN_EDGE_POWER,
        "ray_two_walls": False,
        "exact_average": False,
    }
    """Values of the fields a ``ckm.json`` written before they existed does not hold."""

    def __post_init__(self):
        if not self.grid_cells_m:
            raise UserError("field.grid_cells_m needs at least one cell size")
        for i, cell in enumerate(self.grid_cells_m):
            _check_positive(f"field.grid_cells_m[{i}]", cell)
        _check_int("field.grid_features", self.grid_features, 1)
        if not self.hidden:
            raise UserError("field.hidden needs at least one layer width")
        for i, width in enumerate(self.hidden):
            _check_int(f"field.hidden[{i}]", width, 1)
        if (
            isinstance(self.jitter_m, bool)
            or not isinstance(self.jitter_m, (int, float))
            or not self.jitter_m >= 0
        ):
            raise UserError(f"field.jitter_m must be >= 0, got {self.jitter_m!r}")
        if not isinstance(self.rays, bool):
            raise UserError(f"field.rays must be true or false, got {self.rays!r}")
        if not isinstance(self.ray_two_walls, bool):
            raise UserError(f"field.ray_two_walls must be true or false, got {self.ray_two_walls!r}")
        if self.error_input not in ERROR_INPUTS:
            raise UserError(
                f"field.error_input must be one of {', '.join(ERROR_INPUTS)}, got {self.error_input!r}"
            )
        if not isinstance(self.kriged_field, bool):
            raise UserError(f"field.kriged_field must be true or false, got {self.kriged_field!r}")
        _check_positive("field.kriged_step_m", self.kriged_step_m)
        if self.kriged_field and self.error_input != "cep":
            raise UserError(
                "field.kriged_field needs field.error_input: cep (the kriged field is averaged over "
                "the reported position's error, whose scale the flag does not give); set "
                "field.kriged_field: false for the flag"
            )
        if not isinstance(self.exact_average, bool):
            raise UserError(f"field.exact_average must be true or false, got {self.exact_average!r}")
        if self.exact_average and self.error_input != "cep":
            raise UserError(
                "field.exact_average needs field.error_input: cep (the exact-position network is "
                "averaged over the query's error scale, which the flag does not give); set "
                "field.exact_average: false for the flag"
            )
        if self.ray_wedge not in UTD_FORMS:
            raise UserError(
                f"field.ray_wedge must be one of {', '.join(UTD_FORMS)}, got {str(self.ray_wedge)[:40]!r}"
            )
        from ckmtool.materials import ITU_P2040

        if self.ray_wall_material not in ITU_P2040:
            raise UserError(
                f"field.ray_wall_material must be an ITU-R P.2040 material ({', '.join(sorted(ITU_P2040))}), "
                f"got {str(self.ray_wall_material)[:40]!r}"
            )
        _check_positive("field.ray_search_m", self.ray_search_m)
        if (
            isinstance(self.ray_min_power, bool)
            or not isinstance(self.ray_min_power, (int, float))
            or not 0 <= self.ray_min_power < 1
        ):
            raise UserError(f"field.ray_min_power must be in [0, 1), got {self.ray_min_power!r}")
        _check_int("field.field_quadrature", self.field_quadrature, 1)
        if self.field_quadrature > MAX_QUADRATURE:
            raise UserError(
                f"field.field_quadrature must be at most {MAX_QUADRATURE}, got {self.field_quadrature}"
            )

    @classmethod
    def from_json(cls, d: dict) -> FieldArchitecture:
        """The architecture of a ``ckm.json`` entry; fields it lacks take their :attr:`LEGACY` values."""
        return super().from_json({**cls.LEGACY, **d})

    @property
    def link_features(self) -> tuple[str, ...]:
        """Names of the MLP's inputs (columns 2 ..): :data:`LINK_FEATURES`, then the ray features."""
        if not self.rays:
            return LINK_FEATURES
        return (*LINK_FEATURES, *RAY_FEATURES, *(TWO_WALL_FEATURES if self.ray_two_walls else ()))

    def error_value(self, kind: str, cep_m: float, convention: str) -> float:
        """The first link input of a query at ``cep_m`` (0: exact) under ``convention``: the noise
        flag, or, for a robust map with ``error_input: cep``, the error's per-axis sigma
        (:func:`ckmtool.positioning.error_sigma_m`) over :data:`SIGMA_INPUT_SCALE_M`; a plain map
        always gets 0."""
        if kind != "robust" or not cep_m > 0:
            return 0.0
        if self.error_input == "flag":
            return 1.0
        return error_sigma_m(float(cep_m), convention) / SIGMA_INPUT_SCALE_M

    # -------------------------------------------------------------- the architecture protocol
    @property
    def exact_network(self) -> FieldArchitecture:
        """The architecture of the exact-position part (and of a plain map): no exact part of its own."""
        return replace(self, exact_average=False)

    def build(self, size_m=None) -> FieldNet:
        """A freshly initialised network whose grids cover a scene of extent ``size_m`` [m].

        ``None`` takes the default scene extent (an untrained map). Uses torch's global RNG: seed
        it, or fork it, first.
        """
        return FieldNet(self, DEFAULT_SIZE_M if size_m is None else size_m)

    def scene_inputs(self, scene):
        """What the rows of ``scene`` need: its buildings prepared once (and their edges and walls)."""
        city = CityGeometry.from_scene(scene)
        if not self.rays:
            return city
        return RayGeometry.from_scene(scene, city, default_material=self.ray_wall_material)

    @staticmethod
    def stack(scene_inputs) -> None:
        """The per-scene tensor the network sees: none (the city enters through the row features)."""
        return None

    def row_inputs(self, uav_m, gu_m, flag, scene, prepared, frequency_hz: float):
        """Network inputs ``[n, 2 + len(link_features)]`` (float32) and the free-space term ``[n]`` (dB).

        Columns 0-1 are the user's (x, y) in metres (the grid input), then :attr:`link_features`;
        ``flag`` is the first of them (:meth:`error_value`). The free-space term is
        ``-FSPL(max(d, 1 m))`` at ``frequency_hz``.
        """
        if frequency_hz is None or not frequency_hz > 0:
            raise UserError(f"a field CKM needs the carrier frequency (> 0 Hz), got {frequency_hz!r}")
        pos = position_features(uav_m, gu_m, flag, scene.size_m, geometry=True)
        n = len(pos)
        uav = np.broadcast_to(np.asarray(uav_m, dtype=np.float64).reshape(-1, 3), (n, 3))
        gu = np.broadcast_to(np.asarray(gu_m, dtype=np.float64).reshape(-1, 3), (n, 3))
        delta = uav - gu
        dh = np.hypot(delta[:, 0], delta[:, 1])
        safe = dh > 1e-6
        out = np.empty((n, 2 + len(self.link_features)), dtype=np.float32)
        out[:, 0:2] = gu[:, 0:2]
        out[:, 2] = pos[:, 6]  # flag
        out[:, 3:6] = pos[:, 7:10]  # log-distance, horizontal distance, sine of elevation
        out[:, 6] = np.where(safe, delta[:, 1] / np.where(safe, dh, 1.0), 0.0)
        out[:, 7] = np.where(safe, delta[:, 0] / np.where(safe, dh, 1.0), 1.0)
        out[:, 8] = pos[:, 5]  # GU height / Lz
        out[:, 9] = pos[:, 2]  # UAV height / Lz
        lam = wavelength_m(frequency_hz)
        city_geometry = prepared.city if self.rays else prepared
        city = city_features(city_geometry, uav, gu, wavelength_m=lam)
        k = 10 + len(FEATURES)
        out[:, 10:k] = city * _CITY_SCALE
        if self.rays:
            lo, hi = lower_higher(gu, uav)
            rays = ray_features(
                prepared,
                lo,
                hi,
                city[:, 0] < 0.5,
                wavelength_m=lam,
                utd=self.ray_wedge,
                search_m=self.ray_search_m,
                min_power=self.ray_min_power,
                two_walls=self.ray_two_walls,
            )
            scale = np.concatenate([_RAY_SCALE, _TWO_WALL_SCALE]) if self.ray_two_walls else _RAY_SCALE
            out[:, k:] = rays * scale
        d = np.maximum(np.sqrt(np.einsum("ij,ij->i", delta, delta)), _MIN_DISTANCE_M)
        return out, -free_space_path_loss_db(d, frequency_hz)

    def augment(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Training-time jitter of the grid position (columns :data:`GRID_COLUMNS`), in place."""
        if self.jitter_m > 0:
            x[:, 0:2] += rng.normal(0.0, self.jitter_m, size=(len(x), 2)).astype(np.float32)
        return x

    def describe_features(self) -> dict:
        """The ``features`` entry of ``ckm.json``: grid input, link features, free-space term."""
        return {
            "grid": "user (x, y) [m], bilinear in learned grids of cells grid_cells_m"
            + (
                " (training), then in the training users' kriged field (kriged_field)"
                if self.kriged_field
                else ""
            ),
            "link": list(self.link_features),
            "error_input": self.error_input,
            "base": "-FSPL(max(d, 1 m)) at frequency_hz (Friis)",
        }

    def check_sizes(self, *, where: str) -> None:
        """Widths, layer counts, grid cells in [:data:`MIN_GRID_CELL_M`, ``MAX_EXTENT_M``] and the jitter."""
        widths = {
            "grid_features": self.grid_features,
            **{f"hidden[{i}]": h for i, h in enumerate(self.hidden)},
        }
        check_limits(
            where, widths=widths, layers={"hidden": len(self.hidden), "grid_cells_m": len(self.grid_cells_m)}
        )
        if any(not MIN_GRID_CELL_M <= c <= MAX_EXTENT_M for c in self.grid_cells_m):
            raise ArtifactError(
                f"{where}: ckm.json architecture grid_cells_m {list(self.grid_cells_m)} must lie in "
                f"[{MIN_GRID_CELL_M:g}, {MAX_EXTENT_M:g}] m"
            )
        if not MIN_GRID_CELL_M <= self.kriged_step_m <= MAX_EXTENT_M:
            raise ArtifactError(
                f"{where}: ckm.json architecture kriged_step_m = {self.kriged_step_m} must lie in "
                f"[{MIN_GRID_CELL_M:g}, {MAX_EXTENT_M:g}] m"
            )
        if not self.jitter_m <= MAX_EXTENT_M:
            raise ArtifactError(
                f"{where}: ckm.json architecture jitter_m = {self.jitter_m} is above {MAX_EXTENT_M:g} m"
            )

    def shape_summary(self) -> str:
        return f"hidden={list(self.hidden)}"


def _bilinear(grid: torch.Tensor, scale: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Values ``[n, F]`` of ``grid [1, F, ny, nx]`` at positions ``xy [n, 2]`` (metres), bilinear
    between its nodes, ``scale`` = 2 / (the grid's extent) per axis; positions outside take the
    border value (``grid_sample`` with ``align_corners=True``, ``padding_mode='border'``)."""
    where = (xy * scale - 1.0).view(1, len(xy), 1, 2)
    sampled = torch.nn.functional.grid_sample(
        grid, where, mode="bilinear", padding_mode="border", align_corners=True
    )  # [1, F, n, 1]
    return sampled[0, :, :, 0].T


class FieldNet(nn.Module):
    """The field CKM's network: standardised residual ``MLP_res + gate * field`` (module docstring)."""

    def __init__(self, arch: FieldArchitecture, size_m=DEFAULT_SIZE_M):
        super().__init__()
        lx, ly = float(size_m[0]), float(size_m[1])
        self.n_levels, self.n_features = len(arch.grid_cells_m), int(arch.grid_features)
        grids, extents = [], []
        for cell in arch.grid_cells_m:
            nx, ny = math.ceil(lx / cell) + 1, math.ceil(ly / cell) + 1
            # small random start, as usual for learned grids; layout [1, F, ny, nx] of grid_sample
            grids.append(nn.Parameter(torch.randn(1, self.n_features, ny, nx) * 0.01))
            extents.append(((nx - 1) * cell, (ny - 1) * cell))
        self.grids = nn.ParameterList(grids)
        self.register_buffer(
            "_scale", torch.tensor([[2.0 / ex, 2.0 / ey] for ex, ey in extents]), persistent=False
        )
        self.average = arch.error_input == "cep"
        if self.average:
            nodes, weights = gauss_hermite_2d(arch.field_quadrature)
            self.register_buffer("_nodes", torch.tensor(nodes, dtype=torch.float32), persistent=False)
            self.register_buffer("_weights", torch.tensor(weights, dtype=torch.float32), persistent=False)
        self.kriged = bool(arch.kriged_field)
        if self.kriged:
            ny, nx, step = kriged_lattice((lx, ly), arch.kriged_step_m)
            self.kriged_step_m = step
            # the kriged field (fit_kriged_field) and whether it is in use (0 while training)
            self.register_buffer("kriged_grid", torch.zeros(1, 1, ny, nx))
            self.register_buffer("kriged_ready", torch.zeros(()))
            self.register_buffer(
                "_kriged_scale",
                torch.tensor([2.0 / ((nx - 1) * step), 2.0 / ((ny - 1) * step)]),
                persistent=False,
            )
        width = self.n_levels * self.n_features
        self.field_head = nn.Linear(width if self.average else 2 * width, 1)
        layers, width = [], len(arch.link_features)
        for h in arch.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 2))
        self.mlp = nn.Sequential(*layers)
        if arch.exact_average:  # built last: the learned part's initial weights do not depend on it
            self.exact = FieldNet(arch.exact_network, size_m)
            self.exact.requires_grad_(False)
            # the largest query CEP [m, the map's convention] served by the exact part's average (-1: none)
            self.register_buffer("exact_max_cep_m", torch.tensor(-1.0))

    def _grid_values(self, xy: torch.Tensor) -> torch.Tensor:
        """Bilinear values ``[n, L * F]`` of every level at positions ``xy [n, 2]`` (metres).

        Node ``(i, j)`` of a level with cell ``c`` sits at ``(i c, j c)``; positions outside the grid
        take the border value (:func:`_bilinear`).
        """
        return torch.cat(
            [_bilinear(grid, self._scale[level], xy) for level, grid in enumerate(self.grids)], dim=1
        )

    def prepare(self, scenes) -> None:
        """Nothing per scene (the interface of the paper network's scene projection)."""
        return None

    def forward_rows(self, x: torch.Tensor, prepared=None, index=None) -> torch.Tensor:
        """Standardised residual ``[n]`` from the row inputs ``[n, 2 + len(LINK_FEATURES)]``."""
        link = x[:, 2:]
        res, gate = self.mlp(link).unbind(dim=1)
        xy = x[:, :2]
        if self.average:
            sigma_m = link[:, 0] * SIGMA_INPUT_SCALE_M
            if self.kriged and bool(self.kriged_ready):
                field = self._average_values(xy, sigma_m, self._kriged_values).squeeze(1)
            else:
                field = self.field_head(self._average_values(xy, sigma_m)).squeeze(1)
        else:
            g = self._grid_values(xy)
            flag = link[:, :1]
            field = self.field_head(torch.cat([g, flag * g], dim=1)).squeeze(1)
        return res + 2.0 * torch.sigmoid(gate) * field

    def _kriged_values(self, xy: torch.Tensor) -> torch.Tensor:
        """The kriged field ``[n, 1]`` at positions ``xy [n, 2]`` (bilinear between its lattice's
        nodes, the border value outside)."""
        return _bilinear(self.kriged_grid, self._kriged_scale, xy)

    def _average_values(self, xy: torch.Tensor, sigma_m: torch.Tensor, values_at=None) -> torch.Tensor:
        """Values ``[n, k]`` of ``values_at`` (default: the grids, ``k = L * F``) averaged over
        ``xy + N(0, sigma^2 I)`` (Gauss-Hermite product rule); rows with ``sigma = 0`` read them at
        ``xy`` itself."""
        values_at = self._grid_values if values_at is None else values_at
        g = values_at(xy)
        noisy = torch.nonzero(sigma_m > 0).squeeze(1)
        if len(noisy):
            k = len(self._weights)
            where = xy[noisy, None, :] + sigma_m[noisy, None, None] * self._nodes[None]
            values = values_at(where.reshape(-1, 2)).reshape(len(noisy), k, -1)
            g = g.index_copy(0, noisy, torch.einsum("nkf,k->nf", values, self._weights))
        return g

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_rows(x)


def fit_kriged_field(model: FieldNet, x, labels, *, seed: int = 0) -> dict:
    """Replace ``model``'s learned position field by its training users' field, kriged (in place).

    ``x`` are the training rows' inputs at their exact positions (:meth:`FieldArchitecture.row_inputs`,
    error input 0), ``labels`` their standardised labels. With the MLP's residual ``r`` and gate
    ``a = 2 sigmoid(logit)`` of each row, the field value of a user (the rows at one position) is the
    least-squares fit of ``label - r = a z`` over its rows, ``z = sum a (label - r) / sum a^2``: what
    its labels say of the place, which the learned grids smooth over (bilinear cells of 12.5 m and
    more, trained with jitter). The users' values, less their mean, are kriged (simple kriging,
    exponential covariance with the nugget, sill and range fitted to their semivariogram,
    :func:`ckmtool.ckm.kriging.fit_exponential_variogram`; the :data:`KRIGED_NEIGHBORS` nearest
    users) onto the lattice of :func:`kriged_lattice`, and the mean added back; from then on the
    network's field is that lattice, bilinear between its nodes and averaged over the position
    error as the grids were. Returns the fit: users, nugget, sill and range.
    """
    if not model.kriged:
        raise UserError("fit_kriged_field needs a field map with kriged_field: true")
    x = torch.as_tensor(np.asarray(x, dtype=np.float32))
    with torch.inference_mode():
        res, logit = model.mlp(x[:, 2:]).unbind(dim=1)
        a = (2.0 * torch.sigmoid(logit)).double().numpy()
    r = np.asarray(labels, dtype=np.float64) - res.double().numpy()
    xy, inverse = np.unique(x[:, :2].double().numpy(), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    z = np.bincount(inverse, a * r) / np.maximum(np.bincount(inverse, a * a), 1e-12)
    if len(xy) < 3:
        raise UserError(f"the kriged field needs at least 3 training users, got {len(xy)}")
    mean = float(z.mean())
    nugget, sill, range_m = fit_exponential_variogram(xy, z - mean, seed=seed)
    kriging = ExponentialKriging(
        xy, z - mean, corr_m=range_m, neighbors=KRIGED_NEIGHBORS, nugget=nugget / max(sill, 1e-12)
    )
    _, _, ny, nx = model.kriged_grid.shape
    step = model.kriged_step_m
    gx, gy = np.meshgrid(np.arange(nx) * step, np.arange(ny) * step)
    values = kriging.predict(np.column_stack([gx.ravel(), gy.ravel()])) + mean
    with torch.no_grad():
        model.kriged_grid.copy_(torch.from_numpy(values.reshape(1, 1, ny, nx).astype(np.float32)))
        model.kriged_ready.fill_(1.0)
    return {"users": int(len(xy)), "nugget": nugget, "sill": sill, "range_m": range_m, "mean": mean}
