"""The latency model in the params reply: ``LatencyModel.to_dict(explicit=True)`` back into a
``LatencyModel``. Every distribution comes as its table (values and weights), so an agent
draws from exactly the numbers the world's loader computed; every value is checked for its
type, and a payload that is not such a model raises ProtocolError."""

from __future__ import annotations

import math
from typing import Any

from agent.latency import CHANNELS, WORLD, LatencyModel
from agent.links import SCOPES, Bursts, BurstState, LinkModel
from agent.protocol.base import ProtocolError
from agent.stalls import SharedStalls, StallModel, Stalls
from agent.tables import Table

_LIMIT = 100_000  # entries of a table on the wire


def latency_from_json(d: Any) -> LatencyModel:
    _object(d, "latency")
    links, ends, link_bursts = {}, {}, {}
    bursts = {ch: _bursts(d[ch]["bursts"]) for ch in CHANNELS if "bursts" in _object(d[ch], ch)}
    for x in _list(d["links"], "latency links"):
        ch = _object(x, "link").get("channel", "peer")
        if ch not in CHANNELS:
            raise ProtocolError(f"params: latency link channel {ch!r}")
        src = _int(x["from"]) if "from" in x else WORLD
        dst = _int(x["to"]) if "to" in x else WORLD
        if ch == "peer":
            links[(src, dst)] = _link(x)
        else:
            ends[(ch, dst if ch == "sense" else src)] = _link(x)
        if "bursts" in x:
            link_bursts[(ch, src, dst)] = _bursts(x["bursts"])
    return LatencyModel(**{ch: _link(d[ch]) for ch in CHANNELS}, links=links,
                        seed=_int(d["seed"]), ends=ends, link_bursts=link_bursts,
                        bursts=bursts, stalls=_stalls(d))


def _link(x: dict) -> LinkModel:
    delays = _table(x["delays"]) if "delays" in x else None
    return LinkModel(_num(x["delay"]), _num(x["jitter"]), _num(x["loss"]), delays)


def _bursts(x: Any) -> Bursts:
    scope = _object(x, "bursts")["scope"]
    if scope not in SCOPES:
        raise ProtocolError(f"params: bursts scope {scope!r}")
    states = []
    for s in _list(x["states"], "burst states"):
        _object(s, "burst state")
        weights = [_num(w) for w in _list(s["next"], "next")]
        nxt = [(float(j), w) for j, w in enumerate(weights) if w > 0]
        if not nxt:
            raise ProtocolError("params: a burst state that goes nowhere")
        link = _link(s) if "delay" in s else None
        states.append(BurstState(_num(s["mean"]), link, Table(tuple(v for v, _ in nxt),
                                                              tuple(w for _, w in nxt))))
    return Bursts(tuple(states), scope)


def _stall(x: Any) -> StallModel:
    _object(x, "stall")
    rate = _num(x["rate"])
    return StallModel(rate, _table(x["length"])) if rate > 0 else StallModel()


def _stalls(d: dict) -> Stalls:
    agents, world, by_agent = StallModel(), None, {}
    if "stalls" in d:
        s = _object(d["stalls"], "stalls")
        agents = _stall(s)
        world = _stall(s["world"]) if "world" in s else None
        by_agent = {_int(a["id"]): _stall(a) for a in _list(s.get("agent", []), "agent stalls")}
    shared = SharedStalls()
    if "shared_stalls" in d:
        s = _object(d["shared_stalls"], "shared stalls")
        if not isinstance(s["world"], bool):
            raise ProtocolError("params: shared stalls' world must be true or false")
        base = _stall(s)
        shared = SharedStalls(base.rate, base.lengths, _num(s["share"]), s["world"])
    return Stalls(agents=agents, world=world, by_agent=by_agent, shared=shared)


def _table(x: Any) -> Table:
    _object(x, "table")
    values = [_num(v) for v in _list(x["values"], "table values")]
    weights = [_num(w) for w in _list(x["weights"], "table weights")]
    if not values or len(values) != len(weights) or sum(weights) <= 0:
        raise ProtocolError("params: a table of values and weights that is not one")
    return Table(tuple(values), tuple(weights))


def _object(x: Any, what: str) -> dict:
    if not isinstance(x, dict):
        raise ProtocolError(f"params: {what} must be an object")
    return x


def _list(x: Any, what: str) -> list:
    if not isinstance(x, list) or len(x) > _LIMIT:
        raise ProtocolError(f"params: {what} must be an array of at most {_LIMIT} entries")
    return x


def _num(x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) or x < 0:
        raise ProtocolError(f"params: a latency value must be a finite number >= 0, got {x!r}")
    return float(x)


def _int(x: Any) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise ProtocolError(f"params: expected an integer, got {x!r}")
    return x
