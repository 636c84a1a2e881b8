"""Mission figures (paper Figs. 6, "77", 8, 10, flight time vs CEP) from tiny hand-made tables."""

from __future__ import annotations

import warnings

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from ckmtool import plotting_mission as pm
from ckmtool.plotting import save_figure
from ckmtool.scene import Scene

POLICIES = [
    "ckm-cep0",
    "ckm-cep1",
    "ckm-cep5",
    "ckm-cep10",
    "pec-cep5",
    "los-cep5",
    "os-cep5",
    "oracle-cep0",
    "pec-damaged",
    "os-damaged",
]
N_SLOTS = 10
PAYLOAD_BITS = 15 * 26e6


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture
def scene() -> Scene:
    return Scene(
        buildings=[[100, 100, 160, 150, 80.0], [400, 300, 450, 380, 200.0], [700, 650, 760, 700, 40.0]],
        plants=[[200, 600, 230, 640, 15.0]],
        size_m=(1000.0, 1000.0, 750.0),
        seed=3,
    )


def _flight_time(policy: str, layout: int, i: int) -> tuple[float, bool]:
    """Layout 0 is the shorter flight, except: ckm-cep5 (layout 1 shorter), los-cep5 (layout 0 is
    a short failure), ckm-cep10 (both failed)."""
    if policy == "ckm-cep5":
        return (70.0, True) if layout == 0 else (45.0, True)
    if policy == "los-cep5":
        return (30.0, False) if layout == 0 else (90.0, True)
    if policy == "ckm-cep10":
        return 160.0, False
    return 40.0 + i + 20.0 * layout, True


@pytest.fixture
def episodes() -> pd.DataFrame:
    rows = []
    for i, p in enumerate(POLICIES):
        k = p.split("-")[0]
        cep = 5.0 if p.endswith("damaged") else float(p.split("cep")[1])
        for layout in (0, 1):
            ft, ok = _flight_time(p, layout, i)
            rows.append(
                dict(
                    policy=p,
                    knowledge=k,
                    cep_m=cep,
                    layout_seed=layout,
                    flight_time_s=ft,
                    success=ok,
                    served=15 if ok else 12,
                    energy_j=1e4 + ft,
                    transmitter_energy_j=2e4 + ft,
                    failed_attempts=0,
                    boundary_hits=0,
                    reward=1.0,
                )
            )
    return pd.DataFrame(rows)


@pytest.fixture
def traj() -> pd.DataFrame:
    rows = []
    s = np.linspace(0.0, 1.0, N_SLOTS)
    for i, p in enumerate(POLICIES):
        for layout in (0, 1):
            reach = 300.0 + 40.0 * i + 100.0 * layout
            x = reach * np.sin(np.pi * s)
            y = 0.6 * reach * np.sin(np.pi * s) ** 2
            z = 250.0 + 300.0 * np.sin(np.pi * s)
            power = np.where(s < 0.7, 0.4, 0.0)
            payload = PAYLOAD_BITS * np.clip(1.0 - s / 0.7, 0.0, 1.0)
            for j in range(N_SLOTS):
                rows.append(
                    dict(
                        policy=p,
                        layout_seed=layout,
                        t_s=2.0 * (j + 1),
                        x_m=x[j],
                        y_m=y[j],
                        z_m=z[j],
                        transmit_power_w=power[j],
                        transmitter_power_w=0.4,
                        payload_left_bits=payload[j],
                        served=int(15 * min(1.0, s[j] / 0.7)),
                    )
                )
    return pd.DataFrame(rows)


@pytest.fixture
def users() -> pd.DataFrame:
    rng = np.random.default_rng(0)
    return pd.DataFrame(
        [
            dict(layout_seed=layout, gu_id=g, gu_x_m=x, gu_y_m=y, gu_z_m=z)
            for layout in (0, 1)
            for g, (x, y, z) in enumerate(rng.uniform([0, 0, 0], [1000, 1000, 250], (15, 3)))
        ]
    )


