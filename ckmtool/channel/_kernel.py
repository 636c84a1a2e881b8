"""Private kernel of the world model: the per-call model cache, threads, and the terms around the
compiled loops (direct path :mod:`ckmtool.channel._direct`, rays :mod:`ckmtool.channel._reflections`
and :mod:`ckmtool.channel._edges`).

Only :func:`evaluate` is meant to be called from outside this module (by ``world.py``). The direct
path tests each pair against the buildings that can touch it, and the three-edge diffraction runs
only on the few (pair, building) candidates inside the Fresnel margin (``docs/channel.md``, sections
2 and 7). A pair's result does not depend on the other pairs of the call or on threading.
"""

from __future__ import annotations

import os
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ckmtool.channel.formulas import (
    _fresnel_reflection,
    ground_reflection_coefficient,
    weissberger_factors,
)
from ckmtool.channel.params import ChannelOptions, ChannelParams
from ckmtool.channel.shadowing import _table_for
from ckmtool.horizon import PRUNE_MIN_BUILDINGS
from ckmtool.materials import complex_permittivity, material_coefficients
from ckmtool.scene import Scene
from ckmtool.units import free_space_path_loss_db, wavelength_m

__all__ = ["evaluate"]

_MIN_DISTANCE_M = 1.0  # FSPL guard: d -> max(d, 1 m)
_DEFAULT_WORKERS = min(os.cpu_count() or 1, 8)
_SMALL_BLOCK = 256  # windows up to this size are evaluated unmirrored
_EXHAUSTIVE = False  # polygon ray searches: examine every wall and edge (the tests' reference)


# ---------------------------------------------------------------------------------------- evaluation
class _Model:
    """Everything one call needs besides the pairs: sorted and mirrored boxes, wavelength, table."""

    def __init__(
        self,
        scene: Scene,
        frequency_hz: float,
        params: ChannelParams,
        shadowing: bool,
        as_polygons: bool = False,
    ):
        """``as_polygons``: a box scene's tables as for footprint polygons (its boxes as prisms)."""
        self.lam = wavelength_m(frequency_hz)
        self.params = params
        self.wall_eta = complex_permittivity(params.wall_material, frequency_hz)  # diffraction="utd"
        self.table = _table_for(scene, params) if shadowing else None
        self._grid = None
        self._horizons = None
        self.polygons = None
        if as_polygons or not scene.is_boxes:
            self._init_polygons(scene, frequency_hz)
            return
        boxes = scene.boxes("the world model")
        b = boxes[np.argsort(-boxes[:, 4], kind="stable")]
        pl = scene.plants[np.argsort(-scene.plants[:, 4], kind="stable")]
        # mirrored copies per octant (sx, sy), [4, k, 5] float32: x -> sx x maps [x0, x1] to [sx x0, sx x1] sorted
        self.buildings = np.stack([_mirror(b, *_signs(octant)) for octant in range(4)])
        self.plants = np.stack([_mirror(pl, *_signs(octant)) for octant in range(4)])
        # the unmirrored float32 boxes in float64, for the compiled ray loops
        self.boxes = np.ascontiguousarray(self.buildings[0], dtype=float)

    def _init_polygons(self, scene: Scene, frequency_hz: float) -> None:
        """A scene of footprint polygons (:mod:`ckmtool.channel._polygon_direct`): vertices in CSR
        form, bounding boxes and plants (float32, tallest first), the footprints' grid, and each
        building's wall material (its own, else ``ChannelParams.wall_material``) as P.2040
        coefficients and complex permittivity."""
        from ckmtool.channel import _polygon_direct
        from ckmtool.footprint_index import polygon_grid, tiered_grid

        order = np.argsort(-scene.tops_m, kind="stable")
        self.wall_coefficients = [
            material_coefficients(scene.materials[j], frequency_hz)
            if scene.materials[j]
            else self.params.wall_material
            for j in order
        ]
        self.wall_etas = np.array(
            [complex_permittivity(c, frequency_hz) for c in self.wall_coefficients], np.complex128
        )
        polys = [np.asarray(scene.footprints[j], dtype=np.float32) for j in order]
        self.verts = np.ascontiguousarray(np.concatenate(polys) if polys else np.zeros((0, 2)), np.float32)
        self.verts64 = self.verts.astype(float)  # the same vertices for the float64 ray loops
        self.offsets = np.concatenate([[0], np.cumsum([len(p) for p in polys])]).astype(np.int64)
        self.polygons = np.ascontiguousarray(scene.extents[order], np.float32)
        pl = scene.plants[np.argsort(-scene.plants[:, 4], kind="stable")]
        self.plants_flat = np.ascontiguousarray(pl, np.float32)
        self.polygon_index = polygon_grid(self.polygons[:, :4].astype(float))
        self.walls = _polygon_direct.wall_table(self.verts64, self.offsets, self.polygons)
        self.wall_start = np.searchsorted(self.walls[8], np.arange(len(order) + 1) - 0.5).astype(np.int64)
        self.height_tiers = tiered_grid(self.polygons[:, :4].astype(float))
        self.buildings = None

    def horizons(self):
        """The lower ends' horizons of the single-edge ray search, kept across calls
        (:class:`ckmtool.horizon.HorizonCache`), built on the first call."""
        if self._horizons is None:
            from ckmtool.channel import _polygon_edges

            def lookup(lows, slots, slopes, kept_all, n_kept):
                _polygon_edges.horizons(
                    lows,
                    slots,
                    self.verts64,
                    self.offsets,
                    self.polygons,
                    *self.polygon_index,
                    slopes,
                    kept_all,
                    n_kept,
                )

            from ckmtool.horizon import HorizonCache

            self._horizons = HorizonCache(lookup, len(self.polygons))
        return self._horizons

    def footprint_grid(self):
        """``(numbers [5], start, items, top)``: the uniform grid of the unmirrored footprints that the
        compiled leg tests walk (:func:`ckmtool.channel._reflections.footprint_grid`), built once."""
        if self._grid is None:
            from ckmtool.channel import _reflections

            x0, y0, cell, nx, ny, start, items, top = _reflections.footprint_grid(self.boxes)
            self._grid = (np.array([x0, y0, cell, nx, ny], float), start, items, top)
        return self._grid


