"""train-ckm, eval-ckm and figures through the CLI on a tiny data set."""

from __future__ import annotations

import json
import shutil

import pandas as pd
import pytest
from cli_args import ok as _ok
from typer.testing import CliRunner

from ckmtool.artifacts import read_meta, read_table
from ckmtool.ckm.model import Ckm
from stages.cli import app

runner = CliRunner()
TINY_DATA = ["--n-uav-positions", "120", "--trajectory-steps", "20", "--users-per-batch", "10"]
TINY_CKM = ["--epochs", "2", "--batch-size", "256"]


def _err(args, match):
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert lines[-1].startswith("error:") and match in lines[-1], r.output
    return r


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """gen-data -> train-ckm robust + plain -> eval-ckm -> figures, small profile, tiny sizes."""
    from pathlib import Path

    root = tmp_path_factory.mktemp("pipe")
    params = root / "params.yaml"
    shutil.copy(Path(__file__).resolve().parents[1] / "params.yaml", params)
    out = root / "art"
    common = ["--params", str(params), "--profile", "small", "--out", str(out)]
    _ok(["gen-data", *common, *TINY_DATA])
    _ok(["train-ckm", *common, "--kind", "robust", "--cep", "5", *TINY_CKM])
    _ok(["train-ckm", *common, "--kind", "plain", *TINY_CKM])
    for kind in ("robust", "plain"):  # eval_ckm.replicate_seeds of the small profile: [1]
        _ok(["train-ckm", *common, "--kind", kind, "--train-seed", "1", *TINY_CKM])
    _ok(["eval-ckm", *common, "--ceps", "0,5,10"])
    _ok(["figures", "--out", str(out)])
    return out, common


def test_ckm_folders_and_logs(pipeline):
    out, _ = pipeline
    for name, kind in (("robust-cep5", "robust"), ("plain", "plain")):
        ckm = Ckm.load(out / "ckm" / name)
        assert ckm.kind == kind
        log, meta = read_table(out / "ckm" / name / "log.parquet", schema="ckm_log")
        assert len(log) == 2 and meta["stage"] == "train-ckm"
        metrics = json.loads((out / "ckm" / name / "metrics.json").read_text())
        assert metrics["test"]["rmse_clean_db"] > 0
    assert not (out / ".checkpoints" / "ckm-plain").exists()  # removed after a finished run


def test_cep_sweep_table(pipeline):
    out, _ = pipeline
    sweep, meta = read_table(out / "ckm_eval" / "cep_sweep.parquet", schema="cep_sweep")
    refs = {"ref-geometry", "ref-kriging", "ref-kriging-posterior"}  # the world-model floors
    assert set(sweep.method) == {"robust", "plain", "knn", "ann", "gp", "los-fit", "los-preset"} | refs
    assert set(sweep.method[sweep.reference]) == refs
    assert sorted(sweep.cep_m.unique()) == [0.0, 5.0, 10.0]
    at0 = sweep[sweep.cep_m == 0].set_index("method").rmse_db
    assert at0["ref-kriging-posterior"] == at0["ref-kriging"]  # no error: the posterior is the point
    assert meta["params"]["eval_ckm"]["reference_draws"] == 8  # small profile
    assert (sweep.rmse_db >= sweep.mae_db).all()  # RMSE >= MAE always
    assert sweep.decision_accuracy.between(0, 1).all()
    assert meta["params"]["eval_ckm"]["ceps_m"] == [0.0, 5.0, 10.0]
    pred, _ = read_table(out / "ckm_eval" / "predictions.parquet", schema="ckm_predictions")
    # at CEP 0 the reported position is the true one
    assert (pred[pred.cep_m == 0].position_error_m == 0).all()
    assert (pred[pred.cep_m == 10].position_error_m > 0).mean() > 0.9


def test_figures_written(pipeline):
    out, _ = pipeline
    for stem in ("ckm_rmse_vs_cep", "fig7_ckm_predictions"):
        for ext in ("png", "svg"):
            assert (out / "figures" / f"{stem}.{ext}").stat().st_size > 1000


