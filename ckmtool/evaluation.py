"""One seeded roll-out loop for any policy, and the statistics of the results.

Common random numbers: layout ``k`` of a seed fixes the users' true positions and a standard-normal
draw ``z`` per user; the reported position at CEP ``c`` is ``true + sigma(c) * z`` (clipped), so every
policy, and every CEP, sees the same users and the same error *directions*. Comparisons between
policies are therefore paired.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ckmtool.config import TRUTHS, ConfigError
from ckmtool.positioning import _AXES, error_sigma_m
from ckmtool.stats import mean_ci, wilson_ci  # noqa: F401 (part of this module's API)


@dataclass(frozen=True)
class EvaluateParams:
    """``evaluate`` section."""

    policies: tuple[str, ...] = (
        "planner",
        "greedy",
        "oracle-cep0",
        "los-cep5",
        "ckm-cep0",
        "ckm-cep1",
        "ckm-cep5",
        "ckm-cep10",
        "pec-cep5",
        "os-cep5",
    )
    """Policy runs (folders under <out>/policy/) to evaluate; ``planner`` is the non-learned
    reference that knows the true channel (ckmtool.planners.OraclePlanner) and
    ``planner-<knowledge>-cep<k>`` the same planner planning from that knowledge (e.g. los, ckm, pec)
    at the reported positions — a comparison of channel knowledge without PPO; ``greedy`` and
    ``greedy-<knowledge>-cep<k>`` the observation-only ckmtool.planners.GreedyPolicy."""
    n_episodes: int = 500
    """Layouts per policy (paper: results averaged over 500 runs)."""
    layout_seed: int = 1000
    """Seed of the evaluation layouts (distinct from training)."""
    batch: int = 50
    """Missions stepped together."""
    dynamic: bool = True
    """Also fly the damaged city (paper Fig. 8): pec with the updated map vs os with the stale map."""
    updated_ckm: str = "ckm/robust-cep5-updated"
    """Robust CKM after the incremental update on the damaged city (relative to the artifacts root)."""
    dynamic_pec: str = "pec-cep5"
    """Policy run flown as ``pec-damaged`` (updated map)."""
    dynamic_os: str = "os-cep5"
    """Policy run flown as ``os-damaged`` (stale map: the UAV still believes in the old city)."""
    truth: str = "world"
    """Who decides delivery in every job: 'world' (the world model) or 'ckm' (the paper's setting:
    ``truth_ckm`` in the original city, ``updated_ckm`` in the damaged one, at the true positions,
    flag 0). The lower bound is a bound of the world model: NaN with 'ckm'."""
    truth_ckm: str = "ckm/robust-cep5"
    """CKM that decides delivery in the original city when ``truth`` is 'ckm' (artifacts-relative)."""
    compensation: str = "none"
    """Online belief correction of every job ('none' or 'offset', ckmtool.compensation)."""
    compensated: tuple[str, ...] = ()
    """Runs flown a second time with the online compensation 'offset' (ckmtool.compensation), as
    ``<run>+offset``, when they are in ``policies``: the same policy with and without it, paired."""
    folder: str = "eval"
    """Output folder under the artifacts root; another name keeps a second evaluation (e.g.
    ``eval-truth-ckm``) beside the first, and ``ckmtool figures --eval <folder>`` draws it."""

    def __post_init__(self):
        from ckmtool.compensation import COMPENSATIONS
        from ckmtool.pipeline.layout import check_folder_name

        check_folder_name(self.folder, key="evaluate.folder")

        if self.compensation not in COMPENSATIONS:
            raise ConfigError(f"evaluate.compensation must be one of {', '.join(COMPENSATIONS)}")
        if self.truth not in TRUTHS:
            raise ConfigError(f"evaluate.truth must be one of {', '.join(TRUTHS)}, got {self.truth!r}")
        if not self.policies:
            raise ConfigError("evaluate.policies must not be empty")
        from ckmtool.pipeline.runs import RunName

        for run in self.compensated:
            RunName.parse(run)
        if self.n_episodes <= 0 or self.batch <= 0:
            raise ConfigError("evaluate.n_episodes and evaluate.batch must be > 0")


@dataclass(frozen=True)
class Layout:
    """One mission's users: true positions and the unit error draw ``[n_users, 3]``."""

    seed: int
    true_m: np.ndarray
    unit_error: np.ndarray

    def reported_m(self, cep_m: float, convention: str, size_m) -> np.ndarray:
        z = self.unit_error.copy()
        z[:, _AXES[convention] :] = 0.0
        return np.clip(self.true_m + error_sigma_m(cep_m, convention) * z, 0.0, np.asarray(size_m, float))


