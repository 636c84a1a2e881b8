"""Optional Sionna RT backend: trace the path gain of (UAV, user) pairs in a scene's boxes.

Sionna RT 2.2.0 (``pip install ckmtool[sionna]``, ``make sionna``) runs on the CPU through Dr.Jit's
LLVM backend, which needs libLLVM >= 17 (Debian's ``libllvm19``); :func:`find_libllvm` finds it.
This module imports without Sionna: Sionna, Mitsuba and Dr.Jit are imported on the first trace.

The Sionna scene (:func:`build_scene`) is made of the scene's buildings as scaled Mitsuba ``cube``
meshes (duplicate vertices merged so that their edges are wedges Sionna diffracts on) of ITU-R
P.2040 "concrete", and a flat ground rectangle (a two-triangle mesh with only free edges, so it
diffracts nothing) of the material ``ChannelParams.ground_material`` names ("medium dry ground" by
default). **Plants are left out**: Sionna RT has no volume (foliage) loss. Comparisons with the
embedded world therefore switch its vegetation off (``validate-world``), and ``gen-data --backend
sionna`` would label foliage-free links.

**(choice)** Both materials are 1 m thick layers: at 2 GHz a metre of concrete or ground attenuates
by ~50 dB one way, so Sionna's layer reflection equals the half-space Fresnel coefficient that the
embedded world uses; a traced source scene's materials (0.1 m in the shipped city scenes) are made
such layers too (``SionnaSettings.keep_source_thickness``). Refraction (transmission into the boxes) is off: buildings are opaque in the
world model. Antennas are isotropic with two orthogonal polarisations (V and H) at both ends; the
gain is ``sum |a|^2 / 2`` over the four polarisation combinations and all paths, i.e. the
polarisation-averaged incoherent path gain, the quantity the embedded world computes
(``ground_reflection_coefficient`` averages TE and TM).

Sionna's path solver with diffraction is not bit-reproducible, so traced results are cached in a
Parquet file keyed by a SHA-256 of the scene, the pairs, the frequency and the settings
(:func:`trace`).
"""

from __future__ import annotations

import glob
import hashlib
import importlib.util
import json
import os
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ckmtool.errors import UserError
from ckmtool.scene import Scene

__all__ = [
    "MECHANISMS",
    "SionnaSource",
    "SionnaSettings",
    "available",
    "build_scene",
    "find_libllvm",
    "itu_materials",
    "itu_type",
    "require",
    "trace",
]

SIONNA_VERSION = "2.2.0"
"""The Sionna RT release this backend is written for (``pyproject.toml`` extra ``sionna``)."""
VARIANT = "llvm_ad_mono_polarized"
"""Mitsuba variant: CPU (LLVM), polarised (Sionna needs a polarised variant)."""
MECHANISMS = ("los", "ground_reflection", "wall_reflection", "roof_diffraction", "side_diffraction", "none")
"""Mechanism of a pair's strongest path: the direct ray; specular reflections only (on the ground
only, or on some wall); a path with a diffraction, by whether its first diffracting edge is a roof
edge (at the building's top) or a vertical edge; ``none``: no path found."""

_LLVM_PATTERNS = (
    # Debian/Ubuntu packages libllvm19, 18, 17 (multiarch) and the llvm-N tool-chain layout
    "/usr/lib/*-linux-gnu/libLLVM-{v}.so",
    "/usr/lib/*-linux-gnu/libLLVM.so.{v}*",
    "/usr/lib/llvm-{v}/lib/libLLVM.so*",
    "/usr/lib/llvm-{v}/lib/libLLVM-{v}.so",
)
_NO_OBJECT = 0xFFFFFFFF  # Sionna's "no interaction" object id
_ROOF_TOL_M = 0.05  # a diffraction vertex this close to the building's top is on a roof edge


