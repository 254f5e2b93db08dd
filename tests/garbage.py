"""What an insider (or an open run's outsider) can put on a key: every payload issue 24 found
crashing a receiver or poisoning a log, and the kinds of garbage around them. Each is
(label, payload), for the key its ``for_*`` function names. Shared by the receivers' tests
(tests/test_insider.py) and the wire fuzzer's seeds (tests/wire_fuzz.py)."""

from __future__ import annotations

import json

from agent.protocol import BeaconMsg, CommandMsg, Hello, Report, Sense, Status
from agent.protocol.base import BEACON, REPORT, STATUS, pack

DEEP = b"[" * 100_000  # 100 KB of nested JSON: RecursionError in json.loads (issue 24, 1)


def _json(kind: int, d) -> bytes:
    return pack(kind, d if isinstance(d, bytes) else json.dumps(d).encode())


def report_json(agent: int, **change) -> dict:
    d = Report(agent, 5, 5, (), 0).to_json()
    d.update(change)
    return d


def _generic(valid: bytes) -> list[tuple[str, bytes]]:
    """Garbage of any kind, around one valid payload of the key's kind."""
    return [("empty", b""), ("junk", b"junk"), ("header only", valid[:4]),
            ("cut", valid[:-1]), ("one more byte", valid + b"\0"),
            ("another version", valid[:2] + b"\x01" + valid[3:]),
            ("another kind", valid[:3] + bytes([(valid[3] % 7) + 1]) + valid[4:]),
            ("huge", valid + b"\0" * 2_000_000)]


def for_cmd(a: int, o: int, steps: int) -> list[tuple[str, bytes]]:
    """On cmd/a (the world and the recorder read it)."""
    def cmd(agent=a, step=3, u=(0.1, 0.0), stamp=-1, active=(), heard=()):
        return CommandMsg(agent, step, 0, u, (0.0, 0.0), (0.0, 0.0), False, active, stamp,
                          heard).encode()

    return [*_generic(cmd()),
            ("step 10^15", cmd(step=10**15)),  # issue 24, 2: the log time overflowed
            ("step 2^62", cmd(step=2**62)), ("step -2^62", cmd(step=-(2**62))),
            ("another agent's", cmd(agent=o)), ("step -7", cmd(step=-7)),  # issue 24, 6
            ("step beyond the run", cmd(step=steps + 5000)),
            ("the step after the last", cmd(step=steps)),
            ("stamp after its step", cmd(stamp=9)),
            ("NaN", cmd(u=(float("nan"), 0.0))), ("inf", cmd(u=(0.0, float("inf")))),
            ("1e300", cmd(u=(1e300, 0.0))), ("above a_max", cmd(u=(1e6, 0.0))),
            ("itself active", cmd(active=(a,))), ("unknown active", cmd(active=(99,))),
            ("twice active", cmd(active=(o, o))), ("unknown heard", cmd(heard=((99, 1),))),
            ("heard later", cmd(heard=((o, 9),))),
            ("longer than any", cmd(active=tuple(range(3, 300))))]


def for_beacon(a: int, o: int, steps: int) -> list[tuple[str, bytes]]:
    """On beacon/a (the agents that hear a, and the recorder)."""
    def beacon(agent=a, step=3, sensed=2, z=(1.0, 1.0)):
        return BeaconMsg(agent, step, sensed, 0, z, (0.0, 0.0)).encode()

    return [*_generic(beacon()),
            ("step 2^62", beacon(step=2**62, sensed=2**62)),  # issue 24, 2
            ("step -2^62", beacon(step=-(2**62), sensed=-(2**62))),
            ("another agent's", beacon(agent=o)), ("step beyond", beacon(step=steps)),
            ("sensed later", beacon(sensed=4)), ("NaN", beacon(z=(float("nan"), 0.0))),
            ("1e300", beacon(z=(1e300, 1e300))),
            ("a command", pack(BEACON, CommandMsg(a, 3, 0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0),
                                                  False, ()).encode()[4:]))]


def for_hello(a: int, o: int) -> list[tuple[str, bytes]]:
    return [*_generic(Hello(a).encode()), ("another agent's", Hello(o).encode())]


