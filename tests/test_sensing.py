"""Sensing apart from communication: the range sensor, the two modes, the [sensing] table."""

from __future__ import annotations

import numpy as np
import pytest

from agent import sensing
from agent.brain import Beacon, Known, make_brain
from world import scenario, simulator
from world.audit import audit
from world.metrics import summarize
from world.sensing import RangeSensor, near_pairs

from .conftest import CONFIGS, TEN, TWO

LATENCY = ["latency.seed=5", "latency.sense.delay=0.03", "latency.sense.jitter=0.02",
           "latency.peer.delay=0.05", "latency.peer.jitter=0.03", "latency.peer.loss=0.1",
           "latency.actuate.delay=0.01", "latency.actuate.loss=0.05"]


def _brute(z, rng):
    n = len(z)
    return [(a, b) for a in range(n) for b in range(n)
            if a != b and np.isfinite(z[a]).all() and np.isfinite(z[b]).all()
            and sensing.within(tuple(z[a]), tuple(z[b]), rng)]


@pytest.mark.parametrize("seed", range(40))
def test_the_grid_finds_exactly_the_pairs_the_controller_would(seed):
    g = np.random.default_rng(seed)
    n, rng = int(g.integers(1, 80)), float(g.uniform(0.2, 3.0))
    z = g.uniform(-12, 12, (n, 2))
    if seed % 3 == 0:
        z = np.round(z * 2) / 2  # many pairs exactly at the range, on cell edges
        rng = 1.0
    if seed % 4 == 0 and n > 1:
        z[0] = np.nan  # an agent whose state is not finite is in no pair
    i, j = near_pairs(z, rng)
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == _brute(z, rng)


def test_a_run_that_has_flown_apart_is_still_searched():
    z = np.array([[0.0, 0.0], [0.5, 0.0], [1e300, 1e300], [1e300, 1e300 + 1e285]])
    i, j = near_pairs(z, 1.0)
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == _brute(z, 1.0)


def test_readings_are_the_positions_an_agent_would_hear_and_noise_is_bounded_and_seeded():
    sc = scenario.load(TEN)
    z, _ = sc.initial_state()
    z[1] = z[0] + [0.3, -0.4]  # agent 2 within 0.5 m of agent 1
    zl = z.tolist()
    reading = RangeSensor(sc).read(7, z, zl)
    assert reading[0] == ((2, tuple(zl[1])),) and reading[1] == ((1, tuple(zl[0])),)
    assert all(r == () for r in reading[2:])
    noisy = scenario.load(TEN, ["sensing.noise=0.05", "latency.seed=3"])
    r1 = RangeSensor(noisy).read(7, z, zl)
    assert r1 == RangeSensor(noisy).read(7, z, zl)  # a pure function of seed and step
    assert r1 != RangeSensor(noisy).read(8, z, zl)
    (j, m), = r1[0]
    assert j == 2 and m != tuple(zl[1])
    assert max(abs(m[0] - zl[1][0]), abs(m[1] - zl[1][1])) <= 0.05
    beacons = scenario.load(TEN, ["sensing.mode=beacons"])
    assert RangeSensor(beacons).read(7, z, zl) == [()] * 10


def test_in_sensor_mode_only_what_is_sensed_is_avoided():
    sc = scenario.load(TWO)
    brain = make_brain(sc, 1)
    assert brain.peers == (2,) and brain.sensed == ()  # 6 m apart at the start
    brain.hear(Beacon(2, 0, Known(0, (2.6, 0.0), (0.0, 0.0))))  # agent 2, 0.4 m away
    brain.sense(0, (3.0, 0.0), (0.0, 0.0), ())  # ... but the sensor does not see it
    assert brain.command().beta == (0.0, 0.0)
    brain.sense(1, (3.0, 0.0), (0.0, 0.0), ((2, (2.6, 0.0)),))
    cmd = brain.command()
    assert cmd.beta != (0.0, 0.0) and brain.active_ids(cmd) == (2,)
    beacons = make_brain(scenario.load(TWO, ["sensing.mode=beacons"]), 1)
    beacons.hear(Beacon(2, 0, Known(0, (2.6, 0.0), (0.0, 0.0))))
    assert beacons.sensed is None and beacons.command().beta != (0.0, 0.0)


