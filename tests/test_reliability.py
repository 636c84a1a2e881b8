"""Bad inputs and faults, one case each: the README's Reliability table is generated from :data:`CASES`.

Every row of :data:`CASES` is ``(id, bad input or fault, behaviour)``; :func:`test_case` runs the
check registered under the row's id (``@check(id)``), and :func:`test_every_case_has_a_check`
and :func:`test_readme_table_is_generated_from_the_cases` keep the table, the checks and README.md
in step (``python tools/readme_blocks.py reliability --command ...`` writes the block). The CLI is
called in-process (typer's ``CliRunner``) on the small profile with tiny sizes; the artifacts the
cases share (a tiny data set, a 2-episode policy, toy CKM folders) are made once per module.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from cli_args import ONE_SEED, TINY_DATA
from reliability_support import (
    ROOT,
    SCENE_HEAD,
    Cases,
    World,
    expect_error,
    invoke,
)

# fmt: off
CASES = [
    # ---------------------------------------------------------------- parameter files and flags
    ("params-missing", "`--params` names a file that does not exist", "`error: parameter file not found: <path>`, exit 2"),
    ("params-not-yaml", "params.yaml is not valid YAML", "`error: <path> is not valid YAML: <parser line>`, exit 2"),
    ("params-not-mapping", "params.yaml is a list, not sections", "`error: <path>: top level must be a mapping of sections`, exit 2"),
    ("params-unknown-section", "an unknown section (`train_everything:`)", "`error: <path>: unknown section(s) [...]; known: [...]`, exit 2"),
    ("params-unknown-key", "a misspelt key (`gen_data.n_uav_positons`)", "`error: gen_data: unknown key(s) [...]; known: [...]`, exit 2"),
    ("params-wrong-type", "a string where a number belongs (`n_uav_positions: ten`)", "`error: gen_data.n_uav_positions: expected an integer, got 'ten'`, exit 2"),
    ("params-nan", "`p_max_dbm: .nan`", "`error: base.radio.p_max_dbm: expected a finite number, got nan`, exit 2"),
    ("params-section-not-mapping", "a section that is a number (`gen_data: 5`)", "`error: gen_data: expected a mapping of keys, got 5`, exit 2"),
    ("params-hidden-by-profile", "a bad top-level value that the selected profile overrides", "refused before merging: `error: gen_data.n_uav_positions must be > 0, got -5`, exit 2"),
    ("params-bad-other-profile", "a bad value in a profile other than the one selected", "`error: profiles.fast: gen_data.n_uav_positions must be > 0, got 0`, exit 2"),
    ("params-unknown-profile", "`--profile huge`", "`error: unknown profile 'huge'; defined: ['city', 'fast', 'one-seed', 'sionna', 'small']`, exit 2"),
    ("set-unknown-key", "`--set gen_data.nope=1`", "`error: --set gen_data.nope: unknown key for this stage (...)`, exit 2"),
    ("set-not-key-value", "`--set gen_data.n_uav_positions` (no `=`)", "`error: --set '...': write SECTION.KEY=VALUE`, exit 2"),
    ("altitude-inverted", "`base.scenario.altitude_m: [700, 300]`", "`error: base.scenario: altitude_m: H_min must be < H_max, got [700.0, 300.0]`, exit 2"),
    ("power-inverted", "`p_min_dbm` above `p_max_dbm`", "`error: base.radio: p_min_dbm (30.0) must be < p_max_dbm (26.0): ...`, exit 2"),
    ("city-size-mismatch", "`base.scene.size_m` 2 km while the mission area is 1 km", "`error: base.scene.size_m [2000.0, 2000.0, 750.0] must equal base.scenario.size_m [1000.0, 1000.0, 750.0] (...)`, exit 2"),
    ("city-above-h-min", "random-city buildings up to 300 m, the UAV's minimum altitude 250 m", "`error: base.scene.building_height_m reaches 300 m, not below the UAV's minimum altitude base.scenario.altitude_m[0] = 250 m (...)`, exit 2"),
    ("seed-negative", "`--seed -1`", "`error: base.seed must be an integer in [0, 2^63), got -1`, exit 2"),
    ("threads-zero", "`--threads 0` (and `-1`)", "`error: --threads must be an integer >= 1, got 0`, exit 2"),
    ("campaign-too-large", "`--n-uav-positions 1000000000000` (a 1 TiB campaign)", "refused before any work: `error: gen_data: ... need about ... GiB, more than this machine's ... GiB allows`, exit 2; no output folder left"),
    ("evaluation-too-large", "`evaluate --n-episodes 1000000000000`", "refused before any roll-out: `error: evaluate: 1 run(s) x ... episodes ... need about ... GiB ...`, exit 2"),
    ("cep-larger-than-scene", "`train-policy --cep 1e9`", "`error: train_policy.cep_m = 1e+09 m is larger than the scene (1000 m, base.scenario.size_m): ...`, exit 2"),
    ("ckm-cep-larger-than-scene", "`train-ckm --cep 1e9`", "`error: train_ckm.model.cep_m = 1e+09 m is larger than the scene ...`, exit 2"),
    ("cep-sweep-larger-than-scene", "`eval-ckm --ceps 0,5,1e9`", "`error: eval_ckm.ceps_m = 1e+09 m is larger than the scene ...`, exit 2"),
    ("cep-negative", "`train-policy --cep -2`", "`error: train_policy: cep_m must be >= 0 m, got -2.0`, exit 2"),
    ("knowledge-unknown", "`--knowledge psychic`", "`error: train_policy: unknown knowledge 'psychic'; choose one of oracle, los, ckm, pec, os`, exit 2"),
    ("ckm-kind-unknown", "`train-ckm --kind fancy`", "`error: train_ckm.model: kind must be one of robust, plain, got 'fancy'`, exit 2"),
    ("convention-unknown", "`eval-ckm --convention elliptic`", "`error: eval_ckm.convention must be one of paper, circular, spherical, got 'elliptic'`, exit 2"),
    ("method-unknown", "`eval-ckm --methods robust,magic`", "`error: eval_ckm: unknown method(s) ['magic']; choose from robust, plain, knn, ann, los-fit, los-preset`, exit 2"),
    # ---------------------------------------------------------------- scene files (gen-data --scene)
    ("scene-missing", "`--scene` names a file that does not exist", "`error: scene file not found: <path>`, exit 2"),
    ("scene-extension", "a scene file `city.txt`", "`error: scene file must be .yaml, .yml or .parquet, got city.txt`, exit 2"),
    ("scene-not-yaml", "a scene file that is not YAML", "`error: scene file <path> is not valid YAML: <parser line>`, exit 2"),
    ("scene-only-buildings", "a scene YAML with only `buildings:`", "`error: scene file <path>: needs the key(s) size_m, seed (...)` (never defaulted silently), exit 2"),
    ("scene-unknown-key", "a scene YAML with `towers:`", "`error: scene file <path>: has unknown key(s) ['towers']`, exit 2"),
    ("scene-seed-string", "`seed: abc` in a scene file", "`error: scene file <path>: seed must be an integer in [0, 2^63), got 'abc'`, exit 2"),
    ("scene-box-string", "a string in a building box", "`error: scene file <path>: buildings row 0 is not five numbers: [...]`, exit 2"),
    ("scene-box-inverted", "a box with x_min > x_max", "`error: scene file <path>: buildings row 0 is malformed: ...`, exit 2"),
    ("scene-box-outside", "a building outside the scene", "`error: scene file <path>: buildings row 0 lies outside the scene ...`, exit 2"),
    ("scene-box-short", "a box of three numbers", "`error: scene file <path>: buildings must have shape [n, 5] ...`, exit 2"),
    ("scene-overlap", "two overlapping buildings", "refused (the world model would count the shared volume twice): `error: scene file <path>: buildings row 0 overlaps buildings row 1: ...`, exit 2"),
    ("scene-building-above-h-min", "a 300 m building, the UAV's minimum altitude 250 m", "`error: <path>: buildings row 1 is 300 m tall, not below the UAV's minimum altitude base.scenario.altitude_m[0] = 250 m (UAV positions would lie inside it)`, exit 2"),
    ("scene-size-mismatch", "a scene of 500 m x 500 m for a 1 km mission", "`error: scene file <path> has size_m [500.0, 500.0, 750.0], but base.scenario.size_m is [...]`, exit 2"),
    # ---------------------------------------------------------------- data sets (train-ckm)
    ("data-missing", "`train-ckm` before `gen-data`", "`error: artifact not found: <out>/data/pathloss.parquet`, exit 2"),
    ("data-not-parquet", "`--data` is a file of random bytes", "`error: <path> is not a readable Parquet file (...)`, exit 2"),
    ("data-foreign", "`--data` is a Parquet file without ckmtool metadata", "`error: <path> is not a ckmtool artifact (no ckmtool metadata)`, exit 2"),
    ("data-wrong-table", "`--data` is a scene table", "`error: <path> holds a 'scene' table, expected 'pathloss'`, exit 2"),
    ("data-nan", "a NaN gain in row 3 of a pathloss table", "`error: <path>: column 'gain_db' has 1 NaN/infinite value(s), the first in row 3`, exit 2"),
    ("data-gain-positive", "a +500 dB gain in row 5 (real metadata copied onto it)", "`error: <path>: column gain_db row 5 is +500 dB (1 row(s) above 0 dB): a passive channel cannot gain power`, exit 2"),
    ("data-uav-outside", "a UAV at x = -10^6 m in row 7", "`error: <path>: column uav_x_m row 7 is -1e+06 m, outside the scene [0, 1000] m (1 row(s))`, exit 2"),
    ("data-other-scene", "`--scene` of another city than the data", "`error: <path> was simulated in scene(s) [...], but <scene> is scene ...`, exit 2"),
    ("data-too-small", "a 15-row data set", "`error: the data set is too small to split: 15 rows of 15 users give 12 / 2 / 1 train / validation / test users (...); each part needs at least 5 users: collect more (gen_data.n_uav_positions)`, exit 2"),
    # ---------------------------------------------------------------- channel knowledge maps
    ("ckm-missing", "`train-policy --knowledge ckm` before `train-ckm`", "`error: knowledge 'ckm' needs a CKM: not a ckmtool CKM: ...` (and how to make one), exit 2"),
    ("ckm-other-city", "a CKM trained in another city", "`error: CKM <folder> was trained on scene(s) [...], not on <id>; retrain it on this data`, exit 2"),
    ("ckm-wrong-kind", "a robust CKM where the plain one belongs", "`error: knowledge 'ckm' needs a plain CKM, got kind='robust' at <folder> (...)`, exit 2"),
    ("ckm-tampered", "a CKM whose `model.pt` was modified", "`error: knowledge 'ckm' needs a CKM: <model.pt> does not belong to <ckm.json> (SHA-256 mismatch: ...)`, exit 2"),
    # ---------------------------------------------------------------- policies (evaluate, export-sb3)
    ("policies-missing", "`evaluate` before the policies are trained", "one line naming every missing run and how to skip them: `error: no trained policy for oracle-cep0, ..., os-cep5 under <out>/policy: train them (...) or leave them out: --policies planner,greedy`, exit 2"),
    ("dynamic-policies-missing", "the damaged-city pair's runs are missing", "`error: no trained policy for pec-cep5, os-cep5 under <out>/policy: train them (...) or leave them out: --policies planner --no-dynamic`, exit 2"),
    ("policy-name-escapes", "`--policies ../../x`", "`error: evaluate: run name '../../x' must look like <knowledge>-cep<k>, ...`, exit 2"),
    ("policy-other-city", "a policy trained in city A evaluated in city B", "`error: policy oracle-cep0 was trained in scene <A>, but this evaluation's city is scene <B> (<scene.parquet>): retrain it here, ...`, exit 2"),
    ("policy-json-corrupt", "`policy.json` is not JSON", "`error: policy <folder>: policy.json is not a JSON file (...)`, exit 2"),
    ("policy-json-edited", "`policy.json` edited by hand", "`error: policy <folder>: policy.json does not match its info_sha256 (modified?)`, exit 2"),
    ("policy-weights-tampered", "`policy.pt` replaced or modified", "`error: policy <folder>: policy.pt does not match the SHA-256 in policy.json (modified?)`, exit 2; nothing unpickled"),
    ("policy-legacy-pickles", "an old folder with `model.zip` / `vecnormalize.pkl`", "`error: policy folder <folder> written by an older ckmtool: retrain it ... (... are pickles and are never loaded)`, exit 2"),
    ("eval-folder-path", "`evaluate --folder ../x`", "`error: evaluate: evaluate.folder must be one folder name (...), got '../x'`, exit 2"),
    ("export-unknown-run", "`export-sb3` of a run that was never trained", "`error: no trained policy in <out>/policy/<run> (...)` (and how to train it), exit 2"),
    ("figures-nothing", "`figures` before any stage ran", "`error: no artifacts to draw under <out> (run the pipeline stages first)`, exit 2"),
    # ---------------------------------------------------------------- faults and the terminal
    ("ctrl-c", "Ctrl-C during a stage", "`interrupted; rerun the same command to resume`, exit 130; the folders it created are removed"),
    ("out-is-a-file", "`--out` is an existing file", "`error: output folder <out> is not writable (...)`, exit 2"),
    ("library-warning", "a library warning during a stage (scikit-learn ConvergenceWarning)", "collected, not printed as it happens: one `warning: sklearn ConvergenceWarning: ...` line on stderr after the stage, exit 0"),
    ("progress-ends-at-total", "progress bars of gen-data and train-policy", "end at N/N (`1200/1200` rows, `2/2` episodes)"),
    ("help-defaults", "`<stage> --help`", "each flag shows its effective default (`[default: (40 from params.yaml --profile small)]`) and the choices of enumerated keys; `evaluate --help` lists the accepted policy names"),
    ("interval-physical-range", "a 95 % interval that would cross T_max or 0", "clipped to the physical range (flight time <= T_max, energy >= 0), stated in summary.md"),
]
# fmt: on
"""``(id, bad input or fault, behaviour)`` of every case; the README's Reliability table."""