@dataclass(frozen=True)
class SionnaSettings:
    """Settings of the Sionna RT path solver (recorded in provenance and in the cache key)."""

    max_depth: int = 3
    """Largest number of interactions of a path. [count]"""
    samples_per_src: int = 10_000_000
    """Rays shot per source (UAV position): with 10^6 the solver missed paths on a real city (a wall
    reflection 25 dB above what it found, at 1.15 km), 10^7 and 3 x 10^7 found the same gains
    (docs/validation.md); 10^7 costs about 1.4 times 10^6 per position there. [count]"""
    diffraction: bool = True
    """Wedge diffraction (Sionna's UTD, lit region included)."""
    specular_reflection: bool = True
    """Specular reflections (walls and ground)."""
    wall_material: str = "concrete"
    """ITU-R P.2040 material of the buildings (Sionna's ``itu_type``)."""
    thickness_m: float = 1.0
    """Layer thickness of walls and ground (1 m: a half-space at GHz frequencies, see module doc). [m]"""
    sources_per_call: int = 8
    """UAV positions traced per solver call (memory and progress granularity). [count]"""
    seed: int = 42
    """Sampling seed of the solver (results are still not bit-reproducible with diffraction)."""
    weld_buildings: bool = True
    """Tracing a source scene (:func:`trace` with ``source``): each building's meshes (its wall and
    roof meshes, one group key of :func:`mesh_group`) become one mesh of the wall mesh's material,
    vertices at the same position merged, so that the edges where wall and roof meet are wedges.
    The shipped city scenes split every building into a wall mesh and a roof mesh; Sionna diffracts
    only on an edge of two faces of one mesh, and finds no path behind a building of two meshes
    (``tests/test_sionna_backend.py``). False: every mesh as the XML gives it."""
    keep_source_thickness: bool = False
    """Tracing a source scene: keep the layer thickness its XML gives each material (the shipped
    city scenes give 0.1 m: a thin slab, whose reflection swings with frequency and angle). False:
    every material of the source, the ground's included, is a ``thickness_m`` layer, as in the
    scenes :func:`build_scene` makes (the half-space the embedded world's Fresnel coefficients
    assume; the module docstring)."""

    def __post_init__(self):
        if self.max_depth < 0 or self.samples_per_src < 1 or self.sources_per_call < 1:
            raise UserError("max_depth must be >= 0, samples_per_src and sources_per_call >= 1")
        if not self.thickness_m > 0:
            raise UserError(f"thickness_m must be > 0, got {self.thickness_m}")


GROUND_NAMES = ("ground", "floor", "plane", "terrain")
"""Mesh names (their group key, case-insensitive) that Sionna scenes give the ground."""


def sionna_scene_path(source: str) -> Path:
    """The XML of a Sionna RT scene: ``sionna:<name>`` from the installed package, or a path."""
    if source.startswith("sionna:"):
        name = source.removeprefix("sionna:")
        if not re.fullmatch(r"[A-Za-z0-9_]+", name):
            raise UserError(f"{source}: a Sionna scene name is letters, digits and _")
        from importlib import metadata

        try:
            dist = metadata.distribution("sionna-rt")
        except metadata.PackageNotFoundError:
            raise UserError(
                f"{source} needs the sionna-rt package (make sionna, or pip install '.[sionna]'); "
                "or give the path of a scene's XML"
            ) from None
        path = Path(dist.locate_file(f"sionna/rt/scenes/{name}/{name}.xml"))
        if not path.is_file():
            scenes = Path(dist.locate_file("sionna/rt/scenes"))
            known = sorted(p.name for p in scenes.iterdir() if p.is_dir()) if scenes.is_dir() else []
            raise UserError(f"{source}: no such Sionna RT scene; installed: {', '.join(known)}")
        return path
    path = Path(source)
    if not path.is_file():
        raise UserError(f"scene XML not found: {path}")
    return path


@dataclass(frozen=True)
class SionnaSource:
    """A Sionna RT scene a ckmtool scene was imported from (``ckmtool import-scene``): trace its own
    meshes instead of the scene's prisms, so that a comparison also measures the import."""

    scene: str
    """``sionna:<name>`` of the installed package, or the scene's XML path."""
    offset_m: tuple[float, float, float]
    """What a scene point adds to lie in the source's frame (the crop's corner, the ground). [m]"""


def itu_type(material, *, key: str) -> str:
    """The ITU-R P.2040 name of a material row (Sionna takes materials by name); UserError if none.

    ``material`` is a ``(a, b, c, d)`` row of :data:`ckmtool.materials.ITU_P2040` (e.g.
    ``ChannelParams.ground_material``); ``key`` names the setting in the error message.
    """
    from ckmtool.materials import ITU_P2040

    for name, ranges in ITU_P2040.items():
        if any(tuple(material) == tuple(c) for c in ranges.values()):
            return name
    raise UserError(f"{key} {list(material)} is no ITU-R P.2040 table entry")