_MODELS: dict = {}  # (id(scene), frequency, params, shadowing) -> (weakref to scene, _Model)
_MODELS_LOCK = threading.Lock()


def _model_for(scene: Scene, frequency_hz: float, params: ChannelParams, shadowing: bool) -> _Model:
    """Cached :class:`_Model` per scene object (scenes are immutable; hashing one costs a SHA-256)."""
    key = (id(scene), frequency_hz, params, shadowing)
    hit = _MODELS.get(key)
    if hit is not None and hit[0]() is scene:
        return hit[1]
    model = _Model(scene, frequency_hz, params, shadowing)
    with _MODELS_LOCK:
        if len(_MODELS) >= 16:
            _MODELS.pop(next(iter(_MODELS)))
        _MODELS[key] = (weakref.ref(scene), model)
    return model


def _signs(octant: int):
    return (-1.0 if octant & 2 else 1.0), (-1.0 if octant & 1 else 1.0)


def _mirror(boxes: np.ndarray, sx: float, sy: float) -> np.ndarray:
    x = np.sort(sx * boxes[:, [0, 2]], axis=1)
    y = np.sort(sy * boxes[:, [1, 3]], axis=1)
    return np.ascontiguousarray(
        np.column_stack([x[:, 0], y[:, 0], x[:, 1], y[:, 1], boxes[:, 4]]), np.float32
    )


