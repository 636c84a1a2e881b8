"""Real cities as scenes: building footprints from GeoJSON and from Sionna RT's city scenes.

Both importers read a source into *outlines* (a Shapely polygon in a metric frame, a roof height
above the ground, a material and whether the source shape had to be approximated) and
:func:`assemble` turns them into a checked :class:`~ckmtool.scene.Scene` by these rules, each
counted in the :class:`ImportReport`:

1. **Crop.** Every outline is cut to the crop window ``(x0, y0, x1, y1)`` (metres in the source's
   frame; default: the bounding box of all outlines); the pieces outside are *dropped*, cut ones
   are *clipped*. A cut that leaves several pieces keeps each as a building.
2. **Simple footprints.** A hole (courtyard) of :data:`HOLE_MIN_M2` or more is kept: the outline
   is cut through it into simple pieces (counted as *with courtyards*), since a footprint is a
   simple polygon; smaller holes (mesh seams, light wells) are filled. Vertices closer than
   :data:`SIMPLIFY_M` to the outline through their neighbours are removed (Shapely's
   topology-preserving simplification); pieces under :data:`MIN_AREA_M2` are dropped, and the
   convex vertices of edges under :data:`MIN_EDGE_M` and of spikes sharper than
   :data:`MIN_CORNER_RAD` that overlay operations leave are cut off (this only shrinks a piece).
3. **Overlaps resolved.** Outlines that share area (:data:`ckmtool.footprint.OVERLAP_TOLERANCE_M2`)
   are parts of one building when the shared area is more than :data:`MERGE_SHARE` of the smaller
   and their roofs are within :data:`PRISM_TOLERANCE_M`: they are replaced by their union, each
   absorbed outline counted as *merged*. Otherwise the shared area is cut from the lower of the two
   (a lower slab of a building under its tower, or a sliver between neighbours: the meshes of
   adjacent houses meet with a few centimetres of overlap), counted as *trimmed*. So no prism
   stands higher than the source where it stands. Scene files refuse overlaps; importers resolve
   them, because real footprint data overlap.
4. **Re-centred.** The crop's lower-left corner becomes the scene's origin (the UAV's home corner)
   and the scene is the crop: ``size_m = (x1 - x0, y1 - y0, size_z_m)``.

**GeoJSON** (:func:`geojson_outlines`): a FeatureCollection of Polygon / MultiPolygon features. The
roof height is the feature's ``height`` property (metres, a number or a string such as ``"12 m"``),
else ``building:levels`` x ``storey_m`` (:data:`STOREY_M` by default), else ``default_height_m``
when given; a feature without any is dropped. Coordinates are WGS84 longitude / latitude, as RFC
7946 prescribes, projected with pyproj to a local azimuthal equidistant frame centred on the data
(metres east and north of the centre; distances within 1 km of it are exact to better than 1e-5);
``crs="metres"`` takes them as metres already (hand-made files).

**Sionna RT** (:func:`sionna_outlines`): a scene's Mitsuba XML and its PLY meshes, either by name
from the installed ``sionna-rt`` package (``sionna:munich``, ``sionna:etoile``, ...; the files are
read, the package is not imported) or by the XML's path. Meshes are grouped into buildings by their
file name without its last ``-suffix`` (``X-itu_marble`` + ``X-itu_metal``, ``X-wall`` + ``X-roof``);
the ground is the group named ground / floor / plane / terrain, and must be flat
(:data:`GROUND_FLAT_TOLERANCE_M`; a hilly terrain is refused). A building's outline is the union
of its non-vertical faces projected to the ground plane (its roofs), its material the ITU type of
its wall mesh (mapped to :data:`ckmtool.materials.ITU_P2040`; an unknown one takes the
world's wall material). Its roof faces are grouped into **levels** (``roof="levels"``, the
default): from the top, each level holds the parts of the roof faces at most
:data:`LEVEL_BAND_M` below the highest point left (a sloped face that spans more is cut at that
height, its lower part left to the levels below), and becomes a prism at that highest point over
their outline (less the levels above it) -- a tower on a lower block is two prisms, a pitched roof
a terrace of prisms, none more than :data:`LEVEL_BAND_M` above the roof it replaces. A building
with a level that spans more than :data:`PRISM_TOLERANCE_M` (pitched roofs), that has no roof faces (then the convex hull of its vertices at its highest
vertex), or several separate roof parts, is approximated and counted; a building without any
face above the ground is dropped. ``roof="highest"`` makes every building one prism at its
highest vertex. The XML must not declare a DOCTYPE or entities (no entity expansion).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ckmtool.channel.sionna_backend import GROUND_NAMES, mesh_group, sionna_scene_path
from ckmtool.errors import UserError
from ckmtool.scene import DEFAULT_SIZE_M, Scene

STOREY_M = 3.0
"""Height of one storey for ``building:levels`` (a common OpenStreetMap convention). [m]"""
MIN_AREA_M2 = 1.0
"""Footprint pieces smaller than this are dropped. [m^2]"""
SIMPLIFY_M = 0.05
"""Tolerance of the topology-preserving simplification of outlines. [m]"""
GROUND_FLAT_TOLERANCE_M = 1.0
"""A Sionna scene's ground mesh may span at most this height range: ckmtool's ground is flat (the
world model's ground ray and every height are above the plane z = 0); hilly terrain (San
Francisco's spans 0-104 m) is refused rather than flattened. [m]"""
MERGE_SHARE = 0.05
"""Overlapping outlines sharing more than this fraction of the smaller one's area are merged; less
is a sliver, cut from the lower one."""
ROOF_RULES = ("levels", "highest")
"""How a Sionna building's roof becomes prisms (module docstring)."""
MIN_EDGE_M = 1e-3
"""Footprint edges shorter than this are removed from imported outlines. [m]"""
MIN_CORNER_RAD = 0.01
"""Imported convex corners sharper than this (spikes left by overlay operations) are cut off. [rad]"""
MERGE_ROUNDS = 50
"""Rounds of :func:`_merge_overlaps` before it gives up (a union can meet a third piece; real data
settle in a few)."""
PRISM_TOLERANCE_M = 0.5
"""A building's roof faces within this height range count as one flat roof. [m]"""
LEVEL_BAND_M = 3.0
"""Height band of one roof level (about a storey): a Sionna building's roof faces are grouped into
levels from the top, each a prism at its highest point, so no prism stands more than this above
the roof it replaces. [m]"""
MIN_BAND_M, MAX_BAND_M = 0.25, 50.0
"""Range of the roof band an import accepts (below 0.25 m a pitched roof becomes hundreds of prisms). [m]"""
HOLE_MIN_M2 = 10.0
"""Holes in a footprint smaller than this are filled (mesh seams, light wells); larger ones
(courtyards) are kept by cutting the footprint into simple pieces. [m^2]"""


@dataclass
class Outline:
    """One building as read from a source, before :func:`assemble`."""

    shape: object
    """Shapely Polygon or MultiPolygon, metres in the source's frame."""
    height_m: float
    """Roof height above the ground. [m]"""
    material: str = ""
    approximated: bool = False
    name: str = ""


@dataclass
class ImportReport:
    """What an import read, changed and left out (:func:`assemble`, module docstring)."""

    source: str
    read: int = 0
    buildings: int = 0
    approximated: int = 0
    merged: int = 0
    trimmed: int = 0
    courtyards: int = 0
    """Outlines whose holes (courtyards of :data:`HOLE_MIN_M2` or more) were kept by cutting them
    into simple pieces."""
    clipped: int = 0
    dropped: int = 0
    no_height: int = 0
    unknown_material: int = 0
    area_m2: float = 0.0
    built_m2: float = 0.0
    height_m: tuple[float, float] = (0.0, 0.0)
    crop_m: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    ground_z_m: float = 0.0
    """The source's ground height: a scene point ``(x, y, z)`` is ``(x + x0, y + y0, z + ground_z_m)``
    in the source's frame (``crop_m``'s lower-left corner ``x0, y0``)."""
    notes: list[str] = field(default_factory=list)

    def source_offset_m(self) -> tuple[float, float, float]:
        """What a scene point adds to lie in the source's frame. [m]"""
        return (self.crop_m[0], self.crop_m[1], self.ground_z_m)

    def summary(self) -> str:
        """One line for the terminal."""
        lo, hi = self.height_m
        x0, y0, x1, y1 = self.crop_m
        extra = [f"{self.no_height} without a height" if self.no_height else ""]
        extra.append(f"{self.unknown_material} of unknown material" if self.unknown_material else "")
        tail = "".join(f", {e}" for e in extra if e)
        return (
            f"{self.source}: {self.buildings} buildings from {self.read} read "
            f"({self.approximated} approximated, {self.merged} merged, {self.trimmed} trimmed, "
            f"{self.courtyards} with courtyards, "
            f"{self.clipped} clipped, "
            f"{self.dropped} dropped{tail}); crop [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}] m = "
            f"{self.area_m2 / 1e6:.3f} km^2, {100 * self.built_m2 / max(self.area_m2, 1e-9):.1f} % built; "
            f"heights {lo:.1f}-{hi:.1f} m"
        )

    def to_dict(self) -> dict:
        d = dict(vars(self))
        d["height_m"], d["crop_m"] = list(self.height_m), list(self.crop_m)
        return d


# ------------------------------------------------------------------------------------------ assembly
def _parse_crop(crop) -> tuple[float, float, float, float] | None:
    if crop is None:
        return None
    try:
        x0, y0, x1, y1 = (float(v) for v in crop)
    except (TypeError, ValueError):
        raise UserError(f"crop must be four numbers x0, y0, x1, y1 in metres, got {crop!r}") from None
    if not all(np.isfinite([x0, y0, x1, y1])) or not (x1 > x0 and y1 > y0):
        raise UserError(f"crop must satisfy x0 < x1 and y0 < y1 (finite metres), got {crop!r}")
    return x0, y0, x1, y1


def _parts(geom):
    """The polygons of a geometry (Polygon, MultiPolygon, collection), holes filled."""
    import shapely

    out = []
    for g in shapely.get_parts(geom):
        if g.geom_type == "Polygon" and not g.is_empty:
            out.append(g)
        elif g.geom_type in ("MultiPolygon", "GeometryCollection"):
            out.extend(_parts(g))
    return out


def _simple(poly, min_hole_m2: float = 0.0) -> list:
    """``poly`` as simple polygons: holes under ``min_hole_m2`` filled, each other one cut through
    by a line parallel to the y axis, until no piece has a hole (depth first, without recursion: a
    footprint may have thousands of holes)."""
    import shapely
    from shapely.ops import split

    out, todo = [], [poly]
    while todo:
        piece = todo.pop()
        keep = [r for r in piece.interiors if shapely.Polygon(r).area >= min_hole_m2]
        piece = shapely.Polygon(piece.exterior, keep)
        if not keep:
            out.append(piece)
            continue
        x = shapely.Polygon(keep[0]).representative_point().x
        _, y0, _, y1 = piece.bounds
        todo.extend(reversed(_parts(split(piece, shapely.LineString([(x, y0 - 1.0), (x, y1 + 1.0)])))))
    return out


def assemble(
    outlines: list[Outline],
    *,
    source: str,
    crop=None,
    size_z_m: float = DEFAULT_SIZE_M[2],
    seed: int = 0,
    ground_material: str = "",
    progress=None,
) -> tuple[Scene, ImportReport]:
    """A checked scene from ``outlines`` by the rules of the module docstring, and its report
    (``ground_material``: the scene's, :attr:`ckmtool.scene.Scene.ground_material`).

    ``progress(advance)`` (optional) is called once per outline handled.
    """
    import shapely

    # one source building may give several outlines (its roof levels): count buildings by name
    keys = [o.name or k for k, o in enumerate(outlines)]
    report = ImportReport(source=source, read=len(set(keys)))
    report.approximated = len({key for key, o in zip(keys, outlines, strict=True) if o.approximated})
    window = _parse_crop(crop)
    if window is None:
        if not outlines:
            raise UserError(f"{source}: no building outlines to import")
        bounds = np.array([o.shape.bounds for o in outlines if not o.shape.is_empty]).reshape(-1, 4)
        if not len(bounds):
            raise UserError(f"{source}: no building outlines to import")
        window = (bounds[:, 0].min(), bounds[:, 1].min(), bounds[:, 2].max(), bounds[:, 3].max())
    x0, y0, x1, y1 = window
    if not (np.isfinite(size_z_m) and size_z_m > 0):
        raise UserError(f"size_z_m must be a positive height in metres, got {size_z_m!r}")
    box = shapely.box(x0, y0, x1, y1)
    pieces = []  # (polygon, height, material)
    kept, clipped, courtyards = set(), set(), set()
    for key, o in zip(keys, outlines, strict=True):
        if progress is not None:
            progress(1)
        if not o.shape.intersects(box):
            continue
        cut = o.shape.intersection(box) if not box.contains(o.shape) else o.shape
        if cut is not o.shape:
            clipped.add(key)
        for p in _parts(cut):
            p = p.simplify(SIMPLIFY_M, preserve_topology=True)
            for r in _parts(p):
                if any(shapely.Polygon(h).area >= HOLE_MIN_M2 for h in r.interiors):
                    courtyards.add(key)
            for q in (q for r in _parts(p) for q in _simple(r, HOLE_MIN_M2)):
                if q.area >= MIN_AREA_M2:
                    pieces.append((q, float(o.height_m), o.material))
                    kept.add(key)
    report.clipped = len(clipped & kept)
    report.courtyards = len(courtyards & kept)
    report.dropped = report.read - len(kept)
    merged, report.merged, report.trimmed = _merge_overlaps(pieces)
    tall = [h for _, h, _ in merged if h > size_z_m]
    if tall:
        raise UserError(
            f"{source}: a building is {max(tall):g} m tall, above the scene's height {size_z_m:g} m; "
            "give a larger size_z_m"
        )
    buildings = []
    for poly, h, material in merged:
        ring = np.asarray(poly.exterior.coords)[:-1] - [x0, y0]
        ring = np.clip(ring, 0.0, [x1 - x0, y1 - y0])  # rounding of the shift stays inside
        ring = _clean_ring(ring)  # checked in the scene's frame, after the shift's rounding
        if ring is None:
            continue
        buildings.append({"footprint_m": ring, "height_m": h, "material": material})
    scene = Scene(
        buildings=buildings, size_m=(x1 - x0, y1 - y0, size_z_m), seed=seed, ground_material=ground_material
    )
    report.buildings = scene.n_buildings
    report.area_m2 = (x1 - x0) * (y1 - y0)
    report.built_m2 = float(sum(p.area for p, _, _ in merged))
    if scene.n_buildings:
        report.height_m = (float(scene.tops_m.min()), float(scene.tops_m.max()))
    report.crop_m = (float(x0), float(y0), float(x1), float(y1))
    return scene, report


def _clean_ring(ring: np.ndarray) -> np.ndarray | None:
    """``ring`` without the convex vertices that end an edge shorter than :data:`MIN_EDGE_M` or tip
    a spike (a corner sharper than :data:`MIN_CORNER_RAD`), as overlay operations leave them:
    removing a convex vertex only shrinks the footprint, so no overlap can appear. None when no
    valid polygon of three vertices is left."""
    import shapely

    ring = np.asarray(ring, dtype=float)
    while len(ring) >= 3:
        e_in = ring - np.roll(ring, 1, axis=0)
        e_out = np.roll(ring, -1, axis=0) - ring
        length = np.hypot(e_in[:, 0], e_in[:, 1])
        turn = np.arctan2(e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0], (e_in * e_out).sum(axis=1))
        if not bool(shapely.is_ccw(shapely.LinearRing(ring))):
            turn = -turn
        bad = (turn > 0) & ((length < MIN_EDGE_M) | (turn > np.pi - MIN_CORNER_RAD))
        if not bad.any():
            break
        ring = np.delete(ring, int(np.flatnonzero(bad)[0]), axis=0)
    if len(ring) < 3 or not shapely.Polygon(ring).is_valid or shapely.Polygon(ring).area < MIN_AREA_M2:
        return None
    return ring


