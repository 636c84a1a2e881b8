"""Figures. Each function takes tables (as read from the Parquet artifacts) and returns a matplotlib
``Figure``; nothing here recomputes a result.
"""

from __future__ import annotations

import textwrap

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ckmtool.errors import UserError

SVG_HASH_SALT = "ckmtool"
"""``svg.hashsalt`` of every saved SVG (reproducible element ids)."""

METHOD_STYLE = {
    "robust": dict(color="tab:green", marker="o", label="robust CKM (PEC)"),
    "plain": dict(color="tab:blue", marker="s", label="plain CKM"),
    "knn": dict(color="tab:orange", marker="^", label="KNN"),
    "ann": dict(color="tab:purple", marker="v", label="ANN (MLP)"),
    "gp": dict(color="tab:pink", marker="P", label="GP (kriging, input uncertainty)"),
    "los-fit": dict(color="tab:red", marker="D", label="LoS probability (fitted)"),
    "los-preset": dict(color="tab:brown", marker="x", label="LoS probability (preset)"),
}
REFERENCE_STYLE = {
    "ref-geometry": dict(color="0.35", label="reference: exact shadow-free geometry (world model)"),
    "ref-kriging": dict(color="tab:cyan", label="reference: geometry + kriged shadowing (world model)"),
    "ref-kriging-posterior": dict(
        color="tab:olive", label="reference: geometry + kriging, mean over the position posterior"
    ),
}
"""Reference floors (ckmtool.ckm.references): drawn dashed, without markers."""


def _style(method: str) -> dict:
    return METHOD_STYLE.get(method, dict(label=method, marker="."))


def _reference_style(method: str) -> dict:
    style = REFERENCE_STYLE.get(method, dict(label=f"reference: {method}"))
    return dict(style, linestyle="--", lw=1.3)


def _is_reference(sweep: pd.DataFrame) -> pd.Series:
    """Which rows are world-model references (the ``reference`` column; older tables: none)."""
    if "reference" in sweep:
        return sweep["reference"].astype(bool)
    return pd.Series(False, index=sweep.index)


def cep_sweep_figure(
    sweep: pd.DataFrame,
    metric: str = "rmse_db",
    *,
    profile: str | None = None,
    seeds: pd.DataFrame | None = None,
):
    """Prediction error vs CEP, one line per method (``cep_sweep.parquet``).

    Reference rows (``reference`` True: floors that query the world model, not maps) are dashed
    lines labelled as references. With ``seeds`` (``seeds.parquet``, RMSE only), the robust and
    plain CKMs get a band: the 95 % interval of the mean over their training seeds.
    """
    labels = {
        "rmse_db": "RMSE of predicted gain [dB]",
        "mae_db": "MAE of predicted gain [dB]",
        "p90_abs_error_db": "P90 |error| [dB]",
        "decision_accuracy": "threshold decisions correct [share]",
    }
    fig, ax = plt.subplots(figsize=(9.6, 4.6))
    is_ref = _is_reference(sweep)
    for method, g in sweep.groupby("method", sort=False):
        g = g.sort_values("cep_m")
        style = _reference_style(method) if is_ref[g.index].any() else _style(method)
        ax.plot(g.cep_m, g[metric], **style)
    if seeds is not None and metric == "rmse_db" and len(seeds) and seeds.n_seeds.max() > 1:
        for method in ("robust", "plain"):
            s = seeds[seeds.method == method].sort_values("cep_m")
            if len(s):
                n = int(s.n_seeds.max())
                ax.fill_between(
                    s.cep_m,
                    s.seed_low,
                    s.seed_high,
                    color=_style(method)["color"],
                    alpha=0.2,
                    lw=0,
                    label=f"{_style(method)['label']}: 95 % interval over {n} training seeds",
                )
    conv = ", ".join(sorted(sweep.convention.unique()))
    ax.set_xlabel(f"CEP of the reported user positions [m] ({conv} convention)")
    ax.set_ylabel(labels.get(metric, metric))
    title = "CKM and baselines under positioning error"
    ax.set_title(title + (f" ({profile} profile)" if profile else ""))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside: the lines stay visible
    fig.tight_layout()
    return fig


