"""The one codec of the UAV mission's MDP: observation layout and action mapping.

:class:`ObsLayout` owns the observation vector of :class:`~ckmtool.env.UavCommEnv` (6 UAV values,
then 6 values per ground user, 8 with link feedback; the "Observation Space" table of the env
docstring is checked against :attr:`ObsLayout.UAV_FIELDS` / :attr:`ObsLayout.USER_FIELDS` /
:attr:`ObsLayout.FEEDBACK_FIELDS` by the tests): the named
offsets, the views :meth:`ObsLayout.uav` / :meth:`ObsLayout.users`, the encoding of a
:class:`~ckmtool.env.core.MissionBatch` (:meth:`ObsLayout.encode`) and the decoding of the UAV's
position and speed (:meth:`ObsLayout.uav_state`).

:class:`ActionCodec` owns the action vector ``(a / a_max, theta / pi - 1, phi / (pi / 2),
2 P_T / P_max - 1)`` in ``[-1, 1]``: :meth:`ActionCodec.decode` (the env) and
:meth:`ActionCodec.encode` (the non-learned planners), and the offsets the imitation loss reads.

Everything else (policies, planners, observation transforms, losses) goes through these names
instead of bare indices. This module imports nothing of :mod:`ckmtool.env.core`, so the core can
import it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, ClassVar, NamedTuple

import numpy as np

from ckmtool.errors import UserError

if TYPE_CHECKING:
    from ckmtool.env.core import MissionBatch, MissionConfig

__all__ = [
    "ACTION_DIM",
    "N_UAV_FEATURES",
    "N_FEEDBACK_FEATURES",
    "N_USER_FEATURES",
    "ActionCodec",
    "DecodedAction",
    "ObsField",
    "HOVER_ACTION",
    "LINK_DELIVERED",
    "LINK_FAILED",
    "LINK_NOT_TRIED",
    "ObsLayout",
]

N_UAV_FEATURES = 6
"""Values of the UAV block at the start of the observation."""
N_USER_FEATURES = 6
"""Values of each user block (the paper's layout)."""
N_FEEDBACK_FEATURES = 2
"""Values the link feedback adds to each user block (``link_feedback=True``)."""
LINK_NOT_TRIED = 0.0
"""Link state of a user the UAV did not transmit to in the last slot (``alpha_i = 0``)."""
LINK_FAILED = 0.5
"""Link state of an associated user that received nothing (belief above, truth below P_min)."""
LINK_DELIVERED = 1.0
"""Link state of a user that received bits in the last slot."""
ACTION_DIM = 4
"""Length of the action vector."""


class ObsField(NamedTuple):
    """One row of the observation (or action) table of the env docstring."""

    offset: int
    """Index in the UAV block, in a user block, or in the action vector."""
    description: str
    """What the value is."""
    scaling: str
    """How the physical value is mapped (to [0, 1] for observations, from [-1, 1] for actions)."""
    unit: str
    """Unit of the physical value."""


# ----------------------------------------------------------------------------------- observation
@dataclass(frozen=True)
class ObsLayout:
    """Layout of the observation ``Box(0, 1, (6 + B n_users,), float32)`` of the UAV mission.

    ``obs[..., UAV]`` is the UAV block (fields ``X, Y, Z, SPEED, HEADING, ELEVATION``); user ``i``'s
    block is ``users(obs)[..., i, :]`` (fields ``GU_X, GU_Y, GU_Z, ALPHA, PAYLOAD, DISTANCE``, and
    with ``feedback`` also ``LAST_BITS, LINK``); ``B = user_block`` is 6 (the paper) or 8.

    The link feedback is what a base station knows after a slot: the bits each user received in it
    (``LAST_BITS``, as a fraction of the payload ``eta = 26 Mbit``, the scale of ``PAYLOAD``) and the
    link state (``LINK``: :data:`LINK_NOT_TRIED` 0, :data:`LINK_FAILED` 0.5 -- associated but
    nothing delivered --, :data:`LINK_DELIVERED` 1). The length of an observation does not tell
    the two layouts apart (6 + 8 * 15 = 6 + 6 * 20), so whoever reads one says which it is.
    """

    n_users: int
    """Number of ground users (user blocks)."""
    feedback: bool = False
    """Whether each user block carries the link feedback (``LAST_BITS``, ``LINK``)."""

    # UAV block: offsets into obs[..., UAV]
    X: ClassVar[int] = 0
    Y: ClassVar[int] = 1
    Z: ClassVar[int] = 2
    SPEED: ClassVar[int] = 3
    HEADING: ClassVar[int] = 4
    ELEVATION: ClassVar[int] = 5
    # user block: offsets into users(obs)[..., i, :]
    GU_X: ClassVar[int] = 0
    GU_Y: ClassVar[int] = 1
    GU_Z: ClassVar[int] = 2
    ALPHA: ClassVar[int] = 3
    PAYLOAD: ClassVar[int] = 4
    DISTANCE: ClassVar[int] = 5
    # link feedback (feedback=True only)
    LAST_BITS: ClassVar[int] = 6
    LINK: ClassVar[int] = 7

    UAV: ClassVar[slice] = slice(0, N_UAV_FEATURES)
    """The UAV block of an observation."""
    USER_BLOCK: ClassVar[int] = N_USER_FEATURES
    """Values per user block of the paper's layout (see :attr:`user_block`)."""
    LOW: ClassVar[float] = 0.0
    """Every observation entry is clipped to ``[LOW, HIGH]``."""
    HIGH: ClassVar[float] = 1.0

    UAV_FIELDS: ClassVar[tuple[ObsField, ...]] = (
        ObsField(0, "UAV x", "x / Lx", "m"),
        ObsField(1, "UAV y", "y / Ly", "m"),
        ObsField(2, "UAV altitude z", "(z - H_min) / (H_max - H_min)", "m"),
        ObsField(3, "speed V", "V / v_max", "m/s"),
        ObsField(4, "heading theta of the last action (0 at reset)", "theta / (2 pi)", "rad"),
        ObsField(5, "elevation phi of the last action (0 at reset)", "(phi + pi/2) / pi", "rad"),
    )
    """The UAV block, as in the env docstring's table."""
    USER_FIELDS: ClassVar[tuple[ObsField, ...]] = (
        ObsField(0, "GU i reported x", "x_i / Lx", "m"),
        ObsField(1, "GU i reported y", "y_i / Ly", "m"),
        ObsField(2, "GU i reported z", "z_i / Lz", "m"),
        ObsField(3, "GU i association alpha_i in the last slot", "0 or 1", "-"),
        ObsField(4, "GU i remaining payload eta_i", "eta_i / 26 Mbit", "bit"),
        ObsField(5, "distance UAV -> GU i (reported position)", "d_i / D", "m"),
    )
    """One user block (user ``i``), as in the env docstring's table."""
    FEEDBACK_FIELDS: ClassVar[tuple[ObsField, ...]] = (
        ObsField(6, "GU i bits delivered in the last slot", "bits_i / 26 Mbit", "bit"),
        ObsField(7, "GU i link state in the last slot", "0 not tried, 0.5 failed, 1 delivered", "-"),
    )
    """What the link feedback appends to each user block, as in the env docstring's second table."""

    @classmethod
    def of(cls, obs, *, feedback: bool = False) -> ObsLayout:
        """The layout of an observation ``[..., D]`` (``n_users`` from ``D`` and ``feedback``)."""
        block = N_USER_FEATURES + (N_FEEDBACK_FEATURES if feedback else 0)
        d = np.shape(obs)[-1] - N_UAV_FEATURES
        if d < 0 or d % block:
            raise UserError(f"observation length {d + N_UAV_FEATURES} is not 6 + {block} n_users")
        return cls(d // block, bool(feedback))

    @property
    def user_block(self) -> int:
        """Values per user block: 6, or 8 with :attr:`feedback`."""
        return N_USER_FEATURES + (N_FEEDBACK_FEATURES if self.feedback else 0)

    @property
    def user_fields(self) -> tuple[ObsField, ...]:
        """The fields of one user block: :attr:`USER_FIELDS` (+ :attr:`FEEDBACK_FIELDS`)."""
        return self.USER_FIELDS + (self.FEEDBACK_FIELDS if self.feedback else ())

    @property
    def size(self) -> int:
        """Length ``6 + user_block * n_users`` of the observation vector."""
        return N_UAV_FEATURES + self.user_block * self.n_users

    def table(self) -> list[tuple[str, str, str, str]]:
        """Rows ``(index, description, scaling, unit)`` of the env docstring's observation table
        (with :attr:`feedback`: the rows of its link-feedback table)."""
        block = self.user_block
        rows = [(str(f.offset), f.description, f.scaling, f.unit) for f in self.UAV_FIELDS]
        rows += [
            (f"{N_UAV_FEATURES + f.offset} + {block}i", f.description, f.scaling, f.unit)
            for f in self.user_fields
        ]
        return rows

    # -------------------------------------------------------------- views
    def uav(self, obs) -> np.ndarray:
        """The UAV block ``[..., 6]`` of ``obs [..., D]`` (a view)."""
        return np.asarray(obs)[..., self.UAV]

    def users(self, obs) -> np.ndarray:
        """The user blocks ``[..., n_users, user_block]`` of ``obs [..., D]`` (a view for contiguous ``obs``)."""
        obs = np.asarray(obs)
        if obs.shape[-1] != self.size:
            raise UserError(f"observation length {obs.shape[-1]} != 6 + {self.user_block} * {self.n_users}")
        return obs[..., N_UAV_FEATURES:].reshape(*obs.shape[:-1], self.n_users, self.user_block)

    def with_users(self, obs, users) -> np.ndarray:
        """``obs [..., D]`` with its user blocks replaced by ``users [..., n_users, user_block]`` (a new array)."""
        obs = np.asarray(obs)
        lead = obs.shape[:-1]
        return np.concatenate([obs[..., self.UAV], np.asarray(users).reshape(*lead, -1)], axis=-1)

    # -------------------------------------------------------------- encode / decode
    def encode(self, batch: MissionBatch, rows=None) -> np.ndarray:
        """Observations ``[N, size]`` of the missions ``rows`` (all by default) of ``batch``.

        float32, clipped to ``[0, 1]``; the scaling of each entry is in :attr:`UAV_FIELDS`,
        :attr:`USER_FIELDS` and (with :attr:`feedback`) :attr:`FEEDBACK_FIELDS`, read from the
        batch's last slot (``association`` and ``bits_delivered``).
        """
        sel = slice(None) if rows is None else np.asarray(rows)
        c = batch.config
        size_m, diagonal_m = _scene_scale(tuple(c.scenario.size_m))
        h_lo, h_hi = c.scenario.altitude_m
        pos = batch.position_m[sel]
        m = len(pos)
        uav = np.column_stack(
            [
                pos[:, 0] / size_m[0],
                pos[:, 1] / size_m[1],
                (pos[:, 2] - h_lo) / (h_hi - h_lo),
                batch.speed_mps[sel] / c.kinematics.v_max_mps,
                batch.theta_rad[sel] / (2 * np.pi),
                (batch.phi_rad[sel] + np.pi / 2) / np.pi,
            ]
        )
        rep = batch.gu_reported_m[sel]
        dist = np.linalg.norm(rep - pos[:, None, :], axis=2) / diagonal_m
        fields = [
            rep / size_m,
            batch.association[sel][..., None],
            (batch.payload_bits[sel] / c.radio.payload_bits)[..., None],
            dist[..., None],
        ]
        if self.feedback:
            bits = batch.bits_delivered[sel]
            assoc = batch.association[sel]
            link = np.where(bits > 0, LINK_DELIVERED, np.where(assoc, LINK_FAILED, LINK_NOT_TRIED))
            fields += [(bits / c.radio.payload_bits)[..., None], link[..., None]]
        users = np.concatenate(fields, axis=2).reshape(m, -1)
        obs = np.concatenate([uav, users], axis=1)
        return np.clip(obs, self.LOW, self.HIGH).astype(np.float32)

    @classmethod
    def uav_state(cls, obs: np.ndarray, config: MissionConfig) -> tuple[np.ndarray, float]:
        """UAV position ``[3]`` [m] and speed [m/s] decoded from one observation ``[D]`` (inverse of :meth:`encode`)."""
        lx, ly, _ = config.scenario.size_m
        h_lo, h_hi = config.scenario.altitude_m
        pos = np.array([obs[cls.X] * lx, obs[cls.Y] * ly, obs[cls.Z] * (h_hi - h_lo) + h_lo])
        return pos, float(obs[cls.SPEED]) * config.kinematics.v_max_mps


@lru_cache(maxsize=16)
def _scene_scale(size_m: tuple) -> tuple[np.ndarray, float]:
    """``(Lx, Ly, Lz)`` as an array and the scene diagonal ``D`` (cached: read-only, never modify). [m]"""
    size = np.array(size_m, dtype=float)
    size.flags.writeable = False
    return size, float(np.linalg.norm(size))


# ----------------------------------------------------------------------------------- action
class DecodedAction(NamedTuple):
    """Physical values of a batch of actions ``[N, 4]`` (arrays ``[N]``)."""

    accel_mps2: np.ndarray
    """Acceleration ``u_0 a_max``. [m/s^2]"""
    theta_rad: np.ndarray
    """Heading ``(u_1 + 1) pi`` in ``[0, 2 pi]``: -1 -> 0 rad (+x), 0 -> pi (-x), +1 -> 2 pi. [rad]"""
    phi_rad: np.ndarray
    """Elevation ``u_2 pi / 2`` in ``[-pi/2, pi/2]``; +1 climbs. [rad]"""
    power_fraction: np.ndarray
    """Transmit power ``(u_3 + 1) / 2`` as a fraction of P_max, in linear power. [-]"""


class ActionCodec:
    """The action ``Box(-1, 1, (4,), float32)`` of the UAV mission: offsets, decoding, encoding."""

    ACCEL: ClassVar[int] = 0
    HEADING: ClassVar[int] = 1
    ELEVATION: ClassVar[int] = 2
    POWER: ClassVar[int] = 3
    LOW: ClassVar[float] = -1.0
    """Actions are clipped to ``[LOW, HIGH]`` by :meth:`decode`."""
    HIGH: ClassVar[float] = 1.0

    FIELDS: ClassVar[tuple[ObsField, ...]] = (
        ObsField(0, "acceleration a", "u * a_max = u * 20", "m/s^2"),
        ObsField(1, "heading theta", "(u + 1) * pi in [0, 2 pi]; -1 -> +x, 0 -> -x", "rad"),
        ObsField(2, "elevation phi", "u * pi / 2 in [-pi/2, pi/2]; +1 climbs", "rad"),
        ObsField(
            3,
            "transmit power P_T",
            '(u + 1) / 2 * P_max (linear; ignored when ``power="schedule"``)',
            "W",
        ),
    )
    """The action table of the env docstring."""

    @classmethod
    def decode(cls, actions, n: int, a_max_mps2: float) -> DecodedAction:
        """Physical values of ``n`` actions (any shape with ``4 n`` entries; clipped to ``[-1, 1]``)."""
        a = np.clip(np.asarray(actions, dtype=float).reshape(n, ACTION_DIM), cls.LOW, cls.HIGH)
        return DecodedAction(
            accel_mps2=a[:, cls.ACCEL] * a_max_mps2,
            theta_rad=(a[:, cls.HEADING] + 1.0) * np.pi,
            phi_rad=a[:, cls.ELEVATION] * (np.pi / 2),
            power_fraction=(a[:, cls.POWER] + 1.0) / 2,
        )

    @staticmethod
    def encode(thrust: float, theta_rad: float, phi_rad: float, power_fraction: float = 1.0) -> np.ndarray:
        """One action ``[4]`` (float64).

        Parameters
        ----------
        thrust : float
            Acceleration as a fraction of ``a_max``, in ``[-1, 1]`` (the action itself). [-]
        theta_rad : float
            Heading in ``[0, 2 pi)``. [rad]
        phi_rad : float
            Elevation in ``[-pi/2, pi/2]``. [rad]
        power_fraction : float
            Transmit power as a fraction of P_max (1: P_max). [-]
        """
        return np.array(
            [thrust, theta_rad / math.pi - 1.0, phi_rad / (math.pi / 2), 2.0 * power_fraction - 1.0]
        )


HOVER_ACTION = ActionCodec.encode(-1.0, 0.0, 0.0, 1.0)
"""Brake to rest (and stay), full power: ``[-1, -1, 0, 1]``."""
