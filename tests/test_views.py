"""What a researcher reads in Foxglove (issue 25): each shipped layout and each scene's colours.

- every agent up to twelve has a colour of its own, told apart from every other (CIE76) in the
  3D panel, and the same in the plots;
- the id labels of the paper's scenes cover no disc at the layout's zoom, at any moment of the
  run, and a breach's text none either;
- every legend entry of every plot has room at 1600 x 900 (the plot's height in the layout's
  column against what its legend needs), and its title gives the time axis' unit;
- a realtime run's layout shows its deadlines and delays, a partial log says it is partial;
- breaches of d are marked in the scene and listed on /events, and the last scene of a run whose
  repulsion acts to the end shows it.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from tools.log import labels, scene
from tools.log import layout as layout_mod
from tools.log.breaches import Breaches
from world import scenario as scenario_mod
from world import simulator

from .conftest import CONFIGS, TEN, TWO
from .test_foxglove_scene import CLASH, delta_e, drawn

PAPER = [TWO, TEN]


def test_twelve_agents_twelve_colours_in_the_scene_and_in_the_plots():
    ids = tuple(range(1, 13))
    f = layout_mod.RunFacts(ids=ids, D=1.0, spread=3.0, bounds=(-3.0, -3.0, 3.0, 3.0))
    d = layout_mod.layout(f)
    discs = [scene.agent_rgb(k) for k in range(12)]
    for i, j in itertools.combinations(range(12), 2):
        assert delta_e(drawn(discs[i]), drawn(discs[j])) >= CLASH, (i, j)
    # twelve agents: more than PER_AGENT_MAX, an aggregate plot; ten: one series each
    ten = layout_mod.layout(layout_mod.RunFacts(ids=ids[:10], D=1.0, spread=3.0,
                                                bounds=(-3.0, -3.0, 3.0, 3.0)))
    series = [p for pid, c in ten["configById"].items() if pid.startswith("Plot!u")
              for p in c["paths"]]
    assert [p["label"] for p in series] == [f"agent {a}" for a in ids[:10]]
    for k, p in enumerate(series):  # the lines are drawn in the discs' own colours
        assert p["color"] == scene.agent_hex(k), (k, p["color"])
        assert p["value"] == f"/plots.agents[:]{{id=={k + 1}}}.u_norm"
    assert "Plot!umax" in d["configById"]


def _heights(node, px: float, out: dict[str, float]) -> dict[str, float]:
    """Each panel's height in a column of ``px`` pixels."""
    if isinstance(node, str):
        out[node] = px
        return out
    share = node.get("splitPercentage", 50) / 100
    if node["direction"] == "column":
        _heights(node["first"], px * share, out)
        _heights(node["second"], px * (1 - share), out)
    else:
        _heights(node["first"], px, out)
        _heights(node["second"], px, out)
    return out


def _layouts():
    ids10, ids100 = tuple(range(1, 11)), tuple(range(1, 101))
    out = {"shipped": json.loads((CONFIGS / "foxglove_layout.json").read_text())}
    for name, ids in (("ten", ids10), ("swarm", ids100), ("two", (1, 2))):
        for realtime in (False, True):
            f = layout_mod.RunFacts(ids=ids, D=1.0, spread=5.0, bounds=(-5.0, -5.0, 5.0, 5.0),
                                    realtime=realtime)
            out[f"{name}{' realtime' if realtime else ''}"] = layout_mod.layout(f)
    return out


@pytest.mark.parametrize("name, layout", list(_layouts().items()))
def test_every_legend_entry_has_room_at_1600_by_900(name, layout):
    heights = _heights(layout["layout"], layout_mod.COLUMN_PX, {})
    for pid, cfg in layout["configById"].items():
        if not pid.startswith("Plot!"):
            continue
        assert cfg["legendDisplay"] == "left" and cfg["showLegend"]
        need = layout_mod.legend_px(len(cfg["paths"]))
        assert heights[pid] >= need - 0.5, (name, pid, heights[pid], need)  # 0.01 % rounding
        # and its labels fit the legend's width (a character about 7 px, a swatch 40 px)
        assert all(7 * len(p["label"]) + 40 <= cfg["sidebarDimension"] for p in cfg["paths"])
        colours = [p["color"] for p in cfg["paths"]]
        assert len(set(colours)) == len(colours)
        assert cfg["foxglovePanelTitle"].endswith("over t [s]")  # the time axis' unit


