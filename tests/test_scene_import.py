"""Importing real cities: a hand-made GeoJSON file (rotated, concave, adjacent, overlapping,
courtyard footprints) and Sionna RT's ``simple_street_canyon`` (copied into tests/data)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

from ckmtool.errors import UserError
from ckmtool.scene import Scene
from ckmtool.scene_import import geojson_outlines, import_scene

DATA = Path(__file__).parent / "data"
GEOJSON = DATA / "footprints.geojson"
CANYON = DATA / "sionna_simple_street_canyon" / "simple_street_canyon.xml"


def _by_area(scene):
    """``{area (m^2, rounded): (height, polygon)}`` of a scene's buildings."""
    return {
        round(shapely.Polygon(p).area, 3): (h, p) for p, h in zip(scene.footprints, scene.tops_m, strict=True)
    }


def test_geojson_in_metres_by_the_rules():
    scene, report = import_scene(str(GEOJSON), crs="metres")
    # A..H are polygons (the point I is not a building); F has no height
    assert (report.read, report.no_height, report.dropped) == (8, 1, 1)
    assert (report.merged, report.trimmed, report.approximated, report.clipped) == (0, 2, 0, 0)
    assert report.courtyards == 1
    # the crop is the outlines' bounding box, x in [10, 190], y in [10, 200]: re-centred to the origin
    assert scene.size_m == (180.0, 190.0, 750.0) and report.crop_m == (10.0, 10.0, 190.0, 200.0)
    got = sorted(
        (round(shapely.Polygon(p).area, 3), float(h))
        for p, h in zip(scene.footprints, scene.tops_m, strict=True)
    )
    # by hand: A 20 x 20 at 30 m; B 40^2 - 20^2 at 4 levels x 3 m; C's part G is taller, so the shared
    # [160, 170] x [10, 30] is cut from C (10 x 20 left at 40 m) and G keeps it at 45 m; D 20 x 20
    # (touching C is fine); E 50 x 50 minus its 20 x 20 courtyard, cut through the courtyard into two
    # simple pieces of 1050 m^2; H 10 x 10 after the 2 cm sliver is cut from it (it is lower than D)
    assert got == [
        (100.0, 10.0),
        (200.0, 40.0),
        (200.0, 45.0),
        (400.0, 25.0),
        (400.0, 30.0),
        (1050.0, 15.0),
        (1050.0, 15.0),
        (1200.0, 12.0),
    ]
    by_top = {float(h): shapely.Polygon(p) for p, h in zip(scene.footprints, scene.tops_m, strict=True)}
    np.testing.assert_allclose(by_top[10.0].bounds, [165, 20, 175, 30], atol=1e-9)
    np.testing.assert_allclose(by_top[40.0].bounds, [140, 0, 150, 20], atol=1e-9)
    court = shapely.union_all(
        [shapely.Polygon(p) for p, h in zip(scene.footprints, scene.tops_m, strict=True) if h == 15.0]
    )
    assert len(court.interiors) == 1 and court.difference(shapely.box(0, 140, 50, 190)).area < 1e-9
    np.testing.assert_allclose(shapely.Polygon(court.interiors[0]).bounds, [15, 155, 35, 175], atol=1e-9)
    diamond = scene.footprints[int(np.flatnonzero(scene.tops_m == 30.0)[0])]
    assert len(diamond) == 4 and not scene.is_boxes  # the rotated square stays rotated
    np.testing.assert_allclose(diamond.mean(axis=0), [40.0, 40.0], atol=1e-9)


def test_overlaps_merge_only_at_one_height():
    """Two squares sharing half their area: at one height they are one building (their union); at
    two heights the shared part goes to the taller, cut from the lower."""
    from ckmtool.scene_import import Outline, assemble

    a, b = shapely.box(0, 0, 10, 10), shapely.box(5, 0, 15, 10)
    same, report = assemble([Outline(a, 20.0), Outline(b, 20.2)], source="t", crop=(0, 0, 20, 20))
    assert (same.n_buildings, report.merged, report.trimmed) == (1, 1, 0)
    assert shapely.Polygon(same.footprints[0]).area == pytest.approx(150.0) and same.tops_m[
        0
    ] == pytest.approx(20.2)
    two, report = assemble([Outline(a, 20.0), Outline(b, 30.0)], source="t", crop=(0, 0, 20, 20))
    assert (two.n_buildings, report.merged, report.trimmed) == (2, 0, 1)
    got = {float(h): shapely.Polygon(p).bounds for p, h in zip(two.footprints, two.tops_m, strict=True)}
    assert got == {20.0: (0.0, 0.0, 5.0, 10.0), 30.0: (5.0, 0.0, 15.0, 10.0)}


