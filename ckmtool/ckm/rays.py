"""Propagation-geometry features of blocked links: the single-edge and the wall-reflected rays.

The ``field`` CKM's city features (:mod:`ckmtool.ckm.city`) describe the straight segment between
the two terminals. When a building blocks it, what reaches the user goes *round* something: over a
roof edge, round a vertical corner, or off a wall. This module finds those rays from the scene's
footprints alone, as a ray tracer would at first order, and gives the map their geometry; the map
learns what each geometry costs from its labels. **Boundary:** like :mod:`ckmtool.ckm.city`, it
never imports the world model (``ckmtool.channel``).

For a link with lower end ``a``, higher end ``b``, ``d = |b - a|``, wavelength ``lambda``; every
building is a prism of its counter-clockwise footprint ``v_0 .. v_{k-1}`` up to its roof ``h``:

- **Edges.** Each footprint vertex is a vertical edge ``(v, 0) .. (v, h)``; each footprint side
  ``v_i -> v_{i+1}`` is a roof edge at ``z = h``. The diffraction point on an edge's line is where
  the path ``a -> P -> b`` is shortest (Keller's law): with ``tau`` the ends' coordinates along the
  line and ``r`` their distances to it, ``tau_P = tau_a + (tau_b - tau_a) r_a / (r_a + r_b)``; the
  ray exists when ``P`` lies on the edge and both legs ``a -> P`` and ``P -> b`` miss every
  building (the point moved :data:`OFFSET_M` off the edge, outwards, for that test).
- **Excess path and knife-edge power.** ``delta = |a - P| + |P - b| - d``, ``v = 2 sqrt(delta /
  lambda)`` (the knife-edge ``v`` of an edge with that excess path, ITU-R P.526-15 section 4.1:
  ``v^2 = 4 delta / lambda`` to first order), power ``10^(-J(v) / 10) (d / (s_1 + s_2))^2``
  relative to free space at ``d``.
- **UTD power** of an edge ray: the uniform theory of diffraction of a wedge of exterior angle
  ``n pi`` whose faces are its building's material (:func:`ckmtool.wedge.wedge_power`: Kouyoumjian
  & Pathak's coefficient with Luebbers' reflection matrices, in the form Sionna RT 2.2 uses, the
  field vanishing on both faces), traced from the higher end; power relative to free space at
  ``d``: ``P (s_1 + s_2)^2 / d^2`` scaled by ``(d / (s_1 + s_2))^2``. The material is the scene's
  (``Scene.materials``), else ``RayGeometry.default_material``. A reflex corner of a concave
  footprint is no wedge (power 0). Maps trained before this form (``ckm.json`` without
  ``ray_wedge``) read the perfectly conducting wedge of :func:`utd_wedge_power` instead (``utd="pec"``).
- **Wedge angles** of the strongest edge ray: the angles of the two ends round the edge, measured
  from its first face through the outside and divided by the exterior angle (in ``[0, 1]``), and the
  exterior angle over ``pi`` (``n`` of the UTD wedge: 1.5 at a right-angled corner or a roof edge).
  The knife edge ignores them; a wedge does not, and the map can learn how.
- **Walls.** Each footprint side is a wall ``0 <= z <= h``. With the outward normal ``n``, both ends
  in front of it (``du = n . (a - v_i) > 0``, ``dg = n . (b - v_i) > 0``) and the image ``b'`` of
  ``b``, the specular point is ``a + (b' - a) du / (du + dg)``; the ray exists when that point lies
  on the wall and both legs miss every building. Its length ``d_r = |b' - a|``, grazing angle
  ``sin psi = (du + dg) / d_r``.

- **Two walls** (``two_walls=True``, :data:`TWO_WALL_FEATURES`: a street canyon's second-order
  reflections, which the ``city`` profile's world adds). Wall 1 seen from ``b``, wall 2 from ``a``:
  ``a`` mirrored in wall 2 is ``a'``, ``a'`` mirrored in wall 1 is ``a''``; the line ``b -> a''``
  meets wall 1 at ``s_1``, the line ``s_1 -> a'`` meets wall 2 at ``s_2``; the ray exists when both
  points lie on their walls, not above their roofs, and the legs ``b -> s_1 -> s_2 -> a`` miss every
  building. ``d_r = |b - a''|``; the grazing angles' sines at the two walls. Searched among the
  buildings within the reach of their roofs from ``a``
  (:func:`ckmtool.horizon.double_reach_m`).

Columns (:data:`RAY_FEATURES`), for blocked links (``los == 0``); a link with a clear straight
segment gets the values of "no such ray" (it does not need one):

=====================  ========================================================================  =====
feature                definition                                                                unit
=====================  ========================================================================  =====
``edge_loss_db``       ``-10 log10`` of the summed knife-edge power of the edge rays, in         dB
                       ``[0, EDGE_LOSS_CAP_DB]`` (the cap when there is none)
``utd_loss_db``        the same with each ray's power from the UTD of a wedge of its building's  dB
                       material (below) instead of the knife edge
``n_edge_rays``        number of edge rays                                                       1
``edge_v``             ``v`` of the strongest edge ray (``V_MAX`` when there is none)            1
``edge_phi_low``       angle of the lower end round the strongest ray's edge / exterior angle    1
``edge_phi_high``      the same for the higher end                                               1
``edge_wedge_n``       exterior angle / ``pi`` of that edge (0 when there is none)               1
``edge_vertical``      1 when that edge is a vertical corner, 0 a roof edge (or none)            1
``wall_gain_db``       ``10 log10 sum (d / d_r)^2`` over the wall rays, in ``[-WALL_FLOOR_DB,    dB
                       0]`` (the floor when there is none)
``n_wall_rays``        number of wall rays                                                       1
``wall_sin_psi``       ``sin psi`` of the wall ray of the largest ``(d / d_r)^2`` (0: none)     1
``wall2_gain_db``      (two walls) ``10 log10 sum (d / d_r)^2`` over the two-wall rays, clipped   dB
                       as ``wall_gain_db``
``n_wall2_rays``       (two walls) number of two-wall rays                                      1
``wall2_sin_psi1, 2``  (two walls) the grazing sines at wall 1 and 2 of the strongest (0: none)  1
=====================  ========================================================================  =====

The search: the buildings within ``sqrt(R^2 + 2 R d_h) / 2`` of the link's horizontal segment
(``R`` = :data:`SEARCH_RADIUS_M`; a grid index over the footprints,
:func:`ckmtool.footprint_index.near_buildings`): their walls, and their edges inside the ellipse
``r_a + r_b <= d_h + R`` (which that band holds whole) whose knife-edge power is above
:data:`MIN_EDGE_POWER`, are leg-tested. Candidates and leg tests are one compiled loop per link
(:func:`ckmtool.ckm._ray_search.ray_search`, float64; its leg test agrees with the LoS feature's,
:func:`ckmtool.ckm.city.segments_clear`, on boxes and polygons alike); the UTD powers and the per-link sums are NumPy.
On a scene of at least :data:`ckmtool.horizon.PRUNE_MIN_BUILDINGS` buildings the lower end's horizon
(:mod:`ckmtool.horizon`) leaves out the buildings it hides and the candidates whose point it hides
before their leg tests (each has a blocked leg from the lower end, so the rays found are the
exhaustive search's, bit for bit), and a leg's grid cells are walked only below the tallest roof;
the horizons are kept across calls (:attr:`RayGeometry.horizons`: a mission's users are the lower
ends of every step's links).
**Cost** grows with the buildings near a link (rates in docs/ckm.md, ``benchmarks/ckm_inference.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ckmtool.ckm._ray_search import horizons, ray_search, two_wall_search
from ckmtool.ckm.city import CityGeometry, strongest_per_row
from ckmtool.errors import UserError
from ckmtool.horizon import _RINGS, _SECTORS, PRUNE_MIN_BUILDINGS, HorizonCache
from ckmtool.units import SPEED_OF_LIGHT_MPS

RAY_FEATURES = (
    "edge_loss_db",
    "utd_loss_db",
    "n_edge_rays",
    "edge_v",
    "edge_phi_low",
    "edge_phi_high",
    "edge_wedge_n",
    "edge_vertical",
    "wall_gain_db",
    "n_wall_rays",
    "wall_sin_psi",
)
"""Column names of :func:`ray_features`, in order."""
TWO_WALL_FEATURES = ("wall2_gain_db", "n_wall2_rays", "wall2_sin_psi1", "wall2_sin_psi2")
"""Columns :func:`ray_features` appends with ``two_walls=True`` (module docstring, "Two walls")."""
EDGE_LOSS_CAP_DB = 60.0
"""``edge_loss_db`` of a link without edge rays (and its upper clip). [dB]"""
WALL_FLOOR_DB = 60.0
"""``wall_gain_db`` of a link without wall rays is ``-WALL_FLOOR_DB`` (and its lower clip). [dB]"""
V_MAX = 30.0
"""Upper clip of ``edge_v``, and its value without an edge ray."""
SEARCH_RADIUS_M = 200.0
"""Edges farther than this from the link (ellipse ``r_a + r_b <= d_h + radius``) are skipped, by
default (:func:`ray_features`' ``search_m``): the search of the maps written before the material
wedge; a field map's own is ``field.ray_search_m``. [m]"""
# The buildings searched are those within the ellipse's half-width of the link's segment (a grid
# index over the footprints): every point of the ellipse r_a + r_b <= d_h + R lies within
# sqrt(R^2 + 2 R d_h) / 2 of the segment, so no edge of the ellipse is missed.
DEFAULT_WALL_MATERIAL = "concrete"
"""Material of the walls a scene names none for (the world model's ``ChannelParams.wall_material``
is concrete too; a labeller with other walls is what the map's training corrects)."""
UTD_FORMS = ("wedge", "pec")
"""``utd_loss_db``'s wedge: ``"wedge"`` (the building's material, :func:`ckmtool.wedge.wedge_power`)
or ``"pec"`` (a perfectly conducting wedge, :func:`utd_wedge_power`: maps trained before the first)."""
MIN_EDGE_POWER = 1e-6
"""Edge rays weaker than this (60 dB under free space, knife-edge estimate) are not leg-tested, by
default (:func:`ray_features`' ``min_power``): as :data:`SEARCH_RADIUS_M`, the maps' before the
material wedge; a field map's own is ``field.ray_min_power``."""
OFFSET_M = 0.05
"""The diffraction or reflection point is moved this far off its building for the leg tests. [m]"""
HORIZON_CACHE_BYTES = 64 * 2**20
"""Memory of the horizons a :class:`RayGeometry` keeps across calls (512 to 4 096 of them): a
vectorised mission of 8 environments with ``pec``'s 16 positions per user asks for 1 920. [B]"""
_CHUNK_ROWS = 4096  # links per chunk
NO_RAY = np.array(
    [EDGE_LOSS_CAP_DB, EDGE_LOSS_CAP_DB, 0, V_MAX, 0, 0, 0, 0, -WALL_FLOOR_DB, 0, 0], dtype=np.float32
)
"""The row of a link without any such ray (and of a link whose straight segment is clear)."""
NO_TWO_WALL_RAY = np.array([-WALL_FLOOR_DB, 0, 0, 0], dtype=np.float32)
"""The :data:`TWO_WALL_FEATURES` of a link without a two-wall ray (and of a clear link)."""


@dataclass(frozen=True)
class RayGeometry:
    """A scene's footprints as edges and walls (:meth:`from_scene`), with the LoS test's geometry."""

    city: CityGeometry
    """The scene prepared for the legs' LoS tests."""
    vertex: np.ndarray
    """``[V, 2]`` footprint vertices, counter-clockwise per building. [m]"""
    top: np.ndarray
    """``[V]`` roof height of each vertex's building. [m]"""
    along: np.ndarray
    """``[V, 2]`` unit vector along the side ``vertex -> next vertex``."""
    length: np.ndarray
    """``[V]`` its length. [m]"""
    normal: np.ndarray
    """``[V, 2]`` its outward unit normal."""
    bisector: np.ndarray
    """``[V, 2]`` outward unit bisector at each vertex (the leg tests' offset)."""
    angle0: np.ndarray
    """``[V]`` direction of the vertex's first face (towards the previous vertex). [rad]"""
    exterior: np.ndarray
    """``[V]`` exterior angle of the corner, from the first face through the outside to the second. [rad]"""
    first: np.ndarray
    """``[B + 1]`` building ``j``'s vertices are ``first[j] .. first[j + 1] - 1``."""
    building_top: np.ndarray
    """``[B]`` roof height of each building. [m]"""
    bbox: np.ndarray
    """``[B, 4]`` bounding box ``x0, y0, x1, y1`` of each footprint. [m]"""
    index: tuple
    """The footprints' grid (:func:`ckmtool.footprint_index.polygon_grid`)."""
    materials: tuple
    """The distinct material names of the buildings (``""``: the scene names none)."""
    material_index: np.ndarray
    """``[B]`` each building's entry of :attr:`materials`."""
    default_material: str = DEFAULT_WALL_MATERIAL
    """The ITU-R P.2040 material of walls the scene names none for (:data:`DEFAULT_WALL_MATERIAL`)."""
    horizons: HorizonCache | None = field(default=None, compare=False, repr=False)
    """The lower ends' horizons, kept across calls (a mission's users are the lower ends of every
    step's links); ``None`` below :data:`ckmtool.horizon.PRUNE_MIN_BUILDINGS` buildings."""

    def etas(self, frequency_hz: float) -> np.ndarray:
        """``[B]`` complex relative permittivity of each building's faces at ``frequency_hz``."""
        from ckmtool.materials import complex_permittivity, material_coefficients

        per_name = np.array(
            [
                complex_permittivity(
                    material_coefficients(m or self.default_material, frequency_hz), frequency_hz
                )
                for m in self.materials
            ]
            or [0j],
            np.complex128,
        )
        return np.ascontiguousarray(per_name[self.material_index])

    @classmethod
    def from_scene(
        cls, scene, city: CityGeometry | None = None, *, default_material: str = DEFAULT_WALL_MATERIAL
    ) -> RayGeometry:
        """Edges and walls of ``scene``'s footprints (``city``: its prepared LoS geometry, if at hand;
        ``default_material``: the material of walls the scene names none for)."""
        names, material_index = np.unique(np.asarray(scene.materials, dtype=str), return_inverse=True)
        materials = {"materials": tuple(map(str, names)), "material_index": material_index.reshape(-1)}
        materials["default_material"] = default_material
        verts, tops, nxt, prv, offset = [], [], [], [], 0
        for poly, top in zip(scene.footprints, scene.tops_m, strict=True):
            p = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
            k = len(p)
            idx = np.arange(k) + offset
            verts.append(p)
            tops.append(np.full(k, float(top)))
            nxt.append(np.roll(idx, -1))
            prv.append(np.roll(idx, 1))
            offset += k
        from ckmtool.footprint_index import polygon_grid

        if not verts:
            z2, z1 = np.zeros((0, 2)), np.zeros(0)
            index = polygon_grid(np.zeros((0, 4)))
            geometry = city or CityGeometry.from_scene(scene)
            return cls(
                geometry, z2, z1, z2, z1, z2, z2, z1, z1, np.zeros(1, np.int64), z1, np.zeros((0, 4)), index,
                **materials,
            )  # fmt: skip
        vertex = np.concatenate(verts)
        nxt, prv = np.concatenate(nxt), np.concatenate(prv)
        side = vertex[nxt] - vertex
        length = np.maximum(np.hypot(side[:, 0], side[:, 1]), 1e-9)
        along = side / length[:, None]
        normal = np.column_stack([along[:, 1], -along[:, 0]])  # right of a CCW side: outwards
        bis = normal + normal[prv]
        bis /= np.maximum(np.hypot(bis[:, 0], bis[:, 1]), 1e-9)[:, None]
        back = vertex[prv] - vertex
        angle0 = np.arctan2(back[:, 1], back[:, 0])
        exterior = np.mod(np.arctan2(side[:, 1], side[:, 0]) - angle0, 2 * np.pi)
        first = np.concatenate([[0], np.cumsum([len(p) for p in verts])]).astype(np.int64)
        bbox = np.array([[p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()] for p in verts])
        building_top = np.asarray(scene.tops_m, dtype=np.float64)
        index = polygon_grid(bbox)
        cache = None
        if len(building_top) >= PRUNE_MIN_BUILDINGS:

            def lookup(lows, slots, slopes, kept_all, n_kept):
                horizons(
                    lows, slots, OFFSET_M, vertex, first, bbox, building_top, *index, slopes, kept_all, n_kept
                )

            per_horizon = 8 * _SECTORS * len(_RINGS) + 4 * len(building_top)
            capacity = int(np.clip(HORIZON_CACHE_BYTES // per_horizon, 512, 4096))
            cache = HorizonCache(lookup, len(building_top), capacity)
        return cls(
            city or CityGeometry.from_scene(scene),
            vertex,
            np.concatenate(tops),
            along,
            length,
            normal,
            bis,
            angle0,
            exterior,
            first,
            building_top,
            bbox,
            index,
            **materials,
            horizons=cache,
        )


def _transition(x: np.ndarray) -> np.ndarray:
    """UTD transition function ``F(x) = 2 j sqrt(x) e^{jx} int_sqrt(x)^inf e^{-j t^2} dt`` (x >= 0)."""
    from scipy.special import fresnel

    u = np.sqrt(np.maximum(x, 0.0))
    sf, cf = fresnel(u * math.sqrt(2.0 / math.pi))
    tail = math.sqrt(math.pi / 2.0) * ((0.5 - cf) - 1j * (0.5 - sf))
    return 2j * u * np.exp(1j * x) * tail


def utd_wedge_power(phi_src, phi_obs, n, s1, s2, sin_beta, wavelength_m: float) -> np.ndarray:
    """Power of a ray diffracted by a perfectly conducting wedge, relative to free space at ``s1 + s2``
    straight (module docstring, "UTD power"), soft and hard averaged. [linear]

    ``phi_src, phi_obs`` are the ends' angles from the first face in ``[0, n pi]`` (radians), ``n`` the
    exterior angle over ``pi``, ``s1, s2`` the legs, ``sin_beta`` the sine of the ray's angle to the
    edge. The returned power is ``|D|^2 (s_1 + s_2) / (s_1 s_2)``: multiply by ``(d / (s_1 +
    s_2))^2`` to refer it to a direct path of length ``d``.
    """
    k = 2.0 * math.pi / wavelength_m
    phi, phip = np.asarray(phi_obs, float), np.asarray(phi_src, float)
    n = np.asarray(n, float)
    big_l = s1 * s2 / (s1 + s2) * np.asarray(sin_beta, float) ** 2

    def term(beta, sign):
        # cot((pi + sign beta) / 2n) F(kL a(beta)): finite at a shadow or reflection boundary (cot
        # infinite, F zero), where the field is continuous: there beta is moved by 1e-3 n rad
        boundary = np.abs(np.tan((math.pi + sign * beta) / (2.0 * n))) < 1e-3
        beta = np.where(boundary, beta + 1e-3 * n, beta)
        # N the integer nearest to (beta + sign pi) / (2 pi n); a(beta) = 2 cos^2((2 pi n N - beta) / 2)
        big_n = np.round((beta + sign * math.pi) / (2.0 * math.pi * n))
        a = 2.0 * np.cos((2.0 * math.pi * n * big_n - beta) / 2.0) ** 2
        return _transition(k * big_l * a) / np.tan((math.pi + sign * beta) / (2.0 * n))

    minus, plus = phi - phip, phi + phip
    first = term(minus, 1.0) + term(minus, -1.0)
    second = term(plus, 1.0) + term(plus, -1.0)
    scale = 1.0 / (2.0 * n * math.sqrt(2.0 * math.pi * k))
    d_soft, d_hard = scale * (first - second), scale * (first + second)
    power = 0.5 * (np.abs(d_soft) ** 2 + np.abs(d_hard) ** 2)
    return power * (s1 + s2) / np.maximum(s1 * s2, 1e-12)


_NO_HORIZON = (
    np.full((1, _SECTORS, len(_RINGS)), -np.inf),
    np.zeros((1, 1), np.int32),
    np.full(1, -1, np.int64),
)


def _wall_columns(out, col: int, rows, d_r, d, sines) -> None:
    """Fill ``out[:, col]`` with ``10 log10 sum (d / d_r)^2`` over each link's reflected rays
    (``rows``: their links; clipped to ``[-WALL_FLOOR_DB, 0]``), ``out[:, col + 1]`` with their
    number and the next columns with ``sines [m, k]`` of each link's strongest ray."""
    ratio = (d[rows] / d_r) ** 2
    total = np.bincount(rows, ratio, minlength=len(out))
    has = total > 0
    out[has, col] = np.clip(10.0 * np.log10(total[has]), -WALL_FLOOR_DB, 0.0)
    out[:, col + 1] = np.bincount(rows, minlength=len(out))
    if len(rows):
        best = strongest_per_row(rows, ratio)
        out[rows[best], col + 2 : col + 2 + sines.shape[1]] = sines[best]


def _rays_chunk(
    g: RayGeometry,
    a,
    b,
    lam: float,
    etas,
    utd_form: str,
    radius: float,
    min_power: float,
    two_walls: bool,
    horizon,
    hidx,
) -> np.ndarray:
    n = len(a)
    out = np.tile(NO_RAY.astype(np.float64), (n, 1))
    delta = b - a
    dh = np.hypot(delta[:, 0], delta[:, 1])
    d = np.maximum(np.sqrt(dh * dh + delta[:, 2] ** 2), 1e-3)
    band = 0.5 * np.sqrt(radius**2 + 2.0 * radius * dh)
    search_horizon = (horizon is not None, *(_NO_HORIZON if horizon is None else horizon), hidx)
    rows, edge, wall_rows, wall = ray_search(
        a, b, band, lam, radius, min_power, OFFSET_M, g.vertex, g.top, g.along, g.length,
        g.normal, g.bisector, g.angle0, g.exterior, g.first, g.bbox, g.building_top, *g.index, etas, utd_form == "wedge",
        *search_horizon,
    )  # fmt: skip
    power, v, phi_a, phi_b, wedge, vertical, s1, s2, sin_beta, wedge_power = edge.T
    total = np.bincount(rows, power, minlength=n)
    has = total > 0
    out[has, 0] = np.clip(-10.0 * np.log10(total[has]), 0.0, EDGE_LOSS_CAP_DB)
    if utd_form == "pec":
        utd = utd_wedge_power(phi_a * wedge * np.pi, phi_b * wedge * np.pi, wedge, s1, s2, sin_beta, lam)
    else:
        utd = wedge_power
    utd_total = np.bincount(rows, utd * (d[rows] / (s1 + s2)) ** 2, minlength=n)
    has = utd_total > 0
    out[has, 1] = np.clip(-10.0 * np.log10(utd_total[has]), 0.0, EDGE_LOSS_CAP_DB)
    out[:, 2] = np.bincount(rows, minlength=n)
    if len(rows):
        best = strongest_per_row(rows, power)
        r = rows[best]
        out[r, 3] = np.minimum(v[best], V_MAX)
        out[r, 4], out[r, 5], out[r, 6], out[r, 7] = phi_a[best], phi_b[best], wedge[best], vertical[best]

    _wall_columns(out, 8, wall_rows, wall[:, 0], d, wall[:, 1:])
    if not two_walls:
        return out
    more = np.tile(NO_TWO_WALL_RAY.astype(np.float64), (n, 1))
    rows2, ray2 = two_wall_search(
        a, b, radius, OFFSET_M, g.vertex, g.top, g.along, g.length, g.normal, g.first, g.bbox,
        g.building_top, *g.index, *search_horizon,
    )  # fmt: skip
    _wall_columns(more, 0, rows2, ray2[:, 0], d, ray2[:, 1:])
    return np.concatenate([out, more], axis=1)


def ray_features(
    geometry: RayGeometry,
    lo_m,
    hi_m,
    blocked,
    *,
    wavelength_m: float,
    utd: str = "wedge",
    search_m: float = SEARCH_RADIUS_M,
    min_power: float = MIN_EDGE_POWER,
    two_walls: bool = False,
    exhaustive: bool = False,
) -> np.ndarray:
    """Edge and wall rays of the ``blocked`` links (module docstring). [n, 11] or [n, 15] float32

    Parameters
    ----------
    geometry : RayGeometry
        The scene's edges and walls (:meth:`RayGeometry.from_scene`).
    lo_m, hi_m : array_like [n, 3]
        Lower and higher end of each link. [m]
    blocked : array_like [n] bool
        Links whose straight segment a building blocks (the others get :data:`NO_RAY`).
    wavelength_m : float
        Carrier wavelength. [m]
    utd : str
        The wedge of ``utd_loss_db`` (:data:`UTD_FORMS`).
    search_m, min_power : float
        The search's radius (:data:`SEARCH_RADIUS_M`) and knife-edge power floor (:data:`MIN_EDGE_POWER`).
    two_walls : bool
        Append :data:`TWO_WALL_FEATURES` (the second-order wall reflections, within ``search_m``).
    exhaustive : bool
        Leg-test every candidate, without the lower ends' horizons (module docstring, "Search"):
        the same features, slower on a large city (for tests).

    Returns
    -------
    ndarray [n, 11] or [n, 15] float32
        Columns :data:`RAY_FEATURES` (then :data:`TWO_WALL_FEATURES` with ``two_walls``).
    """
    lo = np.asarray(lo_m, dtype=np.float64).reshape(-1, 3)
    hi = np.asarray(hi_m, dtype=np.float64).reshape(-1, 3)
    blocked = np.asarray(blocked, dtype=bool).reshape(-1)
    if not len(lo) == len(hi) == len(blocked):
        raise UserError(
            f"ray_features needs as many lower and higher ends and blocked flags, got {len(lo)}, {len(hi)}, {len(blocked)}"
        )
    if not wavelength_m > 0:
        raise UserError(f"wavelength_m must be > 0, got {wavelength_m}")
    if utd not in UTD_FORMS:
        raise UserError(f"ray_features: utd must be one of {UTD_FORMS}, got {str(utd)[:40]!r}")
    none = np.concatenate([NO_RAY, NO_TWO_WALL_RAY]) if two_walls else NO_RAY
    out = np.tile(none, (len(lo), 1))
    rows = np.flatnonzero(blocked)
    if len(rows) == 0 or len(geometry.vertex) == 0:
        return out
    etas = geometry.etas(SPEED_OF_LIGHT_MPS / float(wavelength_m))
    args = (float(wavelength_m), etas, utd, float(search_m), float(min_power), bool(two_walls))
    cache = None if exhaustive else geometry.horizons
    if cache is None:
        zeros = np.zeros(_CHUNK_ROWS, np.int64)
        for s in range(0, len(rows), _CHUNK_ROWS):
            r = rows[s : s + _CHUNK_ROWS]
            out[r] = _rays_chunk(geometry, lo[r], hi[r], *args, None, zeros[: len(r)])
        return out
    # links with one lower end in a row share its horizon, swept once and kept across calls
    rows = rows[np.lexsort((lo[rows, 2], lo[rows, 1], lo[rows, 0]))]
    with cache.lock:
        for part, hidx in cache.chunks(lo[rows], False, lambda fn, n: fn(slice(0, n))):
            for s in range(0, len(hidx), _CHUNK_ROWS):
                r = rows[part][s : s + _CHUNK_ROWS]
                out[r] = _rays_chunk(geometry, lo[r], hi[r], *args, cache.arrays, hidx[s : s + _CHUNK_ROWS])
    return out
