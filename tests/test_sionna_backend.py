"""The optional Sionna RT backend (project issue 14). Skipped without Sionna (``make sionna``),
except the parts that must work without it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ckmtool.channel import KNIFE_EDGE, World, sionna_backend
from ckmtool.scene import Scene


def test_module_imports_without_sionna_and_finds_llvm_override(monkeypatch):
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/some/libLLVM.so")
    assert sionna_backend.find_libllvm() == "/some/libLLVM.so"
    with pytest.raises(Exception, match="thickness_m"):
        sionna_backend.SionnaSettings(thickness_m=0)


def test_small_trace_against_the_world(tmp_path):
    pytest.importorskip("sionna.rt")
    if sionna_backend.find_libllvm() is None:
        pytest.skip("no libLLVM >= 17 (make sionna)")
    # three buildings, one UAV, 20 users: far-off LoS users, users behind a building, users by a wall
    scene = Scene(
        buildings=[
            [400.0, 400.0, 460.0, 460.0, 60.0],
            [600.0, 300.0, 640.0, 380.0, 30.0],
            [200.0, 600.0, 240.0, 700.0, 45.0],
        ],
        size_m=(1000.0, 1000.0, 750.0),
        seed=0,
    )
    rng = np.random.default_rng(0)
    gu = scene.sample_ground_users(20, rng, height_m=(1.5, 1.5))
    uav = np.repeat([[100.0, 100.0, 300.0]], len(gu), axis=0)
    settings = sionna_backend.SionnaSettings(samples_per_src=200_000)
    df = sionna_backend.trace(scene, uav, gu, frequency_hz=2e9, settings=settings, cache_dir=tmp_path)
    assert len(df) == 20 and set(df.mechanism) <= set(sionna_backend.MECHANISMS)
    world = World(scene, 2e9, replace(KNIFE_EDGE, shadowing=False, vegetation=False, ground_reflection=True))
    world = world.terms(uav, gu)
    los = world.los & (world.diffraction_db == 0) & (df.mechanism == "los").to_numpy()
    assert los.sum() >= 5
    # LoS + ground ray: the two-ray power sum with the half-space Fresnel coefficient; Sionna adds
    # wall rays and lit-region diffraction (both >= 0 in power), so it may only be a little higher
    d = world.gain_db[los] - df.gain_db.to_numpy()[los]
    assert np.all(d <= 0.1) and np.median(d) > -1.0
    again = sionna_backend.trace(scene, uav, gu, frequency_hz=2e9, settings=settings, cache_dir=tmp_path)
    np.testing.assert_array_equal(again.gain_db, df.gain_db)  # from the cache
    assert len(list(tmp_path.glob("sionna-*.parquet"))) == 1


def test_polygon_prisms_trace_like_the_turned_boxes():
    """The same three buildings and pairs turned by 30 degrees about the scene's centre, the
    buildings as polygon prisms: Sionna RT's gains match the boxes' (its traces are invariant under
    a rotation; the tolerance covers its ray sampling). The LoS pairs' mechanism is the same."""
    pytest.importorskip("sionna.rt")
    if sionna_backend.find_libllvm() is None:
        pytest.skip("no libLLVM >= 17 (make sionna)")
    boxes = [
        [400.0, 400.0, 460.0, 460.0, 60.0],
        [600.0, 300.0, 640.0, 380.0, 30.0],
        [200.0, 600.0, 240.0, 700.0, 45.0],
    ]
    scene = Scene(buildings=boxes, size_m=(1000.0, 1000.0, 750.0), seed=0)
    th = np.radians(30.0)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    turn = lambda p: (np.asarray(p, float)[..., :2] - 500.0) @ rot.T + 500.0  # noqa: E731
    polys = [
        {"footprint_m": turn([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), "height_m": h}
        for x0, y0, x1, y1, h in boxes
    ]
    turned = Scene(buildings=polys, size_m=(1000.0, 1000.0, 750.0), seed=0)
    assert not turned.is_boxes
    rng = np.random.default_rng(0)
    gu = scene.sample_ground_users(12, rng, height_m=(1.5, 1.5))
    uav = np.repeat([[300.0, 250.0, 300.0]], len(gu), axis=0)
    settings = sionna_backend.SionnaSettings(samples_per_src=200_000)
    a = sionna_backend.trace(scene, uav, gu, frequency_hz=2e9, settings=settings)
    b = sionna_backend.trace(
        turned, np.c_[turn(uav), uav[:, 2]], np.c_[turn(gu), gu[:, 2]], frequency_hz=2e9, settings=settings
    )
    finite = np.isfinite(a.gain_db.to_numpy()) & np.isfinite(b.gain_db.to_numpy())
    assert finite.sum() >= 10
    d = np.abs(a.gain_db.to_numpy() - b.gain_db.to_numpy())[finite]
    assert np.median(d) < 0.5 and d.max() < 3.0
    np.testing.assert_array_equal(a.mechanism == "los", b.mechanism == "los")


def test_imported_scene_traced_from_its_own_meshes(tmp_path):
    """simple_street_canyon imported (its buildings are boxes, so the import approximates nothing)
    and traced twice: from the source's own meshes (pairs shifted into its frame) and from the
    scene's prisms. The two agree to Sionna's sampling noise."""
    pytest.importorskip("sionna.rt")
    if sionna_backend.find_libllvm() is None:
        pytest.skip("no libLLVM >= 17 (make sionna)")
    from pathlib import Path

    from ckmtool.pipeline.import_scene import run as import_run
    from ckmtool.pipeline.support import sionna_source

    xml = Path(__file__).parent / "data" / "sionna_simple_street_canyon" / "simple_street_canyon.xml"
    written, report = import_run(str(xml), tmp_path / "canyon.parquet", size_z_m=200.0)
    scene = Scene.from_file(written["scene"])
    source = sionna_source(written["scene"])
    assert source is not None and source.offset_m == report.source_offset_m()
    rng = np.random.default_rng(1)
    gu = scene.sample_ground_users(10, rng, height_m=(1.5, 1.5))
    uav = np.repeat([[60.0, 37.0, 80.0]], len(gu), axis=0)
    settings = sionna_backend.SionnaSettings(samples_per_src=200_000)
    own = sionna_backend.trace(scene, uav, gu, frequency_hz=2e9, settings=settings, source=source)
    prisms = sionna_backend.trace(scene, uav, gu, frequency_hz=2e9, settings=settings)
    a, b = own.gain_db.to_numpy(), prisms.gain_db.to_numpy()
    finite = np.isfinite(a) & np.isfinite(b)
    assert finite.sum() >= 8
    assert np.median(np.abs(a - b)[finite]) < 1.0


def _split_box_scene(folder):
    """A Sionna scene XML of one 20 x 20 x 20 m building stored as the shipped city scenes store
    theirs: a wall mesh (concrete) and a roof mesh (metal) that share only vertex positions."""
    from plyfile import PlyData, PlyElement

    ring = np.array([[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]])
    vertices, faces = sionna_backend.prism_mesh(ring, 20.0)
    k = len(ring)
    parts = {"house-itu_concrete": faces[: 2 * k], "house-itu_metal": faces[2 * k : 2 * k + k - 2]}
    (folder / "meshes").mkdir()
    shapes = []
    for name, f in parts.items():
        used, local = np.unique(f, return_inverse=True)
        v = np.array([tuple(p) for p in vertices[used]], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
        tri = np.array([(list(t),) for t in local.reshape(-1, 3)], dtype=[("vertex_indices", "i4", (3,))])
        PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(tri, "face")]).write(
            str(folder / "meshes" / f"{name}.ply")
        )
        mat = name.rsplit("-itu_", 1)[1]
        shapes.append(
            f'<shape type="ply" id="mesh-{name}"><string name="filename" value="meshes/{name}.ply"/>'
            f'<ref id="{mat}" name="bsdf"/></shape>'
        )
    mats = "".join(
        f'<bsdf type="itu-radio-material" id="{m}"><string name="type" value="{m}"/>'
        '<float name="thickness" value="0.1"/></bsdf>'
        for m in ("concrete", "metal")
    )
    xml = folder / "house.xml"
    xml.write_text(f'<scene version="2.1.0">{mats}{"".join(shapes)}</scene>')
    return xml


