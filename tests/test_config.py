import dataclasses
import typing
from pathlib import Path

import pytest

from ckmtool.channel import ChannelParams
from ckmtool.config import (
    SECTIONS,
    BaseParams,
    ConfigError,
    GenDataParams,
    build,
    policy_runs,
    read_params_file,
    resolve,
    section_class,
    to_dict,
)
from ckmtool.errors import UserError


def test_project_params_resolve(params_file):
    raw = read_params_file(params_file)
    base, gd = resolve(raw, "gen_data")
    assert base.radio.p_max_dbm == 26.0 and base.scenario.altitude_m == (250.0, 750.0)
    _, small = resolve(raw, "gen_data", profile="small")
    assert small.n_uav_positions < gd.n_uav_positions


def test_overrides_set_single_keys(params_file):
    raw = read_params_file(params_file)
    base, gd = resolve(raw, "gen_data", overrides={"base.seed": 7, "gen_data.n_uav_positions": 33})
    assert base.seed == 7 and gd.n_uav_positions == 33


def test_derived_quantities_are_properties(params_file):
    base, _ = resolve(read_params_file(params_file), "gen_data")
    assert base.radio.noise_w == pytest.approx(10 ** (-134 / 10))  # -104 dBm = 10^-13.4 W


@pytest.mark.parametrize(
    "text, match",
    [
        ("gen_data: {n_uav_positons: 5}\n", "unknown key"),
        ("gen_data: {n_uav_positions: -5}\n", "must be > 0"),
        ("gen_data: {n_uav_positions: many}\n", "expected an integer"),
        ("base: {scenario: {altitude_m: [750, 250]}}\n", "H_min must be < H_max"),
        ("base: {radio: {p_max_dbm: .nan}}\n", "finite"),
        ("base: {scene: {n_buildings: -1}}\n", "n_buildings"),
        ("train_everything: {}\n", "unknown section"),
        ("gen_data: [1, 2\n", "not valid YAML"),
    ],
)
def test_bad_params_are_rejected(tmp_path, text, match):
    p = tmp_path / "params.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        resolve(read_params_file(p), "gen_data")


def test_unknown_profile(params_file):
    with pytest.raises(ConfigError, match="unknown profile"):
        resolve(read_params_file(params_file), "gen_data", profile="huge")


# ---------------------------------------------------------------------- defaults = the paper profile
def _fields(obj, prefix=""):
    """Every leaf field of a (nested) parameter dataclass: ``{"dotted.name": value}``."""
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out.update(_fields(value, f"{prefix}{f.name}."))
        else:
            out[f"{prefix}{f.name}"] = value
    return out


@pytest.mark.parametrize("section", sorted(SECTIONS))
def test_defaults_are_the_paper_profile(params_file, section):
    """Will fail if a default drifts from the top level of params.yaml (or the file from a default)."""
    raw = read_params_file(params_file)
    cls = section_class(section)
    from_file = build(cls, raw[section], section)
    defaults = build(cls, {}, section)
    assert _fields(from_file) == _fields(defaults)
    assert from_file == defaults


def test_params_yaml_spells_out_every_key(params_file):
    """The top level of params.yaml names every field of every section, nested ones included."""
    raw = read_params_file(params_file)

    def missing(cls, data, where):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name not in data:
                yield f"{where}.{f.name}"
            elif dataclasses.is_dataclass(hints[f.name]):
                yield from missing(hints[f.name], data[f.name], f"{where}.{f.name}")

    assert [key for s in SECTIONS for key in missing(section_class(s), raw[s], s)] == []


def test_library_defaults_train_like_the_cli():
    """A library user's CkmTrainConfig() / GenDataParams() is the paper profile (review 2.6)."""
    from ckmtool.ckm.training import CkmTrainConfig

    assert (CkmTrainConfig().epochs, CkmTrainConfig().patience) == (60, 8)
    assert GenDataParams().damaged is True
    assert BaseParams().channel_model == ChannelParams()


