"""Nothing of the user's is ever deleted: output names stay inside the artifacts root, a failing stage
removes only what it made, a linked output folder is refused, an unusable root is one error line.

The rows of :data:`CASES` join the README's Reliability table (``tests/test_reliability*.py``, in
file-name order). Below the table, :func:`test_every_path_key_is_classified` derives every
path-valued option of every command and every string key of every ``params.yaml`` section, so a
new one cannot be missed, and :func:`test_hostile_names_touch_nothing` feeds each folder-valued
one the hostile forms (``/abs/x``, ``..``, ``../x``, ``../../x``, ``a/../../x``, a symbolic link
inside the root pointing outside).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import typing
from pathlib import Path

import pytest
import typer.main
from cli_args import ONE_SEED, TINY_DATA, small
from reliability_support import TINY_POLICY, Cases, World, expect_error, invoke

from ckmtool.artifacts import is_temp_name
from ckmtool.errors import UserError
from stages.cli import app

# fmt: off
CASES = [
    ("ckm-name-absolute", "`train-ckm --name /abs/V`, V a folder of the user's", "refused before any work: `error: train-ckm --name must be one folder name (letters, digits, '_', '.', '-'), got '/abs/V'`, exit 2; V and its files untouched"),
    ("ckm-name-into-data", "`train-ckm --name ../data`", "refused the same way, exit 2; `data/scene.parquet` and `pathloss.parquet` untouched, no `ckm/` folder left"),
    ("ckm-name-outside-root", "`train-ckm --name ../../x` (and `a/../../x`)", "refused the same way, exit 2; nothing written outside the root"),
    ("ckm-name-dot-dot", "`train-ckm --name ..`", "`error: train-ckm --name must be one folder name (...), got '..'`, exit 2 (no raw `[Errno 16]`)"),
    ("ckm-name-link-outside", "`<out>/ckm/<name>` (or `<out>/ckm`) is a symbolic link to a folder outside the root", "refused before any work: `error: train-ckm --name <out>/ckm/<name> is a symbolic link (to <folder>): a stage replaces its output folder whole and never writes through a link; ...` (`error: train-ckm --name 'ckm/<name>' leads outside the artifacts root <out> through the symbolic link <out>/ckm -> <folder>`), exit 2; the folder it points to untouched"),
    ("failure-keeps-foreign-folders", "a stage fails while another process makes an empty folder under `--out`", "the error line, exit 2; only the empty folders the stage made itself are removed: the other process's folder and the user's own empty folders stay"),
    ("ctrl-c-keeps-foreign-folders", "Ctrl-C while another process makes an empty folder under `--out`", "`interrupted; rerun the same command to resume`, exit 130; only the folders the stage made are removed"),
    ("data-is-a-link", "`<out>/data` is a symbolic link (a sweep trial's layout: data/ linked from the base artifacts) and `gen-data` runs there", "refused before any work: `error: gen-data output folder <out>/data is a symbolic link (to <base>/data): a stage replaces its output folder whole and never writes through a link; ...`, exit 2; the base data untouched, no `.data.tmp-` entry"),
    ("out-is-fs-root", "`--out /` (or a link to it), any stage", "`error: the artifacts root (--out) must not be the file-system root /: choose a folder of its own`, exit 2; nothing made"),
    ("out-unwritable", "`--out` where no folder can be made (under `/proc`, under a file)", "`error: output folder <out> is not writable (...)`, exit 2; no folder left behind"),
]
# fmt: on
"""``(id, bad input or fault, behaviour)`` of every case; rows of the README's Reliability table."""

RELIABILITY = Cases(CASES)
check = RELIABILITY.check


