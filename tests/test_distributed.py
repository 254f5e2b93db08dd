"""The distributed runtime with real processes and real Zenoh sessions on loopback (issue 3).

Each test starts ``formation launch`` (or the world and agents by hand), waits for readiness
through /proc and through the world's status on Zenoh, and stops every process it started by
its pid.
"""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest

from world import scenario, simulator
from world.trajectory import Trajectory

from . import procs
from .conftest import CONFIGS, TEN, TWO, run_formation

pytestmark = pytest.mark.slow  # real processes and real Zenoh sessions

LATENCY = [
    "latency.seed=7",
    "latency.sense.delay=0.02", "latency.sense.jitter=0.01", "latency.sense.loss=0.05",
    "latency.peer.delay=0.05", "latency.peer.jitter=0.03", "latency.peer.loss=0.1",
    "latency.actuate.delay=0.01", "latency.actuate.jitter=0.02", "latency.actuate.loss=0.05",
]


def sets(overrides):
    out = []
    for o in overrides:
        out += ["--set", o]
    return out


def launch_and_compare(config, overrides, tmp_path, name="run"):
    saved = tmp_path / f"{name}.npz"
    r = run_formation("launch", config, *sets(overrides), "--save", saved, "--json",
                      "--no-record", timeout=600)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    return summary, compare(config, overrides, saved)


def compare(config, overrides, saved):
    sc = scenario.load(config, overrides)
    reference = simulator.simulate(sc)
    distributed = Trajectory.load(saved)
    assert distributed.same_as(reference), "distributed run differs from the reference"
    assert np.array_equal(distributed.active, reference.active)
    assert np.array_equal(distributed.amax, reference.amax)
    assert np.array_equal(distributed.beta, reference.beta)
    return reference


def test_lockstep_two_agents_is_bit_identical_to_the_reference(tmp_path):
    summary, _ = launch_and_compare(TWO, [], tmp_path)
    assert summary["mode"] == "lockstep" and summary["collisions"] == []
    assert summary["converged"]


def test_lockstep_ten_agents_is_bit_identical_to_the_reference(ten_launch):
    # the shared launch records too: the recorder must not change the run
    compare(TEN, [], ten_launch["npz"])
    summary = ten_launch["summary"]
    assert summary["mode"] == "lockstep" and summary["collisions"] == []
    assert summary["converged"]
    # sensor mode (the default): beacons only along the graph, counted where received
    sc = scenario.load(TEN)
    got = summary["deliveries"]
    assert got["per_step"] == sc.n + len(sc.edges) + sc.n == 36
    for a in sc.ids:
        senders = {int(j) for j in got["beacons_by_receiver"][str(a)]}
        assert senders == {e.src for e in sc.edges if e.dst == a}


SWARM = CONFIGS / "swarm_25.toml"


@pytest.mark.parametrize("mode", ["sensor", "beacons"])
@pytest.mark.parametrize("config, duration", [(TWO, 30), (TEN, 20), (SWARM, 3)],
                         ids=["two", "ten", "swarm25"])
def test_lockstep_with_latency_is_bit_identical(config, duration, mode, tmp_path):
    overrides = [f"scenario.duration={duration}", f"sensing.mode={mode}", *LATENCY]
    summary, reference = launch_and_compare(config, overrides, tmp_path)
    lost = summary["messages_lost"]
    assert lost["sense"] > 0 and lost["peer"] > 0 and lost["actuate"] > 0
    # the latency really changed the run, so the comparison above could have failed
    plain = simulator.simulate(scenario.load(config, overrides[:2]))
    assert not plain.same_as(reference)


def test_a_swarm_of_a_hundred_launches_runs_and_leaves_nothing(tmp_path):
    """swarm_100 in lockstep for a few seconds of sim time: 101 processes up, the run equal to
    the reference, nothing left running."""
    config = CONFIGS / "swarm_100.toml"
    launcher = procs.start("launch", config, "--set", "scenario.duration=1", "--save",
                           tmp_path / "s.npz", "--json", "--no-record")
    try:
        found = procs.run_processes(launcher, 100, timeout=120)
        pids = {found["world"], *found["agents"].values()}
        out, err = launcher.communicate(timeout=600)
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    assert json.loads(out)["deliveries"]["per_step"] == 100 + 200 + 100
    compare(config, ["scenario.duration=1"], tmp_path / "s.npz")
    assert not any(procs.alive(p) for p in pids)