def test_incremental_update_reports_before_and_after(pipeline, tmp_path):
    out, common = pipeline
    _ok(
        [
            "train-ckm",
            *common,
            "--kind",
            "robust",
            *TINY_CKM,
            "--init-from",
            str(out / "ckm" / "robust-cep5"),
            "--data",
            str(out / "data" / "pathloss_damaged.parquet"),
            "--name",
            "updated",
        ]
    )
    m = json.loads((out / "ckm" / "updated" / "metrics.json").read_text())
    assert {"new_scene_before", "new_scene_after", "old_scene_after", "old_scene_before"} <= set(m)
    # train_ckm.replay_fraction 1: as many old-city training rows as new ones (the old city has more)
    new_train = json.loads((out / "ckm" / "updated" / "ckm.json").read_text())["training"]
    assert m["replayed_rows"] > 0 and new_train["source"]["train_seed"] == 0
    assert len(Ckm.load(out / "ckm" / "updated").scene_ids) == 2
    meta = read_meta(out / "ckm" / "updated" / "log.parquet")
    assert {"pathloss_damaged.parquet", "model.pt", "pathloss.parquet"} <= set(meta["inputs"])


def test_bad_input(pipeline, tmp_path):
    out, common = pipeline
    _err(["train-ckm", *common, "--cep", "-1"], "cep_m must be >= 0")
    _err(["train-ckm", *common, "--kind", "fancy"], "kind must be one of")
    _err(["eval-ckm", *common, "--methods", "robust,magic"], "unknown method")
    _err(["eval-ckm", *common, "--references", "ref-geometry,ref-magic"], "eval_ckm.references")
    _err(["eval-ckm", *common, "--ceps", "0,-5"], "ceps_m")
    _err(["train-ckm", *common, "--data", str(tmp_path / "missing.parquet")], "not found")


def test_ckm_from_another_data_set_is_refused(pipeline, tmp_path):
    out, common = pipeline
    other = tmp_path / "other"
    shutil.copytree(out / "ckm", other / "ckm")
    params = common[1]
    _ok(
        ["gen-data", "--params", params, "--profile", "small", "--out", str(other), "--seed", "9", *TINY_DATA]
    )
    eval_ckm = ["eval-ckm", "--params", params, "--profile", "small", "--out", str(other)]
    data = other / "data" / "pathloss.parquet"
    _err(eval_ckm, f"{data} was generated with base.seed 9 (another city), but this run has base.seed 0")
    _err([*eval_ckm, "--seed", "9"], "not on")  # the data's seed: the maps of seed 0's city are refused
    _err(  # train-ckm too, naming both seeds and the flags
        ["train-ckm", "--params", params, "--profile", "small", "--out", str(other), "--train-seed", "9"],
        "run it with --seed 9 (a training seed is --train-seed), or generate the data again with --seed 0",
    )


def test_references_need_the_recorded_world(pipeline, tmp_path):
    import pyarrow.parquet as pq

    out, common = pipeline
    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(out / "data" / "scene.parquet", data / "scene.parquet")
    table = pq.read_table(out / "data" / "pathloss.parquet")
    meta = json.loads(table.schema.metadata[b"ckmtool"])
    del meta["params"]  # a data set whose provenance does not say which world made it
    pq.write_table(
        table.replace_schema_metadata({b"ckmtool": json.dumps(meta).encode()}), data / "pathloss.parquet"
    )
    args = ["eval-ckm", "--params", common[1], "--profile", "small", "--out", str(tmp_path / "art")]
    args += ["--data", str(data / "pathloss.parquet"), "--methods", "los-fit", "--ceps", "0"]
    _err(args, "--references '' leaves them out")
    _ok([*args, "--references", ""])
    sweep, _ = read_table(tmp_path / "art" / "ckm_eval" / "cep_sweep.parquet", schema="cep_sweep")
    assert list(sweep.method) == ["los-fit"] and not sweep.reference.any()


def test_corrupt_ckm_is_refused(pipeline, tmp_path):
    out, common = pipeline
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    (bad / "ckm" / "plain" / "ckm.json").write_text("{not json")
    _err(["eval-ckm", "--params", common[1], "--profile", "small", "--out", str(bad)], "ckm.json")


