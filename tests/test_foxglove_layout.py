"""Foxglove layouts (issues 4 and 12): tools/log/layout.py, ``formation layout`` and the shipped
configs/foxglove_layout.json.

The format is the one Foxglove's and Lichtblick's "Import from file" read: {"configById",
"globalVariables", "userNodes", "playbackConfig", "layout"}, ``layout`` a binary tree of panel
ids ("<PanelType>!<id>") split by "row" or "column". Every topic a layout names is checked
against real logs (read with mcap's own reader), every message path against the JSON Schema the
log embeds for its channel and against the messages themselves (the agent filter
``agents[:]{id==K}`` must select exactly one entry); the camera must hold every agent of the
run at every logged step: fixed over the run's bounding box (the paper's scenes), or following
its centroid (a run that spreads wider than its scene was drawn for).
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from mcap.reader import make_reader

from tools.log import layout as layout_mod
from tools.log import reader as logread
from tools.log import scene
from tools.log.scene import FOLLOW_FRAME, FRAME, agent_hex
from world import scenario as scenario_mod
from world import simulator

from .conftest import CONFIGS, TEN, TWO, run_formation

SHIPPED = CONFIGS / "foxglove_layout.json"
FILTER = re.compile(r"^(?P<field>\w+)\[:\]\{id==(?P<id>\d+)\}$")


def panel_ids(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) <= {"first", "second", "direction", "splitPercentage"}, node
    assert node["direction"] in ("row", "column")
    assert 0 < node.get("splitPercentage", 50) < 100
    return panel_ids(node["first"]) + panel_ids(node["second"])


def message_paths(layout) -> list[str]:
    """Every Plot series that is a message path (a number would be a reference line)."""
    out = []
    for pid, cfg in layout["configById"].items():
        if pid.startswith("Plot!"):
            for p in cfg["paths"]:
                try:
                    float(p["value"])
                except ValueError:
                    out.append(p["value"])
    return out


def topics(layout) -> set[str]:
    names = {re.match(r"^[\w/-]+", path).group(0) for path in message_paths(layout)}
    for pid, cfg in layout["configById"].items():
        if pid.startswith("3D!"):
            names |= {t for t, c in cfg.get("topics", {}).items() if c.get("visible")}
    return names


def read_log(path):
    """{topic: (schema name, schema data)} and {topic: [decoded JSON messages]}."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        channels = {ch.topic: summary.schemas.get(ch.schema_id)
                    for ch in summary.channels.values()}
        json_msgs: dict[str, list] = {}
        for _, ch, m in reader.iter_messages(topics=["/diagnostics", "/plots", "/realtime"]):
            json_msgs.setdefault(ch.topic, []).append(json.loads(m.data))
    return channels, json_msgs


def resolve(schema: dict, msg, fields: list[str]):
    """Follow a message path's fields through the schema and one message; returns the values
    (and the leaf schema) it selects."""
    values, node = [msg], schema
    for name in fields:
        m = FILTER.match(name)
        field = m.group("field") if m else name
        assert field in node.get("properties", {}), (fields, field)
        node = node["properties"][field]
        values = [v[field] for v in values if field in v]
        if m:
            assert node["type"] == "array"
            node = node["items"]
            values = [e for v in values for e in v if e["id"] == int(m.group("id"))]
            assert len(values) == 1, (fields, values)  # exactly one agent entry
    return values, node


def check_against_log(layout, log) -> None:
    channels, json_msgs = read_log(log)
    for topic in topics(layout):
        assert topic in channels, topic
    three_d = layout["configById"]["3D!formation"]
    assert (three_d["followTf"], three_d["followMode"]) in (
        (FRAME, "follow-pose"), (FOLLOW_FRAME, "follow-position"))
    assert channels["/tf"].name == "foxglove.FrameTransform"
    assert channels["/scene"].name == "foxglove.SceneUpdate"
    for path in message_paths(layout):
        topic, rest = path.split(".", 1)
        fields = re.findall(r"\w+\[:\]\{id==\d+\}|\w+", rest)
        schema = json.loads(channels[topic].data)
        for msg in json_msgs[topic][::97] + json_msgs[topic][-1:]:
            values, leaf = resolve(schema, msg, fields)
            assert leaf["type"] == "number", path
            assert len(values) == 1 and isinstance(values[0], float | int), (path, msg)


