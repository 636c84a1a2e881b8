"""Tests of the ``field`` CKM: city features by hand, the world-model boundary, save/load, training.

Hand values: one building ``x 400-600 m, y 470-560 m, 120 m`` tall (and one plant box), a UAV at
``(800, y, 250)`` and a user at ``(300, y, 0)``: horizontal distance 500 m, ``d = sqrt(500^2 +
250^2) = 559.017 m``, ``z(t) = 250 t``, footprint crossed for ``t in [0.2, 0.6]`` (x = 400 and
600 m); wavelength ``lambda = c / 2 GHz = 0.149896 m``, ``q = 2 / (lambda d) = 0.0238679 1/m``,
``c(t) = sqrt(q / (t (1 - t)))``: ``c(0.2) = 0.386231``, ``c(0.6) = 0.315356`` per metre.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch

from ckmtool.artifacts import ArtifactError, seal
from ckmtool.ckm import Ckm, CkmTrainConfig, train_ckm
from ckmtool.ckm.city import FEATURES, V_MAX, V_MIN, CityGeometry, city_features, knife_edge_j_db
from ckmtool.ckm.field import FieldArchitecture
from ckmtool.knowledge import QueryContext, load_ckm
from ckmtool.scene import Scene
from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS
from ckmtool.units import free_space_path_loss_db, wavelength_m

torch.set_num_threads(1)

F = {name: i for i, name in enumerate(FEATURES)}
FREQ = 2e9
LAM = wavelength_m(FREQ)
BUILDING = [400.0, 470.0, 600.0, 560.0, 120.0]
PLANT = [320.0, 480.0, 360.0, 520.0, 20.0]
TINY_FIELD = FieldArchitecture(
    grid_cells_m=(250.0, 125.0),
    grid_features=2,
    hidden=(16,),
    jitter_m=3.0,
    kriged_step_m=20.0,
    exact_average=False,
)


def one_box_scene(plants=()) -> Scene:
    return Scene(buildings=[BUILDING], plants=list(plants), size_m=(1000.0, 1000.0, 750.0), seed=0)


def features_of(scene, uav, gu) -> np.ndarray:
    return city_features(
        CityGeometry.from_scene(scene), np.atleast_2d(uav), np.atleast_2d(gu), wavelength_m=LAM
    )


# ---------------------------------------------------------------------- knife edge
def test_knife_edge_j_reference_points():
    # ITU-R P.526-15 eq. (31): J(0) = 6.03, J(1) = 13.93, J(2.4) = 20.54 dB; 0 at and below -0.78
    np.testing.assert_allclose(knife_edge_j_db([0.0, 1.0, 2.4]), [6.0329, 13.9257, 20.5393], atol=1e-3)
    assert knife_edge_j_db(-0.78) == 0.0 and knife_edge_j_db(-5.0) == 0.0
    assert knife_edge_j_db(np.float32(1.0)).dtype == np.float32


def test_knife_edge_copy_agrees_with_the_world_formula():
    """Two independent implementations of the same textbook formula (the map's and the world's)."""
    from ckmtool.channel.formulas import knife_edge_loss_db

    v = np.linspace(-3, 30, 331)
    np.testing.assert_allclose(knife_edge_j_db(v), knife_edge_loss_db(v), atol=1e-9)


# ---------------------------------------------------------------------- city features by hand
def test_city_features_of_a_link_through_the_building():
    f = features_of(one_box_scene(), [800.0, 500.0, 250.0], [300.0, 500.0, 0.0])[0]
    assert f[F["los"]] == 0 and f[F["n_crossed"]] == 1
    # below the 120 m roof for t <= 120 / 250 = 0.48: inside for t in [0.2, 0.48] -> 0.28 d
    assert f[F["inside_m"]] == pytest.approx(156.525, rel=1e-4)
    # roof: entry at t = 0.2, z = 50 m -> h = 70 m, v = 70 c(0.2) = 27.036 (exit at z = 150 m is clear)
    assert f[F["roof_clearance_m"]] == pytest.approx(70.0, abs=1e-3)
    assert f[F["v_roof"]] == pytest.approx(27.0362, rel=1e-4)
    assert f[F["j_roof_db"]] == pytest.approx(41.5303, abs=1e-3)
    # sides: corners at t = 0.2 and 0.6 with u = -30 m (y = 470) and +60 m (y = 560); the larger
    # c(0.2) decides: v_- = 30 c(0.2), v_+ = 60 c(0.2)
    assert f[F["v_side_near"]] == pytest.approx(11.5869, rel=1e-4)
    assert f[F["j_side_near_db"]] == pytest.approx(34.1411, abs=1e-3)
    assert f[F["v_side_far"]] == pytest.approx(23.1739, rel=1e-4)
    assert f[F["j_side_far_db"]] == pytest.approx(40.1871, abs=1e-3)
    assert f[F["foliage_m"]] == 0


def test_city_features_of_a_link_grazing_the_side():
    tall = Scene(buildings=[[*BUILDING[:4], 200.0]], size_m=(1000.0, 1000.0, 750.0), seed=0)
    # 5 m beside the y = 470 wall: not crossed; the near edge is the corner whose -u c(t) is largest,
    # (600, 470) at t = 0.6: v = -5 c(0.6) = -1.5768 (J = 0); the far side (u = 95 m) is clipped to V_MAX
    f = features_of(tall, [800.0, 465.0, 250.0], [300.0, 465.0, 0.0])[0]
    assert f[F["los"]] == 1 and f[F["n_crossed"]] == 0 and f[F["inside_m"]] == 0
    assert f[F["v_side_near"]] == pytest.approx(-1.57678, rel=1e-4)
    assert f[F["j_side_near_db"]] == 0
    assert f[F["v_side_far"]] == V_MAX
    assert f[F["j_side_far_db"]] == pytest.approx(42.4365, abs=1e-3)
    # roof edge taken at that corner: 200 - 150 = 50 m above the segment, v = 50 c(0.6) = 15.768
    assert f[F["roof_clearance_m"]] == pytest.approx(50.0, abs=1e-3)
    assert f[F["v_roof"]] == pytest.approx(15.7678, rel=1e-4)
    # the 120 m building: the segment passes 30 m above that corner, v_roof = -30 c(0.6) < V_MIN: clear
    low = features_of(one_box_scene(), [800.0, 465.0, 250.0], [300.0, 465.0, 0.0])[0]
    assert (
        low[F["v_side_near"]] == V_MIN and low[F["v_roof"]] == V_MIN and low[F["roof_clearance_m"]] == -100.0
    )


def test_city_features_clear_link_and_foliage():
    scene = one_box_scene(plants=[PLANT])
    # far from the building (y = 800): every obstacle feature takes its clear value
    clear = features_of(scene, [800.0, 800.0, 250.0], [300.0, 800.0, 0.0])[0]
    assert clear[F["los"]] == 1 and clear[F["v_roof"]] == V_MIN and clear[F["j_roof_db"]] == 0
    assert clear[F["v_side_near"]] == V_MIN and clear[F["roof_clearance_m"]] == -100.0
    # through the 20 m plant at x 320-360 m: t in [0.04, 0.12], below its top for t <= 0.08 -> 0.04 d
    through = features_of(scene, [800.0, 500.0, 250.0], [300.0, 500.0, 0.0])[0]
    assert through[F["foliage_m"]] == pytest.approx(22.3607, rel=1e-4)
    # the ray over the building's roof (user at 130 m, the segment is above 120 m everywhere)
    over = features_of(scene, [800.0, 500.0, 250.0], [300.0, 500.0, 130.0])[0]
    assert over[F["los"]] == 1 and over[F["n_crossed"]] == 0 and over[F["roof_clearance_m"]] < 0


def test_city_features_do_not_depend_on_the_other_rows_and_swap_ends():
    rng = np.random.default_rng(0)
    scene = Scene.random(rng=np.random.default_rng(3))
    n = 500
    uav = np.column_stack([rng.uniform(0, 1000, (n, 2)), rng.uniform(250, 750, n)])
    gu = np.column_stack([rng.uniform(0, 1000, (n, 2)), rng.uniform(0, 250, n)])
    geo = CityGeometry.from_scene(scene)
    batch = city_features(geo, uav, gu, wavelength_m=LAM)
    single = np.concatenate(
        [city_features(geo, uav[i : i + 1], gu[i : i + 1], wavelength_m=LAM) for i in range(50)]
    )
    np.testing.assert_array_equal(batch[:50], single)
    swapped = city_features(geo, gu, uav, wavelength_m=LAM)  # the link is the same segment
    np.testing.assert_allclose(swapped, batch, rtol=1e-4, atol=1e-4)
    assert 0 < np.mean(batch[:, F["los"]] == 0) < 0.5  # the random city blocks some links


# ---------------------------------------------------------------------- the world-model boundary
def test_field_ckm_import_closure_excludes_the_world_model():
    code = (
        "import sys, ckmtool.ckm, ckmtool.ckm.field, ckmtool.ckm.city, ckmtool.ckm.model;"
        "print(sorted(m for m in sys.modules if m.startswith('ckmtool.channel')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_field_ckm_never_calls_the_world_model(monkeypatch, tiny_field):
    """Predictions call no world-model function: every callable of ckmtool.channel raises here."""
    import ckmtool.channel as channel
    import ckmtool.channel.formulas as formulas
    import ckmtool.channel.shadowing as shadowing

    ckm, scene, va, _ = tiny_field
    uav, gu = va[UAV_COLUMNS].to_numpy(), va[GU_COLUMNS].to_numpy()
    before = ckm.predict_gain_db(uav, gu, ctx=QueryContext(scene=scene, cep_m=5.0))

    def forbidden(*args, **kwargs):
        raise AssertionError("the field CKM called the world model")

    for module in (channel, formulas, shadowing):
        for name in dir(module):
            if callable(getattr(module, name)) and not name.startswith("__"):
                monkeypatch.setattr(module, name, forbidden, raising=False)
    fresh = Ckm(
        ckm.architecture,
        ckm.model,
        label_mean_db=ckm.label_mean_db,
        label_std_db=ckm.label_std_db,
        kind=ckm.kind,
        scene_ids=ckm.scene_ids,
        scene_sizes_m=ckm.scene_sizes_m,
        frequency_hz=ckm.frequency_hz,
    )  # no cached scene inputs
    after = fresh.predict_gain_db(uav, gu, ctx=QueryContext(scene=scene, cep_m=5.0))
    np.testing.assert_array_equal(before, after)


# ---------------------------------------------------------------------- training, save, load
def synthetic_frame(scene, n_users, per_user, rng, first_id=0) -> pd.DataFrame:
    """Labels from elsewhere: free space, -20 dB behind the building, and a smooth position term."""
    gu = np.column_stack([rng.uniform(0, 1000, (n_users, 2)), rng.uniform(0, 30, n_users)])
    gu = np.repeat(gu, per_user, axis=0)
    uav = np.column_stack([rng.uniform(0, 1000, (len(gu), 2)), rng.uniform(250, 750, len(gu))])
    los = features_of(scene, uav, gu)[:, F["los"]]
    d = np.linalg.norm(uav - gu, axis=1)
    gain = -free_space_path_loss_db(d, FREQ) - 20.0 * (1 - los) + 4.0 * np.sin(gu[:, 0] / 150.0)
    return pd.DataFrame(
        {
            **dict(zip(UAV_COLUMNS, uav.T, strict=True)),
            **dict(zip(GU_COLUMNS, gu.T, strict=True)),
            "gain_db": gain,
            "gu_id": np.repeat(np.arange(first_id, first_id + n_users), per_user).astype(np.int64),
            "scene_id": scene.scene_id,
        }
    )


@pytest.fixture(scope="module")
def tiny_field():
    scene = Scene(buildings=[[300, 300, 700, 700, 200.0]], size_m=(1000.0, 1000.0, 750.0), seed=0)
    rng = np.random.default_rng(0)
    tr, va = synthetic_frame(scene, 300, 10, rng), synthetic_frame(scene, 60, 10, rng, first_id=1000)
    cfg = CkmTrainConfig(arch="field", field=TINY_FIELD, epochs=8, batch_size=128, lr=3e-3, cep_m=5.0)
    ckm, log = train_ckm(tr, va, {scene.scene_id: scene}, cfg, seed=0, frequency_hz=FREQ)
    return ckm, scene, va, log


def test_tiny_field_training_learns(tiny_field):
    ckm, scene, va, log = tiny_field
    assert ckm.arch == "field" and ckm.frequency_hz == FREQ
    # free space alone is off by the 20 dB shadow and the position term: RMSE ~ 7-8 dB here
    uav, gu = va[UAV_COLUMNS].to_numpy(), va[GU_COLUMNS].to_numpy()
    fs_rmse = math.sqrt(
        np.mean((-free_space_path_loss_db(np.linalg.norm(uav - gu, axis=1), FREQ) - va.gain_db) ** 2)
    )
    first, last = log["val_rmse_clean_db"].iloc[0], log["val_rmse_clean_db"].min()
    assert last < 0.7 * first and last < 0.5 * fs_rmse
    assert log["train_loss"].iloc[-1] < 0.5 * log["train_loss"].iloc[0]
    # the best epoch's weights are returned: read through the learned grids (the field the
    # validation scored), the map's validation RMSE is the log's best
    kriged = ckm.predict_gain_db(uav, gu, ctx=QueryContext(scene=scene))
    ckm.model.kriged_ready.zero_()
    try:
        pred = ckm.predict_gain_db(uav, gu, ctx=QueryContext(scene=scene))
    finally:
        ckm.model.kriged_ready.fill_(1.0)
    assert math.sqrt(np.mean((pred - va.gain_db) ** 2)) == pytest.approx(
        log["val_rmse_clean_db"].min(), rel=1e-4
    )
    assert not np.array_equal(kriged, pred)


def test_field_ckm_save_load_round_trip(tiny_field, tmp_path):
    ckm, scene, va, _ = tiny_field
    ckm.save(tmp_path / "f")
    meta = json.loads((tmp_path / "f" / "ckm.json").read_text())
    assert (meta["arch"], meta["format_version"], meta["frequency_hz"]) == ("field", 2, FREQ)
    loaded = Ckm.load(tmp_path / "f")
    assert loaded.arch == "field" and loaded.architecture == ckm.architecture
    uav, gu = va[UAV_COLUMNS].to_numpy(), va[GU_COLUMNS].to_numpy()
    for cep in (0.0, 5.0):
        ctx = QueryContext(scene=scene, cep_m=cep)
        np.testing.assert_array_equal(
            loaded.predict_gain_db(uav, gu, ctx=ctx), ckm.predict_gain_db(uav, gu, ctx=ctx)
        )
    # a ckm.json that claims the other architecture is refused (format version and weights shape),
    # re-sealed: the checks under test come after the seal's
    meta["arch"] = "paper"
    (tmp_path / "f" / "ckm.json").write_text(json.dumps(seal(meta)))
    with pytest.raises(ValueError, match="a paper CKM must have format version 1"):
        Ckm.load(tmp_path / "f")
    meta["arch"], meta["model_sha256"] = "field", "0" * 64
    (tmp_path / "f" / "ckm.json").write_text(json.dumps(seal(meta)))
    with pytest.raises(ValueError, match="SHA-256 mismatch"):
        Ckm.load(tmp_path / "f")


def test_field_ckm_refuses_a_foreign_scene_and_tells_versions_apart(tiny_field, tmp_path):
    ckm, scene, va, _ = tiny_field
    ckm.save(tmp_path / "f")
    other = Scene(buildings=[[300, 300, 700, 700, 200.0]], size_m=(1000.0, 1000.0, 750.0), seed=7)
    with pytest.raises(ArtifactError, match=f"not on {other.scene_id}; retrain"):
        load_ckm(tmp_path / "f", scene=other)
    bigger = Scene(size_m=(2000.0, 2000.0, 750.0), seed=0)
    with pytest.raises(ValueError, match="has size"):
        ckm.predict_gain_db([500, 500, 300], [100, 100, 0], ctx=QueryContext(scene=bigger))
    # the same city without its building (a damaged version): links behind it are predicted stronger
    damaged = Scene(buildings=[[300, 300, 700, 700, 5.0]], size_m=(1000.0, 1000.0, 750.0), seed=0)
    uav, gu = np.array([[900.0, 500.0, 260.0]]), np.array([[100.0, 500.0, 1.0]])
    assert features_of(scene, uav, gu)[0, F["los"]] == 0 and features_of(damaged, uav, gu)[0, F["los"]] == 1
    shadowed = ckm.predict_gain_db(uav, gu, ctx=QueryContext(scene=scene))
    opened = ckm.predict_gain_db(uav, gu, ctx=QueryContext(scene=damaged))
    assert opened[0] > shadowed[0] + 5.0


def test_arch_is_checked_and_recorded():
    with pytest.raises(ValueError, match="arch must be one of paper, field"):
        CkmTrainConfig(arch="transformer")
    with pytest.raises(ValueError, match="jitter_m"):
        FieldArchitecture(jitter_m=-1.0)
    field_record = CkmTrainConfig(arch="field").record()
    assert field_record["arch"] == "field" and field_record["field"]["grid_cells_m"] == (
        100.0,
        50.0,
        25.0,
        12.5,
    )
    assert (
        "arch" not in CkmTrainConfig(arch="paper").record()
        and "width" in CkmTrainConfig(arch="paper").record()
    )
    scene = one_box_scene()
    df = synthetic_frame(scene, 4, 4, np.random.default_rng(0))
    with pytest.raises(ValueError, match="needs the carrier frequency"):
        train_ckm(df, df, {scene.scene_id: scene}, CkmTrainConfig(arch="field", epochs=1), seed=0)


# ---------------------------------------------------------------------- the kriged position field
def _constant_mlp(net, gate_logit: float = 0.0) -> None:
    """Make the MLP output ``res = 0`` and the gate logit ``gate_logit`` for every row."""
    last = net.mlp[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, gate_logit]))


def _rows_at(xy) -> np.ndarray:
    """Row inputs of a field map whose MLP ignores them: the position, then zeros."""
    n_link = len(FieldArchitecture().link_features)
    x = np.zeros((len(xy), 2 + n_link), dtype=np.float32)
    x[:, :2] = xy
    return x


def test_kriged_field_of_a_constant_place_is_that_constant():
    """Every user's labels are 0.7 and the MLP gives res 0, gate 1: each user's field value is 0.7,
    the kriged lattice 0.7 everywhere (kriging of zeros, plus the mean), and the network reads 0.7
    at any position, exact or averaged over an error; before the fit it reads the learned grids."""
    from ckmtool.ckm.field import FieldNet, fit_kriged_field

    net = FieldNet(FieldArchitecture(), (1000.0, 1000.0, 750.0))
    _constant_mlp(net)
    assert not bool(net.kriged_ready)
    xy = np.random.default_rng(0).uniform(0, 1000, (50, 2))
    x = _rows_at(np.repeat(xy, 3, axis=0))
    fit = fit_kriged_field(net, x, np.full(len(x), 0.7))
    assert fit["users"] == 50 and fit["mean"] == pytest.approx(0.7)
    assert bool(net.kriged_ready)
    np.testing.assert_allclose(net.kriged_grid.numpy(), 0.7, atol=1e-6)
    probe = torch.from_numpy(_rows_at([[3.0, 997.0], [512.3, 48.9], [1000.0, 1000.0]]))
    probe[1, 2] = 0.8  # an error input: sigma 8 m, the Gauss-Hermite average
    with torch.no_grad():
        out = net.forward_rows(probe).numpy()
    # res 0 + gate (2 sigmoid(0) = 1) x field 0.7
    np.testing.assert_allclose(out, 0.7, atol=1e-6)


def test_kriged_field_divides_by_the_gate_and_follows_a_smooth_place():
    """Labels ``a f(x)`` with the gate ``a = 2 sigmoid(1) = 1.4621`` and ``f = sin(x / 150)``, 3 000
    users: the kriged field is ``f`` (within 0.05 at 200 points away from the users; the field of
    the network is ``a`` times it), the fitted range far above the users' spacing."""
    from ckmtool.ckm.field import FieldNet, fit_kriged_field

    net = FieldNet(FieldArchitecture(), (1000.0, 1000.0, 750.0))
    _constant_mlp(net, gate_logit=1.0)
    a = 2.0 / (1.0 + math.exp(-1.0))
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 1000, (3000, 2))
    fit = fit_kriged_field(net, _rows_at(xy), a * np.sin(xy[:, 0] / 150.0))
    assert fit["range_m"] > 50.0
    probe = rng.uniform(50, 950, (200, 2))
    with torch.no_grad():
        field = net._kriged_values(torch.from_numpy(probe.astype(np.float32)))[:, 0].numpy()
        out = net.forward_rows(torch.from_numpy(_rows_at(probe))).numpy()
    np.testing.assert_allclose(field, np.sin(probe[:, 0] / 150.0), atol=0.05)
    np.testing.assert_allclose(out, a * field, rtol=1e-5, atol=1e-6)


