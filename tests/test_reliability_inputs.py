"""Bounded inputs: hostile YAML, resource parameters far outside sense, huge sweeps and Ray's side
effects, one case each (rows of the README's Reliability table, after ``tests/test_reliability.py``).

Every case that used to hang or exhaust the memory is timed: it must end within a few seconds, with
one ``error:`` line and no output folder.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from contextlib import contextmanager

import pytest
import yaml
from reliability_support import ROOT, SCENE_HEAD, Cases, World, expect_error, invoke

# fmt: off
CASES = [
    ("params-alias-bomb", "params.yaml holding nine levels of ten YAML aliases (10^9 values from 700 bytes)", "refused at the first alias, in well under a second: `error: <path> line N: YAML aliases (*a0) are not accepted; write the value out`, exit 2; no output folder"),
    ("set-alias-bomb", "a `--set` value of seven levels of ten aliases", "`error: --set <key>: YAML aliases (*a0) are not accepted; ...` (one short line), exit 2"),
    ("params-duplicate-key", "a key written twice in one mapping of params.yaml", "`error: <path> line 3: duplicate key 'seed' (first at line 2)`, exit 2 (PyYAML alone keeps the last one silently)"),
    ("scene-duplicate-key", "a key written twice in a scene file", "`error: scene file <path> line 3: duplicate key 'seed' (first at line 2)`, exit 2"),
    ("params-not-utf8", "params.yaml with bytes that are not UTF-8", "`error: <path> is not UTF-8 text (byte N)`, exit 2; no output folder"),
    ("params-too-large", "a params file larger than 1 MiB", "`error: <path> is larger than 1 MiB, the most a YAML input may be`, exit 2, before it is parsed"),
    ("params-too-deep", "a value nested 100 levels deep", "`error: <path> line 1: nested deeper than 64 levels`, exit 2"),
    ("value-huge-quoted-short", "a 500 kB string where a number belongs", "the message quotes an 80-character prefix: `error: gen_data.n_uav_positions: expected an integer, got 'xxx...`, exit 2"),
    ("resource-out-of-range", "`shadow_features`, `--n-envs`, a CKM width, `evaluate.batch` far above any real use (10^5 to 10^9)", "refused before any work, one line each: `error: train_policy.n_envs must be <= 4096, got 100000`, exit 2; no output folder"),
    ("grid-too-fine", "field-CKM grid cells of 1 cm over a 1 km scene (4 x 10^10 learned values)", "`error: train_ckm.model.field: grids of cells [0.01] m x 4 features over a 1000 m x 1000 m scene hold 40,000,800,004 values, more than 134,217,728 (MAX_GRID_VALUES): ...`, exit 2"),
    ("threads-too-many", "`--threads 100000`", "`error: --threads must be <= 1024, got 100000`, exit 2, before torch is asked"),
    ("sweep-huge", "a sweep spec of six axes x 100 values (10^12 trials)", "counted, not made, in about a second: `error: sweep <name>: 100 x 100 x 100 x 100 x 100 x 100 grid values give 1,000,000,000,000 trials, more than 10,000 (--max-trials 10000): ...`, exit 2; no output folder"),
    ("sweep-count-at-once", "a sweep of 10 000 trials", "its progress bar, `sweep <name>: checking 10,000 trials`, shows before any trial is checked and ticks after the first (the trials are checked at ~1-3 ms each, then run), all within seconds"),
    ("ray-unreachable", "`sweep --engine ray --address 127.0.0.1:1` (no cluster there)", "within seconds, before anything is written: `error: cannot reach the Ray cluster at 127.0.0.1:1 (Connection refused): start it (ray start --head) or fix --address / RAY_ADDRESS`, exit 2 (not Ray's token-authentication message)"),
    ("ray-local-quiet", "`--engine ray` without a cluster (a local Ray instance)", "no INFO lines, and nothing written into HOME: Ray's token and session files live in the instance's temporary folder, removed afterwards"),
]
# fmt: on
"""``(id, bad input or fault, behaviour)`` of every case; rows of the README's Reliability table."""

RELIABILITY = Cases(CASES)
check = RELIABILITY.check

FAST_S = 5.0
"""The most a refused hostile input may take in-process (each was measured well under one second;
the margin is for a busy 2-core machine)."""


@contextmanager
def within(seconds: float):
    start = time.monotonic()
    yield
    took = time.monotonic() - start
    assert took < seconds, f"took {took:.1f} s, more than {seconds} s"