def test_clean_ring_cuts_spikes_and_keeps_the_rest():
    from ckmtool.scene_import import _clean_ring

    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], dtype=float)
    np.testing.assert_array_equal(_clean_ring(square), square)
    # a 1e-6 m wide needle tipped at (20, 5), and a 1e-4 m edge at a convex corner
    spiky = np.array([[0, 0], [10, 0], [10, 5 - 1e-6], [20, 5], [10, 5], [10, 10], [1e-4, 10], [0, 10]])
    cleaned = _clean_ring(spiky)
    assert shapely.Polygon(cleaned).area == pytest.approx(100.0, abs=1e-3)
    assert shapely.Polygon(cleaned).difference(shapely.Polygon(spiky)).area < 1e-12  # only shrinks
    assert [20.0, 5.0] not in cleaned.tolist()


def _roof(x0, y0, x1, y1, z):
    """Two triangles of a flat roof over ``[x0, x1] x [y0, y1]`` at ``z``: ``(xyz, tris)``."""
    xyz = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=float)
    return xyz, np.array([[0, 1, 2], [0, 2, 3]])


def test_sionna_building_of_two_roof_levels_becomes_two_prisms():
    """A building whose roof has a 10 m part and a 30 m part (a tower): one prism per level, each at
    its own height (``roof="levels"``), or one at the highest point (``roof="highest"``)."""
    from ckmtool.scene_import import _building_outline

    base, tower = _roof(0, 0, 10, 10, 10.0), _roof(10, 0, 20, 10, 30.0)
    meshes = [(*base, "marble"), (*tower, "marble")]
    levels = _building_outline(meshes, 0.0, "b", roof="levels")
    assert sorted((o.shape.area, o.height_m, o.approximated) for o in levels) == [
        (100.0, 10.0, False),
        (100.0, 30.0, False),
    ]
    (one,) = _building_outline(meshes, 0.0, "b", roof="highest")
    assert (one.shape.area, one.height_m) == (200.0, 30.0)


def test_sionna_pitched_roof_is_one_level_at_its_ridge():
    """A gable roof: eaves at 10 m, ridge at 12.5 m along x = 5 (within one level band): one prism
    at the ridge height, counted as approximated."""
    from ckmtool.scene_import import LEVEL_BAND_M, _building_outline

    assert 2.5 < LEVEL_BAND_M
    xyz = np.array(
        [[0, 0, 10], [5, 0, 12.5], [5, 10, 12.5], [0, 10, 10], [10, 0, 10], [10, 10, 10]], dtype=float
    )
    tris = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])
    (o,) = _building_outline([(xyz, tris, "brick")], 0.0, "g", roof="levels")
    assert (o.shape.area, o.height_m, o.approximated) == (pytest.approx(100.0), 12.5, True)