def test_kriged_field_needs_the_cep_input():
    with pytest.raises(ValueError, match="kriged_field needs field.error_input: cep"):
        FieldArchitecture(error_input="flag")
    assert (
        FieldArchitecture(error_input="flag", kriged_field=False, exact_average=False).kriged_field is False
    )
    assert FieldArchitecture.from_json({"grid_cells_m": [100.0]}).kriged_field is False  # an older map


def test_trained_field_map_krigs_its_training_users_and_an_update_krigs_its_own(tiny_field):
    ckm, scene, va, log = tiny_field
    fit = ckm.training["kriged_field"]
    assert fit["users"] == 300 and fit["range_m"] > 0 and bool(ckm.model.kriged_ready)
    rng = np.random.default_rng(5)
    new = synthetic_frame(scene, 40, 10, rng, first_id=5000)
    cfg = CkmTrainConfig(arch="field", field=TINY_FIELD, epochs=2, batch_size=128, lr=1e-3, cep_m=5.0)
    updated, _ = train_ckm(new, va, {scene.scene_id: scene}, cfg, seed=0, frequency_hz=FREQ, init_from=ckm)
    assert updated.training["kriged_field"]["users"] == 40 and bool(updated.model.kriged_ready)
    assert bool(ckm.model.kriged_ready)  # the map updated from is left as it was


