"""Helpers of the polygon-scene tests."""

from ckmtool.scene import Scene


def boxes_as_polygons(scene: Scene, material: str = "concrete") -> Scene:
    """``scene``'s boxes as footprint polygons of ``material`` (which takes them off the box path:
    the polygon code computes what the box code does, so the two can be compared)."""
    recs = [
        {"footprint_m": [[x0, y0], [x1, y0], [x1, y1], [x0, y1]], "height_m": h, "material": material}
        for x0, y0, x1, y1, h in scene.buildings
    ]
    polys = Scene(buildings=recs, plants=scene.plants, size_m=scene.size_m, seed=scene.seed)
    assert not polys.is_boxes
    return polys
