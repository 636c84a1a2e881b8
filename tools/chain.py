"""The whole chain of one profile (``make demo``, ``make fast``, ``make city``), ``--jobs`` stages at
a time: gen-data, the CKMs (robust, plain, their training-seed replicates, the update and the map of
the damaged city), eval-ckm, every policy of ``train_policy_runs`` with its training-seed replicates,
evaluate and the figures (with ``--truth-ckm`` also evaluate with the CKM as truth, into
``eval-truth-ckm/``, and its figures).

The stages and what each needs are those of ``dvc.yaml``; the replicate seeds come from params.yaml
(``eval_ckm.replicate_seeds`` of the data profile, ``evaluate.policy_seeds`` of the policy profile).
A stage starts once every stage it needs has finished, the costliest chain first
(``tools/reproduce.py``'s scheduler), so that two lanes end close together. Each stage's output goes
to ``OUT/logs/chain/<stage>.log``; each stage's wall time, and the whole chain's, to
``OUT/logs/chain/timings.json``.

Each finished stage is recorded with its command in ``OUT/logs/chain/done.json``. ``--resume``
(``make city RESUME=1``) skips the stages a run before finished with the same command, and whose
upstream stages it skips too: after a failed or interrupted run only the rest is run. It does not see
changes of the code or of params.yaml (``dvc repro`` does): resume only what those did not touch.
Without ``--resume`` the record starts anew.

    python tools/chain.py --out DIR [--data "OPTIONS"] [--policy "OPTIONS"] [--data-profile P]
        [--policy-profile Q] [--truth-ckm] [--jobs 2] [--resume] [--dry] [--title NAME]

``--data``/``--policy`` are the options of the data and CKM stages and of train-policy and
evaluate (one shell-quoted string each, e.g. ``"--profile small --out artifacts/small"``). Exit
status: 0 when every stage is done, that of the first failed stage otherwise (``--dry`` prints each
stage's command in a start order instead).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from ckmtool.artifacts import write_json

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reproduce  # noqa: E402  (tools/: the scheduler of make reproduce)


def cost(stage: str) -> float:
    """Estimated relative cost of a stage of the chain (units of an oracle policy's training on the
    ``fast`` profile; ``docs/benchmarks.md``): eval-ckm weighs about three such trainings there."""
    name = stage.partition("@")[0]
    if name == "eval-ckm":
        return 3.0
    if name.startswith("evaluate"):
        return 1.0
    return reproduce.cost(stage)


def steps(
    data: list[str],
    policy: list[str],
    out: str,
    *,
    data_profile: str = "",
    policy_profile: str = "",
    truth_ckm: bool = False,
    params: str = "params.yaml",
) -> dict[str, tuple[list[str], set[str]]]:
    """Stage name (as ``dvc stage list`` names it) -> (command, the stages it needs)."""
    from ckmtool.config import policy_runs, read_params_file, resolve

    raw = read_params_file(params)
    ckm_seeds = resolve(raw, "eval_ckm", profile=data_profile or None)[1].replicate_seeds
    policy_seeds = resolve(raw, "evaluate", profile=policy_profile or None)[1].policy_seeds
    tool = ["ckmtool"]
    damaged = ["--data", f"{out}/data/pathloss_damaged.parquet"]
    graph: dict[str, tuple[list[str], set[str]]] = {"gen-data": (tool + ["gen-data", *data], set())}
    for kind in ("robust", "plain"):
        graph[f"train-ckm@{kind}"] = (tool + ["train-ckm", *data, "--kind", kind], {"gen-data"})
        for s in ckm_seeds:
            argv = tool + ["train-ckm", *data, "--kind", kind, "--train-seed", str(s)]
            graph[f"train-ckm-seed@{kind}-{s}"] = (argv, {"gen-data"})
    ckms = {name for name in graph if name.startswith("train-ckm")}
    graph["eval-ckm"] = (tool + ["eval-ckm", *data], set(ckms))
    update = [
        "--kind",
        "robust",
        "--init-from",
        f"{out}/ckm/robust-cep5",
        *damaged,
        "--name",
        "robust-cep5-updated",
    ]
    graph["update-ckm"] = (tool + ["train-ckm", *data, *update], {"train-ckm@robust"})
    graph["train-ckm-damaged"] = (
        tool + ["train-ckm", *data, "--kind", "robust", *damaged, "--name", "robust-cep5-damaged"],
        {"gen-data"},
    )
    maps = {"train-ckm@robust", "train-ckm@plain"}
    policies = set()
    for run, (knowledge, cep) in policy_runs(raw).items():
        argv = tool + ["train-policy", *policy, "--knowledge", knowledge, "--cep", f"{cep:g}"]
        graph[f"train-policy@{run}"] = (argv, set(maps))
        policies.add(f"train-policy@{run}")
        for s in policy_seeds:
            graph[f"train-policy-seed@{run}-{s}"] = (argv + ["--train-seed", str(s)], set(maps))
            policies.add(f"train-policy-seed@{run}-{s}")
    flown = policies | {"update-ckm", "train-ckm-damaged"}
    graph["evaluate"] = (tool + ["evaluate", *policy], set(flown))
    graph["figures"] = (tool + ["figures", "--out", out], {"evaluate", "eval-ckm"})
    if truth_ckm:
        truth = ["--truth", "ckm", "--folder", "eval-truth-ckm"]
        graph["evaluate-truth-ckm"] = (tool + ["evaluate", *policy, *truth], set(flown))
        graph["figures-truth-ckm"] = (
            tool + ["figures", "--out", out, "--eval", "eval-truth-ckm"],
            {"evaluate-truth-ckm", "figures"},  # after the first figures: both write figures/
        )
    return graph


DONE_FILE = "done.json"
"""The record of finished stages in ``OUT/logs/chain/``: stage -> its command (argv)."""


def finished_before(graph: dict[str, tuple[list[str], set[str]]], record: dict) -> set[str]:
    """The stages of ``graph`` that ``record`` (:data:`DONE_FILE`) holds with the same command and
    whose upstream stages are all in this set too (a rerun upstream reruns what depends on it)."""
    keep: set[str] = set()
    changed = True
    while changed:
        changed = False
        for stage, (argv, up) in graph.items():
            if stage not in keep and record.get(stage) == list(argv) and up <= keep:
                keep.add(stage)
                changed = True
    return keep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="the artifacts folder of both option sets")
    ap.add_argument("--data", default="", help="options of gen-data, train-ckm and eval-ckm")
    ap.add_argument("--policy", default="", help="options of train-policy and evaluate")
    ap.add_argument("--data-profile", default="", help="the profile in --data ('' = the paper profile)")
    ap.add_argument("--policy-profile", default="", help="the profile in --policy")
    ap.add_argument("--truth-ckm", action="store_true", help="also evaluate with the CKM as truth")
    ap.add_argument("--jobs", type=int, default=2, help="stages at a time (default 2: one per core)")
    ap.add_argument("--resume", action="store_true", help="skip the stages a run before finished (done.json)")
    ap.add_argument("--dry", action="store_true", help="print each stage's command in a start order")
    ap.add_argument("--title", default="chain", help="the make target, for messages")
    args = ap.parse_args(argv)
    if not 1 <= args.jobs <= 64:
        print(f"error: --jobs must be in [1, 64], got {args.jobs}", file=sys.stderr)
        return 2
    graph = steps(
        shlex.split(args.data),
        shlex.split(args.policy),
        args.out,
        data_profile=args.data_profile,
        policy_profile=args.policy_profile,
        truth_ckm=args.truth_ckm,
    )
    needs = {name: up for name, (_, up) in graph.items()}
    if args.dry:
        order = []
        priority = reproduce.ranks(needs, cost)
        while len(order) < len(needs):
            ready = [s for s, up in needs.items() if s not in order and up <= set(order)]
            order.append(max(ready, key=lambda s: priority[s]))
        for name in order:
            print(f"{name}: {shlex.join(graph[name][0])}")
        return 0
    log_dir = Path(args.out) / "logs" / "chain"
    log_dir.mkdir(parents=True, exist_ok=True)
    record_path = log_dir / DONE_FILE
    record: dict = {}
    if args.resume and record_path.is_file():
        try:
            record = json.loads(record_path.read_text())
        except (OSError, ValueError) as exc:
            print(f"error: cannot read {record_path} ({exc}); run without --resume", file=sys.stderr)
            return 2
    skipped = finished_before(graph, record) if args.resume else set()
    if skipped:
        print(f"{args.title}: resuming: {len(skipped)} stages finished before ({', '.join(sorted(skipped))})")
    record = {s: record[s] for s in skipped}
    write_json(record, record_path)
    needs = {name: up - skipped for name, up in needs.items() if name not in skipped}
    began = time.monotonic()

    def done(stage: str, seconds: float) -> None:
        record[stage] = list(graph[stage][0])
        write_json(record, record_path)

    def launch(stage: str, tries: int) -> reproduce.Job:
        return reproduce.start(stage, tries, argv=graph[stage][0], log_dir=log_dir)

    def finish(durations: dict[str, float]) -> int:
        total = time.monotonic() - began
        timings = {"jobs": args.jobs, "total_s": round(total, 1)}
        timings["stages_s"] = {k: round(v, 1) for k, v in durations.items()}
        if skipped:
            timings["resumed_after"] = sorted(skipped)
        (log_dir / "timings.json").write_text(json.dumps(timings, indent=2) + "\n")
        print(f"{args.title}: {len(durations)} stages in {total / 60:.1f} min ({log_dir / 'timings.json'})")
        return 0

    hint = (
        f"rerun with RESUME=1 (make {args.title} RESUME=1, or tools/chain.py --resume) to run only the rest"
    )
    code = reproduce.schedule(
        needs,
        args.jobs,
        launch=launch,
        finish=finish,
        title=args.title,
        cost=cost,
        on_done=done,
        resume_hint=hint,
    )
    if code not in (0, 130):
        print(hint, file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
