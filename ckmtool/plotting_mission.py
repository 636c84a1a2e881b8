"""Mission figures: UAV trajectories in the city (paper Figs. 6, "77", 8), transmit power and payload
over time (Fig. 10) and flight time vs CEP with 95 % confidence intervals.

Each function takes the evaluation tables (``<out>/eval/*.parquet``, as read by
:func:`ckmtool.artifacts.read_table`) and returns a matplotlib ``Figure``; nothing here recomputes a
result. The only derived quantities are presentational: the episode drawn per policy is *chosen*
from ``episodes`` (:func:`pick_episode`), the home point ``q0`` is prepended to each drawn path
(the recorded slots start after the first step), power may be shown in dBm, payload in Mbit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.collections import PatchCollection
from matplotlib.patches import Polygon, Rectangle
from mpl_toolkits.mplot3d.art3d import Line3DCollection

from ckmtool.errors import UserError
from ckmtool.knowledge import KNOWLEDGE_STYLES, damaged_city_pair
from ckmtool.plotting import save_figure  # noqa: F401  (re-exported for callers)
from ckmtool.runs import DAMAGED, ORIGINAL, POLICY, RunName
from ckmtool.scene import DEFAULT_SIZE_M

KNOWLEDGE_STYLE = KNOWLEDGE_STYLES
"""Colour, marker and legend label per channel knowledge (the prefix of a policy run name): the
records' :attr:`ckmtool.knowledge.KnowledgeVariant.style`, registered variants included."""

PICKS = ("shortest", "median")
USER_MARKERS = ("o", "s", "^", "D", "v", "P")
DEFAULT_HOME_M = (0.0, 0.0, 250.0)
"""The UAV's start and home ``q0 = (0, 0, H_min)`` with the default ``H_min = 250 m``."""


def _run_name(policy: str) -> RunName | None:
    try:
        return RunName.parse(policy)
    except UserError:
        return None


def knowledge_of(policy: str) -> str:
    """``"pec-cep5"`` -> ``"pec"``; ``"os-damaged"`` -> ``"os"``; ``"planner-ckm-cep5"`` -> ``"planner"``.

    The style key of a policy: the knowledge of a trained run, the kind of a reference (the first
    part of a name that is no run name).
    """
    run = _run_name(policy)
    return run.prefix if run is not None else str(policy).split("-", 1)[0]


def _policy_colors(policies: Sequence[str]) -> dict[str, str]:
    """Knowledge colours when every policy has a different knowledge, else the tab10 cycle."""
    kinds = [knowledge_of(p) for p in policies]
    if len(set(kinds)) == len(kinds) and all(k in KNOWLEDGE_STYLE for k in kinds):
        return {p: KNOWLEDGE_STYLE[k]["color"] for p, k in zip(policies, kinds, strict=True)}
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return {p: cycle[i % len(cycle)] for i, p in enumerate(policies)}


