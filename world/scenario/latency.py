"""The scenario's ``[latency]`` table into a ``LatencyModel`` (agent/latency.py): the three
channels with their bursts, per-link values, process stalls and shared stalls. Every mistake
is one line naming the key and what would be valid; docs/latency.md describes every key.

Parametric stall lengths (a fixed value, an exponential or a Pareto law) are turned into an
explicit table over whole steps here, once, so every process of the run draws from the same
numbers (the wire carries the table, agent/protocol/params.py).
"""

from __future__ import annotations

import math
from typing import Any

from agent.fatehash import steps as to_steps
from agent.latency import CHANNELS, WORLD, LatencyModel
from agent.links import SCOPES, Bursts, BurstState, LinkModel
from agent.stalls import SharedStalls, StallModel, Stalls
from agent.tables import Table
from world.scenario.schema import (
    LATENCY_KEYS,
    LINK_KEYS,
    Bad,
    Field,
    ScenarioError,
    clip,
    integer,
    shown,
)

TABLE_MAX = 10_000  # entries of a table of values and weights
CHANNEL_KEYS = (*LINK_KEYS, "delays", "bursts")
BURST_KEYS = ("scope", "mean_good", "mean_bad", *LINK_KEYS, "delays", "states")
STATE_KEYS = ("mean", "next", *LINK_KEYS, "delays")
STALL_KEYS = ("rate", "length")
STALLS_KEYS = (*STALL_KEYS, "world", "agent")  # [latency.stalls]: the agents', the world's
STALL_AGENT_KEYS = ("id", *STALL_KEYS)  # [[latency.stalls.agent]]
SHARED_KEYS = (*STALL_KEYS, "share", "world")
TABLE_KEYS = ("values", "weights")
EXPONENTIAL_KEYS = ("exponential", "max")
PARETO_KEYS = ("pareto", "min", "max")
LENGTH_KEYS = (*TABLE_KEYS, "exponential", "pareto", "min", "max")  # a stall length's forms
# what --set may reach under latency: the path after "latency." -> the keys at its end
SETTABLE = {**{(ch,): CHANNEL_KEYS[:-1] for ch in CHANNELS},
            **{(ch, "bursts"): BURST_KEYS[:-1] for ch in CHANNELS},
            ("stalls",): STALL_KEYS, ("stalls", "world"): STALL_KEYS,
            ("shared_stalls",): SHARED_KEYS}
LINK_END_KEYS = ("channel", "from", "to")

# Every table of [latency] and its keys, as the key reference lists them (reference.py); each
# key's description is in DOCS (a link's delay, jitter and loss: their Field in schema.py).
KEY_LISTS = (
    ("latency.", LATENCY_KEYS), ("latency.<channel>.", CHANNEL_KEYS),
    ("latency.<channel>.delays.", TABLE_KEYS), ("latency.<channel>.bursts.", BURST_KEYS),
    ("latency.<channel>.bursts.states[].", STATE_KEYS),
    ("latency.links[].", (*LINK_END_KEYS, *CHANNEL_KEYS)), ("latency.stalls.", STALLS_KEYS),
    ("latency.stalls.length.", LENGTH_KEYS), ("latency.stalls.world.", STALL_KEYS),
    ("latency.stalls.agent[].", STALL_AGENT_KEYS), ("latency.shared_stalls.", SHARED_KEYS))
_TABLE = "{values = [...], weights = [...]}"
_LENGTH = (f"seconds > 0, {_TABLE}, {{exponential = MEAN, max = M}} or {{pareto = ALPHA, "
           "min = M0, max = M}")
