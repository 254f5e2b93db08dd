"""The readable form of a run's summary (the dict of ``world.metrics.summarize``, with what
the runtimes add): what ``formation simulate``, ``launch``, ``world`` and ``report`` print."""

from __future__ import annotations

import os.path
from typing import Any

from world.scenario.schema import clip

# A realtime run slower than this share of real time did not keep real time: its deadlines and
# delays measure the machine's load as much as the run (issue 23: 0.68x, 5999 of 6000 steps
# late, and nothing said so).
REAL_TIME_SHARE = 0.95


def behind_real_time(rtf: float, sim: float, overruns: int | None, steps: int) -> str | None:
    """One line saying that a realtime run, at ``rtf`` times real time after ``sim`` seconds
    of sim time (``steps`` steps, ``overruns`` of them begun late by the world's clock), does
    not keep real time; None when it does."""
    if rtf >= REAL_TIME_SHARE:
        return None
    late = "" if overruns is None else f", {overruns} of {steps} steps began late"
    return (f"NOT REAL TIME: the run went at {rtf:.2f}x real time ({sim:g} s of sim time in "
            f"{sim / max(rtf, 1e-9):.1f} s{late}): this machine could not keep up, so its "
            "missed deadlines and delays measure its load too")


def real_time_factor(s: dict[str, Any]) -> float:
    """Sim time over wall-clock time of a distributed run's summary (with ``wall_time``)."""
    return s["duration"] / max(s["wall_time"], 1e-9)


def _behind(s: dict[str, Any]) -> str | None:
    if s.get("mode") != "realtime" or "wall_time" not in s or "realtime" not in s:
        return None
    return behind_real_time(real_time_factor(s), s["duration"], s["realtime"]["overruns"],
                            s["steps"])


def format_summary(s: dict[str, Any]) -> str:
    lines = [*_outcome(s), *_run(s), *_notes(s)]
    if s.get("error"):
        lines.insert(1, f"  ERROR             {s['error']}")
    return "\n".join(lines)


def _outcome(s: dict[str, Any]) -> list[str]:
    lines = [f"{s['scenario']}: method {s['method']}, {s['agents']} agents, {s['steps']} steps "
             f"of {s['dt']:g} s ({s['duration']:g} s), epsilon {s['epsilon']:.4g}"]
    if (behind := _behind(s)) is not None:
        lines.append(f"  {behind}")
    part = (s.get("log") or {}).get("partial")
    if part:
        lines.append(f"  partial log: {part['steps']} of {part['of']} steps; what follows covers "
                     "those only")
    if s["min_distance"] is not None:
        a, b = s["min_distance_pair"]
        lines.append(f"  min distance      {s['min_distance']:.4f} m, agents {a}-{b} at "
                     f"t = {s['min_distance_time']:.2f} s")
    if s["collisions"]:
        lines.append(f"  collisions        {len(s['collisions'])} pair(s) came within d: "
                     + ", ".join(f"{c['pair'][0]}-{c['pair'][1]} at {c['first_time']:.2f} s "
                                 f"(min {c['min_distance']:.3f} m)" for c in s["collisions"]))
    else:
        lines.append("  collisions        none (every pair stayed farther than d)")
    if s["converged"]:
        conv = f"converged (< {s['convergence_tol']:g} m) at t = {s['convergence_time']:.2f} s"
    else:
        conv = f"not converged (tolerance {s['convergence_tol']:g} m)"
    lines.append(f"  formation error   {s['final_formation_error']:.3g} m at the end; {conv}")
    lines.append(f"  shape error       {s['shape_error']:.3g} m from the formation the c_ji "
                 "describe")
    ux, uy = s["max_abs_u_xy"]
    lines.append(f"  max |u|           {s['max_abs_u']:.4f} (x {ux:.4f}, y {uy:.4f}); "
                 f"max ||u|| {s['max_norm_u']:.4f}; a_max bound active "
                 f"{s['amax_active_time']:.2f} s")
    lines.append(f"  max speed         {s['max_speed']:.4f} m/s")
    lines.append(f"  on/off switches   {s['rvf_switches']} (delta_ij, each agent's view); "
                 f"{s['rvf_jumps']} jumps of the switch; input total variation "
                 f"{s['u_total_variation']:.1f} m/s^2")
    if s.get("messages_lost") and any(s["messages_lost"].values()):
        lines.append("  messages lost     " + ", ".join(
            f"{k} {v}" for k, v in s["messages_lost"].items()) + " (never delivered by the "
            "latency model)")
    return lines