RELIABILITY = Cases(CASES)
check = RELIABILITY.check


# ------------------------------------------------------------------------------------------ parameters
def _gen(world: World, params: Path, *extra) -> list[str]:
    return ["gen-data", "--params", params, "--out", world.fresh(), *extra]


@check("params-missing")
def _(world):
    expect_error(_gen(world, world.tmp / "missing.yaml"), "parameter file not found:", "missing.yaml")


@check("params-not-yaml")
def _(world):
    expect_error(_gen(world, world.params_file("gen_data: [1, 2\n")), "is not valid YAML")


@check("params-not-mapping")
def _(world):
    expect_error(_gen(world, world.params_file("- 1\n- 2\n")), "top level must be a mapping of sections")


@check("params-unknown-section")
def _(world):
    expect_error(
        _gen(world, world.params_file("train_everything: {}\n")), "unknown section(s) ['train_everything']"
    )


@check("params-unknown-key")
def _(world):
    expect_error(
        _gen(world, world.params_file("gen_data: {n_uav_positons: 5}\n")),
        "gen_data: unknown key(s) ['n_uav_positons']",
    )


@check("params-wrong-type")
def _(world):
    expect_error(
        _gen(world, world.params_file("gen_data: {n_uav_positions: ten}\n")),
        "gen_data.n_uav_positions: expected an integer, got 'ten'",
    )


