"""Scenes of polygon footprints: the checks, the file forms and the queries, on hand-built shapes."""

import numpy as np
import pytest
import yaml

from ckmtool.errors import UserError
from ckmtool.scene import Scene, read_scene, write_scene

SIZE = (200.0, 200.0, 100.0)
# a square of side 20 m turned by 45 degrees about (50, 50)
DIAMOND = [
    [50.0, 35.857864376269049],
    [64.14213562373095, 50.0],
    [50.0, 64.14213562373095],
    [35.857864376269049, 50.0],
]
# an L: the square [100, 140]^2 without its upper-right quarter [120, 140]^2 (concave at (120, 120))
ELL = [[100.0, 100.0], [140.0, 100.0], [140.0, 120.0], [120.0, 120.0], [120.0, 140.0], [100.0, 140.0]]


def _scene(*buildings, plants=None):
    return Scene(buildings=list(buildings), plants=plants, size_m=SIZE, seed=3)


def test_rotated_and_concave_footprints_are_held_counter_clockwise():
    s = _scene({"footprint_m": DIAMOND[::-1], "height_m": 30}, {"footprint_m": ELL, "height_m": 12.5})
    assert not s.is_boxes and s.n_buildings == 2
    for poly in s.footprints:  # shoelace area > 0 <=> counter-clockwise
        x, y = poly[:, 0], poly[:, 1]
        assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0
    # the shoelace areas by hand: 20 x 20 = 400 m^2 and 40 x 40 - 20 x 20 = 1200 m^2
    import shapely

    assert [shapely.Polygon(p).area for p in s.footprints] == pytest.approx([400.0, 1200.0], abs=1e-9)
    np.testing.assert_allclose(s.extents[1], [100, 100, 140, 140, 12.5])
    np.testing.assert_allclose(s.tops_m, [30.0, 12.5])


def test_inside_building_follows_the_polygon_not_its_bounding_box():
    s = _scene({"footprint_m": ELL, "height_m": 12.5}, {"footprint_m": DIAMOND, "height_m": 30})
    pts = np.array(
        [
            [110, 110, 0.0],  # in the L
            [130, 130, 0.0],  # in the L's bounding box, in the missing quarter
            [120, 130, 12.5],  # on the L's inner wall, at roof height: inside (boundary counts)
            [110, 110, 12.6],  # above the L's roof
            [50, 50, 29.0],  # in the diamond
            [37, 37, 0.0],  # in the diamond's bounding box, outside the diamond
        ]
    )
    np.testing.assert_array_equal(s.inside_building(pts), [True, False, True, False, True, False])
    users = s.sample_ground_users(200, np.random.default_rng(0), height_m=(1.5, 1.5))
    assert not s.inside_building(users).any()


@pytest.mark.parametrize(
    "building, message",
    [
        ({"footprint_m": [[10, 10], [30, 30], [30, 10], [10, 30]], "height_m": 5}, "not a simple polygon"),
        ({"footprint_m": [[10, 10], [30, 10]], "height_m": 5}, "at least 3 distinct vertices"),
        ({"footprint_m": [[10, 10], [20, 10], [30, 10]], "height_m": 5}, "not a simple polygon|no area"),
        ({"footprint_m": [[190, 10], [210, 10], [200, 20]], "height_m": 5}, "outside the scene"),
        # a needle 1e-6 m wide at (60, 15): its corner is about 2e-7 rad
        (
            {
                "footprint_m": [[10, 10], [20, 10], [20, 15 - 1e-6], [60, 15], [20, 15], [20, 20], [10, 20]],
                "height_m": 5,
            },
            "spike at vertex 3",
        ),
        ({"footprint_m": [[10, 10], [20, 10], [20, float("nan")]], "height_m": 5}, "NaN"),
        ({"footprint_m": DIAMOND, "height_m": 0}, "height_m must be in"),
        ({"footprint_m": DIAMOND, "height_m": 101}, "height_m must be in"),
        ({"footprint_m": DIAMOND, "height_m": "tall"}, "height_m must be a number"),
        ({"footprint_m": DIAMOND, "height_m": 5, "roof": "flat"}, "mapping with keys"),
        ({"footprint_m": DIAMOND, "height_m": 5, "material": 3}, "material must be"),
    ],
)
def test_bad_footprints_are_refused_with_one_line(building, message):
    with pytest.raises(UserError, match=message) as err:
        _scene(building)
    assert "buildings row 0" in str(err.value) and "\n" not in str(err.value)


def test_overlaps_are_refused_and_touching_walls_are_not():
    left = {"footprint_m": [[10, 10], [30, 10], [30, 30], [10, 30]], "height_m": 20, "material": "brick"}
    right = {"footprint_m": [[30, 15], [45, 15], [45, 25], [30, 25]], "height_m": 10}  # shares x = 30
    assert _scene(left, right).n_buildings == 2
    into = {"footprint_m": [[29, 15], [45, 15], [37, 40]], "height_m": 10}
    with pytest.raises(UserError, match="buildings row 0 overlaps buildings row 1"):
        _scene(left, into)
    with pytest.raises(UserError, match="plants row 0 overlaps buildings row 0"):
        _scene({"footprint_m": DIAMOND, "height_m": 30}, plants=[[40, 40, 45, 45, 5]])