def for_report(a: int, o: int) -> list[tuple[str, bytes]]:
    """On report/a (the world and the recorder read it)."""
    r = report_json(a)
    return [*_generic(Report(a, 5, 5, (), 0).encode()),
            ("deep JSON", _json(REPORT, DEEP)),  # issue 24, 1
            ("deep inside", _json(REPORT, b'{"agent": 1, "delays": ' + DEEP[:5000] + b"}")),
            ("a delay without its keys", _json(REPORT, report_json(
                a, delays=[{"foo": 1}], final=False))),  # issue 24, 3
            ("senses a string", _json(REPORT, report_json(a, senses="x"))),  # issue 24, 4
            ("NaN", _json(REPORT, json.dumps(report_json(a, steps=float("nan"))).encode())),
            ("Infinity", _json(REPORT, json.dumps(report_json(a, malformed=float("inf")))
                               .encode())),  # issue 24, 5
            ("1e999", _json(REPORT, json.dumps(r).replace('"steps": 5', '"steps": 1e999')
                            .encode())),
            ("strings everywhere", _json(REPORT, {k: "x" for k in r})),
            ("a list", _json(REPORT, [r])), ("null", _json(REPORT, b"null")),
            ("missing a key", _json(REPORT, {k: v for k, v in r.items() if k != "final"})),
            ("an extra key", _json(REPORT, {**r, "extra": 1})),
            ("another agent's", _json(REPORT, report_json(o))),
            ("beacons from itself", _json(REPORT, report_json(a, beacons=[
                {"from": a, "count": 1}]))),
            ("beacons from nobody", _json(REPORT, report_json(a, beacons=[
                {"from": 99, "count": 1}]))),
            ("a negative count", _json(REPORT, report_json(a, senses=-1))),
            ("a count beyond 2^53", _json(REPORT, report_json(a, senses=2**60))),
            ("an unknown channel", _json(REPORT, report_json(a, delays=[
                {"channel": "x", "from": o, "count": 1, "late": 0, "p50": 1.0, "p95": 1.0,
                 "p99": 1.0, "max": 1.0}]))),
            ("a bin that is not", _json(REPORT, report_json(a, delays=[
                {"channel": "peer", "from": o, "count": 1, "late": 0, "p50": 1.0, "p95": 1.0,
                 "p99": 1.0, "max": 1.0, "hist": [{"bin": 10**6, "count": 1}]}]))),
            ("not UTF-8", _json(REPORT, b'{"agent": "\xff"}')),
            ("final a string", _json(REPORT, report_json(a, final="yes")))]


def for_status() -> list[tuple[str, bytes]]:
    """On status (every agent and the recorder read it; only an open run lets others put)."""
    return [*_generic(Status("running", 3, {"step": 3}).encode()),
            ("deep JSON", _json(STATUS, DEEP)),  # issue 24, 1 (--insecure)
            ("step 10^15", Status("done", 10**15, {}).encode()),
            ("step -3", Status("done", -3, {}).encode()),
            ("unknown state", _json(STATUS, {"state": "won", "step": 1, "info": {}})),
            ("info a list", _json(STATUS, {"state": "running", "step": 1, "info": []})),
            ("NaN", _json(STATUS, b'{"state": "running", "step": 1, "info": {"t": NaN}}')),
            ("unknown info", _json(STATUS, {"state": "running", "step": 1,
                                            "info": {"evil": 1}}))]


def for_sense(a: int, o: int, steps: int) -> list[tuple[str, bytes]]:
    def sense(agent=a, step=3, z=(1.0, 1.0), sensed=(), t=None):
        return Sense(agent, step, step * 0.01 if t is None else t, 0, z, (0.0, 0.0),
                     sensed).encode()

    return [*_generic(sense()), ("another agent's", sense(agent=o)),
            ("step 2^62", sense(step=2**62, t=0.0)), ("step beyond", sense(step=steps)),
            ("NaN", sense(z=(float("nan"), 0.0))),
            ("itself sensed", sense(sensed=((a, (0.0, 0.0)),))),
            ("unknown sensed", sense(sensed=((99, (0.0, 0.0)),))),
            ("longer than any", sense(sensed=tuple((j, (0.0, 0.0)) for j in range(3, 300))))]
