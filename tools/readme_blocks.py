"""Regenerate the result blocks of README.md and docs/*.md from artifacts (never hand-typed).

Each block sits between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` in exactly one of
README.md and the pages of docs/ (most live in docs/results.md, docs/validation.md,
docs/benchmarks.md and docs/reliability.md), and records the command that produced its artifacts.
The script finds the file that holds the block and rewrites that block's body there; a block that no
file holds, or that more than one holds, is an error. Usage::

    python tools/readme_blocks.py BLOCK ARTIFACTS_DIR --command "make demo" [--name NAME]

``--name`` is the block's name in the file (default: the block kind ``BLOCK``), e.g.
``python tools/readme_blocks.py ckm-sweep artifacts --name ckm-default --command "..."``.

Blocks: ``ckm-sweep`` (eval-ckm's RMSE / decision-accuracy table), ``eval-summary`` (evaluate's
summary.md; ``--eval FOLDER`` for another evaluation folder), ``ckm-update`` (incremental update
metrics, and the map trained from scratch on the new city), ``ckm-seeds`` (RMSE over training seeds),
``validate-world`` (validate-world's summary.md), ``greedy-feedback`` (the JSON lines of
``benchmarks/greedy_feedback.py`` on stdin), ``bench`` (JSON lines on stdin), ``ab`` (the JSON lines of
``tools/ab_bench.py`` on stdin), ``reliability`` (the bad-input and fault cases of
``tests/test_reliability*.py``; no artifacts).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def ckm_sweep_block(art: Path) -> str:
    from ckmtool.artifacts import read_meta, read_table
    from ckmtool.layout import ArtifactLayout
    from ckmtool.pipeline.eval_ckm import REFERENCE_NOTE, format_table

    path = ArtifactLayout(art).cep_sweep
    sweep, _ = read_table(path, schema="cep_sweep")
    meta = read_meta(path)
    base = meta["params"]["base"]
    lines = [
        f"RMSE of the predicted gain [dB] on test users ({sweep.n.iloc[0]} links, "
        f"{sweep.convention.iloc[0]} CEP convention, seed {base['seed']}, ckmtool {meta['ckmtool_version']}, "
        f"commit {str(meta['git_commit'])[:8]}):",
        "",
        format_table(sweep, "rmse_db"),
        "",
        "Share of correct threshold decisions (P_max + gain >= P_min):",
        "",
        format_table(sweep, "decision_accuracy"),
    ]
    if sweep.reference.any():
        lines += ["", REFERENCE_NOTE]
    return "\n".join(lines)


def ckm_labels_block(art: Path) -> str:
    """Every method of ``eval-ckm`` on the test links that Sionna RT labelled too
    (``ckm_eval/cep_sweep_sionna.parquet``): RMSE against the embedded world's labels and against
    Sionna's, and the LoS share of those links in the whole data set and among the test links."""
    from ckmtool.artifacts import read_meta, read_table
    from ckmtool.layout import ArtifactLayout

    layout = ArtifactLayout(art)
    sweep, _ = read_table(layout.cep_sweep_sionna, schema="cep_sweep_sionna")
    meta = read_meta(layout.cep_sweep_sionna)
    data, _ = read_table(layout.pathloss(), schema="pathloss")
    ceps = sorted(sweep.cep_m.unique())
    refs = set(sweep.method[sweep.reference])
    order = [m for m in sweep.method.unique() if m not in refs] + [
        m for m in sweep.method.unique() if m in refs
    ]
    rmse = sweep.set_index(["method", "labels", "cep_m"]).rmse_db
    n = int(sweep.n.iloc[0])
    lines = [
        f"RMSE [dB] on {n} test links of {meta['params']['eval_ckm']['sionna_positions']} UAV positions, "
        f"each cell *embedded labels / Sionna RT labels* (commit {str(meta['git_commit'])[:8]}); the data "
        f"set's links are {100 * data.los.mean():.1f} % LoS in the world model:",
        "",
        "| method | " + " | ".join(f"CEP {c:g} m" for c in ceps) + " |",
        "|---|" + "---:|" * len(ceps),
    ]
    for m in order:
        label = f"{m} *(reference)*" if m in refs else m
        cells = [f"{rmse[(m, 'embedded', c)]:.2f} / {rmse[(m, 'sionna', c)]:.2f}" for c in ceps]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ab_table(rows: list[dict]) -> str:
    """Markdown table of ``tools/ab_bench.py``'s ratios (the case, both means, new / old)."""
    out = ["| benchmark | case | old | new | new / old |", "|---|---|---:|---:|---:|"]
    for r in rows:
        name, case = _label(r["case"])
        big = r["old_mean"] > 1e5

        def fmt(v, big=big):
            return f"{v / 1e6:.2f} M" if big else f"{v:.0f}"

        case = f"{case}: {r['field'].replace('_', ' ')}"
        out.append(f"| {name} | {case} | {fmt(r['old_mean'])} | {fmt(r['new_mean'])} | {r['ratio']:.2f}× |")
    return "\n".join(out)


