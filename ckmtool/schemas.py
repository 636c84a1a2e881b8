"""The columns and Parquet schema of every table ckmtool writes: one place for each.

The producers import their column lists from here (``ckmtool.datagen`` the pathloss terms,
``ckmtool.ckm.training`` the CKM log, ``ckmtool.policy`` the training episodes,
``ckmtool.evaluation`` the summary keys), and :func:`ckmtool.artifacts.table_schema` reads the schemas
here. The module needs pyarrow only, so reading a table never imports torch or stable-baselines3.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import pyarrow as pa


@dataclass(frozen=True)
class TableSchema:
    """A table's Arrow schema, the float columns where NaN / inf is a legitimate value, and the
    values of columns added later (a table written before them reads with the default)."""

    schema: pa.Schema
    nonfinite_ok: frozenset[str] = frozenset()
    defaults: tuple[tuple[str, object], ...] = ()
    """``(column, value)`` pairs: a column missing from an older file is filled with ``value``."""


def _typed(columns, types: dict[str, pa.DataType]) -> pa.Schema:
    """Columns in producer order; float64 unless ``types`` says otherwise."""
    return pa.schema([(c, types.get(c, pa.float64())) for c in columns])


# ------------------------------------------------------------------------------ world data (gen-data)
SCENE_COLUMNS = ("kind", "x_min_m", "y_min_m", "x_max_m", "y_max_m", "height_m")
"""``data/scene.parquet``: one row per box, ``kind`` building or plant (ckmtool.scene.Scene)."""
UAV_COLUMNS = ["uav_x_m", "uav_y_m", "uav_z_m"]
"""UAV position columns of a pathloss table. [m]"""
GU_COLUMNS = ["gu_x_m", "gu_y_m", "gu_z_m"]
"""Ground-user position columns of a pathloss table. [m]"""
TERM_COLUMNS = ("gain_db", "los", "fspl_db", "diffraction_db", "vegetation_db", "shadow_db", "reflection_db")
"""The world model's terms per pair (ckmtool.channel.ChannelTerms), in pathloss order."""
PATHLOSS_COLUMNS = ("trajectory_id", "t_s", "gu_id", *UAV_COLUMNS, *GU_COLUMNS, *TERM_COLUMNS, "scene_id")
"""``data/pathloss.parquet``: one row per (UAV position, user) pair (ckmtool.datagen.collect_pathloss)."""


SCENE_FOOTPRINT_COLUMNS = ("footprint_x_m", "footprint_y_m", "material")
"""After :data:`SCENE_COLUMNS` (the bounding box and height): a building's footprint vertices [m]
(empty lists for plants) and its material (empty: the world model's wall material). A table
written before them holds boxes."""


def _scene() -> TableSchema:
    xy = pa.list_(pa.float64())
    types = {"kind": pa.string(), "footprint_x_m": xy, "footprint_y_m": xy, "material": pa.string()}
    return TableSchema(
        _typed((*SCENE_COLUMNS, *SCENE_FOOTPRINT_COLUMNS), types),
        defaults=(("footprint_x_m", []), ("footprint_y_m", []), ("material", "")),
    )


def _pathloss() -> TableSchema:
    ints = dict.fromkeys(("trajectory_id", "gu_id"), pa.int64())
    return TableSchema(_typed(PATHLOSS_COLUMNS, {**ints, "los": pa.bool_(), "scene_id": pa.string()}))


