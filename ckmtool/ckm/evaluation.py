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
from ckmtool.positioning import report_positions
from ckmtool.predictor import GainPredictor, QueryContext
from ckmtool.scene import DEFAULT_SIZE_M
from ckmtool.schemas import CKM_SEED_COLUMNS, GU_COLUMNS, UAV_COLUMNS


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
    errors_out: dict | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Score every method at every CEP on the same reported positions.

    ``methods`` maps a name to a :class:`~ckmtool.predictor.GainPredictor` (e.g. from
    :func:`ckmtool.knowledge.make_predictor`); each is queried at the reported positions with
    ``ctx=QueryContext(scene=scene, cep_m=cep)``, so a CKM gets the noise flag of
    :func:`ckmtool.predictor.noise_flag` (``scene`` is needed only by a bare
    :class:`~ckmtool.ckm.model.Ckm`). Returns ``(sweep, samples)``: one tidy row per (method, CEP)
    with the metrics, ``n`` and ``reference`` (the predictor's ``reference`` attribute: True for the
    world-model references of :mod:`ckmtool.ckm.references`), and ``keep_samples`` per-sample
    predictions per (method, CEP) for figures. ``on_step(done)`` is called after each of the
    ``len(ceps_m) * len(methods)`` (CEP, method) evaluations (a progress bar). With ``errors_out``
    (a dict), each link's signed error ``predicted - true`` [dB] is stored in it under
    ``(name, cep)`` (for :func:`seed_statistics`).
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
            if errors_out is not None:
                errors_out[(name, float(cep))] = pred - truth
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


SEED_BOOTSTRAP = 2000
"""Resamples of the test users in :func:`seed_statistics` (**choice**: enough for a stable 95 % interval)."""


def seed_statistics(
    errors: Mapping[tuple[str, int, float], np.ndarray],
    users: np.ndarray,
    *,
    pair: tuple[str, str] = ("robust", "plain"),
    level: float = 0.95,
    n_boot: int = SEED_BOOTSTRAP,
    rng: np.random.Generator,
) -> pd.DataFrame:
    """RMSE of maps trained with several seeds, and the paired difference of two kinds of map.

    ``errors[(kind, seed, cep)]`` holds the signed errors [dB] of the map of ``kind`` trained with
    ``seed`` on the test links (one value per link, the same links and reported positions for every
    map at one CEP); ``users`` is each link's test user. Returns one row per (method, CEP), method
    each kind and ``"<a>-<b>"`` for ``pair``:

    - ``rmse_db``: the mean over seeds of the per-seed RMSE (of the difference ``RMSE_a - RMSE_b``
      of the same seed on the same links for the pair);
    - ``seed_low`` / ``seed_high``: the Student-t interval over seeds (``n_seeds - 1`` degrees of
      freedom; training randomness on this test set; zero width for one seed);
    - ``users_low`` / ``users_high``: percentile interval of the same seed mean over ``n_boot``
      resamples of the test users with replacement (all links of a drawn user, every seed on the same
      draw: the sampling of the test set, users being the independent units; Efron & Tibshirani 1993,
      ch. 13);
    - ``n_seeds``, ``n`` (links) and ``seeds`` (the training seeds, comma-separated).

    Both intervals are reported because neither contains the other's uncertainty; a claim that
    rests on the pair should hold under both.
    """
    from ckmtool.stats import mean_ci

    keys = list(errors)
    kinds = list(dict.fromkeys(k for k, _, _ in keys))
    ceps = sorted({c for _, _, c in keys})
    _, inverse = np.unique(np.asarray(users), return_inverse=True)
    n_users = int(inverse.max()) + 1 if inverse.size else 0
    # the same resampled users for every (kind, seed, CEP): weights[b, u] = times user u is drawn
    weights = rng.multinomial(n_users, np.full(n_users, 1.0 / n_users), size=n_boot).astype(float)
    links = np.bincount(inverse, minlength=n_users).astype(float)
    boot_links = weights @ links
    rows = []
    for cep in ceps:
        per_kind = {}
        for kind in kinds:
            seeds = sorted(s for k, s, c in keys if k == kind and c == cep)
            point = np.array([np.sqrt(np.mean(errors[(kind, s, cep)] ** 2)) for s in seeds])
            boot = np.stack(
                [
                    np.sqrt(weights @ np.bincount(inverse, errors[(kind, s, cep)] ** 2, n_users) / boot_links)
                    for s in seeds
                ]
            )
            per_kind[kind] = (seeds, point, boot)
        methods = dict(per_kind)
        if set(pair) <= set(kinds):
            (sa, pa, ba), (sb, pb, bb) = per_kind[pair[0]], per_kind[pair[1]]
            if sa != sb:
                raise UserError(
                    f"{pair[0]} and {pair[1]} maps have different seeds {sa} and {sb} at CEP {cep:g}"
                )
            methods[f"{pair[0]}-{pair[1]}"] = (sa, pa - pb, ba - bb)
        for name, (seeds, point, boot) in methods.items():
            mean, lo, hi = mean_ci(point, level)
            ulo, uhi = np.quantile(boot.mean(axis=0), [(1 - level) / 2, (1 + level) / 2])
            rows.append(
                {
                    "method": name,
                    "cep_m": float(cep),
                    "rmse_db": mean,
                    "seed_low": lo,
                    "seed_high": hi,
                    "users_low": float(ulo),
                    "users_high": float(uhi),
                    "n_seeds": len(seeds),
                    "n": int(inverse.size),
                    "seeds": ",".join(str(s) for s in seeds),
                }
            )
    return pd.DataFrame(rows, columns=list(CKM_SEED_COLUMNS))
