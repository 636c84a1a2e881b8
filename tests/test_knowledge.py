"""Tests of ckmtool.knowledge: the one gain-predictor protocol, the factory, the rules, the CKM loader."""

from __future__ import annotations

import inspect
import json
import math

import numpy as np
import pandas as pd
import pytest
import torch

from ckmtool.artifacts import ArtifactError, file_sha256
from ckmtool.baselines import make_baseline
from ckmtool.ckm.evaluation import cep_sweep
from ckmtool.ckm.model import Ckm, CkmArchitecture
from ckmtool.ckm.uncertainty import gain_interval
from ckmtool.config import Radio
from ckmtool.env import make_config
from ckmtool.knowledge import (
    DEFAULT_CONTEXT,
    KNOWLEDGE,
    CkmMedian,
    CkmPoint,
    GainPredictor,
    Oracle,
    QueryContext,
    load_ckm,
    make_predictor,
    noise_flag,
    predictor_names,
    required_ckm_kind,
)
from ckmtool.scene import Scene
from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS

SCENE = Scene(size_m=(1000.0, 1000.0, 750.0))
RADIO = Radio()
LOS_NAMES = ("los", "los-preset", "los-urban", "los-fit")
pytestmark = pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")  # tiny ANN fits


def _frame(n=400, seed=0) -> pd.DataFrame:
    """Pathloss-like rows: free space at 2 GHz plus a 10 dB excess for low UAVs."""
    rng = np.random.default_rng(seed)
    uav = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(250, 750, n)])
    gu = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(0, 50, n)])
    d = np.linalg.norm(uav - gu, axis=1)
    gain = -(20 * np.log10(4 * math.pi * d * 2e9 / 299_792_458.0)) - 10.0 * (uav[:, 2] < 400)
    cols = dict(zip(UAV_COLUMNS + GU_COLUMNS, np.hstack([uav, gu]).T, strict=True))
    return pd.DataFrame({**cols, "gain_db": gain})


def _tiny_ckm(kind="robust", **kw) -> Ckm:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        return Ckm(CkmArchitecture(width=8, n_blocks=1, scene_dim=4), kind=kind, label_mean_db=-90.0, **kw)


class RecordingCkm:
    """The CKM API: a constant gain; records the noise flag a Ckm would use."""

    def __init__(self, kind):
        self.kind, self.flags = kind, []

    def predict_gain_db(self, uav_m, gu_m, *, ctx=DEFAULT_CONTEXT):
        self.flags.append(noise_flag(self.kind, ctx.noisy))
        return np.full(len(np.atleast_2d(gu_m)), -80.0)


# ------------------------------------------------------------------------------------- rules
def test_rules_kind_and_flag():
    assert [required_ckm_kind(k) for k in KNOWLEDGE] == [None, None, "plain", "robust", "robust"]
    assert required_ckm_kind("robust") == "robust" and required_ckm_kind("plain") == "plain"
    assert required_ckm_kind("knn") is None
    assert noise_flag("robust", True) == 1.0
    assert noise_flag("robust", False) == noise_flag("plain", True) == noise_flag("plain", False) == 0.0
    assert QueryContext(cep_m=5.0).noisy and not QueryContext(cep_m=0.0).noisy


def test_the_records_are_the_knowledge_variants():
    """KNOWLEDGE (a literal, read by --help from the source) names the built-in records in order;
    each record carries the rules the env, evaluate and the figures read."""
    from ckmtool.knowledge import CKM, LOS, ORACLE, OS, PEC, VARIANTS, damaged_city_pair
    from ckmtool.runs import ORACLE as BARE_REFERENCE_KNOWLEDGE

    assert KNOWLEDGE == tuple(VARIANTS) == tuple(v.name for v in (ORACLE, LOS, CKM, PEC, OS))
    assert [v.ckm_kind for v in VARIANTS.values()] == [None, None, "plain", "robust", "robust"]
    assert [v.power for v in VARIANTS.values()] == ["action", "action", "action", "schedule", "action"]
    assert damaged_city_pair() == (PEC, OS) and (PEC.online_update, OS.online_update) == (True, False)
    assert [v.noise_flag(True) for v in VARIANTS.values()] == [None, None, 0.0, 1.0, 1.0]
    assert OS.noise_flag(False) == 0.0
    assert BARE_REFERENCE_KNOWLEDGE == ORACLE.name
    assert {n: v.style for n, v in VARIANTS.items()} == {
        "pec": dict(color="tab:green", marker="o", label="PEC-PPO (robust CKM)"),
        "ckm": dict(color="tab:blue", marker="s", label="CKM-PPO (plain CKM)"),
        "os": dict(color="tab:orange", marker="^", label="OS-PPO (robust CKM, no online update)"),
        "los": dict(color="tab:red", marker="D", label="LoS-PPO (LoS probability)"),
        "oracle": dict(color="black", marker="*", label="oracle (true channel)"),
    }
    with pytest.raises(TypeError):
        VARIANTS["toy"] = ORACLE  # type: ignore[index]  (read-only: register_knowledge adds one)