def test_sionna_steep_roof_is_cut_into_levels_of_one_band():
    """A gable roof from eaves at 10 m (x = 0 and 20) to a ridge at 16 m (x = 10), over y in [0, 10]:
    the faces span 6 m, two level bands (3 m). The top level is the strip where the roof is at least
    13 m high (x in [5, 15]) at 16 m, the next the two strips below it at 13 m; no prism stands more
    than one band above the roof under it (the ridge's prism over the whole footprint did)."""
    from ckmtool.scene_import import LEVEL_BAND_M, _building_outline

    assert LEVEL_BAND_M == 3.0
    xyz = np.array(
        [[0, 0, 10], [10, 0, 16], [10, 10, 16], [0, 10, 10], [20, 0, 10], [20, 10, 10]], dtype=float
    )
    tris = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])
    levels = _building_outline([(xyz, tris, "brick")], 0.0, "g", roof="levels")
    got = sorted(
        (round(o.height_m, 9), o.shape.bounds, round(o.shape.area, 9), o.approximated) for o in levels
    )
    assert got[1] == (16.0, (5.0, 0.0, 15.0, 10.0), 100.0, True)
    assert got[0][0] == 13.0 and got[0][2] == 100.0 and got[0][3]  # the two 5 m strips, one outline
    assert shapely.union(levels[0].shape, levels[1].shape).area == pytest.approx(200.0)
    (one,) = _building_outline([(xyz, tris, "brick")], 0.0, "g", roof="highest")
    assert (one.shape.area, one.height_m) == (pytest.approx(200.0), 16.0)


def test_sionna_roof_band_sets_the_levels_height():
    """The same 10-16 m gable with a 1 m band: six levels at 16, 15, ..., 11 m, the strip of each
    where the roof is at least 1 m below its top (x within 10/6 m per level of the ridge), none more
    than 1 m above the roof under it; a band out of range is refused."""
    from ckmtool.scene_import import MAX_BAND_M, MIN_BAND_M, _building_outline, sionna_outlines

    xyz = np.array(
        [[0, 0, 10], [10, 0, 16], [10, 10, 16], [0, 10, 10], [20, 0, 10], [20, 10, 10]], dtype=float
    )
    tris = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])
    levels = _building_outline([(xyz, tris, "brick")], 0.0, "g", roof="levels", band_m=1.0)
    assert sorted(round(o.height_m, 9) for o in levels) == [11.0, 12.0, 13.0, 14.0, 15.0, 16.0]
    for o in levels:
        # the roof is z = 16 - 0.6 |x - 10|: over this level's outline it lies within 1 m below its top
        x0, _, x1, _ = o.shape.bounds
        lowest = 16.0 - 0.6 * max(abs(x0 - 10.0), abs(x1 - 10.0))
        assert o.height_m - lowest == pytest.approx(1.0)
    assert shapely.union_all([o.shape for o in levels]).area == pytest.approx(200.0)
    for bad in (MIN_BAND_M / 2, MAX_BAND_M * 2, float("nan")):
        with pytest.raises(UserError, match="roof band"):
            sionna_outlines("sionna:munich", band_m=bad)


def test_geojson_crop_clips_and_drops():
    scene, report = import_scene(str(GEOJSON), crs="metres", crop=(0, 0, 160, 160))
    # inside: A, B; cut: C (to [150, 160] x [10, 30], its part G is left with no area), E (to
    # [10, 60] x [150, 160], no courtyard left); outside: D, H; F has no height
    assert scene.size_m[:2] == (160.0, 160.0)
    assert report.clipped == 2 and report.merged == 0  # G has nothing inside: dropped, not clipped
    got = _by_area(scene)
    assert sorted(got) == [200.0, 400.0, 500.0, 1200.0]
    assert got[200.0][0] == 40.0  # C's own height: G did not reach the crop


def test_geojson_wgs84_is_projected_to_metres(tmp_path):
    """A 0.001 deg x 0.001 deg square at 48.137 N: its sides are the WGS84 ellipsoid's meridional
    and prime-vertical radii of curvature times the angles (the local scale of the projection)."""
    lat, lon, d = 48.137, 11.575, 0.001
    square = [[lon, lat], [lon + d, lat], [lon + d, lat + d], [lon, lat + d], [lon, lat]]
    path = tmp_path / "one.geojson"
    path.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {"height": 20},
                        "geometry": {"type": "Polygon", "coordinates": [square]},
                    }
                ],
            }
        )
    )
    a, e2 = 6378137.0, 0.00669437999014
    phi = math.radians(lat + d / 2)
    w = math.sqrt(1 - e2 * math.sin(phi) ** 2)
    north = a * (1 - e2) / w**3 * math.radians(d)  # meridional radius M
    east = a / w * math.cos(phi) * math.radians(d)  # prime vertical N cos(phi)
    scene, report = import_scene(str(path))
    x0, y0, x1, y1 = shapely.Polygon(scene.footprints[0]).bounds
    assert x1 - x0 == pytest.approx(east, rel=1e-4) and y1 - y0 == pytest.approx(north, rel=1e-4)
    assert "projected about lon 11.575500, lat 48.137500" in report.notes[0]


