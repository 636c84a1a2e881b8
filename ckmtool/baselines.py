"""Channel-gain baselines: the LoS-probability model, KNN and ANN radio maps.

Every predictor follows the protocol :class:`ckmtool.predictor.GainPredictor` (as do the oracle
and the neural CKM); the baselines are also fitted (:class:`ckmtool.predictor.TrainableGainPredictor`)
and need nothing from the query context::

    model = make_baseline("knn").fit(uav_m, gu_m, gain_db)   # fit returns the model itself
    gain_db = model.predict_gain_db(uav_m, gu_m)              # [n] dB, gain = -path loss

:func:`ckmtool.knowledge.make_predictor` builds them with the run's radio (frequency) and scene.

Positions are metres in the scene frame, ``uav_m`` ``[n, 3]`` or a single ``[3]`` position broadcast
against ``gu_m`` ``[n, 3]``; gains are dB (negative numbers, see :mod:`ckmtool.units`).

Methods (names accepted by :func:`make_baseline`):

``los-fit``
    Al-Hourani LoS-probability model (below) with ``(a, b, eta_LoS, eta_NLoS)`` fitted to the
    training data by least squares.
``los-preset`` / ``los-suburban`` / ``los-urban`` / ``los-dense-urban`` / ``los-high-rise``
    The same model with the published environment parameters; ``fit`` leaves them unchanged.
    ``los-preset`` is the urban preset unless ``preset=...`` is given. This is the paper's
    "LoS-based PPO" channel model (Sec. V).
``knn``
    k-nearest-neighbour radio map on normalised positions (scikit-learn), as in the paper's
    reference [21] (grid / KNN radio maps).
``ann``
    Multilayer perceptron (scikit-learn) on standardised positions plus distance and elevation.
``gp``
    Gaussian-process (kriging) map with input uncertainty (:class:`GpGainModel`): a least-squares
    trend in the link's LoS state and distance, plus the users' residuals kriged over their
    horizontal positions, averaged over the position error of the query.

The LoS model
-------------
A. Al-Hourani, S. Kandeepan, S. Lardner, "Optimal LAP altitude for maximum coverage",
IEEE Wireless Communications Letters 3(6), 2014, eqs. (1)-(5)::

    theta  = (180 / pi) * atan2(|h|, r)                      elevation angle [deg]
    P_LoS  = 1 / (1 + a * exp(-b * (theta - a)))             (eq. 2)
    PL     = FSPL(d) + eta_LoS * P_LoS + eta_NLoS * (1 - P_LoS)   mean path loss [dB] (eq. 5)
    FSPL   = 20 log10(4 pi d f / c)                           (Friis, ITU-R P.525)
    gain   = -PL

with ``h`` the UAV height above the ground user, ``r`` the horizontal distance and ``d`` the 3-D
distance (clamped below at ``min_distance_m``). The absolute value of ``h`` keeps the model
defined when a user stands above the UAV. The paper writes ``tan^-1(h / r)``; as in Al-Hourani the
angle is in degrees, which is what the published ``a, b`` values assume.

Persistence
-----------
:class:`LosProbabilityModel` round-trips through :meth:`~LosProbabilityModel.to_dict` /
:meth:`~LosProbabilityModel.from_dict` (plain JSON types). The scikit-learn models are not
persisted: they are cheap and deterministic (fixed ``random_state``), so evaluation refits them on
the training split.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar

import numpy as np
from sklearn.compose import TransformedTargetRegressor
from sklearn.exceptions import NotFittedError
from sklearn.neighbors import KNeighborsRegressor
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from ckmtool.errors import UserError
from ckmtool.predictor import DEFAULT_CONTEXT, QueryContext, TrainableGainPredictor
from ckmtool.scene import DEFAULT_SIZE_M
from ckmtool.units import free_space_path_loss_db

"""Default scene extent used to normalise positions, as in :class:`ckmtool.scene.SceneParams`. [m]"""

LOS_PRESETS: dict[str, tuple[float, float, float, float]] = {
    "suburban": (4.88, 0.43, 0.1, 21.0),
    "urban": (9.61, 0.16, 1.0, 20.0),
    "dense-urban": (12.08, 0.11, 1.6, 23.0),
    "high-rise": (27.23, 0.08, 2.3, 34.0),
}
"""Al-Hourani et al. (2014), Table I: environment -> ``(a, b, eta_LoS [dB], eta_NLoS [dB])``."""

BASELINE_NAMES: tuple[str, ...] = ("knn", "ann", "gp", "los-fit", "los-preset") + tuple(
    f"los-{p}" for p in LOS_PRESETS
)
"""Every name :func:`make_baseline` accepts."""


# ---------------------------------------------------------------------------------------- inputs
def _as_positions(uav_m, gu_m) -> tuple[np.ndarray, np.ndarray]:
    """Validate and broadcast UAV and GU positions to two ``[n, 3]`` float arrays. [m]"""
    uav = np.asarray(uav_m, dtype=float)
    gu = np.asarray(gu_m, dtype=float)
    for label, arr in (("uav_m", uav), ("gu_m", gu)):
        if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
            raise UserError(f"{label} must have shape [3] or [n, 3] (x, y, z in metres), got {arr.shape}")
    uav2, gu2 = np.atleast_2d(uav), np.atleast_2d(gu)
    try:
        n = np.broadcast_shapes(uav2.shape, gu2.shape)[0]
    except ValueError:
        raise UserError(
            f"uav_m {uav.shape} and gu_m {gu.shape} do not broadcast: need the same n, or a single [3] position"
        ) from None
    for label, arr in (("uav_m", uav2), ("gu_m", gu2)):
        if not np.all(np.isfinite(arr)):
            bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
            raise UserError(f"{label} contains NaN or infinite values (first at row {bad})")
    return np.broadcast_to(uav2, (n, 3)), np.broadcast_to(gu2, (n, 3))


def _as_training_data(uav_m, gu_m, gain_db) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    uav, gu = _as_positions(uav_m, gu_m)
    y = np.asarray(gain_db, dtype=float)
    if y.ndim != 1 or len(y) != len(uav):
        raise UserError(f"gain_db must have shape [{len(uav)}] to match the positions, got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise UserError(
            f"gain_db contains NaN or infinite values (first at index {np.flatnonzero(~np.isfinite(y))[0]})"
        )
    if len(y) == 0:
        raise UserError("cannot fit on an empty data set")
    return uav, gu, y


def geometry(uav_m, gu_m, min_distance_m: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """3-D distance, horizontal distance and elevation angle between UAVs and ground users.

    Parameters
    ----------
    uav_m, gu_m : array_like [n, 3] or [3]
        Positions (broadcast against each other). [m]
    min_distance_m : float
        Lower clamp on the 3-D distance so that co-located points keep a finite path loss. [m]

    Returns
    -------
    distance_m : ndarray [n]
        ``max(|uav - gu|, min_distance_m)``. [m]
    horizontal_m : ndarray [n]
        ``r = |(uav - gu)_xy|``. [m]
    elevation_deg : ndarray [n]
        ``theta = (180/pi) atan2(|h|, r)`` with ``h = z_uav - z_gu``, in [0, 90]. [deg]
    """
    uav, gu = _as_positions(uav_m, gu_m)
    delta = uav - gu
    r = np.hypot(delta[:, 0], delta[:, 1])
    h = np.abs(delta[:, 2])
    d = np.maximum(np.sqrt(r**2 + h**2), min_distance_m)
    return d, r, np.degrees(np.arctan2(h, r))


# ------------------------------------------------------------------------------------ LoS model
def los_probability_from_elevation(elevation_deg, a: float, b: float) -> np.ndarray:
    """Al-Hourani LoS probability ``P_LoS = 1 / (1 + a exp(-b (theta - a)))`` (2014, eq. 2).

    Parameters
    ----------
    elevation_deg : array_like
        Elevation angle ``theta``. [deg]
    a, b : float
        Environment constants (S-curve parameters, > 0), see :data:`LOS_PRESETS`.

    Returns
    -------
    ndarray
        Probability in (0, 1). [-]
    """
    theta = np.asarray(elevation_deg, dtype=float)
    # a * exp(-b (theta - a)) = exp(log(a) - b (theta - a)); 1 / (1 + e^z) = exp(-logaddexp(0, z)), no overflow.
    return np.exp(-np.logaddexp(0.0, math.log(a) - b * (theta - a)))


class LosProbabilityModel:
    """Al-Hourani LoS-probability mean path-loss model (see the module docstring for formulas).

    Parameters
    ----------
    a, b : float
        S-curve constants of ``P_LoS`` (> 0); ``a`` in degrees, ``b`` in 1/degree.
    eta_los_db, eta_nlos_db : float
        Mean excess loss on top of free space for LoS and NLoS links (>= 0). [dB]
    frequency_hz : float
        Carrier frequency of the free-space term. [Hz]
    trainable : bool
        If True, :meth:`fit` estimates ``(a, b, eta_los_db, eta_nlos_db)`` by least squares; if False,
        :meth:`fit` keeps the given (preset) parameters and only returns ``self``.
    name : str, optional
        Method name; defaults to ``"los-fit"`` (trainable) or ``"los-preset"``.
    min_distance_m : float
        Lower clamp on the 3-D distance inside FSPL. [m]

    References
    ----------
    A. Al-Hourani, S. Kandeepan, S. Lardner, "Optimal LAP altitude for maximum coverage", IEEE WCL 3(6),
    pp. 569-572, 2014 (eqs. 2 and 5, Table I).
    """

    PARAM_NAMES = ("a", "b", "eta_los_db", "eta_nlos_db")

    def __init__(
        self,
        a: float,
        b: float,
        eta_los_db: float,
        eta_nlos_db: float,
        frequency_hz: float = 2e9,
        *,
        trainable: bool = True,
        name: str | None = None,
        min_distance_m: float = 1.0,
    ):
        self.a, self.b = float(a), float(b)
        self.eta_los_db, self.eta_nlos_db = float(eta_los_db), float(eta_nlos_db)
        self.frequency_hz = float(frequency_hz)
        self.trainable = bool(trainable)
        self.min_distance_m = float(min_distance_m)
        self.name = name if name is not None else ("los-fit" if self.trainable else "los-preset")
        self.fit_cost_: float | None = None
        self._check()

    def _check(self) -> None:
        vals = dict(zip(self.PARAM_NAMES, self.params, strict=True))
        if not all(math.isfinite(v) for v in vals.values()):
            raise UserError(f"LoS parameters must be finite, got {vals}")
        if not (self.a > 0 and self.b > 0):
            raise UserError(f"LoS parameters a and b must be > 0, got a={self.a}, b={self.b}")
        if self.eta_los_db < 0 or self.eta_nlos_db < 0:
            raise UserError(
                f"excess losses must be >= 0 dB, got eta_los_db={self.eta_los_db}, eta_nlos_db={self.eta_nlos_db}"
            )
        if not (math.isfinite(self.frequency_hz) and self.frequency_hz > 0):
            raise UserError(f"frequency_hz must be > 0, got {self.frequency_hz}")
        if not self.min_distance_m > 0:
            raise UserError(f"min_distance_m must be > 0, got {self.min_distance_m}")

    @property
    def params(self) -> tuple[float, float, float, float]:
        """``(a, b, eta_los_db, eta_nlos_db)``."""
        return (self.a, self.b, self.eta_los_db, self.eta_nlos_db)

    def __repr__(self) -> str:
        return (
            f"LosProbabilityModel(a={self.a:.6g}, b={self.b:.6g}, eta_los_db={self.eta_los_db:.6g}, "
            f"eta_nlos_db={self.eta_nlos_db:.6g}, frequency_hz={self.frequency_hz:.6g}, name={self.name!r})"
        )

    @classmethod
    def preset(
        cls, name: str, /, frequency_hz: float = 2e9, *, trainable: bool = False, **kw
    ) -> LosProbabilityModel:
        """Model with the Al-Hourani (2014, Table I) parameters of an environment.

        Parameters
        ----------
        name : {"suburban", "urban", "dense-urban", "high-rise"}
            Environment.
        frequency_hz : float
            Carrier frequency. [Hz]
        trainable : bool
            Whether :meth:`fit` may move the parameters (default: no, the preset is kept).
        **kw
            Further constructor arguments (``name``, ``min_distance_m``); the default name is
            ``"los-<preset>"``.
        """
        if name not in LOS_PRESETS:
            raise UserError(f"unknown LoS preset {name!r}; choose one of {', '.join(LOS_PRESETS)}")
        kw.setdefault("name", f"los-{name}")
        return cls(*LOS_PRESETS[name], frequency_hz, trainable=trainable, **kw)

    # -------------------------------------------------------------------------------- prediction
    def los_probability(self, uav_m, gu_m) -> np.ndarray:
        """LoS probability ``P_LoS(theta)`` [n] of each UAV-GU link (Al-Hourani eq. 2). [-]"""
        _, _, theta = geometry(uav_m, gu_m, self.min_distance_m)
        return los_probability_from_elevation(theta, self.a, self.b)

    def path_loss_db(self, uav_m, gu_m) -> np.ndarray:
        """Mean path loss ``FSPL(d) + eta_LoS P_LoS + eta_NLoS (1 - P_LoS)`` [n] (Al-Hourani eq. 5). [dB]"""
        d, _, theta = geometry(uav_m, gu_m, self.min_distance_m)
        return self._path_loss(free_space_path_loss_db(d, self.frequency_hz), theta, self.params)

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """Mean channel gain ``-path_loss_db`` [n] (``ctx`` is not needed). [dB]"""
        return -self.path_loss_db(uav_m, gu_m)

    @staticmethod
    def _path_loss(fspl_db, theta_deg, params) -> np.ndarray:
        a, b, eta_los, eta_nlos = params
        p = los_probability_from_elevation(theta_deg, a, b)
        return fspl_db + eta_nlos + (eta_los - eta_nlos) * p

    # -------------------------------------------------------------------------------- fitting
    def fit(self, uav_m, gu_m, gain_db) -> LosProbabilityModel:
        """Least-squares fit of ``(a, b, eta_LoS, eta_NLoS)`` to measured gains; returns ``self``.

        Minimises ``sum_i (gain_i + PL_i(a, b, eta_LoS, eta_NLoS))^2`` (dB^2) with
        ``scipy.optimize.least_squares`` (trust-region reflective) under the bounds ``a > 0``,
        ``b > 0``, ``eta >= 0``. The search starts from the urban preset and, because ``a`` and ``b``
        trade off against each other, also from the other presets; the lowest cost wins
        (deterministic). The final cost (half the sum of squares) is stored in ``fit_cost_``.

        If the model is not ``trainable`` (a preset) the data are validated and ignored.

        Parameters
        ----------
        uav_m, gu_m : array_like [n, 3] (or [3] for one of them)
            Link end points. [m]
        gain_db : array_like [n]
            Measured channel gain (negative). [dB]
        """
        uav, gu, y = _as_training_data(uav_m, gu_m, gain_db)
        if not self.trainable:
            return self
        try:
            from scipy.optimize import least_squares
        except ImportError as exc:  # pragma: no cover - scipy ships with scikit-learn
            raise ImportError("LosProbabilityModel.fit needs scipy (a scikit-learn dependency)") from exc
        if len(y) < 4:
            raise UserError(f"need at least 4 samples to fit 4 LoS parameters, got {len(y)}")
        d, _, theta = geometry(uav, gu, self.min_distance_m)
        fspl = free_space_path_loss_db(d, self.frequency_hz)

        def residual(p):
            return -self._path_loss(fspl, theta, p) - y

        lower = (1e-6, 1e-6, 0.0, 0.0)
        starts = [LOS_PRESETS["urban"]] + [v for k, v in LOS_PRESETS.items() if k != "urban"]
        best = None
        for x0 in starts:
            res = least_squares(residual, x0, bounds=(lower, np.inf), method="trf", x_scale="jac")
            if best is None or res.cost < best.cost - 1e-12:
                best = res
        self.a, self.b, self.eta_los_db, self.eta_nlos_db = (float(v) for v in best.x)
        self.fit_cost_ = float(best.cost)
        return self

    # -------------------------------------------------------------------------------- persistence
    def to_dict(self) -> dict:
        """Plain-JSON description; :meth:`from_dict` rebuilds an identical model."""
        return {
            "kind": "los-probability",
            "name": self.name,
            "a": self.a,
            "b": self.b,
            "eta_los_db": self.eta_los_db,
            "eta_nlos_db": self.eta_nlos_db,
            "frequency_hz": self.frequency_hz,
            "trainable": self.trainable,
            "min_distance_m": self.min_distance_m,
        }

    @classmethod
    def from_dict(cls, data: dict) -> LosProbabilityModel:
        """Inverse of :meth:`to_dict`."""
        if data.get("kind", "los-probability") != "los-probability":
            raise UserError(f"not a LoS-probability model description (kind={data.get('kind')!r})")
        missing = [k for k in cls.PARAM_NAMES if k not in data]
        if missing:
            raise UserError(f"LoS model description lacks {', '.join(missing)}")
        return cls(
            *(data[k] for k in cls.PARAM_NAMES),
            data.get("frequency_hz", 2e9),
            trainable=data.get("trainable", True),
            name=data.get("name"),
            min_distance_m=data.get("min_distance_m", 1.0),
        )


# ------------------------------------------------------------------------------ sklearn models
def _check_size(size_m) -> tuple[float, float, float]:
    size = tuple(float(s) for s in size_m)
    if len(size) != 3 or not all(math.isfinite(s) and s > 0 for s in size):
        raise UserError(f"size_m must be three positive lengths, got {size_m}")
    return size


def position_features(uav_m, gu_m, size_m=DEFAULT_SIZE_M) -> np.ndarray:
    """The paper's 6 position features: ``[uav_xyz, gu_xyz] / (Lx, Ly, Lz)``. [n, 6], dimensionless"""
    uav, gu = _as_positions(uav_m, gu_m)
    scale = np.asarray(_check_size(size_m))
    return np.hstack([uav / scale, gu / scale])


