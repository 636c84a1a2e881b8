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

from ckmtool.config import TRUTHS, ConfigError, check_range
from ckmtool.positioning import _AXES, error_sigma_m
from ckmtool.schemas import EVAL_PAIRED_COLUMNS, SUMMARY_SEED_METRICS
from ckmtool.stats import mean_ci, wilson_ci  # noqa: F401 (part of this module's API)

FLAGS: dict[str, str] = {
    "evaluate.policies": "--policies",
    "evaluate.policy_seeds": "--policy-seeds",
    "evaluate.n_episodes": "--n-episodes",
    "evaluate.dynamic": "--dynamic",
    "evaluate.dynamic_pec": "--dynamic-pec",
    "evaluate.dynamic_os": "--dynamic-os",
    "evaluate.truth": "--truth",
    "evaluate.folder": "--folder",
}
"""The keys of ``evaluate`` with a flag of their own, in the order of ``--help``; each flag's help,
type and choices are its field's (:func:`ckmtool.pipeline.params_doc.flags`)."""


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
    """Policy runs to evaluate: trained runs (folders under <out>/policy/) and references. The
    reference ``planner`` is the non-learned planner that knows the true channel
    (ckmtool.planners.OraclePlanner) and ``planner-<knowledge>-cep<k>`` the same planner planning from that knowledge (e.g. los, ckm, pec)
    at the reported positions — a comparison of channel knowledge without PPO; ``greedy`` and
    ``greedy-<knowledge>-cep<k>`` the observation-only ckmtool.planners.GreedyPolicy."""
    policy_seeds: tuple[int, ...] = ()
    """Training seeds s > 0 flown beside every trained run of ``policies``: the replicates
    ``policy/<run>-seed<s>`` (``train-policy --train-seed s``), on the same layouts. The damaged-city
    and compensated jobs fly them too. The tables get one row group per (policy, training seed);
    the summary and the claims are over seeds (:func:`seed_summary`, :func:`paired_differences`)."""
    n_episodes: int = 500
    """Layouts per policy (paper: results averaged over 500 runs). [count]"""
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
    bound_layouts: int = 0
    """Layouts of each city whose completion-time lower bounds are computed (the first ones; 0: all).
    The bounds cost one world call of the bound's grid x the users per layout (0.3 s on the random
    city, about 30 s on a real city of a thousand buildings); the others get NaN and the ratios to
    the bounds are over the bounded layouts."""
    folder: str = "eval"
    """Output folder under the artifacts root; another name keeps a second evaluation (e.g.
    ``eval-truth-ckm``) beside the first, and ``ckmtool figures --eval <folder>`` draws it."""

    def __post_init__(self):
        from ckmtool.compensation import COMPENSATIONS
        from ckmtool.layout import check_folder_name, confine

        check_folder_name(self.folder, key="evaluate.folder")
        for key in ("truth_ckm", "updated_ckm"):  # folders inside the artifacts root
            confine(getattr(self, key), key=f"evaluate.{key}")

        if self.compensation not in COMPENSATIONS:
            raise ConfigError(f"evaluate.compensation must be one of {', '.join(COMPENSATIONS)}")
        if self.truth not in TRUTHS:
            raise ConfigError(f"evaluate.truth must be one of {', '.join(TRUTHS)}, got {self.truth!r}")
        if not self.policies:
            raise ConfigError("evaluate.policies must not be empty")
        from ckmtool.runs import RunName

        for run in (*self.policies, self.dynamic_pec, self.dynamic_os, *self.compensated):
            RunName.parse(run)  # a run name: its folder, policy/<run>/, stays inside the root
        seeds = list(self.policy_seeds)
        if any(isinstance(s, bool) or not isinstance(s, int) or s <= 0 for s in seeds) or len(
            set(seeds)
        ) < len(seeds):
            raise ConfigError(f"evaluate.policy_seeds must be distinct integers > 0, got {seeds}")
        for name in ("n_episodes", "batch"):
            check_range(f"evaluate.{name}", getattr(self, name), gt=0)
        check_range("evaluate.bound_layouts", self.bound_layouts, ge=0)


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
                            "transmitter_power_w": info["transmitter_power_w"],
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
                        "transmitter_energy_j": info["transmitter_energy_j"],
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
def metric_bounds(t_max_s: float, n_users: int | None = None) -> dict[str, tuple[float, float]]:
    """The physical range of each summary metric (a mean of values in it lies in it): rates in
    [0, 1], flight times in [0, T_max], energy and failed attempts >= 0, served users in
    [0, ``n_users``] (>= 0 when ``n_users`` is not given)."""
    time_range, count_range = (0.0, float(t_max_s)), (0.0, np.inf)
    return {
        "success_rate": (0.0, 1.0),
        "flight_time_success_s": time_range,
        "flight_time_capped_s": time_range,
        "energy_j": count_range,
        "transmitter_energy_j": count_range,
        "failed_attempts": count_range,
        "served": (0.0, np.inf if n_users is None else float(n_users)),
    }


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
    bounds = metric_bounds(t_max_s, n_users)
    for name, values in (
        ("flight_time_success_s", ok.flight_time_s),
        ("flight_time_capped_s", capped),
        ("energy_j", episodes.energy_j),
        ("transmitter_energy_j", episodes.transmitter_energy_j),
        ("failed_attempts", episodes.failed_attempts),
        ("served", episodes.served),
    ):
        m, lo, hi = mean_ci(values, level, bounds[name])
        out.update({name: m, f"{name}_low": lo, f"{name}_high": hi})
    return out


