"""The mission's inputs: the environment's keyword arguments of a run, with the CKMs its knowledge
and its truth need (kept apart from :mod:`ckmtool.pipeline.inputs`, so that reading a scene or a
data set does not import the maps)."""

from __future__ import annotations

from pathlib import Path

from ckmtool.config import BaseParams
from ckmtool.knowledge import load_ckm, required_ckm_kind
from ckmtool.layout import ArtifactLayout
from ckmtool.pipeline.inputs import mission_scene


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
