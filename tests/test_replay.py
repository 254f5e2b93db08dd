"""formation replay (issue 4): a log's wire messages back on Zenoh, byte for byte, in order.

What is asserted, and against what:
- against the log read with mcap's own reader (CRCs checked) and re-encoded here with the
  struct formats of docs/protocol.md, independently of the project's code (STATUS is JSON
  text, compared as JSON), and against tools.log.reader.wire_messages byte for byte;
- for a log recorded from a real launch, against the payloads a plain subscriber caught live
  from the world during that launch, key by key;
- the order: the whole received sequence, across keys too, is the log's log-time order (ties in
  file order). Per-key order is what consumers rely on; the cross-key order also holds here
  because the replay publishes from one session and a subscriber connected to it receives over
  one link, which Zenoh keeps in order.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import time
from collections import defaultdict

import pytest
import zenoh
from mcap.reader import make_reader

from agent.zenoh_bus import free_port, loopback, make_config
from tools.log import reader as logread

from . import procs
from .conftest import TWO

pytestmark = pytest.mark.slow  # real processes and real Zenoh sessions

SPEED = "20"


class Collector:
    """A plain Zenoh client subscribed to formation/**, collecting (key, payload)."""

    def __init__(self, endpoint: str, proc=None, timeout: float = 60.0, on_sample=None) -> None:
        self.got: list[tuple[str, bytes]] = []
        on_sample = on_sample or (lambda s: self.got.append((str(s.key_expr),
                                                             s.payload.to_bytes())))

        def connect():
            if proc is not None and proc.poll() is not None:
                raise AssertionError(f"the process exited early: {proc.communicate()[1]}")
            try:
                return zenoh.open(make_config("client", connect=[endpoint]))
            except zenoh.ZError:
                return None

        self.session = procs.wait_for(connect, timeout, f"a Zenoh session with {endpoint}", 0.05)
        self.sub = self.session.declare_subscriber("formation/**", on_sample)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()

    def __enter__(self) -> Collector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def by_key(pairs):
    out = defaultdict(list)
    for k, p in pairs:
        out[k].append(p)
    return out


# --- an independent reading of the log -------------------------------------------------------

_HEAD = struct.Struct("<2sBB")


def _xy(d):
    return (d["x"], d["y"])


def _encode(schema: str, d: dict) -> bytes:
    """A wire payload from a logged JSON message, with docs/protocol.md's formats alone."""
    v = 3  # the protocol version docs/protocol.md documents
    if schema == "formation.Sense":
        body = struct.pack("<Iqdq4dH", d["agent"], d["step"], d["t"], d["sent_ns"],
                           *_xy(d["position"]), *_xy(d["velocity"]), len(d["sensed"]))
        for r in d["sensed"]:
            body += struct.pack("<I2d", r["id"], *_xy(r["position"]))
        return _HEAD.pack(b"FL", v, 1) + body
    if schema == "formation.Hello":
        return _HEAD.pack(b"FL", v, 2) + struct.pack("<I", d["agent"])
    if schema == "formation.Beacon":
        return _HEAD.pack(b"FL", v, 3) + struct.pack(
            "<Iqqq4d", d["agent"], d["step"], d["sensed_step"], d["sent_ns"],
            *_xy(d["position"]), *_xy(d["velocity"]))
    if schema == "formation.Command":
        n, m = len(d["active"]), len(d["heard"])
        body = struct.pack("<Iqq6dBqHH", d["agent"], d["step"], d["sent_ns"], *_xy(d["u"]),
                           *_xy(d["gamma"]), *_xy(d["beta"]), 1 if d["amax"] else 0,
                           d["sense_stamp"], n, m) + struct.pack(f"<{n}I", *d["active"])
        for h in d["heard"]:
            body += struct.pack("<Iq", h["id"], h["step"])
        return _HEAD.pack(b"FL", v, 4) + body
    if schema == "formation.WorldState":
        body = struct.pack("<qdH", d["step"], d["t"], len(d["agents"]))
        for a in d["agents"]:
            body += struct.pack("<I6dq", a["id"], *_xy(a["position"]), *_xy(a["velocity"]),
                                *_xy(a["u"]), a["held"])
        return _HEAD.pack(b"FL", v, 6) + body
    raise AssertionError(f"unexpected schema {schema}")


def norm(key: str, payload: bytes):
    """STATUS and REPORT are JSON text after the header: compared as JSON; everything else as
    bytes."""
    if payload[:2] == b"FL" and len(payload) > 3 and payload[3] in (5, 7):
        return key, ("json", json.loads(payload[4:]))
    return key, payload


def independent_wire(path) -> list:
    out = []
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, ch, m in reader.iter_messages(log_time_order=True):
            if ch.topic.startswith("formation/"):
                d = json.loads(m.data)
                if schema.name in ("formation.Status", "formation.Report"):
                    out.append((ch.topic, ("json", d)))
                else:
                    out.append((ch.topic, _encode(schema.name, d)))
    return out


# --- fixtures --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def launch_capture(tmp_path_factory):
    """A real two-agent launch, recorded, with a plain subscriber on the world all along."""
    d = tmp_path_factory.mktemp("replay-launch")
    path = d / "launch.mcap"
    endpoint = loopback(free_port())
    # --insecure: the plain subscriber below has no credentials of the run
    launcher = procs.start("launch", TWO, "--set", "scenario.duration=3", "--record", path,
                           "--listen", endpoint, "--json", "--insecure")
    try:
        with Collector(endpoint, launcher) as live:
            out, err = launcher.communicate(timeout=300)
            assert launcher.returncode == 0, err
            summary = json.loads(out)
            run = summary["run"]
            state = f"formation/{run}/state"
            procs.wait_for(lambda: sum(k == state for k, _ in live.got) >= summary["steps"] + 1,
                           10, "the last world state live")
            captured = list(live.got)
    finally:
        procs.stop(launcher)
    return {"path": path, "live": captured, "summary": summary}


def replay(path, n_expected: int, *args: str) -> tuple[list, str]:
    """Run formation replay to the end with a collector on it; (received, its stderr)."""
    endpoint = loopback(free_port())
    proc = procs.start("replay", path, "--speed", SPEED, "--listen", endpoint,
                       "--wait-subscriber", *args)
    try:
        with Collector(endpoint, proc) as c:
            _, err = proc.communicate(timeout=300)
            assert proc.returncode == 0, err
            procs.wait_for(lambda: len(c.got) >= n_expected, 30, "every replayed message")
            time.sleep(0.2)  # nothing more should come; give a straggler the chance to show
            return list(c.got), err
    finally:
        procs.stop(proc)


# --- tests -----------------------------------------------------------------------------------


def test_replay_of_a_simulated_run_is_the_log_in_order(sim_log):
    expected = [(k, p) for k, p, _ in logread.wire_messages(sim_log)]
    independent = independent_wire(sim_log)
    assert len(expected) == len(independent) == 2101  # 300 steps: 6 per step + 301 states
    got, err = replay(sim_log, len(expected))
    assert got == expected  # every byte, the whole sequence in order
    assert [norm(k, p) for k, p in got] == independent
    assert "published 2101 messages on 7 keys" in err and "Traceback" not in err


def test_replay_of_a_launch_is_what_was_on_the_wire(launch_capture):
    path, live = launch_capture["path"], launch_capture["live"]
    run = launch_capture["summary"]["run"]
    expected = [(k, p) for k, p, _ in logread.wire_messages(path)]
    assert [norm(k, p) for k, p in expected] == independent_wire(path)
    got, _ = replay(path, len(expected))
    assert got == expected

    # Against what was live: the same payloads, key by key, in the same order. Hellos go out
    # every 50 ms until the run starts and the live subscriber may have joined after the
    # first few (the recorder is there before any agent starts), so for hellos the live ones
    # are a tail of the replayed ones; every other key is compared whole.
    replayed, caught = by_key(got), by_key(live)
    keys = {k for k in caught if k.startswith(f"formation/{run}/")}
    assert {k for k in replayed} == keys
    for k in keys:
        if "/hello/" in k:
            assert 1 <= len(caught[k]) <= len(replayed[k])
            assert caught[k] == replayed[k][len(replayed[k]) - len(caught[k]):]
        else:
            assert replayed[k] == caught[k], k
    steps = launch_capture["summary"]["steps"]
    assert len(replayed[f"formation/{run}/state"]) == steps + 1
    assert len(replayed[f"formation/{run}/cmd/1"]) == steps
    assert any(json.loads(p[4:])["state"] == "done" for p in replayed[f"formation/{run}/status"])


def test_pace_follows_sim_time(sim_log):
    """3 s of sim time at 4x: about 0.75 s of publishing (not as fast as possible)."""
    endpoint = loopback(free_port())
    proc = procs.start("replay", sim_log, "--speed", "4", "--listen", endpoint,
                       "--wait-subscriber")
    stamps: list[float] = []
    try:
        with Collector(endpoint, proc, on_sample=lambda s: stamps.append(time.monotonic())):
            proc.communicate(timeout=120)
            assert proc.returncode == 0
            procs.wait_for(lambda: len(stamps) >= 2101, 30, "every message")
    finally:
        procs.stop(proc)
    span = stamps[-1] - stamps[0]
    assert 0.6 < span < 3.0, span  # 2.99 s / 4 = 0.75 s; a loaded machine may be slower


def test_connect_mode_loop_params_and_ctrl_c(sim_log):
    """--connect joins a listening peer; --loop starts over; params come from the log's
    metadata; SIGINT ends it cleanly."""
    from agent.protocol import Keys, decode_params

    endpoint = loopback(free_port())
    peer = zenoh.open(make_config("peer", listen=[endpoint]))
    got: list[str] = []
    sub = peer.declare_subscriber("formation/**", lambda s: got.append(str(s.key_expr)))
    proc = procs.start("replay", sim_log, "--speed", SPEED, "--loop", "--connect", endpoint,
                       "--wait-subscriber")
    try:
        state = "formation/paper_two_agents/state"
        procs.wait_for(lambda: got.count(state) > 2 * 301, 120, "two passes of the log")
        replies = list(peer.get(Keys("paper_two_agents").params, timeout=10.0))
        params = decode_params(replies[0].ok.payload.to_bytes())
        assert params.run["replay"] is True and params.run["mode"] == "simulate"
        assert params.scenario["scenario"]["name"] == "paper_two_agents"
        assert params.scenario["scenario"]["duration"] == 3.0 == params.spec.duration
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        procs.stop(proc)
        sub.undeclare()
        peer.close()
    assert proc.returncode == 130 and "Traceback" not in err
    assert err.strip().splitlines()[-1] == "formation: interrupted"


def test_bad_input_is_one_line(tmp_path, formation, sim_log):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not mcap")
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:  # a valid MCAP file, but not a formation-lab log
        from mcap.writer import Writer

        w = Writer(f)
        w.start()
        w.finish()
    ep = loopback(free_port())
    cases = [
        ([tmp_path / "missing.mcap"], "missing.mcap"),
        ([bad], "not an MCAP file"),
        ([foreign], "not a log written by formation-lab"),
        ([sim_log, "--speed", "0"], "--speed"),
        ([sim_log, "--speed", "-2"], "--speed"),
        ([sim_log, "--speed", "nan"], "--speed"),
        ([sim_log, "--speed", "fast"], "--speed"),
        ([sim_log, "--listen", ep, "--connect", ep], "not allowed with"),
    ]
    for args, text in cases:
        where = [] if "--listen" in args else ["--listen", ep]  # never the default port
        r = formation("replay", *args, *where, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
        assert text in r.stderr, (args, r.stderr)
