"""Accuracy of gain predictors (CKMs and baselines) when the user positions they are given are wrong.

Every method sees the same *reported* positions (true position + CEP error, drawn once per CEP),
and is scored against the world-model gain at the *true* position:

- RMSE, MAE and the 90th percentile of |error|, in dB;
- decision accuracy: the share of links where the predicted threshold decision
  ``P_max + predicted gain >= P_min`` equals the true one (P_max = 26 dBm, P_min = -70 dBm, paper).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
import pandas as pd

from ckmtool.errors import UserError
from ckmtool.knowledge import GainPredictor, QueryContext
from ckmtool.positioning import report_positions
from ckmtool.scene import DEFAULT_SIZE_M
from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS


def gain_metrics(pred_db, true_db, *, p_max_dbm: float = 26.0, p_min_dbm: float = -70.0) -> dict[str, float]:
    """RMSE, MAE, P90 |error| [dB] and threshold-decision accuracy [0-1] of predictions."""
    pred_db = np.asarray(pred_db, dtype=float)
    true_db = np.asarray(true_db, dtype=float)
    if pred_db.shape != true_db.shape or pred_db.size == 0:
        raise UserError(f"predictions {pred_db.shape} and truth {true_db.shape} must be non-empty and alike")
    if not np.all(np.isfinite(pred_db)):
        raise UserError("predictions contain NaN or infinite values")
    err = pred_db - true_db
    decide = lambda g: p_max_dbm + g >= p_min_dbm  # noqa: E731
    return {
        "rmse_db": float(np.sqrt(np.mean(err**2))),
        "mae_db": float(np.mean(np.abs(err))),
        "p90_abs_error_db": float(np.quantile(np.abs(err), 0.9)),
        "bias_db": float(np.mean(err)),
        "decision_accuracy": float(np.mean(decide(pred_db) == decide(true_db))),
    }


def cep_sweep(
    methods: Mapping[str, GainPredictor],
    test_df: pd.DataFrame,
    *,
    ceps_m,
    convention: str,
    rng: np.random.Generator,
    scene=None,
    size_m=DEFAULT_SIZE_M,
    p_max_dbm: float = 26.0,
    p_min_dbm: float = -70.0,
    keep_samples: int = 0,
    on_step: Callable[[int], None] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Score every method at every CEP on the same reported positions.

    ``methods`` maps a name to a :class:`~ckmtool.knowledge.GainPredictor` (e.g. from
    :func:`ckmtool.knowledge.make_predictor`); each is queried at the reported positions with
    ``ctx=QueryContext(scene=scene, cep_m=cep)``, so a CKM gets the noise flag of
    :func:`ckmtool.knowledge.noise_flag` (``scene`` is needed only by a bare
    :class:`~ckmtool.ckm.model.Ckm`). Returns ``(sweep, samples)``: one tidy row per (method, CEP)
    with the metrics, ``n`` and ``reference`` (the predictor's ``reference`` attribute: True for the
    world-model references of :mod:`ckmtool.ckm.references`), and ``keep_samples`` per-sample
    predictions per (method, CEP) for figures. ``on_step(done)`` is called after each of the
    ``len(ceps_m) * len(methods)`` (CEP, method) evaluations (a progress bar).
    """
    uav = test_df[UAV_COLUMNS].to_numpy(float)
    gu = test_df[GU_COLUMNS].to_numpy(float)
    truth = test_df["gain_db"].to_numpy(float)
    keep = np.sort(rng.choice(len(test_df), size=min(keep_samples, len(test_df)), replace=False))
    rows, samples = [], []
    done = 0
    for cep in ceps_m:
        reported = report_positions(gu, float(cep), convention, rng, size_m)
        ctx = QueryContext(scene=scene, cep_m=float(cep))
        for name, method in methods.items():
            pred = np.asarray(method.predict_gain_db(uav, reported, ctx=ctx), dtype=float)
            m = gain_metrics(pred, truth, p_max_dbm=p_max_dbm, p_min_dbm=p_min_dbm)
            reference = bool(getattr(method, "reference", False))
            rows.append(
                {"method": name, "cep_m": float(cep), "convention": convention, **m, "n": len(truth)}
                | {"reference": reference}
            )
            if len(keep):
                samples.append(
                    pd.DataFrame(
                        {
                            "method": name,
                            "cep_m": float(cep),
                            "sample": np.arange(len(keep)),
                            "row": keep,
                            "true_gain_db": truth[keep],
                            "predicted_gain_db": pred[keep],
                            "position_error_m": np.linalg.norm(reported[keep] - gu[keep], axis=1),
                        }
                    )
                )
            done += 1
            if on_step is not None:
                on_step(done)
    sweep = pd.DataFrame(rows)
    samples_df = pd.concat(samples, ignore_index=True) if samples else pd.DataFrame()
    return sweep, samples_df