# ------------------------------------------------------------------------------------------ helpers
def snapshot(*folders: Path) -> dict[str, tuple]:
    """Every entry under ``folders`` (themselves included): kind and content (files by hash, links by
    target), so that any change, addition or removal shows."""
    out: dict[str, tuple] = {}
    for top in folders:
        if not top.exists() and not top.is_symlink():
            out[str(top)] = ("absent",)
            continue
        out[str(top)] = ("link", os.readlink(top)) if top.is_symlink() else ("dir",)
        if top.is_symlink():
            continue
        for here, dirs, files in os.walk(top):
            for name in dirs + files:
                path = Path(here) / name
                if path.is_symlink():
                    out[str(path)] = ("link", os.readlink(path))
                elif path.is_dir():
                    out[str(path)] = ("dir",)
                else:
                    out[str(path)] = ("file", hashlib.sha256(path.read_bytes()).hexdigest())
    return out


def assert_tidy(*folders: Path, empty_ok: tuple[Path, ...] = ()) -> None:
    """No staging entry (``.tmp-``, ``.old-``) and no empty folder but ``empty_ok`` under ``folders``;
    then the ``empty_ok`` folders, which the case made on purpose (the user's, another process's), are
    removed, so that the every-case check of leftovers sees only what the runs left."""
    for top in folders:
        if not top.is_dir() or top.is_symlink():
            continue
        for here, dirs, files in os.walk(top):
            for name in dirs + files:
                assert not is_temp_name(name) and ".tmp-" not in name, Path(here) / name
            if not dirs and not files:
                assert Path(here) in empty_ok, f"empty folder left behind: {here}"

    def inside(folder: Path) -> bool:
        return any(folder == top or top in folder.parents for top in folders)

    for folder in sorted(empty_ok, key=lambda p: len(p.parts), reverse=True):
        while inside(folder) and folder.is_dir() and not folder.is_symlink() and not any(folder.iterdir()):
            folder.rmdir()  # and a parent that held only it (ckm/ around another process's map, the root)
            folder = folder.parent


def root_with_data(world: World) -> Path:
    """A new artifacts root holding a copy of the tiny data set and a file of the user's."""
    out = world.fresh()
    shutil.copytree(world.data_root / "data", out / "data")
    (out / "notes.txt").write_text("the user's own notes")
    return out


def users_folder(world: World) -> Path:
    """A folder of the user's outside every root: a file and a sub-folder."""
    world.n += 1
    folder = world.tmp / f"users{world.n}"
    (folder / "sub").mkdir(parents=True)
    (folder / "important.txt").write_text("precious")
    return folder


# ------------------------------------------------------------------------------------------ train-ckm --name
@check("ckm-name-absolute")
def _(world):
    out, victim = root_with_data(world), users_folder(world)
    before = snapshot(out, victim)
    expect_error(
        ["train-ckm", *world.args(out), "--name", victim],
        "train-ckm --name must be one folder name",
        repr(str(victim)),
    )
    assert snapshot(out, victim) == before
    assert_tidy(out, victim, empty_ok=(victim / "sub",))


@check("ckm-name-into-data")
def _(world):
    out = root_with_data(world)
    before = snapshot(out)
    expect_error(["train-ckm", *world.args(out), "--name", "../data"], "got '../data'")
    assert snapshot(out) == before and not (out / "ckm").exists()
    assert_tidy(out)


@check("ckm-name-outside-root")
def _(world):
    out = root_with_data(world)
    before, listing = snapshot(out), sorted(os.listdir(world.tmp))
    for name in ("../../x", "a/../../x", "../x"):
        expect_error(["train-ckm", *world.args(out), "--name", name], f"got {name!r}")
    assert snapshot(out) == before and sorted(os.listdir(world.tmp)) == listing
    assert not (world.tmp / "x").exists() and not (world.tmp.parent / "x").exists()
    assert_tidy(out)


@check("ckm-name-dot-dot")
def _(world):
    out = root_with_data(world)
    before = snapshot(out)
    line = expect_error(["train-ckm", *world.args(out), "--name", ".."], "train-ckm --name", "got '..'")
    assert "Errno" not in line
    assert snapshot(out) == before
    assert_tidy(out)