def test_a_building_of_two_meshes_is_welded_so_that_its_roof_edges_diffract(tmp_path):
    """Users behind a building of a wall mesh and a roof mesh: traced as the XML gives it, Sionna
    finds no path to any of them (no wedge where the two meshes meet); welded (the default) it finds
    the roof-edge diffraction, as for the same building as one closed prism. A user in front of it
    (LoS, with the ground and wall rays) gets the same gain from the source (its 0.1 m layers made
    the backend's half-space layers) as from the prism."""
    pytest.importorskip("sionna.rt")
    if sionna_backend.find_libllvm() is None:
        pytest.skip("no libLLVM >= 17 (make sionna)")
    xml = _split_box_scene(tmp_path)
    source = sionna_backend.SionnaSource(scene=str(xml), offset_m=(-50.0, -50.0, 0.0))
    # the same building in the scene's frame (the source frame shifted by offset_m)
    scene = Scene(buildings=[[40.0, 40.0, 60.0, 60.0, 20.0]], size_m=(100.0, 100.0, 200.0), seed=0)
    gu = np.array([[x, 51.0, 1.5] for x in (62.0, 65.0, 70.0, 80.0, 20.0)])
    uav = np.repeat([[-30.0, 53.0, 60.0]], len(gu), axis=0)
    settings = sionna_backend.SionnaSettings(samples_per_src=200_000)
    welded = sionna_backend.trace(scene, uav, gu, frequency_hz=3.5e9, settings=settings, source=source)
    split = sionna_backend.trace(
        scene, uav, gu, frequency_hz=3.5e9, settings=replace(settings, weld_buildings=False), source=source
    )
    prism = sionna_backend.trace(scene, uav, gu, frequency_hz=3.5e9, settings=settings)
    behind = np.arange(len(gu)) < 4
    assert np.isneginf(split.gain_db[behind]).all() and split.mechanism[~behind].eq("los").all()
    assert np.isfinite(welded.gain_db).all() and (welded.mechanism[behind] == "roof_diffraction").all()
    # the welded wedge has the wall mesh's material, the prism the default wall material (both
    # concrete): the same wedge
    np.testing.assert_allclose(welded.gain_db, prism.gain_db, atol=0.5)