def test_a_realtime_run_shows_its_deadlines_and_a_partial_log_says_so():
    f = layout_mod.RunFacts(ids=(1, 2), D=1.0, spread=3.0, bounds=(-3.0, -1.0, 3.0, 1.0),
                            realtime=True, held=37.0, duration=60.0)
    d = layout_mod.layout(f)
    paths = [p["value"] for p in d["configById"]["Plot!realtime"]["paths"]]
    assert paths == ["/realtime.missed_share", "/realtime.late_agents",
                     "/realtime.delay_p99"]
    assert d["configById"]["3D!formation"]["foxglovePanelTitle"].startswith(
        "PARTIAL LOG: 37.0 of 60 s")
    lockstep = layout_mod.layout(layout_mod.RunFacts(ids=(1, 2), D=1.0, spread=3.0,
                                                     bounds=(-3.0, -1.0, 3.0, 1.0)))
    assert "Plot!realtime" not in lockstep["configById"]


def _decode(update):
    """A SceneUpdate as a reader of the log sees it (mcap-protobuf-support's decoder)."""
    s = scene.protobuf_schema("foxglove.SceneUpdate")
    schema = Schema(id=1, name=s.name, encoding=s.encoding, data=s.data)
    return DecoderFactory().decoder_for("protobuf", schema)(update.encode())


def _label_boxes(update, mpp):
    out = []
    for e in update.entities:
        for t in e.texts:
            hw, hh = labels.box_half(t.text, t.font_size, mpp)
            out.append((t.pose.position.x, t.pose.position.y, hw - labels.PAD_PX * mpp,
                        hh - labels.PAD_PX * mpp, t.text))
    return out


@pytest.mark.parametrize("config, over", [(c, o) for c in PAPER
                                          for o in ([], ["controller.epsilon=1"])],
                         ids=lambda v: getattr(v, "stem", None) or ("eps1" if v else "paper"))
@pytest.mark.timeout(120)  # the ten agents' run on the reference simulator, twice: 30 s when busy
def test_labels_cover_no_disc_at_the_layouts_zoom(config, over):
    """Every half second of the paper's runs (and at epsilon 1, where the ten agents breach d),
    no label's text covers a disc at the zoom of the run's layout."""
    sc = scenario_mod.load(config, over)
    z = np.asarray(simulator.simulate(sc).z).reshape(-1, sc.n, 2)
    f = layout_mod.facts(sc, z)
    mpp = layout_mod.view_height(f) / scene.PANEL_PX
    builder = scene.SceneBuilder(sc)
    br = Breaches(sc.ids, sc.safety())
    covered, breached = [], False
    for k in range(0, len(z), 10):
        br.step(k * sc.dt, z[k])
        if k % 50:
            continue
        recent = br.take_recent()
        breached |= bool(recent)
        update = _decode(builder.update(k * sc.dt, z[k].tolist(), [], recent, br.places))
        discs = [(e.cylinders[0].pose.position.x, e.cylinders[0].pose.position.y)
                 for e in update.entities if e.cylinders]
        r = builder.radius
        for x, y, hw, hh, text in _label_boxes(update, mpp):
            for cx, cy in discs:
                gap = math.hypot(max(abs(x - cx) - hw, 0), max(abs(y - cy) - hh, 0))
                if gap < r:
                    covered.append((k, text, round(gap, 3)))
    assert not covered, covered[:5]
    assert breached == (config == TEN and bool(over))  # a breach's text was placed too


def _messages(path, topic):
    dec = DecoderFactory()
    with open(path, "rb") as fh:
        for schema, _ch, m in make_reader(fh).iter_messages(topics=[topic]):
            yield m.log_time, dec.decoder_for("protobuf", schema)(m.data)


@pytest.mark.slow  # a real process
def test_breaches_are_marked_and_listed(tmp_path):
    """The ten agents at epsilon 1 breach d (7 and 9 at 3.05 s): the scene rings them (above
    the discs) with their distance, /events says when it begins and ends, and the place stays
    marked to the end."""
    from .conftest import run_formation

    log = tmp_path / "eps1.mcap"
    r = run_formation("simulate", TEN, "--set", "controller.epsilon=1", "--set",
                      "scenario.duration=6", "--record", log)
    assert r.returncode == 0, r.stderr
    events = [m.message for _, m in _messages(log, "/events")]
    assert events[0] == scene.KEY  # the key to the scene, first
    assert events[1].startswith("breaches of the safety distance d = 0.5 m")
    assert any(e.startswith("breach of d: agents 7 and 9") for e in events), events
    assert any(e.startswith("breach of d over: agents 7 and 9") for e in events), events
    assert events[-1].startswith("end of the log") and "breach" in events[-1]
    ringed, marked_at_end = False, None
    for _t, update in _messages(log, "/scene"):
        br = next(e for e in update.entities if e.id == "breach")
        if br.texts:
            ringed = True
            assert br.texts[0].text.startswith("7-9 inside d")
            assert br.lines[0].pose.position.z == scene.Z_BREACH > 0.025  # above the discs
        marked_at_end = br
    assert ringed
    assert marked_at_end.lines and not marked_at_end.texts  # over, and still marked