def test_each_record_builds_its_predictor():
    ckms = {"robust": _tiny_ckm("robust"), "plain": _tiny_ckm("plain")}
    built = {
        n: make_predictor(
            n, radio=RADIO, scene=SCENE, ckm=ckms.get(required_ckm_kind(n)), cep_m=5.0, uncertainty_k=4
        )
        for n in KNOWLEDGE
    }
    assert {n: (type(p).__name__, p.name) for n, p in built.items()} == {
        "oracle": ("Oracle", "oracle"),
        "los": ("LosProbabilityModel", "los"),
        "ckm": ("CkmPoint", "ckm"),
        "pec": ("CkmMedian", "pec"),
        "os": ("CkmPoint", "os"),
    }
    assert built["ckm"].ckm is ckms["plain"] and built["os"].ckm is ckms["robust"]
    assert built["pec"].ckm is ckms["robust"] and (built["pec"].k, built["pec"].cep_m) == (4, 5.0)
    assert built["los"].frequency_hz == RADIO.frequency_hz


def test_help_reads_the_built_in_names():
    from ckmtool.pipeline.params_doc import choices

    assert choices("train_policy.knowledge") == KNOWLEDGE


# ------------------------------------------------------------------------------------- one signature
def _all_predictors():
    ckms = {"robust": _tiny_ckm("robust"), "plain": _tiny_ckm("plain")}
    train = _frame()
    built = [
        make_predictor(
            n, radio=RADIO, scene=SCENE, ckm=ckms.get(required_ckm_kind(n)), cep_m=5.0, train_df=train
        )
        for n in predictor_names()
    ]
    ckm = ckms["robust"]
    return [*built, ckm, Oracle(), CkmPoint(ckm, SCENE), CkmMedian(ckm, SCENE, 5.0, "paper", 4)]


def test_every_predictor_has_the_one_signature():
    want = inspect.signature(GainPredictor.predict_gain_db)
    for p in _all_predictors():
        assert isinstance(p, GainPredictor), p
        assert inspect.signature(type(p).predict_gain_db) == want, type(p).__name__


def test_every_factory_name_predicts_one_float_per_row():
    uav, gu = _frame(20, seed=1)[UAV_COLUMNS].to_numpy(), _frame(20, seed=2)[GU_COLUMNS].to_numpy()
    truth = np.linspace(-100.0, -60.0, 20)
    ctx = QueryContext(scene=SCENE, cep_m=5.0, rng=np.random.default_rng(0), truth_db=truth)
    for p in _all_predictors():
        out = np.asarray(p.predict_gain_db(uav, gu, ctx=ctx))
        assert out.shape == (20,) and out.dtype == np.float64 and np.all(np.isfinite(out)), p
    np.testing.assert_array_equal(Oracle().predict_gain_db(uav, gu, ctx=ctx), truth)


def test_missing_context_is_a_clear_error():
    with pytest.raises(ValueError, match="truth_db"):
        Oracle().predict_gain_db(np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="rng"):
        CkmMedian(_tiny_ckm(), SCENE, 5.0, "paper", 4).predict_gain_db(np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="scene"):
        _tiny_ckm().predict_gain_db(np.zeros(3), np.ones(3))


# ------------------------------------------------------------------------------------- radio
def test_radio_is_required():
    with pytest.raises(TypeError, match="radio"):
        make_predictor("los", scene=SCENE)  # type: ignore[call-arg]
    with pytest.raises(ValueError, match="Radio"):
        make_predictor("los", radio=2e9, scene=SCENE)