def ann_features(uav_m, gu_m, size_m=DEFAULT_SIZE_M, min_distance_m: float = 1.0) -> np.ndarray:
    """Position features plus ``d / |size|``, ``log10(d / 1 m)`` and ``theta / 90 deg``. [n, 9]"""
    d, _, theta = geometry(uav_m, gu_m, min_distance_m)
    diag = float(np.linalg.norm(_check_size(size_m)))
    return np.column_stack([position_features(uav_m, gu_m, size_m), d / diag, np.log10(d), theta / 90.0])


class _SklearnGainModel:
    """Common fit/predict plumbing; subclasses set ``name``, ``_features`` and ``_make_estimator``."""

    name = "sklearn"

    def _features(self, uav_m, gu_m) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _make_estimator(self, n_samples: int):  # pragma: no cover - abstract
        raise NotImplementedError

    def fit(self, uav_m, gu_m, gain_db):
        """Fit to gains ``gain_db`` [n] (dB) between ``uav_m`` and ``gu_m`` [m]; returns ``self``."""
        uav, gu, y = _as_training_data(uav_m, gu_m, gain_db)
        self.estimator_ = self._make_estimator(len(y))
        self.estimator_.fit(self._features(uav, gu), y)
        return self

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """Predicted channel gain [n] (``ctx`` is not needed). [dB]"""
        if not hasattr(self, "estimator_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted yet; call fit() first")
        x = self._features(uav_m, gu_m)
        return np.asarray(self.estimator_.predict(x), dtype=float).reshape(len(x))