@pytest.fixture
def summary() -> pd.DataFrame:
    from ckmtool.schemas import SUMMARY_KEYS

    rows = []
    for i, p in enumerate(POLICIES):
        k = p.split("-")[0]
        cep = 5.0 if p.endswith("damaged") else float(p.split("cep")[1])
        row = dict(policy=p, knowledge=k, cep_m=cep, n=2)
        for key in SUMMARY_KEYS:
            if key == "n" or key.endswith(("_low", "_high")):
                continue
            m = 0.5 if key == "success_rate" else 50.0 + i
            if p == "ckm-cep10" and key == "flight_time_success_s":
                m = np.nan  # no success: no mean
            row.update({key: m, f"{key}_low": m * 0.9, f"{key}_high": m * 1.1})
        rows.append(row)
    return pd.DataFrame(rows)


def _labelled_lines(ax) -> list[str]:
    return [ln.get_label() for ln in ax.get_lines() if not ln.get_label().startswith("_")]


# ------------------------------------------------------------------------------------------ picking
def test_pick_shortest_vs_median(episodes):
    assert pm.pick_episode(episodes, "ckm-cep5", "shortest").layout_seed == 1
    assert pm.pick_episode(episodes, "ckm-cep5", "median").layout_seed == 0
    assert pm.pick_episode(episodes, "pec-cep5", "shortest").layout_seed == 0
    assert pm.pick_episode(episodes, "pec-cep5", "median").layout_seed == 1
    # the short failure is skipped: only successes count while there are any
    for pick in pm.PICKS:
        row = pm.pick_episode(episodes, "los-cep5", pick)
        assert row.layout_seed == 1 and row.pool == "successes"
    assert pm.pick_episode(episodes, "ckm-cep10").pool == "all episodes"
    assert pm.pick_episode(episodes, "pec-cep5", "median", layouts=[0]).layout_seed == 0
    with pytest.raises(ValueError, match="pick"):
        pm.pick_episode(episodes, "pec-cep5", "longest")
    with pytest.raises(ValueError, match="no evaluated episode"):
        pm.pick_episode(episodes, "nope-cep5")


# ------------------------------------------------------------------------------------------ trajectories
def test_trajectories_figure_fig6(traj, episodes, scene, users):
    fig6 = ["ckm-cep0", "ckm-cep1", "ckm-cep5", "ckm-cep10"]
    fig = pm.trajectories_figure(traj, scene, fig6, pick="shortest", episodes=episodes, users=users)
    assert isinstance(fig, plt.Figure)
    ax3, top, cbar = fig.axes  # 3-D view, top view, building-height colour bar
    assert ax3.name == "3d" and top.name == "rectilinear"
    assert cbar.get_ylabel() == "building height [m]"
    assert len(_labelled_lines(ax3)) == 4 and len(_labelled_lines(top)) == 4
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "ckm-cep5, layout 1, 45 s" in labels
    assert "ckm-cep10, layout 0, 160 s (failed)" in labels
    assert "home (start)" in labels
    assert {t for t in labels if t.startswith("GUs")} == {"GUs (true), layout 0", "GUs (true), layout 1"}
    assert "x [m]" == top.get_xlabel() and "altitude z [m]" == ax3.get_zlabel()
    assert "shortest" in fig._suptitle.get_text()
    # each path starts at home (prepended) and has every recorded slot
    line = next(ln for ln in top.get_lines() if ln.get_label().startswith("ckm-cep5"))
    assert len(line.get_xdata()) == N_SLOTS + 1 and line.get_xdata()[0] == 0.0
    assert len(top.collections) >= 2  # buildings and plants drawn

    fig = pm.trajectories_figure(traj, scene, fig6, pick="median", episodes=episodes)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "ckm-cep5, layout 0, 70 s" in labels
    assert not any(t.startswith("GUs") for t in labels)  # no users table: none drawn


