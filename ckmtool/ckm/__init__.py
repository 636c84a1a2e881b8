"""Channel knowledge map (CKM): features, networks, training, incremental update, uncertainty.

Two architectures (``train_ckm.model.arch``): ``paper`` (residual MLP, :mod:`ckmtool.ckm.model`) and
``field`` (free space + city features + a position field, learned then kriged, :mod:`ckmtool.ckm.field`,
:mod:`ckmtool.ckm.city`; ``docs/ckm.md``). Both follow :class:`MapArchitecture`
(:mod:`ckmtool.ckm.architecture`); another one is added with :func:`register_architecture`
(``docs/extending.md``).

Quick use::

    from ckmtool.ckm import CkmTrainConfig, train_ckm, split_by_user, Ckm, gain_interval
    from ckmtool.predictor import QueryContext

    train, val, test = split_by_user(df, rng=np.random.default_rng(0))
    ckm, log = train_ckm(train, val, {scene.scene_id: scene}, CkmTrainConfig(cep_m=5), seed=0)
    gain_db = ckm.predict_gain_db(uav_m, gu_m, ctx=QueryContext(scene=scene, cep_m=5.0))  # flag 1
    ckm.save("artifacts/ckm/robust-cep5")
    ckm = Ckm.load("artifacts/ckm/robust-cep5")

The call is the one protocol of every gain predictor, :class:`ckmtool.predictor.GainPredictor`;
:func:`ckmtool.knowledge.load_ckm` loads a folder and checks its kind and scene.
"""

from ckmtool.ckm.architecture import (
    ArchitectureDefaults,
    MapArchitecture,
    RowNet,
    architecture_names,
    register_architecture,
    registered_architecture,
    unregister_architecture,
)
from ckmtool.ckm.city import CityGeometry, city_features, knife_edge_j_db
from ckmtool.ckm.features import build_features, encoding_overflow, position_features, scene_encoding
from ckmtool.ckm.field import FieldArchitecture, FieldNet
from ckmtool.ckm.model import Ckm, CkmArchitecture, ResidualMlp
from ckmtool.ckm.training import CkmTrainConfig, check_frame, data_hash, split_by_user, train_ckm
from ckmtool.ckm.uncertainty import gain_interval

__all__ = [
    "ArchitectureDefaults",
    "CityGeometry",
    "Ckm",
    "CkmArchitecture",
    "CkmTrainConfig",
    "FieldArchitecture",
    "FieldNet",
    "MapArchitecture",
    "ResidualMlp",
    "RowNet",
    "architecture_names",
    "build_features",
    "check_frame",
    "city_features",
    "data_hash",
    "encoding_overflow",
    "gain_interval",
    "knife_edge_j_db",
    "position_features",
    "register_architecture",
    "registered_architecture",
    "scene_encoding",
    "split_by_user",
    "train_ckm",
    "unregister_architecture",
]
