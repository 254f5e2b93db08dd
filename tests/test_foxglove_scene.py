"""The 3D scene (issue 12): colours told apart, labels beside the discs, graph above trails,
and a frame at the formation's centroid stamped like the scene.

Colours are compared in CIE76 (Lab distance), as given and as drawn with their alpha on the
3D panel's light background (244, 244, 245): below about 25 a person can hardly tell two apart.
The scene is read from a real log with mcap's reader and mcap-protobuf-support's decoder.
"""

from __future__ import annotations

import itertools
import json
import math

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from tools.log import layout as layout_mod
from tools.log import scene

BACKGROUND = (244, 244, 245)
CLASH = 25.0


def _lin(v: float) -> float:
    v /= 255
    return v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4


def lab(rgb255) -> tuple[float, float, float]:
    r, g, b = (_lin(v) for v in rgb255)

    def f(t: float) -> float:
        return t ** (1 / 3) if t > 216 / 24389 else (24389 / 27 * t + 16) / 116

    x = f((0.4124 * r + 0.3576 * g + 0.1805 * b) / 0.95047)
    y = f(0.2126 * r + 0.7152 * g + 0.0722 * b)
    z = f((0.0193 * r + 0.1192 * g + 0.9505 * b) / 1.08883)
    return (116 * y - 16, 500 * (x - y), 200 * (y - z))


def delta_e(p, q) -> float:
    return math.dist(lab(p), lab(q))


def drawn(rgb, a: float = 1.0):
    return [a * 255 * v + (1 - a) * bg for v, bg in zip(rgb, BACKGROUND, strict=True)]


NOT_AGENTS = {"D circle": scene.D_CIRCLE, "d circle": scene.SAFETY_CIRCLE,
              "graph edge": scene.GRAPH_EDGE, "repulsion": scene.REPULSION,
              "breach": scene.BREACH,
              "label box (white)": ((1.0, 1.0, 1.0), 1.0), "label text": scene.LABEL_TEXT,
              "background": (tuple(v / 255 for v in BACKGROUND), 1.0)}


@pytest.mark.parametrize("k", range(100))
def test_no_agent_colour_is_that_of_a_circle_edge_or_repulsion(k):
    """Up to a swarm of 100: no disc looks like a circle, an edge, a repulsion or a breach."""
    rgb = scene.agent_rgb(k)
    for what, (other, alpha) in NOT_AGENTS.items():
        given = delta_e(drawn(rgb), drawn(other))
        as_drawn = delta_e(drawn(rgb), drawn(other, alpha))
        assert min(given, as_drawn) >= CLASH, (k, what, given, as_drawn)


def test_agent_colours_differ_from_each_other():
    pairs = itertools.combinations(range(len(scene.PALETTE)), 2)
    worst = min((delta_e(drawn(scene.agent_rgb(i)), drawn(scene.agent_rgb(j))), i, j)
                for i, j in pairs)
    assert worst[0] >= CLASH, worst
    assert len(scene.PALETTE) >= 12  # up to twelve agents: one colour each, told apart
    assert scene.agent_hex(0) == "#002bff"


def test_swarm_colours_never_repeat_and_neighbours_differ():
    """Beyond the palette no colour repeats (issue 25: 1, 11, ..., 91 shared one), and agents
    a few ids apart (neighbours on a ring) are told apart."""
    colours = [scene.agent_rgb(k) for k in range(100)]
    assert len(set(colours)) == 100
    for k in range(100):
        for j in range(k + 1, min(k + 4, 100)):
            assert delta_e(drawn(colours[k]), drawn(colours[j])) >= CLASH, (k, j)


def test_the_clash_check_catches_the_old_palette():
    """The tab10 red and grey that the issue found: the check above would have failed."""
    red, grey = (0.84, 0.15, 0.16), (0.5, 0.5, 0.5)
    assert delta_e(drawn(red), drawn(scene.REPULSION[0])) < CLASH
    assert delta_e(drawn(grey), drawn(*scene.D_CIRCLE)) < CLASH


def _decoded(path, topics):
    decoder = DecoderFactory()
    out = []
    with open(path, "rb") as f:
        for schema, ch, m in make_reader(f).iter_messages(topics=topics, log_time_order=True):
            if ch.message_encoding == "protobuf":
                out.append((ch.topic, m.log_time, decoder.decoder_for("protobuf", schema)(m.data)))
            else:
                out.append((ch.topic, m.log_time, json.loads(m.data)))
    return out


