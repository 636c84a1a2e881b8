"""The mission physics shared by :class:`~ckmtool.env.UavCommEnv` and :class:`~ckmtool.env.UavCommVecEnv`.

One piece of code per piece of logic: :class:`MissionBatch` holds the state of ``N`` missions as
arrays ``[N, ...]`` and steps all of them at once, with ONE world-model call and ONE knowledge call
(one CKM forward pass covering all (UAV, GU) pairs of the N missions and, for ``pec``, all their
uncertainty samples) per step. Only users with payload left are evaluated: the others get no power,
so their channel cannot change anything. The gymnasium environment is the case ``N = 1``; the SB3
VecEnv is ``N > 1``; each mission draws its randomness from its own generator (``_StackedRng``), so
mission ``i`` of a batch reproduces a single environment draw for draw.

This module imports neither torch nor stable-baselines3: the CKM variants import ``ckmtool.ckm``
only when one is built.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from gymnasium import spaces

from ckmtool.channel import ChannelModel, ChannelParams, World
from ckmtool.compensation import COMPENSATIONS, make_compensation
from ckmtool.config import TRUTHS, ChannelOptions, Kinematics, Radio, Scenario
from ckmtool.env.spaces import ACTION_DIM, ActionCodec, ObsLayout
from ckmtool.errors import UserError
from ckmtool.knowledge import (
    POWER_MODES,
    VARIANTS,
    CkmChannel,
    QueryContext,
    knowledge_variant,
    load_ckm,
    make_predictor,
    resolve_ckm,
)
from ckmtool.positioning import CONVENTIONS, report_positions
from ckmtool.scene import DEFAULT_SIZE_M, Scene, SceneParams
from ckmtool.units import db_to_linear, dbm_to_watt

KNOWLEDGE_VARIANTS = VARIANTS
"""Channel knowledge the UAV decides with (see :class:`~ckmtool.env.UavCommEnv`): the read-only
mapping ``ckmtool.knowledge.VARIANTS`` of name -> :class:`~ckmtool.knowledge.KnowledgeVariant`.
``POWER_MODES`` (``action``: the 4th action sets the transmit power; ``schedule``: online power
scheduling) is ``ckmtool.knowledge.POWER_MODES``."""

_CLIP_TOLERANCE_M = 1e-6  # cos(3 pi / 2) = -1.8e-16 must not count as leaving x = 0
# N_UAV_FEATURES, N_USER_FEATURES, ACTION_DIM: the observation and action layout, ckmtool.env.spaces


# ------------------------------------------------------------------------------------- config
@lru_cache(maxsize=8)
def default_scene(size_m: tuple[float, float, float] = DEFAULT_SIZE_M) -> Scene:
    """The default city: ``Scene.random(SceneParams(size_m=size_m), np.random.default_rng(0))``."""
    return Scene.random(SceneParams(size_m=size_m), np.random.default_rng(0))


def _non_negative(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.number) or not math.isfinite(value):
        raise UserError(f"{name} must be a finite number, got {value!r}")
    if value < 0:
        raise UserError(f"{name} must be >= 0, got {value}")
    return float(value)


@dataclass(frozen=True, eq=False)
class MissionConfig:
    """Validated settings of a mission (built by :func:`make_config` from the env's keywords)."""

    knowledge: str
    power: str
    cep_m: float
    convention: str
    scene: Scene
    n_users: int
    r1: float
    r2: float
    r3: float
    home_radius_m: float
    report_every_step: bool
    uncertainty_k: int
    scenario: Scenario
    radio: Radio
    kinematics: Kinematics
    channel_options: ChannelOptions
    world: ChannelModel = field(repr=False)
    """The true channel (:class:`ckmtool.channel.World` unless another backend was given)."""
    predictor: Any = field(repr=False)
    truth: str = "world"
    """Who decides delivery (:data:`ckmtool.config.TRUTHS`): the world model or a CKM."""
    compensation: str = "none"
    """Online belief correction from the link outcomes (:mod:`ckmtool.compensation`)."""
    ckm: Any = field(default=None, repr=False)
    link_feedback: bool = False
    """Whether each user block of the observation carries the link feedback (:class:`ObsLayout`)."""

    @property
    def home_m(self) -> np.ndarray:
        """Start and home ``q0 = (0, 0, H_min)``. [m]"""
        return np.array([0.0, 0.0, self.scenario.altitude_m[0]])

    @property
    def low_m(self) -> np.ndarray:
        """Lower corner of the UAV's allowed volume. [m]"""
        return np.array([0.0, 0.0, self.scenario.altitude_m[0]])

    @property
    def high_m(self) -> np.ndarray:
        """Upper corner of the UAV's allowed volume. [m]"""
        lx, ly, _ = self.scenario.size_m
        return np.array([lx, ly, self.scenario.altitude_m[1]])

    @property
    def obs_layout(self) -> ObsLayout:
        """The observation layout of these missions (``n_users``, ``link_feedback``)."""
        return ObsLayout(self.n_users, self.link_feedback)

    @property
    def obs_dim(self) -> int:
        return self.obs_layout.size

    def observation_space(self) -> spaces.Box:
        return spaces.Box(0.0, 1.0, shape=(self.obs_dim,), dtype=np.float32)

    @staticmethod
    def action_space() -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)