# ------------------------------------------------------------------------------ Sionna RT (validate-world)
SIONNA_TRACE_COLUMNS = ("gain_db", "mechanism", "order", "n_paths")
"""Cache of :func:`ckmtool.channel.sionna_backend.trace`: path gain [dB] (-inf: no path), the
mechanism of the strongest path and its number of interactions (0: the direct ray; -1: no path),
the number of paths found."""
WORLD_VALIDATION_COLUMNS = (
    "city",
    "pair",
    "world",
    "uav_x_m",
    "uav_y_m",
    "uav_z_m",
    "gu_x_m",
    "gu_y_m",
    "gu_z_m",
    "los",
    "mechanism",
    "sionna_order",
    "edge_ray",
    "fspl_db",
    "sionna_gain_db",
    "world_gain_db",
    "diff_db",
)
"""``validate_world/pairs.parquet``: one row per (world variant, city, pair); ``world`` names the
embedded world's options (``default`` or ``options``), ``los`` is the embedded world's geometric LoS
flag, ``mechanism`` Sionna's strongest path (:data:`ckmtool.channel.sionna_backend.MECHANISMS`) and
``sionna_order`` its number of interactions (-1: no path), ``edge_ray`` whether the pair (NLoS) has a
clear single-edge UTD ray in the embedded world (:meth:`ckmtool.channel.World.single_edge_power`;
without one ``diffraction: utd`` keeps Deygout's knife edges), ``diff_db = world_gain_db -
sionna_gain_db``. [dB]"""


def _sionna_trace() -> TableSchema:
    types = {"mechanism": pa.string(), "order": pa.int64(), "n_paths": pa.int64()}
    return TableSchema(_typed(SIONNA_TRACE_COLUMNS, types), nonfinite_ok=frozenset({"gain_db"}))


def _world_validation() -> TableSchema:
    types = {"city": pa.int64(), "pair": pa.int64(), "world": pa.string(), "mechanism": pa.string()}
    types["sionna_order"] = pa.int64()
    types["los"] = pa.bool_()
    types["edge_ray"] = pa.bool_()
    # -inf where Sionna found no path (its gain, and the difference to it)
    return TableSchema(
        _typed(WORLD_VALIDATION_COLUMNS, types), nonfinite_ok=frozenset({"sionna_gain_db", "diff_db"})
    )


# ------------------------------------------------------------------------------ CKM (train-ckm, eval-ckm)
LOG_COLUMNS = (
    "epoch",
    "train_loss",
    "train_rmse_db",
    "val_rmse_clean_db",
    "val_rmse_noisy_db",
    "lr",
)
"""Per-epoch log (``log.parquet``): epoch (0-based); train_loss (mean MSE of the standardised label over
the epoch's training batches, noisy rows included, BatchNorm in training mode); train_rmse_db (the
same as an RMSE in dB); val_rmse_clean_db / val_rmse_noisy_db (validation RMSE on exact / CEP-noisy
positions, eval mode); lr (learning rate used in the epoch)."""
LOG_TIMING = "seconds"
"""Column of the training log returned by :func:`ckmtool.ckm.training.train_ckm` (not of the table):
wall time of the epoch, validation included. [s] Wall-clock values stay out of tracked artifacts
(byte-reproducible CKM folders): train-ckm writes them to ``timings/train-ckm-<name>.json``."""


def _ckm_log() -> TableSchema:
    return TableSchema(_typed(LOG_COLUMNS, {"epoch": pa.int64()}))


# ------------------------------------------------------------------------------ policies (train-policy)
EPISODE_COLUMNS = (
    "episode",
    "timesteps",
    "flight_time_s",
    "reward",
    "success",
    "served",
    "energy_j",
    "failed_attempts",
    "boundary_hits",
)
"""``policy/<run>/episodes.parquet``: one row per training episode (ckmtool.policy.EpisodeLogger)."""


def _policy_episodes() -> TableSchema:
    ints = ("episode", "timesteps", "served", "failed_attempts", "boundary_hits")
    return TableSchema(_typed(EPISODE_COLUMNS, {**dict.fromkeys(ints, pa.int64()), "success": pa.bool_()}))


