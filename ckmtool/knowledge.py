"""Channel knowledge: the predictors of ckmtool and one factory that builds each by name.

Every predictor -- the oracle, the LoS-probability models, the KNN / ANN radio maps and every kind
of CKM -- answers the protocol of :mod:`ckmtool.predictor`::

    gain_db = predictor.predict_gain_db(uav_m, gu_m, ctx=QueryContext(cep_m=5.0, rng=rng))

(``gu_m`` are the ground-user positions *as the UAV knows them*; the protocol, :class:`QueryContext`
and :func:`noise_flag` are re-exported here). :func:`make_predictor` builds a predictor by name: the
mission-environment knowledge and the methods that eval-ckm compares (``robust``, ``plain``, ``knn``,
``ann``, ``los-fit``, ``los-preset``, ``los-<preset>``). Which CKM kind a name needs is one rule,
:func:`required_ckm_kind` (``ckm``/``plain`` -> plain map, ``pec``/``os``/``robust`` -> robust map).

Each knowledge variant is one :class:`KnowledgeVariant` record in :data:`VARIANTS`: its CKM kind, its
power mode, its part in the damaged city, its figure style and how its predictor is built. The
built-in ones are :data:`ORACLE`, :data:`LOS`, :data:`CKM`, :data:`PEC` and :data:`OS`;
:func:`register_knowledge` adds one (docs/extending.md, "A knowledge variant"), and every stage,
table and figure then accepts it.

:func:`load_ckm` loads a CKM folder and checks its kind, its scene and its data set, raising
:class:`~ckmtool.artifacts.ArtifactError` with one clear line.

This module imports neither torch nor scikit-learn: they are imported when a CKM or a baseline
is built.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ckmtool.errors import UserError
from ckmtool.invocation import hint
from ckmtool.predictor import (  # noqa: F401  (the protocol, re-exported for the factory's users)
    DEFAULT_CONTEXT,
    GainPredictor,
    QueryContext,
    TrainableGainPredictor,
    noise_flag,
)
from ckmtool.registry import Registry

KNOWLEDGE: tuple[str, ...] = ("oracle", "los", "ckm", "pec", "os")
"""Names of the built-in knowledge variants, in the order of :data:`VARIANTS`. Written out so that
``--help`` reads it without importing this module (``ckmtool.pipeline.params_doc``);
``tests/test_knowledge.py`` checks that it names the built-in records. :data:`VARIANTS` also holds
the registered ones."""
CKM_METHODS: tuple[str, ...] = ("robust", "plain")
"""eval-ckm methods that are a CKM (of that kind) at the reported position; also the CKM kinds."""
POWER_MODES: tuple[str, ...] = ("action", "schedule")
"""``action``: the 4th action sets the transmit power; ``schedule``: online power scheduling."""


# ------------------------------------------------------------------------------------- rules
def required_ckm_kind(name: str) -> str | None:
    """CKM kind a knowledge variant or method needs: ``"plain"``, ``"robust"`` or None (no CKM).

    A knowledge variant needs its :attr:`KnowledgeVariant.ckm_kind` (``ckm`` the plain map, ``pec``
    and ``os`` the robust one); eval-ckm's ``plain`` and ``robust`` the map of that kind; every
    other name needs no CKM.
    """
    variant = _VARIANTS.get(name)
    if variant is not None:
        return variant.ckm_kind
    return name if name in CKM_METHODS else None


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


# ------------------------------------------------------------------------------------- knowledge variants
@dataclass(frozen=True)
class PredictorInputs:
    """What a knowledge variant's predictor is built from (:attr:`KnowledgeVariant.build`)."""

    name: str
    """The variant's name (the predictor's ``name``)."""
    radio: Any
    """The radio parameters (:class:`ckmtool.config.Radio`; ``frequency_hz`` for a free-space term)."""
    scene: Any
    """The world's city (:class:`~ckmtool.scene.Scene`)."""
    belief_scene: Any
    """The city the UAV's map is queried with (the world's city, or the original one for a stale map)."""
    ckm: Any
    """The map of the variant's :attr:`~KnowledgeVariant.ckm_kind`, loaded and checked; None without one."""
    cep_m: float
    """CEP of the reported user positions. [m]"""
    convention: str
    """CEP convention of the reported positions (:mod:`ckmtool.positioning`)."""
    uncertainty_k: int
    """Candidate positions per user of an uncertainty-aware predictor (``pec``)."""


