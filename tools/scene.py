"""The 3D scene of a run in Foxglove's own schemas (foxglove.SceneUpdate, foxglove.FrameTransform).

Per agent: a disc of its radius, its sensing circle D and safety circle d, its trail, its
formation target z_i* (eq. 5) and its id beside the disc; the formation graph's edges; the
pairs whose repulsion is active, in metres. The frame "formation" sits at the agents' centroid,
unrotated, in the frame "world" (a foxglove.FrameTransform on /tf at the scene's times): a 3D
panel that follows it keeps the whole formation in view however far it drifts. The entities
are written in "formation" (world coordinates minus the centroid of that moment), so a panel
showing that frame draws them even before it has any transform (Studio 1.48, opening a log at
its first instant, may draw its first frame before the /tf message is in); shown in "world"
they land exactly where the agents were.

Colours: every agent has one of ``PALETTE`` (saturated hues); circles, graph edges and
repulsion segments use greys and red, which no agent colour comes near (tests check the
CIE76 distance), so a disc is never mistaken for a circle or a segment.
Drawing order, bottom to top (z in metres; the 3D panel looks down): trails and circles, the
repulsion segments, the graph edges (opaque, so trails never hide them), the discs, the labels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from foxglove import Schema
from foxglove.messages import (
    Color,
    CylinderPrimitive,
    FrameTransform,
    LinePrimitive,
    LinePrimitiveLineType,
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

from world.scenario import Scenario

FRAME = "world"
FOLLOW_FRAME = "formation"  # child of FRAME at the agents' centroid
TRAIL_POINTS = 300  # at most this many points per trail; it always reaches back to t = 0
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
RGB = tuple[float, float, float]

# Ten hues, HSL lightness 0.45-0.55, at least 38 CIE76 units from each other and 30 from every
# colour below (as given and as drawn on the panel's light background). Not darker: Foxglove's
# Plot draws each sample as a point of the series' colour darkened by 30 % lightness, and a
# darker hue would turn those points black, alike for every agent. Agents beyond ten reuse them.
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
)
# (rgb, alpha) of what is not an agent
D_CIRCLE = ((0.6, 0.6, 0.6), 0.7)  # sensing distance D: light grey
SAFETY_CIRCLE = ((0.35, 0.35, 0.35), 0.9)  # safety distance d: dark grey
GRAPH_EDGE = ((0.2, 0.2, 0.2), 1.0)  # formation graph: near black, opaque
REPULSION = ((0.85, 0.05, 0.05), 0.9)  # active repulsion: red
LABEL_TEXT = ((0.0, 0.0, 0.0), 1.0)  # black: Foxglove boxes dark text in white
# heights [m] of each kind, bottom to top (discs are 0.05 m tall, centred on z = 0)
Z_TRAIL, Z_REPULSION, Z_GRAPH, Z_LABEL = 0.0, 0.005, 0.012, 0.3


def agent_rgb(k: int) -> RGB:
    """The colour of the k-th agent (in scenario order)."""
    return PALETTE[k % len(PALETTE)]


def agent_hex(k: int) -> str:
    return "#" + "".join(f"{round(255 * v):02x}" for v in agent_rgb(k))


def _color(rgb: RGB, a: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _pose(x: float, y: float, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_IDENTITY)


def _circle(x: float, y: float, radius: float, color: Color, n: int = 48) -> LinePrimitive:
    pts = [Point3(x=x + radius * math.cos(2 * math.pi * k / n),
                  y=y + radius * math.sin(2 * math.pi * k / n), z=Z_TRAIL) for k in range(n)]
    return LinePrimitive(type=LinePrimitiveLineType.LineLoop, pose=_pose(0.0, 0.0),
                         thickness=0.02, scale_invariant=False, points=pts, color=color)


def timestamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


_PROTOBUF = {"foxglove.SceneUpdate": SceneUpdate, "foxglove.FrameTransform": FrameTransform}


def protobuf_schema(name: str) -> Schema:
    """Foxglove's published protobuf schema of one of the scene's message types."""
    return _PROTOBUF[name].get_schema()


def is_protobuf(name: str | None) -> bool:
    return name in _PROTOBUF


def centroid(z: Sequence[Sequence[float]]) -> tuple[float, float]:
    n = max(len(z), 1)
    return sum(p[0] for p in z) / n, sum(p[1] for p in z) / n


class Trail:
    """Where an agent has been since the start, in at most TRAIL_POINTS points: when full,
    every other point goes and only every second update is kept from then on. (A trail of the
    last few seconds would vanish under a formation that has converged.)"""

    def __init__(self) -> None:
        self.pts: list[tuple[float, float]] = []
        self.stride = 1
        self.seen = 0
        self.last: tuple[float, float] | None = None

    def add(self, p: tuple[float, float]) -> None:
        if self.seen % self.stride == 0:
            self.pts.append(p)
            if len(self.pts) > TRAIL_POINTS:
                self.pts = self.pts[::2]
                self.stride *= 2
        self.seen += 1
        self.last = p

    def xy(self) -> list[tuple[float, float]]:
        """The kept points and the newest one (the trail ends at the disc)."""
        if self.last is not None and (not self.pts or self.pts[-1] is not self.last):
            return [*self.pts, self.last]
        return list(self.pts)

    def points(self, dx: float = 0.0, dy: float = 0.0) -> list[Point3]:
        return [Point3(x=x + dx, y=y + dy, z=Z_TRAIL) for x, y in self.xy()]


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
        self.trails = {a: Trail() for a in self.ids}
        self.neighbours = {a: scenario.neighbours_of(a) for a in self.ids}

    def _stamp(self, t: float) -> Timestamp:
        return timestamp(self.origin + int(round(t * 1e9)))

    def frame(self, t: float, z: Sequence[Sequence[float]]) -> FrameTransform:
        """The formation frame at sim time t: at the centroid of the positions z, unrotated."""
        cx, cy = centroid(z)
        return FrameTransform(timestamp=self._stamp(t), parent_frame_id=FRAME,
                              child_frame_id=FOLLOW_FRAME,
                              translation=Vector3(x=cx, y=cy, z=0.0), rotation=_IDENTITY)

    def update(self, t: float, z: Sequence[Sequence[float]],
               active_pairs: Sequence[tuple[int, int]]) -> SceneUpdate:
        """The scene at sim time t; z[k] is the position of agent ids[k]."""
        p = self.sc.control
        r = self.sc.agent_radius
        ts = self._stamp(t)
        cx, cy = centroid(z)
        for k, a in enumerate(self.ids):
            self.trails[a].add((z[k][0], z[k][1]))
        z = [(p[0] - cx, p[1] - cy) for p in z]  # in the frame "formation" from here on
        entities = []
        for k, a in enumerate(self.ids):
            x, y = z[k]
            rgb = agent_rgb(k)
            target = self._target(a, z)
            spheres = []
            if target is not None:
                spheres.append(SpherePrimitive(pose=_pose(*target), color=_color(rgb, 0.5),
                                               size=Vector3(x=0.2, y=0.2, z=0.2)))
            # the label (in metres, so it keeps its place by the disc at any zoom) sits above
            # and to the right of the disc, its white box clear of the disc
            off = r + 0.3
            entities.append(SceneEntity(
                timestamp=ts, frame_id=FOLLOW_FRAME, id=f"agent/{a}",
                cylinders=[CylinderPrimitive(
                    pose=_pose(x, y), size=Vector3(x=2 * r, y=2 * r, z=0.05),
                    bottom_scale=1.0, top_scale=1.0, color=_color(rgb))],
                lines=[_circle(x, y, p.D, _color(*D_CIRCLE)),
                       _circle(x, y, p.d, _color(*SAFETY_CIRCLE)),
                       LinePrimitive(type=LinePrimitiveLineType.LineStrip,
                                     pose=_pose(0.0, 0.0), thickness=0.03,
                                     scale_invariant=False,
                                     points=self.trails[a].points(-cx, -cy),
                                     color=_color(rgb, 0.6))],
                spheres=spheres,
                texts=[TextPrimitive(pose=_pose(x + off, y + off, Z_LABEL), billboard=True,
                                     font_size=0.3, scale_invariant=False,
                                     color=_color(*LABEL_TEXT), text=str(a))]))
        entities.append(self._segments(
            ts, "graph", [(e.src, e.dst) for e in self.sc.edges], z, Z_GRAPH, 0.03,
            _color(*GRAPH_EDGE)))
        entities.append(self._segments(ts, "active_repulsion", active_pairs, z, Z_REPULSION,
                                       0.07, _color(*REPULSION)))
        return SceneUpdate(entities=entities)

    def _segments(self, ts: Timestamp, entity: str, pairs, z, height: float,
                  thickness: float, color: Color) -> SceneEntity:
        """One entity drawing a segment between the agents of each pair (none if empty)."""
        pts = []
        for a, b in pairs:
            (xa, ya), (xb, yb) = z[self.index[a]], z[self.index[b]]
            pts += [Point3(x=xa, y=ya, z=height), Point3(x=xb, y=yb, z=height)]
        lines = [LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_pose(0.0, 0.0),
                               thickness=thickness, scale_invariant=False, points=pts,
                               color=color)] if pts else []
        return SceneEntity(timestamp=ts, frame_id=FOLLOW_FRAME, id=entity, lines=lines)

    def _target(self, a: int, z) -> tuple[float, float] | None:
        """z_a* = mean over N_a of (z_j + c_ja)   (eq. 5)."""
        nb = self.neighbours[a]
        if not nb:
            return None
        sx = sum(z[self.index[j]][0] + c[0] for j, c in nb)
        sy = sum(z[self.index[j]][1] + c[1] for j, c in nb)
        return (sx / len(nb), sy / len(nb))