CEP_SWEEP_COLUMNS = (
    "method",
    "cep_m",
    "convention",
    "rmse_db",
    "mae_db",
    "p90_abs_error_db",
    "bias_db",
    "decision_accuracy",
    "n",
    "reference",
)
"""``ckm_eval/cep_sweep.parquet`` (ckmtool.ckm.evaluation.cep_sweep); ``reference`` is True on the
rows of a reference that queries the world model (ckmtool.ckm.references), not a map (tables written
before it read as False)."""
CEP_SWEEP_SIONNA_COLUMNS = (*CEP_SWEEP_COLUMNS, "labels")
"""``ckm_eval/cep_sweep_sionna.parquet`` (``eval_ckm.sionna_positions``): the CEP sweep on the test
links Sionna RT labels too, once per label: ``labels`` is ``embedded`` (the world's, as in
cep_sweep) or ``sionna`` (Sionna RT's traced field with the world's foliage and shadowing,
ckmtool.datagen.with_traced_gain); the same links and noise draws in both."""
CKM_PREDICTION_COLUMNS = (
    "method",
    "cep_m",
    "sample",
    "row",
    "true_gain_db",
    "predicted_gain_db",
    "position_error_m",
)
"""``ckm_eval/predictions.parquet`` (the samples of ckmtool.ckm.evaluation.cep_sweep)."""


CKM_SEED_COLUMNS = (
    "method",
    "cep_m",
    "rmse_db",
    "seed_low",
    "seed_high",
    "users_low",
    "users_high",
    "n_seeds",
    "n",
    "seeds",
)
"""``ckm_eval/seeds.parquet`` (ckmtool.ckm.evaluation.seed_statistics): RMSE over training seeds of
each kind of CKM, and the paired robust - plain difference, with intervals over seeds and over test
users."""


def _ckm_seeds() -> TableSchema:
    types = {"method": pa.string(), "seeds": pa.string(), "n_seeds": pa.int64(), "n": pa.int64()}
    return TableSchema(_typed(CKM_SEED_COLUMNS, types))


def _cep_sweep() -> TableSchema:
    types = {"method": pa.string(), "convention": pa.string(), "n": pa.int64(), "reference": pa.bool_()}
    return TableSchema(_typed(CEP_SWEEP_COLUMNS, types), defaults=(("reference", False),))


def _cep_sweep_sionna() -> TableSchema:
    types = {"method": pa.string(), "convention": pa.string(), "n": pa.int64(), "reference": pa.bool_()}
    return TableSchema(_typed(CEP_SWEEP_SIONNA_COLUMNS, {**types, "labels": pa.string()}))


def _ckm_predictions() -> TableSchema:
    ints = dict.fromkeys(("sample", "row"), pa.int64())
    return TableSchema(_typed(CKM_PREDICTION_COLUMNS, {"method": pa.string(), **ints}))


