"""The gain-predictor protocol: what every channel-gain predictor answers, and what a query carries.

Every predictor -- the oracle, the LoS-probability models, the KNN / ANN radio maps and every kind
of CKM -- answers the same call::

    gain_db = predictor.predict_gain_db(uav_m, gu_m, ctx=QueryContext(cep_m=5.0, rng=rng))

``uav_m`` and ``gu_m`` are ``[n, 3]`` (or one ``[3]`` position broadcast) in metres; ``gu_m`` are
the ground-user positions *as the UAV knows them* (reported, with a CEP error). The result is the
believed gain ``[n]`` in dB (float64). :class:`QueryContext` carries what only some predictors
need. The predictors themselves and the factory that builds them by name live in
:mod:`ckmtool.knowledge`; this module imports nothing of the project, so a predictor module
(:mod:`ckmtool.baselines`, :mod:`ckmtool.ckm`) can implement the protocol without importing the
factory that imports it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["DEFAULT_CONTEXT", "GainPredictor", "QueryContext", "TrainableGainPredictor", "noise_flag"]


@dataclass(frozen=True, eq=False)
class QueryContext:
    """What some predictors need besides the positions of a :meth:`GainPredictor.predict_gain_db` call."""

    scene: Any = None
    """The city of the query (:class:`~ckmtool.scene.Scene`); needed by a bare
    :class:`~ckmtool.ckm.model.Ckm`. Predictors built for one city (:class:`CkmPoint`,
    :class:`CkmMedian`) use their own."""
    cep_m: float = 0.0
    """CEP of the error in ``gu_m`` (0: exact positions). Sets the CKM noise flag. [m]"""
    rng: Any = None
    """Generator of any randomness (the uncertainty samples of :class:`CkmMedian`)."""
    truth_db: np.ndarray | None = None
    """True gain of the same rows at the true positions (only :class:`Oracle` reads it). [dB]"""

    @property
    def noisy(self) -> bool:
        """Whether ``gu_m`` are noisy (reported) positions: CEP > 0."""
        return self.cep_m > 0


DEFAULT_CONTEXT = QueryContext()
"""Exact positions, no scene, no generator, no truth: enough for the LoS, KNN and ANN models."""


@runtime_checkable
class GainPredictor(Protocol):
    """Protocol of every channel-gain predictor in ckmtool.

    Attributes
    ----------
    name : str
        Short method name used in tables and logs (e.g. ``"knn"``, ``"pec"``).
    """

    name: str

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """Believed channel gain ``[n]`` of UAV positions ``uav_m`` and GU positions ``gu_m``. [dB]

        Parameters
        ----------
        uav_m, gu_m : array_like [n, 3] or [3]
            UAV positions and ground-user positions as known to the UAV (one position is
            broadcast). [m]
        ctx : QueryContext
            Scene, CEP of ``gu_m``, generator and truth, for the predictors that need them.
        """
        ...


@runtime_checkable
class TrainableGainPredictor(GainPredictor, Protocol):
    """A :class:`GainPredictor` fitted to measured gains (the baselines of :mod:`ckmtool.baselines`)."""

    def fit(self, uav_m, gu_m, gain_db) -> TrainableGainPredictor:
        """Fit to ``gain_db`` [n] (dB) measured between ``uav_m`` and ``gu_m`` (m); return ``self``."""
        ...


def noise_flag(kind: str, noisy: bool) -> float:
    """Noise-flag input of a CKM of ``kind``: 1.0 iff the positions are ``noisy`` and the map is robust.

    A plain map never saw flag 1 in training, so it always gets 0. Positions are noisy when they
    carry a CEP error (:attr:`QueryContext.noisy`, CEP > 0); training marks its noise-augmented
    rows as noisy (``ckmtool.ckm.training``).
    """
    return 1.0 if (noisy and kind == "robust") else 0.0
