"""Reading a run back from its MCAP log alone: scenario, metadata, trajectory, wire messages.

Every read goes through tools/log/recover.py, so a log that is not whole (a recorder killed
outright, a file cut or damaged) gives what it holds: its complete chunks, and a trajectory
cut to the steps it has without a gap (``Log.partial``).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agent import protocol
from agent.latency import lost_counts
from tools.log import recover as logrecover
from tools.log.recorder import META_NAME, UNDECODED_PREFIX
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
    except (ScenarioError, KeyError, ValueError) as exc:
        raise LogError(f"{path}: the scenario in its metadata is unusable: {exc}") from None
    return Log(path, meta, sc, rec)


def warnings(log: Log) -> list[str]:
    """One line each on what the log lacks (nothing for a whole log)."""
    return logrecover.warnings(log.recovery, partial(log))


def summary_fields(log: Log) -> dict:
    """What a summary's ``log`` says of the file: ``partial``, ``complete``, ``recovery``."""
    return logrecover.fields(log.recovery, partial(log))


def partial(log: Log) -> dict | None:
    """{"steps": K, "of": M} when the log holds the run's first K steps of M, without a gap,
    and not the rest (None when it holds them all)."""
    if not log.steps_read:
        seen = logrecover.state_steps(log.recovery)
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
    """(key, payload, sim time ns) of every logged wire message, in log-time order, as the
    bytes that were on the wire (raw ones included)."""
    rec = log.recovery if isinstance(log, Log) else logrecover.scan(log)
    origin = time_origin_ns(rec.meta(META_NAME))
    with rec.reading() as reading:
        for schema, channel, message in reading.iter_messages(log_time_order=True):
            topic = channel.topic
            if topic.startswith(UNDECODED_PREFIX):
                yield topic[len(UNDECODED_PREFIX):], message.data, message.log_time - origin
            elif topic.startswith("formation/") and schema is not None:
                msg = protocol.from_json(schema.name, json.loads(message.data))
                yield topic, msg.encode(), message.log_time - origin


def measured_delays(log: Log) -> dict | None:
    """``delays`` of the run's summary, from the log alone (the agents' last reports and the
    world's closing status); None when the log holds none (a simulated run, say)."""
    from agent.delays import DelayBook, LinkDelays
    from world.delay_summary import summarize_delays

    reports: dict[int, protocol.Report] = {}
    world = DelayBook()
    senses = 0
    with log.recovery.reading() as reading:
        for schema, _channel, message in reading.iter_messages():
            if schema is None:
                continue
            if schema.name == "formation.Sense":
                senses += 1
            elif schema.name == "formation.Report":
                r = protocol.Report.from_json(json.loads(message.data))
                if r.final or r.agent not in reports:
                    reports[r.agent] = r
            elif schema.name == "formation.Status":
                st = protocol.Status.from_json(json.loads(message.data))
                if st.state == "done":
                    for e in st.info.get("delays", []):
                        world.links[(e["channel"], e["from"])] = LinkDelays.from_json(e)
    if not reports and not world.links:
        return None
    return summarize_delays(log.scenario, world, reports, senses)


def trajectory(log: Log) -> Trajectory:
    """The run's trajectory from its STATE and COMMAND channels."""
    sc = log.scenario
    ids, steps = sc.ids, sc.steps
    index = {a: k for k, a in enumerate(ids)}
    rows = logrecover.rows(log.recovery, steps)  # not more than its states: the metadata may lie
    traj = Trajectory.empty(ids, rows, sc.dt)
    seen = np.zeros(rows + 1, dtype=bool)
    with log.recovery.reading() as reading, logrecover.misfits(log.path):
        for schema, _channel, message in reading.iter_messages():
            if schema is None:
                continue
            if schema.name == "formation.WorldState":
                d = json.loads(message.data)
                k = d["step"]
                if not 0 <= k <= rows:
                    continue
                seen[k] = True
                for a in d["agents"]:
                    i = index[a["id"]]
                    traj.z[k, i] = (a["position"]["x"], a["position"]["y"])
                    traj.v[k, i] = (a["velocity"]["x"], a["velocity"]["y"])
                    if k < rows:
                        traj.u[k, i] = (a["u"]["x"], a["u"]["y"])
            elif schema.name == "formation.Command":
                cmd = protocol.CommandMsg.from_json(json.loads(message.data))
                i = index.get(cmd.agent)
                if i is None or not 0 <= cmd.step < rows:
                    continue
                traj.record_command(cmd.step, i, cmd.gamma, cmd.beta, cmd.amax, cmd.active)
    k = logrecover.contiguous(seen)  # the trajectory ends before the first state missing
    if k < 1:
        raise LogError(f"{log.path}: not one whole step of the run could be read (the world's "
                       f"state of step {k + 1} is missing); the file is "
                       f"{log.recovery.describe()}")
    traj.stats = {"lost": lost_counts(sc.latency, ids, k, sc.dt, sc.beacon_links())}
    log.partial, log.steps_read = ({"steps": k, "of": steps} if k < steps else None), True
    return logrecover.truncate(traj, k) if k < steps else traj