@check("ckm-name-link-outside")
def _(world):
    out, victim = root_with_data(world), users_folder(world)
    (out / "ckm").mkdir()
    (out / "ckm" / "mine").symlink_to(victim, target_is_directory=True)
    (out / "ckm" / "real").mkdir()
    (out / "ckm" / "alias").symlink_to(out / "ckm" / "real", target_is_directory=True)  # inside the root
    linked = root_with_data(world)  # the whole ckm/ folder a link out of the root
    (linked / "ckm").symlink_to(victim, target_is_directory=True)
    before = snapshot(out, linked, victim)
    expect_error(
        ["train-ckm", *world.args(out), "--name", "mine"],
        f"train-ckm --name {out / 'ckm' / 'mine'} is a symbolic link (to {victim})",
        "never writes through a link",
    )
    expect_error(
        ["train-ckm", *world.args(out), "--name", "alias"], "is a symbolic link", "never writes through"
    )
    expect_error(
        ["train-ckm", *world.args(linked), "--name", "robust-cep5"],
        f"train-ckm --name 'ckm/robust-cep5' leads outside the artifacts root {linked} through the "
        f"symbolic link {linked / 'ckm'} -> {victim}",
    )
    assert snapshot(out, linked, victim) == before
    assert_tidy(out, linked, victim, empty_ok=(victim / "sub", out / "ckm" / "real"))


# ------------------------------------------------------------------------------------------ cleanup
def _fail_meanwhile(world: World, out: Path, fault: BaseException):
    """train-ckm on ``out`` whose data loading first makes folders as another process would (plain
    ``os.mkdir``, not the stage's helpers), then raises ``fault``."""
    from ckmtool.pipeline import train_ckm

    original = train_ckm.load_dataset

    def failing(*args, **kwargs):
        os.mkdir(out / "ckm" / "other-map")  # inside the folder the stage made (ckm/)
        os.mkdir(out / "foreign")
        raise fault

    train_ckm.load_dataset = failing
    try:
        return invoke(["train-ckm", *world.args(out)])
    finally:
        train_ckm.load_dataset = original


def _check_kept(world: World, fault: BaseException, code: int, line: str) -> None:
    out = world.fresh()  # the user's root, with an empty folder of the user's
    (out / "mine-empty").mkdir(parents=True)
    r = _fail_meanwhile(world, out, fault)
    assert r.exit_code == code and r.output.strip() == line, r.output
    for kept in ("mine-empty", "foreign", "ckm/other-map"):
        assert (out / kept).is_dir(), kept  # never the stage's to remove
    assert_tidy(out, empty_ok=(out / "mine-empty", out / "foreign", out / "ckm" / "other-map"))

    new = world.fresh()  # a root the stage made: its own empty folders go, the other process's stay
    r = _fail_meanwhile(world, new, fault)
    assert r.exit_code == code, r.output
    assert sorted(p.name for p in new.iterdir()) == ["ckm", "foreign"]  # ckm/ holds other-map
    assert_tidy(new, empty_ok=(new / "foreign", new / "ckm" / "other-map"))

    from ckmtool.pipeline import train_ckm

    original = train_ckm.load_dataset

    def alone(*args, **kwargs):
        raise fault

    train_ckm.load_dataset = alone
    bare = world.fresh()
    try:
        r = invoke(["train-ckm", *world.args(bare)])
    finally:
        train_ckm.load_dataset = original
    assert r.exit_code == code and not bare.exists(), r.output  # everything it made was its own


@check("failure-keeps-foreign-folders")
def _(world):
    _check_kept(world, UserError("the data set is unusable"), 2, "error: the data set is unusable")


@check("ctrl-c-keeps-foreign-folders")
def _(world):
    _check_kept(world, KeyboardInterrupt(), 130, "interrupted; rerun the same command to resume")


# ------------------------------------------------------------------------------------------ linked data/
@check("data-is-a-link")
def _(world):
    base = root_with_data(world)  # the base artifacts of a sweep
    (base / "data" / "my-notes.txt").write_text("the user's file beside the data")
    out = world.fresh()  # a trial's root: data/ linked from the base artifacts (ckmtool.sweep._link)
    out.mkdir()
    (out / "data").symlink_to(base / "data", target_is_directory=True)
    before = snapshot(base, out)
    expect_error(
        ["gen-data", *world.args(out), *TINY_DATA],
        f"gen-data output folder {out / 'data'} is a symbolic link (to {base / 'data'})",
        "never writes through a link",
    )
    assert snapshot(base, out) == before
    assert_tidy(base, out)