# ---------------------------------------------------------------------------------------- episodes
def pick_episode(
    episodes: pd.DataFrame, policy: str, pick: str = "shortest", *, layouts: Sequence[int] | None = None
) -> pd.Series:
    """The episode of ``policy`` to draw: the shortest or the median flight time.

    The median is the upper one for an even count (of two episodes, the longer), so ``"shortest"``
    and ``"median"`` differ whenever there are two or more candidates.

    Chosen among the successful episodes, or among all when none succeeded; ties go to the lower
    layout seed. ``layouts`` restricts the choice (e.g. to layouts whose trajectory was recorded).
    The returned row has an extra field ``pool``: ``"successes"`` or ``"all episodes"``.
    """
    if pick not in PICKS:
        raise UserError(f"pick must be one of {PICKS}, got {pick!r}")
    ep = episodes[episodes.policy == policy]
    if layouts is not None:
        ep = ep[ep.layout_seed.isin(list(layouts))]
    if ep.empty:
        raise UserError(f"no evaluated episode of policy {policy!r} (with a recorded trajectory)")
    ok = ep[ep.success.astype(bool)]
    pool, name = (ok, "successes") if len(ok) else (ep, "all episodes")
    pool = pool.sort_values(["flight_time_s", "layout_seed"], kind="stable")
    row = pool.iloc[0 if pick == "shortest" else len(pool) // 2].copy()
    row["pool"] = name
    return row


def _episode_label(policy: str, row: pd.Series | None, seed: int) -> str:
    if row is None:
        return f"{policy}, layout {seed}"
    text = f"{policy}, layout {seed}, {row.flight_time_s:.0f} s"
    return text if bool(row.success) else text + " (failed)"


def _path(traj: pd.DataFrame, policy: str, seed: int, home_m) -> np.ndarray:
    """Recorded positions ``[n, 3]`` of one episode with the home point prepended."""
    t = traj[(traj.policy == policy) & (traj.layout_seed == seed)].sort_values("t_s")
    if t.empty:
        raise UserError(f"no recorded trajectory for policy {policy!r}, layout {seed}")
    return np.vstack([np.asarray(home_m, float)[None, :], t[["x_m", "y_m", "z_m"]].to_numpy(float)])


# ---------------------------------------------------------------------------------------- scene drawing
def _prism_edges(footprints, tops) -> np.ndarray:
    """The edges of each prism (footprint ``[k, 2]`` from the ground to its top) as segments
    ``[3 sum(k), 2, 3]``: the ground ring, the roof ring and the vertical edges."""
    segs = []
    for poly, h in zip(footprints, tops, strict=True):
        poly = np.asarray(poly, float)
        nxt = np.roll(poly, -1, axis=0)
        for z0, z1, a, b in ((0.0, 0.0, poly, nxt), (h, h, poly, nxt), (0.0, h, poly, poly)):
            segs.append(
                np.stack(
                    [np.column_stack([a, np.full(len(a), z0)]), np.column_stack([b, np.full(len(b), z1)])], 1
                )
            )
    return np.concatenate(segs) if segs else np.zeros((0, 2, 3))


def _box_footprints(boxes: np.ndarray) -> list[np.ndarray]:
    return [np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]) for x0, y0, x1, y1 in boxes[:, :4]]


def _draw_scene_3d(ax, scene) -> None:
    if scene is None:
        return
    if scene.n_buildings:
        edges = _prism_edges(scene.footprints, scene.tops_m)
        ax.add_collection3d(Line3DCollection(edges, colors="0.55", linewidths=0.4))
    if len(scene.plants):
        edges = _prism_edges(_box_footprints(scene.plants), scene.plants[:, 4])
        ax.add_collection3d(Line3DCollection(edges, colors="tab:green", linewidths=0.3, alpha=0.4))


def draw_scene_top(fig, ax, scene):
    """Buildings as their footprints shaded by height (with a colour bar), plants in light green."""
    if scene is None:
        return None
    if len(scene.plants):
        ax.add_collection(
            PatchCollection(
                [Rectangle((b[0], b[1]), b[2] - b[0], b[3] - b[1]) for b in scene.plants],
                facecolor="tab:green",
                edgecolor="none",
                alpha=0.25,
            )
        )
    if not scene.n_buildings:
        return None
    tops = scene.tops_m
    pc = PatchCollection(
        [Polygon(p, closed=True) for p in scene.footprints],
        cmap="Greys",
        edgecolor="0.3",
        linewidth=0.3,
    )
    pc.set_array(tops)
    pc.set_clim(0.0, max(float(tops.max()), 1.0))
    ax.add_collection(pc)
    cbar = fig.colorbar(pc, ax=ax, fraction=0.046, pad=0.03)
    cbar.set_label("building height [m]")
    return cbar


def _users_of(users: pd.DataFrame | None, policy: str, seed: int) -> np.ndarray | None:
    """True GU positions ``[n, 2 or 3]`` of a layout from an optional ``users`` table, else None."""
    if users is None or not {"layout_seed", "gu_x_m", "gu_y_m"} <= set(users.columns):
        return None
    u = users[users.layout_seed == seed]
    if "policy" in u.columns:
        u = u[u.policy == policy]
    if u.empty:
        return None
    cols = ["gu_x_m", "gu_y_m"] + (["gu_z_m"] if "gu_z_m" in u.columns else [])
    return u[cols].to_numpy(float)


