"""Swarm scenarios: N agents on a ring, each sent to the slot a third of the ring away.

Every agent's straight path is a chord that passes at R/2 from the centre, so each one
crosses many others' paths at many places: many pairs meet, at every angle, but not all at
once (sending every agent to the antipodal slot makes all N meet at the centre at the same
moment, a jam the paper's controller does not resolve beyond about 25 agents: measured, see
docs/delay-study.md).

The formation graph: agent k listens to the agents 1 and ``chord`` places behind it on the
ring, so every in-degree is 2 (|E| = 2N) and the graph has a spanning tree; the chord makes
the Laplacian's second eigenvalue large (0.37 for N = 50, against 0.016 for a plain ring), so
the formation converges in tens of seconds rather than minutes. The whole scenario is
symmetric under a rotation by 2 pi / N, so the formation's centre stays at the origin.

epsilon is "auto": 1.05 x Theorem 2's bound, which covers every rho (Theorem 3's bound falls
as rho grows); the audit then says which of the theorems' other assumptions a run breaks.
"""

from __future__ import annotations

import math


def ring_positions(n: int, spacing: float) -> list[tuple[float, float]]:
    r = n * spacing / (2 * math.pi)
    return [(r * math.cos(2 * math.pi * k / n), r * math.sin(2 * math.pi * k / n))
            for k in range(n)]


def default_chord(n: int) -> int:
    """A second in-neighbour about a seventh of the ring behind (7 for N = 50)."""
    return max(2, round(n / 7)) if n > 3 else 1


def ring_scenario(n: int, *, spacing: float = 2.0, duration: float = 60.0,
                  chord: int | None = None, name: str | None = None) -> str:
    """The TOML text of the scenario."""
    if n < 3:
        raise ValueError("a ring needs at least 3 agents")
    chord = default_chord(n) if chord is None else chord
    pos = ring_positions(n, spacing)
    shift = round(n / 3)
    target = [pos[(k + shift) % n] for k in range(n)]
    name = name or f"swarm_{n}"
    out = [f"# {n} agents on a ring of {n * spacing / (2 * math.pi):.3g} m radius, each sent to "
           f"the slot {shift} places on (a third of the ring).",
           "# Written by `formation ring`; tools/swarm.py says why it is built this way.", "",
           "[scenario]", f'name = "{name}"',
           f'description = "{n} agents on a ring, each to the slot a third of the ring away"',
           'method = "rvf"', "dt = 0.01", f"duration = {duration!r}", "seed = 0", "",
           "[controller]", "D = 1.0", "d = 0.5", "M1 = 0.9", "M2 = 2.0",
           'epsilon = "auto"       # 1.05 x Theorem 2: above Theorem 3 for every rho',
           "a_max = 2.0", "a_max_enabled = true", ""]
    for k, (x, y) in enumerate(pos):
        out += ["[[agents]]", f"id = {k + 1}", f"position = [{x!r}, {y!r}]", ""]
    for k in range(n):
        for back in sorted({1, chord}):
            j = (k - back) % n
            c = (target[k][0] - target[j][0], target[k][1] - target[j][1])
            out += ["[[edges]]", f"from = {j + 1}", f"to = {k + 1}", f"c = [{c[0]!r}, {c[1]!r}]",
                    ""]
    return "\n".join(out)