DOCS: dict[str, tuple[str, str, str]] = {  # path -> (what it may be, default, what it is)
    "latency.seed": ("an integer", "`0`", "the seed every draw of the model hashes with"),
    "latency.sense": ("a table", "no latency", "world to agent: its state and readings"),
    "latency.peer": ("a table", "no latency", "agent to agent: the beacons"),
    "latency.actuate": ("a table", "no latency", "agent to world: the commands"),
    "latency.links": ("an array of tables", "none", "per-link values ([[latency.links]])"),
    "latency.stalls": ("a table", "none", "process stalls: a process neither sends nor takes "
                       "in messages for a while"),
    "latency.shared_stalls": ("a table", "none", "stalls that hit many processes at the same "
                              "steps (a busy machine)"),
    "latency.<channel>.delays": (_TABLE, "none", "an empirical delay distribution [s], in "
                                 "place of delay and jitter"),
    "latency.<channel>.bursts": ("a table", "none", "a Gilbert-Elliott chain (or a K-state "
                                 "one): each state with its own delay, jitter and loss"),
    "latency.<channel>.delays.values": ("numbers >= 0", "required", "the delays [s]"),
    "latency.<channel>.delays.weights": ("numbers >= 0, one per value, some > 0", "required",
                                         "their weights"),
    "latency.<channel>.bursts.scope": ('"link" or "channel"', '`"link"`', "one chain per link, "
                                       "or one for the whole channel"),
    "latency.<channel>.bursts.mean_good": ("seconds >= dt", "required", "mean time in the "
                                           "good state (two states)"),
    "latency.<channel>.bursts.mean_bad": ("seconds >= dt", "required", "mean time in the bad "
                                          "state (two states)"),
    "latency.<channel>.bursts.delay": ("a number >= 0", "`0.0`", "the bad state's delay [s] "
                                       "(the good state's values are the channel's)"),
    "latency.<channel>.bursts.jitter": ("a number >= 0", "`0.0`", "the bad state's jitter [s]"),
    "latency.<channel>.bursts.loss": ("a probability in [0, 1)", "`0.0`", "the bad state's "
                                      "loss"),
    "latency.<channel>.bursts.delays": (_TABLE, "none", "the bad state's delay table"),
    "latency.<channel>.bursts.states": ("an array of 2 to 16 tables", "none", "a K-state "
                                        "chain, in place of the two-state keys"),
    "latency.<channel>.bursts.states[].mean": ("seconds >= dt", "required", "mean time in the "
                                               "state"),
    "latency.<channel>.bursts.states[].next": ("K weights >= 0, its own 0", "required beyond 2 "
                                               "states", "where the chain goes when it leaves"),
    "latency.<channel>.bursts.states[].delays": (_TABLE, "none", "the state's delay table"),
    "latency.links[].channel": ("sense, peer or actuate", '`"peer"`', "the link's channel"),
    "latency.links[].from": ("an agent's id", "required for peer and actuate", "the sender"),
    "latency.links[].to": ("an agent's id", "required for peer and sense", "the receiver"),
    "latency.links[].delay": ("a number >= 0", "the channel's", "the link's delay [s]"),
    "latency.links[].jitter": ("a number >= 0", "the channel's", "its uniform extra delay [s]"),
    "latency.links[].loss": ("a probability in [0, 1)", "the channel's", "its loss"),
    "latency.links[].delays": (_TABLE, "the channel's", "the link's delay table"),
    "latency.links[].bursts": ("a table", "the channel's", "the link's own bursts (its "
                               "channel must have bursts)"),
    "latency.stalls.rate": ("stalls per second in [0, 1/dt]", "`0.0`", "every agent's own "
                            "stalls [1/s]"),
    "latency.stalls.length": (_LENGTH, "required when rate > 0", "how long a stall lasts [s]"),
    "latency.stalls.world": ("a table (rate, length)", "none", "the world process's stalls"),
    "latency.stalls.agent": ("an array of tables (id, rate, length)", "none", "an agent's own "
                             "stall values, in place of the agents'"),
    "latency.stalls.length.values": ("seconds > 0", "required in a table", "a table's lengths"),
    "latency.stalls.length.weights": ("numbers >= 0", "required in a table", "their weights"),
    "latency.stalls.length.exponential": ("seconds > 0", "required for the law", "mean of an "
                                          "exponential length"),
    "latency.stalls.length.pareto": ("a number > 0", "required for the law", "alpha of a "
                                     "Pareto length"),
    "latency.stalls.length.min": ("seconds > 0", "required for Pareto", "the shortest length"),
    "latency.stalls.length.max": ("seconds > 0, at most 10000 steps", "required for a law",
                                  "the longest length"),
    "latency.stalls.world.rate": ("stalls per second in [0, 1/dt]", "`0.0`", "the world's "
                                  "[1/s]"),
    "latency.stalls.world.length": (_LENGTH, "required when rate > 0", "the world's"),
    "latency.stalls.agent[].id": ("an agent's id", "required", "the agent"),
    "latency.stalls.agent[].rate": ("stalls per second in [0, 1/dt]", "`0.0`", "its rate "
                                    "[1/s]"),
    "latency.stalls.agent[].length": (_LENGTH, "required when rate > 0", "its lengths"),
    "latency.shared_stalls.rate": ("events per second in [0, 1/dt]", "`0.0`", "how often the "
                                   "machine stalls [1/s]"),
    "latency.shared_stalls.length": (_LENGTH, "required when rate > 0", "how long"),
    "latency.shared_stalls.share": ("a probability in [0, 1]", "`1.0`", "that an event stalls "
                                    "a given process"),
    "latency.shared_stalls.world": ("true or false", "`true`", "whether events stall the "
                                    "world too"),
}


