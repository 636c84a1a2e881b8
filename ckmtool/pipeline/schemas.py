"""The Parquet schema of every stage table, built from the column list its producer already has.

Nothing is registered at import time: :func:`ckmtool.artifacts.table_schema` looks a name up in
``ckmtool.artifacts.SCHEMAS`` (scene, pathloss) and then here, building a schema on first use (the
producers' modules need torch / stable-baselines3, which gen-data must not import).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import pyarrow as pa


@dataclass(frozen=True)
class TableSchema:
    """A table's Arrow schema and the float columns where NaN / inf is a legitimate value."""

    schema: pa.Schema
    nonfinite_ok: frozenset[str] = frozenset()


def _typed(columns, types: dict[str, pa.DataType]) -> pa.Schema:
    """Columns in producer order; float64 unless ``types`` says otherwise."""
    return pa.schema([(c, types.get(c, pa.float64())) for c in columns])


def _ckm_log() -> TableSchema:
    from ckmtool.ckm.training import LOG_COLUMNS

    return TableSchema(_typed(LOG_COLUMNS, {"epoch": pa.int64()}))


def _policy_episodes() -> TableSchema:
    from ckmtool.policy import EPISODE_COLUMNS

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
)
"""``ckm_eval/cep_sweep.parquet`` (ckmtool.ckm.evaluation.cep_sweep)."""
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


def _cep_sweep() -> TableSchema:
    return TableSchema(
        _typed(CEP_SWEEP_COLUMNS, {"method": pa.string(), "convention": pa.string(), "n": pa.int64()})
    )


def _ckm_predictions() -> TableSchema:
    ints = dict.fromkeys(("sample", "row"), pa.int64())
    return TableSchema(_typed(CKM_PREDICTION_COLUMNS, {"method": pa.string(), **ints}))


SUMMARY_LEAD = ("policy", "knowledge", "cep_m")
"""Identifying columns of ``eval/summary.parquet``, before ckmtool.evaluation.SUMMARY_KEYS."""
SUMMARY_TAIL = ("flight_time_over_bound",)
"""Columns of ``eval/summary.parquet`` after ckmtool.evaluation.SUMMARY_KEYS."""
EVAL_EPISODE_COLUMNS = (
    "policy",
    "knowledge",
    "cep_m",
    "world",
    "layout_seed",
    "flight_time_s",
    "success",
    "served",
    "energy_j",
    "failed_attempts",
    "boundary_hits",
    "reward",
    "lower_bound_s",
)
"""``eval/episodes.parquet``: job, knowledge, CEP and world, then ckmtool.evaluation.rollout's episode row."""
EVAL_TRAJECTORY_COLUMNS = (
    "policy",
    "layout_seed",
    "t_s",
    "x_m",
    "y_m",
    "z_m",
    "transmit_power_w",
    "payload_left_bits",
    "served",
)
"""``eval/trajectories.parquet`` (one row per recorded slot)."""
EVAL_USER_COLUMNS = ("policy", "layout_seed", "gu_x_m", "gu_y_m", "gu_z_m")
"""``eval/users.parquet`` (true user positions of each job's layouts)."""
EVAL_PAIRED_COLUMNS = ("policy_a", "policy_b", "metric", "mean_diff", "low", "high", "n")
"""``eval/paired.parquet`` (ckmtool.evaluation.paired_differences)."""

_STRINGS = dict.fromkeys(("policy", "knowledge", "world", "policy_a", "policy_b", "metric"), pa.string())
_INTS = dict.fromkeys(("n", "layout_seed", "served", "failed_attempts", "boundary_hits"), pa.int64())


def _eval_summary() -> TableSchema:
    from ckmtool.evaluation import SUMMARY_KEYS

    columns = (*SUMMARY_LEAD, "n", *(k for k in SUMMARY_KEYS if k != "n"), *SUMMARY_TAIL)
    floats = frozenset(k for k in SUMMARY_KEYS if k != "n") | frozenset(SUMMARY_TAIL)
    types = {"policy": pa.string(), "knowledge": pa.string(), "n": pa.int64()}  # the rest are means
    return TableSchema(_typed(columns, types), nonfinite_ok=floats)  # NaN: no success


def _eval_episodes() -> TableSchema:
    types = {**_STRINGS, **_INTS, "success": pa.bool_()}
    # lower_bound_s is inf when some user of the layout can never be served
    return TableSchema(_typed(EVAL_EPISODE_COLUMNS, types), nonfinite_ok=frozenset({"lower_bound_s"}))


def _simple(columns) -> TableSchema:
    return TableSchema(_typed(columns, {**_STRINGS, **_INTS}))


_BUILDERS = {
    "ckm_log": _ckm_log,
    "policy_episodes": _policy_episodes,
    "cep_sweep": _cep_sweep,
    "ckm_predictions": _ckm_predictions,
    "eval_summary": _eval_summary,
    "eval_episodes": _eval_episodes,
    "eval_trajectories": lambda: _simple(EVAL_TRAJECTORY_COLUMNS),
    "eval_users": lambda: _simple(EVAL_USER_COLUMNS),
    "eval_paired": lambda: _simple(EVAL_PAIRED_COLUMNS),
}
NAMES = tuple(_BUILDERS)
"""The stage table schemas declared here."""


@functools.cache
def stage_schema(name: str) -> TableSchema:
    """The schema of stage table ``name``; KeyError when there is none."""
    return _BUILDERS[name]()