def fig7_predictions(samples: pd.DataFrame, ceps_m=(5.0, 10.0), *, n_show: int = 120):
    """Paper Fig. 7: CKM predictions for true vs erroneous user positions at CEP 5 and 10 m.

    Per panel, ``n_show`` test links sorted by true gain: the truth, the robust and the plain CKM
    given the reported (erroneous) positions, and the robust CKM given the true positions.
    """
    ceps_m = [c for c in ceps_m if c in set(samples.cep_m)]
    if not ceps_m:
        raise UserError("predictions table has none of the requested CEP values")
    fig, axes = plt.subplots(1, len(ceps_m), figsize=(6.0 * len(ceps_m), 4.0), squeeze=False, sharey=True)
    for ax, cep in zip(axes[0], ceps_m, strict=True):
        at = samples[samples.cep_m == cep]
        clean = samples[samples.cep_m == 0.0]
        ref = at[at.method == at.method.iloc[0]].sort_values("sample")
        take = np.linspace(0, len(ref) - 1, min(n_show, len(ref))).astype(int)
        ref = ref.iloc[take]
        order = np.argsort(ref.true_gain_db.to_numpy())
        ids = ref["sample"].to_numpy()[order]
        x = np.arange(len(ids))
        ax.plot(x, ref.true_gain_db.to_numpy()[order], "k-", lw=2, label="truth (true position)")
        for method, ls in (("robust", "-"), ("plain", "--")):
            m = at[at.method == method].set_index("sample")
            if len(m):
                ax.plot(
                    x,
                    m.loc[ids, "predicted_gain_db"],
                    ls,
                    color=_style(method)["color"],
                    alpha=0.8,
                    label=f"{_style(method)['label']}, erroneous position",
                )
        c = clean[clean.method == "robust"].set_index("sample")
        if len(c):
            ax.plot(
                x, c.loc[ids, "predicted_gain_db"], ":", color="tab:gray", label="robust CKM, true position"
            )
        ax.set_title(f"CEP = {cep:g} m")
        ax.set_xlabel("test link (sorted by true gain)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("channel gain [dB]")
    axes[0][-1].legend(fontsize=8, loc="lower right")
    fig.suptitle("CKM predictions of channel gain for true and erroneous user positions (paper Fig. 7)")
    fig.tight_layout()
    return fig


FIG9_NOTE_WIDTH = 122
"""Characters per line of the notes under Fig. 9 (wrapped)."""


def fig9_convergence(
    episodes: pd.DataFrame,
    *,
    title: str = "",
    window: int | None = None,
    evaluated: dict | None = None,
    warm_start: str | None = None,
    action_std: float | None = None,
):
    """Paper Fig. 9: completion time (green) and reward (red) per training episode, smoothed.

    ``episodes`` is a ``policy_episodes`` table: PPO's training roll-outs, whose actions are *sampled*
    from the policy's Gaussian (``action_std``: its initial standard deviation, when known), while
    ``evaluate`` flies the mean action. The figure says so, and the text under it gives the success
    rate of the last :func:`fig9_tail` roll-outs (not of one episode) with its count.

    The moving average spans ``window`` episodes (default: 2 % of the run, at least 1). With a
    ``training_seed`` column of several seeds (the logs of ``policy/<run>`` and its replicates
    ``<run>-seed<s>``) each curve is the mean over the seeds of their moving averages (over the
    episodes all of them ran) and the band around it is ± 1 standard deviation over the seeds (the
    spread between trainings, not an interval of the mean).

    ``evaluated`` (the run's row of ``eval/summary.parquet`` as a mapping, with ``truth``: the
    evaluation's truth label) adds the deterministic policy's result: a dashed line at its mean
    completion time with failures counted as T_max (``flight_time_capped_s``, the quantity a failed
    training episode logs) and its success rate in the text. ``warm_start`` is a sentence on what
    happened before episode 0 (a log of the PPO phase after an imitation warm start).
    """
    if len(episodes) == 0:
        raise UserError("episode log is empty")
    if "training_seed" not in episodes:
        episodes = episodes.assign(training_seed=0)
    runs = [g.reset_index(drop=True) for _, g in episodes.groupby("training_seed", sort=True)]
    length = min(len(g) for g in runs)
    window = window or max(1, length // 50)
    ep = runs[0].episode.to_numpy()[:length]

    def smooth(column: str) -> np.ndarray:  # [seed, episode]
        return np.stack([g[column].rolling(window, min_periods=1).mean().to_numpy()[:length] for g in runs])

    notes = [
        part
        for line in fig9_notes(runs, length, evaluated, warm_start)
        for part in textwrap.wrap(line, FIG9_NOTE_WIDTH, subsequent_indent="    ")
    ]
    n_legend = 2 + (evaluated is not None)
    below = (n_legend + len(notes)) * 0.15 + 0.15  # legend and notes under the axes [in]
    fig, ax1 = plt.subplots(figsize=(7.2, 4.0 + below))
    ft, rw = smooth("flight_time_s"), smooth("reward")
    many = len(runs) > 1
    sampled = "sampled actions" + (f", initial std {action_std:.2g}" if action_std is not None else "")
    if many:
        spread = ft.std(axis=0, ddof=1)
        ax1.fill_between(ep, ft.mean(0) - spread, ft.mean(0) + spread, color="tab:green", alpha=0.25, lw=0)
    else:
        ax1.plot(ep, runs[0].flight_time_s, color="tab:green", alpha=0.15, lw=0.5)
    label = f"training roll-outs ({sampled}): completion time, {window}-episode mean" + (
        f", mean ± 1 sd over {len(runs)} seeds" if many else ""
    )
    ax1.plot(ep, ft.mean(0), color="tab:green", label=label)
    handles = ax1.get_lines()[-1:]
    if evaluated is not None:
        t = float(evaluated["flight_time_capped_s"])
        text = (
            f"evaluate (deterministic actions): mean completion time {t:.0f} s, {int(evaluated['n'])} layouts"
        )
        handles.append(ax1.axhline(t, color="darkgreen", ls="--", lw=1.2, label=text))
    ax1.set_xlabel("training episode (PPO)")
    ax1.set_ylabel("completion time [s]", color="tab:green")
    ax2 = ax1.twinx()
    if many:
        spread = rw.std(axis=0, ddof=1)
        ax2.fill_between(ep, rw.mean(0) - spread, rw.mean(0) + spread, color="tab:red", alpha=0.15, lw=0)
    (reward,) = ax2.plot(ep, rw.mean(0), color="tab:red", label="training roll-outs: reward (paper terms)")
    ax2.set_ylabel("episode reward (R1 + R2 + R3)", color="tab:red")
    ax1.set_title(title or "PPO convergence (paper Fig. 9)")
    ax1.grid(alpha=0.3)
    height = fig.get_figheight()
    y_notes = 0.1 / height
    fig.text(0.01, y_notes, "\n".join(notes), fontsize=7, va="bottom", linespacing=1.5)
    fig.legend(
        handles=[*handles, reward],
        loc="lower left",
        bbox_to_anchor=(0.0, y_notes + len(notes) * 0.15 / height),
        fontsize=7,
        frameon=False,
    )
    fig.tight_layout(rect=(0, below / height, 1, 1))
    return fig


def fig9_tail(length: int) -> int:
    """How many last training episodes Fig. 9's success rate reads: 5 % of the run, at least 20 (or all)."""
    return min(length, max(20, length // 20))


def fig9_notes(runs: list[pd.DataFrame], length: int, evaluated=None, warm_start=None) -> list[str]:
    """The lines under Fig. 9: the training roll-outs' success over their tail, the warm start, the
    deterministic evaluation (each when known)."""
    tail = fig9_tail(length)
    wins = [int(g.success.iloc[length - tail : length].astype(bool).sum()) for g in runs]
    if len(runs) == 1:
        rate = f"{wins[0] / tail:.0%} ({wins[0]}/{tail})"
    else:
        rate = f"{np.mean(wins) / tail:.0%}, mean over {len(runs)} seeds ({', '.join(f'{w}/{tail}' for w in wins)})"
    lines = [f"training roll-outs (sampled actions), last {tail} of {length} episodes: success {rate}"]
    if warm_start:
        lines.append(warm_start)
    if evaluated is not None:
        n, rate = int(evaluated["n"]), float(evaluated["success_rate"])
        ci = ""
        if {"success_rate_low", "success_rate_high"} <= set(evaluated):
            ci = f", 95 % CI {evaluated['success_rate_low']:.0%}-{evaluated['success_rate_high']:.0%}"
        logged = [int(g.training_seed.iloc[0]) for g in runs]
        flown = [int(v) for v in str(evaluated.get("training_seeds", "")).split(",") if v.strip()]
        if flown and flown != logged:  # not the trainings drawn: say which ones
            over = f", training seed{'s' if len(flown) > 1 else ''} {', '.join(map(str, flown))}"
        else:
            seeds = int(evaluated.get("n_seeds", 1) or 1)
            over = f" x {seeds} training seeds" if seeds > 1 else ""
        truth = f"; {evaluated['truth']}" if evaluated.get("truth") else ""
        t_max = f"{float(evaluated['t_max_s']):g} s" if "t_max_s" in evaluated else "T_max"
        lines.append(
            f"evaluate (deterministic actions, {n} layouts{over}{truth}): success {rate:.0%}{ci}; "
            f"mean completion time {float(evaluated['flight_time_capped_s']):.0f} s (failures as {t_max})"
        )
    return lines


def save_figure(fig, stem) -> list:
    """Write ``stem.png`` and ``stem.svg`` atomically, without timestamps; returns both paths."""
    from pathlib import Path

    from ckmtool.artifacts import atomic_write_bytes

    stem = Path(stem)
    paths = []
    for ext in ("png", "svg"):
        path = stem.with_suffix(f".{ext}")
        meta = {"Date": None} if ext == "svg" else {"Software": None}
        with matplotlib.rc_context({"svg.hashsalt": SVG_HASH_SALT}):
            atomic_write_bytes(
                path, lambda tmp, ext=ext, meta=meta: fig.savefig(tmp, format=ext, dpi=130, metadata=meta)
            )
        paths.append(path)
    plt.close(fig)
    return paths
