"""Reading a run back from its MCAP log alone: scenario, metadata, trajectory, wire messages.

Every read goes through tools/log/recover.py, so a log that is not whole (a recorder killed
outright, a file cut or damaged) gives what it holds: its complete chunks, and a trajectory
cut to the steps it has without a gap (``Log.partial``). Every logged message goes through
the run's ``Window`` (agent/protocol/window.py), as every receiver of the live run did: one
that is not a message of the run (a log written before the recorder checked them, a file
edited) is skipped and counted (``Log.rejected``, and a warning), never used.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent import protocol
from agent.latency import lost_counts
from agent.protocol import ProtocolError, Window
from agent.protocol.window import Rejections
from tools.log import recover as logrecover
from tools.log.recorder import META_NAME
from tools.log.recover import LogError
from world.scenario import Scenario, ScenarioError, from_dict
from world.trajectory import Trajectory


@dataclass
class Log:
    path: Path
    meta: dict[str, str]
    scenario: Scenario
    recovery: logrecover.Recovery | None = None  # what the file holds (logrecover.scan)
    partial: dict | None = None  # {"steps": K, "of": M}: the log has the first K steps only
    steps_read: bool = field(default=False, repr=False)  # partial is known
    rejected: Rejections = field(default_factory=Rejections)  # logged, not of the run
    left: dict[int, int] = field(default_factory=dict)  # realtime: agent id -> step it left

    @property
    def window(self) -> Window:
        return Window.of(self.scenario)

    def messages(self, names: tuple[str, ...] | None = None, log_time_order: bool = False
                 ) -> Iterator[tuple[str, protocol.Message, int]]:
        """(topic, message, log time) of every logged wire message (of the schemas ``names``, if
        given) that is a message of the run; the others are counted in ``rejected``."""
        window = self.window
        only = None if names is None else set().union(
            *(self.recovery.channel_ids(n) for n in names))
        with self.recovery.reading() as reading:
            for schema, channel, m in reading.iter_messages(log_time_order, only):
                if schema is None or not channel.topic.startswith("formation/") \
                        or protocol.by_name(schema.name) is None:
                    continue
                try:
                    msg = window.logged(channel.topic, schema.name, m.data)
                except ProtocolError as exc:
                    self.rejected.add(channel.topic, exc.reason)
                    continue
                yield channel.topic, msg, m.log_time


def open_log(path: str | Path) -> Log:
    path = Path(path)
    rec = logrecover.scan(path)
    meta = rec.meta(META_NAME)
    if meta is None and rec.complete:
        raise LogError(f"{path}: no '{META_NAME}' metadata: not a log written by formation-lab")
    if meta is None:
        raise LogError(f"{path}: no readable '{META_NAME}' metadata, so not usable as a "
                       f"formation-lab log; the file is {rec.describe()}")
    try:
        sc = from_dict(json.loads(meta["scenario"]), where=f"{path} (metadata)")
    except (ScenarioError, KeyError, ValueError, RecursionError) as exc:
        raise LogError(f"{path}: the scenario in its metadata is unusable: {exc}") from None
    return Log(path, meta, sc, rec)


def warnings(log: Log) -> list[str]:
    """One line each on what the log lacks (nothing for a whole log) and on the logged
    messages that were skipped (once they have been read)."""
    out = logrecover.warnings(log.recovery, partial(log))
    if log.rejected.total:
        out.append(f"{log.path}: {log.rejected.total} logged messages are not messages of "
                   f"the run and were skipped ({_reasons(log.rejected)})")
    return out


def _reasons(rejected: Rejections) -> str:
    """The first keys refused and why, in a few words."""
    return "; ".join(f"{k}: {', '.join(f'{r} {n}' for r, n in v.items())}"
                     for k, v in rejected.reasons(3).items())


def summary_fields(log: Log) -> dict:
    """What a summary's ``log`` says of the file: ``partial``, ``complete``, ``recovery``."""
    return logrecover.fields(log.recovery, partial(log))


def partial(log: Log) -> dict | None:
    """{"steps": K, "of": M} when the log holds the run's first K steps of M, without a gap,
    and not the rest (None when it holds them all)."""
    if not log.steps_read:
        seen = logrecover.state_steps(log.recovery, log.window)
        k = logrecover.contiguous(i in seen for i in range(log.scenario.steps + 1))
        if k < log.scenario.steps:
            log.partial = {"steps": max(k, 0), "of": log.scenario.steps}
        log.steps_read = True
    return log.partial


def time_origin_ns(meta: dict[str, str] | None) -> int:
    """What the log adds to sim time in log_time (0 in logs older than the field)."""
    try:
        return int((meta or {}).get("time_origin_ns", "0"))
    except ValueError:
        return 0


def wire_messages(log: Log | str | Path) -> Iterator[tuple[str, bytes, int]]:
    """(key, payload, sim time ns) of every logged wire message of the run, in log-time
    order, as the bytes that were on the wire (what was refused, on ``/rejected``, was not a
    message of the run: it is not among them)."""
    log = log if isinstance(log, Log) else open_log(log)
    origin = time_origin_ns(log.meta)
    for topic, msg, log_time in log.messages(log_time_order=True):
        yield topic, msg.encode(), log_time - origin