# ------------------------------------------------------------------------------ evaluation (evaluate)
SUMMARY_MEANS = (
    "flight_time_success_s",
    "flight_time_capped_s",
    "energy_j",
    "transmitter_energy_j",
    "failed_attempts",
    "served",
)
"""The per-policy means of the summary (each with its 95 % CI); all are >= 0."""
SUMMARY_KEYS = ["n", "success_rate", "success_rate_low", "success_rate_high"] + [
    f"{name}{suffix}" for name in SUMMARY_MEANS for suffix in ("", "_low", "_high")
]
"""What ckmtool.evaluation.summarize returns per policy: counts, rates and means with their 95 % CI."""
SUMMARY_LEAD = ("policy", "knowledge", "cep_m")
"""Identifying columns of ``eval/summary.parquet``, before ckmtool.evaluation.SUMMARY_KEYS."""
SUMMARY_TAIL = (
    "flight_time_over_bound",
    "flight_time_over_tour_bound",
    "flight_time_over_tour_bound_median",
    "flight_time_over_tour_bound_p90",
)
"""Columns of ``eval/summary.parquet`` after ckmtool.evaluation.SUMMARY_KEYS: flight time over the
per-user lower bound (:func:`ckmtool.bounds.lower_bound`) and over the tour bound
(:func:`ckmtool.bounds.tour_bound`: mean, median and 90th percentile over the successful layouts),
NaN without a success or with the CKM as truth (the bounds are the world model's)."""
SUMMARY_SEED_METRICS = ("success_rate", *SUMMARY_MEANS)
"""Summary metrics that also get an interval over training seeds (ckmtool.evaluation.seed_summary)."""
SUMMARY_SEEDS = (
    "n_seeds",
    "training_seeds",
    *(f"{m}_seed{side}" for m in SUMMARY_SEED_METRICS for side in ("_low", "_high")),
)
"""Columns of ``eval/summary.parquet`` after SUMMARY_TAIL: the training seeds flown (``evaluate.policy_seeds``; a
reference flies one) and the 95 % Student-t interval of each metric over them (zero width for one
seed). With several seeds the metrics are means over seeds of the per-seed means, their
``_low``/``_high`` an interval over layouts, ``n`` the layouts (ckmtool.evaluation.seed_summary)."""
SUMMARY_TEACHER = ("teacher",)
"""Last column of ``eval/summary.parquet``: the non-learned reference a trained run was warm-started
from (``train_policy.imitation_expert`` flown with the run's knowledge and CEP, e.g.
``greedy-los-cep5``), '' for a run trained without a warm start, a reference, a compensated or a
damaged-city job (ckmtool.report.teacher_table compares the two when both were flown)."""
EVAL_EPISODE_COLUMNS = (
    "policy",
    "training_seed",
    "knowledge",
    "cep_m",
    "world",
    "truth",
    "layout_seed",
    "flight_time_s",
    "success",
    "served",
    "energy_j",
    "transmitter_energy_j",
    "failed_attempts",
    "boundary_hits",
    "reward",
    "lower_bound_s",
    "tour_bound_s",
)
"""``eval/episodes.parquet``: job, training seed of the policy flown (``train_policy.seed``; 0 for the
references), knowledge, CEP, world (city) and truth (who decided delivery), then
ckmtool.evaluation.rollout's episode row."""
EVAL_TRAJECTORY_COLUMNS = (
    "policy",
    "layout_seed",
    "t_s",
    "x_m",
    "y_m",
    "z_m",
    "transmit_power_w",
    "transmitter_power_w",
    "payload_left_bits",
    "served",
)
"""``eval/trajectories.parquet`` (one row per recorded slot)."""
EVAL_USER_COLUMNS = ("policy", "layout_seed", "gu_x_m", "gu_y_m", "gu_z_m")
"""``eval/users.parquet`` (true user positions of each job's layouts)."""
EVAL_PAIRED_COLUMNS = (
    "policy_a",
    "policy_b",
    "metric",
    "mean_diff",
    "low",
    "high",
    "n",
    "seed_low",
    "seed_high",
    "n_seeds",
    "training_seeds",
)
"""``eval/paired.parquet`` (ckmtool.evaluation.paired_differences): ``low``/``high`` over layouts,
``seed_low``/``seed_high`` over training seeds, ``n`` layouts."""

# ------------------------------------------------------------------------------ sweeps (ckmtool sweep)
SWEEP_TRIAL_LEAD = ("trial_id", "kind", "profile")
"""First columns of ``<sweep>/results/<trial_id>.parquet`` (ckmtool.sweep, table ``sweep_trial``): the
trial, then one column per parameter key the trial sets (named by its dotted key, e.g.
``train_policy.cep_m``; a list value as JSON text), then the stage table's rows (a ``policy`` trial:
``eval/summary.parquet``'s columns; a ``ckm`` trial: ``ckm_eval/cep_sweep.parquet``'s). The parameter
columns depend on the grid, so this table has no fixed schema (ckmtool.artifacts.write_frame)."""
SWEEP_SUMMARY_TAIL = ("metric", "mean", "low", "high", "n", "trials")
"""Last columns of ``<sweep>/summary.parquet`` (table ``sweep_summary``), after the grid's keys (but
the aggregated one) and the stage table's identifying columns: the metric, its mean over the
aggregated key (``over``, e.g. ``base.seed``) with a 95 % Student-t interval, the number of trials
with a finite value, and their ids (comma-separated)."""
SWEEP_ID_COLUMNS = {"policy": SUMMARY_LEAD, "ckm": ("method", "cep_m", "convention", "reference")}
"""Columns that identify a row of a trial's stage table, per sweep kind."""
SWEEP_METRICS = {
    "policy": (*SUMMARY_SEED_METRICS, *SUMMARY_TAIL),
    "ckm": ("rmse_db", "mae_db", "p90_abs_error_db", "bias_db", "decision_accuracy"),
}
"""The metrics a sweep summary aggregates, per sweep kind (means of the stage table's columns)."""