def test_ckm_log_keeps_the_train_rmse_column(pipeline):
    out, _ = pipeline
    log, _ = read_table(out / "ckm" / "plain" / "log.parquet", schema="ckm_log")
    from ckmtool.schemas import LOG_COLUMNS

    assert tuple(log.columns) == LOG_COLUMNS  # train_rmse_db was dropped before the schemas came from it
    assert (log.train_rmse_db > 0).all()


def test_set_option_changes_an_output_and_flags_win(pipeline, tmp_path):
    _, common = pipeline
    params = common[1]
    other = tmp_path / "set"
    base = ["gen-data", "--params", params, "--profile", "small", "--out", str(other), *TINY_DATA]
    _ok([*base[:-2], "--set", "gen_data.users_per_batch=4", "--set", "base.seed=3"])
    df, meta = read_table(other / "data" / "pathloss.parquet", schema="pathloss")
    assert len(df) == 120 * 4 and meta["params"]["base"]["seed"] == 3
    _ok([*base, "--set", "gen_data.users_per_batch=4"])  # the flag (10) wins over --set
    assert len(read_table(other / "data" / "pathloss.parquet", schema="pathloss")[0]) == 120 * 10


def test_set_option_bad_keys(pipeline):
    _, common = pipeline
    _err(["gen-data", *common, "--set", "gen_data.nope=1"], "unknown key")
    _err(["gen-data", *common, "--set", "train_ckm.model.epochs=1"], "unknown key")  # not this stage's
    _err(["gen-data", *common, "--set", "gen_data.users_per_batch"], "SECTION.KEY=VALUE")
    _err(["gen-data", *common, "--set", "gen_data.users_per_batch=many"], "expected an integer")


def test_set_help_lists_the_stage_keys():
    r = runner.invoke(app, ["eval-ckm", "--help-keys"], env={"COLUMNS": "400"})
    assert r.exit_code == 0
    assert "eval_ckm.ceps_m" in r.output and "base.radio.frequency_hz" in r.output
    assert "train_policy." not in r.output


def test_los_baselines_use_the_simulated_frequency(pipeline, tmp_path):
    """eval-ckm scores the LoS models at base.radio.frequency_hz (they used to fall back to 2 GHz)."""
    import dataclasses

    from ckmtool.config import read_params_file, resolve
    from ckmtool.pipeline import eval_ckm

    out, common = pipeline
    base, params = resolve(read_params_file(common[1]), "eval_ckm", profile="small")
    params = dataclasses.replace(params, methods=("los-preset", "los-fit"), ceps_m=(0.0,))
    sweeps = {}
    for frequency_hz in (base.radio.frequency_hz, 2.0 * base.radio.frequency_hz):
        root = tmp_path / f"f{frequency_hz:g}"
        shutil.copytree(out / "data", root / "data")
        radio = dataclasses.replace(base.radio, frequency_hz=frequency_hz)
        written = eval_ckm.run(dataclasses.replace(base, radio=radio), params, root)
        sweeps[frequency_hz] = read_table(written["cep_sweep"], schema="cep_sweep")[0].set_index("method")
    low, high = sweeps.values()
    # free-space loss grows by 20 log10(2) = 6.02 dB: the preset's predictions move by that much
    assert high.loc["los-preset", "bias_db"] == pytest.approx(
        low.loc["los-preset", "bias_db"] - 6.0206, abs=1e-3
    )
    assert high.loc["los-fit", "rmse_db"] != low.loc["los-fit", "rmse_db"]