@pytest.mark.parametrize("name", LOS_NAMES)
def test_frequency_reaches_the_los_baselines(name):
    """Changing base.radio.frequency_hz changes the LoS baselines built by the factory (the 2 GHz bug)."""
    train, test = _frame(), _frame(50, seed=3)
    uav, gu = test[UAV_COLUMNS].to_numpy(), test[GU_COLUMNS].to_numpy()
    preds = {}
    for f in (2e9, 5e9):
        p = make_predictor(name, radio=Radio(frequency_hz=f), scene=SCENE, train_df=train)
        assert p.frequency_hz == f
        preds[f] = p.predict_gain_db(uav, gu)
    assert not np.allclose(preds[2e9], preds[5e9])
    if name != "los-fit":  # a preset: only the free-space term moves, by 20 log10(5 / 2) dB
        np.testing.assert_allclose(preds[2e9] - preds[5e9], 20 * math.log10(2.5), rtol=0, atol=1e-9)


def test_factory_reproduces_the_eval_ckm_baselines():
    """With the default radio (2 GHz) the factory builds exactly what eval-ckm built by hand."""
    train, test = _frame(), _frame(50, seed=3)
    uav, gu = test[UAV_COLUMNS].to_numpy(), test[GU_COLUMNS].to_numpy()
    xs = (
        train[UAV_COLUMNS].to_numpy(float),
        train[GU_COLUMNS].to_numpy(float),
        train["gain_db"].to_numpy(float),
    )
    by_hand = {
        "knn": make_baseline("knn", n_neighbors=7, size_m=SCENE.size_m),
        "ann": make_baseline("ann", hidden_layer_sizes=(16,), size_m=SCENE.size_m),
        "los-fit": make_baseline("los-fit"),
        "los-preset": make_baseline("los-preset", preset="suburban"),
    }
    for name, model in by_hand.items():
        built = make_predictor(
            name,
            radio=RADIO,
            scene=SCENE,
            train_df=train,
            knn_neighbors=7,
            ann_hidden=[16],
            los_preset="suburban",
        )
        assert built.name == name
        np.testing.assert_array_equal(built.predict_gain_db(uav, gu), model.fit(*xs).predict_gain_db(uav, gu))


def test_fitted_baselines_need_data_and_names_are_checked():
    for name in ("knn", "ann", "los-fit"):
        with pytest.raises(ValueError, match="train_df"):
            make_predictor(name, radio=RADIO, scene=SCENE)
    assert make_predictor("los-preset", radio=RADIO, scene=SCENE).name == "los-preset"
    with pytest.raises(ValueError, match="unknown predictor 'magic'"):
        make_predictor("magic", radio=RADIO, scene=SCENE)


# ------------------------------------------------------------------------------------- CKM predictors
def test_ckm_point_flag_follows_the_rule():
    uav, gu = np.zeros((3, 3)), np.ones((3, 3))
    for kind, name in (("robust", "os"), ("plain", "ckm"), ("robust", "robust"), ("plain", "plain")):
        fake = RecordingCkm(kind)
        p = make_predictor(name, radio=RADIO, scene=SCENE, ckm=fake)
        assert isinstance(p, CkmPoint) and p.name == name and p.scene is SCENE
        p.predict_gain_db(uav, gu, ctx=QueryContext(cep_m=0.0))
        p.predict_gain_db(uav, gu, ctx=QueryContext(cep_m=5.0))
        assert fake.flags == ([0.0, 1.0] if kind == "robust" else [0.0, 0.0])


def test_ckm_point_queries_its_own_city():
    ckm = _tiny_ckm()
    other = Scene(size_m=(1000.0, 1000.0, 750.0), seed=9)
    p = make_predictor("os", radio=RADIO, scene=other, belief_scene=SCENE, ckm=ckm)
    uav, gu = np.full((4, 3), 300.0), np.full((4, 3), 10.0)
    ctx = QueryContext(scene=other, cep_m=5.0)
    np.testing.assert_array_equal(
        p.predict_gain_db(uav, gu, ctx=ctx),
        ckm.predict_gain_db(uav, gu, ctx=QueryContext(scene=SCENE, cep_m=5.0)),
    )


