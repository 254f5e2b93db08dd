"""The 3D scene of a run in Foxglove's own schema (foxglove.SceneUpdate, from foxglove-sdk).

Per agent: a disc of its radius, its sensing circle D and safety circle d, its trail, its
formation target z_i* (eq. 5) and its id; the formation graph's edges; the pairs whose
repulsion is active drawn in red. Everything is in the frame "world", in metres.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

from foxglove.messages import (
    Color,
    CylinderPrimitive,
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
TRAIL_POINTS = 300  # trail length in scene updates (30 s at the default 10 Hz)
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
            (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
            (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]


def _color(k: int, a: float = 1.0) -> Color:
    r, g, b = _PALETTE[k % len(_PALETTE)]
    return Color(r=r, g=g, b=b, a=a)


def _pose(x: float, y: float, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_IDENTITY)


def _circle(x: float, y: float, radius: float, color: Color, n: int = 48) -> LinePrimitive:
    pts = [Point3(x=x + radius * math.cos(2 * math.pi * k / n),
                  y=y + radius * math.sin(2 * math.pi * k / n), z=0.0) for k in range(n)]
    return LinePrimitive(type=LinePrimitiveLineType.LineLoop, pose=_pose(0.0, 0.0),
                         thickness=0.02, scale_invariant=False, points=pts, color=color)


def _timestamp(t: float) -> Timestamp:
    sec = int(math.floor(t))
    return Timestamp(sec=sec, nsec=int(round((t - sec) * 1e9)) % 1_000_000_000)


class SceneBuilder:
    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.ids = scenario.ids
        self.index = {a: k for k, a in enumerate(self.ids)}
        self.trails = {a: deque(maxlen=TRAIL_POINTS) for a in self.ids}
        self.neighbours = {a: scenario.neighbours_of(a) for a in self.ids}

    def update(self, t: float, z: Sequence[Sequence[float]],
               active_pairs: Sequence[tuple[int, int]]) -> SceneUpdate:
        """The scene at sim time t; z[k] is the position of agent ids[k]."""
        p = self.sc.control
        ts = _timestamp(t)
        entities = []
        for k, a in enumerate(self.ids):
            x, y = z[k]
            self.trails[a].append(Point3(x=x, y=y, z=0.0))
            target = self._target(a, z)
            spheres = []
            if target is not None:
                spheres.append(SpherePrimitive(pose=_pose(*target), color=_color(k, 0.5),
                                               size=Vector3(x=0.12, y=0.12, z=0.12)))
            entities.append(SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"agent/{a}",
                cylinders=[CylinderPrimitive(
                    pose=_pose(x, y), size=Vector3(x=2 * self.sc.agent_radius,
                                                   y=2 * self.sc.agent_radius, z=0.05),
                    bottom_scale=1.0, top_scale=1.0, color=_color(k))],
                lines=[_circle(x, y, p.D, Color(r=1.0, g=0.0, b=0.0, a=0.35)),
                       _circle(x, y, p.d, Color(r=1.0, g=0.0, b=1.0, a=0.6)),
                       LinePrimitive(type=LinePrimitiveLineType.LineStrip,
                                     pose=_pose(0.0, 0.0), thickness=0.03,
                                     scale_invariant=False, points=list(self.trails[a]),
                                     color=_color(k, 0.6))],
                spheres=spheres,
                texts=[TextPrimitive(pose=_pose(x, y, 0.3), billboard=True, font_size=14.0,
                                     scale_invariant=True, color=Color(r=1, g=1, b=1, a=1),
                                     text=str(a))]))
        entities.append(self._segments(
            ts, "graph", [(e.src, e.dst) for e in self.sc.edges], z, 0.0, 0.015,
            Color(r=0.6, g=0.6, b=0.6, a=0.5)))
        entities.append(self._segments(ts, "active_repulsion", active_pairs, z, 0.01, 0.06,
                                       Color(r=1.0, g=0.1, b=0.1, a=0.9)))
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
        return SceneEntity(timestamp=ts, frame_id=FRAME, id=entity, lines=lines)

    def _target(self, a: int, z) -> tuple[float, float] | None:
        """z_a* = mean over N_a of (z_j + c_ja)   (eq. 5)."""
        nb = self.neighbours[a]
        if not nb:
            return None
        sx = sum(z[self.index[j]][0] + c[0] for j, c in nb)
        sy = sum(z[self.index[j]][1] + c[1] for j, c in nb)
        return (sx / len(nb), sy / len(nb))