# ------------------------------------------------------------------------------------------ --out
@check("out-is-fs-root")
def _(world):
    listing = sorted(os.listdir("/"))
    link = world.tmp / "to-the-root"
    link.symlink_to("/", target_is_directory=True)
    runs = [
        ["gen-data", *TINY_DATA],
        ["train-ckm"],
        ["eval-ckm"],
        ["train-policy", *TINY_POLICY],
        ["evaluate", "--policies", "planner", *ONE_SEED],
    ]
    for root in ("/", link):
        for stage, *extra in runs:
            expect_error([stage, *small(world.params, root), *extra], "must not be the file-system root /")
        expect_error(["figures", "--out", root], "must not be the file-system root /")
        zip_ = world.tmp / "x.zip"
        expect_error(["export-sb3", "oracle-cep0", "--out", zip_, "--artifacts", root], "file-system root")
        assert not zip_.exists()
    assert sorted(os.listdir("/")) == listing
    link.unlink()


@check("out-unwritable")
def _(world):
    a_file = world.tmp / "plain-file"
    a_file.write_text("not a folder")
    listing = sorted(os.listdir(world.tmp))
    for out in (Path("/proc/ckmtool-no-such/out"), a_file / "sub" / "out"):
        expect_error(["gen-data", *world.args(out), *TINY_DATA], f"output folder {out} is not writable")
        expect_error(["eval-ckm", *world.args(out)], f"output folder {out} is not writable")
        assert not out.exists() and not out.parent.exists()
    assert sorted(os.listdir(world.tmp)) == listing and a_file.read_text() == "not a folder"


test_case, test_every_case_has_a_check = RELIABILITY.tests()


# ------------------------------------------------------------------------------------------ every key
NAME_OPTIONS = {
    ("train-ckm", "name"): "output",  # ckm/<name>/
    ("evaluate", "folder"): "output",  # <folder>/
    ("train-policy", "run"): "output",  # policy/<run>/
    ("figures", "evaluation"): "output",  # reads <eval>/, writes figures-<eval>/
    ("evaluate", "policies"): "input",  # policy/<run>/ of each run
    ("evaluate", "dynamic_pec"): "input",
    ("evaluate", "dynamic_os"): "input",
    ("export-sb3", "run"): "input",
}
"""Options that name a folder under the artifacts root: what the stage does with it."""
GIVEN_PATH_OPTIONS = {
    ("*", "params"),
    ("*", "out"),  # the root itself (out-is-fs-root, out-unwritable); export-sb3: its model file
    ("gen-data", "scene"),
    ("train-ckm", "data"),
    ("train-ckm", "scene"),
    ("train-ckm", "init_from"),
    ("train-ckm", "reference_data"),
    ("eval-ckm", "data"),
    ("train-policy", "tensorboard"),
    ("export-sb3", "artifacts"),
    ("sweep", "spec"),
    ("validate-world", "scene_files"),
    ("import-scene", "source"),  # a GeoJSON or Sionna XML path, or sionna:<name>
}
"""Paths the user gives as they are (files and folders of theirs, anywhere): not artifacts names."""
OTHER_STR_OPTIONS = {
    ("*", "profile"),
    ("import-scene", "crop"),
    ("import-scene", "crs"),
    ("import-scene", "roof"),
    ("gen-data", "backend"),
    ("train-ckm", "kind"),
    ("train-ckm", "convention"),
    ("train-ckm", "arch"),
    ("eval-ckm", "ceps"),
    ("eval-ckm", "convention"),
    ("eval-ckm", "methods"),
    ("eval-ckm", "references"),
    ("train-policy", "knowledge"),
    ("train-policy", "reward_shaping"),
    ("train-policy", "user_order"),
    ("train-policy", "truth"),
    ("evaluate", "policy_seeds"),
    ("evaluate", "truth"),
    ("sweep", "engine"),
    ("sweep", "address"),
}
"""Text options that are no path (choices, numbers, an address)."""

