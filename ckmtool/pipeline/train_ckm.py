"""Step ``train-ckm``: train a robust or plain CKM, or update one on data from a changed scene.

Writes ``ckm/<name>/`` (the CKM, ``log.parquet``, ``metrics.json``) in one rename; checkpoints live
in ``.checkpoints/ckm-<name>/`` until the run finishes, so a killed run resumes where it stopped.
The folder holds no wall-clock value and no temporary path (byte-reproducible): the epochs' wall
times go to ``timings/train-ckm-<name>.json``, outside the folder.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from ckmtool.artifacts import atomic_folder, file_sha256, provenance, run_id, write_json, write_table
from ckmtool.ckm.evaluation import cep_sweep
from ckmtool.ckm.model import Ckm
from ckmtool.ckm.params import TrainCkmParams
from ckmtool.ckm.training import split_by_user, train_ckm
from ckmtool.config import BaseParams, to_dict
from ckmtool.errors import UserError
from ckmtool.knowledge import CkmPoint
from ckmtool.layout import CKM_LOG, CKM_METRICS, CKM_MODEL, ArtifactLayout, check_folder_name
from ckmtool.pipeline.inputs import load_dataset
from ckmtool.pipeline.support import (
    Progress,
    Stream,
    discard_checkpoint,
    ensure_writable,
    one_bar,
    stream_rng,
)
from ckmtool.schemas import LOG_TIMING

STAGE = "train-ckm"


def default_name(kind: str, cep_m: float, seed: int = 0) -> str:
    """Folder name of a CKM: ``robust-cep5`` or ``plain`` (``-seed<s>`` added for a training seed s > 0)."""
    return ArtifactLayout.seed_name(f"robust-cep{cep_m:g}" if kind == "robust" else "plain", seed)


MIN_SPLIT_USERS = 5
"""Fewest distinct users in each of the train, validation and test parts (**choice**): the early
stopping and the test RMSE are averages over users, and a score over fewer than five users (e.g. one
test row of a 15-row data set) is no measurement."""


def split(df, fractions, seed: int):
    """Train / validation / test parts by user, reproducible from the master seed (eval-ckm reuses it).

    Refuses a data set too small for :data:`MIN_SPLIT_USERS` users in every part.
    """
    parts = split_by_user(df, tuple(fractions), rng=stream_rng(seed, Stream.SPLIT))
    counts = [int(part["gu_id"].nunique()) for part in parts]
    if min(counts) < MIN_SPLIT_USERS:
        raise UserError(
            f"the data set is too small to split: {len(df)} rows of {df['gu_id'].nunique()} users give "
            f"{counts[0]} / {counts[1]} / {counts[2]} train / validation / test users "
            f"(train_ckm.split_fractions {list(fractions)}); each part needs at least {MIN_SPLIT_USERS} "
            "users: collect more (gen_data.n_uav_positions)"
        )
    return parts


def _with_replay(new, old, fraction: float, rng):
    """``new`` plus ``round(fraction * len(new))`` rows of ``old`` drawn without replacement (all of
    them when it has fewer), in their order; the training shuffles every epoch anyway."""
    n = min(len(old), round(fraction * len(new)))
    pick = np.sort(rng.choice(len(old), size=n, replace=False))
    return pd.concat([new, old.iloc[pick]], ignore_index=True)


def training_seed(base_seed: int, train_seed: int) -> int:
    """The torch / numpy seed of a CKM's training: from the master seed and ``train_ckm.seed``
    (seed 0 keeps the stream of the maps trained before training seeds existed)."""
    sub = (train_seed,) if train_seed else ()
    return int(stream_rng(base_seed, Stream.TRAIN, *sub).integers(2**31))


def test_scores(ckm: Ckm, test_df, scene, cep_m: float, convention: str, seed: int) -> dict[str, float]:
    """RMSE on the test users: clean positions, and reported positions at the CEP."""
    sweep, _ = cep_sweep(
        {"ckm": CkmPoint(ckm, scene)},
        test_df,
        ceps_m=sorted({0.0, float(cep_m)}),
        convention=convention,
        rng=stream_rng(seed, Stream.TEST_NOISE),
        size_m=scene.size_m,
    )
    clean = sweep.loc[sweep.cep_m == 0.0, "rmse_db"].iloc[0]
    noisy = sweep.loc[sweep.cep_m == float(cep_m), "rmse_db"].iloc[0]
    return {"rmse_clean_db": float(clean), f"rmse_cep{cep_m:g}_db": float(noisy)}


def run(
    base: BaseParams,
    params: TrainCkmParams,
    layout: ArtifactLayout | Path,
    *,
    data_path: Path | None = None,
    scene_path: Path | None = None,
    init_from: Path | None = None,
    reference_data: Path | None = None,
    name: str | None = None,
    progress: Progress | None = None,
) -> Path:
    """Train (or update) a CKM and write its folder; returns the folder."""
    layout = ArtifactLayout.of(layout)
    cfg = params.model
    data_path = data_path or layout.pathloss()
    name = check_folder_name(name or default_name(cfg.kind, cfg.cep_m, params.seed), key="train-ckm --name")
    # before any work: the map's folder, its checkpoints and its timings stay inside the root
    target = layout.output(layout.ckm(name), key="train-ckm --name")
    layout.output(layout.checkpoint("ckm", name), key="train-ckm checkpoints")
    layout.output(layout.timings(STAGE, name), key="train-ckm timings")
    ensure_writable(target.parent)
    df, scene, _ = load_dataset(data_path, scene_path, base=base)
    init = Ckm.load(init_from) if init_from else None
    train_df, val_df, test_df = split(df, params.split_fractions, base.seed)
    if params.max_train_rows and len(train_df) > params.max_train_rows:
        train_df = train_df.sample(params.max_train_rows, random_state=base.seed).sort_index()
    metrics: dict = {"kind": cfg.kind, "cep_m": cfg.cep_m, "convention": cfg.convention}
    args = (cfg.cep_m, cfg.convention, base.seed)
    scenes = {scene.scene_id: scene}
    if init is not None:
        init.check_compatible(scene)
        metrics["new_scene_before"] = test_scores(init, test_df, scene, *args)
        ref_path = reference_data or layout.pathloss()
        ref_df, ref_scene, _ = load_dataset(ref_path, base=base)
        ref_train, ref_val, ref_test = split(ref_df, params.split_fractions, base.seed)
        if params.replay_fraction > 0:
            if ref_scene.scene_id == scene.scene_id:
                raise UserError(
                    f"replay needs the old city's table, but {ref_path} is the same scene as {data_path} "
                    "(--reference-data, or train_ckm.replay_fraction 0)"
                )
            rng = stream_rng(base.seed, Stream.REPLAY)
            train_df = _with_replay(train_df, ref_train, params.replay_fraction, rng)
            val_df = _with_replay(val_df, ref_val, params.replay_fraction, rng)
            scenes[ref_scene.scene_id] = ref_scene
            metrics["replayed_rows"] = int((train_df.scene_id == ref_scene.scene_id).sum())
    ckpt = layout.checkpoint("ckm", name)
    extra: dict = {}  # the wall seconds outside the log (a robust map's exact-position part)
    with one_bar(progress, f"training {name} CKM (epochs)", cfg.epochs) as update:
        ckm, log = train_ckm(
            train_df,
            val_df,
            scenes,
            cfg,
            init_from=init,
            checkpoint_dir=ckpt,
            on_epoch=lambda row: update(int(row["epoch"]) + 1),  # "epoch" is 0-based
            seed=training_seed(base.seed, params.seed),
            frequency_hz=base.radio.frequency_hz,
            timings=extra,
        )
        update(len(log), len(log))  # early stopping: the bar ends at N/N, N the epochs run
    metrics["test"] = test_scores(ckm, test_df, scene, *args)
    metrics["test_rows"] = len(test_df)
    metrics["epochs_run"] = len(log)
    inputs = [data_path]
    if init is not None:
        metrics["new_scene_after"] = metrics.pop("test")
        metrics["old_scene_after"] = test_scores(ckm, ref_test, ref_scene, *args)
        metrics["old_scene_before"] = test_scores(init, ref_test, ref_scene, *args)
        inputs += [init_from / CKM_MODEL, ref_path]
    all_params = {"base": to_dict(base), "train_ckm": to_dict(params)}
    ckm.training["source"] = {
        "data_file": data_path.name,
        "data_sha256": file_sha256(data_path),
        "split_seed": base.seed,
        "train_seed": params.seed,
        "split_fractions": list(params.split_fractions),
        "init_from": _as_recorded(init_from, layout) if init_from else None,
    }
    meta = provenance(stage=STAGE, schema="ckm_log", params=all_params, seed=base.seed, inputs=inputs)
    meta["run_id"] = run_id(meta, [log.drop(columns=LOG_TIMING)])
    with atomic_folder(target) as tmp:
        ckm.save(tmp)
        write_table(log, tmp / CKM_LOG, schema="ckm_log", meta=meta)  # the schema leaves LOG_TIMING out
        write_json(metrics, tmp / CKM_METRICS)
    discard_checkpoint(ckpt)
    epochs = [{"epoch": int(e), "seconds": float(t)} for e, t in zip(log.epoch, log[LOG_TIMING], strict=True)]
    total = sum(e["seconds"] for e in epochs) + sum(extra.values())
    write_json(
        {"stage": STAGE, "name": name, "epochs": epochs, **extra, "seconds": total},
        layout.timings(STAGE, name),
    )
    return target


def _as_recorded(folder: Path, layout: ArtifactLayout) -> str:
    """A folder as ``ckm.json`` records it: relative to the artifacts root when inside it (the same
    bytes wherever the root is), else as given."""
    full, root = Path(os.path.abspath(folder)), Path(os.path.abspath(layout.root))
    return full.relative_to(root).as_posix() if full.is_relative_to(root) else str(folder)
