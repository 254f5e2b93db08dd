"""Agent hosts (issue 20): several agents in one process over one Zenoh session.

``formation launch --agents-per-process K`` and ``formation agent --id A-B``. The real-process
tests (marked slow) launch real runs and compare them with the reference simulator bit for
bit, read the recorder's log back with mcap's own reader, spoof another host's keys in a
closed run, and SIGKILL a host; every process a test starts is stopped by its pid.
"""

from __future__ import annotations

import json
import os
import signal
import time
from collections import Counter

import pytest
from mcap.reader import make_reader

from agent.options import agent_ids, distinct_ids, host_principal, id_ranges
from tools.launch.hosts import partition, process_name
from tools.launch.security import SecurityError, secure_configs
from world import scenario, simulator
from world.trajectory import Trajectory

from . import procs
from .conftest import CONFIGS, TEN, run_formation

SWARM = CONFIGS / "swarm_25.toml"
LATENCY = [
    "latency.seed=3",
    "latency.sense.delay=0.02", "latency.sense.jitter=0.01", "latency.sense.loss=0.05",
    "latency.peer.delay=0.05", "latency.peer.jitter=0.03", "latency.peer.loss=0.1",
    "latency.actuate.delay=0.01", "latency.actuate.jitter=0.02", "latency.actuate.loss=0.05",
]


def sets(overrides):
    return [a for o in overrides for a in ("--set", o)]


# --- the pieces, without processes ---------------------------------------------------------


def test_ids_ranges_and_principals():
    assert agent_ids("3") == [3]
    assert agent_ids("0-4,7, 9-10") == [0, 1, 2, 3, 4, 7, 9, 10]
    assert id_ranges([9, 0, 1, 2, 7, 10]) == "0-2,7,9-10"
    assert host_principal([4]) == "agent-4"
    assert host_principal([3, 1, 2, 7]) == "host-1-3_7"
    assert distinct_ids("--id", [[0, 1], [2]]) == [0, 1, 2]
    with pytest.raises(Exception, match="agent 1 is given twice"):
        distinct_ids("--id", [[0, 1], [1, 2]])
    for bad in ("", "4-2", "-1", "x", "1,,2", str(2**32), "0-99999999"):
        with pytest.raises(Exception, match="expected an agent id"):
            agent_ids(bad)


def test_partition_in_the_scenarios_order():
    ids = [5, 1, 9, 2, 7]
    assert partition(ids, 1) == [[5], [1], [9], [2], [7]]
    assert partition(ids, 2) == [[5, 1], [9, 2], [7]]
    assert partition(ids, 5) == [ids]
    assert process_name([3]) == "agent 3" and process_name([0, 1, 2]) == "host of agents 0-2"
    with pytest.raises(ValueError):
        partition(ids, 0)


def _rules(acl: dict, principal: str) -> list[dict]:
    policy = next(p for p in acl["policies"] if p["id"] == principal)
    return [r for r in acl["rules"] if r["id"] in policy["rules"]]


def _grants(rules) -> set:
    return {(r["permission"], f, m, k) for r in rules for f in r["flows"]
            for m in r["messages"] for k in r["key_exprs"]}


def test_a_hosts_policy_is_exactly_its_agents_policies(tmp_path):
    ids = list(range(6))
    hears = {i: [(i + 1) % 6] for i in ids}
    sr = secure_configs("r", ids, hears, ["recorder"], tmp_path / "c",
                        hosts=[[0, 1, 2], [3, 4, 5]])
    acl = sr.world["access_control"]
    assert set(sr.hosts) == {"host-0-2", "host-3-5"}
    for name, members in (("host-0-2", [0, 1, 2]), ("host-3-5", [3, 4, 5])):
        mine = _grants(_rules(acl, name))
        assert mine == set().union(*(_grants(_rules(acl, f"agent-{i}")) for i in members))
        puts = {g[3] for g in mine if g[:3] == ("allow", "ingress", "put")}
        assert puts == {f"formation/r/{kind}/{i}" for i in members
                        for kind in ("hello", "beacon", "cmd", "report")}
        assert (tmp_path / "c" / f"{name}.json5").is_file()
        assert sr.of(name)["transport"]["auth"]["usrpwd"]["user"] == name
    with pytest.raises(SecurityError, match="both hold agent 2"):
        secure_configs("r", ids, hears, [], tmp_path / "d", hosts=[[0, 1, 2], [2, 3]])
    with pytest.raises(SecurityError, match="no agent 8"):
        secure_configs("r", ids, hears, [], tmp_path / "e", hosts=[[8, 9]])


