"""The city: buildings, plants and ground users.

A :class:`Scene` is a box ``[0, Lx] x [0, Ly] x [0, Lz]`` metres holding buildings and foliage
boxes. A building is a prism: a simple footprint polygon of any orientation (concave allowed,
:mod:`ckmtool.footprint`) with a flat roof at ``height_m`` and a material; an axis-aligned box
``(x_min, y_min, x_max, y_max, height_m)`` is the special case, and a random city is made of boxes.
Each row of ``plants`` is such a box. Everything stands on the ground (z = 0). ``seed`` fixes the scene's spatially consistent shadowing field
(:mod:`ckmtool.channel`), so the same scene always has the same radio environment.

Random cities follow ITU-R P.1410-6 §2.1.5 (the "alpha, beta, gamma" statistical model): a built-up
fraction alpha, a building density beta per km^2 and Rayleigh-distributed heights with scale gamma.
The paper's buildings are "not so dense" and below 250 m; our defaults (60 buildings of 20-60 m side on
1 km^2, so alpha ~ 0.10 like P.1410's suburban value, with Rayleigh heights of scale 60 m, clipped to
[10, 240] m) are a **choice** documented in the README.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ckmtool.errors import UserError
from ckmtool.footprint import as_polygon, box_polygon, footprint_tree, inside_any, is_axis_box
from ckmtool.footprint import first_overlap as first_polygon_overlap
from ckmtool.schemas import SCENE_FOOTPRINT_COLUMNS as FOOTPRINT_COLUMNS

BOX_COLUMNS = ("x_min_m", "y_min_m", "x_max_m", "y_max_m", "height_m")
BUILDING_KEYS = ("footprint_m", "height_m", "material")
"""Keys of a polygon building in a scene file."""
DEFAULT_SIZE_M = (1000.0, 1000.0, 750.0)
"""Default scene extent (x, y, z), the paper's 1 km x 1 km x 750 m cuboid (Sec. IV-A). [m]"""
SCENE_KEYS = ("size_m", "seed")
"""Keys a scene file must give (``buildings`` and ``plants`` may be left out: none)."""


