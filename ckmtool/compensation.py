r"""Online positioning-error compensation: the UAV corrects its belief with what its links told it.

The UAV decides with its belief, the map at the *reported* user position; delivery is decided by the
truth at the *true* position. The difference is mostly the positioning error (a user's error is drawn
once per mission, so the belief error of one user is strongly correlated from slot to slot), and after
every slot a base station knows, for every user it transmitted to:

* **delivered** -- the achieved rate. Inverting Shannon's formula gives the true received power
  exactly, :math:`P_R = \sigma^2 (2^{b / (B \Delta t)} - 1)` (:meth:`ckmtool.config.Radio.rx_power_w`),
  so the true gain :math:`g = P_R / P_T` is *observed*, and so is the belief error
  :math:`r = g_\mathrm{dB} - \hat g_\mathrm{dB}`;
* **failed** -- associated (belief above the threshold) but nothing arrived: the truth is below the
  threshold, :math:`g_\mathrm{dB} < P_\min - P_T` (dB), a *censored* observation of the error,
  :math:`r < P_\min - P_T - \hat g_\mathrm{dB}`.

:class:`OffsetCompensation` (``compensation: offset``) keeps one additive correction per user,
:math:`b_i`, and believes :math:`\hat g_i + b_i`:

* after a delivery, :math:`b_i` is the mean of the observed errors :math:`r` of that user so far (the
  maximum-likelihood offset under Gaussian errors of the same user; the censored observations are
  then superseded by exact ones);
* before any delivery, a failure at map belief :math:`\hat g_f`, UAV position :math:`q_f`, says
  that the truth is below the threshold wherever the map believes no more than that -- near
  :math:`q_f`: assuming the map *ranks* positions right (the truth grows with the map's belief)
  within the distance over which its error stays correlated, the UAV believes
  :math:`\min(\hat g, P_\min - P_T - m)` wherever :math:`\hat g \le \hat g_f + m` and
  :math:`|q - q_f| \le R` (the highest failed belief of that neighbourhood, margin :math:`m` =
  ``CENSOR_MARGIN_DB``, radius :math:`R` = ``CENSOR_RADIUS_M``), and the map elsewhere. So it
  stops holding a link that does not deliver (the livelock of a partly served user believed
  reachable but truly not) and tries again where the map promises more, e.g. closer to the user, or
  from elsewhere. A failure farther than :math:`R` from :math:`q_f` starts a new neighbourhood.
  (Without the radius, measured on the fast profile: a failure far from the user capped the belief
  at every position the map rated no higher, also where the truth would deliver, and success fell
  from 87 % to 77 %.)
* the same ranking assumption after a delivery gives a *floor*: wherever the map believes at least
  :math:`\hat g_d`, the lowest map belief at which a link delivered so far, the truth is at least the
  gain :math:`g_d` observed there, so the UAV believes :math:`\max(\hat g + b_i, g_d)`. Without it a
  negative offset learnt at one position (e.g. a marginal link seen from afar) would lower the belief
  everywhere, below the threshold even straight above the user, and block the user for good:
  association is the belief's (measured with link feedback, CKM CEP 5, small
  profile, the greedy expert's success fell from 96 % to 34 % without the floor).

It is a per-user bias model, the simplest sequential estimator of a constant error; its limit is that
the map's error also varies with the UAV position, which a constant offset does not follow. References:
the censored (Tobit) observation model, J. Tobin, "Estimation of relationships for limited dependent
variables", Econometrica 26(1), 1958; the running mean as the recursive least-squares estimate of a
constant, e.g. S. Haykin, *Adaptive Filter Theory*, ch. 9.
"""

from __future__ import annotations

import numpy as np

from ckmtool.errors import UserError

COMPENSATIONS = ("none", "offset")
"""``none``: the belief is the map's (paper); ``offset``: :class:`OffsetCompensation`."""
CENSOR_MARGIN_DB = 1.0
"""After a failed link, the corrected belief at that position is this far below the threshold. [dB]"""
CENSOR_RADIUS_M = 50.0
"""Reach of a failure's cap around the UAV position it was seen from (**choice**: the correlation
distance of the shadowing, 3GPP TR 38.901 Table 7.5-6, over which a map's error stays alike). [m]"""