# ---------------------------------------------------------------------------------------- figures
def trajectories_figure(
    traj: pd.DataFrame,
    scene,
    policies: Sequence[str],
    *,
    pick: str = "shortest",
    episodes: pd.DataFrame | None = None,
    layout_seeds: Mapping[str, int] | None = None,
    users: pd.DataFrame | None = None,
    home_m=DEFAULT_HOME_M,
    title: str | None = None,
):
    """UAV paths of several policies: 3-D view (left) and top view (right), one line per policy.

    Parameters
    ----------
    traj : DataFrame
        ``eval_trajectories`` table (policy, layout_seed, t_s, x_m, y_m, z_m, ...).
    scene : Scene or None
        The city; buildings are drawn as wireframe prisms (3-D) and height-shaded footprints (top).
    policies : sequence of str
        Policy run names to draw, in legend order.
    pick : "shortest" or "median"
        Which episode per policy (see :func:`pick_episode`); the paper shows the shortest flight.
    episodes : DataFrame
        ``eval_episodes`` table to choose from (required unless ``layout_seeds`` is given).
    layout_seeds : mapping policy -> layout seed, optional
        Draw these episodes instead of picking.
    users : DataFrame, optional
        True GU positions (``layout_seed``, ``gu_x_m``, ``gu_y_m``, optional ``gu_z_m`` and
        ``policy``); drawn for the chosen layouts when present.
    home_m : 3 floats
        The home ``q0`` (marked, and prepended to every path). [m]

    Axes: ``[3-D view, top view]`` plus the building-height colour bar when the scene has buildings.
    """
    policies = list(policies)
    if not policies:
        raise UserError("no policies to draw")
    missing = [p for p in policies if p not in set(traj.policy)]
    if missing:
        raise UserError(f"trajectories table has no policy {missing}; it holds {sorted(set(traj.policy))}")
    if layout_seeds is None and episodes is None:
        raise UserError("give episodes (to pick from) or layout_seeds")
    size = scene.size_m if scene is not None else DEFAULT_SIZE_M
    colors = _policy_colors(policies)
    chosen: dict[str, tuple[int, pd.Series | None]] = {}
    for p in policies:
        if layout_seeds is not None and p in layout_seeds:
            seed = int(layout_seeds[p])
            row = None
            if episodes is not None:
                hit = episodes[(episodes.policy == p) & (episodes.layout_seed == seed)]
                row = hit.iloc[0] if len(hit) else None
        else:
            if episodes is None:
                raise UserError(f"no layout seed for {p!r} and no episodes to pick from")
            recorded = traj.loc[traj.policy == p, "layout_seed"].unique()
            row = pick_episode(episodes, p, pick, layouts=recorded)
            seed = int(row.layout_seed)
        chosen[p] = (seed, row)

    fig = plt.figure(figsize=(13.5, 5.8))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    _draw_scene_3d(ax3, scene)
    draw_scene_top(fig, ax2, scene)

    for p in policies:
        seed, row = chosen[p]
        xyz = _path(traj, p, seed, home_m)
        label = _episode_label(p, row, seed)
        ax3.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], color=colors[p], lw=1.6, label=label)
        ax2.plot(xyz[:, 0], xyz[:, 1], color=colors[p], lw=1.6, label=label)
    # true GUs once per drawn layout, a marker per layout (not a policy colour: layouts are shared)
    seeds = list(dict.fromkeys(chosen[p][0] for p in policies))
    for k, seed in enumerate(seeds):
        owner = next(p for p in policies if chosen[p][0] == seed)
        gu = _users_of(users, owner, seed)
        if gu is None:
            continue
        mk = USER_MARKERS[k % len(USER_MARKERS)]
        ulabel = f"GUs (true), layout {seed}"
        ax2.scatter(
            gu[:, 0], gu[:, 1], s=24, marker=mk, facecolors="none", edgecolors="k", lw=0.8, label=ulabel
        )
        z = gu[:, 2] if gu.shape[1] == 3 else np.zeros(len(gu))
        ax3.scatter(gu[:, 0], gu[:, 1], z, s=12, marker=mk, facecolors="none", edgecolors="k", lw=0.6)
    home = np.asarray(home_m, float)
    ax3.scatter(
        [home[0]], [home[1]], [home[2]], marker="*", s=160, color="gold", edgecolors="k", label="home"
    )
    ax2.scatter(
        [home[0]],
        [home[1]],
        marker="*",
        s=180,
        color="gold",
        edgecolors="k",
        zorder=5,
        clip_on=False,
        label="home (start)",
    )

    ax3.set_xlim(0, size[0])
    ax3.set_ylim(0, size[1])
    ax3.set_zlim(0, size[2])
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("altitude z [m]")
    ax3.set_title("3-D view")
    ax3.view_init(elev=24, azim=-125)
    ax2.set_xlim(0, size[0])
    ax2.set_ylim(0, size[1])
    ax2.set_aspect("equal")
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_title("top view (buildings shaded by height, plants green)")
    handles, labels = ax2.get_legend_handles_labels()
    n_rows = int(np.ceil(len(handles) / 3))
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    if layout_seeds is not None:
        which = "given episodes"
    else:
        pools = {chosen[p][1]["pool"] for p in policies}
        among = "successes" if pools == {"successes"} else "successes, or all episodes where none succeeded"
        which = f"{pick} flight per policy among its {among}"
    fig.suptitle(f"{title or 'UAV trajectories'}\n({which})", fontsize=11)
    fig.tight_layout(rect=(0, 0.035 * n_rows + 0.01, 1, 1))
    return fig


