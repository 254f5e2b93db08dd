"""No message can crash a process or poison a log (issue 24): every receiver goes through
``Window.receive`` (agent/protocol/window.py) and is fed every kind of garbage here, the
payloads that crashed the world, the recorder and ``formation report`` included
(tests/garbage.py). The same attack on a real closed launch, by an authenticated agent, is
the wire fuzzer's (tests/test_wire_fuzz.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from agent.memory_bus import MemoryNetwork
from agent.protocol import (
    REASONS,
    SCHEMAS,
    CommandMsg,
    Keys,
    ProtocolError,
    Report,
    Window,
    world_state,
)
from world import scenario
from world.node import WorldNode, WorldTiming, serve_run

from . import garbage as G
from .conftest import TWO, run_formation
from .loops import Loop
from .test_agent_loop import KEYS as AGENT_KEYS
from .test_agent_loop import Run
from .test_world_loop import KEYS, SHORT, World

STEPS = 5  # SHORT


def _every(keys: Keys, a: int = 1, o: int = 2, steps: int = STEPS):
    """(key, label, payload) of every garbage of tests/garbage.py, on the key it is for."""
    out = []
    for key, items in ((keys.cmd(a), G.for_cmd(a, o, steps)),
                       (keys.beacon(a), G.for_beacon(a, o, steps)),
                       (keys.hello(a), G.for_hello(a, o)),
                       (keys.report(a), G.for_report(a, o)),
                       (keys.status, G.for_status()),
                       (keys.sense(a), G.for_sense(a, o, steps))):
        out += [(key, label, p) for label, p in items]
    return out


def _window(keys=KEYS, overrides=SHORT) -> Window:
    return Window.of(scenario.load(TWO, list(overrides)).run_spec(), keys.run)


@pytest.mark.parametrize("key, label, payload", _every(KEYS),
                         ids=[f"{k.split('/')[2]}: {lb}" for k, lb, _ in _every(KEYS)])
def test_the_one_decoder_refuses_each_with_a_reason(key, label, payload):
    with pytest.raises(ProtocolError) as exc:
        _window().receive(key, payload)
    assert exc.value.reason in REASONS
    assert "\n" not in str(exc.value) and len(str(exc.value)) < 400  # one short line


def test_keys_that_are_not_the_runs_are_refused():
    w = _window()
    for key in ("formation/w/cmd/99", "formation/w/cmd/x", "formation/w/cmd/01",
                "formation/other/cmd/1", "formation/w/cmd/1/x", "formation/w/nothing",
                "elsewhere/w/cmd/1", "formation/w/cmd/\u0661"):
        with pytest.raises(ProtocolError):
            w.receive(key, CommandMsg(1, 0, 0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), False,
                                      ()).encode())


def _valid(keys: Keys) -> list[tuple[str, bytes]]:
    from agent.protocol import BeaconMsg, Hello, Sense, Status

    return [(keys.cmd(1), CommandMsg(1, 2, 7, (0.5, -0.5), (0.1, 0.2), (0.3, 0.4), True, (2,),
                                     1, ((2, 1),)).encode()),
            (keys.beacon(1), BeaconMsg(1, 2, 1, 7, (1.0, 2.0), (0.0, 0.0)).encode()),
            (keys.hello(1), Hello(1).encode()),
            (keys.sense(1), Sense(1, 2, 0.02, 7, (1.0, 1.0), (0.0, 0.0),
                                  ((2, (3.0, 3.0)),)).encode()),
            (keys.report(1), Report(1, 5, 5, ((2, 5),), 0).encode()),
            (keys.status, Status("running", 2, {"step": 2, "t": 0.02}).encode()),
            (keys.state, world_state(2, 0.02, [1, 2], [[0.0, 0.0], [1.0, 0.0]],
                                     [[0.0, 0.0]] * 2, [[0.0, 0.0]] * 2).encode())]


@settings(max_examples=400, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.sampled_from(_valid(KEYS)), st.data())
def test_mutations_of_valid_messages_are_messages_of_the_run_or_refused(valid, data):
    """A byte flipped, cut or inserted anywhere: the decoder answers with a message of the
    run (which re-encodes to the very bytes, so nothing else is kept) or a ProtocolError;
    nothing else escapes it."""
    key, payload = valid
    b = bytearray(payload)
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(("flip", "cut", "insert", "splice")))
        i = data.draw(st.integers(0, max(len(b) - 1, 0)))
        if op == "flip" and b:
            b[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del b[i:]
        elif op == "insert":
            b[i:i] = data.draw(st.binary(max_size=40))
        else:  # a JSON body spliced into a binary one and the reverse
            b[4:] = data.draw(st.sampled_from([p for _, p in _valid(KEYS)]))[4:]
    try:
        msg = _window().receive(key, bytes(b))
    except ProtocolError as exc:
        assert exc.reason in REASONS
        return
    if payload[3] not in (5, 7):  # JSON bodies re-encode with the same values, not bytes
        assert msg.encode() == bytes(b)


# --- the world -------------------------------------------------------------------------------


class _ServedWorld(World):
    """tests/test_world_loop.py's World, its node run as the world process runs it
    (``serve_run``: the summary, from the trajectory and the agents' final reports)."""

    def __init__(self, events: list[dict]) -> None:
        self.sc = scenario.load(TWO, SHORT)
        self.net = MemoryNetwork()
        self.agents = {a: self.net.bus(f"agent {a}") for a in self.sc.ids}
        self.senses = {a: b.channel(KEYS.sense(a)) for a, b in self.agents.items()}
        self.node = WorldNode(self.net.bus("world"), KEYS, self.sc, "lockstep", events.append,
                              # (long: the test sends much before each command, and
                              # the machine may be busy; only the agents' leaving is short)
                              timing=WorldTiming(start_timeout=30.0, step_timeout=30.0,
                                                 leave_timeout=0.5))
        self.loop = Loop(lambda: serve_run(self.node, events.append))


def _world_run(attack: bool):
    """A five-step lockstep run on the memory bus, the test playing both agents; ``attack``:
    every garbage of agent 1's cmd and report keys (and agent 2's report) before, during and
    after the steps, the final reports included. (summary, trajectory, what was sent)."""
    events: list[dict] = []
    w = _ServedWorld(events)
    loop = w.loop
    w.join_all()
    sent: dict[str, int] = {}
    pubs = {a: (w.agents[a].publisher(KEYS.cmd(a)), w.agents[a].publisher(KEYS.report(a)))
            for a in (1, 2)}

    def hostile(k: int) -> None:
        if not attack:
            return
        for key, _, payload in _every(KEYS):
            if key in (KEYS.cmd(1), KEYS.report(1)):
                pubs[1][key == KEYS.report(1)].put(payload)
                sent[key] = sent.get(key, 0) + 1
        for _, payload in G.for_report(2, 1)[k:k + 3]:
            pubs[2][1].put(payload)
            sent[KEYS.report(2)] = sent.get(KEYS.report(2), 0) + 1

    for k in range(STEPS):
        for a in (1, 2):
            assert w.sense(a).step == k
            if a == 1:
                hostile(k)
            w.command(a, k, (0.1 * k, 0.05 * a))
    counted = dict(sent)  # what the world reads before its last step ends
    for a in (1, 2):  # item 4: the genuine finals, then garbage ones
        pubs[a][1].put(Report(a, STEPS, STEPS, ((3 - a, STEPS),), 0).encode())
        hostile(STEPS)
    rc, summary = loop.join(10)
    assert rc == 0
    return summary, w.node.traj, (counted, sent), events


def test_the_world_counts_every_garbage_by_key_and_reason_and_runs_on_unchanged():
    """Issue 24, items 1, 3 and 4: a deeply nested REPORT, one whose delay entries lack their
    keys, finals with a string where a count goes: the world neither ends nor stops; its
    summary is there, counts each one by key and reason, and the run is the same."""
    clean, clean_traj, _, _ = _world_run(attack=False)
    summary, traj, (during, sent), events = _world_run(attack=True)
    assert np.array_equal(traj.z, clean_traj.z) and np.array_equal(traj.u, clean_traj.u)
    # every one sent before the last step, and of those after it what came before the end
    by_key = summary["malformed_by_key"]
    assert set(by_key) == set(during)
    assert all(during[k] <= by_key[k] <= sent[k] for k in by_key), (during, by_key, sent)
    assert summary["malformed_messages"] == sum(by_key.values())
    by_reason = summary["malformed_by_reason"]
    assert {k: sum(r.values()) for k, r in by_reason.items()} == by_key
    assert {r for d in by_reason.values() for r in d} <= set(REASONS)
    assert by_reason[KEYS.cmd(1)]["step"] >= 5 and by_reason[KEYS.report(1)]["form"] >= 5
    assert summary["deliveries"] == clean["deliveries"]  # from the genuine finals
    assert events[-1]["event"] == "done"


# --- an agent --------------------------------------------------------------------------------


def test_an_agent_counts_every_garbage_and_commands_as_if_none_came():
    """Agent 1 in beacons mode reads agent 2's beacons and hellos, its own sense and the
    status: all of their garbage is counted, and its command is the clean one."""
    from agent.brain import Beacon, Known, make_brain

    r = Run(["sensing.mode=beacons"])
    r.start()
    n = 0
    for key, items in ((AGENT_KEYS.beacon(2), G.for_beacon(2, 1, r.sc.steps)),
                       (AGENT_KEYS.hello(2), G.for_hello(2, 1)),
                       (AGENT_KEYS.sense(1), G.for_sense(1, 2, r.sc.steps)),
                       (AGENT_KEYS.status, G.for_status())):
        bus = r.world if key in (AGENT_KEYS.sense(1), AGENT_KEYS.status) else r.peer
        pub = bus.publisher(key)
        for _, payload in items:
            pub.put(payload)
            n += 1
    r.sense(0)
    r.beacon(0)
    cmd = r.command()
    clean = make_brain(r.sc, 1)
    clean.sense(0, (3.0, 0.0), (0.0, 0.0))
    clean.hear(Beacon(2, 0, Known(0, (-3.0, 0.0), (0.0, 0.0))))
    assert cmd.u == clean.command().u
    r.status("done")
    assert r.loop.join() == 0
    assert r.node.malformed == n, r.logs


# --- the recorder ----------------------------------------------------------------------------


def _strict(data: bytes):
    def no(name):
        raise AssertionError(f"{name} in a logged JSON message")
    return json.loads(data, parse_constant=no)


def test_the_recorder_keeps_the_runs_channels_clean_and_its_time_span(tmp_path):
    """Issue 24, items 2, 5 and 6: steps of 10^15 and 2^62, NaN in a REPORT, another agent's
    command on cmd/1, steps before and far beyond the run: none reaches the run's channels
    (so the writer does not overflow and the log holds the run); each is on /rejected and
    counted in the metadata. Read back with mcap's own reader and jsonschema."""
    import jsonschema

    from tools.log.recorder import LogWriter

    sc = scenario.load(TWO, SHORT)
    keys = Keys("r")
    w = LogWriter(tmp_path / "r.mcap", sc, run="r", mode="test")
    attack = [(key, p) for key, _, p in _every(keys, steps=sc.steps)]
    for k in range(sc.steps + 1):
        w.wire(keys.state, world_state(k, k * sc.dt, [1, 2], [[0.0, 0.0], [3.0, 0.0]],
                                       [[0.0, 0.0]] * 2, [[0.0, 0.0]] * 2).encode())
        for key, p in attack[k::sc.steps + 1]:
            assert w.wire(key, p) is None
    w.wire(keys.report(1), Report(1, 5, 5, (), 0).encode())
    stats = w.close()
    assert stats["undecoded"] == len(attack)
    with open(tmp_path / "r.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        msgs = list(reader.iter_messages())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    topics = {}
    for schema, ch, m in msgs:
        topics[ch.topic] = topics.get(ch.topic, 0) + 1
        if schema.encoding == "jsonschema":
            jsonschema.validate(_strict(m.data), json.loads(schema.data))
    assert topics["formation/r/state"] == sc.steps + 1
    assert topics["formation/r/report/1"] == 1
    assert topics["/rejected"] == len(attack)
    assert not any(t.startswith("formation/r/") and t.split("/")[2] in ("cmd", "beacon",
                   "hello", "sense", "status") for t in topics)
    span = max(m.log_time for _, _, m in msgs) - min(m.log_time for _, _, m in msgs)
    assert span <= sc.steps * sc.dt * 1e9 + 1
    assert int(meta["formation-lab-rejected"]["total"]) == len(attack)


# --- the log's readers: report, recover, replay ----------------------------------------------


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("insider") / "sim.mcap"
    r = run_formation("simulate", TWO, "--set", "scenario.duration=0.5", "--record", path)
    assert r.returncode == 0, r.stderr
    return path


def _poisoned(src, dst) -> int:
    """A copy of a whole log with what a recorder before issue 24 would have written on the
    run's channels (messages no receiver of the run took, JSON with NaN); how many."""
    from mcap.writer import Writer

    report = G.report_json(1)
    bad = {
        "formation.Report": [json.dumps(G.report_json(1, delays=[{"foo": 1}])),
                             json.dumps(G.report_json(1, senses="x")),
                             json.dumps(G.report_json(1, steps=float("nan"))),
                             "[" * 100_000, json.dumps({**report, "agent": 99})],
        "formation.Command": [json.dumps(CommandMsg(1, 10**15, 0, (0.0, 0.0), (0.0, 0.0),
                                                    (0.0, 0.0), False, ()).to_json()),
                              json.dumps(CommandMsg(2, 3, 0, (0.0, 0.0), (0.0, 0.0),
                                                    (0.0, 0.0), False, ()).to_json())],
        "formation.WorldState": [json.dumps(world_state(
            3, 0.03, [1, 2], [[float("nan"), 0.0], [0.0, 0.0]], [[0.0, 0.0]] * 2,
            [[0.0, 0.0]] * 2).to_json()), '{"step": "x"}'],
    }
    n = 0
    with open(src, "rb") as f, open(dst, "wb") as out:
        r = make_reader(f)
        summary = r.get_summary()
        w = Writer(out)
        w.start()
        for m in r.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        sids = {i: w.register_schema(s.name, s.encoding, s.data)
                for i, s in summary.schemas.items()}
        cids = {i: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id])
                for i, c in summary.channels.items()}
        run = next(c.topic for c in summary.channels.values()
                   if c.topic.startswith("formation/")).split("/")[1]
        keys = Keys(run)
        by_schema = {}
        for name, key in (("formation.Report", keys.report(1)),
                          ("formation.Command", keys.cmd(1)),
                          ("formation.WorldState", keys.state)):
            sid = w.register_schema(name, "jsonschema", json.dumps(SCHEMAS[name]).encode())
            by_schema[name] = w.register_channel(key, "json", sid)
        t0 = None
        for _, c, m in r.iter_messages(log_time_order=True):
            w.add_message(cids[c.id], m.log_time, m.data, m.publish_time, m.sequence)
            if t0 is None:
                t0 = m.log_time
                for name, texts in bad.items():
                    for text in texts:
                        w.add_message(by_schema[name], t0, text.encode(), t0, 0)
                        n += 1
        w.finish()
    return n