@pytest.mark.parametrize(
    "text, message",
    [
        ("not json", "not a GeoJSON"),
        ('{"type": "Feature"}', "FeatureCollection"),
        (
            '{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"height": 9}, '
            '"geometry": {"type": "Polygon", "coordinates": [[[500, 500], [501, 500], [501, 501]]]}}]}',
            "longitude/latitude",
        ),
    ],
)
def test_bad_geojson_is_one_clear_error(tmp_path, text, message):
    path = tmp_path / "bad.geojson"
    path.write_text(text)
    with pytest.raises(UserError, match=message):
        import_scene(str(path))


def test_bad_crop_and_a_missing_file():
    with pytest.raises(UserError, match="x0 < x1"):
        import_scene(str(GEOJSON), crs="metres", crop=(10, 0, 5, 10))
    with pytest.raises(UserError, match="four numbers"):
        import_scene(str(GEOJSON), crs="metres", crop=(1, 2, 3))
    with pytest.raises(UserError, match="not found"):
        geojson_outlines(DATA / "nope.geojson")
    with pytest.raises(UserError, match="roof must be one of levels, highest"):
        import_scene(str(CANYON), roof="mean")


def test_sionna_street_canyon_becomes_its_six_buildings():
    """Each building of the scene is one closed box mesh: the footprint must be the mesh's extent in
    x and y, the height its top above the floor mesh (at z = -0.03 m), the material the XML's ITU
    type (read here directly)."""
    import xml.etree.ElementTree as ET

    from plyfile import PlyData

    scene, report = import_scene(str(CANYON))
    assert (report.read, report.buildings, report.approximated, report.merged) == (6, 6, 0, 0)
    root = ET.parse(CANYON).getroot()
    types = {b.get("id"): b.find("string").get("value") for b in root.iter("bsdf")}
    floor = PlyData.read(str(CANYON.parent / "meshes" / "floor.ply"))["vertex"]
    ground = float(np.min(floor["z"]))
    assert ground < 0
    expected = []
    for shape in root.iter("shape"):
        name = shape.find("string").get("value")
        if "building" not in name:
            continue
        v = PlyData.read(str(CANYON.parent / name))["vertex"]
        xyz = np.column_stack([v["x"], v["y"], v["z"]]).astype(float)
        expected.append(
            (
                *xyz[:, :2].min(0),
                *xyz[:, :2].max(0),
                xyz[:, 2].max() - ground,
                types[shape.find("ref").get("id")],
            )
        )
    x0, y0 = min(e[0] for e in expected), min(e[1] for e in expected)
    got = sorted(
        (*np.round(shapely.Polygon(p).bounds, 6), round(float(h), 6), m)
        for p, h, m in zip(scene.footprints, scene.tops_m, scene.materials, strict=True)
    )
    want = sorted(
        (round(a - x0, 6), round(b - y0, 6), round(c - x0, 6), round(d - y0, 6), round(h, 6), m)
        for a, b, c, d, h, m in expected
    )
    assert got == want
    assert sorted(scene.materials) == ["brick", "glass", "glass", "marble", "marble", "wood"]
    # the floor mesh's ITU type is the scene's ground, and the report says so
    assert scene.ground_material == "concrete"
    assert any("the ground is concrete" in n for n in report.notes)