def _merge_overlaps(pieces):
    """Pieces without overlaps (module docstring, rule 3): ``(pieces, merged, trimmed)``.

    Over an STR tree, every pair that shares area: when the shared area is more than
    :data:`MERGE_SHARE` of the smaller piece and their roofs are within :data:`PRISM_TOLERANCE_M`,
    the two are parts of one building and are merged (the connected groups of such pairs become
    their union at the highest of their roofs, with the material of the largest); otherwise the
    shared area is cut from the lower piece (the taller keeps its walls: a slab of a building, or a
    sliver between neighbours). Repeated until no two pieces overlap (a union can meet a third
    piece). No piece ends up taller than any outline it covers by more than the tolerance.
    """
    import shapely
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from ckmtool.footprint import OVERLAP_TOLERANCE_M2

    merged = trimmed = 0
    for _ in range(MERGE_ROUNDS):
        shapes = np.array([p for p, _, _ in pieces], dtype=object)
        if len(shapes) < 2:
            return pieces, merged, trimmed
        i, j = shapely.STRtree(shapes).query(shapes, predicate="intersects")
        keep = i < j
        i, j = i[keep], j[keep]
        shared = shapely.area(shapely.intersection(shapes[i], shapes[j]))
        hit = shared > OVERLAP_TOLERANCE_M2
        i, j, shared = i[hit], j[hit], shared[hit]
        if len(i) == 0:
            return pieces, merged, trimmed
        area = shapely.area(shapes)
        tops = np.array([h for _, h, _ in pieces])
        big = (shared > MERGE_SHARE * np.minimum(area[i], area[j])) & (
            np.abs(tops[i] - tops[j]) <= PRISM_TOLERANCE_M
        )
        cut = {}  # piece -> the geometry to cut from it
        for a, b in zip(i[~big], j[~big], strict=True):
            low, high = (a, b) if (tops[a], area[a]) < (tops[b], area[b]) else (b, a)
            cut.setdefault(low, []).append(shapes[high])
        n = len(pieces)
        _, label = connected_components(
            coo_matrix((np.ones(big.sum()), (i[big], j[big])), shape=(n, n)), directed=False
        )
        out = []
        for group in (np.flatnonzero(label == k) for k in range(label.max() + 1)):
            if len(group) > 1:
                merged += len(group) - 1
                union = shapely.union_all(shapes[group])
                top = max(pieces[g][1] for g in group)
                material = pieces[max(group, key=lambda g: area[g])][2]
                out.extend((q, top, material) for p in _parts(union) for q in _simple(p))
                continue
            g = group[0]
            if g not in cut:
                out.append(pieces[g])
                continue
            trimmed += 1
            rest = shapes[g].difference(shapely.union_all(cut[g]))
            out.extend(
                (q, pieces[g][1], pieces[g][2])
                for p in _parts(rest)
                for q in _simple(p)
                if q.area >= MIN_AREA_M2
            )
        pieces = out
    raise UserError(
        f"overlapping footprints still overlap after {MERGE_ROUNDS} rounds of merging and cutting"
    )


