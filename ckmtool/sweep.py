"""Sweeps: a grid of parameter overrides expanded into trials, each a pure function, run by an engine.

A **spec** (a YAML file, or ``sweeps: {<name>: <spec>}`` in ``params.yaml``) names the ``kind`` of
trial, the ``profile``, the base ``artifacts`` the trials read (``data/``, ``ckm/``), a ``grid`` of
dotted parameter keys and their values and the ``fixed`` overrides of every trial::

    kind: policy                      # policy: train-policy + evaluate; ckm: train-ckm + eval-ckm
    profile: fast
    artifacts: artifacts
    grid:
      train_policy.knowledge,train_policy.cep_m: [[oracle, 0], [pec, 5]]   # keys varied together
      train_policy.seed: [0, 1, 2]    # each trial trains and flies policy/<run>-seed<s>
    fixed: {evaluate.n_episodes: 500}
    over: train_policy.seed           # the summary's mean and interval are over this key

:func:`expand` turns it into :class:`Trial` objects (the cartesian product of the axes, in spec
order), each with a stable ``trial_id``; :func:`run_trial` runs one in its own artifacts root and
returns its rows; an engine (:class:`LocalEngine`, :class:`RayEngine`) maps it over the trials and
:func:`run_sweep` writes each trial's rows as they arrive, and the summary at the end.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import logging
import os
import secrets
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from ckmtool.artifacts import (
    ArtifactError,
    atomic_write_bytes,
    make_dirs,
    provenance,
    read_frame,
    read_table,
    run_id,
    write_frame,
)
from ckmtool.config import ConfigError, resolver, to_dict
from ckmtool.errors import UserError
from ckmtool.invocation import hint
from ckmtool.layout import ArtifactLayout, SweepLayout
from ckmtool.pipeline.support import Progress, ensure_writable, one_bar
from ckmtool.pipeline.sweep_spec import (  # noqa: F401  (the spec's API, re-exported)
    DEFAULT_OVER,
    KINDS,
    MAX_TRIALS,
    SET_BY_SWEEP,
    SPEC_KEYS,
    SweepSpec,
    _canonical,
    _short,
    check_trials,
    count_trials,
    parse_spec,
    read_spec,
)
from ckmtool.schemas import (
    SUMMARY_MEANS,
    SUMMARY_TAIL,
    SWEEP_ID_COLUMNS,
    SWEEP_METRICS,
    SWEEP_SUMMARY_TAIL,
    SWEEP_TRIAL_LEAD,
)
from ckmtool.stats import mean_ci

STAGE = "sweep"
_NON_NEGATIVE = SUMMARY_MEANS
BOUNDED = {
    "success_rate": (0.0, 1.0),
    "decision_accuracy": (0.0, 1.0),
    **dict.fromkeys((*_NON_NEGATIVE, *SUMMARY_TAIL, "rmse_db", "mae_db", "p90_abs_error_db"), (0.0, np.inf)),
}
"""Physical ranges the summary's intervals are clipped to (:func:`ckmtool.stats.mean_ci`); the other
metrics (``bias_db``) have none."""
ID_CHARS = 12
"""Hex digits of a trial id (48 bits: a collision in a grid of 10^4 trials has odds ~2e-7)."""


@dataclass(frozen=True)
class Trial:
    """One point of the grid: what :func:`run_trial` needs, picklable (plain data only)."""

    trial_id: str
    """Stable id: :func:`trial_id` of kind, profile and overrides."""
    kind: str
    profile: str | None
    overrides: tuple[tuple[str, Any], ...]
    """The trial's parameter values, ``(dotted key, value)`` in :attr:`SweepSpec.keys` order."""
    artifacts: str = field(compare=False)
    """Absolute path of the base artifacts root."""
    folder: str = field(compare=False)
    """Absolute path of the trial's own artifacts root (``<sweep>/trials/<trial_id>``)."""
    raw: dict = field(compare=False, repr=False)
    """The raw ``params.yaml`` mapping (the worker needs no file)."""
    record: dict = field(compare=False, repr=False, default_factory=dict)
    """The resolved parameters of the trial's sections (stored in its result file, checked on resume)."""