@dataclass(frozen=True)
class SceneParams:
    """Parameters of a random city (``Scene.random``)."""

    size_m: tuple[float, float, float] = DEFAULT_SIZE_M
    """Scene extent (x, y, z). [m]"""
    n_buildings: int = 60
    """Number of buildings (P.1410 beta: buildings per km^2 times the area)."""
    building_side_m: tuple[float, float] = (20.0, 60.0)
    """Range of building footprint sides, drawn uniformly per side. [m]"""
    building_height_scale_m: float = 60.0
    """Rayleigh scale gamma of building heights (ITU-R P.1410). [m]"""
    building_height_m: tuple[float, float] = (10.0, 240.0)
    """Heights are clipped to this range; the paper keeps buildings below 250 m. [m]"""
    n_plants: int = 40
    """Number of foliage boxes (trees, parks)."""
    plant_side_m: tuple[float, float] = (10.0, 40.0)
    """Range of plant footprint sides. [m]"""
    plant_height_m: tuple[float, float] = (5.0, 25.0)
    """Range of plant heights, drawn uniformly. [m]"""
    keep_clear_m: float = 50.0
    """No building or plant within this horizontal radius of the UAV's home (0, 0). [m]"""

    def __post_init__(self):
        if len(self.size_m) != 3 or min(self.size_m) <= 0:
            raise UserError(f"size_m must be three positive lengths, got {self.size_m}")
        for name in ("n_buildings", "n_plants"):
            if getattr(self, name) < 0:
                raise UserError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("building_side_m", "building_height_m", "plant_side_m", "plant_height_m"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise UserError(f"{name} must satisfy 0 < low <= high, got {(lo, hi)}")
        if self.building_height_scale_m <= 0:
            raise UserError("building_height_scale_m must be > 0")


def _numeric_boxes(name: str, boxes) -> np.ndarray:
    """``boxes`` as a float array; a row that is not numbers is named (one clear error)."""
    if isinstance(boxes, np.ndarray) and boxes.dtype.kind in "fiub":
        return boxes.astype(float)
    try:
        return np.asarray(boxes, dtype=float)
    except (TypeError, ValueError):
        pass
    rows = boxes if isinstance(boxes, list | tuple) else [boxes]
    for i, row in enumerate(rows):
        try:
            values = np.asarray(row, dtype=float)
        except (TypeError, ValueError):
            raise UserError(f"{name} row {i} is not five numbers: {row!r}") from None
        if values.shape != (5,):
            break
    raise UserError(
        f"{name} must be a list of [x_min, y_min, x_max, y_max, height_m] rows, got {str(boxes)[:80]}"
    )


def _as_boxes(name: str, boxes, size_m) -> np.ndarray:
    arr = _numeric_boxes(name, boxes)
    if arr.size == 0:
        return np.zeros((0, 5))
    if arr.ndim != 2 or arr.shape[1] != 5:
        raise UserError(
            f"{name} must have shape [n, 5] (x_min, y_min, x_max, y_max, height_m), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        row = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise UserError(f"{name} row {row} contains NaN or infinite values")
    bad = np.flatnonzero((arr[:, 0] >= arr[:, 2]) | (arr[:, 1] >= arr[:, 3]) | (arr[:, 4] <= 0))
    if bad.size:
        raise UserError(f"{name} row {bad[0]} is malformed: need x_min < x_max, y_min < y_max, height_m > 0")
    lx, ly, lz = size_m
    out = np.flatnonzero(
        (arr[:, 0] < 0) | (arr[:, 1] < 0) | (arr[:, 2] > lx) | (arr[:, 3] > ly) | (arr[:, 4] > lz)
    )
    if out.size:
        raise UserError(f"{name} row {out[0]} lies outside the scene [0, {lx}] x [0, {ly}] x [0, {lz}] m")
    return arr


def first_overlap(a: np.ndarray, b: np.ndarray | None = None) -> tuple[int, int] | None:
    """The first pair of rows ``(i, j)`` whose footprints overlap (share a positive area), or None.

    ``a`` and ``b`` are box arrays ``[n, 5]``; without ``b``, pairs ``i < j`` within ``a``. Boxes that
    only touch (a shared wall) do not overlap.
    """
    other = a if b is None else b
    if len(a) == 0 or len(other) == 0:
        return None
    for start in range(0, len(a), 1024):  # bounded memory for large user scenes
        blk = a[start : start + 1024, None, :]
        hit = (
            (blk[..., 0] < other[None, :, 2])
            & (other[None, :, 0] < blk[..., 2])
            & (blk[..., 1] < other[None, :, 3])
            & (other[None, :, 1] < blk[..., 3])
        )
        if b is None:  # only i < j: a box overlaps itself
            hit &= np.arange(start, start + len(blk))[:, None] < np.arange(len(other))[None, :]
        if hit.any():
            i, j = np.argwhere(hit)[0]
            return int(start + i), int(j)
    return None


def _check_no_overlap(buildings: np.ndarray, plants: np.ndarray) -> None:
    """Refuse overlapping boxes (**choice**, README "Your own scene"): the world model sums the loss
    of every box along a ray (Epstein-Peterson diffraction per building, foliage depth per plant), so
    a volume shared by two boxes would be counted twice. Give an L-shaped building as boxes that touch."""
    for name_a, a, name_b, b in (
        ("buildings", buildings, "buildings", None),
        ("plants", plants, "plants", None),
        ("plants", plants, "buildings", buildings),
    ):
        pair = first_overlap(a, b)
        if pair is not None:
            i, j = pair
            raise UserError(
                f"{name_a} row {i} overlaps {name_b} row {j}: the world model would count the shared "
                "volume twice; split them into boxes that only touch"
            )


def _check_no_polygon_overlap(footprints, plants: np.ndarray) -> None:
    """:func:`_check_no_overlap` for footprint polygons (refused, not merged: the importers merge)."""
    plant_polys = [box_polygon(p) for p in plants]
    for name_a, a, name_b, b in (
        ("buildings", footprints, "buildings", None),
        ("plants", plant_polys, "plants", None),
        ("plants", plant_polys, "buildings", footprints),
    ):
        pair = first_polygon_overlap(a, b)
        if pair is not None:
            i, j = pair
            raise UserError(
                f"{name_a} row {i} overlaps {name_b} row {j}: the world model would count the shared "
                "volume twice; give footprints that only touch"
            )


def _building_records(buildings, size_m):
    """``(footprints, tops, materials, boxes)`` from the ``buildings`` argument of :class:`Scene`.

    ``buildings`` is a box array ``[n, 5]``, or a list whose items are box rows or mappings
    ``{footprint_m: [[x, y], ...], height_m: h, material: name}`` (``material`` optional).
    ``boxes`` is the ``[n, 5]`` array when every building is an axis-aligned box with the default
    material (the fast path of every box-only computation), else None.
    """
    items = buildings if isinstance(buildings, list | tuple) else None
    if items is None or not any(isinstance(b, Mapping) for b in items):
        boxes = _as_boxes("buildings", buildings, size_m)
        return tuple(box_polygon(b) for b in boxes), boxes[:, 4].copy(), ("",) * len(boxes), boxes
    polys, tops, materials = [], [], []
    for i, item in enumerate(items):
        where = f"buildings row {i}"
        if not isinstance(item, Mapping):
            try:
                box = _as_boxes("buildings", [item], size_m)[0]
            except UserError as exc:
                raise UserError(str(exc).replace("buildings row 0", where)) from None
            polys.append(box_polygon(box))
            tops.append(float(box[4]))
            materials.append("")
            continue
        unknown = set(item) - set(BUILDING_KEYS)
        if unknown or "footprint_m" not in item or "height_m" not in item:
            raise UserError(
                f"{where} must be [x_min, y_min, x_max, y_max, height_m] or a mapping with keys "
                f"footprint_m, height_m (material optional), got keys {sorted(map(str, item))}"
            )
        top = item["height_m"]
        if isinstance(top, bool) or not isinstance(top, int | float | np.floating | np.integer):
            raise UserError(f"{where}: height_m must be a number of metres, got {top!r}")
        if not (np.isfinite(top) and 0 < top <= size_m[2]):
            raise UserError(f"{where}: height_m must be in (0, {size_m[2]:g}] m, got {top!r}")
        material = item.get("material", "") or ""
        if not isinstance(material, str) or len(material) > 64:
            raise UserError(f"{where}: material must be a material name, got {material!r}")
        polys.append(as_polygon(item["footprint_m"], where=where, size_m=size_m))
        tops.append(float(top))
        materials.append(material)
    polys = [box_polygon(_bbox(p)) if is_axis_box(p) else p for p in polys]
    tops = np.asarray(tops, dtype=float).reshape(-1)
    boxes = None
    if all(map(is_axis_box, polys)) and not any(materials):
        boxes = np.column_stack([np.array([_bbox(p) for p in polys]).reshape(-1, 4), tops])
    return tuple(polys), tops, tuple(materials), boxes


def _bbox(polygon: np.ndarray) -> tuple[float, float, float, float]:
    return (
        float(polygon[:, 0].min()),
        float(polygon[:, 1].min()),
        float(polygon[:, 0].max()),
        float(polygon[:, 1].max()),
    )


class Scene:
    """A city of buildings (footprint polygons, flat roofs) and foliage boxes.

    Parameters
    ----------
    buildings : ndarray [n, 5] or list
        ``(x_min, y_min, x_max, y_max, height_m)`` per box building, or a list whose items are such
        rows or mappings ``{footprint_m: [[x, y], ...], height_m: h, material: name}`` (a simple
        polygon of any orientation, concave allowed, :mod:`ckmtool.footprint`; ``material`` a name of
        :data:`ckmtool.materials.ITU_P2040`, empty for the world model's wall material). [m]
    plants : ndarray [m, 5]
        Box rows; a plant is a foliage box from the ground to its height. [m]
    size_m : tuple of 3 floats
        Scene extent (x, y, z). [m]
    seed : int
        Seed of the scene's shadowing field.
    ground_material : str
        The ground's material, a name of :data:`ckmtool.materials.ITU_P2040` (an imported
        city's, e.g. ``"concrete"``); the world model's ground ray and Sionna RT use it in place of
        ``ChannelParams.ground_material``. Empty (the default): the ground of ``ChannelParams``.

    A scene is immutable. Its buildings are :attr:`footprints` with :attr:`tops_m` and
    :attr:`materials`, and :attr:`extents` gives their bounding boxes. A scene whose buildings are
    all axis-aligned boxes with the default material (:attr:`is_boxes`) also has the box array
    :attr:`buildings`, which the computations written for boxes take; on any other scene
    :attr:`buildings` refuses with one clear error (:meth:`boxes`), so that no computation treats a
    polygon as its bounding box.
    """

    __slots__ = (
        "__weakref__",
        "_boxes",
        "_tree",
        "extents",
        "footprints",
        "ground_material",
        "materials",
        "plants",
        "seed",
        "size_m",
        "tops_m",
    )

    def __init__(
        self, buildings=None, plants=None, size_m=DEFAULT_SIZE_M, seed: int = 0, ground_material: str = ""
    ):
        try:
            size = tuple(float(s) for s in size_m)
        except (TypeError, ValueError):
            size = ()
        if len(size) != 3 or not all(np.isfinite(size)) or min(size) <= 0:
            raise UserError(f"size_m must be three positive lengths, got {size_m}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed < 2**63:
            raise UserError(f"seed must be an integer in [0, 2^63), got {seed!r}")
        if not isinstance(ground_material, str) or len(ground_material) > 64:
            raise UserError(f"ground_material must be a material name, got {ground_material!r}")
        footprints, tops, materials, boxes = _building_records(
            np.zeros((0, 5)) if buildings is None else buildings, size
        )
        plants = _as_boxes("plants", np.zeros((0, 5)) if plants is None else plants, size)
        extents = (
            boxes
            if boxes is not None
            else np.column_stack([np.array([_bbox(p) for p in footprints]).reshape(-1, 4), tops])
        )
        if boxes is not None:
            _check_no_overlap(boxes, plants)
        else:
            _check_no_polygon_overlap(footprints, plants)
        for a in (extents, plants, tops, *footprints):
            a.setflags(write=False)
        set_ = object.__setattr__
        set_(self, "size_m", size)
        set_(self, "seed", int(seed))
        set_(self, "footprints", footprints)
        set_(self, "tops_m", tops)
        set_(self, "materials", materials)
        set_(self, "ground_material", ground_material)
        set_(self, "extents", extents)
        set_(self, "plants", plants)
        set_(self, "_boxes", boxes)
        set_(self, "_tree", None)  # the footprints' STR tree, built on the first inside_building

    def __setattr__(self, name, value):
        raise AttributeError("Scene is immutable")

    def __reduce__(self):  # pickling for worker processes: rebuild through the checked constructor
        return (_rebuild, (self.to_dict(),))

    # ------------------------------------------------------------------ buildings
    @property
    def is_boxes(self) -> bool:
        """Whether every building is an axis-aligned box with the default material."""
        return self._boxes is not None

    def boxes(self, purpose: str = "this computation") -> np.ndarray:
        """The box array ``[n, 5]`` of a box scene; for any other scene one clear :class:`UserError`
        naming ``purpose``."""
        if self._boxes is None:
            k = sum(not is_axis_box(p) for p in self.footprints)
            m = sum(bool(x) for x in self.materials)
            what = [f"{k} polygon footprint(s)" if k else "", f"{m} building material(s)" if m else ""]
            raise UserError(
                f"{purpose} takes axis-aligned box buildings with the default material only; this "
                f"scene has {' and '.join(w for w in what if w)}"
            )
        return self._boxes

    @property
    def buildings(self) -> np.ndarray:
        """``(x_min, y_min, x_max, y_max, height_m)`` per building of a box scene (:meth:`boxes`). [m]"""
        return self.boxes("a computation written for box buildings")

    @property
    def n_buildings(self) -> int:
        return len(self.footprints)

    # ------------------------------------------------------------------ identity
    @property
    def scene_id(self) -> str:
        """Short content hash (buildings, plants, size, seed): names this exact radio environment.

        A box scene hashes its box array (the ids of box scenes do not depend on the polygon form);
        any other scene also hashes every footprint's vertices and every material.
        """
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.extents, dtype="<f8").tobytes())
        h.update(b"|")
        h.update(np.ascontiguousarray(self.plants, dtype="<f8").tobytes())
        h.update(json.dumps([self.size_m, self.seed]).encode())
        if self.ground_material:  # scenes that name no ground keep their ids
            h.update(b"|ground:" + self.ground_material.encode())
        if self._boxes is None:
            for poly, material in zip(self.footprints, self.materials, strict=True):
                h.update(b"|")
                h.update(np.ascontiguousarray(poly, dtype="<f8").tobytes())
                h.update(material.encode())
        return h.hexdigest()[:16]

    def __eq__(self, other) -> bool:
        return isinstance(other, Scene) and self.scene_id == other.scene_id

    def __hash__(self) -> int:
        return hash(self.scene_id)

    def __repr__(self) -> str:
        kind = "" if self.is_boxes else " (polygon footprints)"
        return (
            f"Scene({self.n_buildings} buildings{kind}, {len(self.plants)} plants, "
            f"size_m={self.size_m}, seed={self.seed}, id={self.scene_id})"
        )

    # ------------------------------------------------------------------ construction
    @classmethod
    def random(cls, params: SceneParams | None = None, rng: np.random.Generator | None = None) -> Scene:
        """Draw a random city (ITU-R P.1410 style, see module docstring).

        Footprints are drawn by rejection so that no two buildings overlap and none touches the
        home area; plants do not overlap buildings. The shadowing seed is drawn from ``rng`` too.
        """
        params = params or SceneParams()
        rng = rng if rng is not None else np.random.default_rng(0)
        lx, ly, _ = params.size_m
        buildings = _draw_boxes(
            rng, params.n_buildings, params.building_side_m, (lx, ly), params.keep_clear_m, []
        )
        if len(buildings):
            heights = rng.rayleigh(params.building_height_scale_m, size=len(buildings))
            buildings = np.column_stack([buildings, np.clip(heights, *params.building_height_m)])
        plants = _draw_boxes(
            rng, params.n_plants, params.plant_side_m, (lx, ly), params.keep_clear_m, [buildings]
        )
        if len(plants):
            plants = np.column_stack([plants, rng.uniform(*params.plant_height_m, size=len(plants))])
        seed = int(rng.integers(0, 2**31 - 1))
        return cls(buildings=buildings, plants=plants, size_m=params.size_m, seed=seed)

    def damaged(self, fraction: float, rng: np.random.Generator, *, keep_height_fraction=(0.0, 0.3)) -> Scene:
        """The same city after a disaster: the tallest ``fraction`` of buildings are lowered.

        Each damaged building keeps a uniform fraction in ``keep_height_fraction`` of its height;
        a remaining height under 1 m removes it. The shadowing seed is kept (same streets, same
        small-scale environment), so only the buildings' heights change (footprints and materials
        stay).
        """
        if not 0 <= fraction <= 1:
            raise UserError(f"fraction must be in [0, 1], got {fraction}")
        n = int(round(fraction * self.n_buildings))
        if n == 0:
            return self
        order = np.argsort(-self.tops_m, kind="stable")[:n]
        tops = self.tops_m.copy()
        tops[order] *= rng.uniform(*keep_height_fraction, size=n)
        keep = tops >= 1.0
        if self._boxes is not None:
            b = self._boxes.copy()
            b[:, 4] = tops
            return self.with_buildings(b[keep])
        return self.with_buildings([r for r, k in zip(self._records(tops), keep, strict=True) if k])

    def turned(self, rng: np.random.Generator) -> Scene:
        """This box city with every building turned about its centre by an angle drawn uniform in
        [0, pi/2) (one draw per building, in order) and shrunk to stay inside its box, so that no two
        overlap: a city of rotated footprints on the same layout (benchmarks, tests)."""
        recs = []
        for x0, y0, x1, y1, h in self.boxes("Scene.turned"):
            a, b = x1 - x0, y1 - y0
            th = rng.uniform(0.0, math.pi / 2)
            c, s = math.cos(th), math.sin(th)
            k = min(a / (a * c + b * s), b / (a * s + b * c)) * 0.999  # the turned box fits its box
            corners = np.array([[-a, -b], [a, -b], [a, b], [-a, b]]) * (k / 2)
            ring = corners @ np.array([[c, s], [-s, c]]) + [(x0 + x1) / 2, (y0 + y1) / 2]
            recs.append({"footprint_m": ring, "height_m": h})
        return self.with_buildings(recs)

    def with_buildings(self, buildings, plants=None) -> Scene:
        """The same scene (size, seed, ground) with other buildings (and plants: default, the same)."""
        return Scene(
            buildings=buildings,
            plants=self.plants if plants is None else plants,
            size_m=self.size_m,
            seed=self.seed,
            ground_material=self.ground_material,
        )

    def _records(self, tops=None) -> list[dict]:
        """The buildings as scene-file mappings (``tops`` replaces the heights)."""
        tops = self.tops_m if tops is None else tops
        out = []
        for poly, top, material in zip(self.footprints, tops, self.materials, strict=True):
            rec = {"footprint_m": poly.tolist(), "height_m": float(top)}
            if material:
                rec["material"] = material
            out.append(rec)
        return out

    # ------------------------------------------------------------------ queries
    def inside_building(self, points_m: np.ndarray) -> np.ndarray:
        """Whether each point ``[n, 3]`` lies inside (or on the boundary of) a building. [bool, n]"""
        p = np.asarray(points_m, dtype=float).reshape(-1, 3)
        if self.n_buildings == 0:
            return np.zeros(len(p), dtype=bool)
        if self._boxes is None:
            if self._tree is None:
                object.__setattr__(self, "_tree", footprint_tree(self.footprints))
            return inside_any(self.footprints, self.tops_m, p, self._tree)
        b = self._boxes
        inside = (
            (p[:, None, 0] >= b[None, :, 0])
            & (p[:, None, 0] <= b[None, :, 2])
            & (p[:, None, 1] >= b[None, :, 1])
            & (p[:, None, 1] <= b[None, :, 3])
            & (p[:, None, 2] <= b[None, :, 4])
        )
        return inside.any(axis=1)

    def sample_ground_users(
        self,
        n: int,
        rng: np.random.Generator,
        *,
        height_m: tuple[float, float] = (0.0, 250.0),
        margin_m: float = 0.0,
    ) -> np.ndarray:
        """Draw ``n`` ground-user positions ``[n, 3]``, uniform in the area, never inside a building.

        ``height_m=(0, 250)`` is the paper's setting (users anywhere between 0 and 250 m, e.g. in
        towers); ``height_m=(1.5, 1.5)`` gives users at street level.
        """
        if n < 0:
            raise UserError(f"n must be >= 0, got {n}")
        lo, hi = height_m
        if not 0 <= lo <= hi <= self.size_m[2]:
            raise UserError(f"height_m must satisfy 0 <= low <= high <= {self.size_m[2]}, got {height_m}")
        lx, ly, _ = self.size_m
        out = np.zeros((0, 3))
        for _ in range(1000):
            if len(out) >= n:
                break
            k = max(2 * (n - len(out)), 8)
            cand = np.column_stack(
                [
                    rng.uniform(margin_m, lx - margin_m, k),
                    rng.uniform(margin_m, ly - margin_m, k),
                    rng.uniform(lo, hi, k),
                ]
            )
            out = np.vstack([out, cand[~self.inside_building(cand)]])
        if len(out) < n:
            raise UserError("could not place ground users outside buildings: the scene is too dense")
        return out[:n]

    # ------------------------------------------------------------------ I/O
    def to_frame(self):
        """Tidy table: one row per building or plant, ``kind`` in {building, plant}, the bounding box
        columns, the footprint's vertices (``footprint_x_m``, ``footprint_y_m``; empty for plants)
        and the material (empty: the world model's wall material)."""
        import pandas as pd

        buildings = pd.DataFrame(self.extents, columns=BOX_COLUMNS).assign(
            kind="building",
            footprint_x_m=[p[:, 0].tolist() for p in self.footprints],
            footprint_y_m=[p[:, 1].tolist() for p in self.footprints],
            material=list(self.materials),
        )
        plants = pd.DataFrame(self.plants, columns=BOX_COLUMNS).assign(
            kind="plant",
            footprint_x_m=[[] for _ in range(len(self.plants))],
            footprint_y_m=[[] for _ in range(len(self.plants))],
            material="",
        )
        df = pd.concat([buildings, plants], ignore_index=True)
        for c in FOOTPRINT_COLUMNS[:2]:  # lists, also in an empty table (concat would make them floats)
            df[c] = df[c].astype(object)
        return df[["kind", *BOX_COLUMNS, *FOOTPRINT_COLUMNS]]

    def metadata(self) -> dict:
        """What a table needs besides its rows to rebuild the scene."""
        meta = {"size_m": list(self.size_m), "seed": self.seed, "scene_id": self.scene_id}
        if self.ground_material:
            meta["ground_material"] = self.ground_material
        return meta

    @classmethod
    def from_frame(cls, df, *, size_m, seed, ground_material: str = "") -> Scene:
        """Inverse of :meth:`to_frame` (a table without the footprint columns holds boxes)."""
        missing = [c for c in ("kind", *BOX_COLUMNS) if c not in df.columns]
        if missing:
            raise UserError(f"scene table needs columns {['kind', *BOX_COLUMNS]}, missing {missing}")
        kinds = set(df["kind"].unique()) - {"building", "plant"}
        if kinds:
            raise UserError(f"scene table has unknown kind(s) {sorted(kinds)}; expected building or plant")
        is_b = (df["kind"] == "building").to_numpy()
        b = df.loc[is_b, list(BOX_COLUMNS)].to_numpy(float)
        p = df.loc[~is_b, list(BOX_COLUMNS)].to_numpy(float)
        buildings = b
        if all(c in df.columns for c in FOOTPRINT_COLUMNS):
            rows = df.loc[is_b]
            xs, ys, mats = rows["footprint_x_m"], rows["footprint_y_m"], rows["material"]
            if any(len(x) for x in xs) or any(len(y) for y in ys) or any(mats):
                buildings = []
                for i, (box, x, y, m) in enumerate(zip(b, xs, ys, mats, strict=True)):
                    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
                    if len(x) != len(y):
                        raise UserError(
                            f"scene table building row {i}: footprint_x_m and footprint_y_m differ in length"
                        )
                    fp = np.column_stack([x, y]) if len(x) else box_polygon(box)
                    buildings.append({"footprint_m": fp, "height_m": float(box[4]), "material": m or ""})
        scene = cls(
            buildings=buildings,
            plants=p,
            size_m=tuple(size_m),
            seed=int(seed),
            ground_material=ground_material,
        )
        if not np.array_equal(scene.extents, b):
            raise UserError("scene table: the bounding-box columns disagree with the footprints")
        return scene

    def to_dict(self) -> dict:
        """YAML-friendly form (the user scene-file format): box rows for box buildings with the
        default material, mappings for the others."""
        records = [
            poly_box if (is_axis_box(poly) and not material) else rec
            for poly, material, poly_box, rec in zip(
                self.footprints, self.materials, self.extents.tolist(), self._records(), strict=True
            )
        ]
        out = {"size_m": list(self.size_m), "seed": self.seed}
        if self.ground_material:
            out["ground_material"] = self.ground_material
        return {**out, "buildings": records, "plants": self.plants.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> Scene:
        """Build from the YAML scene-file format (see README, "Your own scene")."""
        if not isinstance(data, dict):
            raise UserError("scene file must be a mapping with keys size_m, seed, buildings, plants")
        unknown = set(data) - {*SCENE_KEYS, "ground_material", "buildings", "plants"}
        if unknown:
            raise UserError(f"scene file has unknown key(s) {sorted(map(str, unknown))}")
        # size and seed change the radio environment: never defaulted silently
        missing = [k for k in SCENE_KEYS if k not in data]
        if missing:
            raise UserError(
                f"scene file needs the key(s) {', '.join(missing)} (size_m: [x, y, z] extent in metres, "
                "e.g. [1000, 1000, 750]; seed: integer seed of the shadowing field, e.g. 0)"
            )
        size = data["size_m"]
        if (
            not isinstance(size, list | tuple)
            or len(size) != 3
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in size)
        ):
            raise UserError(f"scene file: size_m must be three lengths [x, y, z] in metres, got {size!r}")
        return cls(
            buildings=np.zeros((0, 5)) if data.get("buildings") is None else data["buildings"],
            plants=np.zeros((0, 5)) if data.get("plants") is None else data["plants"],
            size_m=tuple(float(v) for v in size),
            seed=data["seed"],
            ground_material="" if data.get("ground_material") is None else data["ground_material"],
        )

    @classmethod
    def from_file(cls, path: str | Path) -> Scene:
        """Load a scene from YAML (``.yaml``/``.yml``) or from a ``scene.parquet`` written by gen-data."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"scene file not found: {path}")
        if path.suffix in (".yaml", ".yml"):
            from ckmtool import yamlio

            data = yamlio.load_file(path, f"scene file {path}")  # no aliases, duplicate keys, ...
            try:
                return cls.from_dict(data)
            except UserError as exc:
                text = str(exc).removeprefix("scene file").lstrip(": ")
                raise UserError(f"scene file {path}: {text}") from None
        if path.suffix == ".parquet":
            return read_scene(path)
        raise UserError(f"scene file must be .yaml, .yml or .parquet, got {path.name}")


def _rebuild(data: dict) -> Scene:
    return Scene.from_dict(data)


def _draw_boxes(rng, n, side_range, area, keep_clear_m, avoid) -> np.ndarray:
    """Non-overlapping axis-aligned footprints ``[k, 4]`` (k <= n when the area is full).

    Each footprint gets up to 200 draws; a draw is kept when it keeps clear of home and of every box
    placed so far (and of ``avoid``), tested against all of them at once.
    """
    lx, ly = area
    others = [np.asarray(a[:, :4], dtype=float) for a in avoid if len(a)]
    boxes = np.concatenate([*others, np.empty((n, 4))]) if others else np.empty((n, 4))
    count = sum(len(a) for a in others)
    first_placed = count
    for _ in range(n):
        for _try in range(200):
            wx, wy = rng.uniform(*side_range, size=2)
            x0 = rng.uniform(0, lx - wx)
            y0 = rng.uniform(0, ly - wy)
            box = np.array([x0, y0, x0 + wx, y0 + wy])
            # nearest point of the box to home (0, 0)
            if np.hypot(max(box[0], 0.0), max(box[1], 0.0)) < keep_clear_m:
                continue
            if count and _overlaps_any(box, boxes[:count]):
                continue
            boxes[count] = box
            count += 1
            break
    return boxes[first_placed:count].copy()


def _overlaps_any(a, boxes, gap=2.0) -> bool:
    """Whether footprint ``a`` comes within ``gap`` of any row of ``boxes [k, 4]``."""
    clear = (
        (a[2] + gap <= boxes[:, 0])
        | (boxes[:, 2] + gap <= a[0])
        | (a[3] + gap <= boxes[:, 1])
        | (boxes[:, 3] + gap <= a[1])
    )
    return not bool(clear.all())


# ------------------------------------------------------------------------------------------ files
def write_scene(scene, path: str | Path, *, meta: dict) -> Path:
    """Write a :class:`Scene` as a ``scene`` table (size and seed in the metadata)."""
    from ckmtool.artifacts import write_table

    return write_table(scene.to_frame(), path, schema="scene", meta={**meta, "scene": scene.metadata()})


SCENE_REQUIRED = ("scene", "scene.size_m", "scene.seed")
"""What a scene table's metadata must hold besides its ``schema`` (:func:`read_scene`)."""


def read_scene(path: str | Path):
    """Read a scene table back into a :class:`Scene` (checks its metadata and its content hash)."""
    from ckmtool.artifacts import META_ENTRIES, ArtifactError, check_entries, read_table

    df, meta = read_table(path, schema="scene")
    check_entries(meta, META_ENTRIES, where=str(path), what="ckmtool metadata", required=SCENE_REQUIRED)
    info = meta["scene"]
    try:
        scene = Scene.from_frame(
            df, size_m=info["size_m"], seed=info["seed"], ground_material=info.get("ground_material") or ""
        )
    except UserError as exc:
        raise ArtifactError(f"{path}: {exc}") from None
    if info.get("scene_id") and info["scene_id"] != scene.scene_id:
        raise ArtifactError(f"{path}: scene content does not match its recorded id (file altered?)")
    return scene