FOLDER_KEYS = {
    "eval_ckm.robust_ckm": "input",
    "eval_ckm.plain_ckm": "input",
    "train_policy.robust_ckm": "input",
    "train_policy.plain_ckm": "input",
    "train_policy.truth_ckm": "input",
    "evaluate.truth_ckm": "input",
    "evaluate.updated_ckm": "input",
    "evaluate.folder": "output",
    "evaluate.policies": "input",  # run names: policy/<run>/
    "evaluate.dynamic_pec": "input",
    "evaluate.dynamic_os": "input",
    "evaluate.compensated": "input",
}
"""``params.yaml`` keys that name a folder under the artifacts root."""
GIVEN_PATH_KEYS = {"base.scenario.scene_file", "validate_world.scene_files"}
OTHER_STR_KEYS = {
    "base.channel.diffraction",
    "gen_data.backend",
    "train_ckm.model.kind",
    "train_ckm.model.convention",
    "train_ckm.model.arch",
    "train_ckm.model.field.error_input",
    "train_ckm.model.field.ray_wedge",
    "train_ckm.model.field.ray_wall_material",
    "eval_ckm.convention",
    "eval_ckm.methods",
    "eval_ckm.los_preset",
    "eval_ckm.references",
    "train_policy.knowledge",
    "train_policy.convention",
    "train_policy.reward_shaping",
    "train_policy.user_order",
    "train_policy.heading_frame",
    "train_policy.imitation_expert",
    "train_policy.dagger_select",
    "train_policy.truth",
    "train_policy.compensation",
    "evaluate.truth",
    "evaluate.compensation",
    "validate_world.options_diffraction",
}


def _is_text(tp) -> bool:
    """Whether a parameter type holds text or a path (``str``, ``Path``, optional or a tuple of them)."""
    args = {tp, *typing.get_args(tp)}
    return bool(args & {str, Path}) or any(_is_text(a) for a in typing.get_args(tp) if a is not tp)


def _option_keys() -> dict[tuple[str, str], object]:
    """``(command, parameter) -> type`` of every text or path parameter of every command (``--set``
    is left out: its keys are the ``params.yaml`` keys, :func:`_config_keys`)."""
    found = {}
    for name, command in typer.main.get_command(app).commands.items():
        hints = typing.get_type_hints(command.callback)  # the options a stage makes from its keys too
        for param in command.params:
            if param.name != "sets" and _is_text(hints[param.name]):
                found[(name, param.name)] = hints[param.name]
    return found


def _config_keys() -> set[str]:
    """Every text-valued key of every ``params.yaml`` section, nested sections expanded."""
    from ckmtool.config import SECTIONS, section_class

    def walk(cls, prefix):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            inner = [a for a in (tp, *typing.get_args(tp)) if dataclasses.is_dataclass(a)]
            if inner:
                yield from walk(inner[0], f"{prefix}{f.name}.")
            elif _is_text(tp):
                yield f"{prefix}{f.name}"

    return {key for s in SECTIONS for key in walk(section_class(s), f"{s}.")}


def _listed(command: str, param: str, table) -> bool:
    return (command, param) in table or ("*", param) in table


def test_every_path_key_is_classified():
    """A new text option or key fails here until it is listed (and, naming a folder, tested below)."""
    for (command, param), tp in _option_keys().items():
        tables = [NAME_OPTIONS, GIVEN_PATH_OPTIONS, OTHER_STR_OPTIONS]
        hits = [t for t in tables if _listed(command, param, t)]
        assert len(hits) == 1, f"{command} --{param} ({tp}): classify it in exactly one table"
        if Path in {tp, *typing.get_args(tp)}:
            assert hits[0] is GIVEN_PATH_OPTIONS, f"{command} --{param} is a Path: a path the user gives"
    keys = _config_keys()
    tables = [set(FOLDER_KEYS), GIVEN_PATH_KEYS, OTHER_STR_KEYS]
    for key in keys:
        assert sum(key in t for t in tables) == 1, f"params.yaml key {key}: classify it in exactly one table"
    assert set().union(*tables) <= keys, "a listed key no longer exists"
    assert set(NAME_OPTIONS) <= set(_option_keys()), "a listed option no longer exists"