class KnnGainModel(_SklearnGainModel):
    """k-nearest-neighbour radio map (cf. the paper's reference [21]).

    The gain of a query link is the (inverse-distance weighted) mean gain of the ``n_neighbors``
    training links nearest in the 6-D feature space of :func:`position_features` (UAV and GU
    positions divided by the scene size, Euclidean metric). Deterministic (no randomness).

    Parameters
    ----------
    n_neighbors : int
        Number of neighbours ``k`` (must not exceed the number of training samples).
    weights : {"distance", "uniform"}
        Neighbour weighting of :class:`sklearn.neighbors.KNeighborsRegressor`.
    size_m : tuple of 3 floats
        Scene extent used to normalise positions. [m]
    """

    name = "knn"

    def __init__(self, n_neighbors: int = 10, weights: str = "distance", size_m=DEFAULT_SIZE_M):
        if int(n_neighbors) < 1:
            raise UserError(f"n_neighbors must be >= 1, got {n_neighbors}")
        if weights not in ("distance", "uniform"):
            raise UserError(f"weights must be 'distance' or 'uniform', got {weights!r}")
        self.n_neighbors = int(n_neighbors)
        self.weights = weights
        self.size_m = _check_size(size_m)

    def _features(self, uav_m, gu_m):
        return position_features(uav_m, gu_m, self.size_m)

    def _make_estimator(self, n_samples):
        if n_samples < self.n_neighbors:
            raise UserError(f"KNN needs at least n_neighbors={self.n_neighbors} samples, got {n_samples}")
        return KNeighborsRegressor(n_neighbors=self.n_neighbors, weights=self.weights)


