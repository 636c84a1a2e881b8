"""The MDP codec (ckmtool.env.spaces): the env docstring's tables, encoding and decoding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ckmtool.env import UavCommEnv
from ckmtool.env.core import MissionBatch, make_config
from ckmtool.env.spaces import HOVER_ACTION, ActionCodec, ObsLayout
from ckmtool.scene import Scene


def _doc_table(heading: str) -> list[tuple[str, ...]]:
    """Rows (cells stripped) of the first markdown table after ``## heading`` in the env docstring."""
    doc = UavCommEnv.__doc__.split(f"## {heading}", 1)[1]
    rows = []
    for line in doc.splitlines():
        line = line.strip()
        if line.startswith("|"):
            rows.append(tuple(c.strip() for c in line.strip("|").split("|")))
        elif rows:
            break
    assert set(rows[1][0]) == {"-"}  # the header rule
    return rows[2:]


def test_observation_table_of_the_env_docstring_is_the_layout():
    rows = _doc_table("Observation Space")
    assert rows == ObsLayout(15).table()
    # the table's index column, expanded for user i, gives the offsets of the named fields
    lay = ObsLayout(3)
    obs = np.arange(lay.size, dtype=float)
    for i in range(3):
        for name in ("GU_X", "GU_Y", "GU_Z", "ALPHA", "PAYLOAD", "DISTANCE"):
            offset = getattr(ObsLayout, name)
            index = int(rows[6 + offset][0].split(" + ")[0]) + 6 * i
            assert lay.users(obs)[i, offset] == index
    for name in ("X", "Y", "Z", "SPEED", "HEADING", "ELEVATION"):
        assert lay.uav(obs)[getattr(ObsLayout, name)] == int(rows[getattr(ObsLayout, name)][0])


def test_link_feedback_table_of_the_env_docstring_is_the_feedback_layout():
    rows = _doc_table("Link feedback")
    lay = ObsLayout(15, feedback=True)
    assert rows == lay.table()[-len(ObsLayout.FEEDBACK_FIELDS) :]
    # the paper's fields keep their rows, at the feedback layout's stride
    assert [r[1:] for r in lay.table()[:-2]] == [r[1:] for r in ObsLayout(15).table()]
    assert all(r[0].endswith(" + 8i") for r in lay.table()[6:])
    small = ObsLayout(3, feedback=True)
    obs = np.arange(small.size, dtype=float)
    for i in range(3):
        for name in ("GU_X", "GU_Y", "GU_Z", "ALPHA", "PAYLOAD", "DISTANCE", "LAST_BITS", "LINK"):
            offset = getattr(ObsLayout, name)
            assert small.users(obs)[i, offset] == 6 + offset + 8 * i
    for name, row in zip(("LAST_BITS", "LINK"), rows, strict=True):
        assert int(row[0].split(" + ")[0]) == 6 + getattr(ObsLayout, name)


def test_action_table_of_the_env_docstring_is_the_codec():
    rows = _doc_table("Action Space")
    assert rows == [(str(f.offset), f.description, f.scaling, f.unit) for f in ActionCodec.FIELDS]
    names = ("ACCEL", "HEADING", "ELEVATION", "POWER")
    assert [getattr(ActionCodec, n) for n in names] == [f.offset for f in ActionCodec.FIELDS]


def test_layout_views_and_sizes():
    lay = ObsLayout(2)
    assert lay.size == 18 == make_config("oracle", scene=Scene(), n_users=2).obs_dim
    obs = np.arange(2 * lay.size, dtype=np.float32).reshape(2, -1)
    users = lay.users(obs)
    assert users.shape == (2, 2, 6) and np.shares_memory(users, obs)
    np.testing.assert_array_equal(users[1, 0], obs[1, 6:12])
    np.testing.assert_array_equal(lay.uav(obs), obs[:, :6])
    np.testing.assert_array_equal(lay.with_users(obs, users), obs)
    assert ObsLayout.of(obs) == lay
    with pytest.raises(ValueError, match="6 \\+ 6"):
        ObsLayout.of(np.zeros(10))
    with pytest.raises(ValueError, match="observation length"):
        ObsLayout(3).users(obs)


def test_encode_is_the_batch_observation_and_uav_state_inverts_it():
    cfg = make_config("oracle", scene=Scene(), n_users=3)
    mb = MissionBatch(cfg, 4)
    gens = [np.random.default_rng(k) for k in range(4)]
    mb.reset_rows(range(4), gens)
    for _ in range(3):
        mb.step(np.tile([1.0, -0.5, 0.3, 1.0], (4, 1)), gens)
    lay = ObsLayout(3)
    obs = lay.encode(mb)
    assert obs.dtype == np.float32 and obs.shape == (4, lay.size)
    np.testing.assert_array_equal(obs, mb.observation())
    np.testing.assert_array_equal(lay.encode(mb, [2, 0]), obs[[2, 0]])
    users = lay.users(obs)
    np.testing.assert_allclose(users[..., lay.PAYLOAD], mb.payload_bits / cfg.radio.payload_bits, rtol=1e-6)
    np.testing.assert_array_equal(users[..., lay.ALPHA], mb.association)
    for i in range(4):
        pos, speed = lay.uav_state(obs[i].astype(float), cfg)
        np.testing.assert_allclose(pos, mb.position_m[i], rtol=1e-6)
        assert speed == pytest.approx(mb.speed_mps[i], rel=1e-6)


def test_action_codec_decode_inverts_encode():
    assert HOVER_ACTION.tolist() == [-1.0, -1.0, 0.0, 1.0]
    a = np.stack(
        [
            ActionCodec.encode(0.25, 0.5 * math.pi, -0.25 * math.pi, 0.5),
            ActionCodec.encode(-1.0, 0.0, 0.5 * math.pi, 0.0),
        ]
    )
    np.testing.assert_allclose(a[0], [0.25, -0.5, -0.5, 0.0])
    d = ActionCodec.decode(a, 2, 20.0)
    np.testing.assert_allclose(d.accel_mps2, [5.0, -20.0])
    np.testing.assert_allclose(d.theta_rad, [0.5 * math.pi, 0.0])
    np.testing.assert_allclose(d.phi_rad, [-0.25 * math.pi, 0.5 * math.pi])
    np.testing.assert_allclose(d.power_fraction, [0.5, 0.0])
    # out-of-range actions are clipped to [-1, 1]
    d = ActionCodec.decode([3.0, 2.0, -5.0, 9.0], 1, 20.0)
    assert d.accel_mps2[0] == 20.0 and d.theta_rad[0] == 2 * math.pi and d.power_fraction[0] == 1.0
    assert d.phi_rad[0] == -math.pi / 2
