"""The guarantee audit: which assumptions of the paper's theorems a run broke, and when.

Theorem 3 keeps agent a farther than d from every agent in M_a if epsilon is above a bound
that depends on rho = |M_a|, assuming (among others) no communication delay, |v| <= M1bar by
component (Proposition 1), and a control law without the a_max norm bound of Section 4 (the
proofs bound sigma_2 and beta, not their normalised sum). A run that kept d while breaking
one of them kept it *outside* the guarantee: evidence, not proof.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agent import bounds
from world import audit_team
from world.scenario import Scenario, team
from world.trajectory import Trajectory

CHECKS = ("eps_below_theorem3", "eps_below_theorem2", "amax_during_rvf",
          "speed_above_M1bar", "latency", "sensing_range_below_D", "sensor_noise",
          "assumption1", "assumption2", "assumption3")


@dataclass(frozen=True)
class Hit:
    """The first (step, agent) at which a condition held, and at how many it held."""

    k: int
    i: int
    count: int


@dataclass(frozen=True)
class Facts:
    """What the audit reads of a run's record (``facts`` computes them from a trajectory; the
    batched engine, world/batch/metrics.py, streams them step by step)."""

    below3: Hit | None = None  # a pair on not above its Theorem 3 bound for rho (RVF runs)
    below3_rho: int = 0  # rho at the first such (step, agent)
    below3_partner: int = -1  # the first such pair's other agent (index), -1: not known
    rho_met: tuple[int, ...] = ()  # every rho at which it happened, sorted
    single: Hit | None = None  # rho = 1 with that pair not above Theorem 2's (RVF runs)
    single_partner: int = -1
    amax_rvf: Hit | None = None  # the a_max bound scaled a command while the RVF was on
    fast: Hit | None = None  # a velocity component above the agent's own M1bar
    vmax: float = 0.0  # the largest velocity component


def _hit(mask: np.ndarray, count: int | None = None) -> Hit | None:
    if not mask.any():
        return None
    first = np.argwhere(mask)[0]
    return Hit(int(first[0]), int(first[1]), int(mask.sum()) if count is None else count)


def m1bar(sc: Scenario) -> np.ndarray:
    """(n,) every agent's own M1bar (Proposition 1 per agent)."""
    return np.array([p.M1bar for p in sc.laws])


def facts(traj: Trajectory, sc: Scenario) -> Facts:
    p = sc.control
    av = np.abs(traj.v)
    fast = av > m1bar(sc)[None, :, None]  # (K+1, n, 2), by component as in Proposition 1
    out = {"fast": _hit(fast, int(fast.any(axis=2).sum())) if fast.any() else None,
           "vmax": float(av.max())}
    if p.method == "rvf" and traj.steps:
        rho = traj.active.sum(axis=2)  # (K, n): agents within D, in each agent's own view
        if sc.heterogeneous:
            below3, partners = _below3_pairs(traj.active, rho, team.rho_pass(sc))
        else:  # one bound for every pair: rho decides
            below3, partners = np.zeros_like(rho, dtype=bool), None
            for r in np.unique(rho[rho > 0]):
                if p.epsilon <= bounds.theorem3(p.D, p.d, p.M1, p.M2, int(r), p.alpha):
                    below3 |= rho == r
        hit = _hit(below3)
        single = _hit(below3 & (rho == 1))  # rho = 1 with its pair below Theorem 2's bound
        out.update(below3=hit, below3_rho=int(rho[hit.k, hit.i]) if hit else 0,
                   below3_partner=_partner(hit, partners),
                   rho_met=tuple(sorted(set(int(x) for x in rho[below3]))),
                   single=single, single_partner=_partner(single, partners),
                   amax_rvf=_hit(traj.amax & traj.active.any(axis=2)))
    return Facts(**out)


def _below3_pairs(active: np.ndarray, rho: np.ndarray, r_pass: np.ndarray):
    """(K, n): some pair (a, b) on in a's view was not above its own Theorem 3 bound for
    rho_a (that is: rho_a < r_pass[a, b]); and (K, n) the first such b (-1: none)."""
    k, a, b = np.nonzero(active)  # sorted by (k, a, b)
    fail = rho[k, a] < r_pass[a, b]
    below3 = np.zeros_like(rho, dtype=bool)
    below3[k[fail], a[fail]] = True
    partners = np.full(rho.shape, -1, dtype=np.int64)
    kf, af, bf = k[fail], a[fail], b[fail]
    _, first = np.unique(kf * rho.shape[1] + af, return_index=True)  # the lowest b of each
    partners[kf[first], af[first]] = bf[first]
    return below3, partners


def _partner(hit: Hit | None, partners: np.ndarray | None) -> int:
    """The first (lowest index) agent whose pair with ``hit``'s agent failed at its step."""
    return -1 if hit is None or partners is None else int(partners[hit.k, hit.i])


def audit(traj: Trajectory, sc: Scenario, min_distance: float | None, *,
          kept: bool | None = None) -> dict[str, Any]:
    return audit_from(facts(traj, sc), sc, np.round(traj.t, 9), min_distance, kept=kept)