def power_payload_figure(
    traj: pd.DataFrame,
    policies: Sequence[str],
    layout_seed: int,
    *,
    power_unit: str = "W",
    title: str | None = None,
):
    """Paper Fig. 10: transmit power and remaining GU payload over time, one panel per policy.

    Two power curves: the power of the links that carry payload, summed over users, and the
    transmitter's power (the paper's reading: the power action in every slot, or P_max while the
    schedule keeps a link; :class:`ckmtool.env.UavCommEnv`, "Energy"), when the trajectories have it.

    ``power_unit`` is ``"W"`` or ``"dBm"`` (slots with zero power are left blank in dBm). Each panel
    has a twin axis (payload, Mbit), so the figure has ``2 * len(policies)`` axes.
    """
    if power_unit not in ("W", "dBm"):
        raise UserError(f"power_unit must be 'W' or 'dBm', got {power_unit!r}")
    policies = list(policies)
    if not policies:
        raise UserError("no policies to draw")
    fig, axes = plt.subplots(1, len(policies), figsize=(5.6 * len(policies), 4.0), squeeze=False)
    for i, (ax, p) in enumerate(zip(axes[0], policies, strict=True)):
        t = traj[(traj.policy == p) & (traj.layout_seed == layout_seed)].sort_values("t_s")
        if t.empty:
            raise UserError(f"no recorded trajectory for policy {p!r}, layout {layout_seed}")
        power_w = t.transmit_power_w.to_numpy(float)
        if power_unit == "dBm":
            power = np.full_like(power_w, np.nan)
            pos = power_w > 0
            power[pos] = 10.0 * np.log10(power_w[pos] * 1e3)
        else:
            power = power_w
        (l1,) = ax.plot(
            t.t_s, power, color="tab:red", drawstyle="steps-post", label=f"link power, summed [{power_unit}]"
        )
        lines = [l1]
        if "transmitter_power_w" in t:  # the paper's reading: the transmitter's power in every slot
            p_tx = t.transmitter_power_w.to_numpy(float)
            if power_unit == "dBm":
                p_tx = np.where(p_tx > 0, 10.0 * np.log10(np.maximum(p_tx, 1e-30) * 1e3), np.nan)
            lines += ax.plot(
                t.t_s,
                p_tx,
                color="tab:orange",
                linestyle="--",
                drawstyle="steps-post",
                label=f"transmitter power [{power_unit}]",
            )
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"transmit power [{power_unit}]", color="tab:red")
        ax.grid(alpha=0.3)
        ax2 = ax.twinx()
        (l2,) = ax2.plot(
            t.t_s,
            t.payload_left_bits / 1e6,
            color="tab:blue",
            drawstyle="steps-post",
            label="remaining payload [Mbit]",
        )
        ax2.set_ylabel("remaining GU payload [Mbit]", color="tab:blue")
        ax2.set_ylim(bottom=0)
        served = int(t.served.iloc[-1])
        ax.set_title(f"({chr(ord('a') + i)}) {p}, layout {layout_seed}: {served} GUs served")
        ax.legend(handles=[*lines, l2], fontsize=8, loc="center right")
    fig.suptitle(title or "Transmit power and GU payload over time (paper Fig. 10)")
    fig.tight_layout()
    return fig


