"""Every JSON channel of real logs parses in Foxglove Studio 1.48 and Lichtblick (issue 12).

Their schema parser (parseJsonSchema in both code bases) accepts only a subset of JSON Schema:
one type per field (a type list such as ["number", "null"] is "Unsupported type" and the whole
channel is dropped), no "null" type, an "enum" only with a "type", an object only with its
"properties", array items of a scalar or object type (no arrays of arrays). The rules are
walked over every schema of logs written by the real commands, and the messages of those
logs are validated against their channel's schema with jsonschema (all of a short log; of a
long one, the first message of each shape and a sample: ``to_validate``); the schemas the issue
found broken are checked to fail the same rules, so the rules can fail.
"""

from __future__ import annotations

import json
import os
import signal
from collections import Counter

import jsonschema
import pytest
from mcap.reader import make_reader

from tools.log.schema import SCHEMAS

from . import procs
from .conftest import TWO, run_formation


def studio_problems(schema: dict, where: str = "") -> list[str]:
    """What Foxglove Studio 1.48's JSON Schema parser (parseJsonSchema.ts of
    @foxglove/mcap-support, as bundled in studio-base 1.48.0) would reject in ``schema``."""
    out = []
    kind = schema.get("type")
    if not where and kind != "object":
        out.append(f"<root>: type {kind!r}, not an object")
    if kind == "string" and schema.get("contentEncoding") not in (None, "base64"):
        out.append(f"{where}: contentEncoding {schema['contentEncoding']!r}")
    if "type" not in schema and "enum" in schema:
        out.append(f"{where or '<root>'}: enum without a type")
    if "type" not in schema and "enum" not in schema and "oneOf" not in schema:
        out.append(f"{where or '<root>'}: no type")
    if isinstance(kind, list):
        out.append(f"{where or '<root>'}: type list {kind}")
        return out
    if kind == "null":
        out.append(f"{where or '<root>'}: null type")
    for bad in ("anyOf", "allOf", "$ref"):
        if bad in schema:
            out.append(f"{where or '<root>'}: {bad}")
    if "oneOf" in schema and not all(isinstance(a.get("const"), int | float)
                                     for a in schema["oneOf"]):
        out.append(f"{where or '<root>'}: oneOf with non-number alternatives")
    if kind == "object":
        if not isinstance(schema.get("properties"), dict):
            out.append(f"{where or '<root>'}: object without properties")
        else:
            for name, sub in schema["properties"].items():
                out += studio_problems(sub, f"{where}.{name}" if where else name)
    if kind == "array":
        items = schema.get("items")
        if not isinstance(items, dict):
            out.append(f"{where}: array without items")
        elif items.get("type") not in ("boolean", "string", "number", "integer", "object"):
            out.append(f"{where}[]: array item type {items.get('type')!r}")
        elif items.get("type") == "string" and "contentEncoding" in items:
            out.append(f"{where}[]: contentEncoding of an array item")
        else:
            out += studio_problems(items, f"{where}[]")
    return out