_NAME = re.compile(r"[a-z]+")  # a run name's knowledge (ckmtool.runs): <name>-cep<k>


@dataclass(frozen=True)
class KnowledgeVariant:
    """One channel-knowledge variant the UAV decides with: everything the library knows about it.

    The environment reads :attr:`power` and builds :attr:`build`'s predictor with the map of
    :attr:`ckm_kind`; evaluate flies the variants of :attr:`online_update` in the damaged city;
    the figures draw a run of the variant with :attr:`style`.
    """

    name: str
    """Run-name prefix and ``--knowledge`` value (lower-case letters: ``<name>-cep<k>``)."""
    build: Callable[[PredictorInputs], Any]
    """Builds the variant's gain predictor (:class:`ckmtool.predictor.GainPredictor`) from its inputs."""
    ckm_kind: str | None = None
    """CKM kind the variant needs (``"plain"``, ``"robust"``; train_policy.plain_ckm / robust_ckm),
    None for none. The CKM's noise flag follows from it (:meth:`noise_flag`)."""
    power: str = "action"
    """Transmit power: ``"action"`` (the policy's 4th action) or ``"schedule"`` (online power
    scheduling), the environment's default ``power``."""
    online_update: bool | None = None
    """The damaged city (paper Fig. 8): True flies with the map updated on the changed city, False
    with the stale map of the original city, None not at all. Needs a CKM."""
    color: str = "0.5"
    """Matplotlib colour of the variant's runs in the figures."""
    marker: str = "."
    """Matplotlib marker of the variant's runs in the figures."""
    label: str = ""
    """Legend label of the variant's runs ('' : the name)."""

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.fullmatch(self.name):
            raise UserError(
                f"a knowledge name is lower-case letters (a run is <name>-cep<k>), got {self.name!r}"
            )
        if not callable(self.build):
            raise UserError(f"knowledge {self.name!r}: build must be a callable PredictorInputs -> predictor")
        if self.ckm_kind not in (None, *CKM_METHODS):
            raise UserError(
                f"knowledge {self.name!r}: ckm_kind must be None, 'plain' or 'robust', got {self.ckm_kind!r}"
            )
        if self.power not in POWER_MODES:
            raise UserError(
                f"knowledge {self.name!r}: power must be one of {', '.join(POWER_MODES)}, got {self.power!r}"
            )
        if self.online_update is not None and self.ckm_kind is None:
            raise UserError(f"knowledge {self.name!r}: online_update needs a CKM (ckm_kind)")

    @property
    def style(self) -> dict:
        """``dict(color, marker, label)`` of the variant's runs (matplotlib keywords)."""
        return dict(color=self.color, marker=self.marker, label=self.label or self.name)

    def noise_flag(self, noisy: bool) -> float | None:
        """The noise flag its CKM gets for positions that are ``noisy`` or not (:func:`noise_flag`
        of :attr:`ckm_kind`: 1 only for the robust map at CEP > 0); None without a CKM."""
        return None if self.ckm_kind is None else noise_flag(self.ckm_kind, noisy)


def _oracle(inputs: PredictorInputs) -> Oracle:
    return Oracle()


def _los(inputs: PredictorInputs):
    from ckmtool.baselines import LosProbabilityModel

    return LosProbabilityModel.preset("urban", inputs.radio.frequency_hz, name=inputs.name)


def _ckm_point(inputs: PredictorInputs) -> CkmPoint:
    return CkmPoint(inputs.ckm, inputs.belief_scene, inputs.name)


def _ckm_median(inputs: PredictorInputs) -> CkmMedian:
    return CkmMedian(
        inputs.ckm,
        inputs.belief_scene,
        inputs.cep_m,
        inputs.convention,
        int(inputs.uncertainty_k),
        inputs.name,
    )


