"""MCAP recording (issue 4): complete, Foxglove-ready logs, read back by independent decoders.

The logs are read with mcap's own reader (CRCs checked), protobuf channels with
mcap-protobuf-support from their embedded schema, JSON channels with jsonschema against their
own embedded schema; none of the project's reading code is used to judge them.
"""

from __future__ import annotations

import json
import os
import signal
from collections import Counter

import jsonschema
import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

from . import procs
from .conftest import TEN, TWO, run_formation

pytestmark = pytest.mark.slow  # real processes and real Zenoh sessions

METRIC_KEYS = ["min_distance", "min_distance_time", "min_distance_pair", "collisions",
               "converged", "convergence_time", "final_formation_error", "shape_error",
               "max_abs_u", "max_abs_u_xy", "max_norm_u", "max_speed", "rvf_switches",
               "amax_active_time", "amax_active_agent_time", "steps", "agents", "messages_lost",
               "rvf_jumps", "u_total_variation", "audit", "warnings"]


def read_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        messages = list(reader.iter_messages())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
    return summary, messages, meta, attachments


@pytest.fixture(scope="module")
def ten_log(ten_launch):
    return (ten_launch, *read_all(ten_launch["mcap"]))


def test_one_message_per_agent_per_step_on_each_channel(ten_log):
    launch, summary, messages, meta, _ = ten_log
    run = launch["summary"]["run"]
    steps = launch["summary"]["steps"]
    counts = Counter(ch.topic for _, ch, _ in messages)
    for a in range(1, 11):
        for kind in ("sense", "beacon", "cmd"):
            topic = f"formation/{run}/{kind}/{a}"
            assert counts[topic] == steps, (topic, counts[topic])
            got = sorted(json.loads(m.data)["step"] for _, ch, m in messages
                         if ch.topic == topic)
            assert got == list(range(steps))  # nothing missing, nothing duplicated
        assert counts[f"formation/{run}/hello/{a}"] >= 1
    assert counts[f"formation/{run}/state"] == steps + 1
    assert counts["/diagnostics"] == steps + 1
    assert counts["/scene"] >= steps // 10
    assert "/rejected" not in counts
    # the summary section agrees with what is in the file
    assert summary.statistics.message_count == len(messages)
    assert launch["summary"]["log"]["messages"] == len(messages)


def test_log_time_is_the_runs_clock(ten_log):
    """log_time = the world's wall-clock start (whole seconds, in the metadata) + sim time."""
    launch, _, messages, meta, _ = ten_log
    run = launch["summary"]["run"]
    origin = int(meta["formation-lab"]["time_origin_ns"])
    assert origin % 10**9 == 0
    for _, ch, m in messages:
        if ch.topic.startswith(f"formation/{run}/sense/"):
            d = json.loads(m.data)
            assert m.log_time - origin == round(d["t"] * 1e9) == round(d["step"] * 0.01 * 1e9)
            assert m.publish_time > 1_600_000_000 * 10**9  # wall clock of reception
            # the origin is the run's start: before its first message arrived, not long before
            if d["step"] == 0:
                assert 0 <= m.publish_time - origin < 120 * 10**9


def test_json_channels_match_their_own_schema(ten_log):
    _, _, messages, _, _ = ten_log
    checked = Counter()
    validators = {}
    for schema, ch, m in messages:
        if ch.message_encoding != "json" or checked[schema.name] >= 2000:
            continue  # 2000 of each kind is plenty, and keeps the test quick
        assert schema.encoding == "jsonschema"
        if schema.id not in validators:
            s = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(s)
            validators[schema.id] = jsonschema.Draft202012Validator(s)
        validators[schema.id].validate(json.loads(m.data))
        checked[schema.name] += 1
    assert {"formation.Sense", "formation.Beacon", "formation.Command", "formation.WorldState",
            "formation.Diagnostics", "formation.Hello", "formation.Status"} <= set(checked)