class _At:
    """Where a value is, for the one-line error: ``latency.stalls.length``."""

    def __init__(self, where: str, dt: float, ids: set[int]) -> None:
        self.where, self.dt, self.ids = where, dt, ids

    def fail(self, name: str, what: str) -> ScenarioError:
        return ScenarioError(f"{self.where}: {name}: {what}")

    def keys(self, raw: Any, allowed: tuple[str, ...], name: str) -> dict:
        if not isinstance(raw, dict):
            raise self.fail(name, f"must be a table, got {shown(raw)}")
        for key in raw:
            if key not in allowed:
                raise self.fail(f"{name}.{clip(key)}", f"unknown key; valid keys in {name}: "
                                + ", ".join(allowed))
        return raw

    def value(self, raw: dict, key: str, f: Field, name: str) -> Any:
        if key not in raw:
            return f.default
        try:
            return f.check(raw[key])
        except Bad as bad:
            raise self.fail(f"{name}.{key}", f"{bad}, got {shown(raw[key])}") from None


def check_latency(raw: Any, where: str, ids: set[int], dt: float) -> LatencyModel:
    at = _At(where, dt, ids)
    at.keys(raw, LATENCY_KEYS, "latency")
    seed = raw.get("seed", 0)
    try:
        seed = integer(seed)
    except Bad as bad:
        raise ScenarioError(f"{where}: latency.seed: {bad}, got {shown(seed)}") from None
    channels, bursts = {}, {}
    for ch in CHANNELS:
        name = f"latency.{ch}"
        t = at.keys(raw.get(ch, {}), CHANNEL_KEYS, name)
        channels[ch] = _link(at, t, name, LinkModel())
        if "bursts" in t:
            bursts[ch] = _bursts(at, t["bursts"], f"{name}.bursts", None)
    links, ends, link_bursts = _links(at, raw.get("links", []), channels, bursts)
    return LatencyModel(seed=seed, links=links, ends=ends, link_bursts=link_bursts,
                        bursts=bursts, stalls=_stalls(at, raw), **channels)


def _link(at: _At, t: dict, name: str, base: LinkModel) -> LinkModel:
    """A link's values; keys left out take ``base``'s."""
    vals = {k: at.value(t, k, Field(f.check, getattr(base, k)), name) for k, f in
            LINK_KEYS.items()}
    if "delays" not in t:
        if any(k in t for k in ("delay", "jitter")) or base.delays is None:
            return LinkModel(**vals)
        return LinkModel(loss=vals["loss"], delays=base.delays)
    if t.get("delay", 0.0) != 0.0 or t.get("jitter", 0.0) != 0.0:
        raise at.fail(f"{name}.delays", "a table of delays replaces delay and jitter: leave "
                      "them out (or 0)")
    table = _table(at, t["delays"], f"{name}.delays", positive=False)
    return LinkModel(loss=vals["loss"], delays=table)


def _mean(at: _At, t: dict, key: str, name: str) -> float:
    if key not in t:
        raise at.fail(f"{name}.{key}", "missing key (the mean time in the state [s])")
    x = t[key]
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) \
            or x < at.dt:
        raise at.fail(f"{name}.{key}", f"must be a number of seconds >= dt = {at.dt:g} (a state "
                      f"is left at a step with probability dt / mean), got {shown(x)}")
    return float(x)


