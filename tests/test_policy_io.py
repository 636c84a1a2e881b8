"""Safe policy folders (README.md, "Policy files"): round trip, SHA-256 checks, planted pickle
payloads that must never run, SB3 export, names that would leave ``policy/``."""

from __future__ import annotations

import json
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from cli_args import ONE_SEED, TINY_ORACLE_POLICY, small
from typer.testing import CliRunner

from ckmtool.artifacts import ArtifactError, file_sha256
from ckmtool.policy_io import info_digest, load_policy, read_policy_info, save_policy
from stages.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
OBS = 96


class Payload:
    """Unpickling this object creates ``marker`` (what planted code would do)."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A briefly trained PPO with VecNormalize on observations, saved as a policy folder."""
    from ckmtool.policy import TrainPolicyParams, train_ppo
    from ckmtool.scene import Scene

    p = TrainPolicyParams(
        knowledge="oracle",
        cep_m=0,
        episodes=2,
        n_envs=2,
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        normalize_obs=True,
        log_std_init=-0.7,
        net_arch_pi=(32, 16),
        net_arch_vf=(24,),
    )
    model, venv, episodes, *_ = train_ppo(dict(knowledge="oracle", scene=Scene()), p, seed=3)
    info = {
        "observation_size": OBS,
        "vecnormalize": True,
        "user_order": "index",
        "link_feedback": False,
        "params": {"train_policy": {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "normalize_obs": True}},
    }
    folder = tmp_path_factory.mktemp("art") / "policy" / "oracle-cep0"
    save_policy(folder, model, venv, episodes, info, meta={})
    return model, venv, folder


@pytest.fixture
def folder(trained, tmp_path) -> Path:
    """A fresh copy of the saved folder (tests may tamper with it)."""
    dst = tmp_path / "policy" / "oracle-cep0"
    shutil.copytree(trained[2], dst)
    return dst


def _observations(n: int = 300) -> np.ndarray:
    return np.random.default_rng(0).uniform(0, 1, (n, OBS)).astype(np.float32)


def _rehash(folder: Path, name: str) -> None:
    """Record the SHA-256 of a replaced file (and re-seal policy.json) as an attacker would."""
    info = json.loads((folder / "policy.json").read_text())
    info.setdefault("files", {})[name] = file_sha256(folder / name)
    info["info_sha256"] = info_digest(info)
    (folder / "policy.json").write_text(json.dumps(info))


# ------------------------------------------------------------------------------------------ round trip
def test_saved_folder_gives_the_same_actions_bit_for_bit(trained, folder):
    import torch
    from stable_baselines3 import PPO

    model, venv, _ = trained
    obs = _observations()
    expected = model.predict(venv.normalize_obs(obs), deterministic=True)[0]
    loaded, transform, info = load_policy(folder, OBS)
    np.testing.assert_array_equal(transform(obs), venv.normalize_obs(obs))  # VecNormalize restored
    np.testing.assert_array_equal(loaded.predict(transform(obs), deterministic=True)[0], expected)
    for k, v in model.policy.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    assert sorted(p.name for p in folder.iterdir()) == [
        "episodes.parquet",
        "policy.json",
        "policy.pt",
        "vecnormalize.npz",
    ]
    assert info["architecture"]["net_arch"] == {"pi": [32, 16], "vf": [24]}
    assert info["architecture"]["log_std_init"] == -0.7
    # the old format's loader (PPO.load of PPO.save) gives the same actions too
    model.save(folder.parent / "old.zip")
    old = PPO.load(folder.parent / "old.zip", device="cpu")
    np.testing.assert_array_equal(old.predict(venv.normalize_obs(obs), deterministic=True)[0], expected)


def test_statistics_are_plain_arrays(folder, trained):
    venv = trained[1]
    with np.load(folder / "vecnormalize.npz", allow_pickle=False) as npz:
        np.testing.assert_array_equal(npz["obs_mean"], venv.obs_rms.mean)
        np.testing.assert_array_equal(npz["obs_var"], venv.obs_rms.var)
        assert float(npz["obs_count"]) == venv.obs_rms.count
        assert bool(npz["norm_obs"]) and float(npz["clip_obs"]) == venv.clip_obs


def test_saving_twice_writes_the_same_bytes(trained, tmp_path):
    model, venv, folder = trained
    info = {k: v for k, v in json.loads((folder / "policy.json").read_text()).items()}
    again = save_policy(tmp_path / "again", model, venv, _episodes(folder), info, meta={})
    for name in ("policy.pt", "vecnormalize.npz"):
        assert file_sha256(again / name) == file_sha256(folder / name)