@check("params-nan")
def _(world):
    expect_error(
        _gen(world, world.params_file("base: {radio: {p_max_dbm: .nan}}\n")),
        "base.radio.p_max_dbm: expected a finite number",
    )


@check("params-section-not-mapping")
def _(world):
    expect_error(
        _gen(world, world.params_file("gen_data: 5\n")), "gen_data: expected a mapping of keys, got 5"
    )


@check("params-hidden-by-profile")
def _(world):
    import yaml

    raw = yaml.safe_load(world.params.read_text())
    raw["gen_data"]["n_uav_positions"] = -5  # profiles.small sets 2000: merged, the -5 would vanish
    assert raw["profiles"]["small"]["gen_data"]["n_uav_positions"] == 2000
    params = world.params_file(yaml.safe_dump(raw))
    line = expect_error(
        _gen(world, params, "--profile", "small"), "gen_data.n_uav_positions must be > 0, got -5"
    )
    assert "profiles." not in line  # the top level, not an overlay, is at fault


@check("params-bad-other-profile")
def _(world):
    import yaml

    raw = yaml.safe_load(world.params.read_text())
    raw["profiles"]["fast"]["gen_data"] = {"n_uav_positions": 0}
    params = world.params_file(yaml.safe_dump(raw))
    expect_error(
        _gen(world, params, "--profile", "small"),
        "profiles.fast: gen_data.n_uav_positions must be > 0, got 0",
    )


