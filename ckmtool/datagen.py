"""Measurement campaign: the UAV flies random trajectories and records the channel to every user.

This mimics the paper's data collection (Sec. III-A, "placing a transmitter trajectory to collect
data"): for each trajectory a new batch of ground users is drawn, the UAV flies a random,
kinematically plausible path (paper eqs. (1)-(2): speed <= v_max, |a| <= a_max, 1 s slots) and every
(UAV position, user position) pair becomes one row labelled by the world channel model; with
``gen_data.backend: sionna`` a ray tracer relabels the rows (:func:`with_traced_gain`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from ckmtool.channel import ChannelParams, World
from ckmtool.config import ChannelOptions, Kinematics, Radio, Scenario
from ckmtool.errors import UserError
from ckmtool.scene import Scene
from ckmtool.schemas import GU_COLUMNS, TERM_COLUMNS, UAV_COLUMNS


def random_trajectories(
    n_trajectories: int,
    steps: int,
    scenario: Scenario,
    kinematics: Kinematics,
    rng: np.random.Generator,
) -> np.ndarray:
    """Random flights ``[n_trajectories, steps, 3]`` inside the allowed volume. [m]

    Each flight starts at a uniform random point with a random speed and heading; every slot the
    acceleration is uniform in [-a_max, a_max], the heading turns by N(0, (0.35 rad)^2) and the climb
    angle follows a clipped random walk in [-pi/4, pi/4]. Positions follow eq. (1),
    q[t+1] = q[t] + V[t] dt (cos th cos ph, sin th cos ph, sin ph), speeds eq. (2) clipped to
    [0, v_max]. At a wall the UAV is clipped into the volume and the offending velocity component is
    reflected, so flights stay spread over the whole volume.
    """
    lx, ly, _ = scenario.size_m
    h_lo, h_hi = scenario.altitude_m
    lo = np.array([0.0, 0.0, h_lo])
    hi = np.array([lx, ly, h_hi])
    dt = kinematics.slot_s
    n = n_trajectories
    q = rng.uniform(lo, hi, size=(n, 3))
    v = rng.uniform(0.0, kinematics.v_max_mps, size=n)
    theta = rng.uniform(0.0, 2 * np.pi, size=n)
    phi = rng.uniform(-np.pi / 8, np.pi / 8, size=n)
    out = np.empty((n, steps, 3))
    for t in range(steps):
        out[:, t] = q
        direction = np.column_stack([np.cos(theta) * np.cos(phi), np.sin(theta) * np.cos(phi), np.sin(phi)])
        q = q + (v * dt)[:, None] * direction
        below, above = q < lo, q > hi
        # reflect the velocity component that left the box
        flip_x = below[:, 0] | above[:, 0]
        flip_y = below[:, 1] | above[:, 1]
        theta = np.where(flip_x, np.pi - theta, theta)
        theta = np.where(flip_y, -theta, theta)
        phi = np.where(below[:, 2] | above[:, 2], -phi, phi)
        q = np.clip(q, lo, hi)
        a = rng.uniform(-kinematics.a_max_mps2, kinematics.a_max_mps2, size=n)
        v = np.clip(v + a * dt, 0.0, kinematics.v_max_mps)
        theta = np.mod(theta + rng.normal(0.0, 0.35, size=n), 2 * np.pi)
        phi = np.clip(phi + rng.normal(0.0, 0.15, size=n), -np.pi / 4, np.pi / 4)
    return out


def collect_pathloss(
    scene: Scene,
    *,
    n_uav_positions: int,
    trajectory_steps: int,
    users_per_batch: int,
    scenario: Scenario,
    kinematics: Kinematics,
    radio: Radio,
    channel: ChannelOptions,
    rng: np.random.Generator,
    channel_params: ChannelParams | None = None,
    gu_id_offset: int = 0,
    on_progress: Callable[[int, int], None] | None = None,
) -> pd.DataFrame:
    """Simulate a measurement campaign; one row per (UAV position, user) pair.

    ``n_uav_positions`` is split into ``ceil(n / trajectory_steps)`` trajectories (the last one is
    shortened). Columns follow the ``pathloss`` schema of :mod:`ckmtool.artifacts`.
    ``on_progress(done_rows, total_rows)`` is called after each chunk of channel evaluations.
    ``channel_params`` are the world model's constants (``base.channel_model``; default: the paper's).
    """
    n_traj = -(-n_uav_positions // trajectory_steps)
    paths = random_trajectories(n_traj, trajectory_steps, scenario, kinematics, rng)
    uav_parts, gu_parts, traj_parts, t_parts, id_parts = [], [], [], [], []
    remaining = n_uav_positions
    for k in range(n_traj):
        steps = min(trajectory_steps, remaining)
        remaining -= steps
        users = scene.sample_ground_users(users_per_batch, rng, height_m=scenario.user_height_m)
        uav_parts.append(np.repeat(paths[k, :steps], users_per_batch, axis=0))
        gu_parts.append(np.tile(users, (steps, 1)))
        traj_parts.append(np.full(steps * users_per_batch, k, dtype=np.int64))
        t_parts.append(np.repeat(np.arange(steps) * kinematics.slot_s, users_per_batch))
        id_parts.append(gu_id_offset + k * users_per_batch + np.tile(np.arange(users_per_batch), steps))
    uav = np.concatenate(uav_parts)
    gu = np.concatenate(gu_parts)
    n_rows = len(uav)
    chunk = 65536
    cols: dict[str, list[np.ndarray]] = {k: [] for k in TERM_COLUMNS}
    world = World.from_config(scene, radio, channel, channel_params)
    for start in range(0, n_rows, chunk):
        sl = slice(start, min(start + chunk, n_rows))
        terms = world.terms(uav[sl], gu[sl])
        for name in TERM_COLUMNS:
            cols[name].append(np.asarray(getattr(terms, name)))
        if on_progress is not None:
            on_progress(sl.stop, n_rows)
    return pd.DataFrame(
        {
            "trajectory_id": np.concatenate(traj_parts),
            "t_s": np.concatenate(t_parts).astype(float),
            "gu_id": np.concatenate(id_parts).astype(np.int64),
            **dict(zip(UAV_COLUMNS, uav.T, strict=True)),
            **dict(zip(GU_COLUMNS, gu.T, strict=True)),
            **{name: np.concatenate(v) for name, v in cols.items()},
            "scene_id": scene.scene_id,
        }
    )


def with_traced_gain(df: pd.DataFrame, traced_gain_db: np.ndarray, *, cap_db: float) -> pd.DataFrame:
    """A ``pathloss`` table with the world's geometric part replaced by a ray tracer's path gain.

    The tracer sees the buildings only (Sionna RT has no foliage and no sub-scene randomness), so
    the label keeps the world's foliage loss and shadowing on top of the traced field:

    ``excess_db = min(-traced_gain_db - fspl_db, cap_db)`` (the traced loss beyond free space, every
    mechanism together; a link with no traced path, gain ``-inf``, gets the cap, like the world's
    ``max_diffraction_db``),
    ``gain_db = -(fspl_db + excess_db + vegetation_db) + shadow_db``.

    ``diffraction_db`` then holds ``excess_db`` and ``reflection_db`` is 0, so the pathloss
    identity ``gain = -(fspl + diffraction + vegetation) + shadow + reflection`` still holds;
    ``los`` stays the world's geometric flag (exact for box buildings). A NaN gain is refused.
    """
    traced = np.asarray(traced_gain_db, dtype=float)
    if traced.shape != (len(df),):
        raise ValueError(f"traced gains have shape {traced.shape}, expected ({len(df)},)")
    if np.isnan(traced).any() or (traced == np.inf).any():
        raise UserError("the ray tracer returned NaN or +inf path gains")
    fspl = df["fspl_db"].to_numpy()
    excess = np.minimum(-traced - fspl, cap_db)
    return df.assign(
        diffraction_db=excess,
        reflection_db=np.zeros(len(df)),
        gain_db=-(fspl + excess + df["vegetation_db"].to_numpy()) + df["shadow_db"].to_numpy(),
    )
