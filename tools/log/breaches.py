"""Breaches of the safety distance d, step by step: what the scene marks and the log's events.

A breach is a pair of agents within their safety distance d (the distance the paper's
theorems keep them apart; a pair's own d_ab = r_a + r_b in a team with safety radii, as
world.metrics counts its collisions). ``Breaches.step`` sees every world state, so a breach
shorter than the scene's period is still caught: the next scene update marks every pair that
was inside d since the previous one (``take_recent``), and keeps a mark where each breach came
closest for the rest of the run (``places``). Each breach gives two events, when it begins
and when it ends, as ``foxglove.Log`` messages for the log's ``/events`` channel: Foxglove's
Log panel lists them with their times as the log plays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from foxglove.messages import Log, LogLevel

MAX_PLACES = 500  # marks kept of past breaches (a swarm that flies apart cannot grow the scene)
EVENT_SOURCE = "formation-lab"


@dataclass
class Breach:
    """One pair inside d: since when, and its closest approach so far."""

    start: float  # [s]
    closest: float  # [m]
    t_closest: float  # [s]
    where: tuple[float, float]  # the pair's midpoint at its closest [m, world]


@dataclass(frozen=True)
class Event:
    """What the log's /events channel says at sim time t."""

    t: float
    level: str  # "warning" (a breach begins) or "info" (it ends)
    text: str

    def log(self, stamp) -> Log:
        level = LogLevel.Warning if self.level == "warning" else LogLevel.Info
        return Log(timestamp=stamp, level=level, message=self.text, name=EVENT_SOURCE,
                   file="", line=0)


class Breaches:
    """The breaches of d of one run, fed every world state in order."""

    def __init__(self, ids, d) -> None:
        """``d``: the safety distance, one for every pair or (n, n) d_ab (``Scenario.safety``)."""
        self.ids = tuple(ids)
        n = len(self.ids)
        self.dab = np.broadcast_to(np.asarray(d, dtype=float), (n, n))
        self.d = float(self.dab.min()) if n else float(np.asarray(d).min())
        self.now: dict[tuple[int, int], Breach] = {}
        self.recent: dict[tuple[int, int], float] = {}  # pair -> closest since the last scene
        self.places: list[tuple[float, float]] = []
        self.count = 0

    def step(self, t: float, z) -> list[Event]:
        """The events of the world state at sim time t, positions z[k] of ids[k]."""
        z = np.asarray(z, dtype=float).reshape(len(self.ids), 2)
        events = []
        inside: dict[tuple[int, int], float] = {}
        if len(self.ids) >= 2:
            dist = np.linalg.norm(z[:, None, :] - z[None, :, :], axis=2)
            ii, jj = np.nonzero(np.triu(dist <= self.dab, k=1))
            for i, j in zip(ii.tolist(), jj.tolist(), strict=True):
                inside[(self.ids[i], self.ids[j])] = float(dist[i, j])
                mid = ((z[i, 0] + z[j, 0]) / 2, (z[i, 1] + z[j, 1]) / 2)
                pair = (self.ids[i], self.ids[j])
                b = self.now.get(pair)
                if b is None:
                    self.count += 1
                    self.now[pair] = Breach(t, float(dist[i, j]), t, mid)
                    events.append(Event(t, "warning", (
                        f"breach of d: agents {pair[0]} and {pair[1]} are {dist[i, j]:.3f} m "
                        f"apart, inside d = {self.dab[i, j]:g} m")))
                elif dist[i, j] < b.closest:
                    b.closest, b.t_closest, b.where = float(dist[i, j]), t, mid
        for pair, dij in inside.items():
            self.recent[pair] = min(dij, self.recent.get(pair, dij))
        for pair in [p for p in self.now if p not in inside]:
            events.append(self._end(pair, t))
        return events

    def _end(self, pair: tuple[int, int], t: float) -> Event:
        b = self.now.pop(pair)
        index = {a: k for k, a in enumerate(self.ids)}
        dab = self.dab[index[pair[0]], index[pair[1]]]
        if len(self.places) < MAX_PLACES:
            self.places.append(b.where)
        return Event(t, "info", (
            f"breach of d over: agents {pair[0]} and {pair[1]} were inside d = {dab:g} m "
            f"for {t - b.start:.2f} s from t = {b.start:.2f} s, closest {b.closest:.3f} m "
            f"at t = {b.t_closest:.2f} s"))

    def opening(self, t: float) -> Event:
        """The first event of a run: what /events will list (so a run without a breach says
        so, rather than showing an empty panel)."""
        same = bool(np.all(self.dab == self.dab.flat[0])) if self.dab.size else True
        d = f"d = {self.d:g} m" if same else f"d_ab (from {self.d:g} m)"
        return Event(t, "info", f"breaches of the safety distance {d} are listed here as "
                                f"they begin and end")

    def take_recent(self) -> dict[tuple[int, int], float]:
        """The pairs inside d at some step since the last call, with their closest distance."""
        out, self.recent = self.recent, {}
        return out

    def close(self, t: float) -> list[Event]:
        """The end of the run: the breaches still on end here (and are marked), then a count."""
        out = [self._end(pair, t) for pair in list(self.now)]
        level = "warning" if self.count else "info"
        return [*out, Event(t, level, f"end of the log at t = {t:.2f} s: {self.count} "
                                      f"breach{'es' if self.count != 1 else ''} of d")]