ANN_MAX_ITER = 200
"""Epochs of the ANN's training at most (early stopping may end it sooner; on the small profile it
runs all of them)."""
ANN_FIT_THREADS = 1
"""BLAS threads of the ANN's training. Its matrix products are one batch by one layer (200 x 128),
so small that more threads only add synchronisation: on two busy cores the default two threads made
``eval-ckm``'s ANN ten times slower. Each product is the same on one thread, and so are the fitted
weights (``eval-ckm``'s ``metrics.json`` is byte-identical)."""

_ON_EPOCH: ContextVar[Callable[[int, int], None] | None] = ContextVar("ckmtool_ann_epochs", default=None)


@contextmanager
def reporting_epochs(update: Callable[[int, int], None]) -> Iterator[None]:
    """Report every epoch of the :class:`AnnGainModel` fits in the block as ``update(done, total)``
    (a progress bar's update; ``total`` is ``max_iter``, lowered to ``done`` when early stopping
    ends the training sooner). The training itself is unchanged."""
    token = _ON_EPOCH.set(update)
    try:
        yield
    finally:
        _ON_EPOCH.reset(token)


class _EpochMLPRegressor(MLPRegressor):
    """:class:`~sklearn.neural_network.MLPRegressor` that reports ``(n_iter_, max_iter)`` to the
    :func:`reporting_epochs` block after each epoch (read when it is called: the pipeline fits a
    clone). The hook is the method scikit-learn calls once per epoch (early-stopping bookkeeping);
    the training is the parent's own, and should the hook's name change, only the reports stop."""

    def _update_no_improvement_count(self, *args, **kwargs):
        super()._update_no_improvement_count(*args, **kwargs)
        update = _ON_EPOCH.get()
        if update is not None:
            update(self.n_iter_, self.max_iter)


