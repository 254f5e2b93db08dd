"""A heterogeneous team: the values an agent sets for itself in its ``[[agents]]`` table
(its law's M1, M2, a_max, eta, epsilon, its sensing distance D and its safety radius),
checked for every agent and every pair, and resolved into what a run needs: each agent's own
law (``AgentStart.law``, the values that differ from the ``[controller]``'s), the safety
radii (a pair keeps d_ab = r_a + r_b; an agent without a radius has half the controller's
d, so a team without radii keeps the paper's single d), each agent's sensor range and the
epsilons of "auto". docs/heterogeneous.md derives the pair's bound and says why each rule is
here.

A team where no agent sets anything of its own takes none of this: its scenario is loaded
and run exactly as before.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent import bounds
from agent.params import OWN_KEYS, ControlParams
from agent.spec import AgentStart
from world.scenario.schema import OWN_AGENT_KEYS, ScenarioError, vec2


@dataclass(frozen=True)
class Team:
    """What the loader makes of the agents' tables."""

    agents: tuple[AgentStart, ...]  # sorted by id
    radii: tuple[float, ...]  # per agent, in id order; () when no agent has its own
    ranges: tuple[tuple[int, float], ...]  # (id, sensor range) where not sensing.range


@dataclass(frozen=True)
class _Member:
    """One agent's table, checked, with its place in the file (for the error lines)."""

    k: int  # index of its [[agents]] table in the file
    table: dict[str, Any]

    @property
    def id(self) -> int:
        return self.table["id"]

    def own(self, key: str) -> bool:
        return self.table[key] is not None

    def value(self, key: str, c: dict) -> Any:
        """Its value of ``key``: its own, else the controller's (radius: d / 2)."""
        if self.table[key] is not None:
            return self.table[key]
        return 0.5 * c["d"] if key == "radius" else c[key]

    def where(self, where: str, key: str) -> str:
        return f"{where}: agents.{self.id}.{key}"  # as --set agents.ID.key names it


def resolve(tables: Sequence[dict], c: dict, control: ControlParams, range_given: bool,
            where: str) -> Team:
    """The team of the checked ``[[agents]]`` tables (in file order), with the controller's
    values ``c`` and its law ``control`` (epsilon resolved); ``range_given``: the scenario
    sets sensing.range (then every agent's sensor reaches it, else each its own D)."""
    members = [_Member(k, t) for k, t in enumerate(tables)]
    if not any(m.own(key) for m in members for key in OWN_AGENT_KEYS):
        agents = [AgentStart(m.id, m.table["position"], vec2(list(m.table["velocity"])))
                  for m in members]
        return Team(tuple(sorted(agents, key=lambda a: a.id)), (), ())
    for m in members:
        _check_member(m, c, where)
    members.sort(key=lambda m: m.id)
    _check_pairs(members, c, where)
    eps = _epsilons(members, c, control)
    for m, e in zip(members, eps, strict=True):
        if not math.isfinite(e):
            key = "epsilon" if m.own("epsilon") else "controller.epsilon"
            raise ScenarioError(
                f"{m.where(where, key) if m.own('epsilon') else f'{where}: {key}'}: \"auto\" "
                f"gives agent {m.id} an epsilon that is not a finite number (its pairs' bounds "
                "overflow); give smaller values or a number")
    agents, ranges = [], []
    for m, e in zip(members, eps, strict=True):
        law = {key: float(m.value(key, c)) for key in OWN_KEYS if key != "epsilon"}
        law["epsilon"] = e
        own = tuple(sorted((k, v) for k, v in law.items() if v != getattr(control, k)))
        agents.append(AgentStart(m.id, m.table["position"], vec2(list(m.table["velocity"])),
                                 own))
        if not range_given and law["D"] != c["D"]:
            ranges.append((m.id, law["D"]))
    radii = tuple(float(m.value("radius", c)) for m in members)
    if all(r == 0.5 * c["d"] for r in radii):  # the paper's single d: no radii of their own
        radii = ()
    return Team(tuple(agents), radii, tuple(ranges))