def test_trajectories_figure_without_scene_and_given_layouts(traj, episodes):
    fig = pm.trajectories_figure(
        traj, None, ["pec-damaged", "os-damaged"], layout_seeds={"pec-damaged": 1, "os-damaged": 0}
    )
    assert len(fig.axes) == 2  # no buildings, no colour bar
    labels = _labelled_lines(fig.axes[1])
    assert labels == ["pec-damaged, layout 1", "os-damaged, layout 0"]
    with pytest.raises(ValueError, match="no policy"):
        pm.trajectories_figure(traj, None, ["xyz-cep5"], episodes=episodes)
    with pytest.raises(ValueError, match="episodes"):
        pm.trajectories_figure(traj, None, ["pec-cep5"])


# ------------------------------------------------------------------------------------------ power / payload
def test_power_payload_figure(traj):
    fig = pm.power_payload_figure(traj, ["os-cep5", "pec-cep5"], 1)
    assert len(fig.axes) == 4  # one panel per policy, each with a payload twin axis
    main = [ax for ax in fig.axes if ax.get_ylabel().startswith("transmit power")]
    twins = [ax for ax in fig.axes if ax.get_ylabel().startswith("remaining GU payload")]
    assert len(main) == 2 and len(twins) == 2
    # the links' summed power and the transmitter's (the paper's reading), and the payload
    assert [len(ax.get_lines()) for ax in main] == [2, 2] and all(len(ax.get_lines()) == 1 for ax in twins)
    np.testing.assert_allclose(main[0].get_lines()[1].get_ydata(), 0.4)
    assert main[0].get_xlabel() == "time [s]" and "os-cep5" in main[0].get_title()
    assert np.isclose(twins[0].get_lines()[0].get_ydata().max(), PAYLOAD_BITS / 1e6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = pm.power_payload_figure(traj, ["pec-cep5"], 0, power_unit="dBm")
    y = fig.axes[0].get_lines()[0].get_ydata()
    assert np.isclose(np.nanmax(y), 10 * np.log10(400.0)) and np.isnan(y[-1])  # 0 W left blank
    with pytest.raises(ValueError, match="no recorded trajectory"):
        pm.power_payload_figure(traj, ["pec-cep5"], 7)


# ------------------------------------------------------------------------------------------ flight time vs CEP
def test_flight_time_vs_cep_figure(summary):
    fig = pm.flight_time_vs_cep_figure(summary)
    assert len(fig.axes) == 3
    assert [ax.get_ylabel() for ax in fig.axes] == ["mean flight time [s]"] * 2 + ["success rate [%]"]
    assert "160 s" in fig.axes[1].get_title()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert len(labels) == 7  # ckm, pec, los, os, oracle + the two damaged runs by name
    assert "pec-damaged" in labels and pm.KNOWLEDGE_STYLE["ckm"]["label"] in labels
    ckm = next(ln for ln in fig.axes[2].get_lines() if len(ln.get_xdata()) == 4)  # CKM-PPO: a line
    assert np.allclose(ckm.get_ydata(), 50.0)  # 0.5 shown in percent
    assert np.allclose(np.round(ckm.get_xdata()), [0, 1, 5, 10])


def test_save_figure_writes_png_and_svg(tmp_path, traj, episodes, scene):
    fig = pm.trajectories_figure(traj, scene, ["pec-cep5", "ckm-cep5", "los-cep5"], episodes=episodes)
    paths = save_figure(fig, tmp_path / "fig77")
    assert [p.suffix for p in paths] == [".png", ".svg"]
    assert all(p.stat().st_size > 1000 for p in paths)


# ------------------------------------------------------------------------------------------ stage
def _write_artifacts(out, traj, episodes, summary, scene, users=None):
    from ckmtool.artifacts import provenance, write_table
    from ckmtool.scene import write_scene

    meta = provenance(stage="test", schema="x", params={}, seed=0)
    world = ["damaged" if name.endswith("-damaged") else "original" for name in episodes.policy]
    write_table(
        episodes.assign(
            world=world,
            truth="world",
            lower_bound_s=0.7 * episodes.flight_time_s,
            tour_bound_s=0.75 * episodes.flight_time_s,
            training_seed=0,
        ),
        out / "eval" / "episodes.parquet",
        schema="eval_episodes",
        meta=meta,
    )
    write_table(traj, out / "eval" / "trajectories.parquet", schema="eval_trajectories", meta=meta)
    if summary is not None:
        from ckmtool.schemas import SUMMARY_SEED_METRICS, SUMMARY_TAIL

        one_seed = {f"{m}_seed{side}": summary[m] for m in SUMMARY_SEED_METRICS for side in ("_low", "_high")}
        tails = dict.fromkeys(SUMMARY_TAIL, 1.4)
        summary = summary.assign(n_seeds=1, training_seeds="0", teacher="", **tails, **one_seed)
        write_table(summary, out / "eval" / "summary.parquet", schema="eval_summary", meta=meta)
    write_scene(scene, out / "data" / "scene.parquet", meta=meta)
    if users is not None:  # one copy of the layouts' users per policy, as evaluate writes them
        per_policy = pd.concat([users.assign(policy=p) for p in episodes.policy.unique()], ignore_index=True)
        write_table(per_policy, out / "eval" / "users.parquet", schema="eval_users", meta=meta)


def test_figures_stage_draws_mission_figures(tmp_path, traj, episodes, summary, scene, users):
    from ckmtool.pipeline import figures

    _write_artifacts(tmp_path, traj, episodes, summary, scene, users)
    written = figures.run(tmp_path)
    stems = {p.stem for p in written}
    assert stems == {
        "fig6_ckm_trajectories_shortest",
        "fig6_ckm_trajectories_median",
        "fig77_pec_ckm_los",
        "fig8_damaged_pec_os",
        "fig10_power_payload",
        "flight_time_vs_cep",
    }
    assert all(p.exists() and p.stat().st_size > 0 for p in written)


def test_figures_stage_skips_missing_policies(tmp_path, traj, episodes, scene):
    from ckmtool.pipeline import figures

    keep = ["os-cep5"]  # no CKM, PEC, LoS or damaged runs and no summary: only Fig. 10 (one panel)
    _write_artifacts(
        tmp_path, traj[traj.policy.isin(keep)], episodes[episodes.policy.isin(keep)], None, scene
    )
    stems = {p.stem for p in figures.run(tmp_path) if p.suffix == ".png"}
    assert stems == {"fig10_power_payload"}


def test_flight_time_vs_cep_with_one_cep_is_categorical(summary):
    one = summary[summary.policy.isin(["oracle-cep0", "ckm-cep0"])]
    one = pd.concat([one, one[one.policy == "oracle-cep0"].assign(policy="greedy")], ignore_index=True)
    assert set(one.cep_m) == {0.0}
    fig = pm.flight_time_vs_cep_figure(one)
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        assert 2.5 < hi - lo < 4.0  # one unit per policy, not +-0.01 m around CEP 0
        ticks = [t.get_text() for t in ax.get_xticklabels()]
        assert sorted(ticks) == ["ckm-cep0", "greedy", "oracle-cep0"]
        assert np.allclose(ax.get_xticks(), [0, 1, 2])
        assert "only one CEP evaluated: 0 m" in ax.get_xlabel()
        xs = sorted(float(x) for ln in ax.get_lines() for x in ln.get_xdata() if ln.get_linestyle() == "None")
        assert np.allclose(sorted(set(xs)), [0, 1, 2])  # every point on its policy's tick
    # each policy's point sits above its own name
    ax = fig.axes[2]
    at = dict(zip([t.get_text() for t in ax.get_xticklabels()], ax.get_xticks(), strict=True))
    for policy, rate in zip(one.policy, one.success_rate, strict=True):
        hits = [ln for ln in ax.get_lines() if list(ln.get_xdata()) == [at[policy]]]
        assert any(np.isclose(ln.get_ydata()[0], 100 * rate) for ln in hits), policy


# ------------------------------------------------------------------------------------------ Fig. 9
def _training_log(success, flight_time_s=None, seed=None) -> pd.DataFrame:
    success = np.asarray(success, bool)
    n = len(success)
    times = np.where(success, 50.0, 160.0) if flight_time_s is None else np.asarray(flight_time_s, float)
    log = pd.DataFrame(
        {
            "episode": np.arange(n),
            "timesteps": 160 * (np.arange(n) + 1),
            "flight_time_s": times,
            "reward": np.linspace(1.0, 2.0, n),
            "success": success,
            "served": 15,
            "energy_j": 12.0,
            "failed_attempts": 0,
            "boundary_hits": 0,
        }
    )
    return log if seed is None else log.assign(training_seed=seed)


def _fig_text(fig) -> str:
    return "\n".join(t.get_text() for t in fig.texts).replace("\n    ", " ")


def test_fig9_success_is_the_training_rollouts_tail_not_one_episode():
    from ckmtool.plotting import fig9_convergence, fig9_tail

    # 100 sampled roll-outs: the last 20 hold 5 successes, the very last one failed
    success = np.zeros(100, bool)
    success[[80, 85, 90, 95, 98]] = True
    fig = fig9_convergence(_training_log(success), action_std=1.0)
    assert fig9_tail(100) == 20 and fig9_tail(40) == 20 and fig9_tail(10) == 10 and fig9_tail(4000) == 200
    text = _fig_text(fig)
    assert "training roll-outs (sampled actions), last 20 of 100 episodes: success 25% (5/20)" in text
    assert "evaluate" not in text  # nothing claimed about the deterministic policy without its evaluation
    ax = fig.axes[0]
    curve = next(ln for ln in ax.get_lines() if ln.get_label().startswith("training roll-outs"))
    assert "sampled actions, initial std 1" in curve.get_label() and "2-episode mean" in curve.get_label()
    times = np.where(success, 50.0, 160.0)
    assert np.allclose(curve.get_ydata(), pd.Series(times).rolling(2, min_periods=1).mean())
    assert ax.get_xlabel() == "training episode (PPO)"
    # several seeds: each seed's own tail, and their mean
    other = success.copy()
    other[60:] = True  # 20/20
    fig = fig9_convergence(pd.concat([_training_log(success, seed=0), _training_log(other, seed=1)]))
    assert "success 62%, mean over 2 seeds (5/20, 20/20)" in _fig_text(fig)


def test_fig9_evaluate_line_is_the_deterministic_result():
    from ckmtool.plotting import fig9_convergence

    evaluated = dict(
        n=20,
        success_rate=0.75,
        success_rate_low=0.53,
        success_rate_high=0.89,
        flight_time_capped_s=87.3,
        n_seeds=1,
        training_seeds="0",
        truth="truth: world model",
        t_max_s=160.0,
    )
    fig = fig9_convergence(
        _training_log(np.zeros(40, bool)),
        evaluated=evaluated,
        warm_start="episode 0 starts from a warm start",
    )
    text = _fig_text(fig)
    assert "last 20 of 40 episodes: success 0% (0/20)" in text
    assert (
        "evaluate (deterministic actions, 20 layouts; truth: world model): success 75%, 95 % CI 53%-89%"
        in text
    )
    assert "mean completion time 87 s (failures as 160 s)" in text
    assert "episode 0 starts from a warm start" in text
    (line,) = [ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("evaluate")]
    assert np.allclose(line.get_ydata(), 87.3) and "deterministic actions" in line.get_label()
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[0].startswith("training roll-outs (sampled actions") and legend[1] == line.get_label()
    # an evaluation of other trainings than the logs drawn says which ones it flew
    fig = fig9_convergence(
        pd.concat([_training_log(np.zeros(40, bool), seed=s) for s in (0, 1)]),
        evaluated={**evaluated, "training_seeds": "0"},
    )
    assert "evaluate (deterministic actions, 20 layouts, training seed 0;" in _fig_text(fig)


def test_warm_start_note_reads_the_kept_actor():
    from ckmtool.pipeline.figures import warm_start_note

    report = [  # dagger_select best: round 1's flights score the round-0 actor, the one kept
        dict(round=0, flown_by="greedy", missions=40, success=1.0, epochs=20, kept=True),
        dict(round=1, flown_by="actor", missions=40, success=0.85, epochs=20, kept=False),
        dict(round=2, flown_by="actor", missions=40, success=0.75, epochs=0, kept=False),
    ]
    note = warm_start_note(report)
    assert "behaviour cloning of greedy + 1 DAgger round" in note
    assert "the kept actor's own deterministic flights: success 85% of 40 training layouts" in note
    last = [dict(r, kept=False) for r in report[:2]]
    last[1]["kept"] = True  # select last: no flights of the kept actor
    assert "flights" not in warm_start_note(last)
    assert warm_start_note([]) is None


def test_figures_stage_fig9_shows_the_evaluation_of_its_run(
    tmp_path, traj, episodes, summary, scene, monkeypatch
):
    import json

    from ckmtool import plotting
    from ckmtool.artifacts import provenance, write_table
    from ckmtool.pipeline import figures

    _write_artifacts(tmp_path, traj, episodes, summary, scene)
    folder = tmp_path / "policy" / "oracle-cep0"
    meta = provenance(stage="test", schema="policy_episodes", params={}, seed=0)
    write_table(
        _training_log(np.zeros(40, bool)), folder / "episodes.parquet", schema="policy_episodes", meta=meta
    )
    info = {"profile": "small", "architecture": {"log_std_init": 0.0}, "imitation": []}
    (folder / "policy.json").write_text(json.dumps(info))
    drawn = {}
    save = plotting.save_figure
    monkeypatch.setattr(
        plotting, "save_figure", lambda fig, stem: drawn.setdefault(stem.name, fig) and save(fig, stem)
    )
    figures.run(tmp_path)
    fig = drawn["fig9_convergence_oracle-cep0"]
    row = summary.set_index("policy").loc["oracle-cep0"]
    (line,) = [ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("evaluate")]
    assert np.allclose(line.get_ydata(), row.flight_time_capped_s)
    text = _fig_text(fig)
    assert (
        f"success {row.success_rate:.0%}, 95 % CI {row.success_rate_low:.0%}-{row.success_rate_high:.0%}"
        in text
    )
    assert "initial std 1" in fig.legends[0].get_texts()[0].get_text()
    assert "warm start" not in text


def test_trajectories_figure_draws_polygon_footprints(traj, episodes):
    """A polygon scene is drawn by its footprints: the top view's patches are the polygons
    themselves and the 3-D wireframe has 3 edges per vertex (ground ring, roof ring, verticals)."""
    from ckmtool.scene import Scene

    ell = [[100, 100], [140, 100], [140, 120], [120, 120], [120, 140], [100, 140]]
    tri = [[300, 300], [360, 310], [320, 350]]
    scene = Scene(
        buildings=[{"footprint_m": ell, "height_m": 40}, {"footprint_m": tri, "height_m": 25}],
        size_m=(1000, 1000, 750),
    )
    fig = pm.trajectories_figure(traj, scene, ["ckm-cep5"], episodes=episodes)
    ax3, top, _ = fig.axes
    patches = next(c for c in top.collections if len(c.get_paths()) == 2)
    ring = patches.get_paths()[0].vertices
    np.testing.assert_allclose(ring[: len(ell)], ell)  # the L itself, not its bounding box
    edges = [c for c in ax3.collections if len(getattr(c, "_segments3d", [])) == 3 * (6 + 3)]
    assert len(edges) == 1
    np.testing.assert_allclose(sorted(set(np.asarray(edges[0]._segments3d)[:, :, 2].ravel())), [0, 25, 40])