def trial_id(kind: str, profile: str | None, overrides: Iterable[tuple[str, Any]]) -> str:
    """The stable id of a trial: the first :data:`ID_CHARS` hex digits of the SHA-256 of the canonical
    JSON of its kind, profile and overrides (key order does not matter)."""
    text = _canonical({"kind": kind, "profile": profile, "overrides": dict(overrides)})
    return hashlib.sha256(text.encode()).hexdigest()[:ID_CHARS]


# ------------------------------------------------------------------------------------------ the stages
def _resolvers(kind: str, raw: dict, profile: str | None) -> dict[str, Callable]:
    """:func:`ckmtool.config.resolver` of each of a kind's two steps (the layers validated once)."""
    return {section: resolver(raw, section, profile=profile) for section in KINDS[kind][1:]}


def _stage_params(
    kind: str, raw: dict, profile: str | None, overrides: dict, resolvers: dict | None = None
) -> dict[str, tuple]:
    """``{section: (base, params)}`` of a trial's two steps, with the keys the sweep sets itself
    (``resolvers``: :func:`_resolvers` of the same kind, raw and profile, made once per sweep)."""
    steps = resolvers or _resolvers(kind, raw, profile)
    if kind == "policy":
        base, policy = steps["train_policy"](overrides)
        own = {"evaluate.policies": [policy.run_name], "evaluate.dynamic": False}
        # the trial flies its own run alone: the sweep is the seed replication (as eval_ckm below)
        defaults = {"evaluate.policy_seeds": []}
        base_e, evaluate = steps["evaluate"]({**defaults, **overrides, **own})
        return {"train_policy": (base, policy), "evaluate": (base_e, evaluate)}
    from ckmtool.pipeline.train_ckm import default_name

    base, train = steps["train_ckm"](overrides)
    model = train.model
    own = {f"eval_ckm.{model.kind}_ckm": f"ckm/{default_name(model.kind, model.cep_m, train.seed)}"}
    # the trial scores its own map alone unless the spec says more: the sweep is the seed replication
    defaults = {"eval_ckm.methods": [model.kind], "eval_ckm.replicate_seeds": []}
    base_e, score = steps["eval_ckm"]({**defaults, **overrides, **own})
    return {"train_ckm": (base, train), "eval_ckm": (base_e, score)}


def _record(stages: dict[str, tuple], bases: dict | None = None) -> dict:
    """The resolved parameters of a trial (``bases``: a memo of ``base`` sections already written
    out, by ``id``, shared by the trials that do not set a ``base`` key)."""
    first = next(iter(stages.values()))[0]
    memo = {} if bases is None else bases
    if id(first) not in memo:
        memo[id(first)] = (first, to_dict(first))  # the object is kept: its id stays its own
    return {"base": memo[id(first)][1], **{s: to_dict(p) for s, (_, p) in stages.items()}}


def _lookup(record: dict, key: str):
    node = record
    for part in key.split("."):
        node = node[part]
    return node


def expand(
    spec: SweepSpec,
    raw: dict,
    out: str | Path,
    *,
    max_trials: int = MAX_TRIALS,
    progress: Progress | None = None,
) -> list[Trial]:
    """The trials of ``spec``: the cartesian product of its axes (the last axis varies fastest), each
    checked by resolving its parameters (a wrong value is one :class:`UserError` naming the trial);
    a value is recorded as its section reads it (``0`` for a float key becomes ``0.0``), so the id
    does not depend on how the YAML spells it.

    More than ``max_trials`` trials are refused first (:func:`check_trials`), before any is made;
    ``progress`` shows the checking (about a millisecond a trial)."""
    n = check_trials(spec, max_trials)
    layout = SweepLayout(Path(os.path.abspath(out)))
    artifacts = os.path.abspath(spec.artifacts)
    trials, seen, bases = [], {}, {}
    with one_bar(progress, f"sweep {spec.name}: checking {n:,} trials", n) as update:
        steps = _resolvers(spec.kind, raw, spec.profile)  # the params file's layers, checked once
        for combo in itertools.product(*(points for _, points in spec.axes)):
            overrides = dict(spec.fixed)
            for (keys, _), point in zip(spec.axes, combo, strict=True):
                overrides.update(zip(keys, point, strict=True))
            try:
                stages = _stage_params(spec.kind, raw, spec.profile, overrides, steps)
            except ConfigError as exc:
                where = ", ".join(f"{k}={_canonical(v)}" for k, v in overrides.items() if k in spec.grid_keys)
                raise ConfigError(f"sweep trial {where or '(the only one)'}: {exc}") from None
            record = _record(stages, bases)
            typed = tuple((k, _lookup(record, k)) for k in spec.keys)
            tid = trial_id(spec.kind, spec.profile, typed)
            if tid in seen:
                raise UserError(f"sweep {spec.name}: two grid points give the same parameters {dict(typed)}")
            seen[tid] = True
            trials.append(
                Trial(tid, spec.kind, spec.profile, typed, artifacts, str(layout.trial(tid)), raw, record)
            )
            if len(trials) % 50 in (0, 1) or len(trials) == n:  # the first, then every 50th
                update(len(trials))
    return trials