DIFFERENCE_BOUNDS = {"flight_time_capped_s": "t_max", "success": 1.0}
"""Paired differences with a physical range ``[-b, b]`` (b: T_max for flight times, 1 for success);
energy and failed attempts are unbounded differences."""


# ---------------------------------------------------------------------------------------------- training seeds


def _seed_frames(episodes: pd.DataFrame) -> tuple[list[int], dict[int, pd.DataFrame]]:
    """The training seeds of one policy's episodes and each seed's episodes (every seed must have
    flown the same layouts, once each)."""
    if "training_seed" not in episodes:
        episodes = episodes.assign(training_seed=0)
    seeds = sorted(int(s) for s in episodes.training_seed.unique())
    frames = {s: g.sort_values("layout_seed") for s, g in episodes.groupby("training_seed")}
    layouts = [tuple(frames[s].layout_seed) for s in seeds]
    if any(lay != layouts[0] for lay in layouts) or len(set(layouts[0])) != len(layouts[0]):
        raise ValueError("every training seed of a policy must fly the same layouts, once each")
    return seeds, {int(s): g for s, g in frames.items()}


def seed_summary(
    episodes: pd.DataFrame, t_max_s: float, level: float = 0.95, n_users: int | None = None
) -> dict:
    """:func:`summarize` of one policy flown with several training seeds (column ``training_seed``)
    on the same layouts.

    Each metric is the mean over seeds of the per-seed means (:func:`summarize` of each seed) and
    gets two intervals:

    - ``<metric>_low`` / ``_high``, over layouts: the Student-t interval of the seed-averaged
      per-layout values (``n - 1`` degrees of freedom, ``n`` the layouts). **Choice** (rather than a
      layout-cluster bootstrap of the seed mean): the layouts are the independent units that every
      seed shares, so averaging over seeds first leaves one independent value per layout; the
      interval is exact, needs no random numbers, and for one seed it is :func:`summarize`'s own
      (the same numbers as before training seeds existed). Its mean is the point estimate, since
      every seed flies every layout. With several seeds the success rate's interval is this t
      interval of the per-layout share of seeds that succeeded, clipped to [0, 1] (with one seed
      the Wilson interval); the flight time of the successes averages, per layout, the seeds that
      succeeded on it (layouts no seed succeeded on drop out; its centre may then differ slightly
      from the point estimate).
    - ``<metric>_seed_low`` / ``_seed_high``, over training seeds: the Student-t interval of the
      per-seed means (``n_seeds - 1`` degrees of freedom; zero width for one seed): the spread that a
      retraining brings, on these layouts. Neither interval contains the other's uncertainty (as in
      :func:`ckmtool.ckm.evaluation.seed_statistics`).

    Also ``n_seeds`` and ``training_seeds`` (comma-separated); ``n`` counts layouts, not episodes.
    """
    seeds, frames = _seed_frames(episodes)
    per_seed = [summarize(frames[s], t_max_s, level, n_users) for s in seeds]
    bounds = metric_bounds(t_max_s, n_users)
    out = dict(per_seed[0]) if len(seeds) == 1 else {"n": len(frames[seeds[0]])}
    if len(seeds) > 1:
        stack = {s: frames[s].reset_index(drop=True) for s in seeds}
        success = np.stack([stack[s].success.to_numpy(bool) for s in seeds])  # [seed, layout]
        times = np.stack([stack[s].flight_time_s.to_numpy(float) for s in seeds])
        per_layout = {
            "success_rate": success.mean(axis=0),
            "flight_time_capped_s": np.where(success, times, t_max_s).mean(axis=0),
            **{
                m: np.stack([stack[s][m].to_numpy(float) for s in seeds]).mean(axis=0)
                for m in SUMMARY_SEED_METRICS[3:]
            },
        }
        with np.errstate(invalid="ignore"):
            ok_mean = np.where(success, times, 0.0).sum(axis=0) / success.sum(axis=0)
        per_layout["flight_time_success_s"] = ok_mean[np.isfinite(ok_mean)]
        for m in SUMMARY_SEED_METRICS:
            _, lo, hi = mean_ci(per_layout[m], level, bounds[m])
            out.update({f"{m}_low": lo, f"{m}_high": hi})
    for m in SUMMARY_SEED_METRICS:
        values = np.array([r[m] for r in per_seed], float)
        values = values[np.isfinite(values)]  # a seed without a success has no success time
        mean, lo, hi = mean_ci(values, level, bounds[m])
        out.update({m: mean, f"{m}_seed_low": lo, f"{m}_seed_high": hi})
    out.update({"n_seeds": len(seeds), "training_seeds": ",".join(map(str, seeds))})
    return out


