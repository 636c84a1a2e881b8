"""Uncertainty of a CKM prediction under positioning error, for power scheduling.

Given a reported GU position, the true position is unknown; under the CEP error model it lies at
``reported + e`` with ``e`` drawn from the same zero-mean Gaussian (the error model is symmetric, and
the prior over GU positions is taken as flat at the scale of the error) **(choice)**. The CKM is
evaluated at ``k`` such candidate positions per user (clipped to the scene), optionally by several
CKMs (an ensemble), and the spread of those predictions is summarised by the median and a central
interval. One batched forward pass per CKM evaluates all ``n * k`` rows.
"""

from __future__ import annotations

import numpy as np

from ckmtool.errors import UserError
from ckmtool.positioning import report_positions
from ckmtool.predictor import QueryContext


def gain_interval(
    ckm,
    uav_m,
    gu_reported_m,
    scene,
    *,
    cep_m: float,
    convention: str,
    k: int = 32,
    level: float = 0.9,
    rng: np.random.Generator,
) -> dict:
    """Median and central ``level`` interval of the gain over the positioning error. [dB]

    The CKMs are queried at the candidates with ``QueryContext(scene=scene, cep_m=cep_m)``, so a
    robust map gets the noise flag 1 when ``cep_m > 0`` (:func:`ckmtool.predictor.noise_flag`).

    Parameters
    ----------
    ckm : Ckm or sequence of Ckm
        One CKM, or an ensemble whose predictions are pooled (``k`` samples from each).
    uav_m : array_like [n, 3] or [3]
        UAV position(s). [m]
    gu_reported_m : array_like [n, 3] or [3]
        Reported (erroneous) GU positions. [m]
    scene : Scene
        The city the CKM is used in.
    cep_m, convention : float, str
        Error model of the reported positions (see ``ckmtool.positioning``). CEP 0 gives a
        zero-width interval.
    k : int
        Candidate positions per user.
    level : float
        Probability mass of the central interval, in (0, 1).
    rng : numpy.random.Generator
        Draws the candidate positions.

    Returns
    -------
    dict with ``median_db``, ``low_db``, ``high_db``: ndarrays [n]
    """
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise UserError(f"k must be an integer >= 1, got {k!r}")
    if not 0 < level < 1:
        raise UserError(f"level must be in (0, 1), got {level}")
    ckms = list(ckm) if isinstance(ckm, (list, tuple)) else [ckm]
    if not ckms:
        raise UserError("gain_interval needs at least one CKM")
    gu = np.asarray(gu_reported_m, dtype=float).reshape(-1, 3)
    uav = np.asarray(uav_m, dtype=float).reshape(-1, 3)
    n = max(len(gu), len(uav))
    if len(gu) not in (1, n) or len(uav) not in (1, n):
        raise UserError(f"UAV and GU positions do not broadcast: {len(uav)} vs {len(gu)} rows")
    gu, uav = np.broadcast_to(gu, (n, 3)), np.broadcast_to(uav, (n, 3))
    # rows ordered user-major: user i's candidates are rows i*k .. i*k + k - 1
    uav_rows = np.repeat(uav, k, axis=0)
    ctx = QueryContext(scene=scene, cep_m=cep_m)
    samples = []
    for model in ckms:
        candidates = report_positions(np.repeat(gu, k, axis=0), cep_m, convention, rng, scene.size_m)
        samples.append(model.predict_gain_db(uav_rows, candidates, ctx=ctx).reshape(n, k))
    pooled = np.concatenate(samples, axis=1)
    tail = 0.5 * (1.0 - level)
    low, median, high = np.quantile(pooled, [tail, 0.5, 1.0 - tail], axis=1)
    return {"median_db": median, "low_db": low, "high_db": high}
