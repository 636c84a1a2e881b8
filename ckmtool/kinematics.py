r"""Discrete kinematics of the UAV mission, shared by the planners and the lower bound.

The env's kinematics (:class:`~ckmtool.env.UavCommEnv`, slot ``dt``)::

    q[t+1] = clip(q[t] + V[t] dt e[t])          e[t]: any unit vector, chosen by the action of slot t
    V[t+1] = clip(V[t] + a[t] dt, 0, v_max)     |a[t]| <= a_max

so the UAV moves with the CURRENT speed and can turn instantly: from rest (``V[0] = 0``) the largest
distance after ``t`` slots is ``sum_{s<t} min(v_max, a_max s dt) dt`` -- 0, 20, 60, 110, 160, ... m
for ``a_max = 20 m/s^2``, ``v_max = 50 m/s``, ``dt = 1 s``.

* :func:`max_distance_m`, :func:`min_slots`, :func:`stopping_distance_m`, :func:`braking_speed_mps`
  -- reach and braking;
* :func:`steer_action` -- the action that flies straight at a target with that braking profile
  (encoded by :class:`ckmtool.env.spaces.ActionCodec`).
"""

from __future__ import annotations

import math

import numpy as np

from ckmtool.config import Kinematics
from ckmtool.env.spaces import ActionCodec

__all__ = [
    "braking_speed_mps",
    "heading_action",
    "max_distance_m",
    "min_slots",
    "steer_action",
    "stopping_distance_m",
]

_EPS_M = 1e-9  # distance comparisons: max_distance_m(t) >= d - _EPS_M


def _speed_cap_mps(slot, kin: Kinematics):
    """Largest possible speed at slot ``slot`` after starting at rest at slot 0: ``min(v_max, a_max slot dt)``. [m/s]"""
    return np.minimum(kin.v_max_mps, kin.a_max_mps2 * np.asarray(slot, dtype=float) * kin.slot_s)


def max_distance_m(n_slots: int, kinematics: Kinematics | None = None, start_slot: int = 0) -> float:
    """Largest distance the UAV can cover in slots ``start_slot .. start_slot + n_slots - 1``. [m]

    The UAV is at rest at slot 0, so its speed at slot ``s`` is at most ``min(v_max, a_max s dt)``
    and the move of slot ``s`` (made with that speed) at most ``min(v_max, a_max s dt) dt``.

    Parameters
    ----------
    n_slots : int
        Number of slots (moves). [slots]
    kinematics : Kinematics, optional
        ``v_max``, ``a_max``, ``dt`` (default: :class:`ckmtool.config.Kinematics`).
    start_slot : int
        Slot of the first move; 0 = from rest. [slots]

    Returns
    -------
    float
        The distance; from rest 0, 20, 60, 110 m after 1, 2, 3, 4 slots with the defaults. [m]
    """
    kin = kinematics or Kinematics()
    if n_slots <= 0:
        return 0.0
    s = np.arange(start_slot, start_slot + int(n_slots))
    return float(np.sum(_speed_cap_mps(s, kin)) * kin.slot_s)


def min_slots(distance_m: float, kinematics: Kinematics | None = None, start_slot: int = 0) -> int:
    """Fewest slots ``k >= 0`` with ``max_distance_m(k, kinematics, start_slot) >= distance_m``. [slots]

    The UAV need not stop at the end (a lower bound on reaching, not on hovering at, a point).

    Parameters
    ----------
    distance_m : float
        Distance to cover (<= 0 needs 0 slots). [m]
    kinematics : Kinematics, optional
        ``v_max``, ``a_max``, ``dt`` (default: :class:`ckmtool.config.Kinematics`).
    start_slot : int
        Slot of the first move (the speed bound grows with the slot index); 0 = from rest. [slots]

    Returns
    -------
    int
        Number of slots. [slots]
    """
    kin = kinematics or Kinematics()
    if not distance_m > _EPS_M:
        return 0
    dt, v_max, a = kin.slot_s, kin.v_max_mps, kin.a_max_mps2
    covered, k = 0.0, 0
    # acceleration phase: the cap a s dt grows until it reaches v_max (at most v_max / (a dt) + 1 slots)
    while covered < distance_m - _EPS_M:
        cap = min(v_max, a * (start_slot + k) * dt)
        if cap >= v_max:  # cruise: the rest at v_max dt per slot
            return k + max(0, math.ceil((distance_m - covered) / (v_max * dt) - 1e-12))
        covered += cap * dt
        k += 1
    return k


