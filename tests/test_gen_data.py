"""The gen-data stage through the CLI (typer's CliRunner, in-process)."""

import os
import stat

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ckmtool.artifacts import read_meta, read_table
from ckmtool.scene import read_scene
from stages.cli import app

runner = CliRunner()
TINY = ["--profile", "small", "--n-uav-positions", "60", "--trajectory-steps", "20", "--users-per-batch", "4"]


def _run(args):
    return runner.invoke(app, args, catch_exceptions=False)


def test_help_lists_every_option_with_units():
    r = _run(["gen-data", "--help"])
    assert r.exit_code == 0
    for opt in ("--n-uav-positions", "--seed", "--scene", "--profile", "--out", "--params", "[count]"):
        assert opt in r.output
    top = _run(["--help"])
    assert "gen-data" in top.output


def test_round_trip_small_profile(tmp_path, params_file):
    out = tmp_path / "art"
    r = _run(["gen-data", "--params", str(params_file), "--out", str(out), "--no-damaged", *TINY])
    assert r.exit_code == 0, r.output
    df, meta = read_table(out / "data" / "pathloss.parquet", schema="pathloss")
    assert len(df) == 60 * 4
    assert df["gu_id"].nunique() == 3 * 4  # 3 trajectories x 4 users
    assert meta["stage"] == "gen-data" and meta["params"]["gen_data"]["n_uav_positions"] == 60
    scene = read_scene(out / "data" / "scene.parquet")
    assert (df["scene_id"] == scene.scene_id).all()
    # the flights obey the volume and the kinematic limits
    assert df["uav_z_m"].between(250, 750).all() and df["uav_x_m"].between(0, 1000).all()
    one = df[(df.trajectory_id == 0) & (df.gu_id == df.gu_id.min())].sort_values("t_s")
    step = np.linalg.norm(np.diff(one[["uav_x_m", "uav_y_m", "uav_z_m"]].to_numpy(), axis=0), axis=1)
    assert step.max() <= 50.0 + 1e-9
    # gain = -(fspl + diffraction + vegetation) + shadow + reflection (ground and wall rays, on by default)
    assert (df.reflection_db >= 0).all() and (df.reflection_db > 0).any()
    np.testing.assert_allclose(
        df.gain_db,
        -(df.fspl_db + df.diffraction_db + df.vegetation_db) + df.shadow_db + df.reflection_db,
        atol=1e-6,
    )
    assert not scene.inside_building(df[["gu_x_m", "gu_y_m", "gu_z_m"]].to_numpy()).any()


def test_same_seed_gives_identical_files(tmp_path, params_file):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for out, seed in ((a, "1"), (b, "1"), (c, "2")):
        assert (
            _run(
                ["gen-data", "--params", str(params_file), "--out", str(out), "--seed", seed, *TINY]
            ).exit_code
            == 0
        )
    for name in ("pathloss.parquet", "scene.parquet", "pathloss_damaged.parquet"):
        assert (a / "data" / name).read_bytes() == (b / "data" / name).read_bytes()
    assert (a / "data" / "pathloss.parquet").read_bytes() != (c / "data" / "pathloss.parquet").read_bytes()


def test_damaged_data_set(tmp_path, params_file):
    out = tmp_path / "art"
    assert (
        _run(["gen-data", "--params", str(params_file), "--out", str(out), "--damaged", *TINY]).exit_code == 0
    )
    s0 = read_scene(out / "data" / "scene.parquet")
    s1 = read_scene(out / "data" / "scene_damaged.parquet")
    assert s1.buildings[:, 4].max() < s0.buildings[:, 4].max()
    d0, _ = read_table(out / "data" / "pathloss.parquet", schema="pathloss")
    d1, _ = read_table(out / "data" / "pathloss_damaged.parquet", schema="pathloss")
    assert set(d0.gu_id).isdisjoint(d1.gu_id) and (d1.scene_id == s1.scene_id).all()


def test_user_scene_file(tmp_path, params_file):
    p = tmp_path / "city.yaml"
    p.write_text(
        "size_m: [1000, 1000, 750]\nseed: 5\nbuildings:\n  - [400, 400, 600, 600, 200]\nplants: []\n"
    )
    out = tmp_path / "art"
    r = _run(["gen-data", "--params", str(params_file), "--out", str(out), "--scene", str(p), *TINY])
    assert r.exit_code == 0, r.output
    scene = read_scene(out / "data" / "scene.parquet")
    assert len(scene.buildings) == 1 and scene.seed == 5
    import hashlib

    inputs = read_meta(out / "data" / "pathloss.parquet")["inputs"]
    assert inputs == {"city.yaml": hashlib.sha256(p.read_bytes()).hexdigest()}


@pytest.mark.parametrize(
    "extra, text, match",
    [
        (["--n-uav-positions", "0"], None, "n_uav_positions must be > 0"),
        (["--users-per-batch", "-3"], None, "users_per_batch must be > 0"),
        ([], "base: {scenario: {altitude_m: [700, 300]}}\n", "H_min must be < H_max"),
        ([], "gen_data: {n_uav_positons: 10}\n", "unknown key"),
        ([], "gen_data: {n_uav_positions: ten}\n", "expected an integer"),
        (["--profile", "nope"], None, "unknown profile"),
        (["--backend", "wireless-insite"], None, "gen_data.backend must be one of"),
    ],
)
def test_bad_input_one_line_nonzero_no_output(tmp_path, params_file, extra, text, match):
    if text is not None:
        params_file.write_text(text)
    out = tmp_path / "art"
    args = ["gen-data", "--params", str(params_file), "--out", str(out), *extra]
    r = runner.invoke(app, args)
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and match in lines[0], r.output
    assert not (out / "data" / "pathloss.parquet").exists()