# ---------------------------------------------------------------------- nested sections
def test_ckm_architecture_is_nested_and_flattened_for_the_record(params_file):
    from ckmtool.ckm.model import CkmArchitecture

    raw = read_params_file(params_file)
    _, paper = resolve(raw, "train_ckm")
    _, small = resolve(raw, "train_ckm", profile="small")
    assert paper.model.architecture == CkmArchitecture()
    assert small.model.architecture == CkmArchitecture(width=64, n_blocks=2)
    assert (paper.model.arch, small.model.arch) == ("field", "field")
    # a paper-architecture ckm.json (format 1) and its checkpoint fingerprint keep the flat layout,
    # in the old key order
    _, small_paper = resolve(raw, "train_ckm", profile="small", overrides={"train_ckm.model.arch": "paper"})
    record = small_paper.model.record()
    assert "architecture" not in record and record["width"] == 64 and record["n_blocks"] == 2
    assert list(record)[-6:] == [f.name for f in dataclasses.fields(CkmArchitecture)]
    # a paper record has no arch / field keys (the layout before the field architecture existed)
    old_fields = [f.name for f in dataclasses.fields(small_paper.model) if f.name not in ("arch", "field")]
    assert list(record)[:-6] == old_fields[:-1]


def test_channel_model_is_validated_and_recorded(params_file):
    raw = read_params_file(params_file)
    base, _ = resolve(raw, "gen_data", overrides={"base.channel_model.sigma_los_db": 5.0})
    assert base.channel_model == ChannelParams(sigma_los_db=5.0)
    assert to_dict(base)["channel_model"]["sigma_los_db"] == 5.0  # provenance
    assert resolve(raw, "gen_data")[0].channel_model == ChannelParams()  # raw is left untouched
    params_file.write_text(params_file.read_text().replace("    workers: 1 ", "    workers: null "))
    assert resolve(read_params_file(params_file), "gen_data")[0].channel_model.workers is None
    with pytest.raises(ConfigError, match="base.channel_model: shadow_corr_m must be > 0"):
        resolve(raw, "gen_data", overrides={"base.channel_model.shadow_corr_m": 0.0})


# ---------------------------------------------------------------------- cross-field checks
@pytest.mark.parametrize(
    "overrides, match",
    [
        (
            {"base.scene.size_m": [500.0, 500.0, 750.0]},
            r"base.scene.size_m .* must equal base.scenario.size_m",
        ),
        ({"base.scenario.size_m": [2000.0, 2000.0, 750.0]}, r"base.scene.size_m .* must equal"),
        ({"base.radio.p_min_dbm": 30.0}, "p_min_dbm .* must be < p_max_dbm"),
        ({"base.radio.p_max_dbm": -80.0}, "p_min_dbm .* must be < p_max_dbm"),
        ({"base.scenario.altitude_m": [250.0, 250.0]}, "H_min must be < H_max"),
    ],
)
def test_base_cross_field_checks(params_file, overrides, match):
    with pytest.raises(ConfigError, match=match):
        resolve(read_params_file(params_file), "gen_data", overrides=overrides)


def test_scene_and_scenario_size_agree_when_both_change(params_file):
    size = [2000.0, 2000.0, 750.0]
    overrides = {"base.scene.size_m": size, "base.scenario.size_m": size}
    base, _ = resolve(read_params_file(params_file), "gen_data", overrides=overrides)
    assert base.scene.size_m == base.scenario.size_m == tuple(size)


def test_scene_file_needs_no_random_city_size(params_file):
    """With a scene file the random city is unused (the file's size is checked when it is read)."""
    overrides = {"base.scenario.size_m": [500.0, 500.0, 750.0], "base.scenario.scene_file": "city.yaml"}
    base, _ = resolve(read_params_file(params_file), "gen_data", overrides=overrides)
    assert base.scenario.size_m != base.scene.size_m


@pytest.mark.parametrize(
    "section, overrides, match",
    [
        ("train_policy", {"train_policy.convention": "elliptic"}, "train_policy.convention must be one of"),
        ("train_ckm", {"train_ckm.split_fractions": [0.9, 0.0, 0.1]}, "split_fractions must be > 0"),
        ("train_ckm", {"train_ckm.model.architecture.width": 0}, "train_ckm.model.architecture: width"),
        ("train_ckm", {"train_ckm.model.width": 64}, "unknown key"),
    ],
)
def test_section_checks_name_the_key(params_file, section, overrides, match):
    with pytest.raises(ConfigError, match=match):
        resolve(read_params_file(params_file), section, overrides=overrides)


