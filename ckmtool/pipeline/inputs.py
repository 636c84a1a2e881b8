"""Reading a step's inputs, with the checks that they belong together (scene, data set, CKM)."""

from __future__ import annotations

from pathlib import Path

from ckmtool.artifacts import ArtifactError, read_scene, read_table
from ckmtool.channel import World
from ckmtool.config import BaseParams, ConfigError, build
from ckmtool.knowledge import load_ckm, required_ckm_kind
from ckmtool.pipeline.layout import ArtifactLayout, scene_path_for
from ckmtool.pipeline.support import Stream, stream_rng
from ckmtool.scene import Scene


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


def dataset_base(meta: dict, data_path: Path) -> BaseParams:
    """The ``base`` parameters a data set was simulated with (its provenance, written by gen-data)."""
    recorded = (meta.get("params") or {}).get("base")
    if not isinstance(recorded, dict):
        raise ArtifactError(f"{data_path}: its provenance records no base parameters (not from gen-data?)")
    return build(BaseParams, recorded, "base")


def dataset_world(meta: dict, scene: Scene, data_path: Path) -> tuple[World, BaseParams]:
    """The world model a data set was simulated in: its scene, radio, channel switches and constants.

    Returns ``(world, base)``, ``base`` the recorded :class:`~ckmtool.config.BaseParams` (e.g. the
    users' height range ``base.scenario.user_height_m``).
    """
    base = dataset_base(meta, data_path)
    return World.from_config(scene, base.radio, base.channel, base.channel_model), base


def build_scene(base: BaseParams) -> Scene:
    """The scene a run uses: the user's scene file, or a random city drawn from ``base.seed``."""
    if base.scenario.scene_file:
        scene = Scene.from_file(base.scenario.scene_file)
        if tuple(scene.size_m) != tuple(base.scenario.size_m):
            raise ConfigError(
                f"scene file {base.scenario.scene_file} has size_m {list(scene.size_m)}, "
                f"but base.scenario.size_m is {list(base.scenario.size_m)}"
            )
        return scene
    return Scene.random(base.scene, stream_rng(base.seed, Stream.SCENE))


def mission_scene(base: BaseParams, layout: ArtifactLayout | Path):
    """The city of the mission: the one gen-data simulated (and the CKMs learnt), else the random one."""
    path = ArtifactLayout.of(layout).scene()
    return read_scene(path) if path.exists() else build_scene(base)


def env_kwargs_for(
    base: BaseParams,
    params,
    layout: ArtifactLayout | Path,
    *,
    scene=None,
    ckm_folder=None,
    truth_ckm_folder=None,
    truth_scene=None,
) -> dict:
    """Keyword arguments of :class:`ckmtool.env.UavCommEnv` for a run.

    ``params`` is a :class:`ckmtool.policy.TrainPolicyParams`; ``ckm_folder`` overrides the CKM its
    knowledge flies with (``train_policy.plain_ckm`` / ``robust_ckm`` under the root), and
    ``truth_ckm_folder`` the CKM that decides delivery with ``truth: ckm`` (``train_policy.truth_ckm``),
    checked against ``truth_scene``, the city flown in (default ``scene``).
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
        channel_params=base.channel_model,
        truth=params.truth,
        compensation=params.compensation,
    )
    if params.truth == "ckm":
        kwargs["truth_ckm"] = load_ckm(
            truth_ckm_folder or layout.resolve(params.truth_ckm, key="truth_ckm"),
            scene=truth_scene if truth_scene is not None else scene,
            purpose="truth 'ckm'",
        )
    if params.link_feedback:  # only when on: the paper's kwargs stay as they were
        kwargs["link_feedback"] = True
    want = required_ckm_kind(params.knowledge)
    if want is not None:
        rel = params.plain_ckm if want == "plain" else params.robust_ckm
        folder = ckm_folder or layout.resolve(rel, key="plain_ckm" if want == "plain" else "robust_ckm")
        purpose = f"knowledge {params.knowledge!r}"
        kwargs["ckm"] = load_ckm(folder, kind=want, scene=scene, purpose=purpose)
    return kwargs