def _cep_series(summary: pd.DataFrame):
    """``(knowledge, rows)`` for the ``<knowledge>-cep<k>`` policies, then ``(policy, row)`` for others."""
    runs = summary.policy.map(_run_name)
    trained = runs.map(lambda r: r is not None and r.kind == POLICY and r.world == ORIGINAL).astype(bool)
    named = trained & (summary.policy.map(knowledge_of) == summary.knowledge)
    series = [(k, g.sort_values("cep_m")) for k, g in summary[named].groupby("knowledge", sort=False)]
    others = [(p, g) for p, g in summary[~named].groupby("policy", sort=False)]
    return series, others


def flight_time_vs_cep_figure(
    summary: pd.DataFrame, *, t_max_s: float = 160.0, title: str | None = None, subtitle: str | None = None
):
    """Mean flight time and success rate vs CEP with 95 % CIs (``summary.parquet``), three panels.

    A policy flown with several training seeds (``n_seeds`` > 1) shows its mean over seeds with two
    bars: the thin one over layouts (``<metric>_low/_high``), a wide pale one over training seeds
    (``<metric>_seed_low/_high``, Student t of the per-seed means).

    (a) flight time of the successful missions, (b) flight time with failures counted as
    ``t_max_s`` (the label only: the values are the table's), (c) success rate (Wilson CI).
    A knowledge evaluated at several CEPs (CKM-PPO at 0/1/5/10 m) is a line, the others points;
    policies whose name is not ``<knowledge>-cep<k>`` (e.g. ``pec-damaged``) are hollow points
    labelled by name. Points at the same CEP are spread slightly sideways to keep bars apart. When
    every policy was evaluated at one CEP there is no CEP axis to draw: the x axis is then one
    category per policy (ticks: the policy names), and its label names the one CEP.
    """
    if len(summary) == 0:
        raise UserError("summary table is empty")
    panels = (
        ("flight_time_success_s", "mean flight time [s]", "(a) successful missions only", 1.0),
        ("flight_time_capped_s", "mean flight time [s]", f"(b) failures counted as {t_max_s:g} s", 1.0),
        ("success_rate", "success rate [%]", "(c) success rate", 100.0),
    )
    series, others = _cep_series(summary)
    groups = series + others
    n_groups = len(groups)
    ceps = np.unique(summary.cep_m.to_numpy(float))
    one_cep = len(ceps) == 1  # no CEP axis to draw: one category per policy instead
    span = max(float(summary.cep_m.max()), 1.0)
    dx = 0.01 * span
    fig, axes = plt.subplots(1, 3, figsize=(15.0, 4.4), sharex=True)
    for ax, (col, ylabel, sub, scale) in zip(axes, panels, strict=True):
        for j, (name, g) in enumerate(series + others):
            is_series = j < len(series)
            if is_series:
                style = dict(KNOWLEDGE_STYLE.get(name, dict(label=name, marker=".")))
                if len(g) == 1:
                    style["linestyle"] = "none"
            else:
                base = KNOWLEDGE_STYLE.get(knowledge_of(name), dict(marker="."))
                style = dict(
                    color=base.get("color"),
                    marker=base.get("marker", "."),
                    markerfacecolor="none",
                    linestyle="none",
                    label=name,
                )
            y = g[col].to_numpy(float) * scale
            lo = g[f"{col}_low"].to_numpy(float) * scale
            hi = g[f"{col}_high"].to_numpy(float) * scale
            yerr = np.clip(np.vstack([y - lo, hi - y]), 0.0, None)  # rounding at rates of 0 or 1
            x = (
                np.full(len(g), float(j))
                if one_cep
                else g.cep_m.to_numpy(float) + (j - (n_groups - 1) / 2) * dx
            )
            bars = ax.errorbar(x, y, yerr=yerr, capsize=3, lw=1.4, ms=6, **style)
            seeds = g["n_seeds"].to_numpy(int) if "n_seeds" in g else np.ones(len(g), int)
            if (seeds > 1).any() and f"{col}_seed_low" in g:  # the spread between trainings
                slo = g[f"{col}_seed_low"].to_numpy(float) * scale
                shi = g[f"{col}_seed_high"].to_numpy(float) * scale
                many = (seeds > 1) & np.isfinite(slo) & np.isfinite(y)
                serr = np.clip(np.vstack([y - slo, shi - y]), 0.0, None)[:, many]
                color = bars.lines[0].get_color()
                ax.errorbar(x[many], y[many], yerr=serr, fmt="none", ecolor=color, elinewidth=4, alpha=0.35)
        blank = summary.loc[summary[col].isna(), "policy"].tolist()
        if blank:
            ax.text(
                0.01,
                0.98,
                "no value (no success): " + ", ".join(blank),
                transform=ax.transAxes,
                fontsize=7,
                va="top",
            )
        if one_cep:
            ax.set_xticks(range(n_groups), [_group_tick(name, g) for name, g in groups], fontsize=8)
            ax.set_xlim(-0.6, n_groups - 0.4)
            ax.set_xlabel(f"policy (only one CEP evaluated: {ceps[0]:g} m)")
        else:
            ax.set_xlabel("CEP of the reported GU positions [m]")
        ax.set_ylabel(ylabel)
        ax.set_title(sub)
        ax.grid(alpha=0.3)
    axes[2].set_ylim(-2, 102)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8, frameon=False)
    n = summary.n.unique()
    runs = (
        f"{int(n[0])} missions per policy"
        if len(n) == 1
        else f"{int(n.min())}-{int(n.max())} missions per policy"
    )
    n_seeds = int(summary.n_seeds.max()) if "n_seeds" in summary else 1
    if n_seeds > 1:  # thin bars over layouts, wide pale bars over training seeds
        runs += f" x up to {n_seeds} training seeds; wide pale bars: 95 % CI over seeds"
    extra = f"; {subtitle}" if subtitle else ""
    fig.suptitle(
        title or f"Mission flight time and success vs positioning error (mean, 95 % CI; {runs}{extra})"
    )
    fig.tight_layout(rect=(0, 0.05 * int(np.ceil(len(labels) / 4)) + 0.01, 1, 1))
    return fig


def _group_tick(name: str, g: pd.DataFrame) -> str:
    """The x tick of a policy group when every policy has the same CEP: its policy name(s)."""
    return "\n".join(dict.fromkeys(str(p) for p in g.policy)) or name


def damaged_policies(policies) -> list[str]:
    """Policy names of the damaged-city runs (``<knowledge>-damaged``), PEC first then OS
    (:func:`ckmtool.knowledge.damaged_city_pair`: with the online update, then without)."""
    names = [p for p in policies if (r := _run_name(str(p))) is not None and r.world == DAMAGED]
    order = {v.name: i for i, v in enumerate(damaged_city_pair())}
    return sorted(names, key=lambda p: (order.get(knowledge_of(p), 2), p))