def test_config_error_is_a_user_error():
    assert issubclass(ConfigError, UserError) and issubclass(UserError, ValueError)


# ---------------------------------------------------------------------- the policy runs
def test_policy_runs_are_read_in_order(params_file):
    from ckmtool.knowledge import VARIANTS
    from ckmtool.policy import TrainPolicyParams

    runs = policy_runs(read_params_file(params_file))
    assert list(runs)[:2] == ["oracle-cep0", "los-cep5"]
    for name, (knowledge, cep_m) in runs.items():
        assert knowledge in VARIANTS
        assert TrainPolicyParams(knowledge=knowledge, cep_m=cep_m).run_name == name


@pytest.mark.parametrize(
    "text, match",
    [
        ("train_policy_runs: [pec-cep5]\n", "must map run names"),
        ("train_policy_runs: {pec-cep5: {knowledge: pec}}\n", "exactly the keys"),
        ("train_policy_runs: {pec-cep5: {knowledge: pec, cep: 4}}\n", "must be pec-cep4"),
        ("train_policy_runs: {pec-cep-1: {knowledge: pec, cep: -1}}\n", "cep must be >= 0"),
        ("train_policy_runs: {pec-cep5: {knowledge: pec, cep: five}}\n", "expected a number"),
    ],
)
def test_bad_policy_runs_are_rejected(tmp_path, text, match):
    p = tmp_path / "params.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        read_params_file(p)


def test_a_file_without_runs_has_none(tmp_path):
    p = tmp_path / "params.yaml"
    p.write_text("gen_data: {}\n")
    assert policy_runs(read_params_file(p)) == {}


# ------------------------------------------------------------------------------------------ bounded input
def _bomb(levels: int) -> str:
    """``levels`` levels of ten aliases each: 10^levels values from a few hundred bytes."""
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    "text, match",
    [
        (_bomb(9), r"x\.yaml line 2: YAML aliases \(\*a0\) are not accepted"),
        ("base:\n  seed: 1\n  seed: 2\n", r"x\.yaml line 3: duplicate key 'seed' \(first at line 2\)"),
        ("{a: 1, b: 2, a: 3}\n", r"line 1: duplicate key 'a' \(first at line 1\)"),
        ("[" * 100 + "]" * 100, "nested deeper than 64 levels"),
        ("a: " + "1" * 5000 + "\n", r"x\.yaml: cannot read a value \(Exceeds the limit"),
        ("a: [1, 2\n", r"x\.yaml is not valid YAML: while parsing a flow sequence \(line 2\)"),
        ("!!python/object:os.system 1\n", "could not determine a constructor"),
    ],
)
def test_yaml_inputs_that_cost_more_than_they_say_are_refused(text, match):
    from ckmtool import yamlio

    with pytest.raises(yamlio.YamlInputError, match=match):
        yamlio.load_text(text, "x.yaml")


def test_yaml_loader_reads_the_project_files_as_safe_load_does(params_file):
    import yaml

    from ckmtool import yamlio

    root = Path(__file__).resolve().parents[1]
    files = [params_file, root / "dvc.yaml", *sorted((root / "sweeps").glob("*.yaml"))]
    assert len(files) > 2
    for path in files:
        assert yamlio.load_file(path) == yaml.safe_load(path.read_text()), path
    assert yamlio.load_text("a: &x 1\nb: 2\n", "x") == {"a": 1, "b": 2}  # an anchor alone is inert
    assert yamlio.load_text("\ufeffa: 1\n", "x") == {"a": 1}


def test_yaml_files_not_utf8_or_too_large_are_one_line(tmp_path):
    from ckmtool import yamlio

    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"base:\n  seed: \xff\xfe\n")
    with pytest.raises(ConfigError, match=rf"^{bad} is not UTF-8 text \(byte 14\)$"):
        read_params_file(bad)
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * yamlio.MAX_BYTES + "\n")
    with pytest.raises(ConfigError, match="is larger than 1 MiB"):
        read_params_file(big)


