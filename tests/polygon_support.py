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


def random_pairs(rng, n: int, *, street: str = "half"):
    """``(uav [n, 3], gu [n, 3])`` over 1 km²: UAVs at 60-250 m; users at 0-250 m with the first half
    at 1.5 m (``street="half"``), or all at 1.5 m (``street="all"``)."""
    import numpy as np

    uav = np.c_[rng.uniform(0, 1000, (n, 2)), rng.uniform(60, 250, n)]
    if street == "all":
        return uav, np.c_[rng.uniform(0, 1000, (n, 2)), np.full(n, 1.5)]
    gu = np.c_[rng.uniform(0, 1000, (n, 2)), rng.uniform(0, 250, n)]
    gu[: n // 2, 2] = 1.5
    return uav, gu


def sky_and_street(scene: Scene, n: int, rng, n_users: int | None = None):
    """``(uav [n, 3], gu [n_users, 3])``: UAVs over ``scene`` at 250-750 m (the mission's altitudes)
    and users outside its buildings at street level (1.5 m; ``n_users`` default ``n``)."""
    import numpy as np

    lx, ly, _ = scene.size_m
    uav = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(250, 750, n)])
    return uav, scene.sample_ground_users(n if n_users is None else n_users, rng, height_m=(1.5, 1.5))


def turned_city(n: int, seed: int = 0) -> Scene:
    """A random city of ``n`` buildings on 1 km² (``Scene.random``, sides scaled to keep about 10 %
    built) with every box turned by a random angle about its centre (:meth:`Scene.turned`)."""
    import math

    import numpy as np

    from ckmtool.scene import SceneParams

    scale = math.sqrt(60.0 / n)
    params = SceneParams(n_buildings=n, building_side_m=(20.0 * scale, 60.0 * scale), keep_clear_m=50.0)
    return Scene.random(params, np.random.default_rng(seed)).turned(np.random.default_rng(seed + 1))


def block_city(seed: int = 0, blocks: int = 11) -> Scene:
    """A dense city of adjoining buildings on 800 m x 800 m: ``blocks`` x ``blocks`` city blocks of
    36 m between 14-m streets, each block two buildings side by side (heights 8-45 m), the whole
    grid turned by 20 degrees about the centre (polygons). A street-level user's horizon hides
    most of it, as in an imported city centre."""
    import numpy as np

    rng = np.random.default_rng(seed)
    th = np.radians(20.0)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    pitch, side, size = 50.0, 36.0, 800.0
    x00 = 0.5 * (size - blocks * pitch + (pitch - side))
    recs = []
    for i in range(blocks):
        for j in range(blocks):
            x0, y0 = x00 + i * pitch, x00 + j * pitch
            cut = x0 + rng.uniform(12.0, 24.0)
            for a, b in ((x0, cut), (cut, x0 + side)):
                ring = np.array([[a, y0], [b, y0], [b, y0 + side], [a, y0 + side]])
                recs.append(
                    {
                        "footprint_m": ((ring - size / 2) @ rot.T + size / 2).tolist(),
                        "height_m": rng.uniform(8, 45),
                    }
                )
    return Scene(buildings=recs, size_m=(size, size, 500.0), seed=seed)