class OffsetCompensation:
    """Per-user additive belief corrections of ``n`` missions with ``u`` users (see the module docstring).

    Parameters
    ----------
    n, u : int
        Missions and users per mission.
    margin_db : float
        :data:`CENSOR_MARGIN_DB`. [dB]
    radius_m : float
        :data:`CENSOR_RADIUS_M` (``inf``: a failure caps the belief at every UAV position). [m]
    """

    STATE = (
        "offset_db",
        "failed_belief_db",
        "failed_threshold_db",
        "failed_uav_m",
        "delivered_belief_db",
        "delivered_gain_db",
        "_sum_db",
        "_count",
    )
    """The arrays that change from slot to slot (saved and restored by :mod:`ckmtool.resume`)."""

    def __init__(
        self, n: int, u: int, margin_db: float = CENSOR_MARGIN_DB, radius_m: float = CENSOR_RADIUS_M
    ):
        self.margin_db = float(margin_db)
        self.radius_m = float(radius_m)
        self.offset_db = np.zeros((n, u))
        self.failed_belief_db = np.full((n, u), -np.inf)
        """Highest map belief at which a link failed, before any delivery. [dB]"""
        self.failed_threshold_db = np.zeros((n, u))
        """``P_min - P_T`` of that failure. [dB]"""
        self.failed_uav_m = np.full((n, u, 3), np.nan)
        """The UAV position of the neighbourhood's first failure (the centre of the cap). [m]"""
        self.delivered_belief_db = np.full((n, u), np.inf)
        """Lowest map belief at which a link delivered. [dB]"""
        self.delivered_gain_db = np.full((n, u), -np.inf)
        """The true gain observed at that delivery (the floor above it). [dB]"""
        self._sum_db = np.zeros((n, u))
        self._count = np.zeros((n, u), dtype=np.int64)

    def reset(self, i: int) -> None:
        """A new mission in row ``i``: no correction."""
        self.offset_db[i] = 0.0
        self.failed_belief_db[i] = -np.inf
        self.failed_threshold_db[i] = 0.0
        self.failed_uav_m[i] = np.nan
        self.delivered_belief_db[i] = np.inf
        self.delivered_gain_db[i] = -np.inf
        self._sum_db[i] = 0.0
        self._count[i] = 0

    def _near(self, uav_m, rows) -> np.ndarray:
        """Whether each UAV position is within ``radius_m`` of the failure of its pair (False: none)."""
        centre = self.failed_uav_m.reshape(-1, 3)[rows]
        with np.errstate(invalid="ignore"):
            return np.linalg.norm(np.asarray(uav_m, dtype=float) - centre, axis=-1) <= self.radius_m

    def correct(self, belief_db: np.ndarray, rows: np.ndarray, uav_m: np.ndarray) -> np.ndarray:
        """The corrected belief of the flat pair indices ``rows`` (``row = mission * u + user``), the
        UAV at ``uav_m`` (one position per row). [dB]"""
        corrected = belief_db + self.offset_db.ravel()[rows]
        floor = belief_db >= self.delivered_belief_db.ravel()[rows]
        corrected = np.where(floor, np.maximum(corrected, self.delivered_gain_db.ravel()[rows]), corrected)
        failed = self.failed_belief_db.ravel()[rows]
        below = (self._count.ravel()[rows] == 0) & (belief_db <= failed + self.margin_db)
        below &= self._near(uav_m, rows)
        cap = self.failed_threshold_db.ravel()[rows] - self.margin_db
        return np.where(below, np.minimum(belief_db, cap), corrected)

    def update(self, raw_belief_db, observed_db, delivered, failed, threshold_db, uav_m) -> None:
        """Learn from one slot (arrays ``[n, u]``; entries outside ``delivered | failed`` are ignored).

        Parameters
        ----------
        raw_belief_db : ndarray
            The map's belief (uncorrected). [dB]
        observed_db : ndarray
            The true gain recovered from the achieved rate, where delivered. [dB]
        delivered, failed : ndarray of bool
            Bits arrived / associated but nothing arrived.
        threshold_db : ndarray
            ``P_min - P_T``: the gain a delivery needs at the transmit power used. [dB]
        uav_m : ndarray
            ``[n, 3]``: the UAV position of each mission in this slot. [m]
        """
        if delivered.any():
            residual = np.where(delivered, observed_db - raw_belief_db, 0.0)
            self._sum_db += residual
            self._count += delivered
            seen = self._count > 0
            self.offset_db[seen] = self._sum_db[seen] / self._count[seen]
            lower = delivered & (raw_belief_db < self.delivered_belief_db)
            self.delivered_belief_db[lower] = raw_belief_db[lower]
            self.delivered_gain_db[lower] = observed_db[lower]
        censored = failed & (self._count == 0)
        if censored.any():
            n, u = censored.shape
            uav = np.broadcast_to(np.asarray(uav_m, dtype=float)[:, None, :], (n, u, 3))
            near = self._near(uav.reshape(-1, 3), np.arange(n * u)).reshape(n, u)
            fresh = censored & ~near  # the first failure, or one outside the last neighbourhood
            self.failed_uav_m[fresh] = uav[fresh]
            self.failed_belief_db[fresh] = -np.inf
            higher = censored & (raw_belief_db > self.failed_belief_db)
            self.failed_belief_db[higher] = raw_belief_db[higher]
            self.failed_threshold_db[higher] = threshold_db[higher]


def make_compensation(name: str, n: int, u: int) -> OffsetCompensation | None:
    """The compensation ``name`` (:data:`COMPENSATIONS`) for ``n`` missions of ``u`` users; None for ``none``."""
    if name not in COMPENSATIONS:
        raise UserError(f"unknown compensation {name!r}; choose one of {', '.join(COMPENSATIONS)}")
    return None if name == "none" else OffsetCompensation(n, u)