def test_import_scene_command_writes_a_scene_file(tmp_path):
    out = tmp_path / "city.parquet"
    cmd = [
        sys.executable,
        "-m",
        "stages.cli",
        "import-scene",
        str(GEOJSON),
        "--crs",
        "metres",
        "--out",
        str(out),
    ]
    done = subprocess.run(
        cmd, capture_output=True, text=True, env={"CKMTOOL_NO_PROGRESS": "1", "PATH": ""}, check=False
    )
    assert done.returncode == 0, done.stderr
    assert "8 buildings from 8 read" in done.stdout
    assert (
        f"use it: --profile city --set base.scenario.scene_file={out} --set 'base.scenario.size_m=[180,190,750]'"
        in done.stdout
    )
    scene = Scene.from_file(out)
    assert scene.n_buildings == 8
    bad = subprocess.run([*cmd[:-1], str(tmp_path / "city.txt")], capture_output=True, text=True, check=False)
    assert (
        bad.returncode == 2
        and bad.stderr.startswith("error: --out must name")
        and not (tmp_path / "city.txt").exists()
    )
    yml = tmp_path / "city.yaml"
    assert subprocess.run([*cmd[:-1], str(yml)], capture_output=True, check=False).returncode == 0
    assert Scene.from_file(yml) == scene
    band = tmp_path / "band.parquet"
    for value in ("0.1", "nan"):
        done = subprocess.run(
            [*cmd[:-1], str(band), "--roof-band", value], capture_output=True, text=True, check=False
        )
        assert done.returncode == 2 and not band.exists()
        assert done.stderr.strip().splitlines() == [
            f"error: the roof band must be between 0.25 and 50 m, got {float(value)}"
        ], done.stderr


def test_sionna_scene_by_name_needs_the_package():
    from importlib import metadata

    try:
        metadata.distribution("sionna-rt")
    except metadata.PackageNotFoundError:
        with pytest.raises(UserError, match="needs the sionna-rt package"):
            import_scene("sionna:munich")
        return
    scene, report = import_scene("sionna:simple_street_canyon")
    assert report.buildings == 6 and scene.n_buildings == 6
    with pytest.raises(UserError, match="no such Sionna RT scene"):
        import_scene("sionna:atlantis")


def test_hilly_ground_is_refused(tmp_path):
    """A Sionna scene whose ground mesh is not flat (San Francisco's terrain spans 0-104 m) cannot
    be a ckmtool scene (flat ground at z = 0): one clear error instead of a flattened city."""
    from plyfile import PlyData, PlyElement

    def ply(name, xyz, faces):
        v = np.array([tuple(p) for p in xyz], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
        f = np.array([(list(t),) for t in faces], dtype=[("vertex_indices", "i4", (3,))])
        PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face")]).write(
            str(tmp_path / "meshes" / name)
        )

    (tmp_path / "meshes").mkdir()
    ply("Terrain.ply", [[0, 0, 0], [100, 0, 0], [100, 100, 12], [0, 100, 3]], [[0, 1, 2], [0, 2, 3]])
    ply("house-roof.ply", [[40, 40, 10], [60, 40, 10], [60, 60, 10], [40, 60, 10]], [[0, 1, 2], [0, 2, 3]])
    xml = tmp_path / "hills.xml"
    xml.write_text(
        '<scene version="2.1.0"><bsdf type="itu-radio-material" id="c"><string name="type" value="concrete"/></bsdf>'
        '<shape type="ply" id="t"><string name="filename" value="meshes/Terrain.ply"/><ref id="c" name="bsdf"/></shape>'
        '<shape type="ply" id="r"><string name="filename" value="meshes/house-roof.ply"/><ref id="c" name="bsdf"/></shape>'
        "</scene>"
    )
    with pytest.raises(UserError, match="'Terrain' is not flat .heights 0.0 to 12.0 m"):
        import_scene(str(xml))


def test_a_footprint_with_many_courtyards_becomes_simple_pieces():
    """Hundreds of holes (beyond Python's recursion depth if cut recursively): every piece simple, the
    area kept, no piece overlapping another."""
    from ckmtool.scene_import import _simple

    holes = [
        shapely.box(2 * i + 0.5, 2 * j + 0.5, 2 * i + 1.5, 2 * j + 1.5).exterior
        for i in range(25)
        for j in range(25)
    ]
    block = shapely.Polygon(shapely.box(0, 0, 50, 50).exterior, holes)
    pieces = _simple(block)
    assert all(not p.interiors for p in pieces)
    assert sum(p.area for p in pieces) == pytest.approx(block.area)
    assert shapely.union_all(pieces).area == pytest.approx(block.area)