def _evaluate(
    model: _Model,
    uav,
    gu,
    out: dict,
    *,
    vegetation: bool,
    shadowing: bool,
    frequency_hz: float,
    deygout=False,
):
    """Fill the output arrays ``out`` (``[n]`` each, see :class:`ChannelTerms`; plus ``depth_m``).

    Pairs are processed in windows of ``8 chunk_pairs`` (threaded; the compiled direct path
    :func:`ckmtool.channel._direct.direct_path` releases the GIL). In a window of more than
    ``_SMALL_BLOCK`` pairs every pair is mirrored into its octant (``dx, dy >= 0``), in a smaller one
    none is (the frames of the NumPy kernel this replaced, whose bits the results keep). Every
    temporary is window-sized.
    """
    from ckmtool.channel import _direct

    n = len(uav)
    params = model.params
    window = 8 * params.chunk_pairs
    fspl_at_1m = float(free_space_path_loss_db(1.0, frequency_hz))
    q_scale = np.float32(2.0 / model.lam)
    margin_c = _direct.margin_coefficient(model.lam)

    lin, power = weissberger_factors(frequency_hz)
    table, step = model.table if shadowing else (np.zeros((2, 2), np.float32), 1.0)
    tail = (
        fspl_at_1m,
        float(params.max_diffraction_db),
        lin,
        power,
        float(params.max_vegetation_db),
        bool(shadowing),
        np.float32(1.0 / step),
        float(params.sigma_los_db),
        float(params.sigma_nlos_db),
    )
    keys = ("los", "fspl_db", "diffraction_db", "vegetation_db", "shadow_db", "gain_db")

    def work(start):
        sl = slice(start, min(start + window, n))
        m = sl.stop - sl.start
        depth32 = np.empty(m, np.float32)
        if model.polygons is not None:
            from ckmtool.channel import _polygon_direct

            _polygon_direct.direct_path(
                uav[sl],
                gu[sl],
                model.verts,
                model.offsets,
                model.polygons,
                *model.polygon_index,
                model.plants_flat,
                q_scale,
                margin_c,
                deygout,
                vegetation,
                tail,
                table,
                tuple(out[k][sl] for k in keys),
                depth32,
            )
            if "depth_m" in out:
                out["depth_m"][sl] = depth32
            return
        _direct.direct_path(
            uav[sl],
            gu[sl],
            m > _SMALL_BLOCK,  # a small window is evaluated unmirrored
            model.buildings,
            model.plants,
            q_scale,
            margin_c,
            deygout,
            vegetation,
            tail,
            table,
            tuple(out[k][sl] for k in keys),
            depth32,
        )
        if "depth_m" in out:
            out["depth_m"][sl] = depth32

    starts = range(0, n, window)
    workers = params.workers if params.workers is not None else _DEFAULT_WORKERS
    if workers > 1 and len(starts) > 1:
        with ThreadPoolExecutor(max_workers=min(workers, len(starts))) as pool:
            list(pool.map(work, starts))
    else:
        for start in starts:
            work(start)


def _outputs(n: int, *, vegetation: bool, shadowing: bool, depth: bool = False) -> dict:
    zeros = np.zeros  # terms that are switched off stay 0
    out = {
        "gain_db": np.empty(n),
        "los": np.empty(n, bool),
        "fspl_db": np.empty(n),
        "diffraction_db": np.empty(n),
        "vegetation_db": np.empty(n) if vegetation else zeros(n),
        "shadow_db": np.empty(n) if shadowing else zeros(n),
        "reflection_db": zeros(n),
    }
    if depth:
        out["depth_m"] = np.empty(n)
    return out