def world_positions(log) -> np.ndarray:
    """The agents' positions at every step, from the log's WorldState messages. Only the
    channels of that schema are read (the summary names them): a third of the CPU of decoding
    all 190,000 messages of a ten-agent log for its 6,000 states."""
    rows = []
    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        wanted = None if summary is None else [
            ch.topic for ch in summary.channels.values()
            if getattr(summary.schemas.get(ch.schema_id), "name", "") == "formation.WorldState"]
        for schema, _, m in reader.iter_messages(topics=wanted):
            if schema is not None and schema.name == "formation.WorldState":
                d = json.loads(m.data)
                rows.append([(a["position"]["x"], a["position"]["y"]) for a in d["agents"]])
    return np.array(rows)


def check_camera(layout, log=None, *, z=None, D=None) -> bool:
    """Every agent, with its D circle, inside the view at every step (of a log, or of positions
    z[k, i]), for any 3D panel at least as wide, relative to its height, as the layout's is
    framed for (scene.ASPECT_MIN, ASPECT_MIN_SWARM for a swarm): a view fixed in "world" (whose
    centre is the camera's target), or one centred on the centroid. True if it is fixed."""
    three_d = layout["configById"]["3D!formation"]
    cam = three_d["cameraState"]
    fixed = three_d["followTf"] == FRAME
    assert cam["perspective"] is False
    assert three_d["followMode"] == ("follow-pose" if fixed else "follow-position")
    assert cam["target"] == cam["targetOffset"]
    if log is not None:
        z, D = world_positions(log), logread.open_log(log).scenario.control.D
    n = z.shape[1]
    half_h = cam["distance"] / 2
    half_w = half_h * (scene.ASPECT_MIN if n <= scene.SWARM else scene.ASPECT_MIN_SWARM)
    if fixed:  # the whole run, where it started as where it ended
        off = np.abs(z - np.array(cam["target"][:2]))
    else:
        assert cam["target"] == [0, 0, 0]
        off = np.abs(z - z.mean(axis=1, keepdims=True))
    assert np.all(off[..., 0] + D <= half_w) and np.all(off[..., 1] + D <= half_h)
    grid = three_d["layers"]["grid"]
    cx, cy, _ = grid["position"]
    s = grid["size"] / 2
    # the grid covers everywhere the agents went, and the view around them
    assert np.all(np.abs(z[..., 0] - cx) + half_h < s)
    assert np.all(np.abs(z[..., 1] - cy) + half_h < s)
    return fixed


def test_shipped_layout_is_the_generators_for_the_two_agent_scenario():
    """configs/foxglove_layout.json is what `formation layout` writes for the two-agent
    scenario: regenerate it rather than edit it."""
    r = run_formation("layout", TWO)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == json.loads(SHIPPED.read_text())


def test_layout_format():
    layout = json.loads(SHIPPED.read_text())
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig",
                           "layout"}
    assert layout["playbackConfig"]["speed"] == 1.0
    ids = panel_ids(layout["layout"])
    assert len(ids) == len(set(ids))
    assert ids == list(layout["configById"])  # panels top to bottom in configById order
    assert ids[0].startswith("3D!") and all(i.startswith("Plot!") for i in ids[1:-1])
    assert ids[-1] == "RosOut!events"  # the breaches of d, at the column's foot
    assert layout["configById"]["RosOut!events"]["topicToRender"] == "/events"
    for pid, cfg in layout["configById"].items():
        if pid.startswith("Plot!"):
            assert cfg["xAxisVal"] == "timestamp"
            assert cfg["legendDisplay"] != "floating" and not cfg["showPlotValuesInLegend"]
            assert all(p["timestampMethod"] == "receiveTime" and p["enabled"]
                       for p in cfg["paths"])
            colours = [p["color"] for p in cfg["paths"]]
            assert len(set(colours)) == len(colours)  # series told apart by colour too
    assert not any("paper_two_agents" in p for p in message_paths(layout))  # no run id