def _bomb(levels: int, indent: str = "") -> str:
    lines = [indent + 'a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [indent + f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


def _gen(world: World, params, *extra):
    out = world.fresh()
    return ["gen-data", "--params", params, "--out", out, *extra], out


# ------------------------------------------------------------------------------------------ YAML
@check("params-alias-bomb")
def _(world):
    params = world.params_file("gen_data:\n  n_uav_positions: 100\nprofiles:\n  bomb:\n" + _bomb(9, "    "))
    args, out = _gen(world, params)
    with within(FAST_S):
        expect_error(args, f"{params} line 6: YAML aliases (*a0) are not accepted")
    assert not out.exists()


@check("set-alias-bomb")
def _(world):
    value = "[" + ", ".join(["&a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol, lol]", *["*a0"] * 9]) + "]"
    for level in range(1, 7):  # seven levels: 10^7 values
        value = f"[&a{level} {value}, " + ", ".join([f"*a{level}"] * 9) + "]"
    with within(FAST_S):
        line = expect_error(
            ["gen-data", *world.args(), "--set", f"gen_data.n_uav_positions={value}"],
            "--set gen_data.n_uav_positions: YAML aliases (*a0) are not accepted",
        )
    assert len(line) < 200


@check("params-duplicate-key")
def _(world):
    params = world.params_file("base:\n  seed: 1\n  seed: 2\n")
    expect_error(_gen(world, params)[0], f"{params} line 3: duplicate key 'seed' (first at line 2)")


@check("scene-duplicate-key")
def _(world):
    path = world.scene_file(SCENE_HEAD + "seed: 1\n")
    expect_error(
        ["gen-data", *world.args(), "--scene", path, "--n-uav-positions", "20", "--no-damaged"],
        f"scene file {path} line 3: duplicate key 'seed' (first at line 2)",
    )


@check("params-not-utf8")
def _(world):
    params = world.params_file("")
    params.write_bytes(b"gen_data:\n  n_uav_positions: 100 # \xe9t\xe9\n")
    args, out = _gen(world, params)
    expect_error(args, f"{params} is not UTF-8 text (byte 35)")
    assert not out.exists()


@check("params-too-large")
def _(world):
    params = world.params_file("gen_data: {}\n" + "#" * (2 * 2**20) + "\n")
    with within(FAST_S):
        expect_error(_gen(world, params)[0], f"{params} is larger than 1 MiB")


@check("params-too-deep")
def _(world):
    params = world.params_file("gen_data: " + "[" * 100 + "]" * 100 + "\n")
    expect_error(_gen(world, params)[0], f"{params} line 1: nested deeper than 64 levels")


@check("value-huge-quoted-short")
def _(world):
    params = world.params_file(yaml.safe_dump({"gen_data": {"n_uav_positions": "x" * 500_000}}))
    with within(FAST_S):
        line = expect_error(_gen(world, params)[0], "gen_data.n_uav_positions: expected an integer, got 'xxx")
    assert len(line) < 200 and line.endswith("...")


# ------------------------------------------------------------------------------------------ resource bounds
@check("resource-out-of-range")
def _(world):
    policy = ["--knowledge", "oracle", "--cep", "0"]
    for args, fragment in [
        (
            ["gen-data", "--set", "base.channel_model.shadow_features=1000000000"],
            "shadow_features must be <= 16384",
        ),
        (["gen-data", "--set", "gen_data.users_per_batch=1000000000"], "users_per_batch must be <= 10000"),
        (["train-policy", *policy, "--n-envs", "100000"], "train_policy.n_envs must be <= 4096, got 100000"),
        (
            ["train-policy", *policy, "--set", "train_policy.net_arch_pi=[1000000000]"],
            "net_arch_pi[0] must be <= 8192",
        ),
        (["train-ckm", "--set", "train_ckm.model.architecture.width=1000000000"], "width must be <= 8192"),
        (
            ["evaluate", "--policies", "planner", "--set", "evaluate.batch=1000000"],
            "evaluate.batch must be <= 4096",
        ),
    ]:
        out = world.fresh()
        with within(FAST_S):
            expect_error([args[0], *world.args(out), *args[1:]], fragment)
        assert not out.exists()


@check("grid-too-fine")
def _(world):
    expect_error(
        ["train-ckm", *world.args(), "--set", "train_ckm.model.field.grid_cells_m=[0.01]"],
        "train_ckm.model.field: grids of cells [0.01] m x 4 features over a 1000 m x 1000 m scene "
        "hold 40,000,800,004 values, more than 134,217,728 (MAX_GRID_VALUES)",
    )


@check("threads-too-many")
def _(world):
    expect_error(["evaluate", *world.args(), "--threads", "100000"], "--threads must be <= 1024, got 100000")


# ------------------------------------------------------------------------------------------ sweeps
KEYS = ["train_policy.seed", "evaluate.layout_seed", "base.seed", "train_policy.n_epochs"]
KEYS += ["evaluate.n_episodes", "train_policy.dagger_rounds"]


def _spec(world: World, n_axes: int, n_values: int):
    world.n += 1
    path = world.tmp / f"grid{world.n}.yaml"
    grid = {k: list(range(1, n_values + 1)) for k in KEYS[:n_axes]}
    path.write_text(yaml.safe_dump({"kind": "policy", "profile": "small", "grid": grid}))
    return path


@check("sweep-huge")
def _(world):
    path, out = _spec(world, 6, 100), world.fresh()
    with within(FAST_S):
        expect_error(
            ["sweep", path, "--params", world.params, "--out", out],
            f"sweep {path.stem}: 100 x 100 x 100 x 100 x 100 x 100 grid values give 1,000,000,000,000 trials, "
            "more than 10,000 (--max-trials 10000)",
        )
    assert not out.exists()


@check("sweep-count-at-once")
def _(world):
    import ckmtool.sweep
    import stages.sweep

    path, out, seen, resolved = _spec(world, 2, 100), world.fresh(), [], [0]
    stage_params = ckmtool.sweep._stage_params

    def counting(*args, **kwargs):  # one call per trial checked
        resolved[0] += 1
        return stage_params(*args, **kwargs)

    @contextmanager
    def progress(*tasks):  # the stage's progress bars, recorded; the first tick stops the sweep
        seen.append((resolved[0], tasks))

        def update(done, total=None):
            seen.append((resolved[0], done))
            raise KeyboardInterrupt

        yield [update for _ in tasks]

    mp = pytest.MonkeyPatch()
    mp.setattr(stages.sweep, "progress_bars", progress)
    mp.setattr(ckmtool.sweep, "_stage_params", counting)
    try:
        with within(FAST_S):
            r = invoke(["sweep", path, "--params", world.params, "--out", out])
    finally:
        mp.undo()
    assert r.exit_code == 130, r.output
    # the count and the bar come before any trial is checked; the first tick after the first trial
    # (not after the whole grid is expanded)
    (before_bar, tasks), (before_tick, done) = seen
    assert tasks == ((f"sweep {path.stem}: checking 10,000 trials", 10_000),) and done == 1
    assert (before_bar, before_tick) == (0, 1), seen
    assert not out.exists()


# ------------------------------------------------------------------------------------------ Ray
def _needs_ray():
    if importlib.util.find_spec("ray") is None:
        pytest.skip("Ray is not installed (pip install 'ckmtool[ray]')")


@check("ray-unreachable")
def _(world):
    _needs_ray()
    path, out = _spec(world, 1, 2), world.fresh()
    mp = pytest.MonkeyPatch()
    mp.delenv("RAY_ADDRESS", raising=False)
    try:
        with within(FAST_S):
            expect_error(
                ["sweep", path, "--params", world.params, "--out", out, "--engine", "ray"]
                + ["--address", "127.0.0.1:1"],
                "cannot reach the Ray cluster at 127.0.0.1:1 (",
                "start it (ray start --head) or fix --address / RAY_ADDRESS",
            )
    finally:
        mp.undo()
    assert not out.exists()


RAY_SCRIPT = """
import os
from ckmtool.sweep import RayEngine
home = os.environ["HOME"]
rows = sorted(RayEngine(num_cpus=1).map(lambda x: 2 * x, [1, 2]))
assert os.environ["HOME"] == home and "RAY_AUTH_TOKEN_PATH" not in os.environ
print(rows)
"""


@check("ray-local-quiet")
def _(world):
    """In a fresh process (Ray reads its environment at import) with a HOME of its own: the output is
    the script's line alone, and HOME is left empty (no ``~/.ray/auth_token``)."""
    _needs_ray()
    world.n += 1
    home = world.tmp / f"home{world.n}"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(HOME=str(home), PYTHONPATH=str(ROOT))
    r = subprocess.run(
        [sys.executable, "-c", RAY_SCRIPT],
        env=env,
        cwd=world.tmp,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[(0, 2), (1, 4)]" and r.stderr.strip() == "", (r.stdout, r.stderr)
    assert list(home.iterdir()) == []
    home.rmdir()  # the case's own HOME, empty as it was made


# ------------------------------------------------------------------------------------------ the tests
test_case, test_every_case_has_a_check = RELIABILITY.tests()
