"""Reading a run back from its MCAP log alone: scenario, metadata, trajectory, wire messages."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader

from tools import log_schema
from tools.recorder import META_NAME, UNDECODED_PREFIX
from world.latency import lost_counts
from world.scenario import Scenario, ScenarioError, from_dict
from world.trajectory import Trajectory


class LogError(ValueError):
    """A file that is not a readable formation-lab log; str() is one line."""


@dataclass
class Log:
    path: Path
    meta: dict[str, str]
    scenario: Scenario


def _reader(f, path: Path):
    try:
        return make_reader(f)
    except (McapError, ValueError, OSError) as exc:
        raise LogError(f"{path}: not an MCAP file ({exc})") from None


def open_log(path: str | Path) -> Log:
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115
    except OSError as exc:
        raise LogError(f"{path}: cannot open: {exc.strerror}") from None
    with f:
        try:
            meta = None
            for m in _reader(f, path).iter_metadata():
                if m.name == META_NAME:
                    meta = dict(m.metadata)
        except (McapError, ValueError, OSError) as exc:
            raise LogError(f"{path}: unreadable MCAP: {exc}") from None
    if meta is None:
        raise LogError(f"{path}: no '{META_NAME}' metadata: not a log written by formation-lab")
    try:
        sc = from_dict(json.loads(meta["scenario"]), where=f"{path} (metadata)")
    except (ScenarioError, KeyError, ValueError) as exc:
        raise LogError(f"{path}: the scenario in its metadata is unusable: {exc}") from None
    return Log(path, meta, sc)


def time_origin_ns(meta: dict[str, str]) -> int:
    """What the log adds to sim time in log_time (0 in logs older than the field)."""
    return int(meta.get("time_origin_ns", "0"))


def wire_messages(path: str | Path) -> Iterator[tuple[str, bytes, int]]:
    """(key, payload, sim time ns) of every logged wire message, in log-time order, as the
    bytes that were on the wire (raw ones included)."""
    path = Path(path)
    with open(path, "rb") as f:
        reader = _reader(f, path)
        origin = 0
        for m in reader.iter_metadata():
            if m.name == META_NAME:
                origin = time_origin_ns(m.metadata)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            topic = channel.topic
            if topic.startswith(UNDECODED_PREFIX):
                yield topic[len(UNDECODED_PREFIX):], message.data, message.log_time - origin
            elif topic.startswith("formation/") and schema is not None:
                msg = log_schema.from_json(schema.name, json.loads(message.data))
                yield topic, msg.encode(), message.log_time - origin


def trajectory(log: Log) -> Trajectory:
    """The run's trajectory from its STATE and COMMAND channels."""
    sc = log.scenario
    ids, steps = sc.ids, sc.steps
    index = {a: k for k, a in enumerate(ids)}
    traj = Trajectory.empty(ids, steps, sc.dt)
    seen = np.zeros(steps + 1, dtype=bool)
    with open(log.path, "rb") as f:
        for schema, _channel, message in _reader(f, log.path).iter_messages():
            if schema is None:
                continue
            if schema.name == "formation.WorldState":
                d = json.loads(message.data)
                k = d["step"]
                if not 0 <= k <= steps:
                    continue
                seen[k] = True
                for a in d["agents"]:
                    i = index[a["id"]]
                    traj.z[k, i] = (a["position"]["x"], a["position"]["y"])
                    traj.v[k, i] = (a["velocity"]["x"], a["velocity"]["y"])
                    if k < steps:
                        traj.u[k, i] = (a["u"]["x"], a["u"]["y"])
            elif schema.name == "formation.Command":
                d = json.loads(message.data)
                k, i = d["step"], index.get(d["agent"])
                if i is None or not 0 <= k < steps:
                    continue
                traj.gamma[k, i] = (d["gamma"]["x"], d["gamma"]["y"])
                traj.beta[k, i] = (d["beta"]["x"], d["beta"]["y"])
                traj.amax[k, i] = d["amax"]
                row = np.zeros(len(ids), dtype=bool)
                for j in d["active"]:
                    if j in index:
                        row[index[j]] = True
                traj.active[k, i] = row
    missing = np.flatnonzero(~seen)
    if missing.size:
        raise LogError(f"{log.path}: the world's state is missing for {missing.size} of "
                       f"{steps + 1} steps (first: step {missing[0]}); the run did not finish "
                       "or the log was cut")
    traj.stats = {"lost": lost_counts(sc.latency, ids, steps, sc.dt)}
    return traj
