"""``dvc.yaml`` against the code: complete code dependencies, real params keys, one list of policy runs.

Each stage's code dependencies are derived, not listed here: the stage module is the one that defines
the ``ckmtool`` sub-command of its ``cmd`` (``stages.cli``), and a static scan of ``import``
statements (function-level imports included) follows every ``ckmtool``/``stages`` module from it.
"""

from __future__ import annotations

import ast
import copy
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from ckmtool.config import SECTIONS, policy_runs, read_params_file, resolve

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ckmtool", "stages")
DVC = yaml.safe_load((ROOT / "dvc.yaml").read_text())
PARAMS = read_params_file(ROOT / "params.yaml")

READS = {
    "gen-data": {
        "base.seed",
        "base.scenario",
        "base.radio.frequency_hz",
        "base.kinematics",
        "base.channel",
        "base.channel_model",
        "base.scene",
        "gen_data",
    },
    "train-ckm": {"base.seed", "base.scenario", "train_ckm"},
    "train-ckm-seed": {"base.seed", "base.scenario", "train_ckm"},
    "train-ckm-damaged": {"base.seed", "base.scenario", "train_ckm"},
    "update-ckm": {"base.seed", "base.scenario", "train_ckm"},
    "eval-ckm": {"base.seed", "base.scenario", "base.radio", "eval_ckm"},
    "train-policy": {"base", "train_policy"},
    "train-policy-seed": {"base", "train_policy"},
    "evaluate": {"base", "evaluate", "train_policy"},
    "figures": set(),
}
"""The params keys each stage's code reads (a section or a sub-section); dvc.yaml must cover them."""


# ---------------------------------------------------------------------- dvc.yaml, expanded
def _lookup(data, dotted: str):
    for key in dotted.split("."):
        data = data[key]
    return data


def _substitute(value, key, item, params=PARAMS):
    if isinstance(value, str):

        def one(m):
            name = m.group(1)
            if name == "key":
                return str(key)
            if name == "item":
                return str(item)
            if name.startswith("item."):
                return str(_lookup(item, name[len("item.") :]))
            return str(_lookup(params, name))

        return re.sub(r"\$\{([^}]+)\}", one, value)
    if isinstance(value, list):
        return [_substitute(v, key, item, params) for v in value]
    if isinstance(value, dict):
        return {
            _substitute(k, key, item, params): _substitute(v, key, item, params) for k, v in value.items()
        }
    return value


def _params_value(value, params=PARAMS):
    """A ``"${params key}"`` string as its value in params.yaml; anything else as it is."""
    if isinstance(value, str) and (m := re.fullmatch(r"\$\{(.+)\}", value)):
        return _lookup(params, m.group(1))
    return value


def _matrix(stage: dict, params=PARAMS):
    """``(name suffix, item)`` of a ``matrix`` stage, as DVC names them: a scalar value as itself, a
    list or mapping value as ``<variable><index>``, joined by ``-``."""
    import itertools

    axes = {var: list(enumerate(_params_value(values, params))) for var, values in stage["matrix"].items()}
    for combo in itertools.product(*axes.values()):
        names = [
            f"{var}{i}" if isinstance(v, (dict, list)) else str(v)
            for var, (i, v) in zip(axes, combo, strict=True)
        ]
        yield "-".join(names), {var: v for var, (_, v) in zip(axes, combo, strict=True)}


def _expanded_stages(params=PARAMS) -> dict[str, tuple[str, dict]]:
    """``{dvc stage name: (stage group, definition)}`` with ``foreach`` and ``matrix`` unrolled as DVC
    does it (with ``params`` as params.yaml)."""
    out = {}
    for group, stage in DVC["stages"].items():
        if "matrix" in stage:
            template = {k: v for k, v in stage.items() if k != "matrix"}
            for key, item in _matrix(stage, params):
                out[f"{group}@{key}"] = (group, _substitute(template, key, item, params))
            continue
        if "foreach" not in stage:
            out[group] = (group, stage)
            continue
        items = stage["foreach"]
        if isinstance(items, str):  # "${params key}"
            items = _lookup(PARAMS, re.fullmatch(r"\$\{(.+)\}", items).group(1))
        pairs = items.items() if isinstance(items, dict) else enumerate(items)
        for key, item in pairs:
            out[f"{group}@{key}"] = (group, _substitute(stage["do"], key, item, params))
    return out