# --- bad values on the command line: one line, status 2 --------------------------------------


def _one_line(r, *parts):
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for p in parts:
        assert p in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("k, says", [("0", "an integer >= 1"), ("-3", "an integer >= 1"),
                                     ("11", "more than the scenario's 10 agents"),
                                     ("x", "an integer >= 1")])
def test_bad_agents_per_process_is_one_line(k, says, tmp_path):
    r = run_formation("launch", TEN, "--agents-per-process", k, "--no-record", timeout=120)
    _one_line(r, "--agents-per-process", says)


def test_overlapping_host_lists_are_one_line(tmp_path):
    r = run_formation("agent", "--run", "r", "--id", "0-4", "--id", "4,5", timeout=60)
    _one_line(r, "--id", "agent 4 is given twice")
    r = run_formation("credentials", TEN, "--out", tmp_path / "c", "--host", "0-4",
                      "--host", "3-9", timeout=60)
    _one_line(r, "--host", "agent 3 is given twice")
    assert not (tmp_path / "c").exists()
    r = run_formation("credentials", TEN, "--out", tmp_path / "c", "--host", "8-12",
                      timeout=60)
    _one_line(r, "--host 8-12", "no agent 11")


# --- real runs -------------------------------------------------------------------------------


def launch(config, overrides, tmp_path, k, *extra):
    saved = tmp_path / f"k{k}.npz"
    r = run_formation("launch", config, *sets(overrides), "--agents-per-process", k,
                      "--save", saved, "--json", *extra, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout), saved


def same_as_reference(config, overrides, saved):
    reference = simulator.simulate(scenario.load(config, overrides))
    got = Trajectory.load(saved)
    assert got.same_as(reference), "the packed run differs from the reference"
    return reference


