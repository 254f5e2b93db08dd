"""The wire fuzzer: an authenticated agent that sends hypothesis-generated payloads on its
own keys while a closed run goes on (issue 24; driven by tests/test_wire_fuzz.py).

    python -m tests.wire_fuzz CREDENTIALS.json5 ENDPOINT RUN SCENARIO.toml --id 1
        [--set KEY=VALUE ...] [--seconds S] [--stop-at-step K] [--seed N] [--out STATS.json]

It opens one Zenoh session with the agent's own credentials (the ACL lets it put on cmd/<id>,
beacon/<id>, hello/<id> and report/<id>, and nothing else), declares a publisher on each
(congestion control BLOCK: nothing it sends is dropped on the way) and sends, until S seconds
have passed or the world's status reaches step K: mutations of valid messages (bytes flipped,
cut, inserted, spliced), messages built field by field from arbitrary values (huge and
negative integers, NaN, infinities, 1e300, foreign ids, lists of any length), JSON bodies with
any field replaced by any JSON value (nesting included), random bytes up to the run's largest
payload, and the payloads issue 24 found (tests/garbage.py).

Only payloads that the run's ``Window`` refuses are sent: what it accepts is a message agent
1 may legitimately send (an insider can steer its own agent; that is not what is tested), so
it is counted as ``skipped_valid`` and not sent. Every receiver must then count each sent
payload as rejected, and none of them may change the run. Prints, and writes to --out, what
it sent: {"sent": {key: n}, "skipped_valid": n, "examples": n, "last_step": k, "seconds": s}.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import threading
import time

import zenoh
from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

from agent.protocol import (
    BeaconMsg,
    CommandMsg,
    Hello,
    Keys,
    ProtocolError,
    Report,
    Status,
    Window,
)
from agent.protocol.base import REPORT, pack
from world import scenario

from . import garbage as G

BATCH = 200  # examples per call of the hypothesis-driven sender

INTS = st.one_of(st.integers(-3, 20), st.integers(-(2**63), 2**63 - 1),
                 st.sampled_from([2**31, 2**32, 2**53, 2**62, -(2**62), 10**15, -7, 6000]))
FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, -0.0, 1e300, -1e300, 1e150, 3.0, 2.0000001]))
VEC = st.tuples(FLOATS, FLOATS)
JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
                    lambda inner: st.lists(inner, max_size=5)
                    | st.dictionaries(st.text(max_size=10), inner, max_size=5), max_leaves=30)


def _structured(a: int):
    """Messages of each kind built from arbitrary field values (None when they do not fit
    their binary form at all: struct refuses them)."""
    ids = st.lists(st.one_of(st.integers(0, 12), st.integers(0, 2**32 - 1)), max_size=40)
    cmd = st.builds(lambda *f: CommandMsg(*f), st.one_of(st.just(a), INTS), INTS, INTS, VEC,
                    VEC, VEC, st.booleans(), ids.map(tuple), INTS,
                    st.lists(st.tuples(st.integers(0, 12), INTS), max_size=20).map(tuple))
    beacon = st.builds(lambda *f: BeaconMsg(*f), st.one_of(st.just(a), INTS), INTS, INTS, INTS,
                       VEC, VEC)
    hello = st.builds(Hello, st.one_of(st.just(a), INTS))
    report = _report_json(a).map(lambda d: pack(REPORT, json.dumps(d).encode()))
    return {"cmd": cmd, "beacon": beacon, "hello": hello, "report": report}


def _report_json(a: int):
    """A report's JSON with some of its fields (or one of its delay entries) replaced."""
    base = G.report_json(a, beacons=[{"from": 3 - a, "count": 5}], delays=[
        {"channel": "peer", "from": 3 - a, "count": 1, "late": 0, "p50": 1.0, "p95": 1.0,
         "p99": 1.0, "max": 1.0, "hist": [{"bin": 3, "count": 1}]}])

    def change(d, keys, values, inner):
        d = json.loads(json.dumps(d))
        for k, v in zip(keys, values, strict=False):
            d[k] = v
        delays = d.get("delays")
        if inner is not None and isinstance(delays, list) and delays \
                and isinstance(delays[0], dict):
            delays[0][inner[0]] = inner[1]
        return d

    return st.builds(change, st.just(base), st.lists(st.sampled_from(sorted(base)), max_size=3),
                     st.lists(st.one_of(JSON, INTS, FLOATS), max_size=3),
                     st.none() | st.tuples(st.sampled_from(sorted(base["delays"][0])), JSON))


def _encode(msg) -> bytes | None:
    if isinstance(msg, bytes):
        return msg
    try:
        return msg.encode()
    except (struct.error, OverflowError, ValueError, TypeError):
        return None