def test_box_scenes_stay_box_scenes():
    box = [10.0, 20.0, 30.0, 50.0, 15.0]
    as_rows = Scene(buildings=[box], size_m=SIZE)
    as_polygon = Scene(
        buildings=[{"footprint_m": [[30, 50], [10, 50], [10, 20], [30, 20], [30, 50]], "height_m": 15.0}],
        size_m=SIZE,
    )
    assert as_rows.is_boxes and as_polygon.is_boxes
    assert as_rows.scene_id == as_polygon.scene_id
    np.testing.assert_array_equal(as_polygon.buildings, [box])
    # a material other than the default takes the scene off the box path
    with_material = Scene(
        buildings=[{"footprint_m": as_polygon.footprints[0], "height_m": 15.0, "material": "glass"}],
        size_m=SIZE,
    )
    assert not with_material.is_boxes and with_material.scene_id != as_rows.scene_id


def test_computations_for_boxes_refuse_polygon_scenes_clearly():
    s = _scene({"footprint_m": DIAMOND, "height_m": 30})
    with pytest.raises(
        UserError, match="the world model takes axis-aligned box buildings .* 1 polygon footprint"
    ):
        s.boxes("the world model")
    with pytest.raises(UserError, match="box buildings"):
        s.buildings  # noqa: B018


def test_a_moved_vertex_changes_the_scene_id():
    a = _scene({"footprint_m": DIAMOND, "height_m": 30})
    moved = [list(p) for p in DIAMOND]
    moved[0][1] += 1e-9
    assert a.scene_id != _scene({"footprint_m": moved, "height_m": 30}).scene_id
    assert a == _scene({"footprint_m": DIAMOND, "height_m": 30})


def test_yaml_and_parquet_round_trips(tmp_path):
    s = _scene(
        {"footprint_m": DIAMOND, "height_m": 30, "material": "glass"},
        {"footprint_m": ELL, "height_m": 12.5},
        [150.0, 10.0, 170.0, 30.0, 40.0],
        plants=[[160, 160, 170, 170, 8]],
    )
    path = tmp_path / "city.yaml"
    path.write_text(yaml.safe_dump(s.to_dict()))
    back = Scene.from_file(path)
    assert back == s and back.materials == ("glass", "", "")
    assert back.to_dict()["buildings"][2] == [150.0, 10.0, 170.0, 30.0, 40.0]  # a box stays a row
    write_scene(s, tmp_path / "scene.parquet", meta={})
    again = read_scene(tmp_path / "scene.parquet")
    assert again == s
    for p, q in zip(again.footprints, s.footprints, strict=True):
        np.testing.assert_array_equal(p, q)


def test_damage_lowers_polygon_buildings_and_keeps_their_footprints():
    s = _scene(
        {"footprint_m": DIAMOND, "height_m": 30, "material": "glass"}, {"footprint_m": ELL, "height_m": 12.5}
    )
    d = s.damaged(0.5, np.random.default_rng(0), keep_height_fraction=(0.5, 0.5))
    np.testing.assert_array_equal(d.tops_m, [15.0, 12.5])  # the tallest half (one building) halved
    assert d.materials == s.materials
    np.testing.assert_array_equal(d.footprints[0], s.footprints[0])
    gone = s.damaged(0.5, np.random.default_rng(0), keep_height_fraction=(0.0, 0.0))
    assert gone.n_buildings == 1 and gone.tops_m[0] == 12.5


def test_prism_mesh_is_closed_and_outward():
    """The Sionna backend's prism of a concave L: every edge shared by two faces (closed), every
    face's normal pointing out (the divergence theorem gives the volume: 1200 m^2 x 12.5 m)."""
    from ckmtool.channel.sionna_backend import prism_mesh

    vertices, faces = prism_mesh(np.asarray(ELL, float), 12.5)
    edges = {}
    for f in faces:
        for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
            edges[(a, b)] = edges.get((a, b), 0) + 1
    assert all(edges.get((b, a)) == 1 and n == 1 for (a, b), n in edges.items())  # each edge once each way
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    assert volume == pytest.approx(1200.0 * 12.5, rel=1e-12)
    assert len(faces) == 2 * 6 + 2 * 4  # 6 walls of 2 triangles, roof and floor of 4 each


def test_turned_city_keeps_each_building_inside_its_box():
    """Scene.turned: the same layout with rotated footprints, each centred in its box and inside it
    (so no two overlap), the rotation drawn per building; a polygon scene refuses it."""
    import shapely

    from ckmtool.scene import SceneParams

    boxes = Scene.random(SceneParams(n_buildings=30), np.random.default_rng(3))
    turned = boxes.turned(np.random.default_rng(4))
    assert turned.n_buildings == boxes.n_buildings and not turned.is_boxes
    for (x0, y0, x1, y1, h), ring, top in zip(boxes.buildings, turned.footprints, turned.tops_m, strict=True):
        poly = shapely.Polygon(ring)
        assert shapely.box(x0, y0, x1, y1).contains(poly) and top == h
        np.testing.assert_allclose(np.asarray(ring).mean(axis=0), [(x0 + x1) / 2, (y0 + y1) / 2], atol=1e-9)
    with pytest.raises(UserError, match="axis-aligned box buildings"):
        turned.turned(np.random.default_rng(0))