# how each folder-valued key is passed, and the link it is fed: ``(command, args, value of the link
# form, link path relative to the root)``; ``{}`` in args is the value
_FLY = ["--no-dynamic", "--n-episodes", "1", *ONE_SEED]
_EVALUATE = ["--policies", "planner", *_FLY]  # flags win over --set: no --policies for evaluate.policies
_POLICY = TINY_POLICY[4:]  # without --knowledge / --cep
_RUN = "pec-cep5"
KEY_RUNS = {
    "train-ckm --name": ("train-ckm", ["--name", "{}"], "mine", "ckm/mine"),
    "evaluate --folder": ("evaluate", [*_EVALUATE, "--folder", "{}"], "mine", "mine"),
    "train-policy --run": ("train-policy", [*_POLICY, "--run", "{}"], _RUN, f"policy/{_RUN}"),
    "figures --eval": ("figures", ["--eval", "{}"], "mine", "figures-mine"),
    "evaluate --policies": ("evaluate", [*_FLY, "--policies", "{}"], _RUN, f"policy/{_RUN}"),
    "evaluate --dynamic-pec": ("evaluate", [*_EVALUATE, "--dynamic-pec", "{}"], _RUN, f"policy/{_RUN}"),
    "evaluate --dynamic-os": ("evaluate", [*_EVALUATE, "--dynamic-os", "{}"], _RUN, f"policy/{_RUN}"),
    "export-sb3 RUN": ("export-sb3", ["{}"], _RUN, f"policy/{_RUN}"),
    "eval_ckm.robust_ckm": ("eval-ckm", ["--set", "eval_ckm.robust_ckm={}"], "mine/x", "mine"),
    "eval_ckm.plain_ckm": ("eval-ckm", ["--set", "eval_ckm.plain_ckm={}"], "mine/x", "mine"),
    "train_policy.robust_ckm": (
        "train-policy",
        [*_POLICY, "--knowledge", "pec", "--cep", "5", "--set", "train_policy.robust_ckm={}"],
        "mine/x",
        "mine",
    ),
    "train_policy.plain_ckm": (
        "train-policy",
        [*_POLICY, "--knowledge", "ckm", "--cep", "0", "--set", "train_policy.plain_ckm={}"],
        "mine/x",
        "mine",
    ),
    "train_policy.truth_ckm": (
        "train-policy",
        [*TINY_POLICY, "--truth", "ckm", "--set", "train_policy.truth_ckm={}"],
        "mine/x",
        "mine",
    ),
    "evaluate.truth_ckm": (
        "evaluate",
        [*_EVALUATE, "--truth", "ckm", "--set", "evaluate.truth_ckm={}"],
        "mine/x",
        "mine",
    ),
    "evaluate.updated_ckm": ("evaluate", [*_EVALUATE, "--set", "evaluate.updated_ckm={}"], "mine/x", "mine"),
    "evaluate.folder": ("evaluate", [*_EVALUATE, "--set", "evaluate.folder={}"], "mine", "mine"),
    "evaluate.policies": ("evaluate", [*_FLY, "--set", "evaluate.policies=[{}]"], _RUN, f"policy/{_RUN}"),
    "evaluate.dynamic_pec": (
        "evaluate",
        [*_EVALUATE, "--set", "evaluate.dynamic_pec={}"],
        _RUN,
        f"policy/{_RUN}",
    ),
    "evaluate.dynamic_os": (
        "evaluate",
        [*_EVALUATE, "--set", "evaluate.dynamic_os={}"],
        _RUN,
        f"policy/{_RUN}",
    ),
    "evaluate.compensated": (
        "evaluate",
        [*_EVALUATE, "--set", "evaluate.compensated=[{}]"],
        _RUN,
        f"policy/{_RUN}",
    ),
}
"""Every folder-valued option and key (:data:`NAME_OPTIONS`, :data:`FOLDER_KEYS`) and how to feed it."""
_OPTION_LABEL = {
    ("train-ckm", "name"): "train-ckm --name",
    ("evaluate", "folder"): "evaluate --folder",
    ("train-policy", "run"): "train-policy --run",
    ("figures", "evaluation"): "figures --eval",
    ("evaluate", "policies"): "evaluate --policies",
    ("evaluate", "dynamic_pec"): "evaluate --dynamic-pec",
    ("evaluate", "dynamic_os"): "evaluate --dynamic-os",
    ("export-sb3", "run"): "export-sb3 RUN",
}
ROLE = {**{_OPTION_LABEL[k]: v for k, v in NAME_OPTIONS.items()}, **FOLDER_KEYS}
FORMS = ["absolute", "..", "../x", "../../x", "a/../../x", "link"]