def itu_materials(channel_params) -> tuple[str, str]:
    """``(ground, walls)``: the ITU-R P.2040 names of ``ChannelParams.ground_material`` and
    ``wall_material``, the materials Sionna gives the ground and the buildings."""
    return (
        itu_type(channel_params.ground_material, key="channel_model.ground_material"),
        itu_type(channel_params.wall_material, key="channel_model.wall_material"),
    )


def available() -> bool:
    """True when Sionna RT can be imported (the optional extra ``ckmtool[sionna]`` is installed)."""
    return importlib.util.find_spec("sionna") is not None and importlib.util.find_spec("mitsuba") is not None


def find_libllvm() -> str | None:
    """Path of a libLLVM >= 17 for Dr.Jit's LLVM backend, or None.

    An existing ``DRJIT_LIBLLVM_PATH`` wins; else the standard locations of Debian's ``libllvm19``
    (``/usr/lib/<arch>-linux-gnu/libLLVM-19.so``), then versions 18 and 17, are searched. LLVM 15 and
    16 are not accepted: Sionna RT 2.2.0 aborts on them ("Cannot select ... fmaximum").
    """
    given = os.environ.get("DRJIT_LIBLLVM_PATH")
    if given:
        return given
    for version in (19, 18, 17):
        for pattern in _LLVM_PATTERNS:
            hits = sorted(glob.glob(pattern.format(v=version)))
            if hits:
                return hits[0]
    return None


def require() -> None:
    """Check that Sionna RT and a libLLVM it runs on are there (UserError with the fix otherwise)."""
    _modules()


def _modules():
    """Import Mitsuba (variant :data:`VARIANT`), Dr.Jit and Sionna RT; UserError when missing."""
    if not available():
        raise UserError("the Sionna backend needs Sionna RT: run `make sionna` (pip install ckmtool[sionna])")
    llvm = find_libllvm()
    if llvm is None:
        raise UserError(
            "Sionna RT needs libLLVM >= 17 (Debian: apt-get install libllvm19, or `make sionna`); "
            "or set DRJIT_LIBLLVM_PATH to a libLLVM.so"
        )
    os.environ["DRJIT_LIBLLVM_PATH"] = llvm
    import drjit as dr
    import mitsuba as mi

    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)
    import sionna.rt as rt

    return mi, dr, rt


