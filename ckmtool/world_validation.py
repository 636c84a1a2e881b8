"""``validate-world``: the embedded world model against Sionna RT on random cities.

For each of ``n_cities`` random cities (``base.scene``, plants left out: Sionna has no foliage, see
:mod:`ckmtool.channel.sionna_backend`) ``n_pairs`` (UAV, user) pairs are drawn, a share
``nlos_fraction`` of them NLoS by the embedded world's geometric LoS flag, over ``n_uavs`` UAV
positions (a Sionna source each). Both the world of ``base.channel`` (``default``) and the world with
the ``options_*`` switches (``options``) are compared with one Sionna trace per city, without
shadowing and foliage. ``d = world - Sionna`` [dB]; the excess loss of a link is ``-gain - FSPL``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ckmtool.channel.sionna_backend import SionnaSettings
from ckmtool.errors import UserError

__all__ = ["ValidateWorldParams", "draw_pairs", "compare", "summary", "markdown_table", "figure"]

FLAGS: dict[str, str] = {
    "validate_world.n_cities": "--n-cities",
    "validate_world.scene_files": "--scene-files",
    "validate_world.n_pairs": "--n-pairs",
    "validate_world.nlos_fraction": "--nlos-fraction",
}
"""The keys of ``validate_world`` with a flag of their own, in the order of ``--help``; each flag's
help, type and choices are its field's (:func:`ckmtool.pipeline.params_doc.flags`)."""


@dataclass(frozen=True)
class ValidateWorldParams:
    """``validate_world`` section: the comparison of the embedded world with Sionna RT."""

    n_cities: int = 2
    """Random cities (``base.scene``, drawn from ``base.seed``); unused with ``scene_files``. [count]"""
    scene_files: tuple[str, ...] = ()
    """Scene files (YAML or ``scene.parquet``, e.g. ``import-scene`` crops of real cities) compared
    instead of the random cities, their plants left out (Sionna RT has no foliage)."""
    trace_source: bool = True
    """A scene file written by ``import-scene`` from a Sionna RT scene is traced from that scene's
    own meshes (the comparison then also measures the import's approximation); False: from the
    scene file's buildings."""
    n_pairs: int = 200
    """(UAV, user) pairs per city. [count]"""
    nlos_fraction: float = 0.5
    """Share of NLoS pairs (the embedded world's geometric LoS flag). [0-1]"""
    n_uavs: int = 10
    """UAV positions per city; the pairs are spread evenly over them (one Sionna source each). [count]"""
    user_height_m: float = 1.5
    """Height of the users. [m]"""
    options_ground_reflection: bool = True
    """The ``options`` world: ground ray."""
    options_wall_reflections: bool = True
    """The ``options`` world: wall reflections."""
    options_double_wall_reflections: bool = False
    """The ``options`` world: second-order wall reflections (with ``options_wall_reflections``)."""
    options_diffraction: str = "deygout"
    """The ``options`` world: diffraction by the buildings (epstein, deygout or utd)."""
    max_depth: int = SionnaSettings.max_depth
    """Sionna: largest number of interactions of a path (default: :class:`SionnaSettings`'s). [count]"""
    samples_per_src: int = SionnaSettings.samples_per_src
    """Sionna: rays per UAV position (default: :class:`SionnaSettings`'s). [count]"""
    weld_source: bool = SionnaSettings.weld_buildings
    """Sionna, tracing a source scene: each building's wall and roof meshes welded into one, so that
    Sionna diffracts where they meet (:attr:`SionnaSettings.weld_buildings`); False: as shipped."""
    keep_source_thickness: bool = SionnaSettings.keep_source_thickness
    """Sionna, tracing a source scene: keep its materials' own layer thickness (0.1 m in the shipped
    scenes) instead of the half-space layers (:attr:`SionnaSettings.keep_source_thickness`)."""

    def __post_init__(self):
        from ckmtool.config import ConfigError, check_range

        for name in ("n_cities", "n_pairs", "n_uavs", "samples_per_src"):
            check_range(f"validate_world.{name}", getattr(self, name), ge=1)
        if not 0 <= self.nlos_fraction <= 1:
            raise ConfigError(f"validate_world.nlos_fraction must be in [0, 1], got {self.nlos_fraction}")
        if self.n_pairs < self.n_uavs:
            raise ConfigError("validate_world.n_pairs must be >= n_uavs")
        check_range("validate_world.user_height_m", self.user_height_m, ge=0)

    def option_switches(self) -> dict:
        """The ``options`` world's switches (fields of :class:`~ckmtool.channel.ChannelOptions`)."""
        return {
            "ground_reflection": self.options_ground_reflection,
            "wall_reflections": self.options_wall_reflections,
            "double_wall_reflections": self.options_double_wall_reflections,
            "diffraction": self.options_diffraction,
        }


