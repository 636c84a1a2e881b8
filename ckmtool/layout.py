"""Where every artifact of the pipeline lives under the artifacts root (``--out``, default ``artifacts/``).

::

    data/scene.parquet, pathloss.parquet, scene_damaged.parquet, pathloss_damaged.parquet   gen-data
    ckm/<name>/{model.pt, ckm.json, log.parquet, metrics.json}                             train-ckm
    ckm_eval/{cep_sweep,predictions,seeds}.parquet, metrics.json                           eval-ckm
    ckm_eval/cep_sweep_sionna.parquet (eval_ckm.sionna_positions > 0)                       eval-ckm
    policy/<run>/{policy.pt, vecnormalize.npz, episodes.parquet, policy.json}             train-policy
    policy/<run>-seed<s>/...                          the same run with train_policy.seed s > 0
    eval/{episodes, trajectories, summary, users, paired}.parquet, summary.md, metrics.json evaluate
    figures/*.png|svg                                                                      figures
    <folder>/..., figures-<folder>/...      another evaluation (evaluate.folder, figures --eval)
    .checkpoints/<kind>-<name>/                                  resumable checkpoints of a running stage
    .checkpoints/policy-<run>/{policy.pt, training.pt, state.npz, checkpoint.json}  train-policy (ckmtool.resume)
    timings/<stage>-<name>.json                     wall-clock timings (not a DVC output: they change every run)
    cache/sionna/sionna-<key>.parquet          Sionna RT traces of gen-data --backend sionna (keyed by input)
    validate_world/{pairs.parquet, summary.md, comparison.png, cache/}                validate-world

A sweep (``ckmtool sweep``, :class:`SweepLayout`) has its own root (``--out``, default
``<artifacts>/sweeps/<spec name>/``)::

    trials/<trial_id>/        one artifacts root per trial (data/ and ckm/<map> linked from the base artifacts)
    results/<trial_id>.parquet   the trial's result rows, written by the driver as the trial ends
    summary.parquet, summary.md  the aggregate over the grid

Each stage's output folder is written as a temporary sibling ``.<folder>.tmp-XXXXXXXX`` and swapped
in at the end (:func:`ckmtool.artifacts.atomic_folder`): ``data/``, ``ckm/<name>/``, ``ckm_eval/``,
``policy/<run>/``, ``<evaluation>/`` and ``figures*/`` each appear whole or not at all.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path, PurePath

from ckmtool.errors import UserError

DAMAGED_SUFFIX = "_damaged"
"""File-name suffix of the damaged-city scene and data set."""

# files inside a CKM folder (the model files themselves are written by ckmtool.ckm.model.Ckm.save)
CKM_MODEL, CKM_INFO, CKM_LOG, CKM_METRICS = "model.pt", "ckm.json", "log.parquet", "metrics.json"
# files inside a policy folder (ckmtool.policy_io); the legacy names are SB3 pickles, never loaded
POLICY_WEIGHTS, POLICY_VECNORMALIZE = "policy.pt", "vecnormalize.npz"
POLICY_LEGACY_MODEL, POLICY_LEGACY_VECNORMALIZE = "model.zip", "vecnormalize.pkl"
POLICY_EPISODES, POLICY_INFO = "episodes.parquet", "policy.json"
# files of a train-policy checkpoint (ckmtool.resume) besides POLICY_WEIGHTS
CHECKPOINT_TRAINING, CHECKPOINT_STATE, CHECKPOINT_INFO = "training.pt", "state.npz", "checkpoint.json"


EVAL = "eval"
"""Default folder of ``evaluate``'s outputs (``evaluate.folder``)."""
EVAL_TABLES = ("episodes", "trajectories", "summary", "users", "paired")
"""The tables of an evaluation, ``<evaluation>/<name>.parquet`` (schema ``eval_<name>``), one run's set."""
_FOLDER_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def confine(
    name: str | PurePath,
    *,
    key: str,
    root: str | Path | None = None,
    one_name: bool = False,
    write: bool = False,
) -> Path:
    """The one check of every folder-valued key (a CKM, policy or evaluation name, a path in
    ``params.yaml``, a sweep's trial folder): ``root / name``, refused with a
    :class:`~ckmtool.errors.UserError` naming ``key`` unless it stays inside ``root``.

    The text must be relative, without a ``..`` part (``a/../b`` included) and not the root itself;
    ``one_name``: one plain folder name (letters, digits, ``_ . -``, first a letter or digit; no path).
    ``write`` (the path is an output of the stage, checked before any work): no part of it may be a
    symbolic link leading outside ``root``, and the path itself may not be a link at all (a stage
    replaces its output folder whole, :func:`ckmtool.artifacts.refuse_link`). Inputs are read
    through links (a sweep trial's ``data/`` and ``ckm/<map>`` link to the base artifacts).
    Without ``root`` only the text is checked (the path returned is relative).
    """
    text = os.fspath(name) if isinstance(name, str | PurePath) else None
    shown = repr(text if text is not None else name)
    if one_name:
        if text is None or not _FOLDER_NAME.fullmatch(text) or text in (".", ".."):
            raise UserError(f"{key} must be one folder name (letters, digits, '_', '.', '-'), got {shown}")
    else:
        parts = PurePath(text).parts if text else ()
        if (
            not text
            or "\x00" in text
            or PurePath(text).is_absolute()
            or os.path.isabs(text)
            or ".." in parts
            or all(part == "." for part in parts)
        ):
            raise UserError(f"{key} {shown} must be a folder inside the artifacts root (relative, no '..')")
    if root is None:
        return Path(text)
    root = Path(root)
    path = root / text
    if write:
        from ckmtool.artifacts import refuse_link

        refuse_link(path, what=key)
        real_root = Path(os.path.realpath(root))
        here = root
        for part in PurePath(text).parts[:-1]:
            here = here / part
            if here.is_symlink() and not Path(os.path.realpath(here)).is_relative_to(real_root):
                raise UserError(
                    f"{key} {text!r} leads outside the artifacts root {root} through the symbolic link "
                    f"{here} -> {os.readlink(here)}"
                )
    return path