ORACLE = KnowledgeVariant("oracle", _oracle, color="black", marker="*", label="oracle (true channel)")
"""The world model at the TRUE positions (the upper bound)."""
LOS = KnowledgeVariant("los", _los, color="tab:red", marker="D", label="LoS-PPO (LoS probability)")
"""The Al-Hourani LoS-probability model (urban preset) at the reported positions."""
CKM = KnowledgeVariant(
    "ckm", _ckm_point, ckm_kind="plain", color="tab:blue", marker="s", label="CKM-PPO (plain CKM)"
)
"""The plain CKM at the reported positions (flag 0), power from the action."""
PEC = KnowledgeVariant(
    "pec",
    _ckm_median,
    ckm_kind="robust",
    power="schedule",
    online_update=True,
    color="tab:green",
    marker="o",
    label="PEC-PPO (robust CKM)",
)
"""The robust CKM's median over candidate positions, online power scheduling; the updated map in
the damaged city."""
OS = KnowledgeVariant(
    "os",
    _ckm_point,
    ckm_kind="robust",
    online_update=False,
    color="tab:orange",
    marker="^",
    label="OS-PPO (robust CKM, no online update)",
)
"""The robust CKM at the reported positions (flag 1 when CEP > 0), power from the action; the
stale map in the damaged city."""


def _check_variant(variant) -> None:
    from ckmtool.baselines import BASELINE_NAMES
    from ckmtool.runs import REFERENCES

    if not isinstance(variant, KnowledgeVariant):
        raise UserError(f"register_knowledge needs a KnowledgeVariant, got {type(variant).__name__}")
    if variant.name in (*CKM_METHODS, *BASELINE_NAMES, *REFERENCES):
        raise UserError(f"knowledge name {variant.name!r} is taken by a method or a reference")


_VARIANTS: Registry[KnowledgeVariant] = Registry("knowledge", lambda v: v.name, _check_variant)
for _variant in (ORACLE, LOS, CKM, PEC, OS):
    _VARIANTS.add(_variant, builtin=True)
VARIANTS: Mapping[str, KnowledgeVariant] = _VARIANTS
"""Every knowledge variant by name, the built-in ones first, then the registered ones in the order
of :func:`register_knowledge` (a read-only mapping)."""


def register_knowledge(variant: KnowledgeVariant) -> KnowledgeVariant:
    """Add a knowledge variant; returns it. Every stage then accepts its name (``--knowledge``,
    ``<name>-cep<k>``, ``planner-<name>-cep<k>``) and the figures draw it in its style.

    Raises
    ------
    UserError
        Not a :class:`KnowledgeVariant`, or a name that is taken (a variant, an eval-ckm method,
        a baseline or a reference's kind).
    """
    return _VARIANTS.add(variant)


def unregister_knowledge(name: str) -> KnowledgeVariant:
    """Remove a variant added by :func:`register_knowledge`; returns it (the built-in ones stay)."""
    return _VARIANTS.remove(name)


def registered_knowledge(variant: KnowledgeVariant):
    """``with registered_knowledge(variant):`` the variant is registered inside the block only."""
    return _VARIANTS.registered(variant)


def knowledge_variant(name: str) -> KnowledgeVariant:
    """The variant called ``name``; a :class:`~ckmtool.errors.UserError` lists the known ones."""
    return _VARIANTS.require(name, "unknown knowledge {name}; choose one of {known}")


def damaged_city_pair() -> tuple[KnowledgeVariant, KnowledgeVariant]:
    """The variants flown in the damaged city (paper Fig. 8): the first with the online update (the
    updated map) and the first without (the stale map), :data:`PEC` and :data:`OS`."""
    with_update = next(v for v in _VARIANTS.values() if v.online_update is True)
    without = next(v for v in _VARIANTS.values() if v.online_update is False)
    return with_update, without