def _bursts(at: _At, raw: Any, name: str, channel: Bursts | None) -> Bursts:
    """A channel's bursts (``channel`` None) or one link's (``channel``: its channel's)."""
    t = at.keys(raw, BURST_KEYS, name)
    scope = t.get("scope", channel.scope if channel else "link")
    if scope not in SCOPES:
        raise at.fail(f"{name}.scope", f"must be one of {', '.join(SCOPES)}, got {shown(scope)}")
    if channel is not None and scope != channel.scope:
        raise at.fail(f"{name}.scope", "a link's bursts have its channel's scope")
    fixed = channel is not None and scope == "channel"  # one chain: only the values may differ
    if "states" in t:
        if any(k in t for k in BURST_KEYS if k not in ("scope", "states")):
            raise at.fail(name, "give either states = [...] or the two-state keys (mean_good, "
                          "mean_bad, delay, jitter, loss, delays), not both")
        return Bursts(_states(at, t["states"], f"{name}.states", channel, fixed), scope)
    if channel is not None and len(channel.states) != 2:
        raise at.fail(name, f"its channel's bursts have {len(channel.states)} states: give "
                      "states = [...] with as many")
    base = channel.states[1].link if channel else LinkModel()
    bad = _link(at, t, name, base or LinkModel())
    if fixed:
        means = channel.states[0].mean, channel.states[1].mean
        for s, key in enumerate(("mean_good", "mean_bad")):
            if key in t and _mean(at, t, key, name) != means[s]:
                raise at.fail(f"{name}.{key}", "with scope = \"channel\" the chain is the "
                              "channel's: only the bad state's values may differ per link")
    else:
        means = tuple(channel.states[s].mean if channel and key not in t else
                      _mean(at, t, key, name) for s, key in enumerate(("mean_good", "mean_bad")))
    return Bursts.gilbert_elliott(means[0], means[1], bad, scope)


def _states(at: _At, raw: Any, name: str, channel: Bursts | None,
            fixed: bool) -> tuple[BurstState, ...]:
    if not isinstance(raw, list) or not 2 <= len(raw) <= 16:
        raise at.fail(name, f"must be an array of 2 to 16 state tables, got {shown(raw)}")
    if channel is not None and len(raw) != len(channel.states):
        raise at.fail(name, f"must have its channel's {len(channel.states)} states")
    out = []
    for s, item in enumerate(raw):
        where = f"{name}[{s}]"
        t = at.keys(item, STATE_KEYS, where)
        base = channel.states[s] if channel else None
        mean = base.mean if base and "mean" not in t else _mean(at, t, "mean", where)
        nxt = base.next if base and "next" not in t else _next(at, t, s, len(raw), where)
        if fixed and (mean, nxt) != (base.mean, base.next):
            raise at.fail(where, "with scope = \"channel\" the chain is the channel's: only "
                          "the state's values may differ per link (leave mean and next out)")
        values = any(k in t for k in (*LINK_KEYS, "delays"))
        link = _link(at, t, where, (base.link if base else None) or LinkModel()) if values \
            else (base.link if base else None)
        out.append(BurstState(mean, link, nxt))
    return tuple(out)


def _next(at: _At, t: dict, s: int, k: int, where: str) -> Table:
    raw = t.get("next")
    if raw is None:
        if k != 2:
            raise at.fail(f"{where}.next", f"missing key: the weights of the {k} states it can "
                          "go to when it leaves (its own weight 0)")
        return Table((float(1 - s),), (1.0,))
    if not isinstance(raw, list) or len(raw) != k or not all(
            isinstance(w, int | float) and not isinstance(w, bool) and math.isfinite(w)
            and w >= 0 for w in raw) or raw[s] != 0 or sum(raw) <= 0:
        raise at.fail(f"{where}.next", f"must be {k} weights >= 0, one per state, its own "
                      f"({s}) 0 and some other > 0, got {shown(raw)}")
    pairs = [(float(j), float(w)) for j, w in enumerate(raw) if w > 0]
    return Table(tuple(p[0] for p in pairs), tuple(p[1] for p in pairs))