def audit_from(f: Facts, sc: Scenario, t: np.ndarray, min_distance: float | None, *,
               kept: bool | None = None) -> dict[str, Any]:
    """The audit of a run from its facts; ``t`` the times of its steps, rounded to 1e-9.
    ``kept``: every pair stayed farther than its d_ab (by default: ``min_distance`` > d,
    the same for a team without radii)."""
    p = sc.control
    if kept is None:
        kept = min_distance is None or min_distance > p.d
    broken: list[dict[str, Any]] = []

    def flag(check: str, detail: str, k: int | None = None, count: int | None = None):
        broken.append({"assumption": check, "first_time": None if k is None else float(t[k]),
                       "count": count, "detail": detail})

    if p.method == "rvf":
        if sc.heterogeneous:
            audit_team.rvf_checks(f, sc, t, flag)
        else:
            _rvf_checks(f, p, t, flag, sc.ids)
    if f.fast is not None:
        flag("speed_above_M1bar", _fast(f, sc, t), f.fast.k, f.fast.count)
    if not sc.latency.is_zero:
        flag("latency", f"{sc.latency.describe()} where the theorems assume none")
    sens = sc.sensing
    if sens.mode == "sensor" and sc.heterogeneous:
        short = audit_team.short_range(sc)
        if short is not None:
            flag("sensing_range_below_D", short)
    elif sens.mode == "sensor" and sens.range < p.D:
        flag("sensing_range_below_D", f"the range sensor reaches {sens.range:g} m < D = "
             f"{p.D:g}: delta_ij cannot switch on between {sens.range:g} m and D")
    if sens.mode == "sensor" and sens.noise > 0:
        flag("sensor_noise", f"positions of the agents sensed are measured to within "
             f"+-{sens.noise:g} m per coordinate, where the theorems assume exact positions")
    for w in sc.warnings:
        for n in (1, 2, 3):
            if w.startswith(f"Assumption {n}:"):
                flag(f"assumption{n}", w.split(":", 1)[1].strip())
    return {"verdict": _verdict(p.method, broken, kept), "broken": broken}


def _fast(f: Facts, sc: Scenario, t: np.ndarray) -> str:
    if not sc.heterogeneous:
        return (f"a velocity component reached {f.vmax:.3g} m/s > M1bar = "
                f"{sc.control.M1bar:g} (agent {sc.ids[f.fast.i]} first, at t = "
                f"{t[f.fast.k]:g} s)")
    return audit_team.fast(f, sc, t)


def _rvf_checks(f: Facts, p, t: np.ndarray, flag, ids: tuple[int, ...]) -> None:
    """Epsilon against Theorems 3 and 2 for the rho each agent met, and the a_max bound."""
    if f.below3 is not None:
        k, i, r = f.below3.k, f.below3.i, f.below3_rho
        flag("eps_below_theorem3",
             f"epsilon = {p.epsilon:g} is not above Theorem 3's bound "
             f"{bounds.theorem3(p.D, p.d, p.M1, p.M2, r, p.alpha):.4g} for the rho = {r} "
             f"agent {ids[i]} met at t = {t[k]:g} s (rho met: "
             f"{', '.join(map(str, f.rho_met))})", k, f.below3.count)
    t2 = bounds.theorem2(p.D, p.d, p.M1, p.M2, p.alpha)
    if f.single is not None:  # a pair not above Theorem 2's bound met alone
        k, i = f.single.k, f.single.i
        flag("eps_below_theorem2",
             f"epsilon = {p.epsilon:g} is not above Theorem 2's bound {t2:.4g} and agent "
             f"{ids[i]} met a single agent (rho = 1) at t = {t[k]:g} s", k, f.single.count)
    if f.amax_rvf is not None:
        k, i, n = f.amax_rvf.k, f.amax_rvf.i, f.amax_rvf.count
        flag("amax_during_rvf",
             f"the a_max bound scaled the command of agent {ids[i]} while its RVF was "
             f"on (first at t = {t[k]:g} s, {n} agent-steps); the proofs "
             "assume u = gamma + beta", k, n)


def _verdict(method: str, broken: list, d_kept: bool) -> str:
    if method != "rvf":
        return ("kept d" if d_kept else "violated d") + \
            f" with no guarantee (the theorems cover the RVF, this run used {method})"
    if not broken:
        return "kept d within the guarantee" if d_kept else \
            "violated d within the guarantee: this contradicts Theorem 3; please report it"
    return ("kept d" if d_kept else "violated d") + " outside the guarantee"


def columns(a: dict[str, Any]) -> dict[str, Any]:
    """Flat columns for a CSV row: the verdict and, per check, the first time it was broken
    (empty when it was not, 0 for checks without a time)."""
    out: dict[str, Any] = {"audit_verdict": a["verdict"]}
    first = {b["assumption"]: b["first_time"] for b in a["broken"]}
    for c in CHECKS:
        if c not in first:
            out[f"audit_{c}"] = ""
        else:
            out[f"audit_{c}"] = 0.0 if first[c] is None else first[c]
    return out