def _label(r: dict) -> tuple[str, str]:
    """``(benchmark, case)`` of a world-model or env-step row, as the bench table names them."""
    b = r.get("benchmark") or r.get("bench")
    if b == "world_model":
        case = f"{r.get('world', 'default')} world, {r['users']}, {r['n_pairs']:.0e} pairs, {r['workers']} worker(s)"
        return "world model", case
    if b == "ray_features":
        return (
            "map ray features",
            f"{r['scene']} ({r['buildings']} buildings), users {r['users']}, {r['links']} links"
            + (f", {r['pattern']} pattern" if "pattern" in r else ""),
        )
    if b == "polygon_world":
        return "world model, city size", (
            f"{r['world']} world, {r['kernel']} kernel, {r['city']} ({r['buildings']} buildings"
            + (f", {r['area_km2']:g} km²" if "area_km2" in r else "")  # not in an ab case (a float)
            + f"), {r['users']}, "
            + (f"UAV at {r['uav_m']} m, " if "uav_m" in r else "")
            + f"{r.get('pattern', 'pairs')} pattern, {r['n_pairs']:.0e} pairs"
        )
    if b == "env_step":
        arch = f" ({r['arch']} CKM)" if r.get("arch") else ""
        where = f", {r['scene']}" if r.get("scene", "default") != "default" else ""
        return "env step", f"{r['knowledge']}{arch}{where}, {r['impl']} x {r['n_envs']}"
    return str(b).replace("_", " "), ", ".join(f"{k} {v}" for k, v in r.items() if k != "benchmark")


SPLIT_PARTS = (
    ("world_model", "world model"),
    ("belief_map", "map (belief)"),
    ("env_other", "rest of the env step"),
    ("policy_forward_buffer_callbacks", "policy forward, buffer, callbacks"),
    ("ppo_update", "PPO update"),
    ("setup_and_logging", "set-up, logging"),
)
"""The parts of ``benchmarks/paper_profile.py --split`` in the order the table names them."""


def _ppo_settings(r: dict) -> str:
    """``, 64 envs x 160 steps, batch 256, 5 epochs`` of a paper-profile row that names its settings."""
    if "n_envs" not in r:
        return ""
    return f", {r['n_envs']} envs x {r['n_steps']} steps, batch {r['batch_size']}, {r['n_epochs']} epochs"