def _run(s: dict[str, Any]) -> list[str]:
    """How a distributed run went, and where its log and figures are."""
    lines = []
    if s.get("overrides"):
        lines.append("  overrides         " + " ".join(f"--set {clip(o, 120)}"
                                                   for o in s["overrides"]))
    if "mode" in s:
        lines.append(f"  run               {s['run']}, {s['mode']}, {s['wall_time']:.1f} s of "
                     f"wall-clock time ({real_time_factor(s):.2f}x real "
                     "time)" + (f" after {s['start_up']:.1f} s for every agent to be ready"
                                if "start_up" in s else ""))
    d = s.get("deliveries")
    if d:
        lines.append(f"  messages          {d['per_step']:.4g} deliveries per step: "
                     f"{d['sense']} senses, {d['beacon']} beacons, {d['command']} commands, "
                     "counted where received")
    rt = s.get("realtime")
    if rt:
        lines.append(f"  deadlines         {rt['missed_deadline']} agent-steps missed their "
                     f"deadline, {rt['late_commands']} late commands, {rt['overruns']} "
                     "overruns of the world's own clock")
        for a, k in rt["dead_agents"].items():
            lines.append(f"  dead agent        agent {a} left at step {k}; integrated with zero "
                         "input from then on")
    dl = s.get("delays")
    if dl and dl.get("channels"):
        for ch in ("sense", "peer", "actuate"):
            c = dl["channels"].get(ch)
            if c and (c["count"] or c.get("never_arrived")):
                lines.append(f"  {'delay ' + ch:<18}{c['count']} messages, measured: p50 "
                             f"{c['p50']:.3g} ms, "
                             f"p99 {c['p99']:.3g} ms, max {c['max']:.3g} ms; {c['late']} too "
                             f"late for their step, {c.get('never_arrived', 0)} never arrived")
    if s.get("security"):
        lines.append(f"  security          {s['security']}")
    if s.get("malformed_messages"):
        lines.append(f"  malformed         {s['malformed_messages']} messages ignored by the "
                     "world")
    if s.get("malformed_at_agents"):
        by = s["malformed_at_agents"]
        lines.append(f"  malformed         {sum(by.values())} messages ignored by agents "
                     + ", ".join(f"{a} ({n})" for a, n in by.items()))
    if s.get("log") and s["log"].get("path"):
        extra = (f" ({s['log']['messages']} messages, {s['log']['bytes']} bytes)"
                 if "messages" in s["log"] else "")
        lines.append(f"  log               {s['log']['path']}{extra}")
        if s["log"].get("error"):
            lines.append(f"  log failed        {s['log']['error']}")
        if s["log"].get("layout"):
            lines.append(f"  layout            {s['log']['layout']} (Foxglove: Import from file)")
    if s.get("trajectory"):
        lines.append(f"  trajectory        {s['trajectory']}")
    if s.get("plots"):
        lines.append(f"  figures           {len(s['plots'])} written to "
                     f"{os.path.dirname(s['plots'][0])}")
    return lines


def _notes(s: dict[str, Any]) -> list[str]:
    """The scenario's warnings and the guarantee audit, each fact once: a warning that the
    audit states with its moment (Theorem 2's bound), and Theorem 3's entry when its rho is 1
    (its bound is then Theorem 2's, stated by that entry), are left to the audit's line. The
    JSON keeps every entry (a sweep's columns)."""
    broken = s.get("audit", {}).get("broken", [])
    said = {b["assumption"] for b in broken}
    lines = [f"  warning: {w}" for w in s["warnings"]
             if not (w.startswith("Theorem 2:") and "eps_below_theorem2" in said)]
    if "audit" in s:
        lines.append(f"  guarantee audit   {s['audit']['verdict']}")
        met = ""
        for b in broken:
            if b["assumption"] == "eps_below_theorem3" and "eps_below_theorem2" in said \
                    and "for the rho = 1 agent" in b["detail"]:
                met = " (Theorem 3: rho met " + b["detail"].rsplit("(rho met: ", 1)[-1]
                continue
            lines.append(f"    - {b['assumption']}: {b['detail']}"
                         + (met if b["assumption"] == "eps_below_theorem2" else ""))
    return lines