def test_semivariogram_of_samples_too_sparse_to_fit():
    """Four users 500 m apart: no pair within the 200 m of the semivariogram, so no fit: no nugget,
    the values' variance (1.25) as the sill, the largest lag as the range."""
    from ckmtool.ckm.kriging import VARIOGRAM_MAX_LAG_M, fit_exponential_variogram

    xy = [[0.0, 0.0], [500.0, 0.0], [0.0, 500.0], [500.0, 500.0]]
    assert fit_exponential_variogram(xy, [1.0, 2.0, 3.0, 4.0]) == (0.0, 1.25, VARIOGRAM_MAX_LAG_M)


# ---------------------------------------------------------------------- the exact-position part
@pytest.fixture(scope="module")
def exact_pair():
    """A robust map with its exact-position part and the plain map of the same seed, on one box."""
    scene = Scene(buildings=[[300, 300, 700, 700, 200.0]], size_m=(1000.0, 1000.0, 750.0), seed=0)
    rng = np.random.default_rng(0)
    tr, va = synthetic_frame(scene, 300, 10, rng), synthetic_frame(scene, 60, 10, rng, first_id=1000)
    arch = dataclasses.replace(TINY_FIELD, exact_average=True)
    cfg = CkmTrainConfig(arch="field", field=arch, epochs=6, batch_size=128, lr=3e-3, cep_m=5.0)
    scenes = {scene.scene_id: scene}
    robust_s, plain_s = {}, {}
    robust, _ = train_ckm(tr, va, scenes, cfg, seed=3, frequency_hz=FREQ, timings=robust_s)
    plain_cfg = dataclasses.replace(cfg, kind="plain")
    plain, _ = train_ckm(tr, va, scenes, plain_cfg, seed=3, frequency_hz=FREQ, timings=plain_s)
    # the wall seconds the log does not hold: the exact part's epochs and the limit's choice
    assert set(robust_s) == {"exact_part_s", "exact_choice_s"} and min(robust_s.values()) > 0
    assert plain_s == {}
    return robust, plain, scene, va, cfg