@pytest.mark.slow
@pytest.mark.parametrize("config, k, extra", [
    (TEN, 3, []), (TEN, 10, []),
    (TEN, 3, LATENCY), (TEN, 10, [*LATENCY, "sensing.mode=beacons"]),
    (SWARM, 25, LATENCY),
], ids=["ten-k3", "ten-k10", "ten-k3-latency", "ten-k10-latency-beacons", "swarm25-k25-latency"])
def test_a_packed_lockstep_launch_is_the_reference_bit_for_bit(config, k, extra, tmp_path):
    overrides = [f"scenario.duration={2 if config == SWARM else 4}", *extra]
    summary, saved = launch(config, overrides, tmp_path, k, "--no-record")
    reference = same_as_reference(config, overrides, saved)
    sc = scenario.load(config, overrides)
    # the hosts were what was asked: ceil(N / K) agent processes, K agents each
    pids = Counter(summary["processes"]["agents"].values())
    assert len(pids) == -(-sc.n // k) and max(pids.values()) == k
    assert set(summary["processes"]["agents"]) == {str(a) for a in sc.ids}
    # every beacon that crossed Zenoh was counted where it was received, inside hosts too
    assert summary["malformed_messages"] == 0
    if extra:
        assert summary["messages_lost"]["peer"] > 0
        plain = simulator.simulate(scenario.load(config, overrides[:1]))
        assert not plain.same_as(reference)  # the latency mattered: the comparison could fail


def _channels(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return Counter(ch.topic for _, ch, _ in reader.iter_messages())


@pytest.mark.slow
def test_a_packed_runs_log_has_the_channels_and_counts_of_an_unpacked_one(tmp_path):
    overrides = ["scenario.duration=2"]
    logs = {}
    for k in (1, 5):
        summary, _ = launch(TEN, overrides, tmp_path, k, "--record", tmp_path / f"k{k}.mcap")
        logs[k] = {t.replace(summary["run"], "RUN"): n
                   for t, n in _channels(tmp_path / f"k{k}.mcap").items()}
    assert set(logs[1]) == set(logs[5])
    # hellos go on until the run starts, and the world's progress (status) comes every half
    # second of wall-clock time: their counts are the machine's pace, not the hosting's
    timed = [t for t in logs[1] if "/hello/" in t or t.endswith("/status")]
    assert all(logs[5][t] >= 1 for t in timed)
    assert {t: n for t, n in logs[5].items() if t not in timed} == \
        {t: n for t, n in logs[1].items() if t not in timed}
    assert logs[5]["formation/RUN/beacon/3"] == 200


@pytest.mark.slow
def test_sigkill_of_a_host_names_its_agents_and_leaves_nothing():
    launcher = procs.start("launch", TEN, "--agents-per-process", "5", "--json", "--no-record")
    try:
        found = procs.run_processes(launcher, 10)
        assert len(set(found["agents"].values())) == 2
        procs.wait_step(found, min_step=20)
        os.kill(found["agents"][7], signal.SIGKILL)
        killed = time.monotonic()
        out, err = launcher.communicate(timeout=60)
        elapsed = time.monotonic() - killed
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 1, err
    assert elapsed < 15, elapsed
    assert "host of agents 6-10" in err and "SIGKILL" in err, err
    assert "Traceback" not in err and out == ""
    assert not any(procs.alive(p) for p in [found["world"], *found["agents"].values()])


@pytest.mark.slow
def test_a_host_cannot_put_another_hosts_agents_keys(tmp_path):
    """A closed run of ten agents, five to a process. While it runs, a rogue session with
    the first host's own credentials (as a compromised host would have) publishes commands
    of agent 7, which the second host runs: plausible ones, for steps to come, that would
    steer agent 7 if the world took them, and beacons and senses of agent 7. The world drops
    them (its ACL: a host may put exactly its agents' keys), so the run is the reference bit
    for bit and nothing malformed reached anyone; the rogue's own allowed put (hello/1) does
    reach a listener, so its session really sends."""
    import zenoh

    from agent.protocol import BeaconMsg, CommandMsg, Hello, Keys, Sense

    overrides = ["scenario.duration=6"]
    saved = tmp_path / "run.npz"
    launcher = procs.start("launch", TEN, *sets(overrides), "--agents-per-process", "5",
                           "--save", saved, "--json", "--no-record")
    try:
        found = procs.run_processes(launcher, 10)
        creds, keys = found["credentials"], Keys(found["run"])
        assert creds is not None and os.path.isfile(os.path.join(creds, "host-1-5.json5"))
        k = procs.wait_step(found, min_step=5)
        seen = []
        listener = zenoh.open(procs.client_config(found["endpoint"], creds, "recorder"))
        rogue = zenoh.open(procs.client_config(found["endpoint"], creds, "host-1-5"))
        try:
            listener.declare_subscriber(f"formation/{found['run']}/**",
                                        lambda s: seen.append(str(s.key_expr)))
            pubs = {key: rogue.declare_publisher(key, express=True)
                    for key in (keys.cmd(7), keys.beacon(7), keys.sense(7), keys.hello(1))}
            procs.wait_for(lambda: all(p.matching_status.matching for p in pubs.values()),
                           10, "subscribers the rogue's client sees")
            for step in range(k + 20, k + 120):
                pubs[keys.cmd(7)].put(CommandMsg(7, step, 0, (5.0, 5.0), (5.0, 5.0),
                                                 (0.0, 0.0), False, (), step).encode())
                pubs[keys.beacon(7)].put(BeaconMsg(7, step, step, 0, (9.0, 9.0),
                                                   (0.0, 0.0)).encode())
                pubs[keys.sense(7)].put(Sense(7, step, step * 0.01, 0, (9.0, 9.0),
                                              (0.0, 0.0)).encode())
            def fence():  # allowed, so it arrives (the first put of a key may not: again)
                pubs[keys.hello(1)].put(Hello(1).encode())
                return keys.hello(1) in seen

            procs.wait_for(fence, 20, "the rogue's allowed hello", interval=0.2)
        finally:
            rogue.close()
            listener.close()
        out, err = launcher.communicate(timeout=300)
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    summary = json.loads(out)
    assert summary["malformed_messages"] == 0
    same_as_reference(TEN, overrides, saved)


# --- realtime: what the cores can carry, said before the run starts ---------------------------


def test_realtime_advice_names_a_packing_that_fits():
    from tools.launch.capacity import realtime_advice, realtime_cores

    assert realtime_cores(50, 25, 0.01) < realtime_cores(50, 1, 0.01) / 2
    assert realtime_advice(10, 1, 0.01, 2) is None  # ten agents fit two cores
    said = realtime_advice(25, 1, 0.01, 2)
    k = int(said.split("--agents-per-process ")[1].split()[0])
    assert realtime_cores(25, k, 0.01) <= 1.5 < realtime_cores(25, k - 1, 0.01)
    assert "one process per agent need about" in said and "this machine has 2" in said
    assert "no packing fits" in realtime_advice(100, 1, 0.01, 2)
    assert realtime_advice(100, 1, 0.01, 64) is None
    assert realtime_advice(50, 1, 0.1, 2) is None  # at 10 Hz it fits


def test_launch_says_before_it_starts_when_the_cores_cannot_carry_realtime(tmp_path):
    """On one CPU (the launcher's affinity), a realtime swarm_25 launch says so and what K
    would do, before anything starts: here the run then stops at a log already there."""
    log = tmp_path / "there.mcap"
    log.write_bytes(b"x")

    from tools.launch.capacity import realtime_advice

    cpus = set(sorted(os.sched_getaffinity(0))[:2])  # two CPUs, or the one there is

    def few_cpus():
        os.sched_setaffinity(0, cpus)

    r = run_formation("launch", SWARM, "--mode", "realtime", "--record", log, timeout=120,
                      preexec_fn=few_cpus)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    warning = next(line for line in lines if "realtime at 100 Hz" in line)
    assert warning == f"formation: warning: {realtime_advice(25, 1, 0.01, len(cpus))}"
    assert "25 agents at one process per agent need about" in warning
    assert f"this machine has {len(cpus)}" in warning
    assert ("--agents-per-process 7" if len(cpus) == 2 else "no packing fits") in warning
    assert lines.index(warning) < len(lines) - 1 and "--record" in lines[-1]
    r = run_formation("launch", SWARM, "--record", log, timeout=120, preexec_fn=few_cpus)
    assert r.returncode == 2 and "realtime at" not in r.stderr  # lockstep: nothing to say


@pytest.mark.slow
def test_hosts_started_by_hand_share_a_run_and_an_overlap_is_refused(tmp_path):
    """An open run by hand: the world, a host of agents 1-5; a second host asking for 5-10
    is refused (one line, status 2: agent 5 is taken) and leaves the run as it was; a host
    of 6-10 then completes it, and the run is the reference bit for bit."""
    from agent.zenoh_bus import free_port, loopback

    endpoint, saved = loopback(free_port()), tmp_path / "run.npz"
    overrides = ["scenario.duration=3"]
    world = procs.start("world", TEN, *sets(overrides), "--run", "byhand", "--listen", endpoint,
                        "--events", "--save", saved)
    started = []
    try:
        procs.wait_for(lambda: '"listening"' in world.stdout.readline(), 60, "the world")
        first = procs.start("agent", "--run", "byhand", "--id", "1-5", "--connect", endpoint)
        started.append(first)
        procs.wait_for(lambda: procs.cmdline(first.pid) and _declared(endpoint, 5), 60,
                       "agents 1-5 declared")
        clash = procs.start("agent", "--run", "byhand", "--id", "5-10", "--connect", endpoint)
        started.append(clash)
        _, err = clash.communicate(timeout=60)
        assert clash.returncode == 2, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "agent 5 of run 'byhand' is already taking part" in lines[0]
        second = procs.start("agent", "--run", "byhand", "--id", "6-10", "--connect", endpoint)
        started.append(second)
        for host in (first, second):
            _, err = host.communicate(timeout=120)
            assert host.returncode == 0, err
        world.communicate(timeout=60)
        assert world.returncode == 0
    finally:
        for p in [*started, world]:
            procs.stop(p)
    same_as_reference(TEN, overrides, saved)


def _declared(endpoint: str, n: int) -> bool:
    import zenoh

    with zenoh.open(procs.client_config(endpoint)) as s:
        return len([r for r in s.liveliness().get("formation/byhand/alive/agent/*",
                                                  timeout=2.0) if r.ok is not None]) >= n


@pytest.mark.slow
def test_ctrl_c_of_a_packed_launch_stops_everything():
    launcher = procs.start("launch", TEN, "--agents-per-process", "5", "--json", "--no-record")
    try:
        found = procs.run_processes(launcher, 10)
        procs.wait_step(found, min_step=20)
        os.kill(launcher.pid, signal.SIGINT)
        sent = time.monotonic()
        _, err = launcher.communicate(timeout=30)
        every = [found["world"], *found["agents"].values()]
        procs.wait_for(lambda: not any(procs.alive(p) for p in every), 5.0,
                       "every child to exit")
        elapsed = time.monotonic() - sent
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 130, err
    assert elapsed < 5, elapsed


@pytest.mark.slow
def test_sigterm_of_a_host_unwinds_it_at_once_with_one_line(tmp_path):
    """A host's main thread waits on its agents' threads, not on a channel: SIGTERM must
    still end it at once, and the threads it leaves, blocked in their receives as the
    session closes under them, must say nothing: one line, status 130."""
    from agent.zenoh_bus import free_port, loopback

    endpoint = loopback(free_port())
    world = procs.start("world", TEN, "--run", "term", "--listen", endpoint, "--events")
    host = None
    try:
        procs.wait_for(lambda: '"listening"' in world.stdout.readline(), 60, "the world")
        host = procs.start("agent", "--run", "term", "--id", "1-10", "--connect", endpoint)
        procs.wait_running(endpoint, "term", min_step=20)
        os.kill(host.pid, signal.SIGTERM)
        sent = time.monotonic()
        _, err = host.communicate(timeout=30)
        elapsed = time.monotonic() - sent
    finally:
        for p in (host, world):
            if p is not None:
                procs.stop(p)
    assert host.returncode == 130, err
    assert err.strip().splitlines() == ["formation: interrupted"], err
    assert elapsed < 2, elapsed


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["sensor", "beacons"])
def test_a_packed_realtime_launch_runs_on_the_wall_clock(mode):
    """Realtime, five agents a process: the run completes on the wall clock, no agent dies,
    and every agent's beacons reached the agents that hear it, inside hosts and across them
    (in beacons mode each agent hears its own beacon back through its host's session and
    must not count it, as a peer's or as malformed)."""
    r = run_formation("launch", TEN, "--mode", "realtime", "--agents-per-process", "5",
                      "--set", "scenario.duration=3", "--set", f"sensing.mode={mode}",
                      "--json", "--no-record", timeout=120)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["mode"] == "realtime" and s["steps"] == 300 and s["wall_time"] >= 2.9
    assert s["realtime"]["dead_agents"] == {}
    assert s["malformed_messages"] == 0 and not s.get("malformed_at_agents")
    sc = scenario.load(TEN, [f"sensing.mode={mode}"])
    heard = s["deliveries"]["beacons_by_receiver"]
    for a in sc.ids:
        assert {int(j) for j in heard[str(a)]} == set(sc.hears(a)), a
        assert all(n > 0 for n in heard[str(a)].values()), (a, heard[str(a)])


@pytest.mark.slow
def test_a_dead_host_is_its_agents_deaths_in_a_realtime_run():
    """Realtime, five agents a process: SIGKILL of the host of agents 6-10 is each of its
    agents' death (the world integrates each with zero input from then on, and says which),
    the other host's agents live on, and the launcher names the host by its agents."""
    launcher = procs.start("launch", TEN, "--mode", "realtime", "--agents-per-process", "5",
                           "--set", "scenario.duration=5", "--json", "--no-record")
    try:
        found = procs.run_processes(launcher, 10)
        procs.wait_step(found, min_step=100)
        os.kill(found["agents"][8], signal.SIGKILL)
        out, err = launcher.communicate(timeout=60)
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    assert "host of agents 6-10" in err and "each of its agents with zero input" in err, err
    s = json.loads(out)
    assert s["steps"] == 500
    dead = s["realtime"]["dead_agents"]
    assert sorted(map(int, dead)) == [6, 7, 8, 9, 10], dead
    assert all(step >= 100 for step in dead.values())