def channels_and_messages(path):
    """{topic: (schema name, schema dict)} of the JSON channels, and their messages."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        json_channels = {}
        for ch in summary.channels.values():
            sch = summary.schemas.get(ch.schema_id)
            if ch.message_encoding == "json":
                assert sch is not None and sch.encoding == "jsonschema", ch.topic
                json_channels[ch.topic] = (sch.name, json.loads(sch.data))
        messages = [(ch.topic, json.loads(m.data)) for _, ch, m in reader.iter_messages()
                    if ch.topic in json_channels]
    return json_channels, messages


ALL_OF = 500  # a topic of at most this many messages has every one validated
EVERY = 25  # of a longer one: the first message of each shape, every 25th and the last


def shape(value):
    """What a JSON value is made of, its values left out: the keys of an object and the JSON
    type of each member, recursively (an array: the set of its items' shapes)."""
    if isinstance(value, dict):
        return tuple(sorted((k, shape(v)) for k, v in value.items()))
    if isinstance(value, list):
        return frozenset(shape(v) for v in value)
    return type(value).__name__


def to_validate(messages) -> list[int]:
    """The indexes of the messages to check against their schema. Validating all 190,000
    messages of a ten-agent launch took 75 s and more; what a schema rejects is nearly always
    a shape (a null, a field left out or added, a number where an object was), so every shape
    seen on a topic is validated once, and a sample of the rest (every EVERY-th on the topic
    and its last message) for what only a value breaks (an enum, a bound)."""
    on_topic = Counter(topic for topic, _ in messages)
    seen, index, chosen = set(), Counter(), []
    for i, (topic, d) in enumerate(messages):
        index[topic] += 1
        key = (topic, shape(d))
        if (on_topic[topic] <= ALL_OF or key not in seen or index[topic] % EVERY == 0
                or index[topic] == on_topic[topic]):
            chosen.append(i)
        seen.add(key)
    return chosen


def check_log(path) -> Counter:
    """How many messages of each schema the log holds, once its JSON schemas keep to what
    Studio parses and its messages (``to_validate``) to their schema."""
    channels, messages = channels_and_messages(path)
    assert channels
    for topic, (name, schema) in channels.items():
        assert studio_problems(schema) == [], (topic, name)
    validators = {t: jsonschema.Draft202012Validator(s) for t, (_, s) in channels.items()}
    for v in validators.values():
        jsonschema.Draft202012Validator.check_schema(v.schema)
    for i in to_validate(messages):
        topic, d = messages[i]
        errors = [e.message for e in validators[topic].iter_errors(d)]
        assert errors == [], (topic, d, errors)
    return Counter(channels[topic][0] for topic, _ in messages)


def test_the_rules_catch_the_schemas_studio_dropped():
    old_diagnostics = {"type": "object", "properties": {
        "min_distance": {"type": ["number", "null"]},
        "min_distance_pair": {"type": ["array", "null"], "items": {"type": "integer"}},
        "active_pairs": {"type": "array", "items": {"type": "array",
                                                    "items": {"type": "integer"}}}}}
    old_status = {"type": "object", "properties": {
        "state": {"enum": ["running", "done", "error"]}, "info": {"type": "object"}}}
    assert len(studio_problems(old_diagnostics)) == 3
    assert studio_problems(old_status) == ["state: enum without a type",
                                           "info: object without properties"]
    assert studio_problems({"type": "object", "properties": {"x": {"type": "null"}}})
    assert studio_problems({"type": "array", "items": {"type": "number"}})  # a root not an object
    assert studio_problems({"type": "object", "properties": {
        "b": {"type": "array", "items": {"type": "string", "contentEncoding": "base64"}}}})


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_schema_a_log_can_carry(name):
    """Every channel schema the recorder, ``simulate --record`` and ``formation view`` write
    (tools/log/schema.py), including those only a launch has (hello, status, report, delays),
    keeps to what Studio 1.48 and Lichtblick parse; and it is a valid JSON Schema."""
    assert studio_problems(SCHEMAS[name]) == [], name
    jsonschema.Draft202012Validator.check_schema(SCHEMAS[name])


LONG = 1990  # messages: the last is not one of the every-25th


def long_log(path, bad_at: int, bad) -> None:
    """A log of one JSON topic of LONG messages {"x": <number>}, message ``bad_at`` ``bad``."""
    from mcap.writer import Writer

    schema = {"type": "object", "properties": {"x": {"type": "number", "minimum": 0}},
              "additionalProperties": False}
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("probe", "jsonschema", json.dumps(schema).encode())
        cid = w.register_channel("/probe", "json", sid)
        for i in range(LONG):
            d = bad if i == bad_at else {"x": i / 7}
            w.add_message(cid, log_time=i, publish_time=i, data=json.dumps(d).encode())
        w.finish()


@pytest.mark.parametrize(("bad_at", "bad"), [(1234, {"x": None}), (1234, {"x": {"v": 1}}),
                                             (1234, {"x": 1, "y": 2}), (LONG - 1, {"x": -1.0}),
                                             (0, {"x": -1.0})])
def test_the_sample_of_a_long_log_still_finds_a_message_out_of_its_schema(tmp_path, bad_at,
                                                                            bad):
    """A message of a new shape anywhere (a null, an object for a number, a field too many),
    far from the every-25th sample, or one whose value breaks a bound as the first or last
    message of its topic, fails the check, though most messages are not validated."""
    path = tmp_path / "long.mcap"
    long_log(path, bad_at, bad)
    assert len(to_validate(channels_and_messages(path)[1])) < LONG // EVERY + 5
    with pytest.raises(AssertionError, match="/probe"):
        check_log(path)
    long_log(path, -1, None)
    assert check_log(path) == {"probe": LONG}


def test_every_channel_of_a_simulated_log(sim_log):
    seen = check_log(sim_log)
    assert {"formation.Sense", "formation.Beacon", "formation.Command", "formation.WorldState",
            "formation.Diagnostics"} <= set(seen)  # the simulator sends no hello


@pytest.mark.slow  # real processes
def test_every_channel_of_a_ten_agent_launch(ten_launch):
    seen = check_log(ten_launch["mcap"])
    assert seen["formation.Status"] > 0  # the world's progress and its "done"
    # the channels only a launch has: every agent's hello and final report, the delays
    assert seen["formation.Hello"] >= 10 and seen["formation.Report"] == 10
    assert seen["formation.Delays"] > 0
    assert seen["formation.Diagnostics"] == ten_launch["summary"]["steps"] + 1


@pytest.mark.slow  # real processes
def test_a_lone_agent_leaves_out_what_it_has_not(tmp_path):
    """One agent: no pair, no nearest neighbour, no min distance; the fields are left out,
    never null, in the diagnostics and in the world's status (a real launch)."""
    text = TWO.read_text()
    first, second = text.index("[[agents]]"), text.index("[[agents]]", text.index("[[agents]]")
                                                          + 1)
    one = tmp_path / "one.toml"
    one.write_text(text[:second].replace('name = "paper_two_agents"', 'name = "lone"'))
    assert first < second
    log = tmp_path / "one.mcap"
    launcher = procs.start("launch", one, "--set", "scenario.duration=1", "--record", log)
    try:
        out, err = launcher.communicate(timeout=120)
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    assert launcher.returncode == 0, err
    seen = check_log(log)
    assert seen["formation.Status"] > 0
    _, messages = channels_and_messages(log)
    diags = [d for t, d in messages if t == "/diagnostics"]
    assert diags and all("min_distance" not in d and "nearest" not in d["agents"][0]
                         for d in diags)
    statuses = [d for t, d in messages if t.endswith("/status")]
    assert all("min_distance" not in d["info"] for d in statuses)


@pytest.mark.parametrize("config", [TWO], ids=["two"])
def test_simulate_record_then_report_still_agree(tmp_path, config):
    """The diagnostics' new form still gives report what the live run printed."""
    log = tmp_path / "s.mcap"
    r = run_formation("simulate", config, "--set", "scenario.duration=8", "--record", log,
                      "--json")
    assert r.returncode == 0, r.stderr
    rep = run_formation("report", log, "--json")
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout)["min_distance"] == json.loads(r.stdout)["min_distance"]
    _, messages = channels_and_messages(log)
    dmin = min(d["min_distance"] for t, d in messages if t == "/diagnostics")
    assert dmin == pytest.approx(json.loads(r.stdout)["min_distance"])