def test_report_recover_and_replay_skip_what_a_log_should_not_hold(sim_log, tmp_path):
    """A log written before the recorder checked messages (a REPORT with {"foo": 1} delays,
    "senses": "x", NaN, 100 KB of nesting, another agent's command, a step of 10^15, a NaN
    state): `formation report` and the report of its recovered copy exit 0 with the clean
    log's numbers and one line saying what was skipped; `formation recover` counts the
    states of the run; replay's messages are the clean log's."""
    from tools.log import reader as logread

    bad = tmp_path / "bad.mcap"
    n = _poisoned(sim_log, bad)
    clean = run_formation("report", sim_log, "--json")
    assert clean.returncode == 0, clean.stderr
    got = run_formation("report", bad, "--json")
    assert got.returncode == 0, got.stderr
    assert "Traceback" not in got.stderr
    assert f"{n} logged messages are not messages of the run" in got.stderr
    want, have = json.loads(clean.stdout), json.loads(got.stdout)
    for key in ("steps", "min_distance", "final_formation_error", "max_norm_u"):
        assert have[key] == want[key], key
    fixed = tmp_path / "fixed.mcap"
    r = run_formation("recover", bad, "--out", fixed)
    assert r.returncode == 0, r.stderr
    steps = want["steps"]
    assert f"({steps + 1} world states)" in r.stdout, r.stdout
    again = run_formation("report", fixed, "--json")
    assert again.returncode == 0 and "Traceback" not in again.stderr, again.stderr
    assert json.loads(again.stdout)["min_distance"] == want["min_distance"]
    assert list(logread.wire_messages(bad)) == list(logread.wire_messages(sim_log))