def evaluate(
    scene: Scene,
    uav: np.ndarray,
    gu: np.ndarray,
    *,
    frequency_hz: float,
    params: ChannelParams,
    options: ChannelOptions,
    depth: bool = False,
    cached: bool = True,
) -> dict:
    """Every term of the world model for checked pairs ``uav, gu [n, 3]`` (float64). [dict of ``[n]``]

    Returns the fields of :class:`~ckmtool.channel.params.ChannelTerms` as a dict, plus ``depth_m``
    (foliage depth) when ``depth``. ``cached=False`` builds a one-off model instead of using the
    per-scene cache (for throw-away scenes). ``options`` holds the switches;
    ``options.diffraction`` is ``"epstein"`` (the sum over buildings), ``"deygout"`` (Deygout's
    method; both in :func:`ckmtool.channel._direct.direct_path`) or ``"utd"`` (an NLoS pair's clear single-edge UTD rays, :func:`_utd_edge_power`, where it has
    any; Deygout's knife edges where not);
    ``options.wall_reflections`` adds the first-order specular reflections off building walls
    (:func:`_wall_power`) to ``reflection_db``.
    """
    shadowing, vegetation = options.shadowing, options.vegetation
    diffraction = options.diffraction
    n = len(uav)
    if cached:
        model = _model_for(scene, float(frequency_hz), params, bool(shadowing))
    else:
        model = _Model(scene, frequency_hz, params, shadowing=shadowing)
    out = _outputs(n, vegetation=vegetation, shadowing=shadowing, depth=depth)
    if n:
        deygout = diffraction in ("deygout", "utd")
        _evaluate(
            model,
            uav,
            gu,
            out,
            vegetation=vegetation,
            shadowing=shadowing,
            frequency_hz=frequency_hz,
            deygout=deygout,
        )
    if diffraction == "utd" and n and scene.n_buildings:
        # the clear single-edge UTD rays replace the knife edges where a pair has one
        rows, power = _nlos_edge_power(model, uav, gu, out["los"])
        has = power > 0
        rows, new_db = rows[has], -10.0 * np.log10(power[has])
        out["gain_db"][rows] -= new_db - out["diffraction_db"][rows]
        out["diffraction_db"][rows] = new_db
    if options.ground_reflection and n:
        refl = _reflection_db(model, uav, gu, out["los"], frequency_hz)
        out["reflection_db"] = refl
        out["gain_db"] += refl
    if options.wall_reflections and n and scene.n_buildings:
        # R = 10 log10((P_geo (1 + ground) + P_walls) / P_geo): every reflected ray added in power;
        # only the pairs that have a wall ray change
        wall = _wall_power(model, uav, gu, frequency_hz)
        if options.double_wall_reflections:  # NLoS pairs only: beside a direct ray they add ~nothing
            nlos = np.flatnonzero(~out["los"])
            wall[nlos] += _double_wall_power(model, scene, uav[nlos], gu[nlos], frequency_hz)
        hit = np.flatnonzero(wall)
        wall = wall[hit]
        geo_db = out["fspl_db"][hit] + out["diffraction_db"][hit] + out["vegetation_db"][hit]
        refl = 10.0 * np.log10(10.0 ** (out["reflection_db"][hit] / 10.0) + wall * 10.0 ** (geo_db / 10.0))
        out["gain_db"][hit] += refl - out["reflection_db"][hit]
        out["reflection_db"][hit] = refl
    return out


def single_edge_power(scene: Scene, uav, gu, *, frequency_hz: float, params: ChannelParams) -> np.ndarray:
    """Summed power of the clear single-edge UTD rays of checked pairs ``uav, gu [n, 3]`` over free
    space at the direct length (:func:`_utd_edge_power`), at most 1; 0 for LoS pairs and for NLoS
    pairs without such a ray (which ``diffraction: utd`` leaves to Deygout's knife edges). [-, n]"""
    model = _model_for(scene, float(frequency_hz), params, False)
    out = _outputs(len(uav), vegetation=False, shadowing=False, depth=False)
    power = np.zeros(len(uav))
    if len(uav) and scene.n_buildings:
        _evaluate(
            model, uav, gu, out, vegetation=False, shadowing=False, frequency_hz=frequency_hz, deygout=False
        )
        rows, power[rows] = _nlos_edge_power(model, uav, gu, out["los"])
    return power