def _with_policy_seeds(seeds) -> dict:
    """params.yaml with ``evaluate.policy_seeds`` = ``seeds`` (the paper profile trains none)."""
    params = copy.deepcopy(PARAMS)
    params["evaluate"]["policy_seeds"] = list(seeds)
    return params


STAGES = _expanded_stages()
"""The stages ``dvc stage list`` shows (params.yaml's top level)."""
FAST_POLICY_SEEDS = list(resolve(PARAMS, "evaluate", profile="fast")[1].policy_seeds)
"""``evaluate.policy_seeds`` of the fast profile: the seed matrix checked even where the top level has none."""
CHECKED = STAGES | _expanded_stages(_with_policy_seeds(FAST_POLICY_SEEDS))
"""Every stage checked below: those of params.yaml, and the training-seed stages with the fast profile's seeds."""


def _paths(entries) -> list[str]:
    """Paths of a deps/outs/metrics list (entries may be ``{path: options}``)."""
    return [next(iter(e)) if isinstance(e, dict) else e for e in entries or []]


def _covers(folder_or_file: str, path: str) -> bool:
    return path == folder_or_file or path.startswith(folder_or_file.rstrip("/") + "/")


# ---------------------------------------------------------------------- imports, statically
sys.path.insert(0, str(ROOT / "tools"))
from dvc_deps import is_code_dep, module_closure, module_file, stage_code_deps, stage_module  # noqa: E402

sys.path.pop(0)


# ---------------------------------------------------------------------- tests
def test_closure_scan_sees_function_level_imports():
    files = module_closure("stages.evaluate")
    assert "ckmtool/report.py" in files  # imported inside report_markdown only
    assert {"ckmtool/__init__.py", "stages/common.py"} <= files


@pytest.mark.parametrize("name", sorted(CHECKED))
def test_code_dependencies_are_exactly_the_import_closure(name):
    """Each stage depends on exactly the files its command imports (no folder, nothing more): editing
    a module marks out of date only the stages that can run it (``python tools/dvc_deps.py --write``)."""
    _, stage = CHECKED[name]
    declared = [d for d in _paths(stage.get("deps")) if is_code_dep(d)]
    assert declared == stage_code_deps(stage["cmd"]), f"dvc.yaml stage {name}: run tools/dvc_deps.py --write"


def test_gen_data_does_not_depend_on_the_map_or_policy_code():
    deps = set(stage_code_deps("ckmtool gen-data"))
    assert not {d for d in deps if d.startswith("ckmtool/ckm/")}
    assert not deps & {
        "ckmtool/policy.py",
        "ckmtool/baselines.py",
        "ckmtool/knowledge.py",
        "ckmtool/env/core.py",
    }


@pytest.mark.parametrize("name", sorted(CHECKED))
def test_code_dependencies_exist(name):
    _, stage = CHECKED[name]
    source = [d for d in _paths(stage.get("deps")) if d.split("/")[0] in PACKAGES]
    assert [d for d in source if not (ROOT / d).exists()] == []


@pytest.mark.parametrize("name", sorted(CHECKED))
def test_artifact_dependencies_are_produced_upstream(name):
    """Every artifact a stage reads is (inside, or a folder of) an output of another stage."""
    _, stage = CHECKED[name]
    outs = {n: _paths(s.get("outs")) + _paths(s.get("metrics")) for n, (_, s) in CHECKED.items() if n != name}
    for dep in _paths(stage.get("deps")):
        if dep.startswith("artifacts/"):
            producers = [
                n for n, paths in outs.items() if any(_covers(o, dep) or _covers(dep, o) for o in paths)
            ]
            assert producers, f"{name}: no stage writes {dep}"


@pytest.mark.parametrize("name", sorted(CHECKED))
def test_params_are_real_keys_and_cover_what_the_stage_reads(name):
    group, stage = CHECKED[name]
    declared = stage.get("params") or []
    for key in declared:
        assert isinstance(key, str), f"{name}: params of other files are not expected ({key!r})"
        try:
            _lookup(PARAMS, key)
        except (KeyError, TypeError):
            pytest.fail(f"{name}: params key {key!r} is not in params.yaml")
    uncovered = sorted(r for r in READS[group] if not any(r == k or r.startswith(f"{k}.") for k in declared))
    assert uncovered == [], f"{name} reads {uncovered} but dvc.yaml does not list them"