def test_scene_of_a_real_log(sim_log):
    facts = layout_mod.facts_of_log(sim_log)
    msgs = _decoded(sim_log, ["/scene", "/tf", "formation/paper_two_agents/state"])
    scenes = [(t, m) for topic, t, m in msgs if topic == "/scene"]
    frames = {t: m for topic, t, m in msgs if topic == "/tf"}
    states = {t: m for topic, t, m in msgs if topic.endswith("/state")}
    assert len(scenes) == len(frames) > 20
    palette = {tuple(round(v, 6) for v in c) for c in scene.PALETTE}
    for t, update in scenes:
        tf = frames[t]  # a frame at the very time of each scene
        assert (tf.parent_frame_id, tf.child_frame_id) == (scene.FRAME, scene.FOLLOW_FRAME)
        assert tf.timestamp.seconds * 10**9 + tf.timestamp.nanos == t
        z = [(a["position"]["x"], a["position"]["y"]) for a in states[t]["agents"]]
        assert tf.translation.x == pytest.approx(sum(p[0] for p in z) / len(z))
        assert tf.translation.y == pytest.approx(sum(p[1] for p in z) / len(z))
        by_id = {e.id: e for e in update.entities}
        for k, (wx, wy) in enumerate(z):
            e = by_id[f"agent/{k + 1}"]
            assert e.timestamp.seconds * 10**9 + e.timestamp.nanos == t
            assert e.frame_id == scene.FRAME
            disc = e.cylinders[0]
            # in the frame "world": exactly where the world had the agent
            assert (disc.pose.position.x, disc.pose.position.y) == (wx, wy)
            c = (disc.color.r, disc.color.g, disc.color.b)
            assert tuple(round(v, 6) for v in c) in palette
            for line in e.lines:  # circles and trail: never the disc's colour at full alpha
                assert line.color.a < 1 or (line.color.r, line.color.g, line.color.b) != c
            assert all(line.scale_invariant for line in e.lines)
            label = e.texts[0]
            r = disc.size.x / 2
            assert r == 0.2  # the scenario's agent_radius: at this zoom a disc is wide enough
            assert label.scale_invariant and label.font_size == scene.LABEL_PX
            mpp = layout_mod.view_height(facts) / scene.PANEL_PX
            assert scene.DISC_PX * mpp <= 2 * r  # the disc is DISC_PX across at least
            assert label.text == str(k + 1)
        # every label's box (LABEL_PX high, a digit 0.6 of that wide) clear of every disc at
        # the layout's zoom
        discs = [(by_id[f"agent/{a}"].cylinders[0].pose.position.x,
                  by_id[f"agent/{a}"].cylinders[0].pose.position.y) for a in (1, 2)]
        for a in (1, 2):
            label = by_id[f"agent/{a}"].texts[0]
            half_w, half_h = 0.3 * len(label.text) * scene.LABEL_PX * mpp, \
                0.5 * scene.LABEL_PX * mpp
            for x, y in discs:
                dx, dy = label.pose.position.x - x, label.pose.position.y - y
                assert math.hypot(max(abs(dx) - half_w, 0), max(abs(dy) - half_h, 0)) > r
        graph = by_id["graph"].lines[0]
        # Studio draws lines in the order of their poses' heights, whatever their points' z
        assert graph.color.a < 0.5 and graph.pose.position.z == scene.Z_GRAPH  # faint
        trails = [by_id[f"agent/{a}"].lines[2] for a in (1, 2)]
        assert {t.pose.position.z for t in trails} == {scene.Z_TRAIL}
        assert scene.Z_TRAIL < scene.Z_GRAPH < scene.Z_REPULSION < scene.Z_BREACH
        for line in by_id["active_repulsion"].lines:
            assert line.pose.position.z == scene.Z_REPULSION
        for e in update.entities:
            assert all(p.z == 0 for line in e.lines for p in line.points)


def test_a_trail_reaches_back_to_the_start_in_bounded_size():
    trail = scene.Trail()
    for k in range(5000):
        trail.add((float(k), 0.0))
    xs = [x for x, _ in trail.xy()]
    assert len(xs) <= scene.TRAIL_POINTS + 1
    assert xs[0] == 0.0 and xs[-1] == 4999.0 and xs == sorted(xs)
    gaps = {b - a for a, b in zip(xs[:-2], xs[1:-1], strict=True)}
    assert len(gaps) == 1  # evenly thinned