def make_layouts(scene, n: int, seed: int, *, n_users: int, height_m=(0.0, 250.0)) -> list[Layout]:
    """``n`` seeded layouts; layout ``k`` depends only on ``(seed, k)``."""
    out = []
    for k in range(n):
        rng = np.random.default_rng([seed, k])
        true = scene.sample_ground_users(n_users, rng, height_m=height_m)
        out.append(Layout(seed=k, true_m=true, unit_error=rng.standard_normal((n_users, 3))))
    return out


MISSION_STREAM = 7
"""Second seed word of each mission's generator ``default_rng([layout.seed, MISSION_STREAM])``, the
one :func:`rollout` passes to ``MissionBatch.reset_rows`` and ``step`` (fixed: changing it changes
every evaluation)."""


def _act(policy, obs: np.ndarray) -> np.ndarray:
    out = policy.predict(obs, deterministic=True)
    return np.asarray(out[0] if isinstance(out, tuple) else out, dtype=np.float32)


def rollout(
    policy,
    config,
    layouts: list[Layout],
    *,
    batch: int = 50,
    obs_transform: Callable[[np.ndarray], np.ndarray] | None = None,
    record: set[int] | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    on_step: Callable[[np.ndarray, np.ndarray], None] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Fly every layout once with deterministic actions. Returns ``(episodes, trajectories)``.

    ``config`` is a :class:`ckmtool.env.core.MissionConfig` (``UavCommEnv(...).config``); missions are
    stepped ``batch`` at a time through one batched world-model and knowledge call per slot.
    ``record`` lists layout seeds whose per-slot trajectory is kept. A policy with a method
    ``begin(config, true_m [n, U, 3], reported_m [n, U, 3])`` (metres) has it called once per batch,
    right after the reset, with the true and reported user positions of the batch's ``n`` missions.
    ``on_step(obs, active)`` is called each slot after the policy acted, with the batch's raw
    observations ``[n, D]`` (before ``obs_transform``) and which missions are still flying ``[n]``.
    """
    from ckmtool.env.core import MissionBatch

    record = record or set()
    size = config.scene.size_m
    rows, traj = [], []
    for start in range(0, len(layouts), batch):
        chunk = layouts[start : start + batch]
        n = len(chunk)
        mb = MissionBatch(config, n)
        gens = [np.random.default_rng([lay.seed, MISSION_STREAM]) for lay in chunk]
        opts = [
            {
                "gu_true_position_m": lay.true_m,
                "gu_reported_position_m": lay.reported_m(config.cep_m, config.convention, size),
            }
            for lay in chunk
        ]
        mb.reset_rows(list(range(n)), gens, opts)
        begin = getattr(policy, "begin", None)
        if callable(begin):  # planners (ckmtool.planners) learn the batch's layouts here
            begin(config, mb.gu_true_m.copy(), mb.gu_reported_m.copy())
        active = np.ones(n, dtype=bool)
        returns = np.zeros(n)
        t = 0
        while active.any():
            obs = raw_obs = mb.observation()
            if obs_transform is not None:
                obs = obs_transform(obs)
            actions = _act(policy, obs)
            if on_step is not None:
                on_step(raw_obs, active.copy())
            rewards, terminated, truncated = mb.step(actions, gens)
            t += 1
            returns += np.where(active, rewards, 0.0)
            for j in np.flatnonzero(active):
                if chunk[j].seed in record:
                    info = mb.info(j)
                    traj.append(
                        {
                            "layout_seed": chunk[j].seed,
                            "t_s": info["flight_time_s"],
                            "x_m": info["uav_position_m"][0],
                            "y_m": info["uav_position_m"][1],
                            "z_m": info["uav_position_m"][2],
                            "transmit_power_w": float(np.sum(info["transmit_power_w"])),
                            "payload_left_bits": float(np.sum(info["payload_left_bits"])),
                            "served": info["served"],
                        }
                    )
            done = active & (terminated | truncated)
            for j in np.flatnonzero(done):
                info = mb.info(j)
                rows.append(
                    {
                        "layout_seed": chunk[j].seed,
                        "flight_time_s": info["flight_time_s"],
                        "success": bool(terminated[j]),
                        "served": info["served"],
                        "energy_j": info["energy_j"],
                        "failed_attempts": info["failed_attempts"],
                        "boundary_hits": info["boundary_hits"],
                        "reward": float(returns[j]),
                    }
                )
            active &= ~done
        if on_progress is not None:
            on_progress(min(start + batch, len(layouts)), len(layouts))
    return pd.DataFrame(rows).sort_values("layout_seed", ignore_index=True), pd.DataFrame(traj)


# ---------------------------------------------------------------------------------------------- statistics
def summarize(
    episodes: pd.DataFrame, t_max_s: float, level: float = 0.95, n_users: int | None = None
) -> dict:
    """Mean and CI of flight time (successes only, and failures counted as T_max), success, energy, failures.

    Every interval respects the physical range of its quantity (:func:`mean_ci` ``bounds``): flight
    times in [0, T_max], energy and failed attempts >= 0, served users in [0, ``n_users``] (>= 0 when
    ``n_users`` is not given); the success rate's Wilson interval lies in [0, 1] by construction.
    """
    ok = episodes[episodes.success]
    capped = np.where(episodes.success, episodes.flight_time_s, t_max_s)
    p, plo, phi = wilson_ci(int(episodes.success.sum()), len(episodes), level)
    out = {"n": len(episodes), "success_rate": p, "success_rate_low": plo, "success_rate_high": phi}
    time_range, count_range = (0.0, float(t_max_s)), (0.0, np.inf)
    served_range = (0.0, np.inf if n_users is None else float(n_users))
    for name, values, bounds in (
        ("flight_time_success_s", ok.flight_time_s, time_range),
        ("flight_time_capped_s", capped, time_range),
        ("energy_j", episodes.energy_j, count_range),
        ("failed_attempts", episodes.failed_attempts, count_range),
        ("served", episodes.served, served_range),
    ):
        m, lo, hi = mean_ci(values, level, bounds)
        out.update({name: m, f"{name}_low": lo, f"{name}_high": hi})
    return out


DIFFERENCE_BOUNDS = {"flight_time_capped_s": "t_max", "success": 1.0}
"""Paired differences with a physical range ``[-b, b]`` (b: T_max for flight times, 1 for success);
energy and failed attempts are unbounded differences."""


def paired_differences(episodes: pd.DataFrame, t_max_s: float, level: float = 0.95) -> pd.DataFrame:
    """Paired differences between every two policies on their common layouts.

    For each pair (a, b) and metric — flight time with failures counted as T_max, success, energy,
    failed attempts — the mean of ``metric_a - metric_b`` over the layouts both flew, with a Student-t
    interval of the paired differences (valid because the layouts, and so the random numbers, are
    shared), clipped to the difference's physical range (:data:`DIFFERENCE_BOUNDS`).
    """
    ep = episodes.assign(flight_time_capped_s=np.where(episodes.success, episodes.flight_time_s, t_max_s))
    ep = ep.assign(success=ep.success.astype(float))
    metrics = ["flight_time_capped_s", "success", "energy_j", "failed_attempts"]
    wide = ep.pivot_table(index="layout_seed", columns="policy", values=metrics)
    names = list(dict.fromkeys(episodes.policy))
    rows = []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            for metric in metrics:
                d = (wide[(metric, a)] - wide[(metric, b)]).dropna().to_numpy()
                bound = DIFFERENCE_BOUNDS.get(metric)
                bound = float(t_max_s) if bound == "t_max" else bound
                m, lo, hi = mean_ci(d, level, None if bound is None else (-bound, bound))
                rows.append(
                    {
                        "policy_a": a,
                        "policy_b": b,
                        "metric": metric,
                        "mean_diff": m,
                        "low": lo,
                        "high": hi,
                        "n": len(d),
                    }
                )
    return pd.DataFrame(rows, columns=["policy_a", "policy_b", "metric", "mean_diff", "low", "high", "n"])