def bench_table(rows: list[dict]) -> str:
    """Markdown table of the JSON lines printed by ``make bench``."""
    out = ["| benchmark | case | result |", "|---|---|---:|"]
    layout_costs = []  # certified_gap: the cost of each layout line since the last summary line
    for r in rows:
        b = r.get("benchmark") or r.get("bench")
        if "layout_seed" in r and "bound_cost_s" in r:
            layout_costs.append(r["bound_cost_s"] + r["tour_planner_cost_s"])
        if b == "world_model":
            out.append(f"| world model | {_label(r)[1]} | {r['pairs_per_s'] / 1e6:.2f} M pairs/s |")
        elif b == "world_model_components":
            parts = ", ".join(
                f"{k.removesuffix('_s_per_1e5').replace('_', ' ')} {r[k]:.3f}"
                for k in (
                    "direct_s_per_1e5",
                    "utd_edges_s_per_1e5",
                    "ground_ray_s_per_1e5",
                    "wall_rays_s_per_1e5",
                )
            )
            out.append(
                f"| world model, time split | project world, {r['users']}, 1 worker, "
                f"{r['nlos_fraction']:.0%} NLoS: {parts} (UTD {r['utd_us_per_nlos_link']:.1f} µs per NLoS link) "
                f"| {r['total_s_per_1e5']:.3f} s per 1e5 pairs |"
            )
        elif b == "world_model_call":
            out.append(
                f"| world model, one call | project world, {r['users']}, 1 UAV x {r['users_per_call']} users, "
                f"1 worker | {r['us_per_call']:.0f} µs/call |"
            )
        elif b == "cli_startup":
            out.append(f"| CLI start-up | `{r['command']}` (median of {r['runs']}) | {r['median_s']:.2f} s |")
        elif b == "predict_gain_db":
            arch = f"{r['arch']}, " if r.get("arch") else ""
            out.append(
                f"| CKM predict_gain_db | {arch}batch {r['rows']} | {r['rows_per_s'] / 1e3:.1f} k rows/s |"
            )
        elif b == "gain_interval":
            arch = f"{r['arch']}, " if r.get("arch") else ""
            out.append(
                f"| CKM gain_interval | {arch}{r['users']} users x K={r['k']} | {r['ms_per_call']:.1f} ms/call |"
            )
        elif b == "paper_profile" and "skipped" not in r:
            ppo = _ppo_settings(r)
            out.append(
                f"| paper profile, train-policy | {r['knowledge']} x {r['runs']} run(s){ppo} | "
                f"{r['train_s_per_episode']:.3f} s/episode: {r['train_h_projected']:.2f} h for {r['runs']} x 40 000 episodes |"
            )
            if "ppo_update_ms_per_episode" in r:
                parts = ", ".join(f"{label} {r[f'{key}_ms_per_episode']:.1f}" for key, label in SPLIT_PARTS)
                out.append(f"| paper profile, time split | {r['knowledge']}{ppo} | ms/episode: {parts} |")
            out.append(
                f"| paper profile, evaluate | {r['knowledge']} x {r['runs']} run(s){ppo} | "
                f"{r['eval_s_per_episode']:.3f} s/episode |"
            )
        elif b == "paper_profile_total":
            lanes = [k for k in r if k.startswith("train_policy_h_") and k.endswith("_lanes")]
            wall = "".join(f" ({k.split('_')[3]} lanes: {r[k]:.2f} h)" for k in lanes)
            out.append(
                f"| paper profile, total | train-policy (8 policies){_ppo_settings(r)} + evaluate | "
                f"{r['train_policy_h']:.2f} h{wall} + {r['evaluate_h']:.2f} h |"
            )
        elif b == "train_ckm":
            arch = f"{r['arch']}, " if r.get("arch") else ""
            out.append(
                f"| CKM training | {arch}{r['kind']}, batch {r['batch_size']} | {r['samples_per_s'] / 1e3:.1f} k samples/s |"
            )
        elif b == "env_step":
            out.append(f"| env step | {_label(r)[1]} | {r['env_steps_per_s']:.0f} env-steps/s |")
        elif b == "polygon_world":
            name, case = _label(r)
            out.append(
                f"| {name} | {case}, 1 worker | {r['us_per_pair']:.1f} µs/pair "
                f"({r['pairs_per_s'] / 1e3:.1f} k pairs/s) |"
            )
        elif b == "certified_gap":
            city = f"random city of base.seed {r['city_seed']}, {r['layouts']} layouts"
            for key, label in (
                ("certified_gap", "certified gap: best planner / tour bound"),
                ("tour_planner_over_tour_bound", "tour planner / tour bound"),
                ("planner_over_tour_bound", "planner / tour bound"),
                ("planner_over_lower_bound", "planner / per-user bound"),
            ):
                st = r[key]
                out.append(
                    f"| mission optimum | {city}: {label} (n = {st['n']}) | median {st['median']:.3f} (P90 {st['p90']:.3f}) |"
                )
            import numpy as np  # the benchmark's own percentile rule

            # the 90th percentile of the per-layout cost: the layout lines of this run, printed before
            # its summary line
            p90 = f", P90 {np.percentile(layout_costs, 90):.2f} s" if layout_costs else ""
            layout_costs = []
            out.append(
                f"| mission optimum, cost | {city}: tour bound {r['median_bound_cost_s']:.2f} s + tour planner "
                f"{r['median_tour_planner_cost_s']:.2f} s (medians; the tour planner faster than the planner on "
                f"{r['tour_planner_wins']}, not planned on {r['tour_planner_fallbacks']}) | "
                f"{r['median_total_cost_s']:.2f} s per layout (median{p90}) |"
            )
        elif b == "evaluate":
            out.append(
                f"| evaluate | {r['knowledge']}, batch {r['batch']} | {r['episodes_per_s']:.1f} episodes/s |"
            )
    return "\n".join(out)


