"""``gen-data --backend sionna`` (project issue 14): the relabelling by hand, the stage's plumbing with
a stand-in tracer (runs without Sionna), and one real trace (skipped without ``make sionna``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ckmtool.artifacts import read_meta, read_table
from ckmtool.channel import sionna_backend
from ckmtool.datagen import with_traced_gain
from ckmtool.errors import UserError
from ckmtool.scene import Scene
from ckmtool.units import free_space_path_loss_db
from stages.cli import app

runner = CliRunner()
TINY = ["--profile", "small", "--no-damaged", "--n-uav-positions", "6", "--trajectory-steps", "3"]
CITY = "size_m: [1000, 1000, 750]\nseed: 3\nbuildings:\n  - [400, 400, 520, 470, 90]\n  - [650, 200, 700, 300, 40]\n"


def test_with_traced_gain_by_hand():
    df = pd.DataFrame(
        {
            "fspl_db": [100.0, 100.0, 100.0],
            "diffraction_db": [3.0, 3.0, 3.0],
            "vegetation_db": [2.0, 2.0, 2.0],
            "shadow_db": [1.5, 1.5, 1.5],
            "reflection_db": [0.5, 0.5, 0.5],
            "gain_db": [0.0, 0.0, 0.0],
        }
    )
    # traced -110 dB: excess 10 dB; no path (-inf): the cap 40 dB; -98 dB: 2 dB above free space
    out = with_traced_gain(df, np.array([-110.0, -np.inf, -98.0]), cap_db=40.0)
    np.testing.assert_allclose(out.diffraction_db, [10.0, 40.0, -2.0])
    np.testing.assert_allclose(out.gain_db, [-110.5, -140.5, -98.5])  # -(100 + excess + 2) + 1.5
    assert (out.reflection_db == 0).all() and (out.fspl_db == df.fspl_db).all()
    with pytest.raises(UserError, match="NaN"):
        with_traced_gain(df, np.array([-110.0, np.nan, -98.0]), cap_db=40.0)
    with pytest.raises(ValueError, match="shape"):
        with_traced_gain(df, np.array([-110.0]), cap_db=40.0)


def _fake_trace(calls):
    """A stand-in for Sionna RT: free space minus 7 dB (the 'traced excess'), no path for users above 200 m."""

    def trace(scene, uav, gu, *, frequency_hz, ground_itu_type, settings, cache_dir, progress):
        calls.append({"ground": ground_itu_type, "settings": settings, "cache_dir": cache_dir, "n": len(uav)})
        d = np.linalg.norm(uav - gu, axis=1)
        gain = -(free_space_path_loss_db(d, frequency_hz) + 7.0)
        gain[gu[:, 2] > 200.0] = -np.inf
        progress(len(np.unique(uav, axis=0)), len(np.unique(uav, axis=0)))
        return pd.DataFrame({"gain_db": gain, "mechanism": "none", "order": 1, "n_paths": 1})

    return trace


def test_backend_sionna_relabels_through_the_stage(tmp_path, params_file, monkeypatch):
    calls = []
    monkeypatch.setattr(sionna_backend, "require", lambda: None)
    monkeypatch.setattr(sionna_backend, "trace", _fake_trace(calls))
    out = tmp_path / "art"
    args = ["gen-data", "--params", str(params_file), "--out", str(out), *TINY, "--backend", "sionna"]
    r = runner.invoke(app, [*args, "--set", "gen_data.sionna_samples_per_src=1234"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    df, meta = read_table(out / "data" / "pathloss.parquet", schema="pathloss")
    cap = 40.0  # ChannelParams.max_diffraction_db
    expected_excess = np.where(df.gu_z_m > 200.0, cap, 7.0)
    np.testing.assert_allclose(df.diffraction_db, expected_excess, atol=1e-9)
    np.testing.assert_allclose(
        df.gain_db, -(df.fspl_db + expected_excess + df.vegetation_db) + df.shadow_db, atol=1e-9
    )
    assert (df.reflection_db == 0).all()
    (call,) = calls
    assert call["n"] == len(df) and call["ground"] == "medium_dry_ground"
    assert call["settings"].samples_per_src == 1234 and call["settings"].wall_material == "concrete"
    assert call["cache_dir"] == out / "cache" / "sionna"
    backend = meta["backend"]
    assert backend["name"] == "sionna-rt" and backend["samples_per_src"] == 1234
    assert meta["params"]["gen_data"]["backend"] == "sionna"
    # the embedded backend records itself, and labels differently
    r = runner.invoke(app, ["gen-data", "--params", str(params_file), "--out", str(tmp_path / "e"), *TINY])
    assert r.exit_code == 0, r.output
    assert read_meta(tmp_path / "e" / "data" / "pathloss.parquet")["backend"] == {"name": "embedded"}


def test_backend_sionna_without_sionna_is_one_line_and_no_output(tmp_path, params_file, monkeypatch):
    monkeypatch.setattr(sionna_backend, "available", lambda: False)
    out = tmp_path / "art"
    r = runner.invoke(
        app, ["gen-data", "--params", str(params_file), "--out", str(out), *TINY, "--backend", "sionna"]
    )
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "make sionna" in lines[0], r.output
    assert not (out / "data").exists()


def test_backend_sionna_real_trace_and_cache(tmp_path, params_file):
    pytest.importorskip("sionna.rt")
    if sionna_backend.find_libllvm() is None:
        pytest.skip("no libLLVM >= 17 (make sionna)")
    city = tmp_path / "city.yaml"
    city.write_text(CITY + "plants: []\n")
    args = [*TINY, "--users-per-batch", "3", "--scene", str(city), "--backend", "sionna"]
    args += ["--set", "gen_data.sionna_samples_per_src=20000"]
    a = tmp_path / "a"
    r = runner.invoke(
        app, ["gen-data", "--params", str(params_file), "--out", str(a), *args], catch_exceptions=False
    )
    assert r.exit_code == 0, r.output
    df, meta = read_table(a / "data" / "pathloss.parquet", schema="pathloss")
    assert len(df) == 6 * 3 and np.isfinite(df.gain_db).all() and meta["backend"]["name"] == "sionna-rt"
    # LoS links of Sionna (direct ray + ground ray + walls) are within a few dB of free space
    los = df[df.los]
    assert len(los) and (los.diffraction_db.abs() < 6.0).all()
    assert len(list((a / "cache" / "sionna").glob("sionna-*.parquet"))) == 1
    # a rerun reads the cache: identical labels although Sionna with diffraction is not reproducible
    r = runner.invoke(
        app, ["gen-data", "--params", str(params_file), "--out", str(a), *args], catch_exceptions=False
    )
    assert r.exit_code == 0, r.output
    again, _ = read_table(a / "data" / "pathloss.parquet", schema="pathloss")
    np.testing.assert_array_equal(again.gain_db, df.gain_db)


def test_eval_ckm_leaves_out_the_references_of_traced_labels(capsys):
    # the reference rows are floors of the world that labelled the data; Sionna labels have none
    from ckmtool.ckm.params import EvalCkmParams
    from ckmtool.pipeline.eval_ckm import _references

    params = EvalCkmParams()
    assert params.references  # the default asks for them
    meta = {"backend": {"name": "sionna-rt"}}
    assert _references(params, None, meta, None, None, seed=0) == {}
    assert "labelled by sionna-rt" in capsys.readouterr().err


def test_validate_world_through_the_cli_with_a_stand_in_tracer(tmp_path, params_file, monkeypatch):
    # the stage's plumbing without Sionna: pairs drawn, traced, compared, written with the materials
    calls = []
    monkeypatch.setattr(sionna_backend, "trace", _fake_trace(calls))
    monkeypatch.setattr(sionna_backend, "require", lambda: None)
    out = tmp_path / "art"
    sets = ["validate_world.n_cities=1", "validate_world.n_pairs=20", "validate_world.n_uavs=2"]
    args = ["validate-world", "--params", str(params_file), "--out", str(out)]
    r = runner.invoke(app, [*args, *(x for s in sets for x in ("--set", s))], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    table, meta = read_table(out / "validate_world" / "pairs.parquet", schema="world_validation")
    assert len(table) == 2 * 20 and set(table.world) == {"default", "options"}  # two worlds x 20 pairs
    assert (table.los.sum() // 2, (~table.los).sum() // 2) == (10, 10)  # nlos_fraction 0.5
    # users at 1.5 m (never above 200 m): the stand-in's gain is free space - 7 dB everywhere
    np.testing.assert_allclose(table.sionna_gain_db, -(table.fspl_db + 7.0), atol=1e-9)
    (call,) = calls
    assert call["settings"].wall_material == "concrete" and call["ground"] == "medium_dry_ground"
    assert meta["sionna"]["wall_material"] == "concrete"
    text = (out / "validate_world" / "summary.md").read_text()
    assert "NLoS: median" in text
    assert (table.sionna_order == 1).all()  # the stand-in's one interaction per path, split by order:
    assert "of 0-1 interactions: n, median d (median \\|d\\|) [dB] | 10, " in text
    assert "of 2+ interactions: n, median d (median \\|d\\|) [dB] | 0 | 0 |" in text
    # users the stand-in finds no path to: -inf gains, and the table still reads back
    high = ["--set", "validate_world.user_height_m=210", "--set", "validate_world.nlos_fraction=0"]
    high += ["--out", str(tmp_path / "high")]
    r = runner.invoke(
        app, [*args[:3], *high, *(x for s in sets for x in ("--set", s))], catch_exceptions=False
    )
    assert r.exit_code == 0, r.output
    table, _ = read_table(tmp_path / "high" / "validate_world" / "pairs.parquet", schema="world_validation")
    assert np.isneginf(table.sionna_gain_db).all()


def test_backend_sionna_traces_an_imported_sionna_scene_from_its_meshes(tmp_path, params_file, monkeypatch):
    """A scene file imported from a Sionna scene: the city is traced from the source's meshes (the
    SionnaSource of its import metadata), the damaged city (which the meshes cannot hold) from its
    prisms; ``gen_data.sionna_trace_source=false`` traces the prisms of both."""
    from ckmtool.pipeline import import_scene

    canyon = Path(__file__).parent / "data" / "sionna_simple_street_canyon" / "simple_street_canyon.xml"
    city = tmp_path / "canyon.parquet"
    _, report = import_scene.run(str(canyon), city)
    sources = []

    def trace(scene, uav, gu, *, source=None, **kwargs):
        sources.append(source)
        return pd.DataFrame(
            {"gain_db": np.full(len(uav), -100.0), "mechanism": "none", "order": 1, "n_paths": 1}
        )

    monkeypatch.setattr(sionna_backend, "require", lambda: None)
    monkeypatch.setattr(sionna_backend, "trace", trace)
    lx, ly, lz = Scene.from_file(city).size_m
    tiny = [a for a in TINY if a != "--no-damaged"] + ["--set", "gen_data.damaged_n_uav_positions=3"]
    args = ["gen-data", "--params", str(params_file), *tiny, "--scene", str(city), "--backend", "sionna"]
    args += ["--set", f"base.scenario.size_m=[{lx},{ly},{lz}]", "--set", "base.scenario.altitude_m=[100,200]"]
    args += ["--set", "base.scenario.user_height_m=[1.5,1.5]"]
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "a")], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    city_source, damaged_source = sources
    assert city_source.scene == str(canyon) and damaged_source is None
    assert city_source.offset_m == report.source_offset_m()
    meta = read_meta(tmp_path / "a" / "data" / "pathloss.parquet")
    assert meta["backend"]["traced_source"]["scene"] == str(canyon)
    sources.clear()
    off = ["--set", "gen_data.sionna_trace_source=false", "--out", str(tmp_path / "b")]
    r = runner.invoke(app, [*args, *off], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert sources == [None, None]