def test_every_stage_is_known():
    assert {group for group, _ in CHECKED.values()} == set(READS)


@pytest.mark.parametrize("group", sorted(READS))
def test_reads_include_the_sections_the_stage_resolves(group):
    """Sections named in the stage module's ``load_params``/``resolve`` calls are among its READS."""
    stage = next(s for g, s in CHECKED.values() if g == group)
    path = module_file(stage_module(stage["cmd"]))
    resolved = {
        arg.value
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.Call)
        and getattr(node.func, "id", getattr(node.func, "attr", "")) in ("load_params", "resolve")
        for arg in node.args
        if isinstance(arg, ast.Constant) and arg.value in SECTIONS
    }
    assert resolved <= {r.split(".")[0] for r in READS[group]}


# ---------------------------------------------------------------------- the policy runs, declared once
def test_train_policy_loops_over_the_declared_runs():
    assert DVC["stages"]["train-policy"]["foreach"] == "${train_policy_runs}"
    trained = sorted(n.split("@", 1)[1] for n, (g, _) in STAGES.items() if g == "train-policy")
    assert trained == sorted(policy_runs(PARAMS))
    for name, (_, stage) in STAGES.items():
        if name.startswith("train-policy@"):
            run = name.split("@", 1)[1]
            assert _paths(stage["outs"]) == [f"artifacts/policy/{run}"]


def test_evaluate_flies_every_declared_run():
    """evaluate.policies = the non-learned references, then every run of train_policy_runs in order."""
    learned = [p for p in PARAMS["evaluate"]["policies"] if p.split("-")[0] not in ("planner", "greedy")]
    assert learned == list(policy_runs(PARAMS))