def test_short_repr_never_renders_a_huge_value():
    from ckmtool.config import short_repr

    assert short_repr("ten") == "'ten'" and short_repr([1, 2]) == "[1, 2]" and short_repr((1,)) == "(1,)"
    for huge in ("x" * 10**7, list(range(10**6)), {"a": [[1] * 1000] * 1000}, 10**4000):
        text = short_repr(huge)
        assert len(text) <= 80 and text.endswith("..."), text


def test_messages_quote_a_short_prefix_of_a_huge_value(params_file):
    raw = read_params_file(params_file)
    with pytest.raises(ConfigError) as exc:
        resolve(raw, "gen_data", overrides={"gen_data.n_uav_positions": "x" * 10**6})
    assert len(str(exc.value)) < 200 and "expected an integer, got 'xxx" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        resolve(raw, "gen_data", overrides={"gen_data.n_uav_positions": [[0] * 1000] * 1000})
    assert len(str(exc.value)) < 200


def test_bounds_name_real_keys_and_the_defaults_lie_within_them(params_file):
    from ckmtool.config import BOUNDS
    from ckmtool.pipeline.params_doc import known_keys

    known = known_keys(tuple(SECTIONS))
    assert set(BOUNDS) <= set(known), set(BOUNDS) - set(known)
    raw = read_params_file(params_file)
    for section in SECTIONS:  # the project's file and each of its profiles resolve within the bounds
        for profile in (None, *raw["profiles"]):
            resolve(raw, section, profile=profile)


@pytest.mark.parametrize(
    "section, key, value, match",
    [
        ("gen_data", "base.channel_model.shadow_features", 10**9, "shadow_features must be <= 16384"),
        ("gen_data", "base.channel_model.workers", 10**6, "workers must be <= 1024"),
        ("gen_data", "base.scene.n_buildings", 10**6, "n_buildings must be <= 1000"),
        ("gen_data", "gen_data.users_per_batch", 10**9, "users_per_batch must be <= 10000"),
        ("train_policy", "train_policy.n_envs", 10**5, "train_policy.n_envs must be <= 4096, got 100000"),
        ("train_policy", "train_policy.net_arch_pi", [64, 10**9], r"net_arch_pi\[1\] must be <= 8192"),
        ("train_policy", "train_policy.net_arch_vf", [8] * 100, "net_arch_vf must have at most 64 entries"),
        ("train_ckm", "train_ckm.model.batch_size", 10**9, "batch_size must be <= 1048576"),
        ("train_ckm", "train_ckm.model.architecture.width", 10**9, "width must be <= 8192"),
        ("train_ckm", "train_ckm.model.field.grid_cells_m", [0.01], "hold 40,000,800,004 values"),
        ("eval_ckm", "eval_ckm.ceps_m", [0.0] * 5000, "ceps_m must have at most 1000 entries"),
        ("evaluate", "evaluate.batch", 10**6, "evaluate.batch must be <= 4096"),
        ("validate_world", "validate_world.n_pairs", 10**12, "n_pairs must be <= 10000000"),
    ],
)
def test_resource_parameters_far_out_of_range_are_refused(params_file, section, key, value, match):
    with pytest.raises(ConfigError, match=match):
        resolve(read_params_file(params_file), section, overrides={key: value})


def test_a_rollout_too_large_for_memory_is_refused(params_file):
    raw = read_params_file(params_file)
    with pytest.raises(ConfigError, match="a roll-out of n_envs x n_steps = 4096 x 100000"):
        resolve(raw, "train_policy", overrides={"train_policy.n_envs": 4096, "train_policy.n_steps": 100_000})


