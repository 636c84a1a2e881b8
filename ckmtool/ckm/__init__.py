"""Channel knowledge map (CKM): features, residual network, training, incremental update, uncertainty.

Quick use::

    from ckmtool.ckm import CkmTrainConfig, train_ckm, split_by_user, Ckm, gain_interval
    from ckmtool.knowledge import QueryContext

    train, val, test = split_by_user(df, rng=np.random.default_rng(0))
    ckm, log = train_ckm(train, val, {scene.scene_id: scene}, CkmTrainConfig(cep_m=5), seed=0)
    gain_db = ckm.predict_gain_db(uav_m, gu_m, ctx=QueryContext(scene=scene, cep_m=5.0))  # flag 1
    ckm.save("artifacts/ckm/robust-cep5")
    ckm = Ckm.load("artifacts/ckm/robust-cep5")

The call is the one protocol of every gain predictor, :class:`ckmtool.knowledge.GainPredictor`;
:func:`ckmtool.knowledge.load_ckm` loads a folder and checks its kind and scene.
"""

from ckmtool.ckm.features import build_features, encoding_overflow, position_features, scene_encoding
from ckmtool.ckm.model import Ckm, CkmArchitecture, ResidualMlp
from ckmtool.ckm.training import CkmTrainConfig, check_frame, data_hash, split_by_user, train_ckm
from ckmtool.ckm.uncertainty import gain_interval

__all__ = [
    "Ckm",
    "CkmArchitecture",
    "CkmTrainConfig",
    "ResidualMlp",
    "build_features",
    "check_frame",
    "data_hash",
    "encoding_overflow",
    "gain_interval",
    "position_features",
    "scene_encoding",
    "split_by_user",
    "train_ckm",
]