def test_robust_map_holds_the_plain_map_of_its_seed_and_serves_exact_fixes_with_it(exact_pair, tmp_path):
    robust, plain, scene, va, _ = exact_pair
    assert plain.architecture.exact_average is False and not hasattr(plain.model, "exact")
    mine, theirs = robust.model.exact.state_dict(), plain.model.state_dict()
    assert list(mine) == list(theirs) and all(torch.equal(mine[k], theirs[k]) for k in mine)
    assert not any(p.requires_grad for p in robust.model.exact.parameters())
    uav, gu = va[UAV_COLUMNS].to_numpy(), va[GU_COLUMNS].to_numpy()
    ctx0 = QueryContext(scene=scene, cep_m=0.0)
    np.testing.assert_array_equal(
        robust.predict_gain_db(uav, gu, ctx=ctx0), plain.predict_gain_db(uav, gu, ctx=ctx0)
    )
    # the limit is the rule applied to the validation table it records: CEPs 0.5 .. 4.5 m
    choice = robust.training["exact_part"]["choice"]
    table = choice["validation"]
    assert [r["cep_m"] for r in table] == [0.5 * i for i in range(1, 10)]
    limit = 0.0
    for r in table:
        if r["difference_users_high_db"] < 0:  # the learned output better with 95 % confidence
            break
        limit = r["cep_m"]
    assert choice["max_cep_m"] == limit == robust.exact_max_cep_m
    robust.save(tmp_path / "r")
    loaded = Ckm.load(tmp_path / "r")
    assert loaded.exact_max_cep_m == limit
    for cep in (0.0, limit, 5.0):
        ctx = QueryContext(scene=scene, cep_m=cep)
        np.testing.assert_array_equal(
            loaded.predict_gain_db(uav, gu, ctx=ctx), robust.predict_gain_db(uav, gu, ctx=ctx)
        )