def _table(at: _At, raw: Any, name: str, positive: bool) -> Table:
    """``{values = [...], weights = [...]}`` [s]."""
    t = at.keys(raw, TABLE_KEYS, name)
    values, weights = t.get("values"), t.get("weights")
    ok = isinstance(values, list) and isinstance(weights, list) and \
        0 < len(values) == len(weights) <= TABLE_MAX
    if not ok:
        raise at.fail(name, f"must be {{values = [...], weights = [...]}}: two arrays of the "
                      f"same length, 1 to {TABLE_MAX} entries")
    for key, arr, low in (("values", values, 0.0), ("weights", weights, 0.0)):
        for x in arr:
            if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) \
                    or x < low or (key == "values" and positive and x <= 0):
                what = "> 0" if key == "values" and positive else ">= 0"
                raise at.fail(f"{name}.{key}", f"every entry must be a number {what}, got "
                              f"{shown(x)}")
    if sum(weights) <= 0:
        raise at.fail(f"{name}.weights", "some weight must be > 0")
    return Table(tuple(float(v) for v in values), tuple(float(w) for w in weights))


def _length(at: _At, raw: Any, name: str) -> Table:
    """A stall length distribution [s], as a table over whole steps."""
    if isinstance(raw, int | float) and not isinstance(raw, bool):
        if not math.isfinite(raw) or raw <= 0:
            raise at.fail(name, f"a fixed length must be a number of seconds > 0, got "
                          f"{shown(raw)}")
        return Table((float(raw),), (1.0,), form=float(raw))
    if not isinstance(raw, dict):
        raise at.fail(name, "must be a length [s], {values = [...], weights = [...]}, "
                      "{exponential = MEAN, max = M} or {pareto = ALPHA, min = M0, max = M}, "
                      f"got {shown(raw)}")
    if "values" in raw or "weights" in raw:
        return _table(at, raw, name, positive=True)
    kind = "exponential" if "exponential" in raw else "pareto" if "pareto" in raw else None
    keys = EXPONENTIAL_KEYS if kind == "exponential" else PARETO_KEYS
    t = at.keys(raw, keys, name)
    if kind is None or any(k not in t for k in keys):
        raise at.fail(name, "a length law needs {exponential = MEAN, max = M} or "
                      "{pareto = ALPHA, min = M0, max = M}")
    vals = {}
    for k in keys:
        x = t[k]
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) \
                or x <= 0:
            raise at.fail(f"{name}.{k}", f"must be a number > 0, got {shown(x)}")
        vals[k] = float(x)
    low = vals.get("min", at.dt)
    if vals["max"] < low:
        raise at.fail(f"{name}.max", f"must be at least min = {low:g}")
    if to_steps(vals["max"], at.dt) > TABLE_MAX:
        raise at.fail(f"{name}.max", f"at most {TABLE_MAX} steps ({TABLE_MAX * at.dt:g} s)")
    return _discretised(kind, vals, at.dt, dict(t))


def _discretised(kind: str, v: dict[str, float], dt: float, form: dict) -> Table:
    """The law's probability of each whole number of steps between its bounds."""
    if kind == "exponential":
        def cdf(x: float) -> float:
            return -math.expm1(-x / v["exponential"])
        low = 0.0
    else:
        def cdf(x: float) -> float:
            return 1.0 - (v["min"] / max(x, v["min"])) ** v["pareto"]
        low = v["min"]
    first, last = max(1, to_steps(low, dt)), max(1, to_steps(v["max"], dt))
    values, weights = [], []
    for n in range(first, last + 1):
        w = cdf(min(n * dt, v["max"])) - cdf(max((n - 1) * dt, low))
        if w > 0:
            values.append(n * dt)
            weights.append(w)
    if not values:
        values, weights = [last * dt], [1.0]
    return Table(tuple(values), tuple(weights), form=form)


def _stall(at: _At, t: dict, name: str, extra: tuple[str, ...] = ()) -> StallModel:
    at.keys(t, (*STALL_KEYS, *extra), name)
    rate = t.get("rate", 0.0)
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not math.isfinite(rate) \
            or rate < 0 or rate * at.dt > 1:
        raise at.fail(f"{name}.rate", f"must be a number of stalls per second in [0, 1/dt = "
                      f"{1 / at.dt:g}], got {shown(rate)}")
    if rate > 0 and "length" not in t:
        raise at.fail(f"{name}.length", "missing key: how long a stall lasts [s]")
    lengths = _length(at, t["length"], f"{name}.length") if "length" in t else Table()
    return StallModel(float(rate), lengths)


