"""AgentBrain: agent i's view of the world, newest by stamp, starting from the initial states."""

from __future__ import annotations

import pytest

from agent.brain import PRIOR, AgentBrain, Beacon, Known
from agent.params import ControlParams

# Agent 1 listens to agent 0 with c_01 = (4, 0): it wants z_1 = z_0 + (4, 0).
INITIAL = {
    0: ((-3.0, 0.0), (0.0, 0.0)),
    1: ((3.0, 0.0), (0.0, 0.0)),
    2: ((0.0, 5.0), (0.0, 0.0)),
}
NONE = ControlParams(method="none")
RVF = ControlParams(method="rvf", epsilon=2.0, a_max_enabled=False)


def _brain(params: ControlParams = NONE) -> AgentBrain:
    return AgentBrain(1, peers=[2, 0], neighbours=[(0, (4.0, 0.0))], params=params,
                      initial=INITIAL)


def _beacon(sender: int, step: int, z, v=(0.0, 0.0)) -> Beacon:
    return Beacon(sender, step, Known(step, z, v))


def test_starts_from_initial_states():
    b = _brain()
    assert b.own == Known(PRIOR, (3.0, 0.0), (0.0, 0.0))
    assert b.heard[0][1].z == (-3.0, 0.0)
    assert b.heard[2][1].z == (0.0, 5.0)
    assert b.peers == (0, 2)
    # ztilde_1 = z_1 - (z_0 + c_01) = 3 - (-3 + 4) = 2; gamma = -sat2(sat1(2)) = -0.9
    cmd = b.command()
    assert cmd.ztilde == pytest.approx((2.0, 0.0))
    assert cmd.gamma == pytest.approx((-0.9, 0.0))


def test_own_state_newest_by_stamp():
    b = _brain()
    b.sense(5, (1.5, 0.0), (0.0, 0.0))
    b.sense(3, (9.0, 9.0), (1.0, 1.0))  # older, arrives later: ignored
    assert b.own == Known(5, (1.5, 0.0), (0.0, 0.0))
    # ztilde = 1.5 - 1 = 0.5: gamma = -0.5
    assert b.command().ztilde == pytest.approx((0.5, 0.0))
    assert b.command().gamma == pytest.approx((-0.5, 0.0))
    b.sense(7, (1.2, 0.0), (0.1, 0.0))
    assert b.own == Known(7, (1.2, 0.0), (0.1, 0.0))


def test_peer_beacon_newest_by_stamp():
    b = _brain()
    b.hear(_beacon(0, 10, (-2.0, 0.0)))
    b.hear(_beacon(0, 4, (-8.0, 0.0)))  # older beacon delivered after a newer one: ignored
    assert b.heard[0][0] == 10
    assert b.heard[0][1].z == (-2.0, 0.0)
    # ztilde = 3 - (-2 + 4) = 1; gamma = -0.9 (sigma_1 clips 1 at 0.9)
    assert b.command().ztilde == pytest.approx((1.0, 0.0))
    b.hear(_beacon(0, 11, (-1.5, 0.0), (0.2, 0.0)))
    assert b.heard[0][0] == 11
    # ztilde = 3 - 2.5 = 0.5; inner = 0.5 + 0 ; outer = 1 * 0 - 0.2 + 0.5 = 0.3 -> gamma -0.3
    cmd = b.command()
    assert cmd.ztilde == pytest.approx((0.5, 0.0))
    assert cmd.gamma == pytest.approx((-0.3, 0.0))


def test_first_real_message_replaces_initial_state():
    b = _brain()
    b.hear(_beacon(2, 0, (3.5, 0.5)))
    assert b.heard[2] == (0, Known(0, (3.5, 0.5), (0.0, 0.0)))
    b.sense(0, (3.1, 0.0), (0.0, 0.0))
    assert b.own.stamp == 0


def test_unknown_sender_ignored():
    b = _brain()
    b.hear(_beacon(9, 3, (0.0, 0.0)))
    assert set(b.heard) == {0, 2}


def test_heard_peers_feed_avoidance_in_sorted_peer_order():
    b = _brain(RVF)
    # peer 2 comes within D of agent 1 at (3, 0): at (3.3, 0.4) -> p = 0.3, q = 0.4
    b.hear(_beacon(2, 6, (3.3, 0.4)))
    cmd = b.command()
    assert cmd.active == (False, True)  # aligned with peers (0, 2)
    assert cmd.beta == pytest.approx((0.2, -1.4))
    # an older beacon of peer 2 far away does not switch the avoidance off
    b.hear(_beacon(2, 2, (0.0, 5.0)))
    assert b.command().active == (False, True)


def test_beacon_carries_own_sensed_state():
    b = _brain()
    b.sense(4, (2.0, 1.0), (0.5, 0.0))
    beacon = b.beacon(6)
    assert beacon.sender == 1
    assert beacon.step == 6
    assert beacon.sensed == Known(4, (2.0, 1.0), (0.5, 0.0))