def _ground_mesh(mi, dr, scene: Scene):
    """A flat two-triangle rectangle at z = 0, 3 scene sizes wide (free edges: no diffraction)."""
    lx, ly, _ = scene.size_m
    half = 1.5 * max(lx, ly)
    x0, x1, y0, y1 = lx / 2 - half, lx / 2 + half, ly / 2 - half, ly / 2 + half
    mesh = mi.Mesh(
        "ground", vertex_count=4, face_count=2, has_vertex_normals=False, has_vertex_texcoords=False
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(mi.Point3f([x0, x1, x1, x0], [y0, y0, y1, y1], [0.0] * 4))
    params["faces"] = dr.ravel(mi.Vector3u([0, 0], [1, 2], [2, 3]))
    params.update()
    return mesh


def prism_mesh(footprint, top: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed triangle mesh of the prism ``footprint x [0, top]``: ``(vertices [v, 3], faces [f, 3])``.

    ``footprint`` is a counter-clockwise simple polygon ``[k, 2]``; the walls are two triangles per
    edge, the roof and the floor the polygon's constrained Delaunay triangles (Shapely), every face
    wound so that its normal points out of the prism. Vertices are shared between faces (each wall
    edge, vertical corner and roof edge is an edge of two faces: a wedge Sionna diffracts on).
    """
    import shapely

    ring = np.asarray(footprint, dtype=float)
    k = len(ring)
    vertices = np.vstack(
        [np.column_stack([ring, np.zeros(k)]), np.column_stack([ring, np.full(k, float(top))])]
    )
    c = np.arange(k)
    d = (c + 1) % k
    walls = np.vstack([np.column_stack([c, d, k + d]), np.column_stack([c, k + d, k + c])])
    index = {tuple(p): i for i, p in enumerate(ring.tolist())}
    tris = []
    for t in shapely.get_parts(shapely.constrained_delaunay_triangles(shapely.Polygon(ring))):
        a, b, e = (index[tuple(p)] for p in np.asarray(t.exterior.coords)[:3].tolist())
        ab, ae = ring[b] - ring[a], ring[e] - ring[a]
        if ab[0] * ae[1] - ab[1] * ae[0] < 0:  # counter-clockwise seen from above
            b, e = e, b
        tris.append((a, b, e))
    tris = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    roof = tris + k
    floor = tris[:, ::-1]
    return vertices, np.vstack([walls, roof, floor]).astype(np.int64)


def _triangle_mesh(mi, dr, name: str, vertices, faces):
    """A Mitsuba mesh ``name`` of ``vertices [v, 3]`` and triangles ``faces [f, 3]``."""
    mesh = mi.Mesh(
        name,
        vertex_count=len(vertices),
        face_count=len(faces),
        has_vertex_normals=False,
        has_vertex_texcoords=False,
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(mi.Point3f(*(vertices[:, i].tolist() for i in range(3))))
    params["faces"] = dr.ravel(mi.Vector3u(*(faces[:, i].tolist() for i in range(3))))
    params.update()
    return mesh


def _prism_object(mi, dr, name: str, footprint, top: float):
    return _triangle_mesh(mi, dr, name, *prism_mesh(footprint, top))


def build_scene(scene: Scene, frequency_hz: float, ground_itu_type: str, settings: SionnaSettings):
    """The Sionna RT scene of ``scene``'s buildings and the ground (plants left out). [sionna.rt.Scene]

    Parameters
    ----------
    scene : Scene
        Box buildings become scaled cubes, footprint polygons closed prism meshes
        (:func:`prism_mesh`) of their own ITU material (the wall material without one). [m]
    frequency_hz : float
        Carrier frequency. [Hz]
    ground_itu_type : str
        Sionna ITU material of the ground, e.g. ``"medium_dry_ground"``.
    settings : SionnaSettings
        Wall material and layer thickness.
    """
    mi, dr, rt = _modules()
    sc = rt.load_scene()
    sc.frequency = float(frequency_hz)
    wall = rt.ITURadioMaterial("mat_wall", settings.wall_material, thickness=settings.thickness_m)
    ground = rt.ITURadioMaterial("mat_ground", ground_itu_type, thickness=settings.thickness_m)
    objects = [rt.SceneObject(mi_mesh=_ground_mesh(mi, dr, scene), name="ground", radio_material=ground)]
    if not scene.is_boxes:  # prisms of the footprints, each building of its own material
        materials = {"": wall}
        for m in sorted(set(scene.materials) - {""}):
            materials[m] = rt.ITURadioMaterial(f"mat_{m}", m, thickness=settings.thickness_m)
        for i, (poly, top, m) in enumerate(zip(scene.footprints, scene.tops_m, scene.materials, strict=True)):
            mesh = _prism_object(mi, dr, f"b{i}", poly, float(top))
            objects.append(rt.SceneObject(mi_mesh=mesh, name=f"b{i}", radio_material=materials[m]))
        sc.edit(add=objects)
        array = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="VH")
        sc.tx_array, sc.rx_array = array, array
        return sc
    boxes = scene.boxes("the Sionna RT backend")
    for i in range(len(boxes)):
        cube = mi.load_dict({"type": "cube"})  # [-1, 1]^3; scaled and moved below
        objects.append(
            rt.SceneObject(mi_mesh=cube, name=f"b{i}", radio_material=wall, remove_duplicate_vertices=True)
        )
    sc.edit(add=objects)
    for i, (x0, y0, x1, y1, h) in enumerate(boxes.tolist()):
        obj = sc.objects[f"b{i}"]
        obj.scaling = mi.Vector3f((x1 - x0) / 2, (y1 - y0) / 2, h / 2)
        obj.position = mi.Point3f((x0 + x1) / 2, (y0 + y1) / 2, h / 2)
    array = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="VH")
    sc.tx_array, sc.rx_array = array, array
    return sc


def mesh_group(stem: str) -> str:
    """The building a mesh of a Sionna scene belongs to, from its file or object name without
    ``mesh-``: the part before the last ``-`` (``Hofbr_uhaus-itu_marble`` -> ``Hofbr_uhaus``)."""
    return stem.rsplit("-", 1)[0] if "-" in stem else stem


def _is_ground(name: str) -> bool:
    """Whether a Sionna scene object (``mesh-<stem>``) is the ground (:data:`GROUND_NAMES`)."""
    stem = name.removeprefix("mesh-")
    return mesh_group(stem).lower() in GROUND_NAMES or stem.lower() in GROUND_NAMES


def _mesh_arrays(mi, mesh) -> tuple[np.ndarray, np.ndarray]:
    params = mi.traverse(mesh)
    v = np.asarray(params["vertex_positions"], dtype=np.float32).reshape(-1, 3)
    f = np.asarray(params["faces"], dtype=np.int64).reshape(-1, 3)
    return v, f


def _wall_share(mi, mesh) -> float:
    """Share of a mesh's area in faces steeper than 45 degrees (walls: 1; a flat roof: 0)."""
    v, f = _mesh_arrays(mi, mesh)
    if not len(f):
        return 0.0
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]).astype(np.float64)
    area = np.linalg.norm(n, axis=1)
    steep = np.abs(n[:, 2]) < area * np.sqrt(0.5)
    return float(area[steep].sum() / max(area.sum(), 1e-300))