def draw_pairs(scene, params: ValidateWorldParams, altitude_m, rng: np.random.Generator, world):
    """``(uav [n, 3], gu [n, 3])``: ``n_uavs`` UAV positions, each with its share of LoS/NLoS users. [m]

    ``world`` gives the geometric LoS flag. Users are drawn outside buildings until each UAV has its
    quota; a city where a quota cannot be met in 200 rounds is refused (UserError).
    """
    lx, ly, _ = scene.size_m
    per = np.full(params.n_uavs, params.n_pairs // params.n_uavs)
    per[: params.n_pairs % params.n_uavs] += 1
    uavs, gus = [], []
    h = params.user_height_m
    for k in range(params.n_uavs):
        q = np.array([rng.uniform(0, lx), rng.uniform(0, ly), rng.uniform(*altitude_m)])
        n_nlos = int(round(per[k] * params.nlos_fraction))
        want = {False: n_nlos, True: int(per[k] - n_nlos)}
        got = {False: [], True: []}
        for _ in range(200):
            cand = scene.sample_ground_users(64, rng, height_m=(h, h))
            los = world.terms(q, cand).los
            for flag in (False, True):
                need = want[flag] - len(got[flag])
                if need > 0:
                    got[flag].extend(cand[los == flag][:need])
            if all(len(got[f]) == want[f] for f in got):
                break
        else:
            raise UserError(
                f"validate_world: cannot draw {want[False]} NLoS and {want[True]} LoS users for a UAV"
            )
        users = np.array(got[False] + got[True]).reshape(-1, 3)
        uavs.append(np.repeat(q[None], len(users), axis=0))
        gus.append(users)
    return np.concatenate(uavs), np.concatenate(gus)


def compare(scene, uav, gu, sionna: pd.DataFrame, worlds: dict, city: int) -> pd.DataFrame:
    """Rows of the ``world_validation`` table for one city: one per (world variant, pair)."""
    frames = []
    edge_ray = next(iter(worlds.values())).single_edge_power(uav, gu) > 0  # a property of the pair
    for name, world in worlds.items():
        t = world.terms(uav, gu)
        frames.append(
            pd.DataFrame(
                {
                    "city": city,
                    "pair": np.arange(len(uav)),
                    "world": name,
                    **{c: uav[:, i] for i, c in enumerate(("uav_x_m", "uav_y_m", "uav_z_m"))},
                    **{c: gu[:, i] for i, c in enumerate(("gu_x_m", "gu_y_m", "gu_z_m"))},
                    "los": t.los,
                    "mechanism": sionna["mechanism"].to_numpy(),
                    "sionna_order": sionna["order"].to_numpy(),
                    "edge_ray": edge_ray,
                    "fspl_db": t.fspl_db,
                    "sionna_gain_db": sionna["gain_db"].to_numpy(),
                    "world_gain_db": t.gain_db,
                    "diff_db": t.gain_db - sionna["gain_db"].to_numpy(),
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def _stats(d: pd.DataFrame) -> dict:
    ok = d[np.isfinite(d.sionna_gain_db)]
    diff = ok.diff_db.to_numpy()
    ex_w = -ok.world_gain_db - ok.fspl_db
    ex_s = -ok.sionna_gain_db - ok.fspl_db
    corr = (
        float(np.corrcoef(ex_w, ex_s)[0, 1]) if len(ok) > 2 and ex_w.std() > 0 and ex_s.std() > 0 else np.nan
    )
    return {
        "n": len(d),
        "no_path": len(d) - len(ok),
        "median_abs_db": float(np.median(np.abs(diff))) if len(diff) else np.nan,
        "p90_abs_db": float(np.percentile(np.abs(diff), 90)) if len(diff) else np.nan,
        "bias_db": float(np.median(diff)) if len(diff) else np.nan,
        "excess_corr": corr,
    }


def summary(table: pd.DataFrame) -> pd.DataFrame:
    """Statistics per (world, city, link class): LoS, NLoS, and NLoS by Sionna's mechanism."""
    rows = []
    for (world, city), g in table.groupby(["world", "city"], sort=False):
        for cls, sel in (("LoS", g.los), ("NLoS", ~g.los)):
            rows.append({"world": world, "city": int(city), "class": cls, **_stats(g[sel])})
        nlos = g[~g.los]
        for mech, m in nlos.groupby("mechanism"):
            rows.append({"world": world, "city": int(city), "class": f"NLoS: {mech}", **_stats(m)})
        found = nlos[nlos.sionna_order >= 0]
        for label, sel in (("0-1", found.sionna_order <= 1), ("2+", found.sionna_order >= 2)):
            rows.append(
                {"world": world, "city": int(city), "class": f"NLoS order {label}", **_stats(found[sel])}
            )
        for label, sel in (("rays", nlos.edge_ray), ("knife", ~nlos.edge_ray)):
            rows.append(
                {"world": world, "city": int(city), "class": f"NLoS edge {label}", **_stats(nlos[sel])}
            )
    return pd.DataFrame(rows)


def markdown_table(stats: pd.DataFrame, switches: dict, default_switches: dict) -> str:
    """The README table: one column per (world, city)."""
    cols = list(stats.groupby(["world", "city"], sort=False).groups)
    head = "| | " + " | ".join(f"{w}, city {c + 1}" for w, c in cols) + " |"
    lines = [head, "|---|" + "---:|" * len(cols)]

    def cell(world, city, cls, fmt):
        r = stats[(stats.world == world) & (stats.city == city) & (stats["class"] == cls)]
        return fmt(r.iloc[0]) if len(r) else "–"

    spec = [
        ("LoS: pairs", "LoS", lambda r: f"{r.n}"),
        ("LoS: median \\|d\\| [dB]", "LoS", lambda r: f"{r.median_abs_db:.2f}"),
        ("LoS: median d (bias) [dB]", "LoS", lambda r: f"{r.bias_db:+.2f}"),
        ("NLoS: pairs (no Sionna path)", "NLoS", lambda r: f"{r.n} ({r.no_path})"),
        ("NLoS: median \\|d\\| [dB]", "NLoS", lambda r: f"{r.median_abs_db:.2f}"),
        ("NLoS: P90 \\|d\\| [dB]", "NLoS", lambda r: f"{r.p90_abs_db:.1f}"),
        ("NLoS: median d (bias) [dB]", "NLoS", lambda r: f"{r.bias_db:+.2f}"),
        ("NLoS: excess-loss correlation", "NLoS", lambda r: f"{r.excess_corr:.2f}"),
    ]
    spec += [
        (
            f"NLoS: Sionna's strongest path of {k} interactions: n, median d (median \\|d\\|) [dB]",
            f"NLoS order {k}",
            lambda r: f"{r.n}, {r.bias_db:+.1f} ({r.median_abs_db:.1f})" if r.n else "0",
        )
        for k in ("0-1", "2+")
    ]
    spec += [
        (
            f"NLoS: {what}: n (no Sionna path), median d (median \\|d\\|) [dB]",
            f"NLoS edge {k}",
            lambda r: (
                f"{r.n} ({r.no_path}), {r.bias_db:+.1f} ({r.median_abs_db:.1f})"
                if r.n > r.no_path
                else f"{r.n} ({r.no_path})"
            ),
        )
        for k, what in (
            ("rays", "the world has a clear single-edge ray"),
            ("knife", "no clear single-edge ray (the world's Deygout knife edges)"),
        )
    ]
    mechs = sorted({c for c in stats["class"] if c.startswith("NLoS: ")})
    spec += [
        (
            f"{m} (Sionna's strongest path): n, median d (median \\|d\\|) [dB]",
            m,
            lambda r: f"{r.n}, {r.bias_db:+.1f} ({r.median_abs_db:.1f})",
        )
        for m in mechs
    ]
    for label, cls, fmt in spec:
        lines.append(f"| {label} | " + " | ".join(cell(w, c, cls, fmt) for w, c in cols) + " |")
    lines += [
        "",
        f"`default`: the world of `base.channel` ({_switch_text(default_switches)}); "
        f"`options`: {_switch_text(switches)}. Both without shadowing and foliage; d = world − Sionna.",
    ]
    return "\n".join(lines)


def _switch_text(s: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in s.items())


def figure(table: pd.DataFrame, path_png):
    """Scatter of world vs Sionna excess loss per world variant (NLoS dark, LoS light); PNG."""
    import matplotlib.pyplot as plt

    worlds = list(dict.fromkeys(table.world))
    fig, axes = plt.subplots(1, len(worlds), figsize=(5 * len(worlds), 4.5), squeeze=False)
    for ax, w in zip(axes[0], worlds, strict=True):
        g = table[(table.world == w) & np.isfinite(table.sionna_gain_db)]
        for los, color in ((True, "tab:orange"), (False, "tab:blue")):
            s = g[g.los == los]
            ax.scatter(
                -s.sionna_gain_db - s.fspl_db,
                -s.world_gain_db - s.fspl_db,
                s=8,
                c=color,
                label="LoS" if los else "NLoS",
            )
        lim = [min(ax.get_xlim()[0], ax.get_ylim()[0]), max(ax.get_xlim()[1], ax.get_ylim()[1])]
        ax.plot(lim, lim, "k--", lw=0.8)
        ax.set_xlabel("Sionna RT excess loss [dB]")
        ax.set_ylabel("world excess loss [dB]")
        ax.set_title(f"world: {w}")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path_png, dpi=120, format="png")
    plt.close(fig)
    return path_png


def settings_of(params: ValidateWorldParams):
    """The Sionna solver settings of ``params``."""
    return SionnaSettings(
        max_depth=params.max_depth,
        samples_per_src=params.samples_per_src,
        weld_buildings=params.weld_source,
        keep_source_thickness=params.keep_source_thickness,
    )


def worst_pairs_figure(scenes, table: pd.DataFrame, path_png, *, k: int = 12):
    """Top view of each city with its ``k`` worst NLoS pairs of the ``default`` world drawn (UAV to
    user, coloured by ``d = world - Sionna``) and its NLoS pairs without any Sionna path (grey
    crosses at the users); PNG. ``scenes`` in the order of ``table.city``."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from ckmtool.plotting_mission import draw_scene_top

    fig, axes = plt.subplots(1, len(scenes), figsize=(6.5 * len(scenes), 7), squeeze=False)
    for city, (ax, scene) in enumerate(zip(axes[0], scenes, strict=True)):
        draw_scene_top(fig, ax, scene)
        g = table[(table.city == city) & (table.world == "default") & ~table.los]
        none = g[~np.isfinite(g.sionna_gain_db)]
        ax.scatter(none.gu_x_m, none.gu_y_m, marker="x", s=18, c="0.4", label=f"no Sionna path ({len(none)})")
        ok = g[np.isfinite(g.sionna_gain_db)]
        worst = ok.iloc[np.argsort(-np.abs(ok.diff_db.to_numpy()))[:k]]
        segs = np.stack(
            [worst[["uav_x_m", "uav_y_m"]].to_numpy(), worst[["gu_x_m", "gu_y_m"]].to_numpy()], axis=1
        )
        lim = max(float(np.abs(worst.diff_db).max()) if len(worst) else 1.0, 1.0)
        lines = LineCollection(segs, cmap="coolwarm", linewidths=1.4)
        lines.set_array(worst.diff_db.to_numpy())
        lines.set_clim(-lim, lim)
        ax.add_collection(lines)
        ax.scatter(
            worst.gu_x_m, worst.gu_y_m, s=14, c="k", zorder=3, label=f"the {len(worst)} worst NLoS users"
        )
        fig.colorbar(lines, ax=ax, orientation="horizontal", fraction=0.05, pad=0.1).set_label(
            "world - Sionna [dB]"
        )
        lx, ly, _ = scene.size_m
        ax.set_xlim(0, lx)
        ax.set_ylim(0, ly)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"city {city + 1}: {scene.n_buildings} buildings")
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path_png, dpi=110, format="png")
    plt.close(fig)
    return path_png