def test_each_agent_is_its_own_process_fed_only_by_zenoh(tmp_path):
    launcher = procs.start("launch", TEN, "--set", "scenario.duration=20", "--json",
                           "--no-record")
    try:
        found = procs.run_processes(launcher, 10)
        pids = {found["world"], *found["agents"].values()}
        assert len(pids) == 11  # N + 1 distinct processes
        for a, pid in found["agents"].items():
            args = procs.cmdline(pid)
            # an agent gets nothing but the run id, its id, where to connect and its run's
            # credentials: it learns the scenario from the world over Zenoh, and its peers
            # from liveliness
            got = args[args.index("-m") + 1:]
            assert got[:-2] == [
                "agent", "--run", found["run"], "--id", str(a), "--connect", found["endpoint"],
                "--wait", "60.0"]
            assert got[-2] == "--credentials" and os.path.isdir(got[-1])
            assert not any(arg.endswith(".toml") for arg in args)
        assert found["endpoint"].startswith("tcp/127.0.0.1:")
        out, err = launcher.communicate(timeout=300)
        assert launcher.returncode == 0, err
        summary = json.loads(out)
        assert summary["processes"]["world"] == found["world"]
        assert {int(k): v for k, v in summary["processes"]["agents"].items()} == found["agents"]
        assert not any(procs.alive(p) for p in pids)
    finally:
        procs.stop(launcher)


def test_two_launches_at_once_are_independent(tmp_path):
    a = procs.start("launch", TWO, "--save", tmp_path / "a.npz", "--json", "--no-record")
    b = procs.start("launch", TWO, "--method", "rpa", "--save", tmp_path / "b.npz", "--json",
                    "--no-record")
    try:
        out_a, err_a = a.communicate(timeout=300)
        out_b, err_b = b.communicate(timeout=300)
    finally:
        procs.stop(a)
        procs.stop(b)
    assert a.returncode == 0, err_a
    assert b.returncode == 0, err_b
    assert json.loads(out_a)["run"] != json.loads(out_b)["run"]
    ref_a = simulator.simulate(scenario.load(TWO))
    ref_b = simulator.simulate(scenario.load(TWO, method="rpa"))
    assert Trajectory.load(tmp_path / "a.npz").same_as(ref_a)
    assert Trajectory.load(tmp_path / "b.npz").same_as(ref_b)
    assert json.loads(out_a)["converged"] and not json.loads(out_b)["converged"]


def test_sigkill_of_an_agent_ends_a_lockstep_run():
    launcher = procs.start("launch", TEN, "--json", "--no-record")
    try:
        found = procs.run_processes(launcher, 10)
        procs.wait_step(found, min_step=50)
        os.kill(found["agents"][3], signal.SIGKILL)
        killed = time.monotonic()
        out, err = launcher.communicate(timeout=30)
        elapsed = time.monotonic() - killed
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 1
    assert elapsed < 10, elapsed
    assert "agent 3" in err and "SIGKILL" in err, err
    assert "Traceback" not in err
    assert out == ""
    every = [found["world"], *found["agents"].values()]
    assert not any(procs.alive(p) for p in every)


def test_ctrl_c_of_the_launcher_stops_everything():
    launcher = procs.start("launch", TEN, "--json", "--no-record")
    try:
        found = procs.run_processes(launcher, 10)
        procs.wait_step(found, min_step=20)
        os.kill(launcher.pid, signal.SIGINT)
        sent = time.monotonic()
        launcher.communicate(timeout=30)
        every = [found["world"], *found["agents"].values()]
        procs.wait_for(lambda: not any(procs.alive(p) for p in every), 5.0,
                       "every child to exit")
        elapsed = time.monotonic() - sent
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 130
    assert elapsed < 5, elapsed


def test_agents_exit_by_themselves_when_the_world_dies(tmp_path):
    from agent.zenoh_bus import free_port, loopback

    endpoint = loopback(free_port())
    run = "orphans"
    world = procs.start_module("world", TWO, "--run", run, "--listen", endpoint)
    agents = [procs.start_module("agent", "--run", run, "--id", str(a), "--connect", endpoint)
              for a in (1, 2)]
    try:
        procs.wait_running(endpoint, run, min_step=10)
        os.kill(world.pid, signal.SIGKILL)
        world.communicate(timeout=10)
        for ag in agents:
            _, err = ag.communicate(timeout=10)
            assert ag.returncode == 1
            assert "the world left the run" in err, err
    finally:
        for p in [world, *agents]:
            procs.stop(p)


