"""configs/foxglove_layout.json (issue 4): a layout Foxglove and Lichtblick import, whose
panels point at channels a log really has.

The format is the one Foxglove's "Import from file" reads: {"configById", "globalVariables",
"userNodes", "playbackConfig", "layout"}, ``layout`` a binary tree of panel ids
("<PanelType>!<id>") split by "row" or "column". The topics it names are checked against a log
written by ``formation simulate --record`` and read with mcap's own reader; message paths
against the JSON Schema embedded in that log for the topic's channel.
"""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader

from tools.scene import FRAME

from .conftest import CONFIGS, TEN, TWO, run_formation

pytestmark = pytest.mark.slow  # real processes and real Zenoh sessions

LAYOUT = CONFIGS / "foxglove_layout.json"
LAYOUT_RUN = "paper_two_agents"  # the run id its topics are written with


def load():
    return json.loads(LAYOUT.read_text())


def panel_ids(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) <= {"first", "second", "direction", "splitPercentage"}, node
    assert node["direction"] in ("row", "column")
    assert 0 < node.get("splitPercentage", 50) < 100
    return panel_ids(node["first"]) + panel_ids(node["second"])


def message_paths(layout) -> list[str]:
    """Every Plot series that is a message path (a number is a reference line)."""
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
    names = {path.split(".", 1)[0] for path in message_paths(layout)}
    for pid, cfg in layout["configById"].items():
        if pid.startswith("3D!"):
            names |= set(cfg.get("topics", {}))
            names |= {v for k, v in cfg.get("imageMode", {}).items() if k.endswith("Topic")}
    return names


def test_layout_format():
    layout = load()
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig",
                           "layout"}
    assert layout["playbackConfig"]["speed"] == 1.0
    ids = panel_ids(layout["layout"])
    assert len(ids) == len(set(ids)) == 4
    assert set(ids) == set(layout["configById"])  # every panel has a config, and no stray one
    assert {i.split("!")[0] for i in ids} == {"3D", "Plot"}
    three_d = next(cfg for i, cfg in layout["configById"].items() if i.startswith("3D!"))
    assert three_d["followTf"] == FRAME == "world"
    assert three_d["cameraState"]["perspective"] is False  # orthographic: top-down
    assert three_d["topics"]["/scene"]["visible"] is True
    distance = layout["configById"]["Plot!distance"]["paths"]
    assert [p["value"] for p in distance][:2] == ["/diagnostics.min_distance", "0.5"]
    for pid, cfg in layout["configById"].items():
        if pid.startswith("Plot!"):
            assert cfg["xAxisVal"] == "timestamp"
            assert all(p["timestampMethod"] == "receiveTime" and p["enabled"]
                       for p in cfg["paths"])


def _log_channels(path):
    with open(path, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    return {ch.topic: summary.schemas.get(ch.schema_id) for ch in summary.channels.values()}


@pytest.mark.parametrize("config", [TWO, TEN], ids=["two", "ten"])
def test_every_topic_and_field_exists_in_a_log(tmp_path, config):
    log = tmp_path / "sim.mcap"
    r = run_formation("simulate", config, "--set", "scenario.duration=1", "--record", log)
    assert r.returncode == 0, r.stderr
    channels = _log_channels(log)
    run = config.stem  # simulate's run id is the scenario's name
    layout = load()
    for topic in topics(layout):
        assert topic.replace(LAYOUT_RUN, run) in channels, topic
    assert channels["/scene"].name == "foxglove.SceneUpdate"
    for path in message_paths(layout):
        topic, *fields = path.split(".")
        schema = json.loads(channels[topic.replace(LAYOUT_RUN, run)].data)
        node = schema
        for name in fields:
            assert name in node.get("properties", {}), path
            node = node["properties"][name]
        assert "number" in (node["type"] if isinstance(node["type"], list) else [node["type"]])