# ------------------------------------------------------------------------------------------ GeoJSON
_NUMBER = re.compile(r"^\s*([-+]?\d+(?:\.\d+)?)\s*(m|metres|meters)?\s*$")


def _height(props: dict, height_key: str, levels_key: str, storey_m: float, default_height_m) -> float | None:
    for key, scale in ((height_key, 1.0), (levels_key, storey_m)):
        value = props.get(key)
        if isinstance(value, bool) or value is None:
            continue
        if isinstance(value, int | float):
            number = float(value)
        elif isinstance(value, str) and (m := _NUMBER.match(value)):
            number = float(m.group(1))
        else:
            continue
        if np.isfinite(number) and number > 0:
            return number * scale
    return default_height_m


def geojson_outlines(
    path: str | Path,
    *,
    crs: str = "wgs84",
    height_key: str = "height",
    levels_key: str = "building:levels",
    storey_m: float = STOREY_M,
    default_height_m: float | None = None,
) -> tuple[list[Outline], int, dict]:
    """Outlines of a GeoJSON FeatureCollection (module docstring): ``(outlines, no_height, frame)``.

    ``frame`` says how coordinates were taken (``{"crs": "metres"}`` or the projection centre
    ``{"crs": "wgs84", "lon_0": .., "lat_0": ..}``).
    """
    import shapely

    path = Path(path)
    if crs not in ("wgs84", "metres"):
        raise UserError(f"crs must be 'wgs84' (RFC 7946 longitude/latitude) or 'metres', got {crs!r}")
    if not (np.isfinite(storey_m) and storey_m > 0):
        raise UserError(f"storey_m must be a positive height in metres, got {storey_m!r}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"GeoJSON file not found: {path}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{path} is not a GeoJSON (JSON) file: {exc}") from None
    if (
        not isinstance(data, dict)
        or data.get("type") != "FeatureCollection"
        or not isinstance(data.get("features"), list)
    ):
        raise UserError(f"{path}: expected a GeoJSON FeatureCollection with a list of features")
    shapes, heights, no_height = [], [], 0
    for k, feature in enumerate(data["features"]):
        geometry = feature.get("geometry") if isinstance(feature, dict) else None
        if not isinstance(geometry, dict) or geometry.get("type") not in ("Polygon", "MultiPolygon"):
            continue  # points, lines: not buildings
        props = feature.get("properties") or {}
        h = _height(
            props if isinstance(props, dict) else {}, height_key, levels_key, storey_m, default_height_m
        )
        if h is None:
            no_height += 1
            continue
        try:
            shape = shapely.geometry.shape(geometry)
        except (ValueError, TypeError, AttributeError, IndexError) as exc:
            raise UserError(f"{path}: feature {k} has a malformed {geometry.get('type')}: {exc}") from None
        if not shape.is_valid:
            shape = shapely.make_valid(shape)
        shapes.append(shape)
        heights.append(float(h))
    frame: dict = {"crs": crs}
    if crs == "wgs84" and shapes:
        shapes, frame = _project_wgs84(shapes, path)
    outlines = [Outline(s, h) for s, h in zip(shapes, heights, strict=True)]
    return outlines, no_height, frame


def _project_wgs84(shapes, path):
    """``shapes`` in longitude/latitude, projected to metres (azimuthal equidistant about their centre)."""
    import pyproj
    import shapely

    bounds = np.array([s.bounds for s in shapes])
    lon0 = float((bounds[:, 0].min() + bounds[:, 2].max()) / 2)
    lat0 = float((bounds[:, 1].min() + bounds[:, 3].max()) / 2)
    if not (
        -180 <= bounds[:, 0].min()
        and bounds[:, 2].max() <= 180
        and -90 <= bounds[:, 1].min()
        and bounds[:, 3].max() <= 90
    ):
        raise UserError(
            f"{path}: coordinates are not longitude/latitude in degrees (RFC 7946); coordinates in metres need crs 'metres' (--crs metres)"
        )
    proj = pyproj.Transformer.from_crs(
        "EPSG:4326", f"+proj=aeqd +lat_0={lat0} +lon_0={lon0} +datum=WGS84 +units=m", always_xy=True
    )
    projected = [
        shapely.transform(s, lambda xy: np.column_stack(proj.transform(xy[:, 0], xy[:, 1]))) for s in shapes
    ]
    return projected, {"crs": "wgs84", "lon_0": lon0, "lat_0": lat0}


# ------------------------------------------------------------------------------------------ Sionna RT
def check_band(band_m: float) -> None:
    """Refuse a roof band outside :data:`MIN_BAND_M` .. :data:`MAX_BAND_M` (or not a number)."""
    if not (np.isfinite(band_m) and MIN_BAND_M <= band_m <= MAX_BAND_M):
        raise UserError(f"the roof band must be between {MIN_BAND_M:g} and {MAX_BAND_M:g} m, got {band_m}")


def _read_xml(path: Path):
    import xml.etree.ElementTree as ET

    text = path.read_text(encoding="utf-8", errors="strict")
    if "<!DOCTYPE" in text or "<!ENTITY" in text:
        raise UserError(f"{path}: XML with a DOCTYPE or entity declarations is refused")
    try:
        return ET.fromstring(text)
    except ET.ParseError as exc:
        raise UserError(f"{path} is not a valid XML file: {exc}") from None


def _meshes(path: Path):
    """``[(group key, ply path, ITU type or "")]`` of the scene XML's PLY shapes."""
    root = _read_xml(path)
    types = {}
    for bsdf in root.iter("bsdf"):
        t = next((s.get("value") for s in bsdf.iter("string") if s.get("name") == "type"), None)
        if bsdf.get("id") and t:
            types[bsdf.get("id")] = t
    out = []
    for shape in root.iter("shape"):
        if shape.get("type") != "ply":
            continue
        filename = next((s.get("value") for s in shape.iter("string") if s.get("name") == "filename"), None)
        if not filename:
            continue
        ply = (path.parent / filename).resolve()
        if path.parent.resolve() not in ply.parents:
            raise UserError(f"{path}: mesh file {filename!r} lies outside the scene's folder")
        ref = next((r.get("id") for r in shape.iter("ref") if r.get("name") in ("bsdf", None)), None)
        inner = next((b for b in shape.iter("bsdf")), None)
        itu = types.get(ref, "") if ref else types.get(inner.get("id"), "") if inner is not None else ""
        out.append((mesh_group(Path(filename).stem), ply, itu))
    return out


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices [n, 3], triangles [m, 3])`` of a PLY mesh (plyfile; polygons fanned)."""
    from plyfile import PlyData

    try:
        ply = PlyData.read(str(path))
        v = ply["vertex"]
        xyz = np.column_stack([np.asarray(v[c], dtype=float) for c in ("x", "y", "z")])
        faces = ply["face"]["vertex_indices"]
    except (OSError, ValueError, KeyError, IndexError) as exc:
        raise UserError(f"{path} is not a readable PLY mesh: {exc}") from None
    tris = [(f[0], f[k], f[k + 1]) for f in faces for k in range(1, len(f) - 1)]
    tris = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    if len(tris) and (tris.min() < 0 or tris.max() >= len(xyz)) or not np.isfinite(xyz).all():
        raise UserError(f"{path}: a face refers to a missing vertex, or a vertex is not finite")
    return xyz, tris


def _clip_z(poly: np.ndarray, cut: float, above: bool) -> np.ndarray:
    """The part of the plane convex polygon ``poly [k, 3]`` at ``z >= cut`` (``above``) or at
    ``z < cut``: Sutherland-Hodgman against the plane ``z = cut``, the crossings interpolated along
    the edges; ``[m, 3]`` (m < 3: nothing there)."""
    inside = poly[:, 2] >= cut if above else poly[:, 2] < cut
    out = []
    for i in range(len(poly)):
        p, q = poly[i], poly[(i + 1) % len(poly)]
        ip, iq = inside[i], inside[(i + 1) % len(poly)]
        if ip:
            out.append(p)
        if ip != iq and p[2] != q[2]:
            t = (cut - p[2]) / (q[2] - p[2])
            out.append(p + t * (q - p))
    return np.asarray(out, dtype=float).reshape(-1, 3)


def _roof_levels(pieces: list[np.ndarray], band_m: float = LEVEL_BAND_M) -> list[list[np.ndarray]]:
    """The roof faces ``pieces`` (plane convex polygons ``[k, 3]``) cut into levels from the top:
    a level holds the parts of the faces at most ``band_m`` below the highest point left (a face
    that spans more is cut at that height, its lower part left to the levels below); the highest
    level first."""
    levels = []
    while pieces:
        cut = max(float(p[:, 2].max()) for p in pieces) - band_m
        upper = [q for q in (_clip_z(p, cut, True) for p in pieces) if len(q) >= 3]
        pieces = [q for q in (_clip_z(p, cut, False) for p in pieces) if len(q) >= 3]
        levels.append(upper)
    return levels


def _building_outline(
    meshes, ground_z: float, name: str, roof: str = "levels", band_m: float = LEVEL_BAND_M
) -> list[Outline]:
    """The outlines of one building's meshes (module docstring): one per roof level with
    ``roof="levels"``, one at the highest vertex with ``roof="highest"``."""
    import shapely

    faces, wall_area, all_xyz = [], {}, []
    for xyz, tris, itu in meshes:
        if not len(tris):
            continue
        all_xyz.append(xyz)
        a, b, c = xyz[tris[:, 0]], xyz[tris[:, 1]], xyz[tris[:, 2]]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n, axis=1)
        ok = norm > 1e-12
        horizontal = ok & (np.abs(n[:, 2]) > 0.1 * norm)
        wall_area[itu] = wall_area.get(itu, 0.0) + float(0.5 * norm[ok & ~horizontal].sum())
        top3 = np.maximum(np.maximum(a[:, 2], b[:, 2]), c[:, 2])
        # a closed mesh's floor faces lie on the ground: not roofs
        flat = horizontal & (top3 > ground_z + PRISM_TOLERANCE_M)
        for t in np.flatnonzero(flat):
            if abs(n[t, 2]) * 0.5 > 1e-9:  # its projection has an area
                faces.append(np.stack([a[t], b[t], c[t]]))
    if not all_xyz:
        return []
    xyz = np.concatenate(all_xyz)
    material = max(wall_area, key=wall_area.get) if wall_area else ""
    top = float(xyz[:, 2].max()) - ground_z
    if top <= 0:
        return []
    if not faces:  # walls only: their convex hull at the highest vertex
        shape = shapely.MultiPoint(xyz[:, :2]).convex_hull
        return [Outline(shape, top, material, True, name)] if shape.area > 0 else []
    levels = [faces] if roof == "highest" else _roof_levels(faces, band_m)
    outlines, above = [], None
    for level in levels:
        parts2d = [shapely.Polygon(q[:, :2]) for q in level]
        shape = shapely.union_all([q for q in parts2d if q.area > 1e-9]).buffer(0)
        if above is not None:
            shape = shape.difference(above)
        above = shape if above is None else shapely.union(above, shape)
        if shape.is_empty or shape.area < MIN_AREA_M2:
            continue
        z_hi = max(float(q[:, 2].max()) for q in level)
        z_lo = min(float(q[:, 2].min()) for q in level)
        height = top if roof == "highest" else z_hi - ground_z
        parts = _parts(shape)
        approximated = (
            z_hi - z_lo > PRISM_TOLERANCE_M or len(parts) != 1 or any(len(p.interiors) for p in parts)
        )
        outlines.append(Outline(shape, height, material, bool(approximated), name))
    return outlines


def sionna_outlines(
    source: str, *, roof: str = "levels", band_m: float = LEVEL_BAND_M, progress=None
) -> tuple[list[Outline], int, float, str]:
    """Outlines of a Sionna RT scene (module docstring): ``(outlines, unknown_material, ground_z,
    ground_material)``, ``ground_z`` the ground's height in the source's frame (0 without a ground
    mesh) [m] and ``ground_material`` its ITU type ("" without one)."""
    import shapely

    from ckmtool.materials import ITU_P2040

    if roof not in ROOF_RULES:
        raise UserError(f"roof must be one of {', '.join(ROOF_RULES)}, got {roof!r}")
    check_band(band_m)
    path = sionna_scene_path(source)
    groups: dict[str, list] = {}
    for key, ply, itu in _meshes(path):
        groups.setdefault(key, []).append((ply, itu))
    ground = [k for k in groups if k.lower() in GROUND_NAMES]
    ground_z, ground_material = 0.0, ""
    for k in ground:
        items = groups.pop(k)
        ground_material = next((itu for _, itu in items if itu), "")
        zs = np.concatenate([_read_ply(p)[0][:, 2] for p, _ in items])
        lo, hi = float(zs.min()), float(zs.max())
        if hi - lo > GROUND_FLAT_TOLERANCE_M:
            raise UserError(
                f"{source}: its ground {k!r} is not flat (heights {lo:.1f} to {hi:.1f} m); a ckmtool scene "
                "stands on the plane z = 0, so a hilly city cannot be imported faithfully"
            )
        ground_z = lo
    outlines, unknown = [], 0
    for key, items in groups.items():
        meshes = [(*_read_ply(p), itu) for p, itu in items]
        if progress is not None:
            progress(1)
        parts = _building_outline(meshes, ground_z, key, roof, band_m)
        if not parts:  # nothing above the ground: read, and dropped
            outlines.append(Outline(shapely.Polygon(), 0.0, "", False, key))
            continue
        if parts[0].material not in ITU_P2040:
            unknown += bool(parts[0].material)
            for o in parts:
                o.material = ""
        outlines.extend(parts)
    return outlines, unknown, ground_z, ground_material


def import_scene(
    source: str,
    *,
    crop=None,
    size_z_m: float = DEFAULT_SIZE_M[2],
    seed: int = 0,
    crs: str = "wgs84",
    storey_m: float = STOREY_M,
    default_height_m: float | None = None,
    roof: str = "levels",
    band_m: float = LEVEL_BAND_M,
    progress=None,
) -> tuple[Scene, ImportReport]:
    """A scene from a GeoJSON file (``.geojson`` / ``.json``) or a Sionna RT scene (``sionna:<name>``
    or an ``.xml`` path), by the rules of the module docstring."""
    if source.startswith("sionna:") or source.endswith(".xml"):
        outlines, unknown, ground_z, ground_material = sionna_outlines(
            source, roof=roof, band_m=band_m, progress=progress
        )
        from ckmtool.materials import ITU_P2040

        scene, report = assemble(
            outlines,
            source=source,
            crop=crop,
            size_z_m=size_z_m,
            seed=seed,
            ground_material=ground_material if ground_material in ITU_P2040 else "",
        )
        report.unknown_material = unknown
        report.ground_z_m = ground_z
        if ground_material in ITU_P2040:
            report.notes.append(f"the ground is {ground_material}, as in the source (Scene.ground_material)")
        elif ground_material:
            report.notes.append(
                f"the source's ground material {ground_material!r} is not an ITU-R P.2040 material "
                "here: the world's ground (base.channel_model.ground_material) stands in"
            )
        return scene, report
    if source.endswith((".geojson", ".json")):
        outlines, no_height, frame = geojson_outlines(
            source, crs=crs, storey_m=storey_m, default_height_m=default_height_m
        )
        scene, report = assemble(
            outlines, source=source, crop=crop, size_z_m=size_z_m, seed=seed, progress=progress
        )
        report.read += no_height
        report.dropped += no_height
        report.no_height = no_height
        if frame.get("crs") == "wgs84":
            report.notes.append(f"projected about lon {frame['lon_0']:.6f}, lat {frame['lat_0']:.6f}")
        return scene, report
    raise UserError(
        f"import source must be a .geojson / .json file, a Sionna scene .xml or sionna:<name>, got {source!r}"
    )