@pytest.mark.slow  # a real process
def test_the_last_scene_keeps_the_repulsion_that_acts(tmp_path):
    """The RPA pair stays stuck with its repulsion on to the end (issue 25: the last scene had
    no active pair, because no command comes after the last state)."""
    from .conftest import run_formation

    log = tmp_path / "rpa.mcap"
    r = run_formation("simulate", TWO, "--set", "scenario.method=rpa", "--set",
                      "scenario.duration=10", "--record", log)
    assert r.returncode == 0, r.stderr
    last = list(_messages(log, "/scene"))[-1][1]
    rep = next(e for e in last.entities if e.id == "active_repulsion")
    assert rep.lines and len(rep.lines[0].points) == 2  # the pair's segment
    assert len(rep.lines[1].points) == 2 * 2 * 24  # a ring round each of the two discs


def test_a_swarm_scene_message_stays_light():
    """swarm_100's /scene messages weighed 630-700 kB (every agent's 300-point trail and
    48-point circles, ten times a second): a swarm's scene draws trails of at most
    TRAIL_POINTS_SWARM points and circles of CIRCLE_POINTS_SWARM, under 300 kB a message
    with every trail full, each still reaching back to the start."""
    sc = scenario_mod.load(CONFIGS / "swarm_100.toml", [])
    builder = scene.SceneBuilder(sc)
    z = np.array([a.position for a in sc.agents], dtype=float)
    for k in range(2000):  # full trails: a straight walk of every agent from its start
        for i, a in enumerate(sc.ids):
            builder.trails[a].add((z[i, 0] + 0.01 * k, z[i, 1]))
    update = builder.update(20.0, (z + [20.0, 0.0]).tolist(), [])
    size = len(update.encode())
    assert size < 300_000, size
    decoded = _decode(update)
    for e in decoded.entities:
        if e.id.startswith("agent/"):
            trail = e.lines[2]
            assert len(trail.points) <= scene.TRAIL_POINTS_SWARM + 1
            assert trail.points[0].x == pytest.approx(e.cylinders[0].pose.position.x - 20.0)
            assert [len(c.points) for c in e.lines[:2]] == [scene.CIRCLE_POINTS_SWARM] * 2
    ten = scene.SceneBuilder(scenario_mod.load(CONFIGS / "paper_ten_agents.toml", []))
    assert ten.trails[1].most == scene.TRAIL_POINTS  # the paper's scenes keep their detail


@pytest.mark.slow  # a real process
def test_a_swarms_plots_are_read_without_its_scene(tmp_path):
    """Studio preloads the plots', the events' and the transforms' channels whole: in a swarm's
    log they sit in chunks of their own, so reading them decompresses none of the scene's
    bytes (with /tf in the scene's chunks, Studio read 246 MB to fill swarm_100's plots)."""
    from .conftest import run_formation

    log = tmp_path / "swarm.mcap"
    r = run_formation("simulate", CONFIGS / "swarm_25.toml", "--set", "scenario.duration=3",
                      "--record", log)
    assert r.returncode == 0, r.stderr
    with open(log, "rb") as fh:
        summary = make_reader(fh).get_summary()
    light = {cid for cid, c in summary.channels.items()
             if c.topic in ("/plots", "/events", "/realtime", "/tf")}
    assert light
    chunks = summary.chunk_indexes
    mine = [c for c in chunks if set(c.message_index_offsets) & light]
    assert mine and all(set(c.message_index_offsets) <= light for c in mine)
    total = sum(c.uncompressed_size for c in chunks)
    assert sum(c.uncompressed_size for c in mine) < 0.01 * total
    counts = summary.statistics.channel_message_counts
    with open(log, "rb") as fh:  # every message still there, read back in order
        plots = [m.log_time for _, ch, m in make_reader(fh).iter_messages(topics=["/plots"])]
    assert len(plots) == counts[next(c for c in light if summary.channels[c].topic == "/plots")]
    assert plots == sorted(plots)