class AnnGainModel(_SklearnGainModel):
    """Multilayer-perceptron radio map (scikit-learn), the ANN baseline of the paper's reference [21].

    Pipeline: :func:`ann_features` (6 normalised positions, normalised and log10 3-D distance,
    elevation angle) -> ``StandardScaler`` -> ``MLPRegressor`` (ReLU, Adam). The target (dB) is
    standardised too (``TransformedTargetRegressor``), which makes training insensitive to the
    ~-100 dB offset. Deterministic for a fixed ``random_state`` (weights init and the
    early-stopping validation split).

    Parameters
    ----------
    hidden_layer_sizes : tuple of int
        Hidden layer widths.
    max_iter : int
        Maximum number of epochs.
    random_state : int
        Seed of the weight initialisation, batch shuffling and validation split.
    early_stopping : bool
        Hold out 10 % of the training data and stop when its score stalls.
    size_m : tuple of 3 floats
        Scene extent used to normalise positions. [m]
    **mlp_kw
        Further :class:`sklearn.neural_network.MLPRegressor` arguments (e.g. ``alpha``,
        ``learning_rate_init``).
    """

    name = "ann"

    def __init__(
        self,
        hidden_layer_sizes=(128, 128),
        max_iter: int = ANN_MAX_ITER,
        random_state: int = 0,
        early_stopping: bool = True,
        size_m=DEFAULT_SIZE_M,
        **mlp_kw,
    ):
        self.hidden_layer_sizes = tuple(int(h) for h in hidden_layer_sizes)
        self.max_iter = int(max_iter)
        self.random_state = int(random_state)
        self.early_stopping = bool(early_stopping)
        self.size_m = _check_size(size_m)
        self.mlp_kw = dict(mlp_kw)

    def _features(self, uav_m, gu_m):
        return ann_features(uav_m, gu_m, self.size_m)

    def fit(self, uav_m, gu_m, gain_db):
        """Fit on :data:`ANN_FIT_THREADS` BLAS threads, each epoch reported to the block's
        :func:`reporting_epochs` (if any); returns ``self``."""
        from threadpoolctl import threadpool_limits

        with threadpool_limits(ANN_FIT_THREADS, user_api="blas"):
            super().fit(uav_m, gu_m, gain_db)
        update = _ON_EPOCH.get()
        if update is not None:
            done = self.estimator_.regressor_["mlp"].n_iter_
            update(done, done)  # the bar ends at its total, also after an early stop
        return self

    def _make_estimator(self, n_samples):
        # sklearn's early stopping needs a validation split of at least 2 samples.
        early = self.early_stopping and n_samples >= 20
        mlp = _EpochMLPRegressor(
            hidden_layer_sizes=self.hidden_layer_sizes,
            max_iter=self.max_iter,
            random_state=self.random_state,
            early_stopping=early,
            **self.mlp_kw,
        )
        return TransformedTargetRegressor(
            regressor=Pipeline([("scale", StandardScaler()), ("mlp", mlp)]), transformer=StandardScaler()
        )


