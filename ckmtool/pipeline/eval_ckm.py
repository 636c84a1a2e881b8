"""Step ``eval-ckm``: CEP sweep of the CKMs and the KNN / ANN / LoS-probability baselines.

Writes ``ckm_eval/cep_sweep.parquet``, ``predictions.parquet`` and ``metrics.json`` as one set (the
folder is filled aside and swapped in; the tables share one ``run_id``). Every method is
given the same reported positions of the same test users; the test users are the ones the CKMs
never saw (the split recorded in the CKM is recomputed and checked). The reference rows
(``eval_ckm.references``, :mod:`ckmtool.ckm.references`) query the world model the data set was
simulated in (its recorded parameters) and are marked ``reference`` in the table: they are floors,
not maps.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pandas as pd

from ckmtool.artifacts import (
    ArtifactError,
    atomic_folder,
    provenance,
    run_id,
    staged,
    write_json,
    write_table,
)
from ckmtool.ckm.evaluation import cep_sweep, seed_statistics
from ckmtool.ckm.params import EvalCkmParams
from ckmtool.ckm.references import make_references
from ckmtool.config import BaseParams, ConfigError, to_dict
from ckmtool.invocation import hint
from ckmtool.knowledge import load_ckm, make_predictor
from ckmtool.layout import CKM_MODEL, ArtifactLayout
from ckmtool.pipeline.inputs import dataset_base, dataset_world, load_dataset
from ckmtool.pipeline.support import (
    Progress,
    Stream,
    ensure_writable,
    no_progress,
    one_bar,
    sionna_source,
    sionna_trace,
    stream_rng,
    warn,
)
from ckmtool.pipeline.train_ckm import split

STAGE = "eval-ckm"
CKM_METHODS = ("robust", "plain")
"""Method names of the two CKMs (the other methods are baselines, ckmtool.baselines)."""
SEED_METRIC_KEYS = ("rmse_db", "seed_low", "seed_high", "users_low", "users_high", "n_seeds")
"""Columns of ``seeds.parquet`` repeated in ``metrics.json["seeds"]``."""
DEFAULT_SPLIT = (0.8, 0.1, 0.1)
"""Train / validation / test fractions when no CKM is evaluated (else the CKMs' own split)."""


def _ckm_split(ckms: dict, seed: int):
    """``(fractions, split_seed)`` the CKMs were trained with (refusing CKMs that disagree)."""
    sources = [c.training["source"] for c in ckms.values()]
    fractions = next((s["split_fractions"] for s in sources), DEFAULT_SPLIT)
    split_seed = next((s["split_seed"] for s in sources), seed)
    seeds = {s["split_seed"] for s in sources}
    if len(seeds) > 1:
        raise ArtifactError(f"the CKMs were trained with different split seeds {sorted(seeds)}")
    return fractions, split_seed


def _replicates(params: EvalCkmParams, layout: ArtifactLayout, ckms: dict, scene, data_path) -> dict:
    """``{(kind, seed): (folder, Ckm)}`` of ``eval_ckm.replicate_seeds``: the maps ``<robust_ckm>-seed<s>``
    and ``<plain_ckm>-seed<s>``, each checked to be its base map retrained with training seed ``s``."""
    out = {}
    for kind, ckm in ckms.items():
        key = f"eval_ckm.{kind}_ckm"
        base_name = getattr(params, f"{kind}_ckm")
        for s in params.replicate_seeds:
            name = ArtifactLayout.seed_name(base_name, s)
            folder = layout.resolve(name, key=key)
            if not (folder / CKM_MODEL).exists():
                raise ArtifactError(
                    f"eval_ckm.replicate_seeds {list(params.replicate_seeds)} needs {name}: run "
                    f"{hint('train-ckm', '--kind', kind, '--train-seed', s, '--name', Path(name).name)} (or set "
                    "eval_ckm.replicate_seeds to [])"
                )
            rep = load_ckm(folder, kind=kind, scene=scene, data_path=data_path, purpose=f"{kind} seed {s}")
            recorded = rep.training["source"].get("train_seed")
            if recorded != s or rep.training.get("config") != ckm.training.get("config"):
                raise ArtifactError(
                    f"{name} is not {base_name} retrained with train_ckm.seed {s} (recorded seed "
                    f"{recorded}; same settings: {rep.training.get('config') == ckm.training.get('config')})"
                )
            out[(kind, s)] = (folder, rep)
    return out


def _fit_baselines(names, base, params, scene, train_df, progress) -> dict:
    """The baselines of ``eval_ckm.methods``, fitted to ``train_df`` (ckmtool.knowledge.make_predictor).

    One bar counts the baselines; the ANN, the slow one, has a second bar of its epochs
    (:func:`ckmtool.baselines.reporting_epochs`)."""
    from ckmtool.baselines import ANN_MAX_ITER, reporting_epochs

    tasks = [("fitting baselines", len(names))]
    if "ann" in names:
        tasks.append(("ANN baseline (epochs)", ANN_MAX_ITER))
    methods = {}
    with (progress or no_progress)(*tasks) as (update, *epochs):
        for i, name in enumerate(names):
            with reporting_epochs(epochs[0]) if name == "ann" else contextlib.nullcontext():
                methods[name] = make_predictor(
                    name,
                    radio=base.radio,
                    scene=scene,
                    train_df=train_df,
                    knn_neighbors=params.knn_neighbors,
                    ann_hidden=params.ann_hidden,
                    los_preset=params.los_preset,
                    convention=params.convention,
                )
            update(i + 1)
    return methods


def _references(params: EvalCkmParams, scene, data_meta, data_path, train_df, seed: int) -> dict:
    """The reference predictors of ``eval_ckm.references``, kriging from all training rows."""
    if not params.references:
        return {}
    labeller = (data_meta.get("backend") or {}).get("name", "embedded")
    if labeller != "embedded":  # the references are floors of the world that labelled the data
        warn(f"the data were labelled by {labeller}, not the embedded world: no reference rows")
        return {}
    try:
        world, data_base = dataset_world(data_meta, scene, data_path)
    except (ArtifactError, ConfigError) as exc:  # no or unreadable provenance of the world
        raise ArtifactError(f"{exc}; the reference rows need it (--references '' leaves them out)") from None
    return make_references(
        params.references,
        world=world,
        train_df=train_df,
        user_height_m=data_base.scenario.user_height_m,
        convention=params.convention,
        neighbors=params.reference_neighbors,
        draws=params.reference_draws,
        rng=stream_rng(seed, Stream.REFERENCE),
    )


def _sionna_links(
    params: EvalCkmParams, base: BaseParams, layout, scene, data_meta, data_path, test_df, progress
):
    """The test links of ``eval_ckm.sionna_positions`` UAV positions (drawn from the test rows'
    positions, every test user of each): ``(embedded, sionna)``, the same rows with the world's
    labels and with Sionna RT's (:func:`ckmtool.datagen.with_traced_gain`). A scene file the data
    were simulated in that was imported from a Sionna scene is traced from its own meshes."""
    import dataclasses

    from ckmtool.channel import sionna_backend
    from ckmtool.datagen import with_traced_gain
    from ckmtool.scene import Scene
    from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS

    uav = test_df[list(UAV_COLUMNS)].to_numpy()
    positions, which = np.unique(uav, axis=0, return_inverse=True)
    which = which.reshape(-1)
    rng = stream_rng(base.seed, Stream.SIONNA_LINKS)
    chosen = rng.choice(len(positions), min(params.sionna_positions, len(positions)), replace=False)
    links = test_df[np.isin(which, chosen)]
    source = None
    scene_file = dataset_base(data_meta, data_path).scenario.scene_file
    if scene_file and Path(scene_file).is_file() and Scene.from_file(scene_file) == scene:
        source = sionna_source(scene_file)
    ground, walls = sionna_backend.itu_materials(base.channel_model)
    settings = dataclasses.replace(
        sionna_backend.SionnaSettings(samples_per_src=params.sionna_samples_per_src), wall_material=walls
    )
    with one_bar(progress, "Sionna RT: UAV positions of the test links", len(chosen)) as update:
        traced = sionna_trace(
            base,
            scene,
            links[list(UAV_COLUMNS)].to_numpy(),
            links[list(GU_COLUMNS)].to_numpy(),
            ground=ground,
            settings=settings,
            cache_dir=layout.sionna_cache_dir,
            progress=lambda done, _total: update(done),
            source=source,
        )
    labelled = with_traced_gain(
        links, traced["gain_db"].to_numpy(), cap_db=base.channel_model.max_diffraction_db
    )
    return links, labelled


def run(
    base: BaseParams,
    params: EvalCkmParams,
    layout: ArtifactLayout | Path,
    *,
    data_path: Path | None = None,
    progress: Progress | None = None,
) -> dict[str, Path]:
    """Score every method; returns the written paths (``cep_sweep``, ``predictions``, ``metrics``)."""
    layout = ArtifactLayout.of(layout)
    data_path = data_path or layout.pathloss()
    layout.output(layout.ckm_eval_dir, key="eval-ckm output folder")  # before any work
    ensure_writable(layout.root)
    if params.sionna_positions:
        from ckmtool.channel import sionna_backend

        sionna_backend.require()  # one clear line before any work when Sionna RT is missing
    df, scene, data_meta = load_dataset(data_path, base=base)
    folders = {
        "robust": layout.resolve(params.robust_ckm, key="eval_ckm.robust_ckm"),
        "plain": layout.resolve(params.plain_ckm, key="eval_ckm.plain_ckm"),
    }
    ckms = {
        k: load_ckm(folders[k], kind=k, scene=scene, data_path=data_path, purpose=f"method {k!r}")
        for k in CKM_METHODS
        if k in params.methods
    }
    replicates = _replicates(params, layout, ckms, scene, data_path)
    fractions, split_seed = _ckm_split(
        ckms | {f"{k}-seed{s}": c for (k, s), (_, c) in replicates.items()}, base.seed
    )
    train_df, _, test_df = split(df, fractions, split_seed)  # the very split train-ckm used
    references = _references(params, scene, data_meta, data_path, train_df, base.seed)
    sub = stream_rng(base.seed, Stream.SUBSAMPLE)
    if params.baseline_train_rows and len(train_df) > params.baseline_train_rows:
        train_df = train_df.iloc[
            np.sort(sub.choice(len(train_df), params.baseline_train_rows, replace=False))
        ]
    if params.max_test_rows and len(test_df) > params.max_test_rows:
        test_df = test_df.iloc[np.sort(sub.choice(len(test_df), params.max_test_rows, replace=False))]

    baselines = [m for m in params.methods if m not in CKM_METHODS]
    methods = _fit_baselines(baselines, base, params, scene, train_df, progress)
    methods.update(
        {kind: make_predictor(kind, radio=base.radio, scene=scene, ckm=ckm) for kind, ckm in ckms.items()}
    )
    methods = {m: methods[m] for m in params.methods} | references
    seed_methods = {(k, 0): k for k in ckms} | {
        (k, s): ArtifactLayout.seed_name(k, s) for (k, s) in replicates
    }  # (kind, seed) -> method name in the sweep
    methods |= {
        seed_methods[key]: make_predictor(key[0], radio=base.radio, scene=scene, ckm=c)
        for key, (_, c) in replicates.items()
    }
    errors: dict = {}
    with one_bar(progress, "CEP sweep", len(params.ceps_m) * len(methods)) as update:
        sweep, samples = cep_sweep(
            methods,
            test_df,
            ceps_m=params.ceps_m,
            convention=params.convention,
            rng=stream_rng(base.seed, Stream.SWEEP),
            size_m=scene.size_m,
            p_max_dbm=base.radio.p_max_dbm,
            p_min_dbm=base.radio.p_min_dbm,
            keep_samples=params.prediction_samples,
            on_step=update,
            errors_out=errors,
        )
    extra = [seed_methods[key] for key in replicates]
    sionna_sweep = None
    if params.sionna_positions:  # the same methods on the links Sionna RT labels too, both labels
        scored = {m: p for m, p in methods.items() if m not in extra}
        frames = []
        for labels, links in zip(
            ("embedded", "sionna"),
            _sionna_links(params, base, layout, scene, data_meta, data_path, test_df, progress),
            strict=True,
        ):
            with one_bar(
                progress, f"CEP sweep ({labels} labels)", len(params.ceps_m) * len(scored)
            ) as update:
                part, _ = cep_sweep(
                    scored,
                    links,
                    ceps_m=params.ceps_m,
                    convention=params.convention,
                    rng=stream_rng(base.seed, Stream.SIONNA_LINKS, 1),  # the same draws for both labels
                    size_m=scene.size_m,
                    p_max_dbm=base.radio.p_max_dbm,
                    p_min_dbm=base.radio.p_min_dbm,
                    keep_samples=0,
                    on_step=update,
                )
            frames.append(part.assign(labels=labels))
        sionna_sweep = pd.concat(frames, ignore_index=True)
    sweep = sweep[~sweep.method.isin(extra)].reset_index(drop=True)
    if len(samples):
        samples = samples[~samples.method.isin(extra)].reset_index(drop=True)
    seeds = seed_statistics(
        {
            (k, s, c): errors[(name, c)]
            for (k, s), name in seed_methods.items()
            for c in map(float, params.ceps_m)
        },
        test_df["gu_id"].to_numpy(),
        rng=stream_rng(base.seed, Stream.SEEDS),
    )
    all_params = {"base": to_dict(base), "eval_ckm": to_dict(params)}
    inputs = [data_path, *(folders[k] / CKM_MODEL for k in CKM_METHODS if k in ckms)]
    inputs += [folder / CKM_MODEL for folder, _ in replicates.values()]
    meta = provenance(stage=STAGE, schema="cep_sweep", params=all_params, seed=base.seed, inputs=inputs)
    meta["run_id"] = run_id(meta, [sweep, samples, seeds])
    metrics = {
        m: {
            f"cep{c:g}": {"rmse_db": round(r, 4), "decision_accuracy": round(a, 4)}
            for c, r, a in zip(g.cep_m, g.rmse_db, g.decision_accuracy, strict=True)
        }
        for m, g in sweep.groupby("method", sort=False)
    }
    if sionna_sweep is not None:
        metrics["sionna"] = {
            f"{m}@{labels}": {
                f"cep{c:g}": round(float(r), 4) for c, r in zip(g.cep_m, g.rmse_db, strict=True)
            }
            for (m, labels), g in sionna_sweep.groupby(["method", "labels"], sort=False)
        }
    if len(seeds):
        metrics["seeds"] = {
            f"{m}@cep{c:g}": {k: round(float(v), 4) for k, v in row.items() if k in SEED_METRIC_KEYS}
            for m, c, row in zip(seeds.method, seeds.cep_m, seeds.to_dict("records"), strict=True)
        }
    written = {
        "cep_sweep": layout.cep_sweep,
        "predictions": layout.ckm_predictions,
        "seeds": layout.ckm_seeds,
        "metrics": layout.ckm_eval_metrics,
    }
    if sionna_sweep is not None:
        written["cep_sweep_sionna"] = layout.cep_sweep_sionna
    target = layout.ckm_eval_dir
    owned = {p.name for p in written.values()} | {layout.cep_sweep_sionna.name}  # a former one goes
    with atomic_folder(target, owned=lambda name: name in owned) as tmp:
        write_table(sweep, staged(layout.cep_sweep, tmp, target), schema="cep_sweep", meta=meta)
        write_table(samples, staged(layout.ckm_predictions, tmp, target), schema="ckm_predictions", meta=meta)
        write_table(seeds, staged(layout.ckm_seeds, tmp, target), schema="ckm_seeds", meta=meta)
        if sionna_sweep is not None:
            write_table(
                sionna_sweep,
                staged(layout.cep_sweep_sionna, tmp, target),
                schema="cep_sweep_sionna",
                meta=meta,
            )
        write_json(metrics, staged(layout.ckm_eval_metrics, tmp, target))
    return written


REFERENCE_NOTE = (
    "Rows marked *(reference)* query the world model the data were simulated in, so no map can "
    "use them: ref-geometry is the exact shadow-free gain at the reported position, ref-kriging adds "
    "the shadowing kriged from the training users' labels, ref-kriging-posterior averages that over "
    "the position posterior (ckmtool.ckm.references)."
)
"""Legend of the reference rows, printed under a table that has them."""


def format_table(sweep, metric: str = "rmse_db") -> str:
    """Markdown table method x CEP of one metric (used by the README generator).

    Reference rows (``reference`` True) come last and are marked *(reference)*; see
    :data:`REFERENCE_NOTE`.
    """
    pivot = sweep.pivot(index="method", columns="cep_m", values=metric)
    refs = set(sweep.method[sweep.reference]) if "reference" in sweep else set()
    order = list(sweep.method.unique())
    pivot = pivot.reindex([m for m in order if m not in refs] + [m for m in order if m in refs])
    head = "| method | " + " | ".join(f"CEP {c:g} m" for c in pivot.columns) + " |"
    sep = "|---|" + "---:|" * len(pivot.columns)
    label = lambda m: f"{m} *(reference)*" if m in refs else m  # noqa: E731
    rows = [f"| {label(m)} | " + " | ".join(f"{v:.2f}" for v in pivot.loc[m]) + " |" for m in pivot.index]
    return "\n".join([head, sep, *rows])