@check("params-unknown-profile")
def _(world):
    expect_error(
        _gen(world, world.params, "--profile", "huge"),
        "unknown profile 'huge'; defined: ['city', 'fast', 'one-seed', 'sionna', 'small']",
    )


@check("set-unknown-key")
def _(world):
    expect_error(["gen-data", *world.args(), "--set", "gen_data.nope=1"], "--set gen_data.nope: unknown key")


@check("set-not-key-value")
def _(world):
    expect_error(["gen-data", *world.args(), "--set", "gen_data.n_uav_positions"], "write SECTION.KEY=VALUE")


@check("altitude-inverted")
def _(world):
    expect_error(
        ["gen-data", *world.args(), "--set", "base.scenario.altitude_m=[700, 300]"],
        "base.scenario: altitude_m: H_min must be < H_max, got [700.0, 300.0]",
    )


@check("power-inverted")
def _(world):
    expect_error(
        ["gen-data", *world.args(), "--set", "base.radio.p_min_dbm=30"],
        "base.radio: p_min_dbm (30.0) must be < p_max_dbm (26.0)",
    )


@check("city-size-mismatch")
def _(world):
    expect_error(
        ["gen-data", *world.args(), "--set", "base.scene.size_m=[2000, 2000, 750]"],
        "base.scene.size_m [2000.0, 2000.0, 750.0] must equal base.scenario.size_m [1000.0, 1000.0, 750.0]",
    )


@check("city-above-h-min")
def _(world):
    expect_error(
        ["gen-data", *world.args(), "--set", "base.scene.building_height_m=[10, 300]"],
        "base.scene.building_height_m reaches 300 m, not below the UAV's minimum altitude "
        "base.scenario.altitude_m[0] = 250 m",
    )


@check("seed-negative")
def _(world):
    expect_error(
        ["gen-data", *world.args(), "--seed", "-1"], "base.seed must be an integer in [0, 2^63), got -1"
    )


@check("threads-zero")
def _(world):
    for threads in ("0", "-1"):
        expect_error(
            ["evaluate", *world.args(), "--threads", threads],
            f"--threads must be an integer >= 1, got {threads}",
        )


@check("campaign-too-large")
def _(world):
    out = world.fresh()
    expect_error(
        ["gen-data", *world.args(out), "--n-uav-positions", "1000000000000"],
        "pathloss rows (gen_data.n_uav_positions x users_per_batch) need about",
        "GiB, more than this machine's",
    )
    assert not out.exists()  # the folder the stage created is removed again


@check("evaluation-too-large")
def _(world):
    expect_error(
        ["evaluate", *world.args(), "--policies", "planner", "--n-episodes", "1000000000000"],
        "evaluate: 1 run(s) x 1,000,000,000,000 episodes (evaluate.n_episodes)",
        "GiB, more than this machine's",
    )