# ------------------------------------------------------------------------------------------ gp
class GpGainModel:
    r"""Kriging radio map with input uncertainty: trend + Gaussian process of the user's position.

    ``gain = trend(link) + z(w_xy)``. **Trend**: least squares of the gain on ``[1, los, log10 d,
    los log10 d, sin(elevation), los sin(elevation)]``, ``los`` the scene's straight-segment test
    (:func:`ckmtool.ckm.city.segments_clear`). **Residual field**: the mean residual of each training
    user (links that share a position) is a sample of a zero-mean Gaussian process with the
    exponential covariance ``s^2 exp(-h / l)`` plus a nugget ``tau^2`` (measurement noise and all
    that is not spatial); ``tau^2, s^2, l`` are fitted to the empirical semivariogram of the users'
    residuals (:func:`ckmtool.ckm.kriging.fit_exponential_variogram`:
    ``gamma(h) = tau^2 + s^2 (1 - exp(-h / l))``; Cressie 1993, Sec. 2.6). Prediction at a position:
    simple kriging from the ``neighbors`` nearest users (:class:`ckmtool.ckm.kriging.
    ExponentialKriging` with the nugget). **Input uncertainty**: a query at CEP ``c`` (``ctx``)
    averages the kriged field over the true position, ``N(w, sigma^2 I)`` horizontally (``sigma``
    :func:`ckmtool.positioning.error_sigma_m` of ``convention``), by a 3 x 3 Gauss-Hermite rule --
    the posterior mean under a flat prior, the counterpart of a GP with uncertain inputs (e.g.
    arXiv 2509.20059); the trend is taken at the reported position.

    Parameters
    ----------
    scene : Scene, optional
        The city (LoS test of the trend); None: open ground (every link LoS).
    convention : str
        CEP convention of the queries' errors.
    neighbors : int
        Users per kriging prediction.
    seed : int
        Seed of the semivariogram's user subset.
    """

    name = "gp"

    def __init__(self, scene=None, *, convention: str = "paper", neighbors: int = 32, seed: int = 0):
        from ckmtool.ckm.city import CityGeometry

        self.scene, self.convention = scene, convention
        self.neighbors, self.seed = int(neighbors), int(seed)
        self._city = None if scene is None else CityGeometry.from_scene(scene)

    def _design(self, uav, gu) -> np.ndarray:
        from ckmtool.ckm.city import segments_clear

        d, _, theta = geometry(uav, gu)
        los = np.ones(len(d)) if self._city is None else segments_clear(self._city, uav, gu).astype(float)
        logd, sine = np.log10(d), np.sin(np.radians(theta))
        return np.column_stack([np.ones(len(d)), los, logd, los * logd, sine, los * sine])

    def fit(self, uav_m, gu_m, gain_db) -> GpGainModel:
        """Fit trend, semivariogram and the users' residuals; returns ``self``."""
        from ckmtool.ckm.kriging import ExponentialKriging, fit_exponential_variogram, mean_per_position

        uav, gu, y = _as_training_data(uav_m, gu_m, gain_db)
        x = self._design(uav, gu)
        self.coef_ = np.linalg.lstsq(x, y, rcond=None)[0]
        residual = y - x @ self.coef_
        xy, values = mean_per_position(gu[:, :2], residual)
        if len(xy) < 3:
            raise UserError(f"the gp baseline needs at least 3 training users, got {len(xy)}")
        self.nugget_, self.sill_, self.range_m_ = fit_exponential_variogram(xy, values, seed=self.seed)
        self._kriging = ExponentialKriging(
            xy,
            values,
            corr_m=self.range_m_,
            neighbors=self.neighbors,
            nugget=self.nugget_ / max(self.sill_, 1e-12),
        )
        return self

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """Trend at the reported position + the kriged field averaged over its error (``ctx.cep_m``). [dB]"""
        from ckmtool.positioning import error_sigma_m, gauss_hermite_2d

        if not hasattr(self, "coef_"):
            raise NotFittedError("GpGainModel is not fitted yet; call fit() first")
        uav, gu = _as_positions(uav_m, gu_m)
        trend = self._design(uav, gu) @ self.coef_
        xy = gu[:, :2]
        if not ctx.cep_m > 0:
            return trend + self._kriging.predict(xy)
        sigma = error_sigma_m(float(ctx.cep_m), self.convention)
        field = np.zeros(len(xy))
        for node, weight in zip(*gauss_hermite_2d(3), strict=True):
            field += weight * self._kriging.predict(xy + sigma * node)
        return trend + field


