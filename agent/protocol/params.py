"""The reply to a params query: the run's spec (what every agent builds itself from), the
resolved scenario (for listeners that show the run) and the run's settings, as JSON."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from agent.params import METHODS, OWN_KEYS, SWITCHES, ControlParams
from agent.protocol.base import VERSION, ProtocolError
from agent.protocol.latency import latency_from_json
from agent.saturation import KINDS
from agent.sensing import MODES, Sensing
from agent.spec import AgentStart, Edge, RunSpec


def encode_params(spec: RunSpec, resolved: Mapping[str, Any], run: Mapping[str, Any]) -> bytes:
    return json.dumps({"version": VERSION, "spec": spec_to_json(spec),
                       "scenario": dict(resolved), "run": dict(run)}).encode()


@dataclass(frozen=True)
class Params:
    spec: RunSpec
    scenario: dict[str, Any]  # the resolved scenario, every key of a scenario file
    run: dict[str, Any]  # mode, host, ...


def decode_params(payload: bytes) -> Params:
    try:
        d = json.loads(payload.decode())
        if not isinstance(d, dict) or d.get("version") != VERSION:
            got = d.get("version") if isinstance(d, dict) else None
            raise ProtocolError(f"params: protocol version {got}, expected {VERSION}")
        if not isinstance(d["scenario"], dict) or not isinstance(d["run"], dict):
            raise ProtocolError("params: scenario and run must be objects")
        return Params(spec_from_json(d["spec"]), d["scenario"], _run(d["run"]))
    except RecursionError:
        raise ProtocolError("params: JSON nested too deeply") from None
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        if isinstance(exc, ProtocolError):
            raise
        raise ProtocolError(f"params: {exc!r}") from exc


# The run's settings every reader takes as they are: each of the right type when present.
ORIGIN_MAX = 2**62  # [ns] since the epoch: log time = origin + sim time stays in 64 bits


def _run(run: dict[str, Any]) -> dict[str, Any]:
    for key in ("mode", "clock", "host", "log"):
        if key in run:
            _str(run[key], f"run.{key}")
    if "time_origin_ns" in run and not 0 <= _int(run["time_origin_ns"], "time origin") \
            <= ORIGIN_MAX:
        raise ProtocolError(f"params: run.time_origin_ns {run['time_origin_ns']} is not a "
                            "time since the epoch")
    return run


def spec_to_json(spec: RunSpec) -> dict[str, Any]:
    return {
        "dt": spec.dt, "duration": spec.duration,
        "control": {f.name: getattr(spec.control, f.name) for f in fields(ControlParams)},
        # "law": the values an agent has of its own (a heterogeneous team), for that agent
        "agents": [{"id": a.id, "position": list(a.position), "velocity": list(a.velocity),
                    "law": dict(a.law)} for a in spec.agents],
        "edges": [{"from": e.src, "to": e.dst, "c": list(e.c)} for e in spec.edges],
        "latency": spec.latency.to_dict(explicit=True),
        "sensing": {"mode": spec.sensing.mode, "range": spec.sensing.range,
                    "noise": spec.sensing.noise,
                    "ranges": [{"id": a, "range": r} for a, r in spec.sensing.ranges]},
    }


def spec_from_json(d: dict[str, Any]) -> RunSpec:
    """A RunSpec from the wire, every value checked for its type (the world validated the
    scenario; this guards against a payload that is not one)."""
    ctl = {}
    for f in fields(ControlParams):
        want = type(f.default)
        x = d["control"][f.name]
        ctl[f.name] = _str(x, f.name) if want is str else _bool(x, f.name) if want is bool \
            else _finite(x, f.name)
    for key, allowed in (("method", METHODS), ("switch", SWITCHES), ("saturation", KINDS)):
        if ctl[key] not in allowed:
            raise ProtocolError(f"params: control.{key} {ctl[key]!r} is not one of {allowed}")
    agents = tuple(sorted((AgentStart(_uint(a["id"], "agent id"), _vec(a["position"]),
                                      _vec(a["velocity"]), _law(a["law"]))
                           for a in d["agents"]), key=lambda a: a.id))
    edges = tuple(Edge(_uint(e["from"], "edge"), _uint(e["to"], "edge"), _vec(e["c"]))
                  for e in d["edges"])
    return RunSpec(_finite(d["dt"], "dt"), _finite(d["duration"], "duration"),
                   ControlParams(**ctl), agents, edges, latency_from_json(d["latency"]),
                   _sensing(d["sensing"]))


def _law(d: dict[str, Any]) -> tuple[tuple[str, float], ...]:
    """An agent's own values of the law: keys of OWN_KEYS, each a number > 0."""
    if not isinstance(d, dict):
        raise ProtocolError(f"params: an agent's law must be an object, got {d!r}")
    for key, x in d.items():
        if key not in OWN_KEYS:
            raise ProtocolError(f"params: agent law key {key!r} is not one of {OWN_KEYS}")
        if _finite(x, f"law.{key}") <= 0:
            raise ProtocolError(f"params: law.{key} must be > 0, got {x!r}")
    return tuple(sorted((k, float(x)) for k, x in d.items()))


def _sensing(d: dict[str, Any]) -> Sensing:
    mode = _str(d["mode"], "sensing.mode")
    if mode not in MODES:
        raise ProtocolError(f"params: sensing.mode {mode!r} is not one of {MODES}")
    ranges = tuple(sorted((_uint(r["id"], "sensing range id"),
                           _finite(r["range"], "sensing range")) for r in d["ranges"]))
    return Sensing(mode, _finite(d["range"], "sensing.range"),
                   _finite(d["noise"], "sensing.noise"), ranges)


def _finite(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise ProtocolError(f"params: {what} must be a finite number, got {x!r}")
    return float(x)


def _int(x: Any, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise ProtocolError(f"params: {what} must be an integer, got {x!r}")
    return x


def _uint(x: Any, what: str) -> int:
    if _int(x, what) < 0:
        raise ProtocolError(f"params: {what} must be >= 0, got {x!r}")
    return x


def _str(x: Any, what: str) -> str:
    if not isinstance(x, str):
        raise ProtocolError(f"params: {what} must be a string, got {x!r}")
    return x


def _bool(x: Any, what: str) -> bool:
    if not isinstance(x, bool):
        raise ProtocolError(f"params: {what} must be true or false, got {x!r}")
    return x


def _vec(x: Any) -> tuple[float, float]:
    if not isinstance(x, list) or len(x) != 2:
        raise ProtocolError(f"params: expected [x, y], got {x!r}")
    return (_finite(x[0], "coordinate"), _finite(x[1], "coordinate"))