class ConfigViews:
    """Read-only views of a ``MissionConfig`` on the env classes (``env.scene``, ``env.radio``, ...)."""

    config: MissionConfig

    @property
    def knowledge(self) -> str:
        """Channel knowledge variant."""
        return self.config.knowledge

    @property
    def cep_m(self) -> float:
        """CEP of the reported GU positions. [m]"""
        return self.config.cep_m

    @property
    def scene(self) -> Scene:
        """The city."""
        return self.config.scene

    @property
    def n_users(self) -> int:
        """Number of ground users."""
        return self.config.n_users

    @property
    def scenario(self) -> Scenario:
        return self.config.scenario

    @property
    def radio(self) -> Radio:
        return self.config.radio

    @property
    def kinematics(self) -> Kinematics:
        return self.config.kinematics

    @property
    def home_m(self) -> np.ndarray:
        """Start and home ``q0``. [m]"""
        return self.config.home_m


def make_config(
    knowledge: str = "oracle",
    *,
    ckm_path=None,
    ckm=None,
    cep_m: float = 0.0,
    convention: str = "paper",
    scene: Scene | None = None,
    n_users: int | None = None,
    power: str | None = None,
    r1: float = 1e-6,
    r2: float = 0.0012,
    r3: float = 0.005,
    home_radius_m: float = 25.0,
    report_every_step: bool = False,
    uncertainty_k: int = 16,
    scenario: Scenario | None = None,
    radio: Radio | None = None,
    kinematics: Kinematics | None = None,
    channel_options: ChannelOptions | None = None,
    channel_params: ChannelParams | None = None,
    world: ChannelModel | None = None,
    truth: str = "world",
    truth_ckm=None,
    compensation: str = "none",
    belief_scene: Scene | None = None,
    link_feedback: bool = False,
    predictor=None,
) -> MissionConfig:
    """Validate the environment keywords (see :class:`~ckmtool.env.UavCommEnv`) and build the knowledge.

    ``belief_scene`` is the city the UAV's CKM is queried with (default: the world ``scene``). A
    stale map after a change of the city (paper Fig. 8, ``os``) is ``scene=damaged,
    belief_scene=original``: the world has changed, the UAV's map has not.
    ``channel_params`` are the world model's constants (``base.channel_model``); ``world`` replaces the
    embedded world model by another :class:`ckmtool.channel.ChannelModel` of the same ``scene``.
    ``truth="ckm"`` is the paper's setting: delivery is decided by ``truth_ckm`` (a CKM or its folder,
    trained on ``scene``) at the true positions with flag 0 (:class:`ckmtool.knowledge.CkmChannel`).
    ``compensation="offset"`` corrects the belief online with what the links told the UAV
    (:mod:`ckmtool.compensation`); ``"none"`` is the paper's.
    ``link_feedback`` adds the link feedback to each user block of the observation
    (:class:`~ckmtool.env.spaces.ObsLayout`). ``predictor`` replaces the knowledge's belief by any
    :class:`ckmtool.predictor.GainPredictor` (``knowledge`` then only names the run and picks the
    default ``power``, and a map it needs is still required; a test double or a what-if map).
    """
    variant = knowledge_variant(knowledge)
    if power is None:
        power = variant.power
    if power not in POWER_MODES:
        raise UserError(f"unknown power mode {power!r}; choose one of {', '.join(POWER_MODES)}")
    if convention not in CONVENTIONS:
        raise UserError(f"unknown CEP convention {convention!r}; choose one of {', '.join(CONVENTIONS)}")
    cep_m = _non_negative("cep_m (CEP of the reported GU positions, metres)", cep_m)
    r1, r2, r3 = (_non_negative(n, v) for n, v in (("r1", r1), ("r2", r2), ("r3", r3)))
    home_radius_m = _non_negative("home_radius_m", home_radius_m)
    if home_radius_m == 0:
        raise UserError("home_radius_m must be > 0 (the UAV can never land exactly on the home point)")
    if (
        isinstance(uncertainty_k, bool)
        or not isinstance(uncertainty_k, int | np.integer)
        or uncertainty_k < 1
    ):
        raise UserError(f"uncertainty_k must be an integer >= 1, got {uncertainty_k!r}")
    scenario = scenario if scenario is not None else Scenario()
    radio = radio if radio is not None else Radio()
    kinematics = kinematics if kinematics is not None else Kinematics()
    channel_options = channel_options if channel_options is not None else ChannelOptions()
    for name, value, cls in (
        ("scenario", scenario, Scenario),
        ("radio", radio, Radio),
        ("kinematics", kinematics, Kinematics),
        ("channel_options", channel_options, ChannelOptions),
    ):
        if not isinstance(value, cls):
            raise UserError(f"{name} must be a ckmtool.config.{cls.__name__}, got {type(value).__name__}")
    if n_users is None:
        n_users = scenario.n_users
    if isinstance(n_users, bool) or not isinstance(n_users, int | np.integer) or n_users < 1:
        raise UserError(f"n_users must be an integer >= 1, got {n_users!r}")
    size = tuple(float(s) for s in scenario.size_m)
    if scene is None:
        scene = default_scene(size)
    if not isinstance(scene, Scene):
        raise UserError(f"scene must be a ckmtool.scene.Scene, got {type(scene).__name__}")
    if tuple(scene.size_m) != size:
        raise UserError(f"scene size {scene.size_m} m differs from scenario.size_m {size} m")

    if belief_scene is None:
        belief_scene = scene
    if not isinstance(belief_scene, Scene) or tuple(belief_scene.size_m) != size:
        raise UserError("belief_scene must be a ckmtool.scene.Scene of the scenario's size")
    if compensation not in COMPENSATIONS:
        raise UserError(f"unknown compensation {compensation!r}; choose one of {', '.join(COMPENSATIONS)}")
    if truth not in TRUTHS:
        raise UserError(f"unknown truth {truth!r}; choose one of {', '.join(TRUTHS)}")
    if truth == "ckm":
        if world is not None:
            raise UserError("give either world= or truth='ckm' (the CKM is then the world), not both")
        if truth_ckm is None:
            raise UserError("truth 'ckm' needs truth_ckm (a CKM trained on the scene, or its folder)")
        if not hasattr(truth_ckm, "predict_gain_db"):
            truth_ckm = load_ckm(truth_ckm, scene=scene, purpose="truth 'ckm'")
        elif hasattr(truth_ckm, "trained_on") and not truth_ckm.trained_on(scene):
            raise UserError("truth_ckm was not trained on the mission's scene")
        world = CkmChannel(truth_ckm, scene)
    elif world is None:
        world = World.from_config(scene, radio, channel_options, channel_params)
    elif not isinstance(world, ChannelModel):
        raise UserError(f"world must be a ckmtool.channel.ChannelModel, got {type(world).__name__}")
    # the knowledge: ckm / pec / os load and check their map (kind, scene) once, here
    ckm = resolve_ckm(knowledge, ckm=ckm, ckm_folder=ckm_path, scene=belief_scene)
    if predictor is None:
        predictor = make_predictor(
            knowledge,
            radio=radio,
            scene=scene,
            belief_scene=belief_scene,
            ckm=ckm,
            cep_m=cep_m,
            convention=convention,
            uncertainty_k=int(uncertainty_k),
        )
    elif not callable(getattr(predictor, "predict_gain_db", None)):  # the caller's belief replaces it
        raise UserError("predictor must have a method predict_gain_db(uav_m, gu_m, *, ctx)")
    if not isinstance(link_feedback, bool | np.bool_):
        raise UserError(f"link_feedback must be true or false, got {link_feedback!r}")
    return MissionConfig(
        knowledge=knowledge,
        power=power,
        cep_m=cep_m,
        convention=convention,
        scene=scene,
        n_users=int(n_users),
        r1=r1,
        r2=r2,
        r3=r3,
        home_radius_m=home_radius_m,
        report_every_step=bool(report_every_step),
        uncertainty_k=int(uncertainty_k),
        scenario=scenario,
        radio=radio,
        kinematics=kinematics,
        channel_options=channel_options,
        world=world,
        truth=truth,
        compensation=compensation,
        predictor=predictor,
        ckm=ckm,
        link_feedback=bool(link_feedback),
    )