def _episodes(folder):
    import pandas as pd

    return pd.read_parquet(folder / "episodes.parquet")


# ------------------------------------------------------------------------------------------ tampering
def _flip_last_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[-1] ^= 1
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("name", ["policy.pt", "vecnormalize.npz"])
def test_a_modified_file_is_refused(folder, name):
    _flip_last_byte(folder / name)
    with pytest.raises(ArtifactError, match=f"{name} does not match the SHA-256"):
        load_policy(folder, OBS)


@pytest.mark.parametrize("name", ["policy.pt", "vecnormalize.npz", "episodes.parquet"])
def test_read_policy_info_checks_every_recorded_file(folder, name):
    """``evaluate`` reads ``policy.json`` first (knowledge, CEP, ...): that read checks every file."""
    assert set(read_policy_info(folder)["files"]) == {"policy.pt", "vecnormalize.npz", "episodes.parquet"}
    _flip_last_byte(folder / name)
    with pytest.raises(ArtifactError, match=f"{name} does not match the SHA-256 in policy.json"):
        read_policy_info(folder)


@pytest.mark.parametrize(
    "name", ["policy.json", "policy.pt", "vecnormalize.npz", "episodes.parquet", "notes.txt"]
)
def test_a_symbolic_link_in_the_folder_is_refused(folder, tmp_path, name):
    """Even to a copy of the same bytes (the SHA-256 would match): the folder is read as it is."""
    target = tmp_path / "elsewhere" / name
    target.parent.mkdir()
    if (folder / name).exists():
        shutil.move(folder / name, target)
    else:
        target.write_text("a user's note")
    (folder / name).symlink_to(target)
    with pytest.raises(ArtifactError) as info:
        load_policy(folder, OBS)
    assert str(info.value) == (
        f"policy {folder}: {name} is a symbolic link (to {target}); the files of this folder are read "
        "only as they are: replace the link by the file, or retrain"
    )
    (folder / name).unlink()
    if name != "notes.txt":
        shutil.move(target, folder / name)
    (folder.parent / "linked").symlink_to(folder, target_is_directory=True)  # the folder itself may be a link
    assert read_policy_info(folder.parent / "linked")["files"]


def test_read_policy_info_refuses_a_modified_seal_and_unknown_file_names(folder, tmp_path):
    info = json.loads((folder / "policy.json").read_text())
    (folder / "policy.json").write_text(json.dumps({**info, "knowledge": "pec"}))
    with pytest.raises(ArtifactError, match="does not match its info_sha256"):
        read_policy_info(folder)
    (tmp_path / "x").write_text("outside")
    info["files"]["../../x"] = file_sha256(tmp_path / "x")
    info["info_sha256"] = info_digest(info)
    (folder / "policy.json").write_text(json.dumps(info))
    with pytest.raises(ArtifactError, match="records unknown files"):
        read_policy_info(folder)


@pytest.mark.parametrize(
    "field, value",
    [
        ("action_space", {"shape": [4], "low": [-0.5] * 4, "high": [0.5] * 4, "dtype": "float32"}),
        ("architecture", {"net_arch": {"pi": [32, 16], "vf": [24]}, "activation_fn": "ReLU"}),
        ("user_order", "priority"),
        ("vecnormalize", False),
        ("files", {"policy.pt": "0" * 64, "vecnormalize.npz": "0" * 64}),
    ],
)
def test_a_modified_policy_json_field_is_refused(folder, field, value):
    info = json.loads((folder / "policy.json").read_text())
    info[field] = (
        value if not isinstance(value, dict) or field != "architecture" else {**info[field], **value}
    )
    (folder / "policy.json").write_text(json.dumps(info))
    with pytest.raises(ArtifactError, match="does not match its info_sha256"):
        load_policy(folder, OBS)


def test_a_missing_hash_is_refused(folder):
    info = json.loads((folder / "policy.json").read_text())
    del info["files"]["vecnormalize.npz"]
    info["info_sha256"] = info_digest(info)
    (folder / "policy.json").write_text(json.dumps(info))
    with pytest.raises(ArtifactError, match="records no SHA-256 of vecnormalize.npz"):
        load_policy(folder, OBS)


