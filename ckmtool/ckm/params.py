"""Parameter sections ``train_ckm`` and ``eval_ckm`` of ``params.yaml``."""

from __future__ import annotations

from dataclasses import dataclass, field

from ckmtool.ckm.references import REFERENCES
from ckmtool.ckm.training import CkmTrainConfig
from ckmtool.config import ConfigError, check_range, short_repr
from ckmtool.positioning import CONVENTIONS

METHODS = ("robust", "plain", "knn", "ann", "gp", "los-fit", "los-preset")
"""Gain predictors compared by eval-ckm."""

FLAGS: dict[str, str] = {
    "train_ckm.seed": "--train-seed",
    "train_ckm.model.kind": "--kind",
    "train_ckm.model.arch": "--arch",
    "train_ckm.model.cep_m": "--cep",
    "train_ckm.model.convention": "--convention",
    "train_ckm.model.epochs": "--epochs",
    "train_ckm.model.batch_size": "--batch-size",
    "train_ckm.model.lr": "--lr",
    "eval_ckm.ceps_m": "--ceps",
    "eval_ckm.convention": "--convention",
    "eval_ckm.methods": "--methods",
    "eval_ckm.references": "--references",
}
"""The keys of ``train_ckm`` and ``eval_ckm`` with a flag of their own, in the order of ``--help``;
each flag's help, type and choices are its field's (:func:`ckmtool.pipeline.params_doc.flags`)."""


