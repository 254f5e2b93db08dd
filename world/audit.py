"""The guarantee audit: which assumptions of the paper's theorems a run broke, and when.

Theorem 3 keeps agent a farther than d from every agent in M_a if epsilon is above a bound
that depends on rho = |M_a|, assuming (among others) no communication delay, |v| <= M1bar by
component (Proposition 1), and a control law without the a_max norm bound of Section 4 (the
proofs bound sigma_2 and beta, not their normalised sum). A run that kept d while breaking
one of them kept it *outside* the guarantee: evidence, not proof.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agent import bounds
from world.scenario import Scenario
from world.trajectory import Trajectory

CHECKS = ("eps_below_theorem3", "eps_below_theorem2", "amax_during_rvf",
          "speed_above_M1bar", "latency", "sensing_range_below_D", "sensor_noise",
          "assumption1", "assumption2", "assumption3")


def audit(traj: Trajectory, sc: Scenario, min_distance: float | None) -> dict[str, Any]:
    p = sc.control
    t = np.round(traj.t, 9)
    broken: list[dict[str, Any]] = []

    def flag(check: str, detail: str, k: int | None = None, count: int | None = None):
        broken.append({"assumption": check, "first_time": None if k is None else float(t[k]),
                       "count": count, "detail": detail})

    if p.method == "rvf" and traj.steps:
        _rvf_checks(traj, p, t, flag)
    fast = np.abs(traj.v) > p.M1bar  # (K+1, n, 2), by component as in Proposition 1
    if fast.any():
        k, i, _ = map(int, np.argwhere(fast)[0])
        flag("speed_above_M1bar",
             f"a velocity component reached {float(np.abs(traj.v).max()):.3g} m/s > M1bar = "
             f"{p.M1bar:g} (agent {traj.ids[i]} first, at t = {t[k]:g} s)",
             k, int(fast.any(axis=2).sum()))
    if not sc.latency.is_zero:
        flag("latency", f"{sc.latency.describe()} where the theorems assume none")
    sens = sc.sensing
    if sens.mode == "sensor" and sens.range < p.D:
        flag("sensing_range_below_D", f"the range sensor reaches {sens.range:g} m < D = "
             f"{p.D:g}: delta_ij cannot switch on between {sens.range:g} m and D")
    if sens.mode == "sensor" and sens.noise > 0:
        flag("sensor_noise", f"positions of the agents sensed are measured to within "
             f"+-{sens.noise:g} m per coordinate, where the theorems assume exact positions")
    for w in sc.warnings:
        for n in (1, 2, 3):
            if w.startswith(f"Assumption {n}:"):
                flag(f"assumption{n}", w.split(":", 1)[1].strip())
    return {"verdict": _verdict(p.method, broken, min_distance is None or min_distance > p.d),
            "broken": broken}


def _rvf_checks(traj: Trajectory, p, t: np.ndarray, flag) -> None:
    """Epsilon against Theorems 3 and 2 for the rho each agent met, and the a_max bound."""
    rho = traj.active.sum(axis=2)  # (K, n): agents within D, in each agent's own view
    below3 = np.zeros_like(rho, dtype=bool)
    for r in np.unique(rho[rho > 0]):
        b = bounds.theorem3(p.D, p.d, p.M1, p.M2, int(r), p.alpha)
        if p.epsilon <= b:
            below3 |= rho == r
    if below3.any():
        k, i = map(int, np.argwhere(below3)[0])
        r = int(rho[k, i])
        flag("eps_below_theorem3",
             f"epsilon = {p.epsilon:g} is not above Theorem 3's bound "
             f"{bounds.theorem3(p.D, p.d, p.M1, p.M2, r, p.alpha):.4g} for the rho = {r} "
             f"agent {traj.ids[i]} met at t = {t[k]:g} s (rho met: "
             f"{', '.join(map(str, sorted(set(int(x) for x in rho[below3]))))})",
             k, int(below3.sum()))
    t2 = bounds.theorem2(p.D, p.d, p.M1, p.M2, p.alpha)
    single = rho == 1
    if p.epsilon <= t2 and single.any():
        k, i = map(int, np.argwhere(single)[0])
        flag("eps_below_theorem2",
             f"epsilon = {p.epsilon:g} is not above Theorem 2's bound {t2:.4g} and agent "
             f"{traj.ids[i]} met a single agent (rho = 1) at t = {t[k]:g} s",
             k, int(single.sum()))
    both = traj.amax & traj.active.any(axis=2)
    if both.any():
        k, i = map(int, np.argwhere(both)[0])
        flag("amax_during_rvf",
             f"the a_max bound scaled the command of agent {traj.ids[i]} while its RVF was "
             f"on (first at t = {t[k]:g} s, {int(both.sum())} agent-steps); the proofs "
             "assume u = gamma + beta", k, int(both.sum()))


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
