"""The wire protocol: every message round-trips exactly, and garbage is refused cleanly."""

from __future__ import annotations

import json
import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent import protocol
from agent.protocol import (
    BeaconMsg,
    CommandMsg,
    Hello,
    Keys,
    ProtocolError,
    Report,
    Sense,
    Status,
    WorldState,
    world_state,
)

TRICKY = (0.1, -0.0, 5e-324, 1.7976931348623157e308, -1 / 3, math.pi)

MESSAGES = [
    (Sense(3, 17, 0.17, 123456789, (0.1, -0.0), (5e-324, 1.7976931348623157e308)), 4 + 62),
    (Sense(3, 17, 0.17, -1, (0.1, 0.2), (0.0, 0.0), ((2, (-1 / 3, math.pi)), (9, (0.0, -0.0)))),
     4 + 62 + 2 * 20),
    (Hello(9), 4 + 4),
    (BeaconMsg(2, 5, 4, 2**62, (-1 / 3, math.pi), (0.0, 2.5)), 4 + 60),
    (BeaconMsg(2, 5, -1, 0, (3.0, 0.0), (0.0, 0.0)), 4 + 60),
    (CommandMsg(1, 99, 7, (2.0, -1.5), (0.3, 0.4), (1.7, -1.9), True, (2, 7, 10)), 4 + 81 + 12),
    (CommandMsg(4, 0, 0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), False, ()), 4 + 81),
    (CommandMsg(4, 8, 0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), False, (3,), 6, ((3, 5), (5, -1))),
     4 + 81 + 4 + 2 * 12),
    (world_state(7, 0.07, (1, 5), [[0.1, -0.0], [3.0, 2.0]], [[0.0, 1e-300], [-1.0, 0.5]],
                 [[2.0, -2.0], [0.0, 0.0]], [6, -2]), 4 + 18 + 2 * 60),
    (WorldState(0, 0.0, ()), 4 + 18),
    (Status("running", 12, {"t": 0.12, "min_distance": 0.8557799216932837}), None),
    (Status("error", 3, {"error": "agent 3 left"}), None),
    (Report(4, 100, 100, ((2, 100), (7, 99)), 3), None),
    (Report(4, 0, 0, (), 0, ({"channel": "peer", "from": 2, "count": 3, "p50": 1e-4,
                               "p95": 2e-4, "p99": 3e-4, "max": 4e-4, "late": 0},)), None),
]


@pytest.mark.parametrize("msg, size", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(msg, size):
    data = msg.encode()
    assert data[:4] == b"FL" + bytes([protocol.VERSION, protocol.kind_of(data)])
    if size is not None:
        assert len(data) == size  # the sizes docs/protocol.md states
    back = type(msg).decode(data)
    assert back == msg
    # bit-exact floats, including -0.0 and subnormals
    for a, b in zip(_floats(msg), _floats(back), strict=True):
        assert struct.pack("<d", a) == struct.pack("<d", b)


def _floats(msg):
    out = []
    for v in vars(msg).values():
        if isinstance(v, float):
            out.append(v)
        elif isinstance(v, tuple):
            for x in v:
                if isinstance(x, float):
                    out.append(x)
                elif hasattr(x, "__dataclass_fields__"):
                    out.extend(_floats(x))
    return out


finite = st.floats(allow_nan=False, allow_infinity=False)


@given(st.integers(0, 2**32 - 1), st.integers(-1, 2**62), finite, finite, finite, finite)
def test_beacon_round_trip_property(agent, step, x, y, vx, vy):
    msg = BeaconMsg(agent, max(step, 0), step, step, (x, y), (vx, vy))
    assert BeaconMsg.decode(msg.encode()) == msg


@pytest.mark.parametrize("payload", [
    b"", b"F", b"FL\x02", b"XX\x02\x01" + b"\x00" * 62, b"FL\x01\x01" + b"\x00" * 62,
    b"FL\x02\x01" + b"\x00" * 61, b"FL\x02\x01" + b"\x00" * 63, b"FL\x02\x03" + b"\x00" * 62,
    b"FL\x02\x01" + b"\x00" * 60 + b"\x01\x00",  # says one reading, holds none
])
def test_bad_sense_payloads_raise_protocol_error(payload):
    with pytest.raises(ProtocolError):
        Sense.decode(payload)


def test_bad_command_and_status_payloads():
    good = CommandMsg(1, 2, 0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), False, (3,)).encode()
    amax_at = 4 + 4 + 8 + 8 + 48
    for bad in (good[:-1], good + b"\x00", good[:amax_at] + b"\x05" + good[amax_at + 1:]):
        with pytest.raises(ProtocolError):
            CommandMsg.decode(bad)
    for bad in (b"FL\x02\x05{", b"FL\x02\x05" + b'{"state": "weird", "step": 1, "info": {}}',
                b"FL\x02\x05" + b"\xff\xfe"):
        with pytest.raises(ProtocolError):
            Status.decode(bad)


