"""A quick, honest command line: hints that run as written, short help that imports nothing heavy,
and the ANN baseline's progress.

The rows of :data:`CASES` join the README's Reliability table (``tests/test_reliability*.py``, in
file-name order). A "run X" hint is checked by pasting it back: the command it names is run through
the CLI as printed and must write into the ``--out`` of the command that failed.
"""

from __future__ import annotations

import shlex
import subprocess
import sys

from cli_args import TINY_DATA
from reliability_support import ROOT, TINY_POLICY, Cases, World, expect_error, invoke

from ckmtool.pipeline.params_doc import known_keys

# fmt: off
CASES = [
    ("hint-repeats-options", "an error that says which command to run (`eval-ckm` missing a replicate map, `evaluate` missing a replicate policy or a run) after `--params P --profile small --out O`", "the hinted command repeats `--params P --profile small --out O`: pasted as printed it trains into O (not a paper-size run into `artifacts/`), and the failing command then runs"),
    ("help-keys", "`<stage> --help-keys`", "the keys `--set` accepts, one a line: key, the first sentence of its docstring, the choices of an enumerated key; exit 0"),
    ("help-short", "`<stage> --help`", "a few kB (the `--set` keys are behind `--help-keys`), every stage under 5 kB"),
    ("help-imports-light", "`ckmtool --help`, `--version`, `<stage> --help`, `--help-keys`", "none of torch, scikit-learn, gymnasium, stable-baselines3, pandas, pyarrow, matplotlib, numba, scipy is imported (well under 1 s; `benchmarks/cli_startup.py`)"),
    ("help-details", "the option texts of `--help`", "an empty list default shows as `''` (`--policy-seeds`), no `[1]` unit on learning rates, `--profile` lists the file's profiles, `train-ckm` names its `--arch` (default `field`, from params.yaml)"),
    ("ann-progress", "`eval-ckm` fitting the ANN baseline (200 epochs)", "a bar `ANN baseline (epochs)` advances every epoch and ends at N/N; the fit runs on one BLAS thread (same weights, ten times faster than two threads on two busy cores)"),
]
# fmt: on
"""``(id, bad input or fault, behaviour)`` of every case; rows of the README's Reliability table."""

RELIABILITY = Cases(CASES)
check = RELIABILITY.check

STAGES = ("gen-data", "train-ckm", "eval-ckm", "train-policy", "evaluate", "validate-world")
"""The stages with ``--set`` (and so ``--help-keys``)."""
ALL_COMMANDS = (*STAGES, "sweep", "figures", "export-sb3")
WITH_PARAMS = (*STAGES, "sweep")
"""The commands with ``--params``."""
HEAVY = (
    "torch",
    "sklearn",
    "gymnasium",
    "stable_baselines3",
    "pandas",
    "pyarrow",
    "matplotlib",
    "numba",
    "scipy",
)
"""What a help or version request must not import."""


def _hint(line: str, stage: str) -> list[str]:
    """The arguments of the backquoted ``ckmtool <stage> ...`` command in an error line."""
    start = line.index(f"`ckmtool {stage} ")
    words = shlex.split(line[start + 1 : line.index("`", start + 1)])
    assert words[:2] == ["ckmtool", stage], line
    return words[1:]


def _options(world: World, out) -> list[str]:
    return ["--params", str(world.params), "--profile", "small", "--out", str(out)]


@check("hint-repeats-options")
def _(world):
    # eval-ckm: the replicate map robust-cep5-seed1 (eval_ckm.replicate_seeds: [1] on the small profile)
    out = world.fresh()
    assert invoke(["gen-data", *world.args(out), *TINY_DATA]).exit_code == 0
    assert invoke(["train-ckm", *world.args(out), "--kind", "robust"]).exit_code == 0
    eval_ckm = ["eval-ckm", *world.args(out), "--methods", "robust", "--ceps", "0,5", "--references", ""]
    line = expect_error(eval_ckm, "needs ckm/robust-cep5-seed1: run `ckmtool train-ckm")
    hinted = _hint(line, "train-ckm")
    assert hinted == ["train-ckm", *_options(world, out), "--kind", "robust", "--train-seed", "1"] + [
        "--name",
        "robust-cep5-seed1",
    ]
    r = invoke(hinted)  # pasted as printed
    assert r.exit_code == 0, r.output
    assert (out / "ckm" / "robust-cep5-seed1" / "model.pt").exists()  # in O, on the small profile
    r = invoke(eval_ckm)
    assert r.exit_code == 0, r.output  # the replicate is the base map retrained with seed 1

    # evaluate: a run that is not trained, and the replicate policy of evaluate.policy_seeds [1]
    out = world.fresh()
    line = expect_error(["evaluate", *world.args(out), "--policies", "oracle-cep0", "--no-dynamic"])
    assert _hint(line, "train-policy") == ["train-policy", *_options(world, out), "--knowledge", "oracle"] + [
        "--cep",
        "0",
    ]
    out, _ = world.policy_copy(out)
    evaluate = [
        "evaluate",
        *world.args(out),
        "--policies",
        "oracle-cep0",
        "--n-episodes",
        "2",
        "--no-dynamic",
    ]
    line = expect_error(evaluate, "needs oracle-cep0-seed1: run `ckmtool train-policy")
    hinted = _hint(line, "train-policy")
    assert hinted[: len(_options(world, out)) + 1] == ["train-policy", *_options(world, out)]
    r = invoke([*hinted, *TINY_POLICY[4:]])  # + the options that trained oracle-cep0, as the hint says
    assert r.exit_code == 0, r.output
    assert (out / "policy" / "oracle-cep0-seed1" / "policy.json").exists()
    r = invoke(evaluate)
    assert r.exit_code == 0, r.output