class _Styles(Mapping):
    """``{name: style}`` of :data:`VARIANTS`, read at each access."""

    def __getitem__(self, name: str) -> dict:
        return _VARIANTS[name].style

    def __iter__(self):
        return iter(_VARIANTS)

    def __len__(self) -> int:
        return len(_VARIANTS)


KNOWLEDGE_STYLES: Mapping[str, dict] = _Styles()
"""Colour, marker and legend label per knowledge variant (:attr:`KnowledgeVariant.style`), a
read-only view that includes the registered variants."""


# ------------------------------------------------------------------------------------- CKM artifacts
def _kind_rule() -> str:
    """``knowledge ckm uses the plain map, pec and os the robust map``, from :data:`VARIANTS`."""
    kinds: dict[str, list[str]] = {}
    for variant in _VARIANTS.values():
        if variant.ckm_kind is not None:
            kinds.setdefault(variant.ckm_kind, []).append(variant.name)
    parts = []
    for i, (kind, names) in enumerate(kinds.items()):
        them = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"
        parts.append(f"{them} {'uses ' if i == 0 else ''}the {kind} map")
    return "knowledge " + ", ".join(parts)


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
        raise ArtifactError(f"{purpose} needs a {kind} CKM, got kind={got!r}{where} ({_kind_rule()})")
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
    purpose = f"knowledge={name!r}" if name in _VARIANTS else f"method {name!r}"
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

    return tuple(_VARIANTS) + CKM_METHODS + tuple(BASELINE_NAMES)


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
        A knowledge variant of :data:`VARIANTS` (built by its :attr:`KnowledgeVariant.build`), or an
        eval-ckm method (``robust``, ``plain``, ``knn``, ``ann``, ``gp``, ``los-fit``, ``los-preset``,
        ``los-<preset>``).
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
        Error model of the reported positions and candidates per user (``pec``).
    train_df : pandas.DataFrame, optional
        Training rows (``uav_x_m .. gu_z_m``, ``gain_db``) the baselines are fitted to; required by
        ``knn``, ``ann``, ``gp`` and ``los-fit``.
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
    variant = _VARIANTS.get(name)
    if variant is not None:
        inputs = PredictorInputs(
            name=name,
            radio=radio,
            scene=scene,
            belief_scene=belief_scene,
            ckm=resolve_ckm(name, ckm=ckm, ckm_folder=ckm_folder, scene=belief_scene),
            cep_m=cep_m,
            convention=convention,
            uncertainty_k=int(uncertainty_k),
        )
        return variant.build(inputs)
    if name in CKM_METHODS:
        ckm = resolve_ckm(name, ckm=ckm, ckm_folder=ckm_folder, scene=belief_scene)
        return CkmPoint(ckm, belief_scene, name)
    return _baseline(name, radio, scene, train_df, knn_neighbors, ann_hidden, los_preset, convention)


def _baseline(
    name, radio, scene, train_df, knn_neighbors, ann_hidden, los_preset, convention
) -> GainPredictor:
    from ckmtool.baselines import BASELINE_NAMES, make_baseline

    if name not in BASELINE_NAMES:
        raise UserError(f"unknown predictor {name!r}; choose one of {', '.join(predictor_names())}")
    if name == "knn":
        model = make_baseline(name, n_neighbors=knn_neighbors, size_m=scene.size_m)
    elif name == "ann":
        model = make_baseline(name, hidden_layer_sizes=tuple(ann_hidden), size_m=scene.size_m)
    elif name == "gp":
        model = make_baseline(name, scene=scene, convention=convention)
    elif name == "los-preset":
        model = make_baseline(name, preset=los_preset, frequency_hz=radio.frequency_hz)
    else:
        model = make_baseline(name, frequency_hz=radio.frequency_hz)
    if train_df is None:
        if name in ("knn", "ann", "gp", "los-fit"):
            raise UserError(f"method {name!r} is fitted to data: pass train_df=<pathloss rows>")
        return model
    from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS

    return model.fit(
        train_df[UAV_COLUMNS].to_numpy(float),
        train_df[GU_COLUMNS].to_numpy(float),
        train_df["gain_db"].to_numpy(float),
    )