def test_bounds_are_in_the_field_docstrings():
    """The field docstrings of the sections defined here state their bound (--help shows it)."""
    from ckmtool.config import BOUNDS
    from ckmtool.pipeline.params_doc import section_keys

    documented = dict(section_keys("gen_data")) | dict(section_keys("eval_ckm")) | dict(section_keys("base"))
    for key in ("base.scenario.n_users", "base.kinematics.t_max_slots", "base.channel_model.shadow_features"):
        assert f"at most {BOUNDS[key].most}" in documented[key], key
    for key in ("gen_data.users_per_batch", "eval_ckm.knn_neighbors", "eval_ckm.reference_draws"):
        assert f"at most {BOUNDS[key].most}" in documented[key], key


def test_resolver_validates_the_layers_once_and_resolves_like_resolve(params_file):
    from ckmtool.config import resolver

    raw = read_params_file(params_file)
    apply = resolver(raw, "train_policy", profile="small")
    for overrides in ({}, {"train_policy.seed": 3}, {"base.seed": 5, "train_policy.cep_m": 1.0}):
        assert apply(overrides) == resolve(raw, "train_policy", profile="small", overrides=overrides)
    assert raw == read_params_file(params_file)  # nothing written back into the raw mapping


def test_each_flag_is_one_entry_of_its_section_table():
    """A key's flag is declared once, in the FLAGS table of its section's module: each stage shows it
    with the first sentence of the key's docstring; --seed is base.seed on every stage, a training
    seed is --train-seed."""
    import typer

    from ckmtool.pipeline.params_doc import flags, section_keys
    from stages.cli import app

    commands = typer.main.get_command(app).commands
    stages = {
        "gen-data": "gen_data",
        "train-ckm": "train_ckm",
        "eval-ckm": "eval_ckm",
        "train-policy": "train_policy",
        "evaluate": "evaluate",
        "validate-world": "validate_world",
    }
    for name, section in stages.items():
        command = commands[name]
        options = {p.name: p for p in command.params}
        documented = dict(section_keys("base")) | dict(section_keys(section))
        for flag in (*flags("base"), *flags(section)):
            option = options[flag.name]
            assert flag.flag in option.opts and command.callback.flags[flag.name] == flag.key, name
            assert documented[flag.key].split(" [")[0].replace("``", "") in option.help, (name, flag.key)
        assert options["seed"].opts == ["--seed"] and command.callback.flags["seed"] == "base.seed", name
    for name in ("train-ckm", "train-policy"):
        assert commands[name].callback.flags["train_seed"] == f"{stages[name]}.seed"
    export = {opt for p in commands["export-sb3"].params for opt in p.opts}
    assert "--train-seed" in export and "--seed" not in export


def test_profiles_combine_left_to_right(params_file):
    """``fast+city``: the fast profile's training and the city's street-level users; the same key in
    two profiles takes the later one's value."""
    raw = read_params_file(params_file)
    base, policy = resolve(raw, "train_policy", profile="fast+city")
    _, fast = resolve(raw, "train_policy", profile="fast")
    assert policy == fast and base.scenario.user_height_m == (1.5, 1.5)
    paper_base, _ = resolve(raw, "train_policy")
    assert paper_base.scenario.user_height_m == (0.0, 250.0)
    raw["profiles"]["low"] = {"base": {"scenario": {"user_height_m": [0.5, 0.5]}}}
    assert resolve(raw, "gen_data", profile="city+low")[0].scenario.user_height_m == (0.5, 0.5)
    assert resolve(raw, "gen_data", profile="low+city")[0].scenario.user_height_m == (1.5, 1.5)
    with pytest.raises(ConfigError, match="unknown profile 'huge'"):
        resolve(raw, "gen_data", profile="fast+huge")


def test_every_sionna_ray_budget_is_the_backends_default():
    """The map package may not import the world (ckmtool.channel), so eval-ckm's Sionna ray budget is
    a literal of its own: it, gen-data's and validate-world's are the backend's default."""
    from ckmtool.channel.sionna_backend import SionnaSettings
    from ckmtool.ckm.params import EvalCkmParams
    from ckmtool.config import GenDataParams
    from ckmtool.world_validation import ValidateWorldParams

    want = SionnaSettings().samples_per_src
    assert EvalCkmParams().sionna_samples_per_src == want
    assert GenDataParams().sionna_samples_per_src == want
    assert ValidateWorldParams().samples_per_src == want