def greedy_feedback_table(rows: list[dict]) -> str:
    """Success and flight time of the successes per case x map error (``benchmarks/greedy_feedback.py``)."""
    rows = [r for r in rows if r.get("benchmark") == "greedy_feedback"]
    sigmas = sorted({r["sigma_db"] for r in rows})
    cases: dict[tuple, dict] = {}
    for r in rows:
        key = (r["policy"], r["link_feedback"], r.get("compensation", "none"))
        cases.setdefault(key, {})[r["sigma_db"]] = r
    head = "| policy | link feedback | compensation | " + " | ".join(f"σ = {s:g} dB" for s in sigmas) + " |"
    out = [head, "|---|---|---|" + "---:|" * len(sigmas)]
    for (policy, feedback, comp), by_sigma in cases.items():
        cells = []
        for s in sigmas:
            r = by_sigma.get(s)
            if r is None:
                cells.append("–")
                continue
            t = r["flight_time_success_s"]
            cells.append(
                f"{r['success_rate']:.0%} / {t:.1f} s" if t is not None else f"{r['success_rate']:.0%}"
            )
        out.append(f"| {policy} | {'on' if feedback else 'off'} | {comp} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def reliability_cases(path: Path) -> list[tuple[str, str, str]]:
    """The ``CASES`` rows ``(id, bad input or fault, behaviour)`` of ``tests/test_reliability.py``,
    read with :mod:`ast` (the test module is not imported)."""
    import ast

    tree = ast.parse(Path(path).read_text())
    for node in tree.body:
        targets = [node.target] if isinstance(node, ast.AnnAssign) else getattr(node, "targets", [])
        if any(isinstance(t, ast.Name) and t.id == "CASES" for t in targets):
            return [tuple(row) for row in ast.literal_eval(node.value)]
    raise SystemExit(f"{path} has no CASES list")


def reliability_table(paths: list[Path]) -> str:
    """The Reliability table: one row per case of the ``tests/test_reliability*.py`` modules ``paths``,
    in their order."""
    out = [
        "| # | bad input or fault | behaviour | test case |",
        "|---:|---|---|---|",
    ]
    rows = [row for path in paths for row in reliability_cases(path)]
    for i, (case_id, what, behaviour) in enumerate(rows, start=1):
        out.append(f"| {i} | {what} | {behaviour} | `{case_id}` |")
    return "\n".join(out)


def ckm_seeds_block(art: Path) -> str:
    """RMSE over training seeds and the paired robust - plain difference (``ckm_eval/seeds.parquet``)."""
    from ckmtool.artifacts import read_table
    from ckmtool.layout import ArtifactLayout

    seeds, _ = read_table(ArtifactLayout(art).ckm_seeds, schema="ckm_seeds")
    ceps = sorted(seeds.cep_m.unique())
    methods = list(dict.fromkeys(seeds.method))
    lines = [
        f"RMSE [dB] on the test users, mean over {seeds.n_seeds.max()} training seeds ({seeds.seeds.iloc[0]}) "
        f"of each map, {seeds.n.iloc[0]} links; 95 % intervals over the seeds (Student t) and over the "
        "test users (bootstrap), as `mean [seeds]; [users]`; robust - plain paired by seed and link:",
        "",
        "| CEP [m] | " + " | ".join(methods) + " |",
        "|---:|" + "---:|" * len(methods),
    ]
    t = seeds.set_index(["method", "cep_m"])
    for c in ceps:
        cells = []
        for method in methods:
            r = t.loc[(method, c)]
            sign = "+" if method == "robust-plain" else ""
            cells.append(
                f"{r.rmse_db:{sign}.2f} [{r.seed_low:{sign}.2f}, {r.seed_high:{sign}.2f}]; "
                f"[{r.users_low:{sign}.2f}, {r.users_high:{sign}.2f}]"
            )
        lines.append(f"| {c:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ckm_update_block(art: Path) -> str:
    """The incremental update (``robust-cep5-updated``) before / after, and the map trained from
    scratch on the new city (``robust-cep5-damaged``) when it exists."""
    from ckmtool.layout import CKM_METRICS, ArtifactLayout

    layout = ArtifactLayout(art)
    m = json.loads((layout.ckm("robust-cep5-updated") / CKM_METRICS).read_text())
    scratch_file = layout.ckm("robust-cep5-damaged") / CKM_METRICS
    scratch = json.loads(scratch_file.read_text())["test"] if scratch_file.exists() else {}
    rows = [
        "| test users of | before update | after update | change | map trained from scratch on the new city |",
        "|---|---:|---:|---:|---:|",
    ]
    for scene in ("new_scene", "old_scene"):
        b, a = m[f"{scene}_before"], m[f"{scene}_after"]
        for key in b:
            s = f"{scratch[key]:.2f}" if scene == "new_scene" and key in scratch else "–"
            rows.append(
                f"| {scene.replace('_', ' ')} ({key}) | {b[key]:.2f} | {a[key]:.2f} | {a[key] - b[key]:+.2f} | {s} |"
            )
    replay = m.get("replayed_rows")
    how = f"{replay} old-city training rows replayed" if replay else "no replay (fine-tuning on the new city)"
    return (
        f"RMSE [dB] of the robust CKM before and after the incremental update on the damaged city ({how}):\n\n"
        + "\n".join(rows)
    )


def block_text(text: str, name: str) -> str:
    """The body of block ``name`` (between its BEGIN and END lines) in the Markdown ``text``."""
    m = re.search(rf"<!-- BEGIN {re.escape(name)} -->\n(.*?)<!-- END {re.escape(name)} -->", text, re.S)
    if m is None:
        raise SystemExit(f"no block {name!r} in this text")
    return m.group(1).rstrip()


def replace_block(text: str, name: str, body: str) -> str:
    """``text`` with the body of its one block ``name`` replaced by ``body``."""
    pattern = re.compile(rf"(<!-- BEGIN {re.escape(name)} -->\n).*?(<!-- END {re.escape(name)} -->)", re.S)
    n = len(pattern.findall(text))
    if n != 1:
        raise SystemExit(f"expected one block {name!r}, found {n}")
    return pattern.sub(lambda m: m.group(1) + body.rstrip() + "\n" + m.group(2), text)


def doc_files(root: Path = ROOT) -> list[Path]:
    """The Markdown files that may hold blocks: README.md and docs/*.md."""
    return [p for p in [root / "README.md", *sorted((root / "docs").glob("*.md"))] if p.is_file()]


def block_file(name: str, root: Path = ROOT) -> Path:
    """The one file of :func:`doc_files` that holds block ``name``; an error when none or several do
    (or one holds it twice)."""
    begin = f"<!-- BEGIN {name} -->"
    hits = [(p, p.read_text().count(begin)) for p in doc_files(root)]
    hits = [(p, n) for p, n in hits if n]
    if len(hits) != 1 or hits[0][1] != 1:
        where = ", ".join(f"{p.relative_to(root)} ({n}x)" for p, n in hits) or "none"
        raise SystemExit(f"block {name!r} must be in exactly one of README.md, docs/*.md; found in: {where}")
    return hits[0][0]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("block")
    ap.add_argument("artifacts", nargs="?", type=Path)
    ap.add_argument("--name", help="the block's name in README.md or docs/*.md (default: the block kind)")
    ap.add_argument("--command", required=True, help="the command that produced the artifacts")
    ap.add_argument("--eval", default="eval", help="eval-summary: the evaluation folder (evaluate.folder)")
    args = ap.parse_args()
    from ckmtool.layout import ArtifactLayout

    if args.block == "ckm-sweep":
        body = ckm_sweep_block(args.artifacts)
    elif args.block == "eval-summary":
        text = ArtifactLayout(args.artifacts, evaluation=args.eval).eval_report.read_text()
        body = "\n".join(line.replace("## ", "#### ") for line in text.splitlines()[1:]).strip()
    elif args.block == "ckm-labels":
        body = ckm_labels_block(args.artifacts)
    elif args.block == "ckm-update":
        body = ckm_update_block(args.artifacts)
    elif args.block == "validate-world":
        body = (ArtifactLayout(args.artifacts).validate_world_dir / "summary.md").read_text()
    elif args.block == "ckm-seeds":
        body = ckm_seeds_block(args.artifacts)
    elif args.block == "greedy-feedback":
        rows = [json.loads(line) for line in sys.stdin if line.strip().startswith("{")]
        body = greedy_feedback_table(rows)
    elif args.block == "reliability":
        body = reliability_table(sorted((ROOT / "tests").glob("test_reliability*.py")))
    elif args.block == "bench":
        rows = [json.loads(line) for line in sys.stdin if line.strip().startswith("{")]
        body = bench_table(rows)
    elif args.block == "ab":
        from ab_bench import ratios

        rows = [json.loads(line) for line in sys.stdin if line.strip().startswith("{")]
        body = ab_table(ratios([r for r in rows if r.get("benchmark") != "ab_ratio"]))
    else:
        raise SystemExit(f"unknown block {args.block!r}")
    body = f"Generated by `{args.command}` then `python tools/readme_blocks.py {args.block} ...`.\n\n" + body
    name = args.name or args.block
    path = block_file(name)
    path.write_text(replace_block(path.read_text(), name, body))


if __name__ == "__main__":
    main()