def paired_differences(episodes: pd.DataFrame, t_max_s: float, level: float = 0.95) -> pd.DataFrame:
    """Paired differences between every two policies on their common layouts, over training seeds.

    Common random numbers: every policy flies the same layouts (module docstring). For each pair (a, b) and metric the differences are paired by layout within each training seed
    ``s`` common to both (a policy flown with one seed only, e.g. a non-learned reference, is paired
    with every seed of the other): ``d[s, l] = metric_a(s, l) - metric_b(s, l)``. ``mean_diff`` is
    their mean; ``low`` / ``high`` the Student-t interval over layouts of the seed-averaged
    ``mean_s d[s, l]`` (for one seed: the paired t interval over layouts), ``seed_low`` /
    ``seed_high`` the Student-t interval over seeds of the per-seed means ``mean_l d[s, l]`` (zero
    width for one seed); both clipped to :data:`DIFFERENCE_BOUNDS`. A claim on the pair should hold
    under both (:mod:`ckmtool.report`). Also ``n`` (layouts), ``n_seeds`` and ``training_seeds``.
    """
    ep = episodes if "training_seed" in episodes else episodes.assign(training_seed=0)
    ep = ep.assign(flight_time_capped_s=np.where(ep.success, ep.flight_time_s, t_max_s))
    ep = ep.assign(success=ep.success.astype(float))
    metrics = ["flight_time_capped_s", "success", "energy_j", "transmitter_energy_j", "failed_attempts"]
    wide = ep.pivot_table(index="layout_seed", columns=["policy", "training_seed"], values=metrics)
    names = list(dict.fromkeys(ep.policy))
    seeds_of = {p: sorted(int(s) for s in ep.loc[ep.policy == p, "training_seed"].unique()) for p in names}
    rows = []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            sa, sb = seeds_of[a], seeds_of[b]
            seeds = sb if len(sa) == 1 else (sa if len(sb) == 1 else [s for s in sa if s in sb])
            for metric in metrics:
                d = np.stack(
                    [
                        wide[(metric, a, s if len(sa) > 1 else sa[0])]
                        - wide[(metric, b, s if len(sb) > 1 else sb[0])]
                        for s in seeds
                    ]
                )
                d = d[:, np.isfinite(d).all(axis=0)]  # the layouts both flew
                bound = DIFFERENCE_BOUNDS.get(metric)
                bound = float(t_max_s) if bound == "t_max" else bound
                clip = None if bound is None else (-bound, bound)
                m, lo, hi = mean_ci(d.mean(axis=0), level, clip)
                _, slo, shi = mean_ci(d.mean(axis=1), level, clip)
                rows.append(
                    {
                        "policy_a": a,
                        "policy_b": b,
                        "metric": metric,
                        "mean_diff": m,
                        "low": lo,
                        "high": hi,
                        "n": d.shape[1],
                        "seed_low": slo,
                        "seed_high": shi,
                        "n_seeds": len(seeds),
                        "training_seeds": ",".join(map(str, seeds)),
                    }
                )
    return pd.DataFrame(rows, columns=list(EVAL_PAIRED_COLUMNS))