# ------------------------------------------------------------------------------------- factory
def make_baseline(name: str, **kw) -> TrainableGainPredictor:
    """Build a baseline by method name (see :data:`BASELINE_NAMES`); ``kw`` go to its constructor.

    ``"los-fit"`` is a trainable :class:`LosProbabilityModel` starting from the urban preset;
    ``"los-<preset>"`` is the fixed preset; ``"los-preset"`` is the fixed preset given by
    ``preset=`` (default ``"urban"``). The returned object's ``name`` equals ``name``.

    Raises
    ------
    ValueError
        For an unknown name.
    """
    if name == "knn":
        return KnnGainModel(**kw)
    if name == "ann":
        return AnnGainModel(**kw)
    if name == "gp":
        return GpGainModel(**kw)
    if name == "los-fit":
        preset = kw.pop("preset", "urban")
        return LosProbabilityModel.preset(preset, trainable=True, name="los-fit", **kw)
    if name == "los-preset":
        preset = kw.pop("preset", "urban")
        return LosProbabilityModel.preset(preset, trainable=False, name="los-preset", **kw)
    if name.startswith("los-") and name[4:] in LOS_PRESETS:
        return LosProbabilityModel.preset(name[4:], trainable=False, name=name, **kw)
    raise UserError(f"unknown method {name!r}; choose one of {', '.join(BASELINE_NAMES)}")
