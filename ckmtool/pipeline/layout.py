"""Where every artifact of the pipeline lives under the artifacts root (``--out``, default ``artifacts/``).

::

    data/scene.parquet, pathloss.parquet, scene_damaged.parquet, pathloss_damaged.parquet   gen-data
    ckm/<name>/{model.pt, ckm.json, log.parquet, metrics.json}                             train-ckm
    ckm_eval/{cep_sweep,predictions,seeds}.parquet, metrics.json                           eval-ckm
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
# files inside a policy folder (ckmtool.pipeline.policy_io); the legacy names are SB3 pickles, never loaded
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


def check_folder_name(name: str, *, key: str) -> str:
    """``name`` when it is one plain folder name (letters, digits, ``_ . -``; no path), else a
    :class:`~ckmtool.errors.UserError` naming ``key``."""
    if not isinstance(name, str) or not _FOLDER_NAME.fullmatch(name) or name in (".", ".."):
        raise UserError(f"{key} must be one folder name (letters, digits, '_', '.', '-'), got {name!r}")
    return name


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
        object.__setattr__(self, "root", Path(self.root))
        check_folder_name(self.evaluation, key="evaluate.folder")

    @classmethod
    def of(cls, where: ArtifactLayout | str | Path) -> ArtifactLayout:
        """A layout, or the layout rooted at a path."""
        return where if isinstance(where, ArtifactLayout) else cls(Path(where))

    def resolve(self, relative: str | Path, *, key: str | None = None) -> Path:
        """A path given relative to the root in ``params.yaml`` (e.g. ``ckm/robust-cep5``).

        Refuses (:class:`~ckmtool.errors.UserError`, naming ``key`` when given) an absolute path or
        one that leaves the root (``..``); the check is on the text, symbolic links are not followed.
        """
        text = str(relative)
        parts = PurePath(os.path.normpath(text)).parts if text else ()
        if not text or PurePath(text).is_absolute() or os.path.isabs(text) or (parts and parts[0] == ".."):
            where = f"{key} " if key else ""
            raise UserError(f"{where}{text!r} must be a folder inside the artifacts root (relative, no '..')")
        return self.root / relative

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
        """The folder of a trained run (a :class:`~ckmtool.pipeline.runs.RunName` or its text) trained
        with ``train_policy.seed`` = ``seed``: ``policy/<run>/``, ``policy/<run>-seed<s>/`` for s > 0
        (:meth:`seed_name`, as the CKMs).

        The name must be a run name (:meth:`RunName.parse <ckmtool.pipeline.runs.RunName.parse>`), so
        the folder is always directly inside ``policy/``: no path separator, ``..`` or absolute path.
        """
        from ckmtool.pipeline.runs import RunName

        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise UserError(f"a training seed must be an integer >= 0, got {seed!r}")
        name = self.seed_name(str(RunName.parse(str(run))), seed)
        folder = self.policy_dir / name
        if folder.parent != self.policy_dir or name in ("", ".", "..") or os.sep in name or "/" in name:
            raise UserError(f"policy name {name!r} must name a folder inside {self.policy_dir}")
        return folder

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
        object.__setattr__(self, "root", Path(self.root))

    @staticmethod
    def default_root(artifacts: Path, name: str) -> Path:
        """Where a sweep lands without ``--out``: ``<artifacts>/sweeps/<name>``."""
        return Path(artifacts) / "sweeps" / check_folder_name(name, key="sweep name")

    @property
    def trials_dir(self) -> Path:
        return self.root / "trials"

    def trial(self, trial_id: str) -> Path:
        """The artifacts root a trial works in, ``trials/<trial_id>/``."""
        return self.trials_dir / check_folder_name(trial_id, key="trial id")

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