def test_scene_is_foxglove_scene_update(ten_log):
    from foxglove.messages import SceneUpdate
    from google.protobuf import descriptor_pb2

    _, _, messages, _, _ = ten_log
    published = SceneUpdate.get_schema()
    factory = DecoderFactory()
    scenes = [(s, ch, m) for s, ch, m in messages if ch.topic == "/scene"]
    assert scenes
    schema = scenes[0][0]
    assert schema.name == "foxglove.SceneUpdate" and schema.encoding == "protobuf"
    assert schema.data == published.data  # exactly Foxglove's published schema
    descriptors = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    assert any(f.package == "foxglove" for f in descriptors.file)
    decode = factory.decoder_for("protobuf", schema)
    for _, _, m in scenes[:: max(1, len(scenes) // 20)]:
        scene = decode(m.data)
        ids = {e.id for e in scene.entities}
        assert {f"agent/{a}" for a in range(1, 11)} <= ids
        assert {"graph", "active_repulsion"} <= ids
        agent = next(e for e in scene.entities if e.id == "agent/1")
        assert agent.frame_id == "world"  # where the agents are (tools/log/scene.py)
        assert agent.cylinders[0].size.x == pytest.approx(0.4)  # radius 0.2 m
        radii = sorted(max(abs(p.x - agent.cylinders[0].pose.position.x)
                           for p in line.points) for line in agent.lines[:2])
        assert radii == pytest.approx([0.5, 1.0], abs=1e-6)  # the d and D circles
    # at some moment of the run a repulsion is drawn active
    assert any(next(e for e in decode(m.data).entities if e.id == "active_repulsion").lines
               for _, _, m in scenes)


def test_diagnostics_follow_the_run(ten_log):
    launch, _, messages, _, _ = ten_log
    diags = [json.loads(m.data) for _, ch, m in messages if ch.topic == "/diagnostics"]
    dmin = min(d["min_distance"] for d in diags)
    assert dmin == pytest.approx(launch["summary"]["min_distance"])
    assert any(d["n_active_pairs"] > 0 for d in diags)
    assert any(d["amax_acted"] for d in diags)
    assert diags[-1]["formation_error"] < 1e-2


def test_metadata_and_attachment(ten_log):
    launch, _, _, meta, attachments = ten_log
    m = meta["formation-lab"]
    assert m["mode"] == "lockstep" and m["run"] == launch["summary"]["run"]
    assert json.loads(m["scenario"])["controller"]["epsilon"] == 5.0
    assert json.loads(m["latency"])["peer"]["delay"] == 0.0
    assert m["seed"] == "0" and m["host"] and m["software_version"]
    assert [a.name for a in attachments] == ["paper_ten_agents.toml"]
    assert attachments[0].data == TEN.read_bytes()


PAPER_FIGURES = ("trajectories.png", "relative_plane.png", "s_sdot.png", "position_errors.png",
                 "control_inputs.png", "distances.png")


def test_report_from_the_log_alone_equals_the_live_run(ten_launch, tmp_path):
    r = run_formation("report", ten_launch["mcap"], "--out", tmp_path / "figs", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    live = ten_launch["summary"]
    for key in METRIC_KEYS:
        assert report[key] == live[key], key
    # the paper's six figures, and the real delays the processes measured
    assert sorted(os.path.basename(p) for p in report["plots"]) == sorted(
        [*PAPER_FIGURES, "delay_histograms.png"])
    for p in report["plots"]:
        with open(p, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_simulate_record_writes_the_same_channels(tmp_path, ten_log):
    # 2 s of the scenario, not its 60: every channel has its first message within the first
    # step or two (a 60 s and a 2 s simulation write the same topics), and the full run cost
    # half a minute of CPU recording 190,000 messages nothing here reads.
    path = tmp_path / "sim.mcap"
    r = run_formation("simulate", TEN, "--set", "scenario.duration=2", "--record", path,
                      "--json")
    assert r.returncode == 0, r.stderr
    _, messages, meta, _ = read_all(path)
    sim_topics = {ch.topic.replace("paper_ten_agents", "RUN") for _, ch, _ in messages}
    ten_launch, _, live_messages, _, _ = ten_log  # the live log, read once for the module
    live_run = ten_launch["summary"]["run"]
    live_topics = {ch.topic.replace(live_run, "RUN") for _, ch, _ in live_messages}
    # the simulator has no hellos, status or reports, and no real delays; every other channel
    # is the same
    assert sim_topics == {t for t in live_topics if t != "/delays"
                          and not any(k in t for k in ("/hello/", "/status", "/report/"))}
    report = json.loads(run_formation("report", path, "--json").stdout)
    assert report["min_distance"] == json.loads(r.stdout)["min_distance"]
    assert meta["formation-lab"]["mode"] == "simulate"


def test_existing_log_is_not_overwritten(tmp_path, formation):
    path = tmp_path / "keep.mcap"
    path.write_bytes(b"precious")
    for cmd in (["simulate", TWO, "--record", path],
                ["launch", TWO, "--record", path]):
        r = formation(*cmd)
        assert r.returncode == 2 and "already there" in r.stderr and "--overwrite" in r.stderr
        assert path.read_bytes() == b"precious"
    r = formation("simulate", TWO, "--set", "scenario.duration=1", "--record", path,
                  "--overwrite")
    assert r.returncode == 0 and path.read_bytes()[:5] == b"\x89MCAP"


def test_sigint_mid_run_leaves_a_complete_file(tmp_path):
    path = tmp_path / "int.mcap"
    launcher = procs.start("launch", TEN, "--record", path, "--json")
    try:
        found = procs.run_processes(launcher, 10)
        procs.wait_step(found, min_step=150)
        os.kill(launcher.pid, signal.SIGINT)
        launcher.communicate(timeout=30)
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 130
    summary, messages, _, _ = read_all(path)  # CRCs checked, summary and index present
    assert summary is not None and summary.statistics.message_count == len(messages) > 0
    assert summary.chunk_indexes
    steps = {json.loads(m.data)["step"] for _, ch, m in messages if ch.topic.endswith("/state")}
    assert max(steps) >= 150


def test_sigkill_of_the_recorder_keeps_all_but_the_last_chunk(tmp_path):
    path = tmp_path / "kill.mcap"
    launcher = procs.start("launch", TWO, "--record", path, "--json")
    try:
        found = procs.run_processes(launcher, 2)
        recorder = next(p for p in procs.children(launcher.pid)
                        if "record" in procs.cmdline(p))
        reached = procs.wait_step(found, min_step=1200)
        os.kill(recorder, signal.SIGKILL)
        out, err = launcher.communicate(timeout=60)
    finally:
        procs.stop(launcher)
    # exit status 3: the run completed, its log did not (tools/launch/supervisor.py)
    assert launcher.returncode == 3 and "recorder" in err and "SIGKILL" in err
    # Read the torn file front to back: every complete chunk decodes (CRCs checked) and the
    # chunks hold at most about one second of sim time, so little is lost.
    got = []
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        try:
            for _, ch, m in reader.iter_messages(log_time_order=False):
                got.append((ch.topic, m.log_time))
        except Exception:  # the torn last chunk
            pass
    states = [t for topic, t in got if topic.endswith("/state")]
    assert states, "no complete chunk was readable"
    assert (max(states) - min(states)) / 1e9 >= reached * 0.01 - 2.0  # step 0 is in


def test_rejected_messages_go_to_their_own_channel_with_their_reason(tmp_path):
    """What is not a message of the run is never written on the run's channels: on
    /rejected, with its key, reason and first bytes, and counted by key and reason in the
    log's metadata; each /rejected record matches its own embedded schema."""
    from agent.protocol import CommandMsg, Keys
    from tools.log.recorder import LogWriter
    from world import scenario

    sc = scenario.load(TWO, ["scenario.duration=1"])
    w = LogWriter(tmp_path / "raw.mcap", sc, run="r", mode="test")
    keys = Keys("r")
    w.wire(keys.beacon(1), b"garbage")
    w.wire(keys.cmd(2), b"FL\x01\x04short")  # another protocol version
    far = CommandMsg(2, 10**15, 0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), False, ()).encode()
    w.wire(keys.cmd(2), far)
    stats = w.close()
    assert stats["undecoded"] == 3
    _, messages, meta, _ = read_all(tmp_path / "raw.mcap")
    assert {ch.topic for _, ch, _ in messages} == {"/rejected"}
    got = []
    for schema, _, m in messages:
        d = json.loads(m.data)
        jsonschema.validate(d, json.loads(schema.data))
        got.append((d["key"], d["reason"], bytes.fromhex(d["head"])[:7]))
    assert got == [(keys.beacon(1), "header", b"garbage"),
                   (keys.cmd(2), "header", b"FL\x01\x04sho"), (keys.cmd(2), "step", far[:7])]
    rej = meta["formation-lab-rejected"]
    assert rej["total"] == "3"
    assert json.loads(rej["by_reason"]) == {keys.cmd(2): {"header": 1, "step": 1},
                                            keys.beacon(1): {"header": 1}}
    assert all(m.log_time == messages[0][2].log_time for _, _, m in messages)  # run's t = 0


def test_a_flood_of_garbage_is_counted_but_cannot_grow_the_log(tmp_path):
    from agent.protocol import Keys
    from tools.log.recorder import REJECTED_BYTES, REJECTED_KEEP, REJECTED_TOTAL, LogWriter
    from world import scenario

    sc = scenario.load(TWO, ["scenario.duration=1"])
    w = LogWriter(tmp_path / "flood.mcap", sc, run="r", mode="test")
    for _ in range(10 * REJECTED_KEEP):
        w.wire(Keys("r").cmd(1), b"x" * 100_000)
    for i in range(20):  # on many keys: the total bound holds too
        for _ in range(REJECTED_KEEP):
            w.wire(f"formation/r/junk/{i}", b"y" * 1000)
    stats = w.close()
    assert stats["undecoded"] == 10 * REJECTED_KEEP + 20 * REJECTED_KEEP
    _, messages, _, _ = read_all(tmp_path / "flood.mcap")
    assert len(messages) == REJECTED_TOTAL
    first = [json.loads(m.data) for _, _, m in messages[:REJECTED_KEEP]]
    assert all(d["head"] == ("x" * REJECTED_BYTES).encode().hex() and d["bytes"] == 100_000
               for d in first)
    assert stats["bytes"] < 1_000_000  # 102 megabytes of garbage: a few hundred KB kept


def test_report_on_a_bad_file_is_one_line(tmp_path, formation):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not mcap")
    for path in (bad, tmp_path / "missing.mcap"):
        r = formation("report", path)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
        assert str(path) in r.stderr and "Traceback" not in r.stderr