@check("cep-larger-than-scene")
def _(world):
    expect_error(
        ["train-policy", *world.args(), "--knowledge", "oracle", "--cep", "1e9"],
        "train_policy.cep_m = 1e+09 m is larger than the scene (1000 m, base.scenario.size_m)",
    )


@check("ckm-cep-larger-than-scene")
def _(world):
    expect_error(
        ["train-ckm", *world.args(), "--cep", "1e9"],
        "train_ckm.model.cep_m = 1e+09 m is larger than the scene",
    )


@check("cep-sweep-larger-than-scene")
def _(world):
    expect_error(
        ["eval-ckm", *world.args(), "--ceps", "0,5,1e9"], "eval_ckm.ceps_m = 1e+09 m is larger than the scene"
    )


@check("cep-negative")
def _(world):
    expect_error(
        ["train-policy", *world.args(), "--knowledge", "oracle", "--cep", "-2"],
        "train_policy: cep_m must be >= 0 m, got -2.0",
    )


@check("knowledge-unknown")
def _(world):
    expect_error(
        ["train-policy", *world.args(), "--knowledge", "psychic"],
        "train_policy: unknown knowledge 'psychic'; choose one of oracle, los, ckm, pec, os",
    )


@check("ckm-kind-unknown")
def _(world):
    expect_error(
        ["train-ckm", *world.args(), "--kind", "fancy"], "kind must be one of robust, plain, got 'fancy'"
    )


@check("convention-unknown")
def _(world):
    expect_error(
        ["eval-ckm", *world.args(), "--convention", "elliptic"],
        "eval_ckm.convention must be one of paper, circular, spherical",
    )


@check("method-unknown")
def _(world):
    expect_error(
        ["eval-ckm", *world.args(), "--methods", "robust,magic"], "eval_ckm: unknown method(s) ['magic']"
    )


# ------------------------------------------------------------------------------------------ scene files
def _scene(world: World, path: Path) -> list[str]:
    return ["gen-data", *world.args(), "--scene", path, "--n-uav-positions", "20", "--no-damaged"]


@check("scene-missing")
def _(world):
    expect_error(_scene(world, world.tmp / "nowhere.yaml"), "scene file not found:", "nowhere.yaml")


@check("scene-extension")
def _(world):
    path = world.scene_file(SCENE_HEAD, name="city.txt")
    expect_error(_scene(world, path), "scene file must be .yaml, .yml or .parquet, got city.txt")


@check("scene-not-yaml")
def _(world):
    path = world.scene_file("buildings: [[1, 2\n")
    expect_error(_scene(world, path), f"scene file {path} is not valid YAML")


@check("scene-only-buildings")
def _(world):
    path = world.scene_file("buildings:\n  - [100, 100, 200, 200, 30]\n")
    expect_error(_scene(world, path), f"scene file {path}: needs the key(s) size_m, seed")


@check("scene-unknown-key")
def _(world):
    path = world.scene_file(SCENE_HEAD + "towers: []\n")
    expect_error(_scene(world, path), f"scene file {path}: has unknown key(s) ['towers']")


@check("scene-seed-string")
def _(world):
    path = world.scene_file("size_m: [1000, 1000, 750]\nseed: abc\n")
    expect_error(_scene(world, path), f"scene file {path}: seed must be an integer in [0, 2^63), got 'abc'")


@check("scene-box-string")
def _(world):
    path = world.scene_file(SCENE_HEAD + "buildings:\n  - [100, 100, x, 200, 30]\n")
    expect_error(
        _scene(world, path),
        f"scene file {path}: buildings row 0 is not five numbers: [100, 100, 'x', 200, 30]",
    )


@check("scene-box-inverted")
def _(world):
    path = world.scene_file(SCENE_HEAD + "buildings:\n  - [200, 100, 100, 200, 30]\n")
    expect_error(_scene(world, path), f"scene file {path}: buildings row 0 is malformed")


@check("scene-box-outside")
def _(world):
    path = world.scene_file(SCENE_HEAD + "buildings:\n  - [900, 10, 1200, 20, 30]\n")
    expect_error(_scene(world, path), f"scene file {path}: buildings row 0 lies outside the scene")


@check("scene-box-short")
def _(world):
    path = world.scene_file(SCENE_HEAD + "buildings:\n  - [1, 2, 3]\n")
    expect_error(_scene(world, path), f"scene file {path}: buildings must have shape [n, 5]")


@check("scene-overlap")
def _(world):
    rows = (
        "buildings:\n  - [100, 100, 200, 200, 30]\n  - [150, 150, 250, 250, 40]\n  - [200, 0, 300, 100, 20]\n"
    )
    path = world.scene_file(SCENE_HEAD + rows)  # rows 0 and 2 only touch at a corner: allowed
    expect_error(_scene(world, path), f"scene file {path}: buildings row 0 overlaps buildings row 1")