def _link(link: Path, target: Path) -> None:
    """``link`` -> ``target`` (replacing a link elsewhere; an existing real entry is kept)."""
    if link.is_symlink():
        if os.readlink(link) == str(target):
            return
        link.unlink()
    elif link.exists():
        return
    link.symlink_to(target, target_is_directory=target.is_dir())


def prepare_root(trial: Trial, own_map: str | None = None) -> ArtifactLayout:
    """The trial's artifacts root: ``data/`` linked to the base artifacts' data, ``ckm/`` a folder of
    links to each of the base maps but ``own_map`` (the map the trial trains itself)."""
    base, root = ArtifactLayout(Path(trial.artifacts)), ArtifactLayout(Path(trial.folder))
    if not base.scene().exists():
        raise ArtifactError(
            f"base artifacts {base.root}: no {base.scene().name}; run {hint('gen-data', *(('--profile', trial.profile) if trial.profile else ()), out=base.root)} first"
        )
    make_dirs(root.ckm_dir)
    _link(root.data_dir, base.data_dir)
    if base.ckm_dir.is_dir():
        for entry in sorted(base.ckm_dir.iterdir()):
            if entry.name != own_map and not entry.name.startswith("."):
                _link(root.ckm(entry.name), entry)
    own = root.ckm(own_map) if own_map else None
    if own is not None and own.is_symlink():  # the trial writes this map: never through a link
        own.unlink()
    return root


def _param_value(value):
    """A parameter as a table cell: scalars as they are, lists as JSON text."""
    return _canonical(value) if isinstance(value, list | tuple | dict) else value


def run_trial(trial: Trial) -> pd.DataFrame:
    """Run one trial in its own artifacts root and return its rows (pure: the same trial gives the
    same rows wherever it runs; torch on one thread).

    A ``policy`` trial trains its run (train-policy) and evaluates it alone; its rows are the run's
    ``eval/summary.parquet`` rows. A ``ckm`` trial trains its map (train-ckm) and scores it
    (eval-ckm); its rows are ``ckm_eval/cep_sweep.parquet``. Both get the trial's lead columns
    (:data:`ckmtool.schemas.SWEEP_TRIAL_LEAD`) and one column per parameter key it sets.
    """
    import torch

    torch.set_num_threads(1)
    stages = _stage_params(trial.kind, trial.raw, trial.profile, dict(trial.overrides))
    if trial.kind == "policy":
        from ckmtool.pipeline import evaluate, train_policy

        root = prepare_root(trial)
        base, policy = stages["train_policy"]
        train_policy.run(base, policy, root, profile=trial.profile)
        if policy.seed:  # trained into policy/<run>-seed<s>: the trial's evaluation flies it as <run>
            _link(root.policy(policy.run_name), root.policy(policy.run_name, policy.seed))
        base_e, params = stages["evaluate"]
        written = evaluate.run(base_e, params, root, policy_params=policy, profile=trial.profile)
        rows, _ = read_table(written["summary"], schema="eval_summary")
    else:
        from ckmtool.pipeline import eval_ckm, train_ckm

        base, train = stages["train_ckm"]
        own = train_ckm.default_name(train.model.kind, train.model.cep_m, train.seed)
        root = prepare_root(trial, own_map=own)
        train_ckm.run(base, train, root)
        base_e, params = stages["eval_ckm"]
        written = eval_ckm.run(base_e, params, root)
        rows, _ = read_table(written["cep_sweep"], schema="cep_sweep")
    lead = dict(zip(SWEEP_TRIAL_LEAD, (trial.trial_id, trial.kind, trial.profile or "default"), strict=True))
    lead |= {k: _param_value(v) for k, v in trial.overrides}
    return pd.concat([pd.DataFrame([lead] * len(rows)), rows.reset_index(drop=True)], axis=1)