def _weld_buildings(mi, dr, rt, sc, ground_key: str | None) -> None:
    """Each group of meshes of ``sc`` (one building, :func:`mesh_group`) replaced by one mesh with
    duplicate vertices merged, of the material of its member with the largest wall share."""
    groups: dict[str, list] = {}
    for name, obj in sc.objects.items():
        key = mesh_group(name.removeprefix("mesh-"))
        if key != ground_key:
            groups.setdefault(key, []).append(obj)
    remove, add = [], []
    for key, objs in groups.items():
        if len(objs) < 2:
            continue
        parts = [_mesh_arrays(mi, o.mi_mesh) for o in objs]
        starts = np.cumsum([0] + [len(v) for v, _ in parts])
        v = np.vstack([v for v, _ in parts])
        f = np.vstack([f + s for (_, f), s in zip(parts, starts[:-1], strict=True)])
        mesh = _triangle_mesh(mi, dr, f"weld-{key}", v, f)
        walls = max(objs, key=lambda o: _wall_share(mi, o.mi_mesh))
        add.append(
            rt.SceneObject(
                mi_mesh=mesh,
                name=f"weld-{key}",
                radio_material=walls.radio_material,
                remove_duplicate_vertices=True,
            )
        )
        remove.extend(o.name for o in objs)
    if add:
        sc.edit(remove=remove, add=add)


def _source_scene(source: SionnaSource, frequency_hz: float, ground_itu_type: str, settings: SionnaSettings):
    """The source's own scene (its meshes as its XML gives them, ``merge_shapes=False``; each
    building's welded into one mesh with ``settings.weld_buildings``; its materials ``thickness_m``
    layers unless ``settings.keep_source_thickness``), and a ground rectangle at the
    source's ground height when it has no ground mesh: ``(scene, tops, ground_id)`` with ``tops``
    each object's highest vertex, in the source's frame."""
    mi, dr, rt = _modules()
    sc = rt.load_scene(str(sionna_scene_path(source.scene)), merge_shapes=False)
    sc.frequency = float(frequency_hz)
    grounds = [name for name in sc.objects if _is_ground(name)]
    ground_key = mesh_group(grounds[-1].removeprefix("mesh-")) if grounds else None
    if settings.weld_buildings:
        _weld_buildings(mi, dr, rt, sc, ground_key)
    if not settings.keep_source_thickness:
        for material in sc.radio_materials.values():
            if hasattr(material, "thickness"):
                material.thickness = settings.thickness_m
    ground_id = None
    for name, obj in sc.objects.items():
        if _is_ground(name):
            ground_id = obj.object_id
    if ground_id is None:
        x0, y0, z0 = source.offset_m
        half = 5000.0
        mesh = mi.Mesh(
            "ground", vertex_count=4, face_count=2, has_vertex_normals=False, has_vertex_texcoords=False
        )
        params = mi.traverse(mesh)
        xs, ys = [x0 - half, x0 + half, x0 + half, x0 - half], [y0 - half, y0 - half, y0 + half, y0 + half]
        params["vertex_positions"] = dr.ravel(mi.Point3f(xs, ys, [z0] * 4))
        params["faces"] = dr.ravel(mi.Vector3u([0, 0], [1, 2], [2, 3]))
        params.update()
        ground = rt.ITURadioMaterial("mat_ground", ground_itu_type, thickness=settings.thickness_m)
        sc.edit(add=[rt.SceneObject(mi_mesh=mesh, name="ground", radio_material=ground)])
        ground_id = sc.objects["ground"].object_id
    tops = {}
    for obj in sc.objects.values():
        z = np.asarray(mi.traverse(obj.mi_mesh)["vertex_positions"]).reshape(-1, 3)[:, 2]
        if len(z):
            tops[obj.object_id] = float(z.max())
    array = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="VH")
    sc.tx_array, sc.rx_array = array, array
    return sc, tops, ground_id