@check("scene-building-above-h-min")
def _(world):
    path = world.scene_file(
        SCENE_HEAD + "buildings:\n  - [400, 400, 450, 450, 100]\n  - [100, 100, 200, 200, 300]\n"
    )
    expect_error(
        _scene(world, path),
        f"{path}: buildings row 1 is 300 m tall, not below the UAV's minimum altitude "
        "base.scenario.altitude_m[0] = 250 m",
    )


@check("scene-size-mismatch")
def _(world):
    path = world.scene_file("size_m: [500, 500, 750]\nseed: 0\n")
    expect_error(
        _scene(world, path),
        f"scene file {path} has size_m [500.0, 500.0, 750.0], but base.scenario.size_m is [1000.0, 1000.0, 750.0]",
    )


# ------------------------------------------------------------------------------------------ data sets
def _train_ckm(world: World, *extra) -> list[str]:
    return ["train-ckm", *world.args(), "--epochs", "1", *extra]


@check("data-missing")
def _(world):
    out = world.fresh()
    expect_error(["train-ckm", *world.args(out)], f"artifact not found: {out / 'data' / 'pathloss.parquet'}")


@check("data-not-parquet")
def _(world):
    path = world.tmp / "noise.parquet"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    expect_error(_train_ckm(world, "--data", path), f"{path} is not a readable Parquet file")


@check("data-foreign")
def _(world):
    path = world.tmp / "foreign.parquet"
    pd.DataFrame({"gain_db": [-90.0]}).to_parquet(path)
    expect_error(_train_ckm(world, "--data", path), f"{path} is not a ckmtool artifact (no ckmtool metadata)")


@check("data-wrong-table")
def _(world):
    path = world.data_root / "data" / "scene.parquet"
    expect_error(_train_ckm(world, "--data", path), f"{path} holds a 'scene' table, expected 'pathloss'")


@check("data-nan")
def _(world):
    path = world.doctored_data("gain_db", 3, np.nan)
    expect_error(
        _train_ckm(world, "--data", path),
        f"{path}: column 'gain_db' has 1 NaN/infinite value(s), the first in row 3",
    )


@check("data-gain-positive")
def _(world):
    path = world.doctored_data("gain_db", 5, 500.0)
    expect_error(
        _train_ckm(world, "--data", path),
        f"{path}: column gain_db row 5 is +500 dB (1 row(s) above 0 dB): a passive channel cannot gain power",
    )


@check("data-uav-outside")
def _(world):
    path = world.doctored_data("uav_x_m", 7, -1e6)
    expect_error(
        _train_ckm(world, "--data", path),
        f"{path}: column uav_x_m row 7 is -1e+06 m, outside the scene [0, 1000] m",
    )


@check("data-other-scene")
def _(world):
    other = world.fresh()
    assert invoke(["gen-data", *world.args(other), *TINY_DATA, "--seed", "7"]).exit_code == 0
    data = world.data_root / "data" / "pathloss.parquet"
    expect_error(
        _train_ckm(world, "--data", data, "--scene", other / "data" / "scene.parquet"),
        f"{data} was simulated in scene(s)",
        "(data: base.seed 0; scene: base.seed 7)",
    )


@check("data-too-small")
def _(world):
    out = world.fresh()
    args = ["--n-uav-positions", "1", "--trajectory-steps", "1", "--users-per-batch", "15", "--no-damaged"]
    assert invoke(["gen-data", *world.args(out), *args]).exit_code == 0
    expect_error(
        ["train-ckm", *world.args(out), "--epochs", "1"],
        "the data set is too small to split: 15 rows of 15 users give 12 / 2 / 1 train / validation / test users",
        "each part needs at least 5 users",
    )


# ------------------------------------------------------------------------------------------ CKMs
def _train_ckm_policy(out: Path, world: World) -> list[str]:
    return ["train-policy", *world.args(out), "--knowledge", "ckm", "--cep", "5", "--episodes", "2"]


@check("ckm-missing")
def _(world):
    expect_error(
        _train_ckm_policy(world.fresh(), world),
        "knowledge 'ckm' needs a CKM",
        "(run `ckmtool train-ckm --params",
    )


@check("ckm-other-city")
def _(world):
    out = world.fresh()
    folder = world.toy_ckm(out, "plain", "plain", ["0123456789abcdef"])
    expect_error(
        _train_ckm_policy(out, world),
        f"CKM {folder} was trained on scene(s) ['0123456789abcdef'], not on",
        "retrain it on this data",
    )


@check("ckm-wrong-kind")
def _(world):
    from ckmtool.pipeline.inputs import mission_scene

    out = world.fresh()
    base_scene = mission_scene(_base(world), out)
    folder = world.toy_ckm(out, "plain", "robust", [base_scene.scene_id])
    expect_error(
        _train_ckm_policy(out, world), f"knowledge 'ckm' needs a plain CKM, got kind='robust' at {folder}"
    )


@check("ckm-tampered")
def _(world):
    from ckmtool.pipeline.inputs import mission_scene

    out = world.fresh()
    folder = world.toy_ckm(out, "plain", "plain", [mission_scene(_base(world), out).scene_id])
    with open(folder / "model.pt", "ab") as fh:
        fh.write(b"\0")
    expect_error(_train_ckm_policy(out, world), "model.pt does not belong to", "(SHA-256 mismatch")