def test_expanded_names_are_dvcs_own():
    """The matrix and foreach expansion above names the stages as ``dvc stage list`` does."""
    dvc = Path(sys.executable).with_name("dvc")
    if not dvc.exists():
        pytest.skip("dvc is not installed beside this python")
    listed = subprocess.run(
        [str(dvc), "stage", "list", "--name-only"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    assert sorted(listed) == sorted(STAGES)


def test_replicate_maps_are_trained_for_every_replicate_seed():
    seeds = PARAMS["eval_ckm"]["replicate_seeds"]
    outs = {o for n, (g, s) in STAGES.items() if g == "train-ckm-seed" for o in _paths(s["outs"])}
    assert outs == {f"artifacts/ckm/{m}-seed{s}" for m in ("robust-cep5", "plain") for s in seeds}


@pytest.mark.parametrize("seeds", [PARAMS["evaluate"]["policy_seeds"], FAST_POLICY_SEEDS])
def test_policy_replicates_are_trained_for_every_policy_seed(seeds):
    """train-policy-seed: every run of train_policy_runs x every seed of evaluate.policy_seeds, each
    writing policy/<run>-seed<s> with --run <run> --train-seed <s> (for the top level's seeds and the fast
    profile's)."""
    stages = _expanded_stages(_with_policy_seeds(seeds))
    replicas = {n: s for n, (g, s) in stages.items() if g == "train-policy-seed"}
    assert len(replicas) == len(policy_runs(PARAMS)) * len(seeds)
    outs = {o for s in replicas.values() for o in _paths(s["outs"])}
    assert outs == {f"artifacts/policy/{run}-seed{s}" for run in policy_runs(PARAMS) for s in seeds}
    for stage in replicas.values():
        words = shlex.split(stage["cmd"])
        run, seed = words[words.index("--run") + 1], words[words.index("--train-seed") + 1]
        assert _paths(stage["outs"]) == [f"artifacts/policy/{run}-seed{seed}"]


def _chain(profile: str, truth_ckm: bool = False):
    sys.path.insert(0, str(ROOT / "tools"))
    import chain

    opts = ["--profile", profile] if profile else []
    return chain.steps(opts, opts, "out", data_profile=profile, policy_profile=profile, truth_ckm=truth_ckm)


@pytest.mark.parametrize("profile", ["", "small", "fast", "fast+city+one-seed"])
def test_the_chain_runs_every_declared_run_and_seed(profile):
    """tools/chain.py (make demo, fast, city): every run of train_policy_runs, with each training seed
    of the profile's evaluate.policy_seeds, and the CKM replicates of eval_ckm.replicate_seeds; evaluate
    waits for all of them and eval-ckm for every CKM."""
    graph = _chain(profile, truth_ckm=True)
    seeds = resolve(PARAMS, "evaluate", profile=profile or None)[1].policy_seeds
    ckm_seeds = resolve(PARAMS, "eval_ckm", profile=profile or None)[1].replicate_seeds
    runs = policy_runs(PARAMS)
    want = {f"train-policy@{r}": (r, None) for r in runs}
    want |= {f"train-policy-seed@{r}-{s}": (r, s) for r in runs for s in seeds}
    policies = {n for n in graph if n.startswith("train-policy")}
    assert policies == set(want)
    for name, (run, seed) in want.items():
        argv = graph[name][0]
        knowledge, cep = runs[run]
        assert argv[argv.index("--knowledge") + 1] == knowledge
        assert float(argv[argv.index("--cep") + 1]) == cep
        if seed is None:
            assert "--train-seed" not in argv
        else:
            assert argv[argv.index("--train-seed") + 1] == str(seed)
    ckms = {n for n in graph if n.startswith("train-ckm-seed")}
    assert ckms == {f"train-ckm-seed@{k}-{s}" for k in ("robust", "plain") for s in ckm_seeds}
    assert policies <= graph["evaluate"][1] and policies <= graph["evaluate-truth-ckm"][1]
    assert ckms | {"train-ckm@robust", "train-ckm@plain"} == graph["eval-ckm"][1]


def test_the_chain_has_the_stages_of_dvc_yaml():
    """The paper profile's chain has DVC's stages (its CKM replicates named by kind, not by matrix index)."""
    kinds = ("robust", "plain")
    names = {
        re.sub(r"^train-ckm-seed@map(\d)-", lambda m: f"train-ckm-seed@{kinds[int(m[1])]}-", n)
        for n in STAGES
    }
    assert set(_chain("")) == names


def test_make_demo_fast_and_city_run_the_chain():
    text = (ROOT / "Makefile").read_text()
    recipe = re.search(r"^define pipeline\n(.*?)^endef", text, re.M | re.S)
    assert recipe and "tools/chain.py" in recipe.group(1)
    for target in ("demo", "fast", "city"):
        body = re.search(rf"^{target}:.*?\n((?:\t.*\n)+)", text, re.M).group(1)
        assert "$(call pipeline," in body, target


# ---------------------------------------------------------------------- make city through DVC
def test_dvc_exp_run_of_a_city_is_make_citys_parameters():
    """``python tools/city.py dvc munich`` prints a ``dvc exp run`` whose ``-S`` flags, applied as DVC
    applies them (each value read as YAML, set at its dotted key of ``params.yaml``), give every
    stage the parameters ``make city`` gives it: the data and map stages those of ``--profile
    city+sionna``, the policy stages those of ``--profile fast+city``, both with the city's scene."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "city.py"), "dvc", "munich"],
        capture_output=True,
        text=True,
        check=True,
    )
    words = shlex.split(out.stdout)
    assert words[:3] == ["dvc", "exp", "run"]
    edited = copy.deepcopy(PARAMS)
    sets = words[3:]
    assert sets[::2] == ["-S"] * (len(sets) // 2)
    for flag in sets[1::2]:
        key, _, text = flag.partition("=")
        *path, last = key.split(".")
        node = edited
        for part in path:
            node = node[part]
        node[last] = yaml.safe_load(text)
    city = {
        "base.scenario.scene_file": "artifacts/city/scene.parquet",
        "base.scenario.size_m": [1000, 950, 750],
    }
    for section, profile in (
        ("gen_data", "city+sionna"),
        ("train_ckm", "city+sionna"),
        ("eval_ckm", "city+sionna"),
        ("train_policy", "fast+city"),
        ("evaluate", "fast+city"),
    ):
        assert resolve(edited, section) == resolve(PARAMS, section, profile=profile, overrides=city), section