def check_folder_name(name: str, *, key: str) -> str:
    """``name`` when it is one plain folder name (letters, digits, ``_ . -``; no path), else a
    :class:`~ckmtool.errors.UserError` naming ``key`` (:func:`confine` with ``one_name``)."""
    return str(confine(name, key=key, one_name=True))


def check_root(root: str | Path, *, what: str = "the artifacts root (--out)") -> Path:
    """``root`` unless it is a file-system root (``/``): the stages would write ``data/``, ``ckm/``,
    ``eval/`` ... among the system's own folders, and nothing there is theirs to replace."""
    root = Path(root)
    real = os.path.realpath(root)
    if os.path.dirname(real) == real:
        raise UserError(f"{what} must not be the file-system root {real}: choose a folder of its own")
    return root


def scene_path_for(data_path: Path) -> Path:
    """``pathloss<suffix>.parquet`` -> ``scene<suffix>.parquet`` in the same folder."""
    data_path = Path(data_path)
    name = data_path.name
    suffix = name[len("pathloss") :] if name.startswith("pathloss") else ".parquet"
    return data_path.with_name("scene" + suffix)


@dataclass(frozen=True)
class ArtifactLayout:
    """Every folder and file name the stages read and write, under ``root``."""

    root: Path
    """The artifacts root (the stages' ``--out``)."""
    evaluation: str = EVAL
    """Folder of ``evaluate``'s outputs (``evaluate.folder``); the figures of another evaluation go to
    ``figures-<evaluation>/``."""

    def __post_init__(self):
        object.__setattr__(self, "root", check_root(self.root))
        check_folder_name(self.evaluation, key="evaluate.folder")

    @classmethod
    def of(cls, where: ArtifactLayout | str | Path) -> ArtifactLayout:
        """A layout, or the layout rooted at a path."""
        return where if isinstance(where, ArtifactLayout) else cls(Path(where))

    def resolve(self, relative: str | Path, *, key: str | None = None, write: bool = False) -> Path:
        """A path given relative to the root in ``params.yaml`` (e.g. ``ckm/robust-cep5``), checked by
        :func:`confine` (relative, no ``..``; with ``write``, an output: no symbolic link out of the
        root, the path itself no link)."""
        return confine(relative, key=key or "path", root=self.root, write=write)

    def output(self, path: Path, *, key: str) -> Path:
        """``path``, an output folder or file of a stage under the root (e.g. :meth:`ckm`), checked
        as :meth:`resolve` with ``write`` checks it: before any work, so a refused output costs nothing."""
        try:
            relative = Path(path).relative_to(self.root)
        except ValueError:
            raise UserError(
                f"{key} {str(path)!r} must be a folder inside the artifacts root {self.root}"
            ) from None
        return self.resolve(relative, key=key, write=True)

    # ---------------------------------------------------------------------------------- gen-data
    @property
    def data_dir(self) -> Path:
        return self.root / "data"

    @property
    def sionna_cache_dir(self) -> Path:
        """``cache/sionna/``: the traces of ``gen-data --backend sionna``."""
        return self.root / "cache" / "sionna"

    @property
    def validate_world_dir(self) -> Path:
        """``validate_world/``: pairs.parquet, summary.md, comparison.png and the Sionna cache."""
        return self.root / "validate_world"

    def scene(self, damaged: bool = False) -> Path:
        """``data/scene.parquet`` (or ``scene_damaged.parquet``)."""
        return self.data_dir / f"scene{DAMAGED_SUFFIX if damaged else ''}.parquet"

    def pathloss(self, damaged: bool = False) -> Path:
        """``data/pathloss.parquet`` (or ``pathloss_damaged.parquet``)."""
        return self.data_dir / f"pathloss{DAMAGED_SUFFIX if damaged else ''}.parquet"

    @property
    def data_file_names(self) -> frozenset[str]:
        """The names gen-data owns in ``data/`` (one run's set; other files there are kept)."""
        return frozenset(p(d).name for p in (self.scene, self.pathloss) for d in (False, True))

    # ---------------------------------------------------------------------------------- train-ckm
    @property
    def ckm_dir(self) -> Path:
        return self.root / "ckm"

    def ckm(self, name: str) -> Path:
        """The folder of the CKM ``name`` (``ckm/<name>/``)."""
        return self.ckm_dir / name

    @staticmethod
    def seed_name(name: str, seed: int) -> str:
        """Name of the CKM (or policy run) ``name`` trained with ``train_ckm.seed`` (``train_policy.seed``)
        = ``seed``: ``name`` itself for seed 0 (the map the missions use, the run the figures show),
        ``<name>-seed<seed>`` for the other training seeds."""
        return f"{name}-seed{seed}" if seed else name

    @staticmethod
    def split_seed_name(name: str) -> tuple[str, int]:
        """The inverse of :meth:`seed_name`: ``("pec-cep5", 2)`` of ``pec-cep5-seed2``, ``(name, 0)``
        of a name without the suffix."""
        m = re.fullmatch(r"(?P<name>.+)-seed(?P<seed>[1-9][0-9]*)", name)
        return (m["name"], int(m["seed"])) if m else (name, 0)

    # ---------------------------------------------------------------------------------- eval-ckm
    @property
    def ckm_eval_dir(self) -> Path:
        return self.root / "ckm_eval"

    @property
    def cep_sweep(self) -> Path:
        return self.ckm_eval_dir / "cep_sweep.parquet"

    @property
    def cep_sweep_sionna(self) -> Path:
        return self.ckm_eval_dir / "cep_sweep_sionna.parquet"

    @property
    def ckm_predictions(self) -> Path:
        return self.ckm_eval_dir / "predictions.parquet"

    @property
    def ckm_seeds(self) -> Path:
        return self.ckm_eval_dir / "seeds.parquet"

    @property
    def ckm_eval_metrics(self) -> Path:
        return self.ckm_eval_dir / "metrics.json"

    # ---------------------------------------------------------------------------------- train-policy
    @property
    def policy_dir(self) -> Path:
        return self.root / "policy"

    def policy(self, run, seed: int = 0) -> Path:
        """The folder of a trained run (a :class:`~ckmtool.runs.RunName` or its text) trained
        with ``train_policy.seed`` = ``seed``: ``policy/<run>/``, ``policy/<run>-seed<s>/`` for s > 0
        (:meth:`seed_name`, as the CKMs).

        The name must be a run name (:meth:`RunName.parse <ckmtool.runs.RunName.parse>`), so
        the folder is always directly inside ``policy/``: no path separator, ``..`` or absolute path.
        """
        from ckmtool.runs import RunName

        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise UserError(f"a training seed must be an integer >= 0, got {seed!r}")
        name = self.seed_name(str(RunName.parse(str(run))), seed)
        return self.policy_dir / check_folder_name(name, key="policy name")

    def policy_logs(self) -> list[Path]:
        """Every ``policy/*/episodes.parquet``, sorted."""
        return sorted(self.policy_dir.glob(f"*/{POLICY_EPISODES}"))

    # ---------------------------------------------------------------------------------- evaluate
    @property
    def eval_dir(self) -> Path:
        return self.root / self.evaluation

    def eval_table(self, name: str) -> Path:
        """``<evaluation>/<name>.parquet`` (episodes, trajectories, summary, users, paired)."""
        return self.eval_dir / f"{name}.parquet"

    @property
    def eval_report(self) -> Path:
        return self.eval_dir / "summary.md"

    @property
    def eval_metrics(self) -> Path:
        return self.eval_dir / "metrics.json"

    # ---------------------------------------------------------------------------------- figures
    @property
    def figures_dir(self) -> Path:
        return self.root / ("figures" if self.evaluation == EVAL else f"figures-{self.evaluation}")

    # ---------------------------------------------------------------------------------- timings
    def timings(self, stage: str, name: str) -> Path:
        """Wall-clock timings of a run, ``timings/<stage>-<name>.json``: outside every output folder, so
        the tracked artifacts stay byte-reproducible."""
        return self.root / "timings" / f"{stage}-{name}.json"

    # ---------------------------------------------------------------------------------- checkpoints
    @property
    def checkpoints_dir(self) -> Path:
        return self.root / ".checkpoints"

    def checkpoint(self, kind: str, name) -> Path:
        """Checkpoints of a running stage: ``.checkpoints/<kind>-<name>/`` (kind ``ckm`` or ``policy``)."""
        return self.checkpoints_dir / f"{kind}-{name}"