def test_exact_average_is_the_gauss_hermite_mean_over_the_error(exact_pair):
    """By hand: sigma = CEP / 0.6745 (paper convention), nodes sqrt(2) sigma t_i of numpy's 3-point
    Gauss-Hermite rule per axis with weights w_i w_j / pi, clipped to the scene (also the nodes
    inside the building keep their weight); the plain map read at each node."""
    robust, plain, scene, _, _ = exact_pair
    saved = float(robust.model.exact_max_cep_m)
    robust.model.exact_max_cep_m.fill_(10.0)
    try:
        uav = np.array([[100.0, 900.0, 400.0], [500.0, 800.0, 300.0], [850.0, 150.0, 500.0]])
        gu = np.array([[296.0, 500.0, 1.5], [500.0, 704.0, 1.5], [2.0, 200.0, 1.5]])  # by a wall, an edge
        cep = 3.0
        got = robust.predict_gain_db(uav, gu, ctx=QueryContext(scene=scene, cep_m=cep))
        t, w = np.polynomial.hermite.hermgauss(3)
        sigma = cep / 0.6745
        want = []
        for q, g in zip(uav, gu, strict=True):
            total = 0.0
            for ti, wi in zip(t, w, strict=True):
                for tj, wj in zip(t, w, strict=True):
                    p = g + [math.sqrt(2) * sigma * ti, math.sqrt(2) * sigma * tj, 0.0]
                    p[:2] = np.clip(p[:2], 0.0, 1000.0)
                    total += wi * wj / math.pi * plain.predict_gain_db(q, p, ctx=QueryContext(scene=scene))[0]
            want.append(total)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)  # float32 network, other batches
        # above the limit the learned noisy output answers
        robust.model.exact_max_cep_m.fill_(2.0)
        assert robust.exact_serves(2.0) and not robust.exact_serves(2.5)
        learned = robust._network_db(robust.model, uav, gu, robust.error_value(cep), scene)
        np.testing.assert_array_equal(
            robust.predict_gain_db(uav, gu, ctx=QueryContext(scene=scene, cep_m=cep)), learned
        )
        assert not np.allclose(learned, want)
    finally:
        robust.model.exact_max_cep_m.fill_(saved)


def test_an_update_of_a_robust_map_updates_its_exact_part_as_the_plain_map_is_updated(exact_pair):
    robust, plain, scene, va, cfg = exact_pair
    new = synthetic_frame(scene, 40, 10, np.random.default_rng(5), first_id=5000)
    scenes = {scene.scene_id: scene}
    short = dataclasses.replace(cfg, epochs=2)
    r2, _ = train_ckm(new, va, scenes, short, seed=1, frequency_hz=FREQ, init_from=robust)
    p2, _ = train_ckm(
        new, va, scenes, dataclasses.replace(short, kind="plain"), seed=1, frequency_hz=FREQ, init_from=plain
    )
    mine, theirs = r2.model.exact.state_dict(), p2.model.state_dict()
    assert all(torch.equal(mine[k], theirs[k]) for k in mine)
    assert not torch.equal(mine["mlp.0.weight"], robust.model.exact.state_dict()["mlp.0.weight"])


def test_exact_average_needs_the_cep_input():
    with pytest.raises(ValueError, match="field.exact_average needs field.error_input: cep"):
        FieldArchitecture(error_input="flag", kriged_field=False, exact_average=True)
    assert (
        FieldArchitecture(error_input="flag", kriged_field=False, exact_average=False).exact_average is False
    )