_STRINGS = dict.fromkeys(
    ("policy", "knowledge", "world", "truth", "policy_a", "policy_b", "metric", "training_seeds"), pa.string()
)
_INTS = dict.fromkeys(
    ("n", "layout_seed", "served", "failed_attempts", "boundary_hits", "training_seed", "n_seeds"), pa.int64()
)
_SEED_DEFAULTS = (("training_seed", 0), ("n_seeds", 1), ("training_seeds", "0"))
"""Values of the training-seed columns in a table written before them (one seed, seed 0)."""


def _eval_summary() -> TableSchema:
    columns = (
        *SUMMARY_LEAD,
        "n",
        *(k for k in SUMMARY_KEYS if k != "n"),
        *SUMMARY_TAIL,
        *SUMMARY_SEEDS,
        *SUMMARY_TEACHER,
    )
    seed_floats = SUMMARY_SEEDS[2:]
    floats = frozenset(k for k in SUMMARY_KEYS if k != "n") | frozenset(SUMMARY_TAIL) | frozenset(seed_floats)
    types = {**dict.fromkeys(("policy", "knowledge", "training_seeds", *SUMMARY_TEACHER), pa.string())}
    types |= dict.fromkeys(("n", "n_seeds"), pa.int64())  # the rest are means
    # a table of before the training seeds: one seed, its seed interval unknown (NaN)
    defaults = (
        tuple(p for p in _SEED_DEFAULTS if p[0] != "training_seed")
        + tuple((c, float("nan")) for c in (*seed_floats, *SUMMARY_TAIL[1:]))
        + tuple((c, "") for c in SUMMARY_TEACHER)
    )  # a table of before the teachers: none recorded
    return TableSchema(_typed(columns, types), nonfinite_ok=floats, defaults=defaults)  # NaN: no success


def _eval_episodes() -> TableSchema:
    types = {**_STRINGS, **_INTS, "success": pa.bool_()}
    # the bounds are inf when some user of the layout can never be served (NaN: CKM truth, or a
    # table of before the tour bound)
    return TableSchema(
        _typed(EVAL_EPISODE_COLUMNS, types),
        nonfinite_ok=frozenset({"lower_bound_s", "tour_bound_s"}),
        defaults=(*_SEED_DEFAULTS[:1], ("tour_bound_s", float("nan"))),
    )


def _simple(columns) -> TableSchema:
    return TableSchema(_typed(columns, {**_STRINGS, **_INTS}))


_BUILDERS = {
    "scene": _scene,
    "pathloss": _pathloss,
    "sionna_trace": _sionna_trace,
    "world_validation": _world_validation,
    "ckm_log": _ckm_log,
    "policy_episodes": _policy_episodes,
    "cep_sweep": _cep_sweep,
    "cep_sweep_sionna": _cep_sweep_sionna,
    "ckm_seeds": _ckm_seeds,
    "ckm_predictions": _ckm_predictions,
    "eval_summary": _eval_summary,
    "eval_episodes": _eval_episodes,
    "eval_trajectories": lambda: _simple(EVAL_TRAJECTORY_COLUMNS),
    "eval_users": lambda: _simple(EVAL_USER_COLUMNS),
    "eval_paired": lambda: TableSchema(
        _simple(EVAL_PAIRED_COLUMNS).schema,
        nonfinite_ok=frozenset({"seed_low", "seed_high"}),
        defaults=(*_SEED_DEFAULTS[1:], ("seed_low", float("nan")), ("seed_high", float("nan"))),
    ),
}
NAMES = tuple(_BUILDERS)
"""Every table schema ckmtool reads and writes."""


@functools.cache
def stage_schema(name: str) -> TableSchema:
    """The schema of table ``name``; KeyError when there is none."""
    return _BUILDERS[name]()