HEAD = "size_m: [1000, 1000, 750]\nseed: 0\n"
"""The keys every scene file must give."""


@pytest.mark.parametrize(
    "scene_text, match",
    [
        (HEAD + "buildings:\n  - [10, 10, 5, 20, 30]\n", "malformed"),
        (HEAD + "buildings:\n  - [900, 10, 1200, 20, 30]\n", "outside the scene"),
        (HEAD + "buildings:\n  - [1, 2, 3]\n", "shape"),
        ("seed: 0\nsize_m: [500, 500, 750]\n", "has size_m [500.0, 500.0, 750.0]"),
    ],
)
def test_bad_scene_file(tmp_path, params_file, scene_text, match):
    p = tmp_path / "city.yaml"
    p.write_text(scene_text)
    r = runner.invoke(
        app,
        ["gen-data", "--params", str(params_file), "--out", str(tmp_path / "o"), "--scene", str(p), *TINY],
    )
    assert r.exit_code == 2 and "error:" in r.output and match in r.output, r.output


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_unwritable_output(tmp_path, params_file):  # pragma: no cover - CI runs as root
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    r = runner.invoke(app, ["gen-data", "--params", str(params_file), "--out", str(ro), *TINY])
    assert r.exit_code == 2 and "not writable" in r.output


def test_output_path_that_is_a_file(tmp_path, params_file):
    blocker = tmp_path / "art"
    blocker.write_text("I am a file")
    r = runner.invoke(app, ["gen-data", "--params", str(params_file), "--out", str(blocker), *TINY])
    assert r.exit_code == 2 and "not writable" in r.output


def test_rows_are_unique_pairs(tmp_path, params_file):
    out = tmp_path / "art"
    _run(["gen-data", "--params", str(params_file), "--out", str(out), "--no-damaged", *TINY])
    df = pd.read_parquet(out / "data" / "pathloss.parquet")
    assert not df.duplicated(["trajectory_id", "t_s", "gu_id"]).any()


def test_world_constants_from_params_reach_the_simulation(tmp_path, params_file):
    """base.channel_model is the world's ChannelParams: doubling sigma_LoS doubles the LoS shadowing,
    and the value is recorded in the table's provenance."""
    tables = {}
    for sigma in (4.0, 8.0):
        out = tmp_path / f"s{sigma:g}"
        args = ["gen-data", "--params", str(params_file), "--out", str(out), "--no-damaged", *TINY]
        r = _run([*args, "--set", f"base.channel_model.sigma_los_db={sigma}"])
        assert r.exit_code == 0, r.output
        tables[sigma] = read_table(out / "data" / "pathloss.parquet", schema="pathloss")
    (a, meta_a), (b, meta_b) = tables[4.0], tables[8.0]
    assert meta_a["params"]["base"]["channel_model"]["sigma_los_db"] == 4.0
    assert meta_b["params"]["base"]["channel_model"]["sigma_los_db"] == 8.0
    los = a.los.to_numpy()
    assert los.any()
    np.testing.assert_allclose(b.shadow_db[los], 2.0 * a.shadow_db[los], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(b.shadow_db[~los], a.shadow_db[~los])  # sigma_NLoS unchanged (if any)


def test_a_campaign_too_large_for_memory_is_refused_before_any_work(tmp_path, params_file):
    out = tmp_path / "new"
    r = runner.invoke(
        app,
        ["gen-data", "--params", str(params_file), "--out", str(out), "--n-uav-positions", "1000000000000"],
    )
    assert r.exit_code == 2
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: gen_data:") and "n_uav_positions" in lines[0]
    assert not out.exists()  # the folder the stage created is removed again: no half-made output


def test_memory_check_by_hand():
    from ckmtool.pipeline.gen_data import BYTES_PER_ROW, check_memory

    check_memory(1000, available_bytes=1000 * BYTES_PER_ROW * 2)  # fits (0.5 of the memory)
    with pytest.raises(ValueError, match="GiB"):
        check_memory(1000, available_bytes=1000 * BYTES_PER_ROW)  # over 0.8 of the memory


def test_ctrl_c_prints_one_line_and_exits_130(tmp_path, params_file, monkeypatch):
    from ckmtool.pipeline import gen_data

    def interrupted(*args, **kwargs):
        from ckmtool.pipeline.support import ensure_writable

        ensure_writable(tmp_path / "new" / "data")  # the stage had started its output folder
        raise KeyboardInterrupt

    monkeypatch.setattr(gen_data, "run", interrupted)
    out = tmp_path / "new"
    r = runner.invoke(app, ["gen-data", "--params", str(params_file), "--out", str(out), *TINY])
    assert r.exit_code == 130
    assert r.output.strip() == "interrupted; rerun the same command to resume"
    assert not out.exists()


def test_threads_below_one_are_one_error_line(tmp_path, params_file):
    for threads in ("0", "-1"):
        r = runner.invoke(
            app, ["evaluate", "--params", str(params_file), "--out", str(tmp_path), "--threads", threads]
        )
        assert r.exit_code == 2
        lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
        assert lines == [f"error: --threads must be an integer >= 1, got {threads}"], r.output
