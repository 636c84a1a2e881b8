"""``make reproduce``: every stage of ``dvc.yaml`` through DVC, ``--jobs`` stages at a time, with one
overall progress bar and its ETA.

DVC runs one stage at a time, and documents running independent stages side by side as separate
``dvc repro <stage>`` processes (``dvc repro``, "Parallel stage execution"). This script does that
over DVC's own graph (``dvc dag --dot --full``): a stage starts as soon as every stage upstream of it
has finished, as ``dvc repro --single-item <stage>`` (DVC decides whether it is up to date, runs its
command and writes its ``dvc.lock`` entry), ``--jobs`` at a time; among the stages ready to start,
the costliest goes first (:func:`ranks`: a stage's :func:`cost` plus the costliest chain below it; policy training
weighs by the knowledge's cost per step), so the lanes end close together. DVC holds its repository lock only while it
reads or writes the lock file, so a start or finish that meets another's lock is retried. A final
``dvc repro`` checks that nothing is left to run.

Each stage's output goes to ``artifacts/logs/reproduce/<stage>.log``; its progress bars are mirrored
to a file (``CKMTOOL_PROGRESS_FILE``, ``stages.common.ProgressFile``) that this script reads to
draw one bar per running stage and the overall bar, whose ETA weighs each stage by its cost.

    python tools/reproduce.py [--jobs 2] [--dry]

Exit status: 0 when every stage is done, that of the first failed stage otherwise (the stages
already running are let finish, none is started after a failure), 130 on Ctrl-C (the running
stages are stopped; rerunning resumes: finished stages are up to date in DVC, a policy training
resumes from its checkpoint).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

LOG_DIR = Path("artifacts/logs/reproduce")
LOCK_MESSAGE = "Unable to acquire lock"
LOCK_RETRIES = 120
"""Tries of a stage that meets another DVC process's lock (one second apart)."""

KNOWLEDGE_COST = {"pec": 3.0, "ckm": 1.6, "os": 1.6, "oracle": 1.0, "los": 1.0}
"""Relative cost of one training step per knowledge (``benchmarks/paper_profile.py``): ``pec``
queries its map for 16 candidates per user, ``ckm``/``os`` once, ``oracle``/``los`` not at all."""


def cost(stage: str) -> float:
    """Estimated relative cost of a stage (units of an oracle policy's training)."""
    name, _, item = stage.partition("@")
    if name.startswith("train-policy"):
        return KNOWLEDGE_COST.get(item.split("-")[0], 1.6)
    return {"eval-ckm": 0.6, "evaluate": 0.1}.get(name, 0.02)


def ranks(graph: dict[str, set[str]], cost=cost) -> dict[str, float]:
    """Each stage's ``cost`` plus the costliest chain of stages downstream of it (critical path):
    among the stages ready to start, the highest rank goes first."""
    below: dict[str, set[str]] = {s: set() for s in graph}
    for stage, ups in graph.items():
        for up in ups:
            below[up].add(stage)
    out: dict[str, float] = {}

    def rank(stage: str) -> float:
        if stage not in out:
            out[stage] = cost(stage) + max((rank(d) for d in below[stage]), default=0.0)
        return out[stage]

    for stage in graph:
        rank(stage)
    return out


def stage_graph(dot: str) -> dict[str, set[str]]:
    """``{stage: the stages it depends on}`` from ``dvc dag --dot --full``."""
    nodes = re.findall(r'^"([^"]+)";$', dot, flags=re.M)
    graph: dict[str, set[str]] = {n: set() for n in nodes}
    for up, down in re.findall(r'^"([^"]+)" -> "([^"]+)";$', dot, flags=re.M):
        graph.setdefault(up, set())
        graph.setdefault(down, set()).add(up)
    return graph


def read_graph() -> dict[str, set[str]]:
    out = subprocess.run(["dvc", "dag", "--dot", "--full"], capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"error: dvc dag failed: {out.stderr.strip().splitlines()[-1:]}")
    return stage_graph(out.stdout)