def refusal(label: str, value: str) -> str:
    """The start of the error line that refuses ``value`` for ``label``: the key and the value."""
    if KEY_RUNS[label][2] == _RUN:  # a run name: policy/<run>/
        return f"run name {value!r} must look like"
    if label in ("train-ckm --name",):
        return f"train-ckm --name must be one folder name (letters, digits, '_', '.', '-'), got {value!r}"
    if KEY_RUNS[label][2] == "mine":  # an evaluation folder (evaluate.folder, figures --eval)
        return f"evaluate.folder must be one folder name (letters, digits, '_', '.', '-'), got {value!r}"
    return f"{label} {value!r} must be a folder inside the artifacts root (relative, no '..')"


def test_every_folder_key_is_fed():
    assert set(_OPTION_LABEL) == set(NAME_OPTIONS)
    assert set(KEY_RUNS) == set(ROLE), "every folder-valued option and key gets the hostile forms"


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("label", sorted(KEY_RUNS))
def test_hostile_names_touch_nothing(reliability_world, tmp_path, label, form):
    """Each hostile form of each folder-valued key: one ``error:`` line, exit 2, nothing touched.

    The link form of an input (a folder the stage reads) is read through, as a sweep trial's linked
    ``data/`` and ``ckm/<map>`` are; what it points to is still never written, nothing in the root
    is removed. An output is never written through a link: refused before any work.
    """
    world = reliability_world
    command, pattern, link_value, link_at = KEY_RUNS[label]
    root, outside = tmp_path / "root", tmp_path / "outside"
    shutil.copytree(world.data_root / "data", root / "data")
    (root / "notes.txt").write_text("mine")
    (outside / "sub").mkdir(parents=True)
    (outside / "precious.txt").write_text("precious")
    value = {"absolute": str(outside / "x"), "link": link_value}.get(form, form)
    if form == "link":
        (root / link_at).parent.mkdir(parents=True, exist_ok=True)
        (root / link_at).symlink_to(outside, target_is_directory=True)
    args = [a.replace("{}", value) for a in pattern]
    if command == "figures":
        argv = [command, "--out", root, *args]
    elif command == "export-sb3":
        argv = [command, *args, "--out", tmp_path / "model.zip", "--artifacts", root]
    else:
        argv = [command, *small(world.params, root), *args]
    before, outside_before = snapshot(tmp_path), snapshot(outside)
    above = sorted(os.listdir(tmp_path.parent))
    if form == "link" and ROLE[label] == "input":
        r = invoke(argv)
        assert r.exit_code in (0, 2) and (r.exception is None or isinstance(r.exception, SystemExit)), (
            r.output
        )
        assert snapshot(outside) == outside_before  # read through, never written
        after = snapshot(tmp_path)
        assert {k: v for k, v in before.items() if after.get(k) != v} == {}  # nothing changed or removed
        assert all(Path(k).is_relative_to(root) for k in set(after) - set(before))
    else:
        expect_error(argv, "is a symbolic link (to" if form == "link" else refusal(label, value))
        assert snapshot(tmp_path) == before  # nothing touched, made or removed
    assert sorted(os.listdir(tmp_path.parent)) == above
    assert_tidy(outside, empty_ok=(outside / "sub",))
    assert_tidy(root)
