"""Channel knowledge: one gain-predictor protocol and one factory for every predictor in ckmtool.

Every predictor -- the oracle, the LoS-probability models, the KNN / ANN radio maps and every kind
of CKM -- answers the same call::

    gain_db = predictor.predict_gain_db(uav_m, gu_m, ctx=QueryContext(cep_m=5.0, rng=rng))

``uav_m`` and ``gu_m`` are ``[n, 3]`` (or one ``[3]`` position broadcast) in metres; ``gu_m`` are
the ground-user positions *as the UAV knows them* (reported, with a CEP error). The result is the
believed gain ``[n]`` in dB (float64). :class:`QueryContext` carries what only some predictors
need: the city (``scene``, for a bare CKM), the CEP of the reported positions (``cep_m``, which
sets the CKM's noise flag), a generator (``rng``, for uncertainty samples) and the true gain
(``truth_db``, for the oracle). Predictors ignore what they do not need.

:func:`make_predictor` builds a predictor by name: the mission-environment knowledge
(:data:`KNOWLEDGE`: ``oracle``, ``los``, ``ckm``, ``pec``, ``os``) and the methods that eval-ckm
compares (``robust``, ``plain``, ``knn``, ``ann``, ``los-fit``, ``los-preset``, ``los-<preset>``).
The two rules that used to be written at every call site live here once:

- which CKM kind a name needs (:func:`required_ckm_kind`: ``ckm``/``plain`` -> plain map,
  ``pec``/``os``/``robust`` -> robust map);
- which noise flag a CKM is given (:func:`noise_flag`: 1 iff the positions are noisy, i.e.
  CEP > 0, and the map is robust).

:func:`load_ckm` loads a CKM folder and checks its kind, its scene and its data set, raising
:class:`~ckmtool.artifacts.ArtifactError` with one clear line.

This module imports neither torch nor scikit-learn: they are imported when a CKM or a baseline
is built.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ckmtool.errors import UserError
from ckmtool.invocation import hint

KNOWLEDGE: tuple[str, ...] = ("oracle", "los", "ckm", "pec", "os")
"""Channel knowledge the UAV decides with (see :class:`~ckmtool.env.UavCommEnv`)."""
CKM_KNOWLEDGE: tuple[str, ...] = ("ckm", "pec", "os")
"""Knowledge variants that need a CKM."""
CKM_METHODS: tuple[str, ...] = ("robust", "plain")
"""eval-ckm methods that are a CKM (of that kind) at the reported position."""
_CKM_KIND = {"ckm": "plain", "pec": "robust", "os": "robust", "robust": "robust", "plain": "plain"}


# ------------------------------------------------------------------------------------- protocol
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


# ------------------------------------------------------------------------------------- rules
def required_ckm_kind(name: str) -> str | None:
    """CKM kind a knowledge variant or method needs: ``"plain"``, ``"robust"`` or None (no CKM).

    ``ckm`` (and eval-ckm's ``plain``) use the plain map; ``pec``, ``os`` (and ``robust``) the
    robust one; every other name needs no CKM.
    """
    return _CKM_KIND.get(name)


def noise_flag(kind: str, noisy: bool) -> float:
    """Noise-flag input of a CKM of ``kind``: 1.0 iff the positions are ``noisy`` and the map is robust.

    A plain map never saw flag 1 in training, so it always gets 0. Positions are noisy when they
    carry a CEP error (:attr:`QueryContext.noisy`, CEP > 0); training marks its noise-augmented
    rows as noisy (``ckmtool.ckm.training``).
    """
    return 1.0 if (noisy and kind == "robust") else 0.0


# ------------------------------------------------------------------------------------- predictors
class Oracle:
    """The world model at the TRUE positions (the upper bound): returns ``ctx.truth_db``."""

    name = "oracle"

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """``ctx.truth_db`` (the positions are ignored). [dB]"""
        if ctx.truth_db is None:
            raise UserError("the oracle predictor needs the true gain: pass ctx=QueryContext(truth_db=...)")
        return ctx.truth_db


class CkmPoint:
    """One CKM prediction per pair at the given (reported) position, in a fixed city.

    The noise flag follows :func:`noise_flag` from ``ctx.cep_m``. This is the env's ``ckm``
    (plain map) and ``os`` (robust map) knowledge and eval-ckm's ``plain`` and ``robust`` methods.

    Parameters
    ----------
    ckm : Ckm
        The map (anything with ``kind`` and this module's ``predict_gain_db``).
    scene : Scene
        The city the map is queried with (the UAV's belief; may differ from the world).
    name : str, optional
        Method name; default the CKM's kind.
    """

    def __init__(self, ckm, scene, name: str | None = None):
        self.ckm, self.scene = ckm, scene
        self.name = name if name is not None else ckm.kind

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """The CKM's gain at ``gu_m`` in :attr:`scene`. [dB]"""
        ctx = dataclasses.replace(ctx, scene=self.scene)
        return np.asarray(self.ckm.predict_gain_db(uav_m, gu_m, ctx=ctx), dtype=float)


class CkmChannel:
    """The paper's truth as a :class:`ckmtool.channel.ChannelModel`: a CKM at the TRUE position, flag 0.

    With ``truth: ckm`` the mission's delivery is decided by this instead of the world model, so
    belief and truth differ only by the positioning error (and, for the plain map, by the map).

    Parameters
    ----------
    ckm : Ckm
        The map that decides delivery (trained on ``scene``).
    scene : Scene
        The city flown in.
    """

    def __init__(self, ckm, scene):
        self.ckm, self.scene = ckm, scene
        self._ctx = QueryContext(scene=scene, cep_m=0.0)  # exact positions: flag 0

    def gain_db(self, uav_m, gu_m) -> np.ndarray:
        """The CKM's gain at the true user positions ``gu_m``. [dB]"""
        return np.asarray(self.ckm.predict_gain_db(uav_m, gu_m, ctx=self._ctx), dtype=float)


class CkmMedian:
    """``pec``: median of the CKM over ``k`` positions drawn around the reported one.

    :func:`ckmtool.ckm.uncertainty.gain_interval` evaluates all rows x ``k`` samples in one forward
    pass, drawing the candidates from ``ctx.rng``. With CEP = 0 every sample is the reported
    position, so ``k = 1`` is used.

    Parameters
    ----------
    ckm : Ckm
        The (robust) map.
    scene : Scene
        The city the map is queried with.
    cep_m, convention : float, str
        Error model of the reported positions the candidates are drawn from.
    k : int
        Candidates per user.
    name : str
        Method name.
    """

    def __init__(self, ckm, scene, cep_m: float, convention: str, k: int, name: str = "pec"):
        from ckmtool.ckm.uncertainty import gain_interval

        self._interval = gain_interval
        self.name, self.ckm, self.scene = name, ckm, scene
        self.cep_m, self.convention = cep_m, convention
        self.k = k if cep_m > 0 else 1

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """Median gain over the candidates (needs ``ctx.rng``). [dB]"""
        if ctx.rng is None:
            raise UserError(f"{self.name} draws uncertainty samples: pass ctx=QueryContext(rng=...)")
        out = self._interval(
            self.ckm,
            uav_m,
            gu_m,
            self.scene,
            cep_m=self.cep_m,
            convention=self.convention,
            k=self.k,
            rng=ctx.rng,
        )
        return out["median_db"]


# ------------------------------------------------------------------------------------- CKM artifacts
def check_ckm(
    ckm,
    *,
    kind: str | None = None,
    scene=None,
    require_trained: bool = False,
    purpose: str = "this run",
    source=None,
):
    """Refuse a CKM of the wrong kind or one that cannot be used on ``scene``; return ``ckm``.

    Parameters
    ----------
    ckm : Ckm
        The map (or an object with the same API).
    kind : {"plain", "robust"}, optional
        Required kind (see :func:`required_ckm_kind`).
    scene : Scene, optional
        The city the map will be queried with.
    require_trained : bool
        Refuse a scene the map was not trained on (stages: "a CKM from another scene"); otherwise
        only a scene the map cannot encode is refused (``Ckm.check_compatible``).
    purpose : str
        Who needs the map, for the messages (e.g. ``"knowledge 'pec'"``).
    source : path, optional
        Where the map was read from, for the messages.

    Raises
    ------
    ArtifactError
        Wrong kind, or not trained on ``scene`` with ``require_trained``.
    ValueError
        Not a CKM, or a scene it cannot encode.
    """
    from ckmtool.artifacts import ArtifactError

    where = f" at {source}" if source is not None else ""
    if not callable(getattr(ckm, "predict_gain_db", None)):
        raise UserError(
            f"{purpose} needs a CKM with predict_gain_db(uav_m, gu_m, *, ctx), got {type(ckm).__name__}"
        )
    got = getattr(ckm, "kind", None)
    if kind is not None and got != kind:
        raise ArtifactError(
            f"{purpose} needs a {kind} CKM, got kind={got!r}{where} "
            "(knowledge ckm uses the plain map, pec and os the robust map)"
        )
    if scene is not None:
        if require_trained:
            if not ckm.trained_on(scene):
                name = f"CKM {source}" if source is not None else "the CKM"
                raise ArtifactError(
                    f"{name} was trained on scene(s) {list(ckm.scene_ids)}, not on {scene.scene_id}; "
                    "retrain it on this data"
                )
        else:
            check = getattr(ckm, "check_compatible", None)
            if callable(check):
                check(scene)  # fail now, not at the first query, on a scene the map cannot encode
    return ckm


def load_ckm(
    folder,
    *,
    kind: str | None = None,
    scene=None,
    require_trained: bool = True,
    data_path=None,
    purpose: str = "this run",
):
    """Load a CKM folder written by train-ckm and check it (see :func:`check_ckm`).

    Parameters
    ----------
    folder : path
        The CKM folder (``ckm.json`` + ``model.pt``).
    kind : {"plain", "robust"}, optional
        Required kind.
    scene : Scene, optional
        The city the map will be used in; with ``require_trained`` (default) the map must have
        been trained on it.
    require_trained : bool
        See :func:`check_ckm`.
    data_path : path, optional
        The ``pathloss.parquet`` the map must have been trained on (SHA-256 recorded by
        train-ckm).
    purpose : str
        Who needs the map, for the messages.

    Raises
    ------
    ArtifactError
        Missing or unreadable folder, wrong kind, other scene or other data set.
    """
    from ckmtool.artifacts import ArtifactError, file_sha256
    from ckmtool.ckm.model import Ckm

    folder = Path(folder)
    try:
        ckm = Ckm.load(folder)
    except ValueError as exc:
        args = ("--kind", kind, "--name", folder.name) if kind else ()
        at = folder.parent.parent if folder.parent.name == "ckm" else None  # <out>/ckm/<name>
        how = hint("train-ckm", *args, out=at)
        raise ArtifactError(f"{purpose} needs a CKM: {exc} (run {how} first)") from None
    check_ckm(ckm, kind=kind, scene=scene, require_trained=require_trained, purpose=purpose, source=folder)
    if data_path is not None:
        source = ckm.training.get("source") or {}
        if source.get("data_sha256") != file_sha256(data_path):
            raise ArtifactError(f"CKM {folder} was trained on another data set than {data_path}; retrain it")
    return ckm


def resolve_ckm(name: str, *, ckm=None, ckm_folder=None, scene=None):
    """The CKM that knowledge / method ``name`` needs, given as an object or a folder; None if it needs none.

    The map is checked with :func:`check_ckm` against ``scene`` without ``require_trained`` (a
    map generalises to an unseen city of the same size that it can encode).
    """
    want = required_ckm_kind(name)
    if want is None:
        return None  # oracle, los and the baselines need no artifact; a ckm given for a sweep is ignored
    purpose = f"knowledge={name!r}" if name in KNOWLEDGE else f"method {name!r}"
    if ckm is not None and ckm_folder is not None:
        raise UserError("give either ckm (a loaded CKM) or ckm_path / ckm_folder (its folder), not both")
    if ckm is None:
        if ckm_folder is None:
            raise UserError(
                f"{purpose} needs a {want} CKM: pass ckm_path=<folder written by train-ckm> or ckm=<loaded Ckm>"
            )
        return load_ckm(ckm_folder, kind=want, scene=scene, require_trained=False, purpose=purpose)
    return check_ckm(ckm, kind=want, scene=scene, purpose=purpose)


# ------------------------------------------------------------------------------------- factory
def predictor_names() -> tuple[str, ...]:
    """Every name :func:`make_predictor` accepts."""
    from ckmtool.baselines import BASELINE_NAMES

    return KNOWLEDGE + CKM_METHODS + tuple(BASELINE_NAMES)


def make_predictor(
    name: str,
    *,
    radio,
    scene,
    belief_scene=None,
    ckm=None,
    ckm_folder=None,
    cep_m: float = 0.0,
    convention: str = "paper",
    uncertainty_k: int = 16,
    train_df=None,
    knn_neighbors: int = 10,
    ann_hidden: Sequence[int] = (128, 128),
    los_preset: str = "urban",
) -> GainPredictor:
    """Build the gain predictor called ``name``.

    Parameters
    ----------
    name : str
        Environment knowledge (``oracle``, ``los``, ``ckm``, ``pec``, ``os``), or an eval-ckm method
        (``robust``, ``plain``, ``knn``, ``ann``, ``los-fit``, ``los-preset``, ``los-<preset>``).
    radio : ckmtool.config.Radio
        Always given: the LoS models' free-space term uses ``radio.frequency_hz``.
    scene : Scene
        The world's city (KNN / ANN normalise positions by its ``size_m``).
    belief_scene : Scene, optional
        The city the CKM is queried with (default ``scene``); a stale map is
        ``belief_scene=original`` with ``scene=damaged``.
    ckm, ckm_folder : Ckm or path, optional
        The map of a CKM name (one of them; its kind must be :func:`required_ckm_kind`).
    cep_m, convention, uncertainty_k : float, str, int
        ``pec``: error model of the reported positions and candidates per user.
    train_df : pandas.DataFrame, optional
        Training rows (``uav_x_m .. gu_z_m``, ``gain_db``) the baselines are fitted to; required by
        ``knn``, ``ann`` and ``los-fit``.
    knn_neighbors, ann_hidden, los_preset
        Baseline settings (``eval_ckm`` section).

    Raises
    ------
    ValueError
        Unknown name, missing CKM or training data.
    """
    from ckmtool.config import Radio

    if not isinstance(radio, Radio):
        raise UserError(f"radio must be a ckmtool.config.Radio, got {type(radio).__name__}")
    belief_scene = scene if belief_scene is None else belief_scene
    if name == "oracle":
        return Oracle()
    if name == "los":
        from ckmtool.baselines import LosProbabilityModel

        return LosProbabilityModel.preset("urban", radio.frequency_hz, name="los")
    if required_ckm_kind(name) is not None:
        ckm = resolve_ckm(name, ckm=ckm, ckm_folder=ckm_folder, scene=belief_scene)
        if name == "pec":
            return CkmMedian(ckm, belief_scene, cep_m, convention, int(uncertainty_k))
        return CkmPoint(ckm, belief_scene, name)
    return _baseline(name, radio, scene, train_df, knn_neighbors, ann_hidden, los_preset)


def _baseline(name, radio, scene, train_df, knn_neighbors, ann_hidden, los_preset) -> GainPredictor:
    from ckmtool.baselines import BASELINE_NAMES, make_baseline

    if name not in BASELINE_NAMES:
        raise UserError(f"unknown predictor {name!r}; choose one of {', '.join(predictor_names())}")
    if name == "knn":
        model = make_baseline(name, n_neighbors=knn_neighbors, size_m=scene.size_m)
    elif name == "ann":
        model = make_baseline(name, hidden_layer_sizes=tuple(ann_hidden), size_m=scene.size_m)
    elif name == "los-preset":
        model = make_baseline(name, preset=los_preset, frequency_hz=radio.frequency_hz)
    else:
        model = make_baseline(name, frequency_hz=radio.frequency_hz)
    if train_df is None:
        if name in ("knn", "ann", "los-fit"):
            raise UserError(f"method {name!r} is fitted to data: pass train_df=<pathloss rows>")
        return model
    from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS

    return model.fit(
        train_df[UAV_COLUMNS].to_numpy(float),
        train_df[GU_COLUMNS].to_numpy(float),
        train_df["gain_db"].to_numpy(float),
    )