def test_realtime_ten_agents_at_100_hz_reports_deadlines():
    r = run_formation("launch", TEN, "--mode", "realtime", "--set", "scenario.duration=5",
                      "--json", "--no-record", timeout=120)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["mode"] == "realtime" and s["steps"] == 500 and s["dt"] == 0.01
    rt = s["realtime"]
    assert set(rt) == {"missed_deadline", "late_commands", "overruns", "dead_agents"}
    assert 0 <= rt["missed_deadline"] <= 500 * 10
    assert rt["dead_agents"] == {}
    # it ran on the wall clock: 5 s of sim time cannot take much less than 5 s
    assert s["wall_time"] >= 4.9


def test_realtime_run_goes_on_without_a_dead_agent():
    launcher = procs.start("launch", TWO, "--mode", "realtime", "--set", "scenario.duration=6",
                           "--json", "--no-record")
    try:
        found = procs.run_processes(launcher, 2)
        procs.wait_step(found, min_step=100)
        os.kill(found["agents"][2], signal.SIGKILL)
        out, err = launcher.communicate(timeout=60)
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    assert "agent 2" in err and "zero input" in err
    s = json.loads(out)
    assert s["steps"] == 600
    assert list(s["realtime"]["dead_agents"]) == ["2"]
    assert s["realtime"]["dead_agents"]["2"] >= 100


def test_garbage_on_the_run_keys_changes_nothing(tmp_path):
    import zenoh

    from agent.protocol import Keys

    saved = tmp_path / "g.npz"
    launcher = procs.start("launch", TWO, "--save", saved, "--json", "--no-record", "--insecure")
    try:
        found = procs.run_processes(launcher, 2)
        keys = Keys(found["run"])
        garbage = [b"", b"\x00", b"FL\x01\x03" + b"\xff" * 7, b"FL\x09\x01" + b"\x00" * 48,
                   b"not a message at all", b"FL\x01\x04" + b"\x00" * 80,
                   json.dumps({"state": "done"}).encode()]
        targets = [keys.beacon(1), keys.beacon(2), keys.beacon(99), keys.beacon("x"),
                   keys.cmd(1), keys.cmd(2), keys.sense(1), keys.sense(2), keys.status]
        with zenoh.open(procs.client_config(found["endpoint"])) as session:
            procs.wait_step(found, min_step=1)
            for _ in range(3):
                for key in targets:
                    for payload in garbage:
                        session.put(key, payload)
                time.sleep(0.05)
        out, err = launcher.communicate(timeout=120)
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    summary = json.loads(out)
    assert summary["malformed_messages"] > 0  # the world saw the garbage and counted it
    assert Trajectory.load(saved).same_as(simulator.simulate(scenario.load(TWO)))


def test_zenoh_config_files_for_world_and_agents(tmp_path):
    from agent.zenoh_bus import free_port, loopback

    endpoint = loopback(free_port())
    world_conf = tmp_path / "world.json5"
    no_multicast = "scouting: { multicast: { enabled: false } }"
    world_conf.write_text("{ // Zenoh's own format\n"
                          f'  listen: {{ endpoints: ["{endpoint}"] }},\n  {no_multicast} }}\n')
    agent_conf = tmp_path / "agent.json5"
    agent_conf.write_text(f'{{ connect: {{ endpoints: ["{endpoint}"] }}, {no_multicast} }}\n')
    run = "withconf"
    world = procs.start_module("world", TWO, "--run", run, "--zenoh-config", world_conf,
                               "--set", "scenario.duration=1", "--json")
    agents = [procs.start_module("agent", "--run", run, "--id", str(a), "--zenoh-config",
                                 agent_conf) for a in (1, 2)]
    try:
        out, err = world.communicate(timeout=60)
        assert world.returncode == 0, err
        assert json.loads(out)["steps"] == 100
        for ag in agents:
            ag.communicate(timeout=10)
            assert ag.returncode == 0
    finally:
        for p in [world, *agents]:
            procs.stop(p)


def test_bad_zenoh_config_is_one_line(tmp_path, formation):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ this is not json5 ")
    for args in (["world", TWO, "--zenoh-config", bad],
                 ["agent", "--run", "x", "--id", "1", "--zenoh-config", bad]):
        r = formation(*args)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "--zenoh-config" in lines[0] and str(bad) in lines[0]
