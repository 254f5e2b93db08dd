"""The guarantee audit's checks of the law in a heterogeneous team (world/audit.py runs them
when some agent has values of its own): epsilon against each pair's own bounds of Theorems 2
and 3 (``agent.bounds.pair_theorem2``, ``pair_theorem3``; docs/heterogeneous.md), each
agent's speed against its own M1bar, each agent's sensor against its own D. The facts are
those of a homogeneous run (``audit.Facts``), with the other agent of the first pair that
failed."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from agent import bounds
from world.scenario import Scenario, team


def _pair(sc: Scenario, i: int, j: int, rho: int) -> tuple[float, float]:
    """The pair (i, j) (indices)'s mean epsilon and its Theorem 3 bound from i's side at rho
    (Theorem 2's at rho = 1)."""
    a, eps = team.arrays_of(sc)
    m = team.others_nearest(a.radius)[i, j]
    dab = a.radius[i] + a.radius[j]
    bound = bounds.pair_theorem3(a.D[i], a.D[j], dab, a.M1bar[i], a.M1bar[j], a.M2[i], a.M2[j],
                                 rho, m, eps[i], eps[j])
    return (eps[i] + eps[j]) / 2.0, float(bound)


def rvf_checks(f, sc: Scenario, t: np.ndarray, flag: Callable) -> None:
    """``audit._rvf_checks`` for a team whose pairs each have their own bound."""
    ids = sc.ids
    if f.below3 is not None:
        k, i, j, r = f.below3.k, f.below3.i, f.below3_partner, f.below3_rho
        mean, bound = _pair(sc, i, j, r)
        flag("eps_below_theorem3",
             f"agents {ids[i]} and {ids[j]}: (eps_a + eps_b) / 2 = {mean:.4g} is not above "
             f"their Theorem 3 bound {bound:.4g} (the pair's own, from agent {ids[i]}'s side) "
             f"for the rho = {r} agent {ids[i]} met at t = {t[k]:g} s (rho met: "
             f"{', '.join(map(str, f.rho_met))})", k, f.below3.count)
    if f.single is not None:
        k, i, j = f.single.k, f.single.i, f.single_partner
        mean, bound = _pair(sc, i, j, 1)
        flag("eps_below_theorem2",
             f"agents {ids[i]} and {ids[j]}: (eps_a + eps_b) / 2 = {mean:.4g} is not above "
             f"their Theorem 2 bound {bound:.4g} and agent {ids[i]} met agent {ids[j]} alone "
             f"(rho = 1) at t = {t[k]:g} s", k, f.single.count)
    if f.amax_rvf is not None:
        k, i, n = f.amax_rvf.k, f.amax_rvf.i, f.amax_rvf.count
        flag("amax_during_rvf",
             f"the a_max bound scaled the command of agent {ids[i]} (a_max = "
             f"{sc.control_of(ids[i]).a_max:g}) while its RVF was on (first at t = {t[k]:g} "
             f"s, {n} agent-steps); the proofs assume u = gamma + beta", k, n)


def fast(f, sc: Scenario, t: np.ndarray) -> str:
    a = sc.ids[f.fast.i]
    return (f"a velocity component of agent {a} went above its own M1bar = "
            f"{sc.control_of(a).M1bar:g} first, at t = {t[f.fast.k]:g} s ({f.fast.count} "
            f"agent-steps above their own; the largest component {f.vmax:.3g} m/s); "
            "Proposition 1 bounds each agent's speed by its own M1bar")


def short_range(sc: Scenario) -> str | None:
    """The first agent whose sensor reaches less far than its own D, as the audit says it."""
    for a in sc.ids:
        r, D = sc.sensing.range_of(a), sc.control_of(a).D
        if r < D:
            return (f"the range sensor of agent {a} reaches {r:g} m < its D = {D:g}: its "
                    f"delta_ij cannot switch on between {r:g} m and D")
    return None
