"""Online positioning-error compensation (ckmtool.compensation) against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from test_env import FAR, HOLD, NEAR, RADIO, FakeCkm, fspl_db, start

from ckmtool.compensation import CENSOR_MARGIN_DB, CENSOR_RADIUS_M, OffsetCompensation, make_compensation

U1 = np.array([[100.0, 200.0, 300.0]])
"""The UAV of one mission in the unit tests (update: one position per mission). [m]"""
Q1 = U1
"""The same position for one queried pair (correct: one position per row). [m]"""
Q2 = np.repeat(U1, 2, axis=0)
"""... for two queried pairs of that mission. [m]"""


def test_rate_reveals_the_received_power():
    p = np.array([1e-12, 3e-10, 2e-9])
    np.testing.assert_allclose(RADIO.rx_power_w(RADIO.bits_per_slot(p, 1.0), 1.0), p, rtol=1e-12)
    assert RADIO.rx_power_w(0.0, 1.0) == 0.0


def test_a_delivery_makes_the_belief_the_truth_for_that_user():
    """Belief -50 dB everywhere, truth -FSPL(250 m) = -86.42 dB: after one delivered slot the offset is
    the observed error, so the corrected belief equals the truth at that position."""
    env, *_ = start([NEAR], knowledge="ckm", ckm=FakeCkm("plain", gain_db=-50.0), compensation="offset")
    env.step(HOLD)
    offset = env._batch.compensation.offset_db[0, 0]
    assert offset == pytest.approx(-fspl_db(250.0) - (-50.0), abs=1e-9)


def test_a_failed_link_is_dropped_after_one_slot():
    """FAR is believed reachable (26 dBm - 50 dB = -24 dBm) but truly at -75.6 dBm < -70 dBm. Without
    compensation the UAV tries it every slot; with it, after the first failure the belief wherever the
    map says at most -50 dB (+ margin) is CENSOR_MARGIN_DB below the threshold, and it stops trying
    from there; where the map promises more, the map is trusted again."""
    counts = {}
    for comp in ("none", "offset"):
        env, *_ = start([FAR], knowledge="ckm", ckm=FakeCkm("plain", gain_db=-50.0), compensation=comp)
        for _ in range(3):
            *_, info = env.step(HOLD)
        counts[comp] = info["failed_attempts"]
    assert counts == {"none": 3, "offset": 1}
    comp = env._batch.compensation
    assert comp.failed_belief_db[0, 0] == -50.0
    below = (RADIO.p_min_dbm - RADIO.p_max_dbm) - CENSOR_MARGIN_DB  # -97 dB
    rows = np.array([0])
    Q1 = env._batch.position_m[:1]  # the UAV where it failed (HOLD)
    assert comp.correct(np.array([-50.0]), rows, Q1)[0] == pytest.approx(below)
    assert comp.correct(np.array([-49.5]), rows, Q1)[0] == pytest.approx(below)  # within the margin
    assert comp.correct(np.array([-45.0]), rows, Q1)[0] == -45.0  # the map promises more: trust it


def test_deliveries_supersede_the_censored_bound_and_average():
    comp = OffsetCompensation(1, 2)
    raw = np.array([[-60.0, -60.0]])
    thr = np.array([[-96.0, -96.0]])
    none = np.zeros((1, 2), dtype=bool)
    rows = np.array([0, 1])
    comp.update(raw, np.full((1, 2), np.nan), none, np.array([[True, True]]), thr, U1)
    np.testing.assert_allclose(comp.correct(np.array([-60.0, -60.0]), rows, Q2), [-97.0, -97.0])  # -96 - 1
    np.testing.assert_allclose(comp.correct(np.array([-58.5, -58.5]), rows, Q2), [-58.5, -58.5])
    comp.update(raw, np.array([[-70.0, np.nan]]), np.array([[True, False]]), none, thr, U1)
    comp.update(raw, np.array([[-64.0, np.nan]]), np.array([[True, False]]), none, thr, U1)
    np.testing.assert_allclose(comp.offset_db, [[-7.0, 0.0]])  # mean of -10 and -4
    # user 0: the exact errors supersede the censored bound; user 1: still censored. User 0 delivered
    # at map belief -60 with truth -70 (the first delivery; the second, at the same belief, does not
    # lower it): where the map says >= -60 the belief is at least -70, so -60 - 7 = -67 stays
    np.testing.assert_allclose(comp.correct(np.array([-60.0, -60.0]), rows, Q2), [-67.0, -97.0])
    assert comp.delivered_belief_db[0, 0] == -60.0 and comp.delivered_gain_db[0, 0] == -70.0
    comp.reset(0)
    np.testing.assert_array_equal(comp.offset_db, 0.0)


def test_a_negative_offset_cannot_push_the_belief_below_a_delivered_link():
    """The floor (ranking assumption): a link delivered at map belief -80 dB with true gain -95 dB
    (offset -15 dB). Straight above, the map says -70 dB: offset alone would believe -85 dB, but the
    map promises more than where -95 dB was seen, so the belief is max(-85, -95) = -85 there; at a map
    belief of -75 dB, offset alone gives -90, the floor -95: -90 stays. A second, worse delivery makes
    the offset -30 dB: then the floor binds."""
    comp = OffsetCompensation(1, 1)
    yes, no = np.array([[True]]), np.array([[False]])
    comp.update(np.array([[-80.0]]), np.array([[-95.0]]), yes, no, np.array([[-96.0]]), U1)
    rows = np.array([0])
    assert comp.correct(np.array([-70.0]), rows, Q1)[0] == pytest.approx(-85.0)
    assert comp.correct(np.array([-75.0]), rows, Q1)[0] == pytest.approx(-90.0)
    # a second delivery at a higher map belief (-60 dB, truth -105 dB): offset (-15 - 45) / 2 = -30
    comp.update(np.array([[-60.0]]), np.array([[-105.0]]), yes, no, np.array([[-96.0]]), U1)
    assert comp.offset_db[0, 0] == pytest.approx(-30.0)
    assert comp.delivered_belief_db[0, 0] == -80.0  # the lowest delivering belief is kept
    assert comp.correct(np.array([-70.0]), rows, Q1)[0] == pytest.approx(-95.0)  # floor: not -100
    assert comp.correct(np.array([-85.0]), rows, Q1)[0] == pytest.approx(-115.0)  # below -80: no floor
    comp.reset(0)
    assert comp.delivered_belief_db[0, 0] == np.inf


def test_compensation_off_is_the_paper_and_bad_names_are_refused():
    assert make_compensation("none", 2, 3) is None
    with pytest.raises(ValueError, match="unknown compensation"):
        make_compensation("kalman", 2, 3)
    with pytest.raises(ValueError, match="unknown compensation"):
        start([NEAR], compensation="kalman")


def test_a_failure_caps_the_belief_only_near_where_it_was_seen():
    """A failure at map belief -60 dB from U1 caps the belief (to -96 - 1 dB) within CENSOR_RADIUS_M of
    U1 only: 30 m away the same map belief is capped, 60 m away it is the map's. A failure farther
    than the radius starts a new neighbourhood with its own highest failed belief."""
    assert CENSOR_RADIUS_M == 50.0
    comp = OffsetCompensation(1, 1)
    yes, no = np.array([[True]]), np.array([[False]])
    nan = np.array([[np.nan]])
    comp.update(np.array([[-60.0]]), nan, no, yes, np.array([[-96.0]]), U1)
    rows = np.array([0])
    dx = lambda m: U1 + np.array([[m, 0.0, 0.0]])  # noqa: E731
    assert comp.correct(np.array([-60.0]), rows, dx(30.0))[0] == pytest.approx(-97.0)
    assert comp.correct(np.array([-60.0]), rows, dx(60.0))[0] == -60.0
    # a failure 80 m away, at a lower belief: the cap moves there, with that belief
    comp.update(np.array([[-70.0]]), nan, no, yes, np.array([[-96.0]]), dx(80.0))
    np.testing.assert_allclose(comp.failed_uav_m[0, 0], dx(80.0)[0])
    assert comp.failed_belief_db[0, 0] == -70.0
    assert comp.correct(np.array([-60.0]), rows, dx(80.0))[0] == -60.0  # the map promises more there
    assert comp.correct(np.array([-70.0]), rows, dx(80.0))[0] == pytest.approx(-97.0)
    assert comp.correct(np.array([-70.0]), rows, U1)[0] == -70.0  # the first neighbourhood is left
    # within the neighbourhood a higher failed belief raises the cap, the centre stays
    comp.update(np.array([[-65.0]]), nan, no, yes, np.array([[-96.0]]), dx(100.0))
    assert comp.failed_belief_db[0, 0] == -65.0
    np.testing.assert_allclose(comp.failed_uav_m[0, 0], dx(80.0)[0])
    comp.reset(0)
    assert np.isnan(comp.failed_uav_m).all()
    # radius inf: the cap of the first versions, at every UAV position
    comp = OffsetCompensation(1, 1, radius_m=np.inf)
    comp.update(np.array([[-60.0]]), nan, no, yes, np.array([[-96.0]]), U1)
    assert comp.correct(np.array([-60.0]), rows, dx(900.0))[0] == pytest.approx(-97.0)