def test_keys_are_under_the_run():
    k = Keys("demo-1")
    assert k.sense(3) == "formation/demo-1/sense/3"
    assert k.beacon("*") == "formation/demo-1/beacon/*"
    assert k.cmd(10) == "formation/demo-1/cmd/10"
    assert k.agent_alive(2) == "formation/demo-1/alive/agent/2"
    assert k.agent_ready(2) == "formation/demo-1/ready/agent/2"
    assert k.world_alive == "formation/demo-1/alive/world"
    assert k.hello(4) == "formation/demo-1/hello/4"
    assert k.state == "formation/demo-1/state"
    assert protocol.agent_of(k.beacon(12)) == 12
    with pytest.raises(ProtocolError):
        protocol.agent_of(k.status)
    for bad in ("a/b", "", "x*", "sp ace"):
        with pytest.raises(ProtocolError):
            Keys(bad)


@pytest.mark.parametrize("msg, size", MESSAGES, ids=lambda m: type(m).__name__)
def test_json_form_round_trips_to_the_same_bytes(msg, size):
    """The log's JSON form of every message (what ``formation replay`` turns back into wire
    bytes) is exact, and it validates against the schema the log carries for its kind."""
    import json

    import jsonschema

    data = msg.encode()
    as_json = json.loads(protocol.dumps(msg.to_json()))
    jsonschema.validate(as_json, protocol.SCHEMAS[msg.NAME])
    back = protocol.from_json(msg.NAME, as_json)
    assert back == msg and back.encode() == data
    assert protocol.decode(data) == msg


@pytest.mark.parametrize("msg, size", MESSAGES, ids=lambda m: type(m).__name__)
def test_the_fast_json_form_is_the_json_form(msg, size):
    assert msg.json_bytes() == protocol.dumps(msg.to_json())


vecs = st.tuples(finite, finite)


@given(st.integers(0, 2**32 - 1), st.integers(0, 2**62), finite, st.integers(-2**63, 2**63 - 1),
       vecs, vecs, st.lists(st.tuples(st.integers(0, 2**32 - 1), vecs), max_size=4),
       vecs, st.booleans(), st.lists(st.integers(0, 2**32 - 1), max_size=4),
       st.lists(st.tuples(st.integers(0, 2**32 - 1), st.integers(-1, 2**62)), max_size=3))
def test_the_fast_json_forms_equal_json_dumps_property(a, k, t, sent, z, v, sensed, u, amax,
                                                       active, heard):
    """The recorder writes ``json_bytes``; ``formation replay`` and every reader parse it as
    the JSON form: the two must be the same bytes for any message (floats as json.dumps
    writes them: 1e-05, -0.0, 5e-324, 1.7976931348623157e+308)."""
    msgs = [Sense(a, k, t, sent, z, v, tuple(sensed)), BeaconMsg(a, k, k - 1, sent, z, v),
            CommandMsg(a, k, sent, u, z, v, amax, tuple(active), k - 1, tuple(heard)),
            world_state(k, t, [j for j, _ in sensed], [list(p) for _, p in sensed],
                        [list(v)] * len(sensed), [list(u)] * len(sensed), [-2] * len(sensed))]
    for msg in msgs:
        assert msg.json_bytes() == protocol.dumps(msg.to_json()), msg