@pytest.mark.parametrize(
    "name, match",
    [("policy.pt", "policy.pt is not a plain state dict"), ("vecnormalize.npz", "is not plain arrays")],
)
def test_a_corrupt_file_with_a_matching_hash_is_refused(folder, name, match):
    (folder / name).write_bytes(b"not a file of this kind")
    _rehash(folder, name)
    with pytest.raises(ArtifactError, match=match):
        load_policy(folder, OBS)


def test_weights_that_do_not_fit_the_recorded_architecture_are_refused(folder):
    info = json.loads((folder / "policy.json").read_text())
    info["architecture"]["net_arch"] = {"pi": [8], "vf": [8]}
    info["info_sha256"] = info_digest(info)
    (folder / "policy.json").write_text(json.dumps(info))
    with pytest.raises(ArtifactError, match="do not fit the recorded architecture"):
        load_policy(folder, OBS)


def test_layout_keeps_policy_names_and_folder_keys_inside_the_root(tmp_path):
    from ckmtool.errors import UserError
    from ckmtool.layout import ArtifactLayout

    layout = ArtifactLayout(tmp_path)
    assert layout.policy("pec-cep5") == tmp_path / "policy" / "pec-cep5"
    assert layout.resolve("ckm/robust-cep5") == tmp_path / "ckm" / "robust-cep5"
    for name in ("../x", "/etc", "pec-cep5/..", ".", "", "a\\..\\b"):
        with pytest.raises(UserError, match="run name"):
            layout.policy(name)
    for rel in ("../x", "/etc/passwd", "ckm/../../x", "", "..", "ckm/../ckm/plain"):  # no '..' at all
        with pytest.raises(UserError, match="evaluate.truth_ckm .* inside the artifacts root"):
            layout.resolve(rel, key="evaluate.truth_ckm")


# ------------------------------------------------------------------------------------------ payloads
def test_payload_in_the_weights_never_runs(folder, tmp_path):
    import torch

    marker = tmp_path / "PWNED"
    torch.save({"w": Payload(marker)}, folder / "policy.pt")
    _rehash(folder, "policy.pt")
    with pytest.raises(ArtifactError, match="policy.pt is not a plain state dict"):
        load_policy(folder, OBS)
    assert not marker.exists()
    pickle.loads(pickle.dumps(Payload(marker)))  # the payload is live: unpickled, it does run
    assert marker.exists()


def test_payload_in_the_statistics_never_runs(folder, tmp_path):
    marker = tmp_path / "PWNED"
    arrays = {k: np.array([Payload(marker)], dtype=object) for k in ("obs_mean", "obs_var")}
    with np.load(folder / "vecnormalize.npz") as npz:
        rest = {k: npz[k] for k in npz.files if k not in arrays}
    with open(folder / "vecnormalize.npz", "wb") as fh:
        np.savez(fh, **rest, **arrays)
    _rehash(folder, "vecnormalize.npz")
    with pytest.raises(ArtifactError, match="vecnormalize.npz is not plain arrays"):
        load_policy(folder, OBS)
    assert not marker.exists()


def _old_style_folder(folder: Path, marker: Path) -> None:
    """The pre-format-2 layout: ``model.zip`` (an SB3 zip whose ``data`` holds a pickle) and
    ``vecnormalize.pkl``, both carrying the payload; ``policy.json`` without a format."""
    for p in folder.iterdir():
        if p.name != "episodes.parquet":
            p.unlink()
    with zipfile.ZipFile(folder / "model.zip", "w") as zf:
        zf.writestr(
            "data", json.dumps({"policy_class": {":serialized:": pickle.dumps(Payload(marker)).hex()}})
        )
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(Payload(marker)))
    info = {"knowledge": "oracle", "cep_m": 0.0, "observation_size": OBS, "vecnormalize": True, "params": {}}
    (folder / "policy.json").write_text(json.dumps(info))


def test_old_pickled_folder_is_refused_without_unpickling(folder, tmp_path):
    marker = tmp_path / "PWNED"
    _old_style_folder(folder, marker)
    with pytest.raises(ArtifactError, match="written by an older ckmtool: retrain"):
        load_policy(folder, OBS)
    assert not marker.exists()


def test_pickles_planted_beside_a_safe_folder_are_ignored(folder, tmp_path):
    marker = tmp_path / "PWNED"
    (folder / "model.zip").write_bytes(pickle.dumps(Payload(marker)))
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(Payload(marker)))
    load_policy(folder, OBS)
    assert not marker.exists()