def _check_member(m: _Member, c: dict, where: str) -> None:
    """The rules between one agent's keys (its own, or the controller's where it has none)."""
    M1, M2, a_max = (m.value(k, c) for k in ("M1", "M2", "a_max"))
    if (m.own("M1") or m.own("M2")) and not 2 * M1 < M2:
        key = "M2" if m.own("M2") else "M1"
        raise ScenarioError(
            f"{m.where(where, key)}: eq. (10) needs 2 M1 < M2, got M1 = {M1:g}, M2 = {M2:g}")
    if c["a_max_enabled"] and (m.own("a_max") or m.own("M1")) and not a_max > 2 * M1:
        key = "a_max" if m.own("a_max") else "M1"
        raise ScenarioError(
            f"{m.where(where, key)}: a_max = {a_max:g} must be above 2 M1 = {2 * M1:g}: "
            "below it the norm bound cuts the formation term of eq. (10) under the 2 M1 its "
            "saturations need (docs/heterogeneous.md)")


def _check_pairs(members: Sequence[_Member], c: dict, where: str) -> None:
    """Every pair's d_ab = r_a + r_b below the smaller of their D (and, with the smooth
    switch, below it by more than the band). For agent a the worst partner is the one with
    the largest radius, so this is O(n): r_a + max_{b != a} r_b against D_a."""
    if len(members) < 2:
        return
    r = np.array([m.value("radius", c) for m in members], dtype=float)
    D = np.array([m.value("D", c) for m in members], dtype=float)
    top = np.argsort(-r, kind="stable")[:2]
    partner = np.where(np.arange(len(r)) == top[0], top[1], top[0])
    dab = r + r[partner]
    room = D - dab  # > 0 needed
    band = c["switch_band"] if c["switch"] == "smooth" else 0.0
    a = int(np.argmin(room - band))
    if room[a] > band:
        return
    ma, mb = members[a], members[int(partner[a])]
    key, who = (("radius", ma) if ma.own("radius") else ("radius", mb) if mb.own("radius")
                else ("D", ma))
    if room[a] <= 0:
        raise ScenarioError(
            f"{who.where(where, key)}: agents {ma.id} and {mb.id} have d_ab = r_a + r_b = "
            f"{dab[a]:g} m, not below D = {D[a]:g} m of agent {ma.id}: a pair's safety "
            "distance must be below the smaller D of the two, where its repulsion is on")
    raise ScenarioError(
        f"{who.where(where, key)}: agents {ma.id} and {mb.id} have D - d_ab = {room[a]:g} m, "
        f"not above the smooth switch's band {band:g} m (controller.switch_band): the band "
        "must end before the pair's safety distance")


def _epsilons(members: Sequence[_Member], c: dict, control: ControlParams) -> list[float]:
    """Each agent's epsilon: its own number, or for "auto" margin x the smallest that covers
    its share of every pair (docs/heterogeneous.md, "auto"): max over b of the pair bound
    T_ab, and more where b's own number carries less than its share (2 T_ab - eps_b)."""
    given = [m.value("epsilon", c) for m in members]
    auto = [g == "auto" for g in given]
    if not any(auto):
        return [float(g) for g in given]
    t2 = pair_theorem2(_arrays(members, c, control.alpha))  # (n, n)
    n = len(members)
    fixed = np.array([math.nan if a else float(g) for a, g in zip(auto, given, strict=True)])
    with np.errstate(over="ignore", invalid="ignore"):  # bounds that overflow: refused after
        need = np.where(np.isnan(fixed)[None, :], t2,
                        np.maximum(t2, 2.0 * t2 - fixed[None, :]))
    np.fill_diagonal(need, -np.inf)
    worst = need.max(axis=1) if n > 1 else np.full(n, bounds.theorem2(
        control.D, control.d, control.M1, control.M2, control.alpha))
    out = []
    for a, g, w in zip(auto, given, worst, strict=True):
        out.append(float(c["epsilon_margin"] * w) if a else float(g))
    return out