def log_name(stage: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", stage)


@dataclass
class Job:
    stage: str
    process: subprocess.Popen
    log: Path
    progress: Path
    tries: int = 1
    started: float = field(default_factory=time.monotonic)

    def fraction(self) -> tuple[float, str]:
        """Share of the stage done (from its progress file) and the description of its bar."""
        try:
            tasks = json.loads(self.progress.read_text())["tasks"]
        except (OSError, ValueError, KeyError, TypeError):
            return 0.0, "starting"
        total = sum(max(int(t["total"]), 1) for t in tasks)
        done = sum(min(int(t["done"]), max(int(t["total"]), 1)) for t in tasks)
        return (done / total if total else 0.0), str(tasks[0]["description"]) if tasks else ""


def start(stage: str, tries: int = 1, *, argv: list[str] | None = None, log_dir: Path = LOG_DIR) -> Job:
    """Start ``stage`` (``dvc repro --single-item``, or the command ``argv``), its output into
    ``log_dir/<stage>.log`` and its progress bars into ``log_dir/<stage>.progress.json``."""
    log_dir.mkdir(parents=True, exist_ok=True)
    log = log_dir / f"{log_name(stage)}.log"
    progress = log_dir / f"{log_name(stage)}.progress.json"
    progress.unlink(missing_ok=True)
    env = os.environ | {"CKMTOOL_PROGRESS_FILE": str(progress.resolve()), "CKMTOOL_NO_PROGRESS": "1"}
    with log.open("a" if tries > 1 else "w") as out:
        process = subprocess.Popen(
            argv or ["dvc", "repro", "--single-item", stage],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,  # Ctrl-C reaches this script; it stops the stages itself
        )
    return Job(stage, process, log, progress, tries)


def met_lock(job: Job) -> bool:
    try:
        return LOCK_MESSAGE in job.log.read_text(errors="replace")[-2000:]
    except OSError:
        return False


def _dvc_check(durations: dict[str, float]) -> int:
    return subprocess.run(["dvc", "repro"]).returncode  # nothing left to run: a quick check


def schedule(
    graph: dict[str, set[str]],
    jobs: int,
    *,
    dry: bool = False,
    launch=start,
    finish=_dvc_check,
    title: str = "reproduce",
    cost=cost,
    on_done=None,
    resume_hint: str | None = None,
) -> int:
    """Run the stages of ``graph`` (stage -> the stages it needs), ``jobs`` at a time, the highest
    :func:`ranks` first; ``launch(stage, tries)`` starts one (a :class:`Job`), ``finish(durations)``
    runs once all are done (each stage's wall time [s]) and gives the exit status; ``cost(stage)``
    weighs the stages (:func:`cost`); ``on_done(stage, seconds)`` is called as each one finishes;
    ``resume_hint`` is what an interrupted run tells (default: rerun ``make TITLE``)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    weights = {s: cost(s) for s in graph}
    priority = ranks(graph, cost)
    done: set[str] = set()
    durations: dict[str, float] = {}
    running: dict[str, Job] = {}
    failed: list[Job] = []
    if dry:
        order = []
        pending = dict(graph)
        while pending:
            ready = sorted((s for s, up in pending.items() if up <= set(order)), key=lambda s: -priority[s])
            order.append(ready[0])
            del pending[ready[0]]
        print("\n".join(order))
        return 0
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>5.1f} %"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, disable=os.environ.get("CKMTOOL_NO_PROGRESS") == "1") as bars:
        overall = bars.add_task(f"{title}: {len(graph)} stages", total=sum(weights.values()))
        lanes = {}
        try:
            while len(done) < len(graph):
                for stage, job in list(running.items()):
                    code = job.process.poll()
                    if code is None:
                        continue
                    del running[stage]
                    bars.remove_task(lanes.pop(stage))
                    if code != 0 and met_lock(job) and job.tries < LOCK_RETRIES:
                        time.sleep(1.0)
                        running[stage] = launch(stage, job.tries + 1)
                        lanes[stage] = bars.add_task(stage, total=1.0)
                    elif code != 0:
                        failed.append(job)
                    else:
                        done.add(stage)
                        durations[stage] = time.monotonic() - job.started
                        bars.console.print(f"done: {stage} ({durations[stage]:.0f} s)")
                        if on_done is not None:
                            on_done(stage, durations[stage])
                if failed and not running:
                    break
                ready = [s for s, up in graph.items() if s not in done and s not in running and up <= done]
                for stage in sorted(ready, key=lambda s: -priority[s]):
                    if failed or len(running) >= jobs:
                        break
                    running[stage] = launch(stage, 1)
                    lanes[stage] = bars.add_task(stage, total=1.0)
                if not running and len(done) < len(graph):
                    raise SystemExit("error: no stage can start (a cycle in dvc dag?)")
                progress = sum(weights[s] for s in done)
                for stage, job in running.items():
                    share, description = job.fraction()
                    progress += weights[stage] * share
                    bars.update(lanes[stage], completed=share, description=f"{stage}: {description}")
                bars.update(overall, completed=progress)
                time.sleep(1.0)
        except KeyboardInterrupt:
            for job in running.values():
                os.killpg(job.process.pid, signal.SIGINT)
            for job in running.values():
                job.process.wait()
            print(f"interrupted; {resume_hint or f'rerun `make {title}` to resume'}", file=sys.stderr)
            return 130
    if failed:
        job = failed[0]
        tail = job.log.read_text(errors="replace").splitlines()[-15:]
        print("\n".join(f"  {line}" for line in tail), file=sys.stderr)
        print(
            f"error: stage {job.stage} failed (exit {job.process.returncode}); log: {job.log}",
            file=sys.stderr,
        )
        return job.process.returncode or 1
    return finish(durations)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2, help="stages at a time (default 2: one per core)")
    ap.add_argument("--dry", action="store_true", help="print the order the stages would start in")
    args = ap.parse_args()
    if not 1 <= args.jobs <= 64:
        print(f"error: --jobs must be in [1, 64], got {args.jobs}", file=sys.stderr)
        return 2
    return schedule(read_graph(), args.jobs, dry=args.dry)


if __name__ == "__main__":
    sys.exit(main())