def stopping_distance_m(speed_mps: float, kinematics: Kinematics | None = None) -> float:
    """Shortest distance in which the UAV comes to rest from speed ``speed_mps``. [m]

    Braking at ``a_max`` the moves are ``V, V - a dt, V - 2 a dt, ...`` (positive terms, times
    ``dt``); after the last one the speed is 0. The UAV can stop at any distance at least as long.

    Parameters
    ----------
    speed_mps : float
        Current speed ``V[t]``. [m/s]
    kinematics : Kinematics, optional
        ``a_max``, ``dt`` (default: :class:`ckmtool.config.Kinematics`).

    Returns
    -------
    float
        The distance, ``sum_j max(V - j a dt, 0) dt``; 90 m from 50 m/s with the defaults. [m]
    """
    kin = kinematics or Kinematics()
    dv = kin.a_max_mps2 * kin.slot_s
    v = max(float(speed_mps), 0.0)
    n = math.ceil(v / dv - 1e-12) if v > 0 else 0
    j = np.arange(n)
    return float(np.sum(np.maximum(v - j * dv, 0.0)) * kin.slot_s)


def braking_speed_mps(distance_m: float, kinematics: Kinematics | None = None) -> float:
    """Largest speed from which the UAV can still come to rest within ``distance_m``. [m/s]

    The inverse of :func:`stopping_distance_m` (not capped at ``v_max``): on ``(k, k + 1] a dt`` the
    stopping distance is ``((k + 1) V - a dt k (k + 1) / 2) dt``.

    Parameters
    ----------
    distance_m : float
        Distance left. [m]
    kinematics : Kinematics, optional
        ``a_max``, ``dt`` (default: :class:`ckmtool.config.Kinematics`).

    Returns
    -------
    float
        The speed; 20 m/s for 20 m, 50 m/s for 90 m with the defaults. [m/s]
    """
    kin = kinematics or Kinematics()
    dv = kin.a_max_mps2 * kin.slot_s
    r = max(float(distance_m), 0.0) / kin.slot_s
    k = 0
    while True:
        v = (r + dv * k * (k + 1) / 2) / (k + 1)
        if v <= (k + 1) * dv:
            return v
        k += 1


def steer_action(pos, speed: float, target, kin: Kinematics, *, stop: bool) -> np.ndarray:
    """Action ``[4]`` straight at ``target`` at full thrust; with ``stop``, the braking profile that ends
    at rest on it (next speed ``min(V + a_max dt, v_max, braking_speed(d - V dt))``). Power +1 (P_max)."""
    dv = kin.a_max_mps2 * kin.slot_s
    delta = np.asarray(target, dtype=float) - pos
    d = float(np.linalg.norm(delta))
    want = min(speed + dv, kin.v_max_mps)
    if stop:
        want = min(want, braking_speed_mps(max(d - speed * kin.slot_s, 0.0), kin))
    accel = np.clip((max(want, 0.0) - speed) / dv, -1.0, 1.0)
    return heading_action(delta, float(accel), min_norm_m=1e-9)


def heading_action(delta, thrust: float, *, min_norm_m: float = 1e-9) -> np.ndarray:
    """Action ``[4]`` that moves along ``delta`` [m] (heading +x when it is shorter than ``min_norm_m``)
    with ``thrust`` (``a / a_max``) and full power."""
    delta = np.asarray(delta, dtype=float)
    if float(np.linalg.norm(delta)) < min_norm_m:
        return ActionCodec.encode(thrust, 0.0, 0.0, 1.0)
    theta = math.atan2(delta[1], delta[0]) % (2 * math.pi)
    phi = math.atan2(delta[2], math.hypot(delta[0], delta[1]))
    return ActionCodec.encode(thrust, theta, phi, 1.0)