# ------------------------------------------------------------------------------------------ engines
class TrialFailed(Exception):
    """A trial raised ``cause`` (the engine's index of the trial: ``index``)."""

    def __init__(self, index: int, cause: BaseException):
        super().__init__(index, cause)
        self.index, self.cause = index, cause


class Engine(Protocol):
    """Runs ``fn`` on every item; yields ``(index, result)`` as each finishes (any order) and raises
    :class:`TrialFailed` for the first item that fails."""

    def map(self, fn: Callable, items: list) -> Iterator[tuple[int, Any]]: ...


MAX_JOBS = 1024
"""Most trials at a time (``--jobs``: processes, or the CPUs of a local Ray instance)."""


def check_jobs(jobs) -> None:
    """Refuse a ``--jobs`` that is not an integer in [1, :data:`MAX_JOBS`]."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= MAX_JOBS:
        raise UserError(f"--jobs must be an integer in [1, {MAX_JOBS}], got {_short(jobs)}")


@dataclass(frozen=True)
class LocalEngine:
    """This machine: ``jobs`` worker processes (``concurrent.futures``, fresh ``spawn`` processes,
    as a Ray worker is), or in this process for ``jobs`` = 1."""

    jobs: int = 1

    def __post_init__(self):
        check_jobs(self.jobs)

    def map(self, fn, items):
        if self.jobs == 1 or len(items) <= 1:
            for i, item in enumerate(items):
                try:
                    result = fn(item)
                except Exception as exc:
                    raise TrialFailed(i, exc) from exc
                yield i, result
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        pool = ProcessPoolExecutor(self.jobs, mp_context=multiprocessing.get_context("spawn"))
        try:
            futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
            for future in as_completed(futures):
                try:
                    result = future.result()
                except Exception as exc:
                    raise TrialFailed(futures[future], exc) from exc
                yield futures[future], result
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


LOCAL_RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
"""Environment of a local Ray instance, set (unless already set) before ``import ray``, which reads
them at import: no usage report, and single-node mode, in which Ray's node address is 127.0.0.1 and
its servers listen on loopback only (../shared/ray-notes.md; Ray's ``ray_constants``)."""

RAY_QUIET = {"log_to_driver": False, "logging_level": logging.WARNING}
"""``ray.init`` options of every Ray run: no INFO lines, and the workers' output stays in Ray's logs
(a trial returns its rows; its errors come back as :class:`TrialFailed`)."""

RAY_CONNECT_TIMEOUT_S = 5.0
"""How long a cluster address (``--address``, ``RAY_ADDRESS``) may take to accept a connection before
the sweep stops with one line: Ray itself would retry an address that does not answer for minutes. [s]"""

RAY_MISSING = "--engine ray needs Ray: pip install 'ckmtool[ray]'"


def _import_ray(local: bool):
    if local:
        for key, value in LOCAL_RAY_ENV.items():
            os.environ.setdefault(key, value)
    try:
        import ray
    except ImportError:
        raise UserError(RAY_MISSING) from None
    return ray


def cluster_endpoint(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of a cluster address, ``host:port`` (the head's GCS port) or
    ``ray://host:port`` (Ray Client); None for Ray's own ``auto``. Anything else is a :class:`UserError`."""
    if address == "auto":
        return None
    text = address.removeprefix("ray://")
    host, sep, port = text.rpartition(":")
    host = host.removeprefix("[").removesuffix("]")  # [::1]:6379
    if "://" in text or "/" in text or not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(
            f"--address {_short(address)}: expected host:port (the head's GCS port, e.g. 10.0.0.5:6379), "
            "ray://host:port (Ray Client) or auto"
        )
    return host, int(port)


def check_reachable(address: str, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """Refuse, in at most ``timeout_s``, a cluster address that accepts no TCP connection: one
    :class:`UserError` ``cannot reach the Ray cluster at <address> (<why>) ...``. Ray's own answer
    would come minutes later, or as a token-authentication error that does not say the cluster is
    not there."""
    endpoint = cluster_endpoint(address)
    if endpoint is None:
        return
    try:
        with socket.create_connection(endpoint, timeout=timeout_s):
            pass
    except OSError as exc:
        why = (
            f"no answer within {timeout_s:g} s" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        )
        raise UserError(
            f"cannot reach the Ray cluster at {address} ({why}): start it (ray start --head) or fix "
            "--address / RAY_ADDRESS"
        ) from None


@functools.cache
def _session_token() -> str:
    """The token of this process's local Ray instances (one per process: Ray's client keeps the
    first token it reads)."""
    return secrets.token_hex(32)


def _local_session(temp_dir: str) -> dict[str, str | None]:
    """Keep a local instance's files in ``temp_dir``, not in the user's HOME: its token-authentication
    token (``RAY_AUTH_TOKEN_PATH``, a 0600 file, instead of ``~/.ray/auth_token``) and a HOME of its
    own for Ray's processes (holding an empty ``ray_bootstrap_config.yaml``, without which Ray's
    usage module probes the cloud-metadata address). Sets them in ``os.environ`` for ``ray.init``,
    whose processes (and the workers they start) inherit them, and returns the previous values, put
    back as soon as Ray has started (:func:`_restore`)."""
    home = Path(temp_dir) / "home"
    home.mkdir(exist_ok=True)
    (home / "ray_bootstrap_config.yaml").touch()
    token = Path(temp_dir) / "auth_token"
    fd = os.open(token, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(_session_token())
    env = {"RAY_AUTH_TOKEN_PATH": str(token), "HOME": str(home)}
    previous = {key: os.environ.get(key) for key in env}
    os.environ.update(env)
    return previous


def _restore(previous: dict[str, str | None]) -> None:
    for key, value in previous.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@dataclass(frozen=True)
class RayEngine:
    """Ray core tasks, one CPU each (``ray.remote(num_cpus=1)``), results taken as they finish
    (``ray.wait``); no INFO lines (:data:`RAY_QUIET`).

    ``address`` (else ``RAY_ADDRESS``) connects to a running cluster and passes nothing else; an
    address that does not answer is one error line within :data:`RAY_CONNECT_TIMEOUT_S`
    (:func:`check_reachable`). Without one a new local instance starts on loopback
    (:data:`LOCAL_RAY_ENV`, ``address="local"``, so that no stray cluster takes the run) with
    ``num_cpus`` CPUs (None: all) and its session files, token and HOME in ``temp_dir``
    (:func:`_local_session`; None: a fresh short folder under the system's temporary folder, removed
    afterwards; Unix socket paths there must stay under ~107 characters). Ray is shut down at the
    end, whatever happens, and the environment put back.
    """

    address: str | None = None
    num_cpus: int | None = None
    temp_dir: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "address", self.address or os.environ.get("RAY_ADDRESS") or None)
        if self.address and self.num_cpus is not None:
            raise UserError(
                "--jobs sets the CPUs of a local Ray instance; a cluster (--address or RAY_ADDRESS) has its own"
            )

    def check(self) -> None:
        """What can be checked before anything is written: the cluster address answers."""
        if self.address:
            check_reachable(self.address)

    def map(self, fn, items):
        address = self.address
        ray = _import_ray(local=address is None)
        own_tmp, previous, pending, session = None, {}, [], False
        try:
            if address:
                self.check()
                try:
                    ray.init(address=address, **RAY_QUIET)
                except Exception as exc:  # Ray's errors here vary (connection, token, version)
                    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    raise UserError(f"cannot connect to the Ray cluster at {address}: {text}") from None
            else:
                temp_dir = self.temp_dir or (own_tmp := tempfile.mkdtemp(prefix="ckmray-"))
                previous, session = _local_session(temp_dir), True
                ray.init(
                    address="local",
                    num_cpus=self.num_cpus,
                    include_dashboard=False,
                    _temp_dir=temp_dir,
                    **RAY_QUIET,
                )
                _restore(previous)  # Ray's processes keep them; this process needs them no more
                previous = {}
            task = ray.remote(num_cpus=1)(fn)
            refs = {task.remote(item): i for i, item in enumerate(items)}
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        raise TrialFailed(refs[ref], getattr(exc, "cause", None) or exc) from exc
                    yield refs[ref], result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if ray.is_initialized():
                ray.shutdown()
            _restore(previous)
            if own_tmp is not None:
                shutil.rmtree(own_tmp, ignore_errors=True)
            elif session:  # the caller's temp_dir: remove what this run put there
                shutil.rmtree(Path(self.temp_dir) / "home", ignore_errors=True)
                Path(self.temp_dir, "auth_token").unlink(missing_ok=True)


def make_engine(name: str, *, jobs: int | None = None, address: str | None = None) -> Engine:
    """The engine of ``--engine``: ``local`` (``jobs`` processes, default 1) or ``ray``."""
    if name == "local":
        if address:
            raise UserError("--address needs --engine ray")
        return LocalEngine(1 if jobs is None else jobs)
    if name == "ray":
        import importlib.util

        if jobs is not None:
            check_jobs(jobs)
        if importlib.util.find_spec("ray") is None:  # before anything is written
            raise UserError(RAY_MISSING)
        engine = RayEngine(address=address, num_cpus=jobs)
        engine.check()  # an address that does not answer: one line, before anything is written
        return engine
    raise UserError(f"--engine must be local or ray, got {_short(name)}")


# ------------------------------------------------------------------------------------------ the driver
def result_is_valid(path: Path, trial: Trial) -> bool:
    """Whether ``path`` holds this trial's finished rows: a readable ``sweep_trial`` table of the same
    id and the same resolved parameters (a changed ``params.yaml`` reruns the trial)."""
    try:
        rows, meta = read_frame(path, schema="sweep_trial")
    except ArtifactError:
        return False
    same = meta.get("trial", {}).get("trial_id") == trial.trial_id and meta.get("params") == trial.record
    return same and len(rows) > 0


def _write_result(layout: SweepLayout, trial: Trial, rows: pd.DataFrame) -> Path:
    base = ArtifactLayout(Path(trial.artifacts))
    meta = provenance(
        stage=STAGE,
        schema="sweep_trial",
        params=trial.record,
        seed=trial.record["base"]["seed"],
        inputs=[base.scene()],
    )
    meta["trial"] = {
        "trial_id": trial.trial_id,
        "kind": trial.kind,
        "profile": trial.profile,
        "overrides": dict(trial.overrides),
    }
    meta["run_id"] = run_id(meta, [rows])
    return write_frame(rows, layout.result(trial.trial_id), schema="sweep_trial", meta=meta)


@dataclass(frozen=True)
class SweepResult:
    """What :func:`run_sweep` did."""

    ran: tuple[str, ...]
    """Ids of the trials run, in the order they finished."""
    skipped: tuple[str, ...]
    """Ids of the trials whose valid result was kept (``resume``)."""
    written: dict[str, Path] = dataclasses.field(default_factory=dict)
    """The summary files by name (``summary``, ``report``)."""


def run_sweep(
    spec: SweepSpec,
    trials: list[Trial],
    engine: Engine,
    out: str | Path,
    *,
    resume: bool = False,
    progress: Progress | None = None,
) -> SweepResult:
    """Run ``trials`` on ``engine``: one result file per trial as it finishes, then the summary.

    With ``resume``, trials with a valid result (:func:`result_is_valid`) are not run again. A trial
    that fails stops the sweep (one :class:`UserError` naming the trial, for a user error); the
    results written so far stay, so that ``resume`` continues from them.
    """
    layout = SweepLayout(out)
    keep = [t for t in trials if resume and result_is_valid(layout.result(t.trial_id), t)]
    todo = [t for t in trials if t not in keep]
    ensure_writable(layout.results_dir)
    ran = []
    with one_bar(progress, f"sweep {spec.name} (trials)", len(trials)) as update:
        update(len(keep))
        try:
            for i, rows in engine.map(run_trial, todo):
                _write_result(layout, todo[i], rows)
                ran.append(todo[i].trial_id)
                update(len(keep) + len(ran))
        except TrialFailed as failed:
            trial, cause = todo[failed.index], failed.cause
            if isinstance(cause, UserError):
                detail = ", ".join(f"{k}={_canonical(v)}" for k, v in trial.overrides)
                first = str(cause).strip().splitlines()[0] if str(cause).strip() else type(cause).__name__
                raise UserError(f"sweep trial {trial.trial_id} ({detail}) failed: {first}") from None
            raise cause from None
    frames = [read_frame(layout.result(t.trial_id), schema="sweep_trial")[0] for t in trials]
    summary = summarize(spec, frames)
    written = write_summary(spec, summary, layout, n_trials=len(trials))
    return SweepResult(tuple(ran), tuple(t.trial_id for t in keep), written)


# ------------------------------------------------------------------------------------------ the summary
def summarize(spec: SweepSpec, frames: list[pd.DataFrame]) -> pd.DataFrame:
    """Mean and 95 % Student-t interval (:func:`ckmtool.stats.mean_ci`, clipped to :data:`BOUNDED`)
    of every metric (:data:`ckmtool.schemas.SWEEP_METRICS`) over ``spec.over``, for each combination
    of the other keys and each row of the stage table (:data:`ckmtool.schemas.SWEEP_ID_COLUMNS`).

    Only finite values count (a policy that never succeeds has no success flight time); ``n`` is their
    number. Groups and metrics keep the order of the trials.
    """
    rows = pd.concat(frames, ignore_index=True)
    groups = [k for k in spec.keys if k != spec.over] + list(SWEEP_ID_COLUMNS[spec.kind])
    out = []
    for key, part in rows.groupby(groups, sort=False, dropna=False):
        where = dict(zip(groups, key, strict=True))
        for metric in SWEEP_METRICS[spec.kind]:
            values = part[metric].to_numpy(dtype=float)
            ok = np.isfinite(values)
            mean, low, high = mean_ci(values[ok], bounds=BOUNDED.get(metric))
            out.append(
                {
                    **where,
                    "metric": metric,
                    "mean": mean,
                    "low": low,
                    "high": high,
                    "n": int(ok.sum()),
                    "trials": ",".join(part.trial_id[ok]),
                }
            )
    columns = [*groups, *SWEEP_SUMMARY_TAIL]
    return pd.DataFrame(out, columns=columns)


def _cell(value) -> str:
    if isinstance(value, float | np.floating):
        return "n/a" if not np.isfinite(value) else f"{value:.4g}"
    return str(value)


def summary_markdown(spec: SweepSpec, summary: pd.DataFrame, *, n_trials: int) -> str:
    """``summary.md``: one row per group, each metric as ``mean [low, high]`` (no path, no date)."""
    groups = [c for c in summary.columns if c not in SWEEP_SUMMARY_TAIL]
    shown = [c for c in groups if c not in dict(spec.fixed)]  # the fixed keys are one line above
    metrics = list(dict.fromkeys(summary.metric))
    fixed = ", ".join(f"`{k}` = {_canonical(v)}" for k, v in spec.fixed) or "none"
    lines = [
        f"# Sweep {spec.name}",
        "",
        f"kind {spec.kind}, profile {spec.profile or 'default (paper)'}, {n_trials} trials; fixed: {fixed}.",
        "",
        f"Each cell is the mean over `{spec.over}` with its 95 % Student-t interval [low, high]; n is the "
        "number of trials with a finite value (n/a: none; one trial: no interval).",
        "",
        "| " + " | ".join([*shown, "n", *metrics]) + " |",
        "|" + "---|" * len(shown) + "---:|" * (1 + len(metrics)),
    ]
    for key, part in summary.groupby(groups, sort=False, dropna=False):
        by_metric = part.set_index("metric")
        cells = [_cell(v) for g, v in zip(groups, key, strict=True) if g in shown]
        cells.append(str(int(by_metric.n.max())))
        for m in metrics:
            r = by_metric.loc[m]
            cells.append("n/a" if r.n == 0 else f"{_cell(r['mean'])} [{_cell(r['low'])}, {_cell(r['high'])}]")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_summary(spec: SweepSpec, summary: pd.DataFrame, layout: SweepLayout, *, n_trials: int) -> dict:
    """Write ``summary.parquet`` and ``summary.md`` (each atomically)."""
    meta = provenance(
        stage=STAGE,
        schema="sweep_summary",
        params={"spec": {"kind": spec.kind, "profile": spec.profile, "over": spec.over}},
        seed=None,
    )
    meta["run_id"] = run_id(meta, [summary])
    write_frame(summary, layout.summary, schema="sweep_summary", meta=meta)
    text = summary_markdown(spec, summary, n_trials=n_trials)
    atomic_write_bytes(layout.report, lambda path: path.write_text(text))
    return {"summary": layout.summary, "report": layout.report}