@dataclass(frozen=True)
class Arrays:
    """Per agent (id order): what the pair bounds read."""

    M1bar: np.ndarray
    M2: np.ndarray
    D: np.ndarray
    radius: np.ndarray


def _arrays(members: Sequence[_Member], c: dict, alpha: float) -> Arrays:
    def col(key: str) -> np.ndarray:
        return np.array([float(m.value(key, c)) for m in members])

    return Arrays(col("M1") + alpha, col("M2"), col("D"), col("radius"))


def pair_theorem2(a: Arrays) -> np.ndarray:
    """(n, n): the per-pair bound of Theorem 2 on (eps_a + eps_b) / 2."""
    dab = a.radius[:, None] + a.radius[None, :]
    return bounds.pair_theorem2(a.D[:, None], a.D[None, :], dab, a.M1bar[:, None],
                                a.M1bar[None, :], a.M2[:, None], a.M2[None, :])


# --- the pair bounds of a loaded scenario (for the audit, the warnings, formation bound) ---


def arrays_of(sc) -> tuple[Arrays, np.ndarray]:
    """Per agent of a scenario (id order): what the pair bounds read, and its epsilon."""
    laws = sc.laws
    a = Arrays(np.array([p.M1bar for p in laws]), np.array([p.M2 for p in laws]),
               np.array([p.D for p in laws]), np.array(sc.radius, dtype=float))
    return a, np.array([p.epsilon for p in laws])


def others_nearest(radius: np.ndarray) -> np.ndarray:
    """(n, n): m_ab = r_a + the smallest radius of the agents other than a and b, the
    smallest d_a,lambda over a's other agents (inf when there is none: two agents)."""
    n = len(radius)
    order = np.argsort(radius, kind="stable")[:3]
    out = np.full((n, n), np.inf)
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    for k in order[::-1]:  # the smallest radius not a's nor b's wins
        use = (a != k) & (b != k)
        out = np.where(use, radius[:, None] + radius[k], out)
    return out


def rho_pass(sc) -> np.ndarray:
    """(n, n) int: the smallest rho (1 .. n-1) at which pair (a, b) is above its Theorem 3
    bound from a's side (``bounds.pair_theorem3``), n where it is above at no rho."""
    a, eps = arrays_of(sc)
    n = len(eps)
    dab = a.radius[:, None] + a.radius[None, :]
    args = (a.D[:, None], a.D[None, :], dab, a.M1bar[:, None], a.M1bar[None, :],
            a.M2[:, None], a.M2[None, :])
    m = others_nearest(a.radius)
    ea, eb = eps[:, None], eps[None, :]
    mean = (ea + eb) / 2.0

    def passes(rho: np.ndarray) -> np.ndarray:
        r = np.clip(rho, 1, max(n - 1, 1))
        return (rho <= n - 1) & (mean > bounds.pair_theorem3(*args, r, m, ea, eb))

    # rho - 1 > (2 K / (d^2 eps_ab) - 2) / c, c = sqrt 2 (m / d) (eps_a / eps_ab); then the
    # exact function decides around it (rounding)
    k = bounds.pair_k(*args)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        c = bounds.SQRT2 * (m / dab) * (ea / mean)
        guess = np.floor((2.0 * k / (dab * dab * mean) - 2.0) / c) + 2.0
    guess = np.where(mean > bounds.pair_theorem2(*args), 1.0, guess)
    r = np.clip(np.nan_to_num(guess, nan=n, posinf=n, neginf=1), 1, n).astype(np.int64)
    for _ in range(4):
        r = np.where((r > 1) & passes(r - 1), r - 1, r)
        r = np.where((r < n) & ~passes(r), r + 1, r)
    np.fill_diagonal(r, n)
    return r