@dataclass(frozen=True)
class SweepLayout:
    """The files of a sweep (:mod:`ckmtool.sweep`) under ``root``."""

    root: Path
    """The sweep's folder (``ckmtool sweep --out``)."""

    def __post_init__(self):
        object.__setattr__(self, "root", check_root(self.root, what="the sweep folder (--out)"))

    @staticmethod
    def default_root(artifacts: Path, name: str) -> Path:
        """Where a sweep lands without ``--out``: ``<artifacts>/sweeps/<name>``."""
        return Path(artifacts) / "sweeps" / check_folder_name(name, key="sweep name")

    @property
    def trials_dir(self) -> Path:
        return self.root / "trials"

    def trial(self, trial_id: str) -> Path:
        """The artifacts root a trial works in, ``trials/<trial_id>/`` (:func:`confine`: one folder
        name, no symbolic link out of the sweep folder)."""
        name = check_folder_name(trial_id, key="trial id")
        confine(f"{self.trials_dir.name}/{name}", key="sweep trial folder", root=self.root, write=True)
        return self.trials_dir / name

    @property
    def results_dir(self) -> Path:
        return self.root / "results"

    def result(self, trial_id: str) -> Path:
        """The result rows of a trial, ``results/<trial_id>.parquet``."""
        return self.results_dir / f"{check_folder_name(trial_id, key='trial id')}.parquet"

    @property
    def summary(self) -> Path:
        return self.root / "summary.parquet"

    @property
    def report(self) -> Path:
        return self.root / "summary.md"