@dataclass(frozen=True)
class TrainCkmParams:
    """``train_ckm`` section: how the CKM is trained."""

    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    """Train / validation / test shares of the ground users (no user is in two splits)."""
    max_train_rows: int = 0
    """Use at most this many training rows (0 = all); for quick experiments."""
    seed: int = 0
    """Training seed of the map (initial weights, batch order, training noise; the user split stays
    on ``base.seed``); a seed s > 0 writes ``ckm/<name>-seed<s>``. Maps of different training seeds
    share their test users, so they can be compared link by link (eval_ckm.replicate_seeds)."""
    replay_fraction: float = 1.0
    """Incremental update (``--init-from``) only: old-city training and validation rows replayed
    beside the new city's, as a share of the new city's rows (1 = as many; 0 = fine-tune on the new
    city alone, the paper's update). Replay keeps the map from forgetting the city it was built
    for (experience replay; Rolnick et al. 2019, "Experience Replay for Continual Learning")."""
    model: CkmTrainConfig = field(default_factory=CkmTrainConfig)
    """Optimiser, noise model and network (ckmtool.ckm.training.CkmTrainConfig; the network shape is
    ``train_ckm.model.architecture``, ckmtool.ckm.model.CkmArchitecture)."""

    def __post_init__(self):
        f = self.split_fractions
        # every part must hold users: training needs validation rows (early stopping) too
        if min(f) <= 0 or abs(sum(f) - 1) > 1e-9:
            raise ConfigError(
                f"train_ckm.split_fractions must be > 0 (train, validation, test) and sum to 1, got {list(f)}"
            )
        check_range("train_ckm.max_train_rows", self.max_train_rows, ge=0)
        r = self.replay_fraction
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0 <= r < float("inf"):
            raise ConfigError(f"train_ckm.replay_fraction must be a finite number >= 0, got {r!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"train_ckm.seed must be an integer >= 0, got {self.seed!r}")


@dataclass(frozen=True)
class EvalCkmParams:
    """``eval_ckm`` section: the CEP sweep of every gain predictor on the test users."""

    ceps_m: tuple[float, ...] = (0.0, 1.0, 2.0, 5.0, 10.0, 15.0, 20.0, 25.0)
    """CEP values of the sweep (at most 1000 values). [m]"""
    convention: str = "paper"
    """CEP convention of the reported positions (paper, circular, spherical)."""
    methods: tuple[str, ...] = METHODS
    """Methods to compare (robust, plain, knn, ann, gp, los-fit, los-preset)."""
    robust_ckm: str = "ckm/robust-cep5"
    """Robust CKM folder, relative to the artifacts root."""
    plain_ckm: str = "ckm/plain"
    """Plain CKM folder, relative to the artifacts root."""
    replicate_seeds: tuple[int, ...] = (1, 2)
    """Training seeds (train_ckm.seed) of further robust and plain maps, ``<robust_ckm>-seed<s>`` and
    ``<plain_ckm>-seed<s>`` (``ckmtool train-ckm --train-seed s``), scored beside robust_ckm and plain_ckm
    on the same links: ``ckm_eval/seeds.parquet`` gives the RMSE over seeds and the paired
    robust - plain difference with intervals (claim C1). [] = one seed; at most 1000 seeds."""
    los_preset: str = "urban"
    """Al-Hourani environment of the los-preset method (suburban, urban, dense-urban, high-rise)."""
    knn_neighbors: int = 10
    """Neighbours of the KNN baseline (at most 10000)."""
    ann_hidden: tuple[int, ...] = (128, 128)
    """Hidden layers of the ANN baseline (scikit-learn MLPRegressor; at most 64 layers of 8192)."""
    baseline_train_rows: int = 100_000
    """Training rows (subsampled, seeded) for the KNN/ANN/LoS-fit baselines (0 = all)."""
    max_test_rows: int = 60_000
    """Test rows evaluated per CEP (subsampled, seeded; 0 = all)."""
    prediction_samples: int = 400
    """Per-sample predictions kept per (method, CEP) for figures (Fig. 7; at most 1000000)."""
    references: tuple[str, ...] = REFERENCES
    """Reference rows that query the world model, not a map: ref-geometry, ref-kriging,
    ref-kriging-posterior ([] for none). The row ref-geometry is the shadow-free gain at the reported
    position, ref-kriging adds the shadowing kriged from the training users, ref-kriging-posterior
    averages that over the position posterior (ckmtool.ckm.references)."""
    reference_neighbors: int = 32
    """Nearest training positions of the kriging references (at most 10000). [count]"""
    reference_draws: int = 32
    """Draws of the true position per link of ref-kriging-posterior (at most 10000). [count]"""
    sionna_positions: int = 0
    """UAV positions of the test links that Sionna RT labels too (``make sionna``; 0: none, at most
    1000000): every method is scored on those links against both labels, the embedded world's and
    Sionna's (``ckm_eval/cep_sweep_sionna.parquet``); a scene imported from a Sionna scene is traced
    from its own meshes. About a second of CPU per position at 10^5 rays. [count]"""
    sionna_samples_per_src: int = 10_000_000
    """Rays Sionna RT shoots per UAV position for sionna_positions (at most 100000000; the default of
    ``ckmtool.channel.sionna_backend.SionnaSettings``, which this package does not import). [count]"""

    def __post_init__(self):
        from ckmtool.layout import confine

        for key in ("robust_ckm", "plain_ckm"):  # folders inside the artifacts root
            confine(getattr(self, key), key=f"eval_ckm.{key}")
        if not self.ceps_m or min(self.ceps_m) < 0:
            raise ConfigError(
                f"eval_ckm.ceps_m must be a non-empty list of values >= 0, got {short_repr(list(self.ceps_m))}"
            )
        if self.convention not in CONVENTIONS:
            raise ConfigError(
                f"eval_ckm.convention must be one of {', '.join(CONVENTIONS)}, got {short_repr(self.convention)}"
            )
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise ConfigError(f"unknown method(s) {short_repr(unknown)}; choose from {', '.join(METHODS)}")
        unknown = [r for r in self.references if r not in REFERENCES]
        if unknown or len(set(self.references)) < len(self.references):
            raise ConfigError(
                f"eval_ckm.references: unknown or repeated {short_repr(list(self.references))}; "
                f"choose from {', '.join(REFERENCES)}"
            )
        seeds = self.replicate_seeds
        if any(isinstance(s, bool) or not isinstance(s, int) or s < 1 for s in seeds) or len(
            set(seeds)
        ) < len(seeds):
            raise ConfigError(
                f"eval_ckm.replicate_seeds must be distinct integers >= 1 (seed 0 is robust_ckm / plain_ckm "
                f"themselves), got {short_repr(list(seeds))}"
            )
        for name in ("knn_neighbors", "prediction_samples", "reference_neighbors", "reference_draws"):
            check_range(f"eval_ckm.{name}", getattr(self, name), gt=0)
        for name in ("baseline_train_rows", "max_test_rows", "sionna_positions"):
            check_range(f"eval_ckm.{name}", getattr(self, name), ge=0)
        check_range("eval_ckm.sionna_samples_per_src", self.sionna_samples_per_src, gt=0)
