"""Reading a step's inputs, with the checks that they belong together (scene, data set, CKM)."""

from __future__ import annotations

from pathlib import Path

from ckmtool.artifacts import ArtifactError, file_sha256, read_scene, read_table
from ckmtool.config import BaseParams
from ckmtool.pipeline.layout import CKM_INFO, ArtifactLayout, scene_path_for

CKM_KIND_OF_KNOWLEDGE = {"ckm": "plain", "pec": "robust", "os": "robust"}
"""The kind of CKM a policy's channel knowledge flies with (the other knowledges need none)."""


def load_dataset(data_path: Path, scene_path: Path | None = None):
    """A ``pathloss`` table and the scene it was simulated in; refuses a mismatched pair.

    Returns ``(df, scene, meta)``.
    """
    df, meta = read_table(data_path, schema="pathloss")
    scene_path = scene_path or scene_path_for(data_path)
    scene = read_scene(scene_path)
    ids = set(df["scene_id"].unique())
    if ids != {scene.scene_id}:
        raise ArtifactError(
            f"{data_path} was simulated in scene(s) {sorted(ids)}, but {scene_path} is scene {scene.scene_id}"
        )
    if len(df) == 0:
        raise ArtifactError(f"{data_path} has no rows")
    return df, scene, meta


def load_ckm_for(folder: Path, scene, data_path: Path):
    """Load a CKM and refuse one trained on another scene or data set."""
    from ckmtool.ckm.model import Ckm

    if not folder.exists():
        raise ArtifactError(f"CKM folder not found: {folder} (run `ckmtool train-ckm` first)")
    ckm = Ckm.load(folder)
    if not ckm.trained_on(scene):
        raise ArtifactError(
            f"CKM {folder} was trained on scene(s) {list(ckm.scene_ids)}, not on {scene.scene_id}; "
            "retrain it on this data"
        )
    source = ckm.training.get("source") or {}
    if source.get("data_sha256") != file_sha256(data_path):
        raise ArtifactError(f"CKM {folder} was trained on another data set than {data_path}; retrain it")
    return ckm


def mission_scene(base: BaseParams, layout: ArtifactLayout | Path):
    """The city of the mission: the one gen-data simulated (and the CKMs learnt), else the random one."""
    from ckmtool.pipeline.gen_data import build_scene

    path = ArtifactLayout.of(layout).scene()
    return read_scene(path) if path.exists() else build_scene(base)


def env_kwargs_for(
    base: BaseParams, params, layout: ArtifactLayout | Path, *, scene=None, ckm_folder=None
) -> dict:
    """Keyword arguments of :class:`ckmtool.env.UavCommEnv` for a run.

    ``params`` is a :class:`ckmtool.policy.TrainPolicyParams`; ``ckm_folder`` overrides the CKM its
    knowledge flies with (``train_policy.plain_ckm`` / ``robust_ckm`` under the root).
    """
    layout = ArtifactLayout.of(layout)
    scene = scene if scene is not None else mission_scene(base, layout)
    kwargs = dict(
        knowledge=params.knowledge,
        cep_m=params.cep_m,
        convention=params.convention,
        scene=scene,
        n_users=base.scenario.n_users,
        home_radius_m=params.home_radius_m,
        scenario=base.scenario,
        radio=base.radio,
        kinematics=base.kinematics,
        channel_options=base.channel,
    )
    want = CKM_KIND_OF_KNOWLEDGE.get(params.knowledge)
    if want is not None:
        rel = params.plain_ckm if want == "plain" else params.robust_ckm
        folder = ckm_folder or layout.resolve(rel)
        if not (folder / CKM_INFO).exists():
            raise ArtifactError(
                f"knowledge {params.knowledge!r} needs a CKM, none at {folder} (run train-ckm)"
            )
        from ckmtool.ckm.model import Ckm

        ckm = Ckm.load(folder)
        if ckm.kind != want:
            raise ArtifactError(f"knowledge {params.knowledge!r} needs a {want} CKM, {folder} is {ckm.kind}")
        if not ckm.trained_on(scene):
            raise ArtifactError(f"CKM {folder} was not trained on the mission's scene {scene.scene_id}")
        kwargs["ckm"] = ckm
    return kwargs