@pytest.mark.slow  # real processes
def test_shipped_layout_fits_a_simulated_and_a_launched_run(sim_log, tmp_path):
    layout = json.loads(SHIPPED.read_text())
    check_against_log(layout, sim_log)
    log = tmp_path / "launch.mcap"
    r = run_formation("launch", TWO, "--set", "scenario.duration=2", "--record", log,
                      "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    check_against_log(layout, log)  # another run id: the same layout
    # and launch wrote the layout of its run beside the log
    beside = tmp_path / "launch.layout.json"
    assert summary["log"]["layout"] == str(beside)
    assert json.loads(beside.read_text())["configById"].keys() == layout["configById"].keys()


@pytest.mark.slow  # real processes
def test_ten_agent_launch_gets_its_layout_beside_the_log(ten_launch):
    log = ten_launch["mcap"]
    beside = log.with_name(log.stem + ".layout.json")
    assert ten_launch["summary"]["log"]["layout"] == str(beside)
    layout = json.loads(beside.read_text())
    check_against_log(layout, log)
    assert check_camera(layout, log)  # fixed over the whole run
    plots = [p for p in layout["configById"] if p.startswith("Plot!")]
    assert plots == ["Plot!distance", "Plot!formation", "Plot!u1", "Plot!u2"]
    u = layout["configById"]["Plot!u1"]["paths"] + layout["configById"]["Plot!u2"]["paths"]
    assert [p["label"] for p in u] == [f"agent {a}" for a in range(1, 11)]
    # drawn (darkened by Studio) in the discs' colours
    assert [p["color"] for p in u] == [agent_hex(k) for k in range(10)]  # the discs' colours
    # `formation layout LOG` gives the same file
    r = run_formation("layout", log)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == layout


def test_two_agent_camera_holds_the_run(sim_log):
    assert check_camera(json.loads(SHIPPED.read_text()), sim_log)  # fixed: the whole run


def test_layout_scales_with_the_number_of_agents():
    """A swarm: aggregates instead of one series per agent, and a view that holds the spread."""
    ids = tuple(range(1, 101))
    f = layout_mod.RunFacts(ids=ids, D=1.0, spread=12.0, bounds=(-20.0, -15.0, 30.0, 15.0))
    d = layout_mod.layout(f)
    plots = [p for p in d["configById"] if p.startswith("Plot!")]
    assert plots == ["Plot!distance", "Plot!formation", "Plot!umax"]
    cam = d["configById"]["3D!formation"]["cameraState"]
    assert cam["distance"] * scene.ASPECT_MIN_SWARM / 2 >= 12.0 + 1.0
    assert d["layout"]["splitPercentage"] == layout_mod.THREE_D_SHARE_SWARM  # the ring's room
    grid = d["configById"]["3D!formation"]["layers"]["grid"]
    assert grid["size"] >= 50 + 2 * cam["distance"] and grid["position"][:2] == [5.0, 0.0]
    small = layout_mod.layout(layout_mod.RunFacts(ids=(1, 2, 3), D=1.0, spread=1.0,
                                                  bounds=(0.0, 0.0, 1.0, 1.0)))
    assert [p for p in small["configById"] if p.startswith("Plot!u")] == ["Plot!u"]
    seven = layout_mod.layout(layout_mod.RunFacts(ids=tuple(range(1, 8)), D=1.0, spread=1.0,
                                                  bounds=(0.0, 0.0, 1.0, 1.0)))
    assert [len(c["paths"]) for p, c in seven["configById"].items() if p.startswith("Plot!u")] \
        == [5, 2]  # at most PER_PLOT series a plot


@pytest.mark.parametrize("args, message", [
    (["layout", "nope.mcap"], "nope.mcap: cannot open"),
    (["layout", "configs/nope.toml"], "no such file"),
    (["layout", str(TEN), "--set", "controller.D=-1"], "controller.D"),
    (["layout", "x.mcap", "--set", "a=1"], "--set applies to a scenario"),
])
def test_layout_mistakes_are_one_line(args, message, tmp_path):
    r = run_formation(*args)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


SHIPPED_SCENARIOS = sorted(CONFIGS.glob("*.toml"))
SWARMS = {p.name for p in SHIPPED_SCENARIOS if p.name.startswith("swarm_")}


@pytest.mark.parametrize("config", [
    pytest.param(p, id=p.stem, marks=[pytest.mark.slow] if p.name in SWARMS else [])
    for p in SHIPPED_SCENARIOS])
def test_every_shipped_scenario_is_framed_whole(config):
    """Every shipped scenario's layout holds every agent with its D circle at every step of
    its run on the reference simulator (what `formation layout CONFIG` frames), and at that
    zoom the scene draws each disc at least DISC_PX across (a swarm's too: the Studio check
    counts each disc's pixels)."""
    sc = scenario_mod.load(config, [])
    z = simulator.simulate(sc).z
    facts = layout_mod.facts(sc, z)
    layout = layout_mod.layout(facts)
    fixed = check_camera(layout, z=np.asarray(z).reshape(-1, sc.n, 2), D=sc.control.D)
    # the paper's scenes, the swarms' crossings: the whole story in view, start to end
    assert fixed or config.name == "hetero_ten_agents.toml"
    mpp = layout["configById"]["3D!formation"]["cameraState"]["distance"] / scene.PANEL_PX
    builder = scene.SceneBuilder(sc)
    assert 2 * builder.radius / mpp >= 0.95 * scene.DISC_PX  # the start's zoom is the run's
    # (labels clear of the discs at that zoom: tests/test_views.py)