# ------------------------------------------------------------------------------------- randomness
class _StackedRng:
    """Draws ``size = (m, ...)`` in blocks: generator ``i`` draws ``m * counts[i] / sum(counts)`` rows.

    Lets one batched call over the rows of N missions (e.g.
    :func:`ckmtool.positioning.report_positions` on all ``N x n_users`` rows, or the uncertainty
    samples of :func:`ckmtool.ckm.uncertainty.gain_interval`) consume each mission's own generator
    exactly as a single environment would, so that the VecEnv reproduces N single environments draw
    for draw. ``counts[i]`` is mission ``i``'s share of the rows. Only keyword ``size`` calls work.
    """

    def __init__(self, generators: Sequence[np.random.Generator], counts: Sequence[int]):
        self._generators = list(generators)
        self._counts = [int(c) for c in counts]

    def __getattr__(self, name: str):
        total = sum(self._counts)

        def draw(*args, size, **kwargs):
            size = (size,) if np.isscalar(size) else tuple(size)
            if total == 0 or size[0] % total:
                raise UserError(f"cannot split {size[0]} draws over missions with row counts {self._counts}")
            per_row = size[0] // total
            parts = [
                getattr(g, name)(*args, size=(c * per_row, *size[1:]), **kwargs)
                for g, c in zip(self._generators, self._counts, strict=True)
                if c
            ]
            return np.concatenate(parts, axis=0)

        return draw