def payloads(keys: Keys, a: int, window: Window):
    """(key, payload or None) strategy."""
    kinds = {"cmd": keys.cmd(a), "beacon": keys.beacon(a), "hello": keys.hello(a),
             "report": keys.report(a)}
    valid = {"cmd": CommandMsg(a, 3, 0, (0.1, 0.0), (0.0, 0.0), (0.0, 0.0), False, (3 - a,), 2,
                               ((3 - a, 2),)).encode(),
             "beacon": BeaconMsg(a, 3, 2, 0, (1.0, 1.0), (0.0, 0.0)).encode(),
             "hello": Hello(a).encode(), "report": Report(a, 5, 5, ((3 - a, 5),), 0).encode()}
    seeds = {"cmd": G.for_cmd(a, 3 - a, window.steps),
             "beacon": G.for_beacon(a, 3 - a, window.steps),
             "hello": G.for_hello(a, 3 - a), "report": G.for_report(a, 3 - a)}
    structured = _structured(a)

    def mutate(kind: str, data) -> bytes:
        b = bytearray(data.draw(st.sampled_from([valid[kind]] + [p for _, p in seeds[kind]
                                                                 if len(p) < 4096])))
        for _ in range(data.draw(st.integers(1, 6))):
            op = data.draw(st.sampled_from(("flip", "cut", "insert", "splice", "grow")))
            i = data.draw(st.integers(0, max(len(b) - 1, 0)))
            if op == "flip" and b:
                b[i] = data.draw(st.integers(0, 255))
            elif op == "cut":
                del b[i:]
            elif op == "insert":
                b[i:i] = data.draw(st.binary(max_size=64))
            elif op == "splice":
                b[4:] = data.draw(st.sampled_from(list(valid.values())))[4:]
            else:  # up to the run's limit for the kind, and a little beyond it
                limit = window.limit(window.key(kinds[kind])[0])
                b += bytes(data.draw(st.integers(0, limit + 16 - len(b))) if len(b) < limit
                           else 16)
        return bytes(b)

    @st.composite
    def one(draw):
        kind = draw(st.sampled_from(sorted(kinds)))
        how = draw(st.sampled_from(("mutate", "structured", "random", "seed")))
        if how == "mutate":
            p = mutate(kind, _Drawer(draw))
        elif how == "structured":
            p = _encode(draw(structured[kind]))
        elif how == "random":
            limit = window.limit(window.key(kinds[kind])[0])
            n = draw(st.sampled_from((0, 3, 4, 10, 64, 200, limit, limit + 1)))
            p = valid[kind][:4] + draw(st.binary(min_size=min(n, 64), max_size=min(n, 64))) \
                + bytes(max(n - 68, 0))
        else:
            p = draw(st.sampled_from([x for _, x in seeds[kind]]))
        return kinds[kind], p

    return one()


class _Drawer:
    """``data.draw`` for a composite strategy's ``draw``."""

    def __init__(self, draw) -> None:
        self.draw = draw


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.wire_fuzz")
    p.add_argument("credentials")
    p.add_argument("endpoint")
    p.add_argument("run")
    p.add_argument("scenario")
    p.add_argument("--id", type=int, default=1)
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--seconds", type=float, default=45.0)
    p.add_argument("--stop-at-step", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)

    sc = scenario.load(args.scenario, args.set)
    window = Window.of(sc.run_spec(), args.run)
    keys = Keys(args.run)
    conf = zenoh.Config.from_file(args.credentials)
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([args.endpoint]))
    stats = {"sent": {}, "skipped_valid": 0, "examples": 0, "last_step": -1, "seconds": 0.0}
    step = [-1]
    lock = threading.Lock()

    def on_status(sample) -> None:
        try:
            st_ = Status.decode(sample.payload.to_bytes())
        except ProtocolError:
            return
        with lock:
            step[0] = max(step[0], st_.step)

    start = time.monotonic()
    stop_at = args.stop_at_step if args.stop_at_step is not None else math.inf
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(keys.status, on_status)
        pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                for k in (keys.cmd(args.id), keys.beacon(args.id), keys.hello(args.id),
                          keys.report(args.id))}

        def over() -> bool:
            return time.monotonic() - start >= args.seconds or step[0] >= stop_at

        @seed(args.seed)
        @settings(max_examples=BATCH, deadline=None, database=None, phases=[Phase.generate],
                  suppress_health_check=list(HealthCheck))
        @given(payloads(keys, args.id, window))
        def send(item) -> None:
            if over():
                return
            key, payload = item
            stats["examples"] += 1
            if payload is None:
                return
            try:
                window.receive(key, payload)
            except ProtocolError:
                pubs[key].put(payload)
                stats["sent"][key] = stats["sent"].get(key, 0) + 1
            else:
                stats["skipped_valid"] += 1

        batch = 0
        while not over():
            seed(args.seed + batch)(send)()
            batch += 1
        stats["last_step"] = step[0]
        for pub in pubs.values():
            pub.undeclare()
        sub.undeclare()
    stats["seconds"] = round(time.monotonic() - start, 1)
    text = json.dumps(stats)
    print(text, flush=True)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