def _cache_key(scene: Scene, uav, gu, frequency_hz, ground_itu_type, settings, source=None) -> str:
    h = hashlib.sha256()
    h.update(scene.scene_id.encode())
    if source is not None:
        h.update(json.dumps([source.scene, list(map(float, source.offset_m))]).encode())
    h.update(np.ascontiguousarray(uav, np.float64).tobytes())
    h.update(np.ascontiguousarray(gu, np.float64).tobytes())
    fields = {**asdict(settings), "frequency_hz": float(frequency_hz), "ground": ground_itu_type}
    fields.pop("sources_per_call")  # batching does not change what is traced
    h.update(
        json.dumps({**fields, "sionna": SIONNA_VERSION, "cache": _CACHE_VERSION}, sort_keys=True).encode()
    )
    return h.hexdigest()


_CACHE_VERSION = 2
"""Version of a cached trace's columns (2: ``order`` added): older caches are traced again."""


def trace(
    scene: Scene,
    uav_m,
    gu_m,
    *,
    frequency_hz: float,
    ground_itu_type: str = "medium_dry_ground",
    settings: SionnaSettings | None = None,
    cache_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    source: SionnaSource | None = None,
) -> pd.DataFrame:
    """Sionna RT path gain and dominant mechanism of the pairs ``(uav_m[i], gu_m[i])``.

    Parameters
    ----------
    scene : Scene
        Buildings (plants are left out, see the module docstring).
    uav_m, gu_m : array_like [n, 3]
        Pair ends. UAV positions are Sionna's sources; pairs that share a UAV position share a trace. [m]
    frequency_hz : float
        Carrier frequency. [Hz]
    ground_itu_type : str
        Sionna ITU material of the ground.
    settings : SionnaSettings, optional
        Solver settings; default ``SionnaSettings()``.
    cache_dir : path, optional
        Folder of the result cache (``sionna-<key>.parquet``); None: no cache.
    progress : callable, optional
        ``progress(done, total)`` in UAV positions.
    source : SionnaSource, optional
        Trace the Sionna scene ``scene`` was imported from (its own meshes and materials; the pairs
        shifted into its frame) instead of ``scene``'s buildings.

    Returns
    -------
    pandas.DataFrame
        ``n`` rows: ``gain_db`` (-inf when no path) [dB], ``mechanism`` (one of :data:`MECHANISMS`),
        ``order`` (the strongest path's number of interactions; -1: no path), ``n_paths`` [count].
    """
    settings = settings or SionnaSettings()
    uav = np.asarray(uav_m, dtype=float).reshape(-1, 3)
    gu = np.asarray(gu_m, dtype=float).reshape(-1, 3)
    if uav.shape != gu.shape:
        raise UserError(f"uav_m and gu_m must both be [n, 3], got {uav.shape} and {gu.shape}")
    path = None
    if cache_dir is not None:
        key = _cache_key(scene, uav, gu, frequency_hz, ground_itu_type, settings, source)
        path = Path(cache_dir) / f"sionna-{key[:24]}.parquet"
        if path.exists():
            from ckmtool.artifacts import read_table

            df, _ = read_table(path, schema="sionna_trace", allow_nan=("gain_db",))
            if len(df) == len(uav):
                return df
    df = _trace(scene, uav, gu, frequency_hz, ground_itu_type, settings, progress, source)
    if path is not None:
        from ckmtool.artifacts import write_table

        meta = {"backend": "sionna-rt", "sionna_version": SIONNA_VERSION, "settings": asdict(settings)}
        write_table(df, path, schema="sionna_trace", meta=meta)
    return df