def _nlos_edge_power(model: _Model, uav, gu, los) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, power)``: the NLoS pairs and their clear single-edge rays' power (:func:`_utd_edge_power`),
    at most free space."""
    rows = np.flatnonzero(~los)
    return rows, np.minimum(_utd_edge_power(model, uav, gu, rows), 1.0)


def _map_slices(fn, n: int, params: ChannelParams, min_rows: int) -> list:
    """``[fn(slice), ...]`` over contiguous slices of ``range(n)`` in order: one slice per thread
    (``params.workers``; ``None``: one per CPU, up to 8), each of at least ``min_rows`` rows. The
    compiled loops ``fn`` runs release the GIL."""
    workers = params.workers if params.workers is not None else _DEFAULT_WORKERS
    parts = min(workers, max(1, n // min_rows))
    if parts == 1:
        return [fn(slice(0, n))]
    slices = [slice(n * i // parts, n * (i + 1) // parts) for i in range(parts)]
    with ThreadPoolExecutor(max_workers=parts) as pool:
        return list(pool.map(fn, slices))


def _wall_power(model: _Model, uav, gu, frequency_hz: float) -> np.ndarray:
    """Summed power gain of the first-order specular reflections off building walls. [-, n]

    Image method (e.g. Rappaport, *Wireless Communications*, 2nd ed., section 4.6): a wall in the
    plane ``x_a = c`` with outward sign ``s`` reflects a pair iff both ends lie outside it
    (``du = s (u_a - c) > 0``, ``dg = s (g_a - c) > 0``) and the line from the UAV to the user's
    image (``g_a -> 2c - g_a``) crosses the plane inside the wall: at ``t = du / (du + dg)`` the other
    horizontal coordinate lies within the wall and the height within ``[0, h]``. The reflected
    length is ``d_r = |u - g'|`` and the grazing angle ``psi = asin((du + dg) / d_r)``; the ray
    counts when both legs miss every building (geometric test, like the ground ray), with power
    ``|Gamma(psi)|^2 (lambda / (4 pi d_r))^2`` (polarisation-averaged Fresnel coefficient of
    ``ChannelParams.wall_material``, ITU-R P.2040-3). Foliage on the legs is not counted. The loops
    are compiled (:mod:`ckmtool.channel._reflections`).
    """
    from ckmtool.channel import _reflections

    uav = np.ascontiguousarray(uav, dtype=float)
    gu = np.ascontiguousarray(gu, dtype=float)
    out = np.zeros(len(uav))
    if model.polygons is not None:
        from ckmtool.channel import _polygon_direct

        def search(sl):
            pair, d_r, sin_psi, which = _polygon_direct.wall_rays(
                uav[sl],
                gu[sl],
                model.walls,
                model.wall_start,
                model.verts64,
                model.offsets,
                model.polygons,
                *model.polygon_index,
                *model.height_tiers,
                _EXHAUSTIVE,
            )
            return pair + sl.start, d_r, sin_psi, which
    else:
        b = model.boxes  # unmirrored, tallest first
        grid = model.footprint_grid()

        def search(sl):
            pair, spec, d_r, sin_psi = _reflections.candidates(uav[sl], gu[sl], b)
            clear = _reflections.legs_clear(uav[sl], gu[sl], pair, spec, b, *grid)
            return pair + sl.start, d_r, sin_psi, clear

    found = _map_slices(search, len(uav), model.params, 8192)
    pair, d_r, sin_psi, clear = (np.concatenate(x) for x in zip(*found, strict=True))
    if not len(pair):
        return out
    psi = np.arcsin(np.clip(sin_psi, 0.0, 1.0))
    if model.polygons is None:
        gamma2 = ground_reflection_coefficient(psi, frequency_hz, model.params.wall_material)
    else:  # each wall of its building's material; every polygon ray found is clear
        which, clear = clear, np.ones(len(pair), bool)
        gamma2 = np.empty(len(pair))
        for coeffs in set(model.wall_coefficients):
            rows = np.flatnonzero([model.wall_coefficients[j] == coeffs for j in which])
            gamma2[rows] = ground_reflection_coefficient(psi[rows], frequency_hz, coeffs)
    power = np.where(clear, gamma2 * (model.lam / (4.0 * np.pi * np.maximum(d_r, _MIN_DISTANCE_M))) ** 2, 0.0)
    np.add.at(out, pair, power)
    return out


def _polygon_twin(model: _Model, scene: Scene, frequency_hz: float) -> _Model:
    """``model`` itself for a scene of footprint polygons; for a box scene, its boxes as polygon
    prisms (the tables of :meth:`_Model._init_polygons`), built once and kept on ``model``: the
    searches written for polygons only (the double wall reflections) run on it."""
    if model.polygons is not None:
        return model
    twin = getattr(model, "_twin", None)
    if twin is None:
        twin = model._twin = _Model(scene, frequency_hz, model.params, False, as_polygons=True)
    return twin


_NO_HORIZON = np.full(1, -1, np.int64)
"""``n_kept`` of a search without horizons (slot 0 keeps every building)."""


def _double_wall_power(model: _Model, scene: Scene, uav, gu, frequency_hz: float) -> np.ndarray:
    """Summed power gain of the second-order specular reflections off two building walls (the two
    walls of a street canyon, a courtyard's corner). [-, n]

    Image method (:func:`ckmtool.channel._polygon_direct.double_wall_rays`): each clear ray has the
    power ``(|G_TE,1 G_TE,2|^2 + |G_TM,1 G_TM,2|^2) / 2 (lambda / (4 pi d_r))^2``, the Fresnel
    coefficients of each wall's material at its grazing angle and ``d_r`` the unfolded length. The
    polarisations are carried from wall to wall as TE to TE and TM to TM: exact for two parallel
    walls (one plane of incidence), an approximation for others. Box scenes are searched as polygon
    prisms (:func:`_polygon_twin`).
    """
    from ckmtool.channel import _polygon_direct

    poly = _polygon_twin(model, scene, frequency_hz)
    uav = np.ascontiguousarray(uav, dtype=float)
    gu = np.ascontiguousarray(gu, dtype=float)
    out = np.zeros(len(uav))
    if not len(uav):
        return out
    # searched in the order of the lower ends, whose horizons (the single-edge search's, kept
    # across calls) leave out the second walls they hide
    low = np.where((gu[:, 2] <= uav[:, 2])[:, None], gu, uav)
    order = np.lexsort((low[:, 2], low[:, 1], low[:, 0]))
    horizons = poly.horizons()
    no_horizon = _EXHAUSTIVE or len(poly.polygons) < PRUNE_MIN_BUILDINGS
    found = []

    def workers_map(fn, n):
        _map_slices(fn, n, model.params, 64)

    with horizons.lock:
        for chunk, hidx in horizons.chunks(low[order], no_horizon, workers_map):
            rows = order[chunk]

            def search(sl, rows=rows, hidx=hidx):
                pair, d_r, sin1, sin2, w1, w2 = _polygon_direct.double_wall_rays(
                    uav[rows[sl]],
                    gu[rows[sl]],
                    poly.walls,
                    poly.wall_start,
                    poly.verts64,
                    poly.offsets,
                    poly.polygons,
                    *poly.polygon_index,
                    *poly.height_tiers,
                    _EXHAUSTIVE,
                    hidx[sl],  # all 0 without horizons
                    horizons.arrays[1],
                    _NO_HORIZON if no_horizon else horizons.arrays[2],
                )
                return rows[sl][pair], d_r, sin1, sin2, w1, w2

            found += _map_slices(search, len(rows), model.params, 8192)
    pair, d_r, sin1, sin2, w1, w2 = (np.concatenate(x) for x in zip(*found, strict=True))
    if not len(pair):
        return out
    te1, tm1 = _fresnel_reflection(np.clip(sin1, 0.0, 1.0), poly.wall_etas[w1])
    te2, tm2 = _fresnel_reflection(np.clip(sin2, 0.0, 1.0), poly.wall_etas[w2])
    gamma2 = 0.5 * (np.abs(te1 * te2) ** 2 + np.abs(tm1 * tm2) ** 2)
    np.add.at(out, pair, gamma2 * (model.lam / (4.0 * np.pi * np.maximum(d_r, _MIN_DISTANCE_M))) ** 2)
    return out


EDGE_MIN_POWER = 1e-8
"""Single-edge rays weaker than this (80 dB below free space) are not traced (``diffraction: utd``). [-]"""


def _utd_edge_power(model: _Model, uav, gu, rows: np.ndarray) -> np.ndarray:
    """Summed power of the clear single-edge UTD rays of the pairs ``rows``, over free space at the
    direct length. [-, len(rows)]

    Every vertical corner and roof edge of every building (:mod:`ckmtool.channel._edges`): the
    diffraction point by Keller's law, the power of
    :func:`~ckmtool.channel.formulas.wedge_diffraction_power` (walls of ``ChannelParams.wall_material``),
    both legs free of buildings. The rays are added in power, as :func:`_wall_power`'s are. On
    polygons the search leaves out the edges whose rays are above their roof or blocked (the reach
    disk, the lower end's horizon: :mod:`ckmtool.channel._polygon_edges`), within the trace's 1 %.
    """
    from ckmtool.channel import _edges

    uav = np.ascontiguousarray(uav, dtype=float)
    gu = np.ascontiguousarray(gu, dtype=float)
    k, eta = 2.0 * np.pi / model.lam, complex(model.wall_eta)
    if model.polygons is None:
        b = model.boxes  # unmirrored, tallest first
        grid = model.footprint_grid()

        def search(sl):
            return _edges.edge_power(uav, gu, rows[sl], b, *grid, k, eta, EDGE_MIN_POWER)

        return np.concatenate(_map_slices(search, len(rows), model.params, 256))
    from ckmtool.channel import _polygon_edges

    exhaustive = _EXHAUSTIVE or len(model.polygons) < PRUNE_MIN_BUILDINGS
    # pairs that share their lower end share its horizon (exact: a pair's power does not depend on
    # the others): searched in the order of the lower ends, put back in the callers' order
    low = np.where((gu[rows, 2] <= uav[rows, 2])[:, None], gu[rows], uav[rows])
    order = np.lexsort((low[:, 2], low[:, 1], low[:, 0]))
    by_low = rows[order]
    horizons = model.horizons()
    power = np.empty(len(rows))

    def workers_map(fn, n):
        _map_slices(fn, n, model.params, 64)

    with horizons.lock:
        for chunk, hidx in horizons.chunks(low[order], exhaustive, workers_map):

            def search(sl, chunk=chunk, hidx=hidx):
                return _polygon_edges.edge_power(
                    uav,
                    gu,
                    by_low[chunk][sl],
                    model.verts64,
                    model.offsets,
                    model.polygons,
                    *model.polygon_index,
                    *model.height_tiers,
                    k,
                    model.wall_etas,
                    EDGE_MIN_POWER,
                    exhaustive,
                    hidx[sl],
                    *horizons.arrays,
                )

            power[order[chunk]] = np.concatenate(
                _map_slices(search, chunk.stop - chunk.start, model.params, 256)
            )
    return power


def _reflection_db(model: _Model, uav, gu, los, frequency_hz):
    """Ground-reflected ray on LoS links whose two legs are free of buildings. [dB, n]

    Image method over flat ground z = 0: the specular point lies at the horizontal fraction
    ``z_u / (z_u + z_g)`` from the UAV; reflected length ``d_r = sqrt(d_h^2 + (z_u + z_g)^2)``;
    grazing angle ``psi = atan((z_u + z_g) / d_h)``. Incoherent power sum with the direct ray:
    ``R = 10 log10(1 + |Gamma(psi)|^2 (d / d_r)^2)``. The search and the legs' blocking test are
    compiled (:func:`ckmtool.channel._reflections.ground_rays`, threaded over slices of the pairs).
    """
    from ckmtool.channel import _reflections

    out = np.zeros(len(uav))
    uav, gu = np.ascontiguousarray(uav, dtype=float), np.ascontiguousarray(gu, dtype=float)
    los = np.ascontiguousarray(los)
    if model.polygons is not None:
        from ckmtool.channel import _polygon_direct

        def search(sl):
            pair, psi, ratio = _polygon_direct.ground_rays(
                uav[sl],
                gu[sl],
                los[sl],
                model.verts,
                model.offsets,
                model.polygons,
                *model.polygon_index,
                _MIN_DISTANCE_M,
            )
            return pair + sl.start, psi, ratio
    else:
        b = model.boxes
        grid = model.footprint_grid()

        def search(sl):
            pair, psi, ratio = _reflections.ground_rays(uav[sl], gu[sl], los[sl], b, _MIN_DISTANCE_M, *grid)
            return pair + sl.start, psi, ratio

    found = _map_slices(search, len(uav), model.params, 8192)
    pair, psi, ratio = (np.concatenate(x) for x in zip(*found, strict=True))
    gamma2 = ground_reflection_coefficient(psi, frequency_hz, model.params.ground_material)
    out[pair] = 10.0 * np.log10(1.0 + gamma2 * ratio**2)
    return out