def test_field_arch_trains_evaluates_and_updates_through_the_cli(pipeline, tmp_path):
    """--set train_ckm.model.arch=field: recorded in ckm.json, loaded by eval-ckm, updated on the damaged city."""
    out, common = pipeline
    art = tmp_path / "art"
    shutil.copytree(out / "data", art / "data")
    here = [*common[:-1], str(art)]
    field = ["--set", "train_ckm.model.arch=field", *TINY_CKM]
    _ok(["train-ckm", *here, "--kind", "robust", "--name", "field-r", *field])
    _ok(["train-ckm", *here, "--kind", "plain", "--name", "field-p", *field])
    ckm = Ckm.load(art / "ckm" / "field-r")
    meta = json.loads((art / "ckm" / "field-r" / "ckm.json").read_text())
    assert (ckm.arch, meta["arch"], meta["training"]["config"]["arch"]) == ("field", "field", "field")
    assert ckm.frequency_hz == 2e9
    # the robust map's exact-position part: its time in the timings beside the learned part's epochs
    times = json.loads((art / "timings" / "train-ckm-field-r.json").read_text())
    assert times["exact_part_s"] > 0 and times["exact_choice_s"] > 0
    epochs = sum(e["seconds"] for e in times["epochs"])
    assert times["seconds"] == pytest.approx(epochs + times["exact_part_s"] + times["exact_choice_s"])
    assert "exact_part_s" not in json.loads((art / "timings" / "train-ckm-field-p.json").read_text())
    sets = ["--set", "eval_ckm.robust_ckm=ckm/field-r", "--set", "eval_ckm.plain_ckm=ckm/field-p"]
    sets += ["--set", "eval_ckm.replicate_seeds=[]"]
    _ok(["eval-ckm", *here, "--ceps", "0,5", "--methods", "robust,plain", *sets])
    sweep, _ = read_table(art / "ckm_eval" / "cep_sweep.parquet", schema="cep_sweep")
    maps = sweep[~sweep.reference]  # the world-model reference floors come with every sweep
    assert set(maps.method) == {"robust", "plain"} and (maps.rmse_db > 0).all()
    damaged = ["--data", str(art / "data" / "pathloss_damaged.parquet"), "--name", "field-u"]
    _ok(
        [
            "train-ckm",
            *here,
            "--kind",
            "robust",
            *field,
            "--init-from",
            str(art / "ckm" / "field-r"),
            *damaged,
        ]
    )
    assert Ckm.load(art / "ckm" / "field-u").arch == "field"
    # a paper-architecture update from a field CKM is refused with one line
    _err(
        [
            "train-ckm",
            *here,
            "--kind",
            "robust",
            *TINY_CKM,
            "--set",
            "train_ckm.model.arch=paper",
            "--init-from",
            str(art / "ckm" / "field-r"),
            *damaged,
        ],
        "init_from is a field CKM",
    )


def test_replay_needs_the_old_city_and_can_be_off(pipeline, tmp_path):
    out, common = pipeline
    update = [
        "train-ckm",
        *common,
        "--kind",
        "robust",
        *TINY_CKM,
        "--init-from",
        str(out / "ckm" / "robust-cep5"),
    ]
    # the old city's own table as the new data: nothing to replay from
    _err([*update, "--name", "same"], "replay needs the old city's table")
    damaged = ["--data", str(out / "data" / "pathloss_damaged.parquet")]
    _ok([*update, *damaged, "--name", "no-replay", "--set", "train_ckm.replay_fraction=0"])
    assert "replayed_rows" not in json.loads((out / "ckm" / "no-replay" / "metrics.json").read_text())
    _err([*update, *damaged, "--set", "train_ckm.replay_fraction=-1"], "replay_fraction")


def test_seed_table_pairs_the_training_seeds(pipeline):
    out, _ = pipeline
    seeds, meta = read_table(out / "ckm_eval" / "seeds.parquet", schema="ckm_seeds")
    sweep, sweep_meta = read_table(out / "ckm_eval" / "cep_sweep.parquet", schema="cep_sweep")
    assert meta["run_id"] == sweep_meta["run_id"]
    assert set(seeds.method) == {"robust", "plain", "robust-plain"} and set(seeds.cep_m) == {0.0, 5.0, 10.0}
    assert (seeds.n_seeds == 2).all() and (seeds.seeds == "0,1").all()
    assert not sweep.method.str.contains("seed").any()  # the replicate maps stay out of the sweep
    t = seeds.set_index(["method", "cep_m"])
    for cep in (0.0, 5.0, 10.0):
        # a mean of per-seed differences is the difference of the means
        diff = t.loc[("robust", cep), "rmse_db"] - t.loc[("plain", cep), "rmse_db"]
        assert t.loc[("robust-plain", cep), "rmse_db"] == pytest.approx(diff, abs=1e-9)
    assert (seeds.seed_low <= seeds.rmse_db).all() and (seeds.rmse_db <= seeds.seed_high).all()
    assert (seeds.users_low <= seeds.users_high).all()
    m = json.loads((out / "ckm_eval" / "metrics.json").read_text())
    assert m["seeds"]["robust-plain@cep5"]["n_seeds"] == 2