def _base(world: World):
    from ckmtool.config import read_params_file, resolve

    return resolve(read_params_file(world.params), "base", profile="small")[0]


# ------------------------------------------------------------------------------------------ policies
def _evaluate(out: Path, world: World, *extra) -> list[str]:
    return ["evaluate", *world.args(out), *ONE_SEED, "--n-episodes", "1", *extra]


@check("policies-missing")
def _(world):
    out = world.fresh()
    runs = "oracle-cep0, los-cep5, ckm-cep0, ckm-cep1, ckm-cep5, ckm-cep10, pec-cep5, os-cep5"
    expect_error(
        ["evaluate", *world.args(out)],
        f"no trained policy for {runs} under {out / 'policy'}",
        f"`ckmtool train-policy {' '.join(map(str, world.args(out)))} --knowledge oracle --cep 0` for oracle-cep0",
        "or leave them out: --policies planner,greedy",
    )


@check("dynamic-policies-missing")
def _(world):
    out = world.fresh()
    (out / "data").mkdir(parents=True)
    (out / "data" / "scene_damaged.parquet").write_bytes(b"")  # the damaged city and its updated map
    (out / "ckm" / "robust-cep5-updated").mkdir(parents=True)
    (out / "ckm" / "robust-cep5-updated" / "ckm.json").write_text("{}")
    expect_error(
        _evaluate(out, world, "--policies", "planner"),
        "no trained policy for pec-cep5, os-cep5",
        "or leave them out: --policies planner --no-dynamic",
    )


@check("policy-name-escapes")
def _(world):
    expect_error(
        _evaluate(world.fresh(), world, "--policies", "../../x"), "run name '../../x' must look like"
    )


@check("policy-other-city")
def _(world):
    from ckmtool.scene import read_scene

    out, folder = world.policy_copy()
    assert invoke(["gen-data", *world.args(out), *TINY_DATA, "--seed", "7"]).exit_code == 0
    trained = json.loads((folder / "policy.json").read_text())["scene_id"]
    flown = read_scene(out / "data" / "scene.parquet").scene_id
    assert trained != flown
    expect_error(
        _evaluate(out, world, "--policies", "oracle-cep0", "--no-dynamic"),
        f"policy oracle-cep0 was trained in scene {trained}, but this evaluation's city is scene {flown}",
    )


@check("policy-json-corrupt")
def _(world):
    out, folder = world.policy_copy()
    (folder / "policy.json").write_text("{")
    expect_error(
        _evaluate(out, world, "--policies", "oracle-cep0"), f"policy {folder}: policy.json is not a JSON file"
    )


@check("policy-json-edited")
def _(world):
    out, folder = world.policy_copy()
    info = json.loads((folder / "policy.json").read_text())
    info["cep_m"] = 5.0
    (folder / "policy.json").write_text(json.dumps(info))
    expect_error(
        _evaluate(out, world, "--policies", "oracle-cep0"),
        "policy.json does not match its info_sha256 (modified?)",
    )


@check("policy-weights-tampered")
def _(world):
    out, folder = world.policy_copy()
    with open(folder / "policy.pt", "ab") as fh:
        fh.write(b"\0")
    expect_error(
        _evaluate(out, world, "--policies", "oracle-cep0"),
        f"policy {folder}: policy.pt does not match the SHA-256 in policy.json (modified?)",
    )


@check("policy-legacy-pickles")
def _(world):
    out = world.fresh()
    folder = out / "policy" / "oracle-cep0"
    folder.mkdir(parents=True)
    info = {"knowledge": "oracle", "cep_m": 0.0, "observation_size": 96}  # what version 1 recorded
    (folder / "policy.json").write_text(json.dumps(info))
    (folder / "model.zip").write_bytes(b"PK")
    expect_error(
        _evaluate(out, world, "--policies", "oracle-cep0"),
        f"policy folder {folder} written by an older ckmtool: retrain it",
        "are pickles and are never loaded",
    )


@check("eval-folder-path")
def _(world):
    expect_error(
        _evaluate(world.fresh(), world, "--policies", "planner", "--folder", "../x"),
        "evaluate.folder must be one folder name",
    )


@check("export-unknown-run")
def _(world):
    out = world.fresh()
    expect_error(
        ["export-sb3", "nothing-cep0", "--out", world.tmp / "x.zip", "--artifacts", out],
        f"no trained policy in {out / 'policy' / 'nothing-cep0'}",
    )


@check("figures-nothing")
def _(world):
    out = world.fresh()
    expect_error(["figures", "--out", out], f"no artifacts to draw under {out}")