def _stalls(at: _At, raw: dict) -> Stalls:
    t = raw.get("stalls", {})
    if not isinstance(t, dict):
        raise at.fail("latency.stalls", "must be a table")
    agents = _stall(at, {k: v for k, v in t.items() if k not in STALLS_KEYS[2:]},
                    "latency.stalls")
    world = _stall(at, t["world"], "latency.stalls.world") if "world" in t else None
    by_agent = {}
    items = t.get("agent", [])
    if not isinstance(items, list):
        raise at.fail("latency.stalls.agent", "must be an array of [[latency.stalls.agent]] "
                      "tables (id, rate, length)")
    for k, item in enumerate(items):
        name = f"latency.stalls.agent[{k}]"
        if not isinstance(item, dict) or item.get("id") not in at.ids:
            raise at.fail(f"{name}.id", "must be the id of one of the scenario's agents, got "
                          f"{shown(item.get('id') if isinstance(item, dict) else item)}")
        by_agent[item["id"]] = _stall(at, {k2: v for k2, v in item.items() if k2 != "id"},
                                      name)
    shared = SharedStalls()
    if "shared_stalls" in raw:
        s = raw["shared_stalls"]
        base = _stall(at, s if not isinstance(s, dict) else
                      {k: v for k, v in s.items() if k not in ("share", "world")},
                      "latency.shared_stalls")
        share = s.get("share", 1.0)
        if isinstance(share, bool) or not isinstance(share, int | float) or \
                not 0 <= share <= 1:
            raise at.fail("latency.shared_stalls.share", "must be a probability in [0, 1] "
                          f"(that an event stalls a given process), got {shown(share)}")
        hits_world = s.get("world", True)
        if not isinstance(hits_world, bool):
            raise at.fail("latency.shared_stalls.world", f"must be true or false, got "
                          f"{shown(hits_world)}")
        shared = SharedStalls(base.rate, base.lengths, float(share), hits_world)
    return Stalls(agents=agents, world=world, by_agent=by_agent, shared=shared)


def _links(at: _At, raw: Any, channels: dict[str, LinkModel], bursts: dict[str, Bursts]
           ) -> tuple[dict, dict, dict]:
    if not isinstance(raw, list):
        raise at.fail("latency.links", "must be an array of [[latency.links]] tables")
    links, ends, link_bursts = {}, {}, {}
    for k, item in enumerate(raw):
        name = f"latency.links[{k}]"
        t = at.keys(item, (*LINK_END_KEYS, *CHANNEL_KEYS), name)
        ch = t.get("channel", "peer")
        if ch not in CHANNELS:
            raise at.fail(f"{name}.channel", f"must be one of {', '.join(CHANNELS)}, got "
                          f"{shown(ch)}")
        need = {"peer": ("from", "to"), "sense": ("to",), "actuate": ("from",)}[ch]
        for end in ("from", "to"):
            if end in need and end not in t:
                raise at.fail(f"{name}.{end}", f"missing key: the agent at that end of the "
                              f"{ch} link")
            if end not in need and end in t:
                raise at.fail(f"{name}.{end}", f"a {ch} link's other end is the world: leave "
                              f"'{end}' out")
            if end in t and (isinstance(t[end], bool) or t[end] not in at.ids):
                raise at.fail(f"{name}.{end}", f"no agent has id {shown(t[end])}; ids are "
                              + ", ".join(str(i) for i in sorted(at.ids)))
        src, dst = t.get("from", WORLD), t.get("to", WORLD)
        m = _link(at, t, name, channels[ch])
        if ch == "peer":
            links[(src, dst)] = m
        else:
            ends[(ch, dst if ch == "sense" else src)] = m
        if "bursts" in t:
            if ch not in bursts:
                raise at.fail(f"{name}.bursts", f"latency.{ch} has no bursts for a link to "
                              "differ from")
            link_bursts[(ch, src, dst)] = _bursts(at, t["bursts"], f"{name}.bursts",
                                                  bursts[ch])
    return links, ends, link_bursts