def test_replicate_maps_are_checked(pipeline, tmp_path):
    out, common = pipeline
    art = tmp_path / "art"
    shutil.copytree(out / "data", art / "data")
    shutil.copytree(out / "ckm", art / "ckm")
    args = [
        "eval-ckm",
        *common[:-1],
        str(art),
        "--ceps",
        "0,5",
        "--methods",
        "robust,plain",
        "--references",
        "",
    ]
    shutil.rmtree(art / "ckm" / "plain-seed1")
    options = " ".join([*common[:-1], str(art)])  # the hint repeats --params, --profile and --out
    _err(
        args,
        f"needs ckm/plain-seed1: run `ckmtool train-ckm {options} --kind plain --train-seed 1 --name plain-seed1`",
    )
    shutil.copytree(art / "ckm" / "plain", art / "ckm" / "plain-seed1")  # seed 0 under a seed-1 name
    _err(args, "is not ckm/plain retrained with train_ckm.seed 1")
    _ok([*args, "--set", "eval_ckm.replicate_seeds=[]"])  # one seed: intervals over test users only
    seeds, _ = read_table(art / "ckm_eval" / "seeds.parquet", schema="ckm_seeds")
    assert (seeds.n_seeds == 1).all() and (seeds.seed_low == seeds.seed_high).all()


def test_sionna_judged_links_score_every_method_against_both_labels(pipeline, tmp_path, monkeypatch):
    """eval_ckm.sionna_positions: the test links of that many UAV positions, traced (a stand-in
    tracer: free space - 7 dB) and scored against both labels on the same links and noise draws;
    without it a former table goes."""
    import numpy as np

    from ckmtool.channel import sionna_backend

    out, common = pipeline
    here = tmp_path / "art"
    shutil.copytree(out, here)
    calls = []

    def trace(scene, uav, gu, *, frequency_hz, ground_itu_type, settings, cache_dir, progress, source=None):
        calls.append({"positions": len(np.unique(uav, axis=0)), "ground": ground_itu_type, "source": source})
        fspl = 20 * np.log10(4 * np.pi * np.linalg.norm(uav - gu, axis=1) * frequency_hz / 299_792_458.0)
        return pd.DataFrame({"gain_db": -(fspl + 7.0), "mechanism": "none", "order": 1, "n_paths": 1})

    monkeypatch.setattr(sionna_backend, "require", lambda: None)
    monkeypatch.setattr(sionna_backend, "trace", trace)
    args = ["eval-ckm", *common[:4], "--out", str(here), "--ceps", "0,5"]
    _ok([*args, "--set", "eval_ckm.sionna_positions=3"])
    (call,) = calls
    assert call == {"positions": 3, "ground": "medium_dry_ground", "source": None}
    judged, _ = read_table(here / "ckm_eval" / "cep_sweep_sionna.parquet", schema="cep_sweep_sionna")
    sweep, _ = read_table(here / "ckm_eval" / "cep_sweep.parquet", schema="cep_sweep")
    emb, sio = (judged[judged.labels == k].set_index(["method", "cep_m"]) for k in ("embedded", "sionna"))
    assert set(emb.index) == set(sio.index) == set(zip(sweep.method, sweep.cep_m, strict=True))
    assert (emb.n == sio.n).all() and 0 < emb.n.iloc[0] < sweep.n.iloc[0]  # the same links, a subset
    assert not np.allclose(emb.rmse_db, sio.rmse_db)  # other labels, other errors
    metrics = json.loads((here / "ckm_eval" / "metrics.json").read_text())
    assert set(metrics["sionna"]) >= {"robust@embedded", "robust@sionna"}
    _ok(args)  # without sionna_positions: the former table goes
    assert not (here / "ckm_eval" / "cep_sweep_sionna.parquet").exists()