# ------------------------------------------------------------------------------------------ faults, terminal
@check("ctrl-c")
def _(world):
    from ckmtool.pipeline import evaluate

    out = world.fresh()
    original = evaluate.run

    def interrupted(*args, **kwargs):
        from ckmtool.pipeline.support import ensure_writable

        ensure_writable(out / "eval")  # the stage had started its output folder
        raise KeyboardInterrupt

    evaluate.run = interrupted
    try:
        r = invoke(["evaluate", *world.args(out), "--policies", "planner"])
    finally:
        evaluate.run = original
    assert r.exit_code == 130, r.output
    assert r.output.strip() == "interrupted; rerun the same command to resume"
    assert not out.exists()


@check("out-is-a-file")
def _(world):
    out = world.tmp / "a-file"
    out.write_text("I am a file")
    expect_error(["gen-data", *world.args(out), *TINY_DATA], f"output folder {out} is not writable")


@check("library-warning")
def _(world):
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPRegressor

    from ckmtool.pipeline import gen_data

    original = gen_data.run

    def run_with_a_library_warning(*args, **kwargs):
        x = np.random.default_rng(0).normal(size=(50, 2))
        MLPRegressor(hidden_layer_sizes=(4,), max_iter=1, random_state=0).fit(x, x[:, 0])  # warns
        return original(*args, **kwargs)

    gen_data.run = run_with_a_library_warning
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", ConvergenceWarning)  # shown, whatever pytest's filters say
            r = invoke(["gen-data", *world.args(), *TINY_DATA])
    finally:
        gen_data.run = original
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.output.splitlines() if "ConvergenceWarning" in ln]
    assert len(lines) == 1 and lines[0].startswith(
        "warning: sklearn ConvergenceWarning: Stochastic Optimizer"
    )
    assert r.output.rstrip().endswith(lines[0])  # after the stage's own lines, not through its bars


@check("progress-ends-at-total")
def _(world):
    def final(output: str, label: str) -> str:
        found = [ln for ln in output.splitlines() if ln.startswith(label)]
        assert found, output
        return found[-1].split()[-2]  # "<label> <bar> done/total elapsed"

    assert final(world.data_output, "simulating channel") == "1200/1200"
    assert final(world.policy_output, "PPO oracle-cep0 (episodes)") == "2/2"


@check("help-defaults")
def _(world):
    r = invoke(["train-policy", "--params", world.params, "--profile", "small", "--help"])
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert "[default: (40 from params.yaml --profile small)]" in text  # --episodes
    assert "Choices: oracle, los, ckm, pec, os." in text and "Choices: none, potential." in text
    r = invoke(["train-policy", "--params", world.params, "--help"])  # no profile: each profile's value
    assert "[default: (40000 from params.yaml; --profile fast: 2000, small: 40)]" in " ".join(
        r.output.split()
    )
    r = invoke(["evaluate", "--params", world.params, "--help"])
    text = " ".join(r.output.split())
    assert "Accepted: planner, greedy, planner-<knowledge>-cep<k>, greedy-<knowledge>-cep<k>" in text
    assert "train_policy_runs: oracle-cep0, los-cep5," in text


@check("interval-physical-range")
def _(world):
    from ckmtool.evaluation import summarize

    # 9 failures (T_max = 160 s) and one success at 100 s; energy 0 J except one 10 J mission.
    eps = pd.DataFrame(
        {
            "flight_time_s": [160.0] * 9 + [100.0],
            "success": [False] * 9 + [True],
            "energy_j": [0.0] * 9 + [10.0],
            "transmitter_energy_j": [0.0] * 9 + [10.0],
            "failed_attempts": [0] * 10,
            "served": [15] * 10,
        }
    )
    s = summarize(eps, t_max_s=160.0, n_users=15)
    # by hand: capped mean 154, sd 18.974, t(0.975, 9) = 2.2622 -> 154 +- 13.57 = [140.43, 167.57]
    assert s["flight_time_capped_s"] == 154.0
    assert s["flight_time_capped_s_low"] == pytest.approx(140.43, abs=0.01)
    assert s["flight_time_capped_s_high"] == 160.0  # clipped at T_max
    # energy: mean 1, sd 3.162 -> 1 +- 2.262 = [-1.26, 3.26], clipped at 0
    assert s["energy_j_low"] == 0.0 and s["energy_j_high"] == pytest.approx(3.262, abs=0.01)
    assert s["transmitter_energy_j_low"] == 0.0  # both energies are clipped at 0
    assert (s["served_low"], s["served_high"]) == (15.0, 15.0)


# ------------------------------------------------------------------------------------------ the tests
test_case, _test_every_case_has_a_check = RELIABILITY.tests()


def test_every_case_has_a_check():
    _test_every_case_has_a_check()
    assert len(CASES) >= 40


def test_readme_table_is_generated_from_the_cases():
    import sys

    sys.path.insert(0, str(ROOT / "tools"))
    try:
        from readme_blocks import block_text, reliability_table
    finally:
        sys.path.pop(0)
    page = (ROOT / "docs" / "reliability.md").read_text()
    assert block_text(page, "reliability").endswith(
        reliability_table(sorted((ROOT / "tests").glob("test_reliability*.py")))
    )
