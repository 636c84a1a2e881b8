"""Tests of the channel knowledge map: features, network, save/load, training, uncertainty.

All data are synthetic with a known answer (free-space loss plus a sharp 20 dB step at x = 500 m),
so nothing here depends on the world channel model. Models are tiny (width 32-64) to keep the
module well under a minute on two cores.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest
import torch
from scipy.special import ndtr

from ckmtool.ckm import (
    Ckm,
    CkmArchitecture,
    CkmTrainConfig,
    build_features,
    check_frame,
    encoding_overflow,
    gain_interval,
    scene_encoding,
    split_by_user,
    train_ckm,
)
from ckmtool.knowledge import QueryContext
from ckmtool.positioning import error_sigma_m, report_positions
from ckmtool.scene import Scene
from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS
from ckmtool.units import free_space_path_loss_db

torch.set_num_threads(1)

STEP_DB = 20.0
STEP_X_M = 500.0
STEP_RANGE_M = (450.0, 550.0)  # GU x range: every user is within reach of the step at CEP 10
SMALL = dict(architecture=CkmArchitecture(width=32, n_blocks=1), batch_size=64, patience=50)
ARCH64 = CkmArchitecture(width=64, n_blocks=2)


def noisy_ctx(scene) -> QueryContext:
    """Query context of reported (CEP 5 m) positions in ``scene``: a robust map gets flag 1."""
    return QueryContext(scene=scene, cep_m=5.0)


def empty_scene(seed: int = 0) -> Scene:
    return Scene(size_m=(1000.0, 1000.0, 750.0), seed=seed)


def true_gain_db(uav: np.ndarray, gu: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(uav - gu, axis=1)
    return -free_space_path_loss_db(d, 2e9) - STEP_DB * (gu[:, 0] > STEP_X_M)


def synthetic_frame(scene, n_users, per_user, rng, *, x_range=(0.0, 1000.0), first_id=0) -> pd.DataFrame:
    """``per_user`` random UAV positions for each of ``n_users`` users; gain = -FSPL - 20 dB [x > 500 m]."""
    gu = np.column_stack(
        [rng.uniform(*x_range, n_users), rng.uniform(0, 1000, n_users), rng.uniform(0, 50, n_users)]
    )
    gu = np.repeat(gu, per_user, axis=0)
    uav = np.column_stack(
        [rng.uniform(0, 1000, len(gu)), rng.uniform(0, 1000, len(gu)), rng.uniform(250, 750, len(gu))]
    )
    return pd.DataFrame(
        {
            **dict(zip(UAV_COLUMNS, uav.T, strict=True)),
            **dict(zip(GU_COLUMNS, gu.T, strict=True)),
            "gain_db": true_gain_db(uav, gu),
            "gu_id": np.repeat(np.arange(first_id, first_id + n_users), per_user).astype(np.int64),
            "scene_id": scene.scene_id,
        }
    )


def weights_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


@pytest.fixture(scope="module")
def scene():
    return empty_scene()


@pytest.fixture(scope="module")
def tiny(scene):
    """A CKM trained for two epochs on 400 rows (enough for non-trivial BatchNorm statistics)."""
    rng = np.random.default_rng(1)
    tr = synthetic_frame(scene, 40, 10, rng)
    va = synthetic_frame(scene, 10, 10, rng, first_id=100)
    cfg = CkmTrainConfig(arch="paper", epochs=2, **SMALL)
    ckm, log = train_ckm(tr, va, {scene.scene_id: scene}, cfg, seed=3)
    return ckm, log, tr, va


@pytest.fixture(scope="module")
def step_models(scene):
    """Plain and robust CKMs on the sharp-step map, and a fresh test set (one row per user)."""
    rng = np.random.default_rng(0)
    tr = synthetic_frame(scene, 1000, 8, rng, x_range=STEP_RANGE_M)
    va = synthetic_frame(scene, 125, 8, rng, x_range=STEP_RANGE_M, first_id=10_000)
    te = synthetic_frame(scene, 4000, 1, rng, x_range=STEP_RANGE_M, first_id=20_000)
    models = {}
    for kind in ("plain", "robust"):
        cfg = CkmTrainConfig(
            arch="paper",
            kind=kind,
            cep_m=10.0,
            epochs=30,
            batch_size=256,
            architecture=ARCH64,
            lr=3e-3,
            patience=10,
        )
        models[kind], _ = train_ckm(tr, va, {scene.scene_id: scene}, cfg, seed=0)
    return models, tr, te


# ---------------------------------------------------------------------- features
def test_scene_encoding_is_sorted_normalised_padded_and_order_free():
    b = np.array([[600, 100, 650, 150, 75.0], [100, 200, 140, 260, 150.0]])
    p = np.array([[300, 300, 320, 330, 15.0]])
    s = Scene(buildings=b, plants=p, size_m=(1000.0, 1000.0, 750.0), seed=0)
    enc = scene_encoding(s, max_buildings=3, max_plants=2)
    assert enc.shape == (25,) and enc.dtype == np.float32
    np.testing.assert_allclose(enc[:5], [0.1, 0.2, 0.14, 0.26, 0.2], rtol=1e-6)  # smallest x_min first
    np.testing.assert_allclose(enc[5:10], [0.6, 0.1, 0.65, 0.15, 0.1], rtol=1e-6)
    assert np.all(enc[10:15] == 0) and np.all(enc[20:] == 0)  # padding
    np.testing.assert_allclose(enc[15:20], [0.3, 0.3, 0.32, 0.33, 0.02], rtol=1e-6)
    shuffled = Scene(buildings=b[::-1], plants=p, size_m=(1000.0, 1000.0, 750.0), seed=0)
    assert np.array_equal(scene_encoding(shuffled, 3, 2), enc)


def test_scene_encoding_truncation_keeps_the_tallest_buildings():
    b = np.array([[10.0 * i + 100, 100, 10.0 * i + 105, 110, h] for i, h in enumerate([20, 90, 50, 200])])
    s = Scene(buildings=b, size_m=(1000.0, 1000.0, 750.0), seed=0)
    enc = scene_encoding(s, max_buildings=2, max_plants=0).reshape(2, 5)
    np.testing.assert_allclose(enc[:, 4] * 750, [90, 200], rtol=1e-5)  # kept the two tallest, x-sorted
    assert encoding_overflow(s, 2, 0) == (2, 0)


def test_build_features_layout_and_broadcast(scene):
    enc = scene_encoding(scene, 4, 2)
    x = build_features([500.0, 250.0, 375.0], [[100.0, 200.0, 75.0], [0, 0, 0]], 1, enc, scene.size_m)
    assert x.shape == (2, 7 + 30) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, :7], [0.5, 0.25, 0.5, 0.1, 0.2, 0.1, 1.0], rtol=1e-6)
    with pytest.raises(ValueError, match="broadcast"):
        build_features(np.zeros((3, 3)), np.zeros((2, 3)), 0, enc, scene.size_m)


def test_flat_forward_matches_predict(tiny, scene):
    """Two independent paths through the network: flat features vs cached, projected scene."""
    ckm = tiny[0]
    rng = np.random.default_rng(0)
    uav, gu = rng.uniform(0, 700, (50, 3)), rng.uniform(0, 700, (50, 3))
    a = ckm.architecture
    x = torch.from_numpy(
        build_features(
            uav,
            gu,
            1,
            scene_encoding(scene, a.max_buildings, a.max_plants),
            scene.size_m,
            geometry=a.geometry_features,
        )
    )
    with torch.inference_mode():
        flat = ckm.model(x).numpy() * ckm.label_std_db + ckm.label_mean_db
    np.testing.assert_allclose(ckm.predict_gain_db(uav, gu, ctx=noisy_ctx(scene)), flat, rtol=1e-5, atol=1e-4)


# ---------------------------------------------------------------------- Ckm object
def test_predict_shapes_broadcast_and_plain_ignores_flag(tiny, scene, step_models):
    ckm = tiny[0]
    gu = np.random.default_rng(0).uniform(0, 250, (15, 3))
    one = ckm.predict_gain_db([10.0, 20.0, 300.0], gu, ctx=noisy_ctx(scene))
    many = ckm.predict_gain_db(np.tile([10.0, 20.0, 300.0], (15, 1)), gu, ctx=noisy_ctx(scene))
    assert one.shape == (15,) and one.dtype == np.float64
    np.testing.assert_array_equal(one, many)
    plain = step_models[0]["plain"]
    np.testing.assert_array_equal(
        plain.predict_gain_db(gu, gu + 300, ctx=noisy_ctx(scene)),
        plain.predict_gain_db(gu, gu + 300, ctx=QueryContext(scene=scene)),
    )


def test_save_load_round_trip(tiny, scene, tmp_path):
    ckm = tiny[0]
    ckm.save(tmp_path / "m")
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["ckm.json", "model.pt"]
    back = Ckm.load(tmp_path / "m")
    rng = np.random.default_rng(2)
    uav, gu = rng.uniform(0, 700, (300, 3)), rng.uniform(0, 700, (300, 3))
    np.testing.assert_array_equal(
        back.predict_gain_db(uav, gu, ctx=noisy_ctx(scene)),
        ckm.predict_gain_db(uav, gu, ctx=noisy_ctx(scene)),
    )
    assert weights_equal(back.model, ckm.model)
    for attr in ("architecture", "label_mean_db", "label_std_db", "kind", "cep_m", "convention"):
        assert getattr(back, attr) == getattr(ckm, attr)
    assert back.scene_ids == (scene.scene_id,) and back.data_hash == ckm.data_hash
    assert back.training == ckm.training and back.training["config"]["epochs"] == 2


@pytest.mark.parametrize(
    "damage, message",
    [
        ("no_dir", "is not a directory"),
        ("no_json", "ckm.json missing"),
        ("bad_json", "not valid JSON"),
        ("foreign_json", "has no format"),
        ("no_model", "model.pt missing"),
        ("garbage_model", "SHA-256 mismatch"),
        ("garbage_model_rehashed", "cannot read CKM weights"),
        ("other_architecture", "not a valid ckmtool CKM"),
    ],
)
def test_load_refuses_corrupt_or_foreign_files(tiny, tmp_path, damage, message):
    d = tmp_path / "m"
    tiny[0].save(d)
    meta = json.loads((d / "ckm.json").read_text())

    def rehash():  # a ckm.json re-sealed over the new weights: the check under test is the weights'
        import hashlib

        from ckmtool.artifacts import seal

        meta["model_sha256"] = hashlib.sha256((d / "model.pt").read_bytes()).hexdigest()
        (d / "ckm.json").write_text(json.dumps(seal(meta)))

    if damage == "no_dir":
        d = tmp_path / "absent"
    elif damage == "no_json":
        (d / "ckm.json").unlink()
    elif damage == "bad_json":
        (d / "ckm.json").write_text("{not json")
    elif damage == "foreign_json":
        (d / "ckm.json").write_text(json.dumps({"hello": "world"}))
    elif damage == "no_model":
        (d / "model.pt").unlink()
    elif damage == "garbage_model":
        (d / "model.pt").write_bytes(b"\x00garbage")
    elif damage == "garbage_model_rehashed":
        (d / "model.pt").write_bytes(b"\x00garbage")
        rehash()
    elif damage == "other_architecture":
        torch.save(CkmArchitecture(width=8).build().state_dict(), d / "model.pt")
        rehash()
    with pytest.raises(ValueError, match=message) as info:
        Ckm.load(d)
    assert "\n" not in str(info.value)


def test_check_compatible(tiny, scene):
    ckm = tiny[0]
    ckm.check_compatible(scene)
    ckm.check_compatible(scene, require_trained=True)
    other = Scene(buildings=[[100, 100, 150, 150, 40.0]], size_m=(1000.0, 1000.0, 750.0), seed=9)
    ckm.check_compatible(other)  # unseen, but fits the encoding
    with pytest.raises(ValueError, match="not trained on scene"):
        ckm.check_compatible(other, require_trained=True)
    bigger = Scene(size_m=(2000.0, 1000.0, 750.0), seed=0)
    with pytest.raises(ValueError, match="size"):
        ckm.check_compatible(bigger)
    crowded = Scene(
        buildings=[[10.0 * i, 500, 10.0 * i + 5, 505, 30] for i in range(70)], size_m=(1000.0, 1000.0, 750.0)
    )
    with pytest.raises(ValueError, match="encodes at most 64"):
        ckm.check_compatible(crowded)
    with pytest.raises(ValueError, match="encodes at most 64"):
        ckm.predict_gain_db([0, 0, 300], [1, 1, 1], ctx=QueryContext(scene=crowded))


# ---------------------------------------------------------------------- configuration and data
@pytest.mark.parametrize(
    "field, value",
    [
        ("kind", "fancy"),
        ("cep_m", -1.0),
        ("cep_m", math.nan),
        ("convention", "elliptic"),
        ("noisy_fraction", 1.5),
        ("epochs", 0),
        ("epochs", 2.5),
        ("batch_size", 1),
        ("lr", 0.0),
        ("weight_decay", -1e-3),
        ("patience", 0),
        ("lr_decay_factor", 0.0),
        ("width", 0),
        ("n_blocks", 0),
        ("scene_dim", -1),
        ("max_buildings", -1),
    ],
)
def test_bad_config_values_raise(field, value):
    arch_fields = {f.name for f in dataclasses.fields(CkmArchitecture)}
    with pytest.raises(ValueError, match=field):
        if field in arch_fields:
            CkmTrainConfig(architecture=CkmArchitecture(**{field: value}))
        else:
            CkmTrainConfig(arch="paper", **{field: value})


def test_check_frame_errors(tiny, scene):
    tr = tiny[2]
    scenes = {scene.scene_id: scene}
    with pytest.raises(ValueError, match="missing \\['gain_db'\\]"):
        check_frame(tr.drop(columns="gain_db"), scenes)
    with pytest.raises(ValueError, match="NaN"):
        check_frame(tr.assign(gu_x_m=np.nan), scenes)
    with pytest.raises(ValueError, match="not among the scenes"):
        check_frame(tr.assign(scene_id="elsewhere"), scenes)
    with pytest.raises(ValueError, match="no rows"):
        train_ckm(tr, tr.iloc[:0], scenes, CkmTrainConfig(arch="paper", epochs=1, **SMALL), seed=0)


def test_split_by_user_has_no_overlap(scene):
    df = synthetic_frame(scene, 200, 5, np.random.default_rng(0))
    parts = split_by_user(df, (0.8, 0.1, 0.1), rng=np.random.default_rng(1))
    ids = [set(p["gu_id"]) for p in parts]
    assert [len(i) for i in ids] == [160, 20, 20]
    assert not (ids[0] & ids[1] or ids[0] & ids[2] or ids[1] & ids[2])
    assert sum(len(p) for p in parts) == len(df)
    again = split_by_user(df, (0.8, 0.1, 0.1), rng=np.random.default_rng(1))
    assert all(a.equals(b) for a, b in zip(parts, again, strict=True))
    with pytest.raises(ValueError, match="sum to 1"):
        split_by_user(df, (0.8, 0.3), rng=np.random.default_rng(1))


# ---------------------------------------------------------------------- training
def test_overfits_a_small_batch(scene):
    """64 rows, one full batch per epoch: the training loss falls by at least 1000x in 150 steps (observed ~1e7)."""
    df = synthetic_frame(scene, 8, 8, np.random.default_rng(4))
    cfg = CkmTrainConfig(
        arch="paper", kind="plain", epochs=150, batch_size=64, architecture=ARCH64, lr=3e-3, patience=150
    )
    ckm, log = train_ckm(df, df, {scene.scene_id: scene}, cfg, seed=0)
    assert list(log.columns)[:3] == ["epoch", "train_loss", "train_rmse_db"] and len(log) == 150
    assert log["train_loss"].iloc[-1] < log["train_loss"].iloc[0] / 1000
    assert log["val_rmse_clean_db"].min() < 1.0  # dB, on the training rows themselves (observed 0.16)


def test_robust_beats_plain_on_noisy_inputs(step_models, scene):
    """Sharp 20 dB step at x = 500 m, users within 50 m of it, CEP 10 m ('paper': sigma = 14.8 m).

    Given a noisy fix the best prediction is the step smoothed by the posterior of the true x
    (computed here in closed form); the plain CKM predicts a sharp step at the noisy x instead.
    Observed with this set-up for seeds 0-2 (the test uses seed 0): noisy RMSE robust 5.7-6.0 dB vs
    plain 6.4-6.6 dB (margin 0.57-0.71 dB), robust within 0.05-0.18 dB of the Bayes predictor
    (5.65-5.81 dB), clean RMSE of the robust CKM 0.02-0.39 dB above the plain one's (1.7-2.0 dB).
    """
    models, _, te = step_models
    uav = te[["uav_x_m", "uav_y_m", "uav_z_m"]].to_numpy()
    gu = te[["gu_x_m", "gu_y_m", "gu_z_m"]].to_numpy()
    y = te["gain_db"].to_numpy()
    gu_noisy = report_positions(gu, 10.0, "paper", np.random.default_rng(5), scene.size_m)

    def rmse(pred):
        return float(np.sqrt(np.mean((pred - y) ** 2)))

    plain, robust = models["plain"], models["robust"]
    clean_plain, clean_robust = (
        rmse(plain.predict_gain_db(uav, gu, ctx=QueryContext(scene=scene))),
        rmse(robust.predict_gain_db(uav, gu, ctx=QueryContext(scene=scene))),
    )
    noisy_plain = rmse(plain.predict_gain_db(uav, gu_noisy, ctx=QueryContext(scene=scene, cep_m=10.0)))
    noisy_robust = rmse(robust.predict_gain_db(uav, gu_noisy, ctx=QueryContext(scene=scene, cep_m=10.0)))
    # Bayes predictor of the step given the noisy x (uniform prior on STEP_RANGE_M)
    s, xn = error_sigma_m(10.0, "paper"), gu_noisy[:, 0]
    lo, hi = STEP_RANGE_M
    p_beyond = (ndtr((hi - xn) / s) - ndtr((STEP_X_M - xn) / s)) / (ndtr((hi - xn) / s) - ndtr((lo - xn) / s))
    d_noisy = np.linalg.norm(uav - gu_noisy, axis=1)
    bayes = rmse(-free_space_path_loss_db(d_noisy, 2e9) - STEP_DB * p_beyond)

    assert noisy_robust < noisy_plain - 0.4, (noisy_robust, noisy_plain)
    assert noisy_robust < bayes + 0.5, (noisy_robust, bayes)
    assert clean_robust < clean_plain + 0.6, (clean_robust, clean_plain)
    assert clean_robust < noisy_robust - 2.0  # the flag matters: clean inputs are predicted sharply


def test_same_seed_same_weights(tiny, scene):
    ckm, log, tr, va = tiny
    again, log2 = train_ckm(
        tr, va, {scene.scene_id: scene}, CkmTrainConfig(arch="paper", epochs=2, **SMALL), seed=3
    )
    assert weights_equal(ckm.model, again.model)
    pd.testing.assert_frame_equal(log.drop(columns="seconds"), log2.drop(columns="seconds"))
    other, _ = train_ckm(
        tr, va, {scene.scene_id: scene}, CkmTrainConfig(arch="paper", epochs=2, **SMALL), seed=4
    )
    assert not weights_equal(ckm.model, other.model)


class _Interrupt(Exception):
    pass


def test_resume_after_interruption_equals_uninterrupted_run(tiny, scene, tmp_path):
    """Killed after epoch 2 of 4, rerun with the same checkpoint_dir: identical weights and log."""
    _, _, tr, va = tiny
    scenes = {scene.scene_id: scene}
    cfg = CkmTrainConfig(arch="paper", epochs=4, **SMALL)
    full, full_log = train_ckm(tr, va, scenes, cfg, seed=7)

    def stop_after_second(row):
        if row["epoch"] == 1:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        train_ckm(tr, va, scenes, cfg, seed=7, checkpoint_dir=tmp_path, on_epoch=stop_after_second)
    seen = []
    resumed, resumed_log = train_ckm(
        tr, va, scenes, cfg, seed=7, checkpoint_dir=tmp_path, on_epoch=seen.append
    )
    assert [r["epoch"] for r in seen] == [2, 3]  # continued from the saved epoch
    assert weights_equal(full.model, resumed.model)
    pd.testing.assert_frame_equal(full_log.drop(columns="seconds"), resumed_log.drop(columns="seconds"))
    # a finished checkpoint returns at once; another config ignores it and starts afresh
    seen.clear()
    done, _ = train_ckm(tr, va, scenes, cfg, seed=7, checkpoint_dir=tmp_path, on_epoch=seen.append)
    assert seen == [] and weights_equal(done.model, full.model)
    cfg2 = CkmTrainConfig(arch="paper", epochs=1, **SMALL)
    train_ckm(tr, va, scenes, cfg2, seed=7, checkpoint_dir=tmp_path, on_epoch=seen.append)
    assert [r["epoch"] for r in seen] == [0]


def test_incremental_update_starts_from_the_old_map(step_models):
    """A changed scene (one new building, same radio map here): updating beats starting afresh."""
    models, tr, _ = step_models
    old = models["robust"]
    new_scene = Scene(buildings=[[900, 900, 950, 950, 40.0]], size_m=(1000.0, 1000.0, 750.0), seed=0)
    rng = np.random.default_rng(11)
    new_tr = synthetic_frame(new_scene, 60, 8, rng, x_range=STEP_RANGE_M, first_id=50_000)
    new_va = synthetic_frame(new_scene, 20, 8, rng, x_range=STEP_RANGE_M, first_id=60_000)
    cfg = CkmTrainConfig(arch="paper", cep_m=10.0, epochs=1, batch_size=256, architecture=ARCH64, lr=1e-3)
    scenes = {new_scene.scene_id: new_scene}
    updated, log_upd = train_ckm(new_tr, new_va, scenes, cfg, init_from=old, seed=0)
    assert (updated.label_mean_db, updated.label_std_db) == (old.label_mean_db, old.label_std_db)
    assert set(updated.scene_ids) == {*old.scene_ids, new_scene.scene_id}
    assert updated.training["init_from"]["data_hash"] == old.data_hash
    # after one epoch the update is far ahead of a fresh map; one epoch's result depends on the batch
    # order (the seed), so the median over three seeds is judged (seed 0 alone was 0.51 with
    # numpy 2.4 / pandas 3.1, seeds 1 and 2 about 0.27)
    ratios = []
    for seed in (0, 1, 2):
        _, log_upd = train_ckm(new_tr, new_va, scenes, cfg, init_from=old, seed=seed)
        _, log_fresh = train_ckm(new_tr, new_va, scenes, cfg, seed=seed)
        ratios.append(log_upd["val_rmse_clean_db"].iloc[0] / log_fresh["val_rmse_clean_db"].iloc[0])
    assert np.median(ratios) < 0.5, ratios
    other_shape = CkmTrainConfig(arch="paper", epochs=1, architecture=CkmArchitecture(width=32))
    with pytest.raises(ValueError, match="architecture"):
        train_ckm(new_tr, new_va, scenes, other_shape, init_from=old, seed=0)


# ---------------------------------------------------------------------- uncertainty
def test_gain_interval(step_models, scene):
    robust = step_models[0]["robust"]
    n = 15
    rng = np.random.default_rng(0)
    gu = np.column_stack([rng.uniform(495, 505, n), rng.uniform(0, 1000, n), rng.uniform(0, 50, n)])
    uav = np.array([500.0, 500.0, 400.0])

    def width(cep):
        out = gain_interval(
            robust, uav, gu, scene, cep_m=cep, convention="paper", k=64, rng=np.random.default_rng(1)
        )
        assert all(out[key].shape == (n,) for key in ("median_db", "low_db", "high_db"))
        assert np.all(out["low_db"] <= out["median_db"]) and np.all(out["median_db"] <= out["high_db"])
        return float(np.mean(out["high_db"] - out["low_db"]))

    w0, w2, w10 = width(0.0), width(2.0), width(10.0)
    assert w0 < 1e-4
    assert w0 < w2 < w10
    assert w10 > 5.0  # the step (20 dB) lies within the interval of users 5 m from it at CEP 10
    both = gain_interval(
        list(step_models[0].values()),
        uav,
        gu,
        scene,
        cep_m=5.0,
        convention="paper",
        rng=np.random.default_rng(1),
    )
    assert both["median_db"].shape == (n,)
    with pytest.raises(ValueError, match="level"):
        gain_interval(robust, uav, gu, scene, cep_m=5.0, convention="paper", level=1.0, rng=rng)


def test_geometry_features_hand_values():
    from ckmtool.ckm.features import position_features

    # d = sqrt(300^2 + 400^2 + 250^2) = 559.017 m, D = sqrt(1000^2 + 1000^2 + 750^2) = 1600.78 m
    f = position_features([0.0, 0.0, 250.0], [300.0, 400.0, 0.0], 1.0, (1000.0, 1000.0, 750.0), geometry=True)
    assert f.shape == (1, 10)
    np.testing.assert_allclose(f[0, :7], [0, 0, 250 / 750, 0.3, 0.4, 0, 1], rtol=1e-6)
    np.testing.assert_allclose(f[0, 7:], [2.747414 / 3.204332, 500 / 1600.781, 250 / 559.017], rtol=1e-5)