def _joint_rng(generators: Sequence[np.random.Generator], counts: Sequence[int]):
    return generators[0] if len(generators) == 1 else _StackedRng(generators, counts)


# ------------------------------------------------------------------------------------- the batch
def _positions(name: str, value, n_users: int, size_m) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != (n_users, 3):
        raise UserError(f"reset option {name} must have shape ({n_users}, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise UserError(f"reset option {name} contains NaN or infinite values")
    if np.any(arr < 0) or np.any(arr > np.asarray(size_m)):
        raise UserError(f"reset option {name} has positions outside the scene [0, {list(size_m)}] m")
    return arr


RESET_OPTIONS = ("gu_true_position_m", "gu_reported_position_m")


class MissionBatch:
    """State and physics of ``N`` missions, as arrays ``[N, ...]`` (see the env docstring for the MDP).

    Parameters
    ----------
    config : MissionConfig
        Shared settings (all N missions fly in the same scene with the same knowledge).
    n : int
        Number of missions.
    """

    STATE = (
        "position_m",
        "speed_mps",
        "theta_rad",
        "phi_rad",
        "t",
        "gu_true_m",
        "gu_reported_m",
        "payload_bits",
        "association",
        "transmit_power_w",
        "bits_delivered",
        "energy_j",
        "transmitter_power_w",
        "transmitter_energy_j",
        "failed_attempts",
        "boundary_hits",
        "success",
        "reward_terms",
    )
    """The arrays that change from slot to slot; with ``compensation``'s ``STATE`` they are the whole
    state of the missions between two slots (saved and restored by :mod:`ckmtool.resume`)."""

    def __init__(self, config: MissionConfig, n: int):
        if n < 1:
            raise UserError(f"number of environments must be >= 1, got {n}")
        self.config = c = config
        self.n = n
        u = c.n_users
        self.position_m = np.tile(c.home_m, (n, 1))
        self.speed_mps = np.zeros(n)
        self.theta_rad = np.zeros(n)
        self.phi_rad = np.zeros(n)
        self.t = np.zeros(n, dtype=np.int64)
        self.gu_true_m = np.zeros((n, u, 3))
        self.gu_reported_m = np.zeros((n, u, 3))
        self.payload_bits = np.full((n, u), c.radio.payload_bits)
        self.association = np.zeros((n, u), dtype=bool)
        self.transmit_power_w = np.zeros((n, u))
        self.bits_delivered = np.zeros((n, u))
        self.energy_j = np.zeros(n)
        self.transmitter_power_w = np.zeros(n)
        self.transmitter_energy_j = np.zeros(n)
        self.failed_attempts = np.zeros(n, dtype=np.int64)
        self.boundary_hits = np.zeros(n, dtype=np.int64)
        self.success = np.zeros(n, dtype=bool)
        self.reward_terms = np.zeros((n, 3))
        self.compensation = make_compensation(c.compensation, n, u)
        # constants
        lx, ly, lz = c.scenario.size_m
        self._size_m = np.array([lx, ly, lz])
        self._diagonal_m = float(np.linalg.norm(self._size_m))
        self._p_max_w = c.radio.p_max_w
        self._p_min_w = float(dbm_to_watt(c.radio.p_min_dbm))
        self._noise_w = c.radio.noise_w

    # -------------------------------------------------------------- reset
    def reset_rows(
        self, rows: Sequence[int], generators: Sequence[np.random.Generator], options=None
    ) -> None:
        """Start new missions in ``rows``; row ``rows[j]`` draws from ``generators[j]``.

        ``options`` is ``None`` or one dict per row; keys ``gu_true_position_m`` and
        ``gu_reported_position_m`` (``[n_users, 3]``, metres) impose a GU layout.
        """
        c = self.config
        for j, (i, rng) in enumerate(zip(rows, generators, strict=True)):
            opts = dict((options[j] if options is not None else None) or {})
            unknown = sorted(set(opts) - set(RESET_OPTIONS))
            if unknown:
                raise UserError(f"unknown reset option(s) {unknown}; known: {list(RESET_OPTIONS)}")
            if "gu_true_position_m" in opts:
                true = _positions("gu_true_position_m", opts["gu_true_position_m"], c.n_users, self._size_m)
            elif "gu_reported_position_m" in opts:
                raise UserError("reset option gu_reported_position_m needs gu_true_position_m as well")
            else:
                true = c.scene.sample_ground_users(c.n_users, rng, height_m=c.scenario.user_height_m)
            if "gu_reported_position_m" in opts:
                rep = _positions(
                    "gu_reported_position_m", opts["gu_reported_position_m"], c.n_users, self._size_m
                )
            else:
                rep = report_positions(true, c.cep_m, c.convention, rng, c.scenario.size_m)
            self.gu_true_m[i] = true
            self.gu_reported_m[i] = rep
            self.position_m[i] = c.home_m
            self.speed_mps[i] = 0.0
            self.theta_rad[i] = 0.0
            self.phi_rad[i] = 0.0
            self.t[i] = 0
            self.payload_bits[i] = c.radio.payload_bits
            self.association[i] = False
            self.transmit_power_w[i] = 0.0
            self.bits_delivered[i] = 0.0
            self.energy_j[i] = 0.0
            self.transmitter_power_w[i] = 0.0
            self.transmitter_energy_j[i] = 0.0
            self.failed_attempts[i] = 0
            self.boundary_hits[i] = 0
            self.success[i] = False
            self.reward_terms[i] = 0.0
            if self.compensation is not None:
                self.compensation.reset(i)

    # -------------------------------------------------------------- step
    def step(self, actions, generators: Sequence[np.random.Generator]):
        """Advance every mission by one slot. Returns ``(reward [N], terminated [N], truncated [N])``.

        Order within a slot: (1) the action sets a, theta, phi and P_T; (2) the UAV moves with the
        current speed (eq. 1), clipped to the allowed volume; (3) the speed updates (eq. 2);
        (4) t += 1; (5) reported positions are redrawn if ``report_every_step``; (6) association,
        power and delivery are evaluated at the new position; (7) reward and episode end.
        """
        c, k, r = self.config, self.config.kinematics, self.config.radio
        n, u, dt = self.n, c.n_users, k.slot_s
        accel, theta, phi, power_fraction = ActionCodec.decode(actions, n, k.a_max_mps2)

        # eq. (1): move with the current speed V[t] along the new heading
        cos_phi = np.cos(phi)
        direction = np.column_stack([np.cos(theta) * cos_phi, np.sin(theta) * cos_phi, np.sin(phi)])
        wanted = self.position_m + (self.speed_mps * dt)[:, None] * direction
        moved = np.clip(wanted, c.low_m, c.high_m)
        # one boundary hit per slot in which any coordinate was clipped (by more than rounding noise)
        hit = np.any(np.abs(moved - wanted) > _CLIP_TOLERANCE_M, axis=1)
        self.position_m = moved
        # eq. (2)
        self.speed_mps = np.clip(self.speed_mps + accel * dt, 0.0, k.v_max_mps)
        self.theta_rad, self.phi_rad = theta, phi
        self.t += 1
        if c.report_every_step and c.cep_m > 0:
            self.gu_reported_m = report_positions(
                self.gu_true_m.reshape(-1, 3),
                c.cep_m,
                c.convention,
                _joint_rng(generators, [u] * n),
                c.scenario.size_m,
            ).reshape(n, u, 3)

        # The channel of the pairs that still have payload (the others get no power): truth in one
        # world call, belief in one knowledge call (pec: all rows x uncertainty samples at once).
        active = self.payload_bits > 0
        rows = np.flatnonzero(active.ravel())
        true_gain = np.zeros(n * u)
        belief_gain = np.zeros(n * u)
        if len(rows):
            uav_rows = self.position_m[rows // u]
            true_db = c.world.gain_db(uav_rows, self.gu_true_m.reshape(-1, 3)[rows])
            rng = _joint_rng(generators, active.sum(axis=1))
            belief_db = c.predictor.predict_gain_db(
                uav_rows,
                self.gu_reported_m.reshape(-1, 3)[rows],
                ctx=QueryContext(cep_m=c.cep_m, rng=rng, truth_db=true_db),
            )
            belief_db = np.asarray(belief_db, dtype=float)
            raw_belief_db = np.full(n * u, np.nan)
            raw_belief_db[rows] = belief_db
            if self.compensation is not None:
                belief_db = self.compensation.correct(belief_db, rows, uav_rows)
            true_gain[rows] = db_to_linear(true_db)
            belief_gain[rows] = db_to_linear(belief_db)
        true_gain = true_gain.reshape(n, u)
        belief_gain = belief_gain.reshape(n, u)

        if c.power == "schedule":
            # transmit P_max where the believed received power at P_max clears P_min (pec: the median)
            power_w = np.where(active & (self._p_max_w * belief_gain >= self._p_min_w), self._p_max_w, 0.0)
            assoc = power_w > 0
            transmitter_w = np.where(assoc.any(axis=1), self._p_max_w, 0.0)  # on while it keeps a link
        else:
            p_t = power_fraction * self._p_max_w
            assoc = active & (p_t[:, None] * belief_gain >= self._p_min_w)
            power_w = np.where(assoc, p_t[:, None], 0.0)
            transmitter_w = p_t  # the action's power, radiated whether or not anyone is served
        rx_true_w = power_w * true_gain
        delivered = assoc & (rx_true_w >= self._p_min_w)  # bits flow only above the TRUE threshold
        bits = np.where(delivered, r.bits_per_slot(rx_true_w, dt), 0.0)
        payload = np.maximum(self.payload_bits - bits, 0.0)
        if self.compensation is not None and len(rows):
            self._compensate(raw_belief_db.reshape(n, u), bits, assoc, delivered, power_w, dt)
        n_new = np.count_nonzero(active & (payload <= 0), axis=1)

        self.payload_bits = payload
        self.association = assoc
        self.transmit_power_w = power_w
        self.bits_delivered = bits
        self.energy_j = self.energy_j + power_w.sum(axis=1) * dt
        self.transmitter_power_w = transmitter_w
        self.transmitter_energy_j = self.transmitter_energy_j + transmitter_w * dt
        self.failed_attempts = self.failed_attempts + np.count_nonzero(assoc & ~delivered, axis=1)
        self.boundary_hits = self.boundary_hits + hit

        # reward (paper Sec. III-C), t = slot index after this step
        remaining = k.t_max_slots - self.t
        at_home = np.linalg.norm(self.position_m - c.home_m, axis=1) <= c.home_radius_m
        success = np.all(payload <= 0, axis=1) & at_home
        r1 = -c.r1 * hit
        r2 = c.r2 * n_new * remaining
        r3 = np.where(success, c.r3 * remaining, 0.0)
        self.success = success
        self.reward_terms = np.column_stack([r1, r2, r3])
        terminated = success
        truncated = (self.t >= k.t_max_slots) & ~success
        return r1 + r2 + r3, terminated, truncated

    def _compensate(self, raw_belief_db, bits, assoc, delivered, power_w, dt) -> None:
        """Feed the slot's link outcomes to the compensation: the true gain that the achieved rate
        reveals (delivered) and the threshold a failed link stayed below (``ckmtool.compensation``)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            p_t = np.where(assoc, power_w, np.nan)
            observed_db = 10.0 * np.log10(self.config.radio.rx_power_w(bits, dt) / p_t)
            threshold_db = 10.0 * np.log10(self._p_min_w / p_t)
        self.compensation.update(
            raw_belief_db, observed_db, delivered, assoc & ~delivered, threshold_db, self.position_m
        )

    # -------------------------------------------------------------- views
    def observation(self, rows=None) -> np.ndarray:
        """Observations ``[N, D]`` (float32, clipped to [0, 1]): :meth:`ObsLayout.encode` of ``config.obs_layout``."""
        return self.config.obs_layout.encode(self, rows)

    def info(self, i: int) -> dict:
        """Diagnostics of mission ``i`` (copies; see the env docstring)."""
        return self.infos([i])[0]

    def infos(self, rows=None) -> list[dict]:
        """:meth:`info` of every mission in ``rows`` (default: all), from one copy of each state
        array: each row's arrays are views of that copy, so nothing the batch does later changes them."""
        c = self.config
        rows = np.arange(self.n) if rows is None else np.asarray(rows, dtype=np.int64)
        position = self.position_m[rows]  # fancy indexing copies
        true_m, reported_m = self.gu_true_m[rows], self.gu_reported_m[rows]
        association, power = self.association[rows], self.transmit_power_w[rows]
        bits, payload = self.bits_delivered[rows], self.payload_bits[rows]
        speed, t = self.speed_mps[rows].tolist(), self.t[rows].tolist()
        served = np.count_nonzero(payload <= 0, axis=1).tolist()
        energy, failed = self.energy_j[rows].tolist(), self.failed_attempts[rows].tolist()
        transmitter_w = self.transmitter_power_w[rows].tolist()
        transmitter_j = self.transmitter_energy_j[rows].tolist()
        hits, success = self.boundary_hits[rows].tolist(), self.success[rows].tolist()
        terms = self.reward_terms[rows].tolist()
        slot_s = c.kinematics.slot_s
        return [
            {
                "uav_position_m": position[j],
                "home_m": c.home_m,
                "speed_mps": speed[j],
                "flight_time_s": float(t[j] * slot_s),
                "t": t[j],
                "served": served[j],
                "energy_j": energy[j],
                "transmitter_power_w": transmitter_w[j],
                "transmitter_energy_j": transmitter_j[j],
                "failed_attempts": failed[j],
                "boundary_hits": hits[j],
                "gu_true_position_m": true_m[j],
                "gu_reported_position_m": reported_m[j],
                "association": association[j],
                "transmit_power_w": power[j],
                "bits_delivered": bits[j],
                "payload_left_bits": payload[j],
                "reward_terms": {"boundary": terms[j][0], "served": terms[j][1], "home": terms[j][2]},
                "is_success": success[j],
            }
            for j in range(len(rows))
        ]