def test_in_sensor_mode_agents_hear_only_their_in_neighbours():
    sc = scenario.load(TEN)
    for a in sc.ids:
        n_i = {e.src for e in sc.edges if e.dst == a}
        assert set(sc.hears(a)) == n_i and set(make_brain(sc, a).peers) == n_i
        assert set(sc.heard_by(a)) == {e.dst for e in sc.edges if e.src == a}
    assert len(sc.beacon_links()) == len(sc.edges)
    everyone = scenario.load(TEN, ["sensing.mode=beacons"])
    assert len(everyone.beacon_links()) == 10 * 9


@pytest.mark.parametrize("config", [TWO, TEN], ids=["two", "ten"])
def test_at_zero_latency_both_modes_give_the_same_trajectory_bit_for_bit(config):
    a = simulator.simulate(scenario.load(config, ["sensing.mode=sensor"]))
    b = simulator.simulate(scenario.load(config, ["sensing.mode=beacons"]))
    assert a.same_as(b)
    assert np.array_equal(a.active, b.active) and np.array_equal(a.beta, b.beta)


def test_with_latency_the_modes_differ_and_the_sensor_routes_fewer_beacons():
    sc = scenario.load(TEN, ["scenario.duration=20", *LATENCY])
    be = scenario.load(TEN, ["scenario.duration=20", "sensing.mode=beacons", *LATENCY])
    a, b = simulator.simulate(sc), simulator.simulate(be)
    assert not a.same_as(b)
    # the beacons lost are counted on the links that exist: 16 edges against 90 pairs
    assert a.stats["lost"]["peer"] < b.stats["lost"]["peer"]
    assert a.stats["lost"] == sc.lost_counts() and b.stats["lost"] == be.lost_counts()


def test_a_range_below_D_is_warned_about_and_flagged_by_the_audit():
    sc = scenario.load(TWO, ["sensing.range=0.8"])
    assert any(w.startswith("sensing.range:") for w in sc.warnings)
    traj = simulator.simulate(sc)
    flags = {b["assumption"] for b in summarize(traj, sc)["audit"]["broken"]}
    assert "sensing_range_below_D" in flags
    noisy = scenario.load(TWO, ["sensing.noise=0.01"])
    flags = {b["assumption"] for b in audit(simulator.simulate(noisy), noisy, 0.9)["broken"]}
    assert "sensor_noise" in flags and "sensing_range_below_D" not in flags
    assert not scenario.load(TWO).warnings or all(
        not w.startswith("sensing") for w in scenario.load(TWO).warnings)


@pytest.mark.parametrize("override, needle", [
    ("sensing.range=-1", "sensing.range: must be a number > 0"),
    ("sensing.range=0", "sensing.range: must be a number > 0"),
    ('sensing.range="far"', "sensing.range: must be a number > 0"),
    ("sensing.mode=radar", 'sensing.mode: must be one of "sensor", "beacons"'),
    ("sensing.noise=-0.1", "sensing.noise: must be a number >= 0"),
    ("sensing.nope=1", "unknown key 'sensing.nope'"),
])
def test_bad_sensing_values_name_the_key(override, needle):
    with pytest.raises(scenario.ScenarioError) as info:
        scenario.load(TWO, [override])
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_a_bad_sensing_value_on_the_command_line_is_one_line_and_status_2(formation):
    r = formation("simulate", TWO, "--set", "sensing.mode=radar")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("formation: error: ") and "sensing.mode" in line


def test_the_shipped_swarm_scenarios_are_what_they_say():
    for n in (25, 50, 100):
        sc = scenario.load(CONFIGS / f"swarm_{n}.toml")
        assert sc.n == n and len(sc.edges) == 2 * n
        assert all(len(sc.hears(a)) == 2 for a in sc.ids)  # small in-degree
        assert not any(w.startswith("Assumption") for w in sc.warnings)  # 1, 2 and 3 hold
        assert sc.control.epsilon > 28.59  # above Theorem 2, so above Theorem 3 for any rho


def test_launch_refuses_more_agents_than_the_machine_holds_in_one_line(monkeypatch, capsys):
    from tools import cli
    from tools.launch import capacity

    n, why = capacity.max_agents()
    assert n > 100 and why  # this machine holds swarm_100
    monkeypatch.setattr(capacity, "AGENT_MB", 1e9)  # as if every agent needed a petabyte
    rc = cli.main(["launch", str(CONFIGS / "swarm_25.toml"), "--no-record"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "25 agents are more than this machine holds in one launch: at most 0" in err[0]
