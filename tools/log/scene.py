"""The 3D scene of a run in Foxglove's own schemas (foxglove.SceneUpdate, foxglove.FrameTransform).

Per agent: a disc of its radius, its sensing circle D and safety circle d (in a heterogeneous
team, docs/heterogeneous.md: its body of its own safety radius r_i, its own D, and the d_ab
= 2 r_i it keeps from an agent of its own size), its trail, its
formation target z_i* (eq. 5) and its id beside the disc; the formation graph's edges; the
pairs whose repulsion is active, in metres. The entities are written in the frame "world",
where the agents are, so the layout's 3D panel, fixed over the run's bounding box in "world"
(tools/log/layout.py), draws them from the log's first instant without any transform (Studio
1.48, opening a log at its first instant, may draw before the first /tf message is in). The
frame "formation" sits at the agents' centroid, unrotated, in "world" (a
foxglove.FrameTransform on /tf at the scene's times), for a user who picks it in the panel's
settings to follow the formation instead.

Colours: every agent has one of ``PALETTE`` (saturated hues); circles, graph edges and
repulsion segments use greys and red, which no agent colour comes near (tests check the
CIE76 distance), so a disc is never mistaken for a circle or a segment.
Drawing order, bottom to top (z in metres; the 3D panel looks down): trails and circles, the
graph edges (opaque, so trails never hide them), the repulsion segments, the discs, the labels.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Mapping, Sequence

from foxglove import Schema
from foxglove.messages import (
    Color,
    CylinderPrimitive,
    FrameTransform,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from tools.log import labels
from world.scenario import Scenario

FRAME = "world"
FOLLOW_FRAME = "formation"  # child of FRAME at the agents' centroid
TRAIL_POINTS = 300  # at most this many points per trail; it always reaches back to t = 0
# A swarm's scene is lighter: every /scene message holds every agent's trail and circles, and
# with 100 agents at the paper scenes' 300 trail points and 48 per circle a message weighed
# 700 kB (a 400 MB log whose plots Studio loaded slowly). At a swarm's zoom (~0.1 m a pixel)
# a trail point every metre or so and a 1 m circle of 24 points still draw smooth lines.
TRAIL_POINTS_SWARM, CIRCLE_POINTS, CIRCLE_POINTS_SWARM = 60, 48, 24
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
RGB = tuple[float, float, float]

# Twelve colours, at least 37 CIE76 units from each other and 30 from every colour below (as
# given and as drawn on the panel's light background): the paper's scenes give every agent its
# own. The Plot panels draw lines only (tools/log/layout.py), so a dark colour is a dark line,
# not the black points of Foxglove's default markers.
PALETTE: tuple[RGB, ...] = (
    (0.0, 0.167, 1.0),  # blue
    (0.9, 0.6, 0.0),  # orange
    (0.135, 0.765, 0.293),  # green
    (0.833, 0.068, 0.45),  # crimson pink
    (0.075, 0.783, 0.925),  # cyan
    (0.713, 0.765, 0.135),  # olive
    (0.812, 0.235, 0.865),  # violet
    (0.5, 1.0, 0.0),  # lime
    (0.168, 0.486, 0.932),  # sky blue
    (0.075, 0.925, 0.713),  # aquamarine
    (0.307, 0.04, 0.36),  # plum
    (0.173, 0.36, 0.04),  # forest green
)
# Beyond the palette (swarms): hues 137.5 degrees apart (the golden angle, so neighbouring ids
# never look alike), skipping the reds of the repulsion, in three lightnesses: no colour
# repeats, so an agent's colour follows it through a crossing.
SWARM_HUES = (20.0, 340.0)  # [deg] the range used
SWARM_LIGHTNESS = (0.45, 0.6, 0.32)
# (rgb, alpha) of what is not an agent
D_CIRCLE = ((0.6, 0.6, 0.6), 0.7)  # sensing distance D: light grey
SAFETY_CIRCLE = ((0.35, 0.35, 0.35), 0.9)  # safety distance d: dark grey
GRAPH_EDGE = ((0.55, 0.55, 0.55), 0.45)  # formation graph: faint grey (a swarm has hundreds)
REPULSION = ((0.85, 0.05, 0.05), 0.9)  # active repulsion: red
BREACH = ((0.0, 0.0, 0.0), 1.0)  # a pair inside d: a thick black ring, on top of everything
LABEL_TEXT = ((0.0, 0.0, 0.0), 1.0)  # black: Foxglove boxes dark text in white
# What the scene draws in pixels, whatever the zoom (Foxglove's scale-invariant lines and
# texts): a swarm's view is ~75 m high, where a 0.02 m line is a fifth of a pixel and a 0.3 m
# text 3 px high. A disc is drawn at least DISC_PX across at the layout's zoom (the agent's
# radius is for pictures only: collisions are counted at d): a swarm's 0.2 m disc would be
# 4 px across.
DISC_PX = 10.0  # [px]
LABEL_PX, LABEL_PX_SWARM = 16.0, 12.0  # id labels' font size [px], beyond SWARM agents
CIRCLE_PX, TRAIL_PX, GRAPH_PX, REPULSION_PX = 1.25, 1.5, 1.0, 4.0  # line widths [px]
# an agent under active repulsion also gets a red ring just outside its disc (RING_PX beyond
# it, RING_WIDTH_PX wide): a close pair's segment lies under its two discs, the rings do not
BREACH_PX, RING_PX, RING_WIDTH_PX = 5.0, 3.0, 2.5
# The view a layout gives the 3D panel (tools/log/layout.py): top-down, orthographic, every agent
# with its D circle and label at every moment, for a panel at least ASPECT_MIN as wide as it
# is high (ASPECT_MIN_SWARM beyond SWARM agents, whose layout gives the 3D panel more width)
ASPECT_MIN, ASPECT_MIN_SWARM, SWARM = 0.75, 0.9, 10
# The scene is drawn (labels placed, discs sized) for a view VIEW_SLACK times as high as the one
# that holds the agents at the start: the layout, written once the run is over, shows the run's
# whole bounding box when it fits that view (the ten agents drift 8.4 m: 1.32 times their
# start's view) and follows the centroid otherwise. A view less high than the one drawn for
# only moves the labels a little further from their discs. A swarm's crossing keeps its
# extent (1.01 for swarm_25); its discs and labels stay as small as can be read.
VIEW_SLACK, VIEW_SLACK_SWARM = 1.35, 1.05
MARGIN = 0.6  # [m] beyond the D circles
PANEL_PX = 800  # a 3D panel's height on a 1600 x 900 screen [px], for placing the labels
# Heights [m] of each kind, bottom to top (discs are 0.05 m tall, centred on z = 0). Studio
# draws every line as transparent, without depth, in the order of their poses' heights
# (three.js sorts transparent objects back to front by their origin): so a line's height is
# its pose's, and its points lie at z = 0 of that pose. An active repulsion lies above the
# graph edges: it is the event to see, and under an opaque edge a close pair's red segment
# showed only as two hairlines beside it.
# A breach's ring lies above the discs (their top is at 0.025 m): nothing hides it.
Z_TRAIL, Z_GRAPH, Z_REPULSION, Z_BREACH, Z_LABEL = 0.0, 0.005, 0.012, 0.04, 0.3
# The key to what the scene draws, the first line of /events (the layout's events panel)
KEY = ("key to the 3D panel: light grey circle: an agent's sensing distance D; dark grey "
       "circle: its safety distance d; faint grey lines: the formation graph; red segment and "
       "red rings: a pair whose repulsion acts; thick black ring: a pair inside d (a black "
       "cross: where a breach came closest); small dot in an agent's colour: its formation "
       "target z_i*; line in its colour: its trail since t = 0")


def agent_rgb(k: int) -> RGB:
    """The colour of the k-th agent (in scenario order)."""
    if k < len(PALETTE):
        return PALETTE[k]
    lo, hi = SWARM_HUES
    hue = (lo + (k * 137.508) % (hi - lo)) / 360
    r, g, b = colorsys.hls_to_rgb(hue, SWARM_LIGHTNESS[k % len(SWARM_LIGHTNESS)], 0.95)
    return (round(r, 4), round(g, 4), round(b, 4))


def agent_hex(k: int) -> str:
    return "#" + "".join(f"{round(255 * v):02x}" for v in agent_rgb(k))


def _color(rgb: RGB, a: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _pose(x: float, y: float, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_IDENTITY)


def _line(kind: LinePrimitiveLineType, pts: list[tuple[float, float]], px: float,
          color: Color, height: float) -> LinePrimitive:
    """A line ``px`` pixels wide at any zoom, at ``height`` (its pose's: see Z_TRAIL)."""
    return LinePrimitive(type=kind, pose=_pose(0.0, 0.0, height), thickness=px,
                         scale_invariant=True, points=[Point3(x=x, y=y, z=0.0) for x, y in pts],
                         color=color)


def _ring(x: float, y: float, radius: float, n: int) -> list[tuple[float, float]]:
    return [(x + radius * math.cos(2 * math.pi * k / n), y + radius * math.sin(2 * math.pi * k / n))
            for k in range(n)]


def _circle(x: float, y: float, radius: float, color: Color,
            n: int = CIRCLE_POINTS) -> LinePrimitive:
    return _line(LinePrimitiveLineType.LineLoop, _ring(x, y, radius, n), CIRCLE_PX, color, Z_TRAIL)



def timestamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


_PROTOBUF = {"foxglove.SceneUpdate": SceneUpdate, "foxglove.FrameTransform": FrameTransform,
             "foxglove.Log": Log}


def protobuf_schema(name: str) -> Schema:
    """Foxglove's published protobuf schema of one of the scene's message types."""
    return _PROTOBUF[name].get_schema()


def is_protobuf(name: str | None) -> bool:
    return name in _PROTOBUF


def centroid(z: Sequence[Sequence[float]]) -> tuple[float, float]:
    n = max(len(z), 1)
    return sum(p[0] for p in z) / n, sum(p[1] for p in z) / n


class Trail:
    """Where an agent has been since the start, in at most ``most`` points: when full,
    every other point goes and only every second update is kept from then on. (A trail of the
    last few seconds would vanish under a formation that has converged.)"""

    def __init__(self, most: int = TRAIL_POINTS) -> None:
        self.most = most
        self.pts: list[tuple[float, float]] = []
        self.stride = 1
        self.seen = 0
        self.last: tuple[float, float] | None = None

    def add(self, p: tuple[float, float]) -> None:
        if self.seen % self.stride == 0:
            self.pts.append(p)
            if len(self.pts) > self.most:
                self.pts = self.pts[::2]
                self.stride *= 2
        self.seen += 1
        self.last = p

    def xy(self) -> list[tuple[float, float]]:
        """The kept points and the newest one (the trail ends at the disc)."""
        if self.last is not None and (not self.pts or self.pts[-1] is not self.last):
            return [*self.pts, self.last]
        return list(self.pts)

    def points(self, dx: float = 0.0, dy: float = 0.0) -> list[tuple[float, float]]:
        return [(x + dx, y + dy) for x, y in self.xy()]


def view_height(spread: float, target_spread: float, D: float, n: int) -> float:
    """How many metres the layout's 3D panel shows top to bottom (orthographic: the camera's
    distance is the height), for n agents that go at most ``spread`` metres from their
    centroid, and formation targets at most ``target_spread``: every agent with its D circle
    and every target (where the agents are heading: in the two-agent scenario they start 7 m
    from the centroid, the agents 3 m)."""
    radius = max(spread + D, target_spread + 0.3) + MARGIN
    return 2 * radius / (ASPECT_MIN if n <= SWARM else ASPECT_MIN_SWARM)


def metres_per_px(sc: Scenario) -> float:
    """How many metres a pixel is in the view the scene is drawn for: VIEW_SLACK times the view
    that holds the start (the layout's view is at most that high, or follows the centroid)."""
    z = [a.position for a in sc.agents]
    cx, cy = centroid(z)
    index = {a.id: k for k, a in enumerate(sc.agents)}
    spread = target_spread = 0.0
    for k, a in enumerate(sc.agents):
        spread = max(spread, math.hypot(z[k][0] - cx, z[k][1] - cy))
        if (t := target(sc.neighbours_of(a.id), index, z)) is not None:
            target_spread = max(target_spread, math.hypot(t[0] - cx, t[1] - cy))
    slack = VIEW_SLACK if len(z) <= SWARM else VIEW_SLACK_SWARM
    return slack * view_height(spread, target_spread, largest_D(sc), len(z)) / PANEL_PX


def largest_D(sc: Scenario) -> float:
    """The largest sensing distance of the team (each agent's own, in a heterogeneous one)."""
    return max(p.D for p in sc.laws)


def target(nb, index: dict[int, int], z) -> tuple[float, float] | None:
    """z_i* = mean over N_i of (z_j + c_ji)   (eq. 5), for an agent whose neighbours and
    offsets are ``nb``; None without neighbours."""
    if not nb:
        return None
    sx = sum(z[index[j]][0] + c[0] for j, c in nb)
    sy = sum(z[index[j]][1] + c[1] for j, c in nb)
    return (sx / len(nb), sy / len(nb))


class SceneBuilder:
    """Scene updates and the formation frame of one run.

    ``time_origin_ns`` is added to sim time in every header stamp, as in the log's log_time,
    so the 3D panel finds the transform of each entity's time.
    """

    def __init__(self, scenario: Scenario, time_origin_ns: int = 0) -> None:
        self.sc = scenario
        self.origin = time_origin_ns
        self.ids = scenario.ids
        self.index = {a: k for k, a in enumerate(self.ids)}
        swarm = len(self.ids) > SWARM
        self.trails = {a: Trail(TRAIL_POINTS_SWARM if swarm else TRAIL_POINTS) for a in self.ids}
        self.circle_points = CIRCLE_POINTS_SWARM if swarm else CIRCLE_POINTS
        self.neighbours = {a: scenario.neighbours_of(a) for a in self.ids}
        # at the layout's zoom: a disc at least DISC_PX across; labels are placed around the
        # discs in metres of that zoom (tools/log/labels.py)
        self.mpp = mpp = metres_per_px(scenario)
        # each agent's D and safety circle; its body: its own safety radius in a team that
        # has radii, else the scenario's agent_radius (for pictures only)
        self.D = {a: scenario.control_of(a).D for a in self.ids}
        half = dict(zip(self.ids, scenario.radius, strict=True))
        self.d = {a: 2 * half[a] for a in self.ids}
        self.body = {a: max(half[a] if scenario.radii else scenario.agent_radius,
                            DISC_PX / 2 * mpp) for a in self.ids}
        self.radius = min(self.body.values())  # the smallest disc drawn
        self.largest = max(self.body.values())  # labels keep clear of discs this large
        self.label_px = LABEL_PX if len(self.ids) <= SWARM else LABEL_PX_SWARM

    def _stamp(self, t: float) -> Timestamp:
        return timestamp(self.origin + int(round(t * 1e9)))

    def frame(self, t: float, z: Sequence[Sequence[float]]) -> FrameTransform:
        """The formation frame at sim time t: at the centroid of the positions z, unrotated."""
        cx, cy = centroid(z)
        return FrameTransform(timestamp=self._stamp(t), parent_frame_id=FRAME,
                              child_frame_id=FOLLOW_FRAME,
                              translation=Vector3(x=cx, y=cy, z=0.0), rotation=_IDENTITY)

    def update(self, t: float, z: Sequence[Sequence[float]],
               active_pairs: Sequence[tuple[int, int]],
               breaches: Mapping[tuple[int, int], float] | None = None,
               places: Sequence[tuple[float, float]] = ()) -> SceneUpdate:
        """The scene at sim time t; z[k] is the position of agent ids[k]. ``breaches``: the
        pairs inside d since the last update (their closest distance), ``places``: where past
        breaches came closest (world coordinates)."""
        ts = self._stamp(t)
        z = [(p[0], p[1]) for p in z]
        for k, a in enumerate(self.ids):
            self.trails[a].add(z[k])
        texts = [str(a) for a in self.ids]
        spots, placer = labels.place(z, texts, self.largest, self.label_px, self.mpp)
        entities = []
        for k, a in enumerate(self.ids):
            x, y = z[k]
            r = self.body[a]
            rgb = agent_rgb(k)
            target = self._target(a, z)
            spheres = []
            if target is not None:
                spheres.append(SpherePrimitive(pose=_pose(*target), color=_color(rgb, 0.5),
                                               size=Vector3(x=0.2, y=0.2, z=0.2)))
            lx, ly = spots[k]
            entities.append(SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"agent/{a}",
                cylinders=[CylinderPrimitive(
                    pose=_pose(x, y), size=Vector3(x=2 * r, y=2 * r, z=0.05),
                    bottom_scale=1.0, top_scale=1.0, color=_color(rgb))],
                lines=[_circle(x, y, self.D[a], _color(*D_CIRCLE), self.circle_points),
                       _circle(x, y, self.d[a], _color(*SAFETY_CIRCLE), self.circle_points),
                       _line(LinePrimitiveLineType.LineStrip, self.trails[a].points(),
                             TRAIL_PX, _color(rgb, 0.6), Z_TRAIL)],
                spheres=spheres,
                texts=[TextPrimitive(pose=_pose(lx, ly, Z_LABEL), billboard=True,
                                     font_size=self.label_px, scale_invariant=True,
                                     color=_color(*LABEL_TEXT), text=texts[k])]))
        edges = self._segments([(e.src, e.dst) for e in self.sc.edges], z)
        entities.append(SceneEntity(timestamp=ts, frame_id=FRAME, id="graph", lines=[
            _line(LinePrimitiveLineType.LineList, edges, GRAPH_PX, _color(*GRAPH_EDGE), Z_GRAPH)
        ] if edges else []))
        entities.append(self._repulsion(ts, active_pairs, z))
        entities.append(self._breaches(ts, breaches or {}, z,
                                       list(places), placer))
        return SceneUpdate(entities=entities)

    def _segments(self, pairs, z) -> list[tuple[float, float]]:
        """The end points of a segment between the agents of each pair."""
        pts = []
        for a, b in pairs:
            pts += [z[self.index[a]], z[self.index[b]]]
        return pts

    def _repulsion(self, ts: Timestamp, pairs, z) -> SceneEntity:
        """Each active pair's segment, and a red ring just outside the disc of every agent in
        one (a close pair's segment lies under its discs; the rings show at any zoom)."""
        if not pairs:
            lines = []
        else:
            rings = []
            for k in sorted({self.index[a] for pair in pairs for a in pair}):
                ring = self.body[self.ids[k]] + RING_PX * self.mpp
                loop = _ring(z[k][0], z[k][1], ring, 24)
                rings += [q for seg in zip(loop, loop[1:] + loop[:1], strict=True) for q in seg]
            lines = [_line(LinePrimitiveLineType.LineList, self._segments(pairs, z),
                           REPULSION_PX, _color(*REPULSION), Z_REPULSION),
                     _line(LinePrimitiveLineType.LineList, rings, RING_WIDTH_PX,
                           _color(*REPULSION), Z_REPULSION)]
        return SceneEntity(timestamp=ts, frame_id=FRAME, id="active_repulsion",
                           lines=lines)

    def _breaches(self, ts: Timestamp, breaches: Mapping[tuple[int, int], float], z,
                  places, placer: labels.Placer) -> SceneEntity:
        """A thick black ring round each pair inside d, with its distance; a small black cross
        where each past breach came closest."""
        lines, texts = [], []
        for (a, b), dist in sorted(breaches.items()):
            (xa, ya), (xb, yb) = z[self.index[a]], z[self.index[b]]
            mx, my = (xa + xb) / 2, (ya + yb) / 2
            rad = (math.hypot(xb - xa, yb - ya) / 2 + max(self.body[a], self.body[b])
                   + 2 * BREACH_PX * self.mpp)
            lines.append(_line(LinePrimitiveLineType.LineLoop, _ring(mx, my, rad, 36),
                               BREACH_PX, _color(*BREACH), Z_BREACH))
            text = f"{a}-{b} inside d: {dist:.2f} m"
            tx, ty = placer.near(mx, my, rad, text, -math.pi / 2)  # below it, if free
            texts.append(TextPrimitive(
                pose=_pose(tx, ty, Z_LABEL), billboard=True,
                font_size=self.label_px, scale_invariant=True, color=_color(*BREACH),
                text=text))
        if places:
            s = 4 * self.mpp
            pts = [q for x, y in places
                   for q in ((x - s, y - s), (x + s, y + s), (x - s, y + s), (x + s, y - s))]
            lines.append(_line(LinePrimitiveLineType.LineList, pts, 2.0, _color(*BREACH),
                               Z_BREACH))
        return SceneEntity(timestamp=ts, frame_id=FRAME, id="breach", lines=lines,
                           texts=texts)

    def _target(self, a: int, z) -> tuple[float, float] | None:
        return target(self.neighbours[a], self.index, z)
