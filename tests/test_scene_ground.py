"""A scene's own ground material: stored with the scene, and used by the world's ground ray."""

import numpy as np
import pytest

from ckmtool.channel import ChannelParams, World
from ckmtool.errors import UserError
from ckmtool.scene import Scene, read_scene, write_scene

BOX = [[100.0, 100.0, 140.0, 160.0, 30.0]]


def test_ground_material_round_trips_and_names_the_scene(tmp_path):
    plain = Scene(buildings=BOX, seed=3)
    concrete = Scene(buildings=BOX, seed=3, ground_material="concrete")
    assert plain.ground_material == "" and concrete.ground_material == "concrete"
    assert plain.scene_id != concrete.scene_id  # another radio environment
    assert Scene.from_dict(plain.to_dict()).scene_id == plain.scene_id  # no key without a ground
    assert "ground_material" not in plain.to_dict()
    assert Scene.from_dict(concrete.to_dict()).ground_material == "concrete"
    path = write_scene(concrete, tmp_path / "scene.parquet", meta={})
    back = read_scene(path)
    assert back.ground_material == "concrete" and back == concrete
    damaged = concrete.damaged(0.5, np.random.default_rng(0))
    assert damaged.ground_material == "concrete"
    with pytest.raises(UserError, match="ground_material must be a material name"):
        Scene(buildings=BOX, ground_material=7)


def test_the_world_uses_the_scenes_ground():
    """The scene's ground gives the same terms as the default scene with ChannelParams set to that
    material; on a LoS pair over the ground the two grounds differ (concrete vs medium dry ground)."""
    concrete = Scene(buildings=BOX, ground_material="concrete")
    plain = Scene(buildings=BOX)
    coefficients = (5.24, 0.0, 0.0462, 0.7822)  # ITU-R P.2040-3 Table 3, concrete, 1-100 GHz
    uav, gu = np.array([[500.0, 500.0, 300.0]]), np.array([[800.0, 500.0, 1.5]])
    own = World(concrete).without_shadowing().terms(uav, gu)
    by_params = (
        World(plain, params=ChannelParams(ground_material=coefficients)).without_shadowing().terms(uav, gu)
    )
    default = World(plain).without_shadowing().terms(uav, gu)
    assert bool(own.los[0])
    np.testing.assert_array_equal(own.gain_db, by_params.gain_db)
    assert abs(float(own.gain_db[0] - default.gain_db[0])) > 0.01
    with pytest.raises(UserError, match="unknown ITU-R P.2040 material"):
        World(Scene(buildings=BOX, ground_material="lava"))