def measured_delays(log: Log) -> dict | None:
    """``delays`` of the run's summary, from the log alone (the agents' last reports and the
    world's closing status); None when the log holds none (a simulated run, say)."""
    from agent.delays import DelayBook, LinkDelays
    from world.delay_summary import summarize_delays

    reports: dict[int, protocol.Report] = {}
    world = DelayBook()
    # (a sense counts without being read: its channel's count is the number that arrived)
    senses = sum(log.recovery.channel_counts.get(cid, 0)
                 for cid in log.recovery.channel_ids("formation.Sense"))
    for _topic, msg, _t in log.messages(("formation.Report", "formation.Status")):
        if isinstance(msg, protocol.Report):
            if msg.final or msg.agent not in reports:
                reports[msg.agent] = msg
        elif isinstance(msg, protocol.Status) and msg.state == "done":
            for e in msg.info.get("delays", []):
                world.links[(e["channel"], e["from"])] = LinkDelays.from_json(e)
    if not reports and not world.links:
        return None
    return summarize_delays(log.scenario, world, reports, senses)


def trajectory(log: Log) -> Trajectory:
    """The run's trajectory from its STATE and COMMAND channels: of a realtime run, each
    step's terms are those of the command the world applied (the STATE's ``held``), as the
    world recorded them (world/step.py, AppliedTerms); of any other, the command of that
    step."""
    sc = log.scenario
    ids, steps = sc.ids, sc.steps
    index = {a: k for k, a in enumerate(ids)}
    rows = logrecover.rows(log.recovery, steps)  # not more than its states: the metadata may lie
    traj = Trajectory.empty(ids, rows, sc.dt)
    seen = np.zeros(rows + 1, dtype=bool)
    applied = _Applied(len(ids), rows) if log.meta.get("mode") == "realtime" else None
    with logrecover.misfits(log.path):
        for _topic, msg, _t in log.messages(("formation.WorldState", "formation.Command"),
                                            log_time_order=True):
            if isinstance(msg, protocol.WorldState):
                k = msg.step  # the window holds it to the run's steps and agents
                if k > rows:
                    continue
                seen[k] = True
                for i, a in enumerate(msg.agents):
                    traj.z[k, i], traj.v[k, i] = a.z, a.v
                    if k < rows:
                        traj.u[k, i] = a.u
                        if applied is not None:
                            applied.held[k, i] = a.held
            elif isinstance(msg, protocol.CommandMsg) and msg.step < rows:
                if applied is not None:
                    applied.terms[(index[msg.agent], msg.step)] = (
                        msg.gamma, msg.beta, msg.amax, msg.active)
                else:
                    traj.record_command(msg.step, index[msg.agent], msg.gamma, msg.beta,
                                        msg.amax, msg.active)
    if applied is not None:
        log.left = applied.record(traj, ids)
    k = logrecover.contiguous(seen)  # the trajectory ends before the first state missing
    if k < 1:
        skipped = (f"; a logged message that does not fit the scenario in the log's metadata "
                   f"is skipped, and {log.rejected.total} were ({_reasons(log.rejected)})"
                   if log.rejected.total else "")
        raise LogError(f"{log.path}: not one whole step of the run could be read (the world's "
                       f"state of step {k + 1} is missing){skipped}; the file is "
                       f"{log.recovery.describe()}")
    traj.stats = {"lost": lost_counts(sc.latency, ids, k, sc.dt, sc.beacon_links())}
    log.partial, log.steps_read = ({"steps": k, "of": steps} if k < steps else None), True
    return logrecover.truncate(traj, k) if k < steps else traj


class _Applied:
    """A realtime log's commands by (agent index, stamp) and the stamp each STATE says the
    world held; the rows are filled once both are read (their log times interleave)."""

    def __init__(self, n: int, rows: int) -> None:
        self.held = np.full((rows, n), -1, dtype=np.int64)
        self.terms: dict[tuple[int, int], tuple] = {}

    def record(self, traj: Trajectory, ids: tuple[int, ...]) -> dict[int, int]:
        """Fill ``traj``'s terms; the agents that left (held -2), with the step they left."""
        left: dict[int, int] = {}
        for k, row in enumerate(self.held.tolist()):
            for i, stamp in enumerate(row):
                if stamp == -2:
                    left.setdefault(ids[i], k)
                elif stamp >= 0 and (terms := self.terms.get((i, stamp))) is not None:
                    traj.record_command(k, i, *terms)
        return left


def run_facts(log: Log) -> dict:
    """What the world's closing status says of how the run went, as the run's summary says it
    (``mode``, ``run``, ``wall_time``, ``start_up``, a realtime run's ``realtime`` counts); empty
    for a log without one (a simulated run, a run cut short, a log older than these fields).
    The agents that left are read from the states: call ``trajectory`` first."""
    done = None
    for _topic, msg, _t in log.messages(("formation.Status",)):
        if isinstance(msg, protocol.Status) and msg.state == "done":
            done = msg.info
    if done is None or "wall_time" not in done:
        return {}
    out = {"mode": log.meta.get("mode"), "run": log.meta.get("run"),
           **{k: done[k] for k in ("wall_time", "start_up") if k in done}}
    if out["mode"] == "realtime":
        out["realtime"] = {k: done.get(k, 0) for k in ("missed_deadline", "late_commands",
                                                       "overruns")}
        out["realtime"]["dead_agents"] = {str(a): k for a, k in sorted(log.left.items())}
    return out
