"""Agent i's command: u_i = gamma_i + beta_i (eq. 8), bounded in norm by a_max (Section 4).

``control`` is the one function both the reference simulator and the agent process call, so
a distributed run and a simulated one compute every command the same way, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from agent import avoidance
from agent.formation import Neighbour, gamma, position_error
from agent.params import ControlParams

Vec = tuple[float, float]


@dataclass(frozen=True)
class Command:
    """A command with what went into it, kept for metrics and plots."""

    u: Vec
    gamma: Vec
    beta: Vec
    active: tuple[bool, ...]  # delta_ij for each entry of ``others``, in the order given
    amax_active: bool  # the a_max norm bound scaled the command down
    ztilde: Vec  # agent i's position error as it sees it (eq. 6)


def repulsion(z: Vec, others: Sequence[Vec], p: ControlParams) -> tuple[Vec, tuple[bool, ...]]:
    """beta_i for the scenario's method: RVF (12)-(13), RPA, or none."""
    if p.method == "rvf":
        band = p.switch_band if p.switch == "smooth" else 0.0
        return avoidance.rvf(z, others, p.D, p.epsilon, band)
    if p.method == "rpa":
        return avoidance.rpa(z, others, p.D, p.rpa_gain)
    return (0.0, 0.0), tuple(False for _ in others)


def _norm(u: Vec) -> float:
    """||u|| as sqrt(x x + y y): the formula numpy computes bit for bit too (the batched
    engine, world/batch/law.py), which math.hypot and numpy.hypot do not agree on."""
    return math.sqrt(u[0] * u[0] + u[1] * u[1])


def bound_norm(u: Vec, a_max: float) -> tuple[Vec, bool]:
    """Section 4: u = a_max u / ||u|| when ||u|| > a_max."""
    norm = _norm(u)
    if norm > a_max:
        s = a_max / norm
        scaled = (u[0] * s, u[1] * s)
        # Rounding can leave the norm an ulp above a_max; shrink s until it is not, so the
        # bound holds exactly as the paper states it (at most a couple of iterations).
        while _norm(scaled) > a_max:
            s = math.nextafter(s, 0.0)
            scaled = (u[0] * s, u[1] * s)
        return scaled, True
    return u, False


def control(
    z: Vec,
    v: Vec,
    neighbours: Sequence[Neighbour],
    others: Sequence[Vec],
    p: ControlParams,
) -> Command:
    """Agent i's command from its local view.

    z, v: agent i's own state; neighbours: the j in N_i with c_ji; others: the positions of
    every other agent i knows of (delta_ij of eq. 13 selects those within D).
    """
    g = gamma(z, v, neighbours, p)
    b, active = repulsion(z, others, p)
    u = (g[0] + b[0], g[1] + b[1])
    amax = False
    if p.a_max_enabled:
        u, amax = bound_norm(u, p.a_max)
    return Command(u=u, gamma=g, beta=b, active=active, amax_active=amax,
                   ztilde=position_error(z, neighbours))