# ------------------------------------------------------------------------------------------ CLI
@pytest.fixture(scope="module")
def cli_artifacts(tmp_path_factory):
    """The small profile: an ``oracle-cep0`` policy trained by the CLI."""
    base = tmp_path_factory.mktemp("cli")
    shutil.copy(ROOT / "params.yaml", base / "params.yaml")
    common = small(base / "params.yaml", base / "art")
    r = runner.invoke(app, ["train-policy", *common, *TINY_ORACLE_POLICY])
    assert r.exit_code == 0, r.output
    return base, common


def _one_error_line(r) -> str:
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


@pytest.mark.parametrize("kind", ["weights", "old"])
def test_evaluate_refuses_a_planted_payload(cli_artifacts, tmp_path, kind):
    import torch

    base, common = cli_artifacts
    art = tmp_path / "art"
    shutil.copytree(base / "art", art)
    folder = art / "policy" / "oracle-cep0"
    marker = tmp_path / "PWNED"
    if kind == "weights":
        torch.save({"w": Payload(marker)}, folder / "policy.pt")
        _rehash(folder, "policy.pt")
    else:
        _old_style_folder(folder, marker)
    common = [*common[:-1], str(art)]
    r = runner.invoke(app, ["evaluate", *common, *ONE_SEED, "--policies", "oracle-cep0", "--n-episodes", "2"])
    line = _one_error_line(r)
    assert ("not a plain state dict" if kind == "weights" else "older ckmtool") in line
    assert not marker.exists()


@pytest.mark.parametrize("name", ["../../x", "/tmp/x", "a/b", "..", "oracle-cep0/../../x"])
def test_policy_names_outside_the_policy_folder_are_refused(cli_artifacts, name):
    _, common = cli_artifacts
    r = runner.invoke(app, ["evaluate", *common, "--policies", name, "--n-episodes", "2"])
    assert "run name" in _one_error_line(r)
    r = runner.invoke(app, ["export-sb3", name, "--artifacts", common[-1], "--out", "/tmp/never.zip"])
    assert "run name" in _one_error_line(r)


@pytest.mark.parametrize(
    "stage, key, extra",
    [
        ("evaluate", "evaluate.updated_ckm", ["--policies", "oracle-cep0"]),
        ("evaluate", "evaluate.dynamic_pec", ["--policies", "oracle-cep0"]),
        ("train-policy", "train_policy.robust_ckm", ["--knowledge", "pec"]),
        ("train-policy", "train_policy.truth_ckm", ["--knowledge", "oracle", "--truth", "ckm"]),
    ],
)
@pytest.mark.parametrize("value", ["../../x", "/etc"])
def test_folder_keys_outside_the_artifacts_root_are_refused(
    cli_artifacts, tmp_path, stage, key, extra, value
):
    base, common = cli_artifacts
    art = tmp_path / "art"
    shutil.copytree(base / "art", art)
    if key == "evaluate.dynamic_pec":  # a damaged city and an updated map exist: the damaged jobs are planned
        from ckmtool.scene import Scene, write_scene

        write_scene(Scene(), art / "data" / "scene_damaged.parquet", meta={})
        (art / "ckm" / "robust-cep5-updated").mkdir(parents=True)
        (art / "ckm" / "robust-cep5-updated" / "ckm.json").write_text("{}")
    common = [*common[:-1], str(art)]
    r = runner.invoke(app, [stage, *common, *extra, "--set", f"{key}={value}"])
    line = _one_error_line(r)
    assert (key.split(".")[1] in line and "inside the artifacts root" in line) or "run name" in line, line


def test_export_sb3_gives_the_same_actions_with_sb3s_loaders(folder, trained, tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    model, venv, _ = trained
    out = tmp_path / "sb3" / "model.zip"
    r = runner.invoke(
        app, ["export-sb3", "oracle-cep0", "--artifacts", str(folder.parents[1]), "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    vn_path = out.with_name("model_vecnormalize.pkl")
    assert f"wrote model: {out}" in r.output and vn_path.exists()
    obs = _observations()
    sb3 = PPO.load(out, device="cpu")  # our own file, just written: trusted
    vn = VecNormalize.load(str(vn_path), venv.venv)
    expected = model.predict(venv.normalize_obs(obs), deterministic=True)[0]
    np.testing.assert_array_equal(sb3.predict(vn.normalize_obs(obs), deterministic=True)[0], expected)
    assert sb3.n_steps == 32 and sb3.policy.log_std_init == -0.7