def test_pec_is_the_median_of_gain_interval():
    ckm = _tiny_ckm()
    p = make_predictor("pec", radio=RADIO, scene=SCENE, ckm=ckm, cep_m=5.0, uncertainty_k=8)
    assert isinstance(p, CkmMedian) and p.k == 8
    assert make_predictor("pec", radio=RADIO, scene=SCENE, ckm=ckm, cep_m=0.0).k == 1  # CEP 0: one sample
    uav, gu = np.full((5, 3), 300.0), np.linspace(0, 500, 15).reshape(5, 3)
    out = p.predict_gain_db(uav, gu, ctx=QueryContext(cep_m=5.0, rng=np.random.default_rng(4)))
    ref = gain_interval(ckm, uav, gu, SCENE, cep_m=5.0, convention="paper", k=8, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(out, ref["median_db"])


def test_cep_sweep_takes_any_predictor_and_a_bare_ckm():
    ckm = _tiny_ckm()
    test = _frame(60, seed=5)
    kw = dict(ceps_m=[0.0, 5.0], convention="paper", size_m=SCENE.size_m)
    a, _ = cep_sweep({"robust": CkmPoint(ckm, SCENE)}, test, rng=np.random.default_rng(0), **kw)
    b, _ = cep_sweep({"robust": ckm}, test, rng=np.random.default_rng(0), scene=SCENE, **kw)
    pd.testing.assert_frame_equal(a, b)
    c, _ = cep_sweep(
        {"robust": make_predictor("robust", radio=RADIO, scene=SCENE, ckm=ckm)},
        test,
        rng=np.random.default_rng(0),
        **kw,
    )
    pd.testing.assert_frame_equal(a, c)


# ------------------------------------------------------------------------------------- loading
def test_load_ckm_checks_kind_scene_and_data(tmp_path):
    data = tmp_path / "pathloss.parquet"
    data.write_bytes(b"rows")
    _tiny_ckm(
        "robust",
        scene_ids=[SCENE.scene_id],
        scene_sizes_m=[SCENE.size_m],
        training={"source": {"data_sha256": file_sha256(data)}},
    ).save(tmp_path / "m")
    ckm = load_ckm(tmp_path / "m", kind="robust", scene=SCENE, data_path=data)
    assert ckm.kind == "robust"
    with pytest.raises(ArtifactError, match="knowledge 'ckm' needs a plain CKM, got kind='robust'"):
        load_ckm(tmp_path / "m", kind="plain", purpose="knowledge 'ckm'")
    with pytest.raises(ArtifactError, match="needs a CKM: not a ckmtool CKM.*run `ckmtool train-ckm`"):
        load_ckm(tmp_path / "missing")
    other = Scene(size_m=(1000.0, 1000.0, 750.0), seed=9)
    with pytest.raises(ArtifactError, match=f"not on {other.scene_id}; retrain"):
        load_ckm(tmp_path / "m", scene=other)
    assert load_ckm(tmp_path / "m", scene=other, require_trained=False).kind == "robust"  # fits: generalises
    data.write_bytes(b"other rows")
    with pytest.raises(ArtifactError, match="another data set"):
        load_ckm(tmp_path / "m", data_path=data)
    meta = json.loads((tmp_path / "m" / "ckm.json").read_text())
    assert meta["kind"] == "robust"


def test_make_config_builds_its_knowledge_with_the_factory(tmp_path):
    _tiny_ckm("plain").save(tmp_path / "p")
    cfg = make_config("ckm", ckm_path=tmp_path / "p", scene=SCENE)
    assert isinstance(cfg.predictor, CkmPoint) and cfg.predictor.ckm is cfg.ckm and cfg.ckm.kind == "plain"
    assert isinstance(make_config("oracle", scene=SCENE).predictor, Oracle)
    los = make_config("los", scene=SCENE, radio=Radio(frequency_hz=3.5e9)).predictor
    assert los.name == "los" and los.frequency_hz == 3.5e9
    with pytest.raises(ArtifactError, match="needs a robust CKM"):
        make_config("pec", ckm_path=tmp_path / "p", scene=SCENE)
