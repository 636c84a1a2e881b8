import numpy as np
import pytest

from ckmtool.scene import DEFAULT_SIZE_M, Scene, SceneParams


def test_one_default_size():
    """Scene, random city, scene file and mission cuboid share one default extent (the paper's)."""
    from ckmtool.config import Scenario

    assert DEFAULT_SIZE_M == (1000.0, 1000.0, 750.0)
    assert Scene().size_m == SceneParams().size_m == Scenario().size_m == DEFAULT_SIZE_M
    assert Scene.from_dict({"size_m": list(DEFAULT_SIZE_M), "seed": 0}).size_m == DEFAULT_SIZE_M


def test_scene_file_must_give_size_and_seed():
    """A file with only ``buildings:`` is refused instead of silently taking size and seed."""
    with pytest.raises(ValueError, match="needs the key.s. size_m, seed"):
        Scene.from_dict({"buildings": [[10, 10, 20, 20, 30]]})
    with pytest.raises(ValueError, match="needs the key.s. seed"):
        Scene.from_dict({"size_m": [1000, 1000, 750]})


def test_empty_scene_is_valid_free_space():
    s = Scene()
    assert s.buildings.shape == (0, 5) and s.plants.shape == (0, 5)
    assert not s.inside_building(np.array([[10.0, 10.0, 0.0]])).any()


def test_random_scene_respects_paper_limits(rng):
    s = Scene.random(SceneParams(), rng)
    b = s.buildings
    assert 0 < len(b) <= 60
    assert (b[:, 4] < 250).all() and (b[:, 4] >= 10).all()
    assert (b[:, 0] >= 0).all() and (b[:, 2] <= 1000).all()
    # no two buildings overlap
    for i in range(len(b)):
        for j in range(i + 1, len(b)):
            sep = b[i, 2] <= b[j, 0] or b[j, 2] <= b[i, 0] or b[i, 3] <= b[j, 1] or b[j, 3] <= b[i, 1]
            assert sep
    # built-up fraction near ITU-R P.1410 suburban alpha = 0.1 (footprints 20-60 m: mean area 1600 m^2)
    alpha = np.sum((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])) / 1e6
    assert 0.05 < alpha < 0.15


def test_random_scene_is_seeded():
    a = Scene.random(SceneParams(), np.random.default_rng(3))
    b = Scene.random(SceneParams(), np.random.default_rng(3))
    c = Scene.random(SceneParams(), np.random.default_rng(4))
    assert a == b and a.scene_id == b.scene_id
    assert a != c


def test_ground_users_never_inside_a_building(rng):
    s = Scene(buildings=[[0, 0, 900, 900, 200.0]])  # one huge block: most draws land inside it
    gu = s.sample_ground_users(200, rng, height_m=(0.0, 250.0))
    assert gu.shape == (200, 3)
    assert not s.inside_building(gu).any()
    inside_footprint = (gu[:, 0] <= 900) & (gu[:, 1] <= 900)
    assert (gu[inside_footprint, 2] > 200).all()


def test_street_level_users(rng):
    s = Scene.random(SceneParams(), rng)
    gu = s.sample_ground_users(50, rng, height_m=(1.5, 1.5))
    np.testing.assert_allclose(gu[:, 2], 1.5)


def test_damaged_lowers_the_tallest_buildings(rng):
    s = Scene.random(SceneParams(), rng)
    d = s.damaged(0.3, np.random.default_rng(1))
    assert d.seed == s.seed and d.scene_id != s.scene_id
    n = round(0.3 * len(s.buildings))
    order = np.argsort(-s.buildings[:, 4], kind="stable")
    tallest, rest = s.buildings[order[:n]], s.buildings[order[n:]]
    kept = {tuple(row[:4]): row[4] for row in d.buildings}
    for row in rest:  # untouched
        assert kept[tuple(row[:4])] == row[4]
    for row in tallest:  # removed, or at most 30 % of its height left
        assert tuple(row[:4]) not in kept or kept[tuple(row[:4])] <= 0.3 * row[4]
    assert s.damaged(0.0, rng) is s


@pytest.mark.parametrize(
    "rows, match",
    [
        ([[10, 10, 5, 20, 30]], "malformed"),
        ([[10, 10, 20, 20, -1]], "malformed"),
        ([[900, 10, 1100, 20, 30]], "outside the scene"),
        ([[10, 10, 20, 20]], "shape"),
        ([[10, np.nan, 20, 20, 30]], "NaN"),
    ],
)
def test_bad_boxes_are_rejected(rows, match):
    with pytest.raises(ValueError, match=match):
        Scene(buildings=rows)


def test_yaml_round_trip(tmp_path, rng):
    import yaml

    s = Scene.random(SceneParams(n_buildings=5, n_plants=3), rng)
    p = tmp_path / "scene.yaml"
    p.write_text(yaml.safe_dump(s.to_dict()))
    assert Scene.from_file(p) == s


def test_scene_file_errors(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("size_m: [1000, 1000, 750]\nseed: 0\nbuildings: [[1, 2, 3]]\n")
    with pytest.raises(ValueError, match="shape"):
        Scene.from_file(p)
    p.write_text("towers: []\n")
    with pytest.raises(ValueError, match="unknown key"):
        Scene.from_file(p)
    with pytest.raises(FileNotFoundError):
        Scene.from_file(tmp_path / "missing.yaml")