@check("help-keys")
def _(world):
    for stage in STAGES:
        r = invoke([stage, "--params", world.params, "--help-keys"])
        assert r.exit_code == 0, r.output
        lines = r.output.splitlines()
        keys = [line.split()[0] for line in lines]
        sections = {"evaluate": ("base", "evaluate", "train_policy")}.get(
            stage, ("base", stage.replace("-", "_"))
        )
        assert sorted(keys) == sorted(known_keys(sections)), stage  # every key, one a line
    r = invoke(["eval-ckm", "--help-keys"])
    convention = next(line for line in r.output.splitlines() if line.startswith("eval_ckm.convention "))
    assert "CEP convention" in convention and convention.endswith("Choices: paper, circular, spherical.")
    r = invoke(["eval-ckm", "--help"])
    assert "eval_ckm.ceps_m" not in r.output and "--help-keys" in r.output


@check("help-short")
def _(world):
    for stage in ALL_COMMANDS:
        variants = [[stage, "--help"]]
        if stage in STAGES:  # the defaults of a profile (each profile's value where they differ: above)
            variants.append([stage, "--params", world.params, "--profile", "small", "--help"])
        for args in variants:
            r = invoke(args)
            assert r.exit_code == 0, r.output
            assert len(r.output.encode()) < 5000, (stage, len(r.output))


@check("help-imports-light")
def _(world):
    params = ["--params", str(world.params)]
    commands = [["--help"], ["--version"], *([c, *params, "--help"] for c in WITH_PARAMS)]
    commands += [
        ["figures", "--help"],
        ["export-sb3", "--help"],
        *([s, *params, "--help-keys"] for s in STAGES),
    ]
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from stages.cli import app\n"
        "runner = CliRunner()\n"
        f"for args in {commands!r}:\n"
        "    r = runner.invoke(app, args)\n"
        "    assert r.exit_code == 0, (args, r.output)\n"
        f"    heavy = [m for m in {HEAVY!r} if m in sys.modules]\n"
        "    assert not heavy, (args, heavy)\n"
        "print('light')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=False)
    assert done.returncode == 0 and done.stdout.strip() == "light", done.stdout + done.stderr


@check("help-details")
def _(world):
    def text(*args):
        r = invoke([*args, "--params", world.params, "--help"])
        assert r.exit_code == 0, r.output
        return " ".join(r.output.split())

    evaluate = text("evaluate")
    assert "[default: ('' from params.yaml; --profile fast: 1,2, small: 1)]" in evaluate  # --policy-seeds
    assert (
        "Choices: city, fast, one-seed, sionna, small (the profiles of params.yaml; several join with +"
        in evaluate
    )  # --profile
    train_ckm, train_policy = text("train-ckm"), text("train-policy")
    assert "[1]" not in train_ckm and "[1]" not in train_policy  # --lr, --learning-rate
    assert "--arch" in train_ckm and "[default: (field from params.yaml)]" in train_ckm
    assert "Choices: paper, field." in train_ckm
    summary = " ".join(invoke(["--help"]).output.split())
    assert "residual MLP)" not in summary and "Train a channel knowledge map on the simulated data" in summary


@check("ann-progress")
def _(world):
    from contextlib import contextmanager

    from ckmtool.artifacts import read_table
    from ckmtool.config import read_params_file, resolve
    from ckmtool.pipeline import eval_ckm
    from ckmtool.scene import read_scene

    base, params = resolve(read_params_file(world.params), "eval_ckm", profile="small")
    train_df, _ = read_table(world.data_root / "data" / "pathloss.parquet", schema="pathloss")
    scene = read_scene(world.data_root / "data" / "scene.parquet")
    calls: dict[str, list] = {}

    @contextmanager
    def progress(*tasks):
        updates = []
        for description, total in tasks:
            calls[description] = [(0, total)]
            updates.append(lambda done, total=None, d=description: calls[d].append((done, total)))
        yield updates

    fitted = eval_ckm._fit_baselines(["knn", "ann"], base, params, scene, train_df, progress)
    assert set(fitted) == {"knn", "ann"}
    epochs = calls["ANN baseline (epochs)"]
    n_iter = fitted["ann"].estimator_.regressor_["mlp"].n_iter_
    assert [done for done, _ in epochs[1:-1]] == list(range(1, n_iter + 1))  # one report per epoch
    assert epochs[-1] == (n_iter, n_iter)  # the bar ends at its total, early stop or not
    assert calls["fitting baselines"][-1][0] == 2


test_case, test_every_case_has_a_check = RELIABILITY.tests()