def _trace(scene, uav, gu, frequency_hz, ground_itu_type, settings, progress, source=None) -> pd.DataFrame:
    mi, _, rt = _modules()
    if source is not None:
        sc, tops, ground_id = _source_scene(source, frequency_hz, ground_itu_type, settings)
        shift = np.asarray(source.offset_m, dtype=float)
        uav, gu = uav + shift, gu + shift
    else:
        sc = build_scene(scene, frequency_hz, ground_itu_type, settings)
        tops = {sc.objects[f"b{i}"].object_id: float(h) for i, h in enumerate(scene.tops_m)}
        ground_id = sc.objects["ground"].object_id
    sources, source_of = np.unique(uav, axis=0, return_inverse=True)
    source_of = source_of.reshape(-1)
    gain = np.full(len(uav), -np.inf)
    mechanism = np.full(len(uav), "none", dtype=object)
    order = np.full(len(uav), -1, np.int64)
    n_paths = np.zeros(len(uav), np.int64)
    solver = rt.PathSolver()
    step = settings.sources_per_call
    for s0 in range(0, len(sources), step):
        batch = np.arange(s0, min(s0 + step, len(sources)))
        rows = np.flatnonzero(np.isin(source_of, batch))
        # one receiver per distinct user position of the batch (pairs of a trajectory share users)
        receivers, receiver_of = np.unique(gu[rows], axis=0, return_inverse=True)
        receiver_of = receiver_of.reshape(-1)
        for name in list(sc.transmitters) + list(sc.receivers):
            sc.remove(name)
        for k, s in enumerate(batch):
            sc.add(rt.Transmitter(f"tx{k}", position=mi.Point3f(*map(float, sources[s]))))
        for j, q in enumerate(receivers):
            sc.add(rt.Receiver(f"rx{j}", position=mi.Point3f(*map(float, q))))
        paths = solver(
            sc,
            max_depth=settings.max_depth,
            samples_per_src=settings.samples_per_src,
            los=True,
            specular_reflection=settings.specular_reflection,
            diffuse_reflection=False,
            refraction=False,
            diffraction=settings.diffraction,
            seed=settings.seed,
        )
        a_re, a_im = paths.a  # [rx, rx_ant, tx, tx_ant, path]
        power = (np.asarray(a_re) ** 2 + np.asarray(a_im) ** 2).sum(axis=(1, 3)) / 2.0  # [rx, tx, path]
        inter = np.asarray(paths.interactions)  # [depth, rx, tx, path]
        objs = np.asarray(paths.objects)
        verts = np.asarray(paths.vertices)  # [depth, rx, tx, path, 3]
        valid = np.asarray(paths.valid)  # [rx, tx, path]
        for i, r in enumerate(rows):
            j, k = int(receiver_of[i]), int(source_of[r] - batch[0])
            p = np.where(valid[j, k], power[j, k], 0.0)
            total = float(p.sum())
            n_paths[r] = int(valid[j, k].sum())
            if total > 0:
                gain[r] = 10.0 * np.log10(total)
                best = int(np.argmax(p))
                order[r] = int((inter[:, j, k, best] != 0).sum())  # InteractionType.NONE is 0
                mechanism[r] = _mechanism(
                    inter[:, j, k, best], objs[:, j, k, best], verts[:, j, k, best], tops, ground_id
                )
        if progress is not None:
            progress(int(batch[-1]) + 1, len(sources))
    return pd.DataFrame(
        {"gain_db": gain, "mechanism": mechanism.astype(str), "order": order, "n_paths": n_paths}
    )


def _mechanism(inter, objs, verts, tops: dict, ground_id: int) -> str:
    """Mechanism of one path from its interaction types, objects and vertices (see :data:`MECHANISMS`)."""
    from sionna.rt.constants import InteractionType

    used = inter != InteractionType.NONE
    if not used.any():
        return "los"
    diff = np.flatnonzero(inter == InteractionType.DIFFRACTION)
    if len(diff):
        i = int(diff[0])
        top = tops.get(int(objs[i]))
        return (
            "roof_diffraction"
            if top is not None and abs(verts[i, 2] - top) < _ROOF_TOL_M
            else "side_diffraction"
        )
    hit = objs[used & (objs != _NO_OBJECT)]
    return "ground_reflection" if np.all(hit == ground_id) else "wall_reflection"