def test_json_forms_that_are_not_messages_are_refused():
    with pytest.raises(ProtocolError):
        protocol.from_json("formation.Sense", {"agent": 1})
    with pytest.raises(ProtocolError):
        protocol.from_json("formation.Nothing", {})
    with pytest.raises(ProtocolError):
        protocol.decode(b"FL\x02\x09")


def test_params_carry_the_run_spec_exactly():
    from world import scenario

    from .conftest import TEN

    sc = scenario.load(TEN, ["latency.peer.delay=0.05", "latency.seed=7",
                             "controller.epsilon=auto"])
    data = protocol.encode_params(sc.run_spec(), sc.resolved, {"mode": "lockstep"})
    got = protocol.decode_params(data)
    assert got.spec == sc.run_spec() and got.run == {"mode": "lockstep"}
    assert got.scenario == json.loads(json.dumps(dict(sc.resolved)))
    assert got.spec.control.epsilon == sc.control.epsilon  # "auto" crosses as its number


def test_params_carry_each_agents_own_law_and_sensor_range():
    from world import scenario

    from .conftest import TEN

    sc = scenario.load(TEN, ["agents.3.M2=1.2", "agents.3.M1=0.5", "agents.3.a_max=1.5",
                             "agents.3.D=1.4", "agents.3.radius=0.4", "agents.7.epsilon=12",
                             "agents.7.eta=1.5"])
    wire = json.loads(protocol.encode_params(sc.run_spec(), sc.resolved, {}))
    laws = {a["id"]: a["law"] for a in wire["spec"]["agents"]}
    assert laws[3] == {"D": 1.4, "M1": 0.5, "M2": 1.2, "a_max": 1.5}  # no radius: not the law
    assert laws[7] == {"epsilon": 12.0, "eta": 1.5} and laws[1] == {}
    assert wire["spec"]["sensing"]["ranges"] == [{"id": 3, "range": 1.4}]
    got = protocol.decode_params(json.dumps(wire).encode()).spec
    assert got == sc.run_spec() and got.control_of(3) == sc.control_of(3)
    for law in ({"radius": 0.4}, {"M2": -1.0}, {"M2": "big"}, [1.0], {"D": float("nan")}):
        d = json.loads(json.dumps(wire))
        d["spec"]["agents"][2]["law"] = law
        with pytest.raises(ProtocolError):
            protocol.decode_params(json.dumps(d).encode())


def test_params_that_are_not_a_run_are_refused():
    from world import scenario

    from .conftest import TWO

    sc = scenario.load(TWO)
    good = json.loads(protocol.encode_params(sc.run_spec(), sc.resolved, {}))
    bad = [b"garbage", b"[]", json.dumps({**good, "version": 99}).encode()]
    for path, value in ((("spec", "dt"), "0.01"), (("spec", "dt"), float("nan")),
                        (("spec", "control", "method"), "magic"),
                        (("spec", "agents"), [{"id": -1, "position": [0, 0],
                                               "velocity": [0, 0]}]),
                        (("spec", "latency", "seed"), 1.5), (("run",), []),
                        (("spec", "sensing", "mode"), "radar"),
                        (("spec", "sensing", "range"), "far")):
        d = json.loads(json.dumps(good))
        target = d
        for part in path[:-1]:
            target = target[part]
        target[path[-1]] = value
        bad.append(json.dumps(d).encode())
    del good["spec"]["control"]["D"]
    bad.append(json.dumps(good).encode())
    for payload in bad:
        with pytest.raises(ProtocolError):
            protocol.decode_params(payload)
