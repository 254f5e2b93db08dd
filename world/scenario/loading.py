"""Load and validate a scenario (a TOML file) into frozen dataclasses.

This module is the only place that reads scenario files or ``--set`` overrides. Every error
is a ``ScenarioError`` whose message is one line naming the file (or the option), the key and
what would be valid. Assumptions of the paper that a scenario breaks are not errors: they
become ``Scenario.warnings`` and the run goes on.
"""

from __future__ import annotations

import copy
import math
import tomllib
import unicodedata
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import Any

import numpy as np

from agent import bounds
from agent.errors import FormationError
from agent.latency import CHANNELS, LatencyModel, LinkModel
from agent.params import METHODS, SWITCHES, ControlParams
from agent.saturation import KINDS
from agent.sensing import MODES, Sensing
from agent.spec import AgentStart, Edge, RunSpec

Vec = tuple[float, float]


class ScenarioError(FormationError, ValueError):
    """A scenario or an override that cannot be run; str() is the one-line message."""


# --------------------------------------------------------------------------------------------
# The schema: section -> key -> Field. A key not listed here is unknown.

REQUIRED = object()


@dataclass(frozen=True)
class Field:
    check: Callable[[Any], Any]  # returns the normalised value or raises _Bad
    default: Any = REQUIRED
    doc: str = ""


class _Bad(Exception):
    """Raised by a check with what would be valid."""


def _number(cond: Callable[[float], bool] = lambda x: True, what: str = "a number"):
    def check(x: Any) -> float:
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise _Bad(f"must be {what}")
        if not cond(float(x)):
            raise _Bad(f"must be {what}")
        return float(x)

    return check


def _positive(x: Any) -> float:
    return _number(lambda v: v > 0, "a number > 0")(x)


def _non_negative(x: Any) -> float:
    return _number(lambda v: v >= 0, "a number >= 0")(x)


def _probability(x: Any) -> float:
    return _number(lambda v: 0 <= v < 1, "a probability in [0, 1)")(x)


def _integer(x: Any) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise _Bad("must be an integer")
    return x


AGENT_ID_LIMIT = 2**32  # the wire carries agent ids as u32 (docs/protocol.md)


def _agent_id(x: Any) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < AGENT_ID_LIMIT:
        raise _Bad("must be an integer in [0, 2^32)")
    return x


def _boolean(x: Any) -> bool:
    if not isinstance(x, bool):
        raise _Bad("must be true or false")
    return x


# Unicode's control characters, surrogates and line and paragraph separators: what breaks a
# line (str.splitlines breaks at \x1c-\x1e, \x85, \u2028 and \u2029 too) or a terminal.
CONTROL = ("Cc", "Cs", "Zl", "Zp")


def _text(limit: int, what: str, newlines: bool):
    """A string of at most ``limit`` characters with no control character (a NUL, an escape:
    what a terminal, a log or a file name would choke on); newlines and tabs only when
    ``newlines``."""
    allowed = "\n\t" if newlines else ""

    def check(x: Any) -> str:
        if not isinstance(x, str):
            raise _Bad(f"must be a string ({what})")
        if len(x) > limit:
            raise _Bad(f"must be {what} of at most {limit} characters (it has {len(x)})")
        for k, ch in enumerate(x):
            if unicodedata.category(ch) in CONTROL and ch not in allowed:
                raise _Bad(f"must be {what} without control characters (U+{ord(ch):04X} at "
                           f"character {k})")
        return x

    return check


def _choice(options: Iterable[str]):
    opts = tuple(options)

    def check(x: Any) -> str:
        if x not in opts:
            raise _Bad("must be one of " + ", ".join(f'"{o}"' for o in opts))
        return x

    return check


def _vec2(x: Any) -> Vec:
    if (
        not isinstance(x, list)
        or len(x) != 2
        or any(isinstance(e, bool) or not isinstance(e, int | float) for e in x)
        or not all(math.isfinite(e) for e in x)
    ):
        raise _Bad("must be a list of two numbers, e.g. [1.0, 0.0]")
    return (float(x[0]), float(x[1]))


def _epsilon(x: Any) -> float | str:
    if x == "auto":
        return "auto"
    try:
        return _positive(x)
    except _Bad:
        raise _Bad('must be a number > 0 or "auto"') from None


def _fraction(x: Any) -> float:
    return _number(lambda v: 0 < v < 1, "a number in (0, 1)")(x)


NAME_MAX = 200  # characters; the run id is derived from it (agent/protocol/keys.py)
DESCRIPTION_MAX = 10_000
MAX_STEPS = 2**53  # duration / dt: beyond it step numbers are no longer exact as floats

_LAW = ControlParams()  # the control law's defaults, written once in agent/params.py
_SENSOR = Sensing()  # the sensor's, in agent/sensing.py

SECTIONS: dict[str, dict[str, Field]] = {
    "scenario": {
        "name": Field(_text(NAME_MAX, "a short name", newlines=False), None,
                      "a short name; defaults to the file's stem"),
        "description": Field(_text(DESCRIPTION_MAX, "a description", newlines=True), ""),
        "method": Field(_choice(METHODS), _LAW.method, "collision avoidance: rvf, rpa or none"),
        "dt": Field(_positive, 0.01, "control period [s]"),
        "duration": Field(_positive, REQUIRED, "simulated time [s]"),
        "seed": Field(_integer, 0),
        "agent_radius": Field(_positive, 0.2, "body radius [m], for pictures"),
    },
    "controller": {
        "D": Field(_positive, REQUIRED, "sensing distance [m]"),
        "d": Field(_positive, REQUIRED, "safety distance [m]"),
        "M1": Field(_positive, REQUIRED, "bound of sigma_1"),
        "M2": Field(_positive, REQUIRED, "bound of sigma_2"),
        "eta": Field(_positive, _LAW.eta, "[1/s], eq. (10)"),
        "epsilon": Field(_epsilon, REQUIRED, 'RVF gain, a number or "auto"'),
        "epsilon_margin": Field(
            _number(lambda v: v >= 1, "a number >= 1"), 1.05,
            'epsilon = margin x Theorem 2 bound when epsilon = "auto"'),
        "alpha": Field(_non_negative, _LAW.alpha, "M1bar = M1 + alpha"),
        "a_max": Field(_positive, _LAW.a_max, "norm bound of u [m/s^2]"),
        "a_max_enabled": Field(_boolean, _LAW.a_max_enabled),
        "rpa_gain": Field(_positive, _LAW.rpa_gain, "k of the repulsive potential"),
        "saturation": Field(_choice(KINDS), _LAW.saturation),
        "saturation_linear_fraction": Field(_fraction, _LAW.saturation_linear_fraction,
                                            "L / M of the smooth saturation"),
        "switch": Field(_choice(SWITCHES), _LAW.switch,
                        "RVF on/off: step (eq. 13) or smooth over a band inside D"),
        "switch_band": Field(_positive, _LAW.switch_band,
                             "[m] width of the smooth switch, below D"),
    },
    "metrics": {
        "convergence_tol": Field(_positive, 0.01, "max |ztilde| component for convergence [m]"),
    },
    "sensing": {
        "mode": Field(_choice(MODES), _SENSOR.mode,
                      "sensor: avoid what the world senses within range, beacons only along "
                      "the graph; beacons: avoid from every agent's beacon"),
        "range": Field(_positive, None, "[m] of the range sensor; defaults to controller.D"),
        "noise": Field(_non_negative, _SENSOR.noise,
                       "[m] half-width of the uniform measurement error per coordinate"),
    },
}

AGENT_KEYS: dict[str, Field] = {
    "id": Field(_agent_id),
    "position": Field(_vec2),
    "velocity": Field(_vec2, [0.0, 0.0]),
}

EDGE_KEYS: dict[str, Field] = {
    "from": Field(_agent_id, REQUIRED, "j: the agent listened to"),
    "to": Field(_agent_id, REQUIRED, "i: the agent that listens"),
    "c": Field(_vec2, REQUIRED, "c_ji: agent i wants z_i = z_j + c_ji"),
}

LINK_KEYS: dict[str, Field] = {
    "delay": Field(_non_negative, 0.0, "[s]"),
    "jitter": Field(_non_negative, 0.0, "[s], uniform extra delay"),
    "loss": Field(_probability, 0.0, "probability that a message is lost"),
}

PEER_LINK_KEYS: dict[str, Field] = {
    "from": Field(_agent_id, REQUIRED, "the agent that sends its beacon"),
    "to": Field(_agent_id, REQUIRED, "the agent that hears it"),
    # A link's missing keys take the value of [latency.peer].
    **{k: Field(f.check, None, f.doc) for k, f in LINK_KEYS.items()},
}

LATENCY_KEYS = ("seed", *CHANNELS, "links")

TOP_LEVEL = (*SECTIONS, "latency", "agents", "edges")


# --------------------------------------------------------------------------------------------
# The result.


@dataclass(frozen=True)
class Scenario(RunSpec):
    """A scenario file, validated: the run's spec (what every process of the run agrees on)
    plus what only the world and the tools need."""

    name: str
    path: str
    description: str
    seed: int
    agent_radius: float
    epsilon_setting: float | str  # as written: a number or "auto"
    epsilon_margin: float
    convergence_tol: float
    resolved: Mapping[str, Any] = field(repr=False)  # every key with its value, as TOML data
    warnings: tuple[str, ...] = ()


# --------------------------------------------------------------------------------------------
# Loading.


def load(path: str | Path, overrides: Iterable[str] = (), method: str | None = None, *,
         checked: Callable[[Scenario], None] | None = None) -> Scenario:
    """Read, override (``KEY=VALUE`` strings, as ``--set`` gives them) and validate a scenario.
    ``checked`` is called with it once it is valid, before the paper's assumptions are
    checked (seconds for thousands of agents): to refuse it, or to say that this takes a
    while."""
    data, where = read(path)
    return from_data(data, overrides, method, where=where, default_name=Path(path).stem,
                     checked=checked)


def read(path: str | Path) -> tuple[dict, str]:
    """A scenario file's TOML, and the name errors give it; a ScenarioError (one line) for a
    file that is missing, not text, or not TOML."""
    path = Path(path)
    where = _clip(str(path), 4096)  # a file name may hold a newline too
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark (Notepad's) is no key
    except FileNotFoundError:
        raise ScenarioError(f"{where}: no such file") from None
    except IsADirectoryError:
        raise ScenarioError(f"{where}: is a directory, not a scenario file (TOML)") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{where}: not a text file (TOML is UTF-8): byte {exc.start} "
                            "is not UTF-8") from None
    except OSError as exc:
        raise ScenarioError(f"{where}: cannot read: {exc.strerror or exc}") from None
    return _toml(text, where), where


def from_data(data: dict, overrides: Iterable[str] = (), method: str | None = None, *,
              where: str, default_name: str,
              checked: Callable[[Scenario], None] | None = None) -> Scenario:
    """The scenario of a file's TOML (``read``) with ``overrides`` and ``method``, validated;
    ``data`` itself is not changed (a sweep builds every point from one reading)."""
    try:
        data = apply_overrides(data, overrides, source=where)
        if method is not None:
            _table(data, "scenario", f"--method {method}", source=where)["method"] = method
        return from_dict(data, where=where, default_name=default_name, checked=checked)
    except RecursionError:  # arrays or tables inside each other thousands of times over
        raise ScenarioError(f"{where}: nested too deeply for a scenario (arrays or tables "
                            "inside each other hundreds of times; a scenario needs three "
                            "levels at most)") from None


def _toml(text: str, where: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: TOML syntax error: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{where}: TOML nested too deeply (arrays or tables inside each "
                            "other hundreds of times; a scenario needs three levels at "
                            "most)") from None


def _shown(value: Any, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters: an error line stays one short line."""
    try:
        text = repr(value)
    except RecursionError:
        text = f"a {type(value).__name__} nested too deeply to show"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _clip(text: str, limit: int = 60) -> str:
    """``text`` as it can be printed in one short line: control characters escaped, cut to
    ``limit`` characters."""
    shown = "".join(repr(ch)[1:-1] if unicodedata.category(ch) in CONTROL else ch
                    for ch in str(text)[:limit + 1])
    return shown if len(shown) <= limit else shown[:limit - 3] + "..."


def parse_override(text: str) -> tuple[list[str], Any]:
    """'controller.epsilon=10' -> (['controller', 'epsilon'], 10). Values are TOML values;
    a bare word that is not one (rpa, auto) is taken as a string."""
    where = f"--set {_clip(text)}"
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ScenarioError(f"{where}: expected KEY=VALUE, e.g. controller.epsilon=10")
    parts = [p.strip() for p in key.split(".")]
    if not all(parts):
        raise ScenarioError(f"{where}: the key '{_clip(key)}' has an empty part; keys are "
                            "dotted names such as controller.epsilon")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    except RecursionError:
        raise ScenarioError(f"{where}: the value is nested too deeply") from None
    return parts, value


def apply_overrides(data: dict, overrides: Iterable[str], source: str = "the file") -> dict:
    """Return a copy of ``data`` (read from ``source``) with every ``KEY=VALUE`` applied;
    unknown keys are errors."""
    data = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        _set_key(data, parts, value, f"--set {_clip(text)}", source)
    return data


def _table(data: dict, key: str, where: str, name: str | None = None, *,
           source: str = "the file") -> dict:
    """``data[key]``, a table (made if missing), or the error that the file's is not one."""
    table = data.setdefault(key, {})
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: {name or key} in {source} is {_shown(table, 30)}, not a "
                            f"table, so it has no keys to set")
    return table


def _set_key(data: dict, parts: list[str], value: Any, where: str, source: str) -> None:
    head = parts[0]
    key = _clip(".".join(parts))
    if head in SECTIONS:
        fields = SECTIONS[head]
        if len(parts) != 2 or parts[1] not in fields:
            raise ScenarioError(
                f"{where}: unknown key '{key}'; valid keys: "
                + ", ".join(f"{head}.{k}" for k in fields))
        _table(data, head, where, source=source)[parts[1]] = value
        return
    if head == "latency":
        if parts[1:] == ["seed"]:
            _table(data, "latency", where, source=source)["seed"] = value
            return
        if len(parts) == 3 and parts[1] in CHANNELS and parts[2] in LINK_KEYS:
            section = _table(data, "latency", where, source=source)
            _table(section, parts[1], where, f"latency.{parts[1]}", source=source)[parts[2]] = value
            return
        raise ScenarioError(
            f"{where}: unknown key '{key}'; valid keys: latency.seed and latency.CHANNEL.KEY "
            f"with CHANNEL one of {', '.join(CHANNELS)} and KEY one of {', '.join(LINK_KEYS)}")
    if head == "agents":
        if len(parts) != 3 or parts[2] not in AGENT_KEYS or parts[2] == "id":
            raise ScenarioError(
                f"{where}: unknown key '{key}'; agents are set as agents.ID.position or "
                "agents.ID.velocity, ID being an agent's id")
        agents = data.get("agents", [])
        if not isinstance(agents, list):
            raise ScenarioError(f"{where}: agents in {source} is {_shown(agents, 30)}, not an "
                                "array of [[agents]] tables, so it has no agent to set")
        tables = [a for a in agents if isinstance(a, dict)]
        for agent in tables:
            if str(agent.get("id")) == parts[1]:
                agent[parts[2]] = value
                return
        ids = ", ".join(_shown(a.get("id"), 20) for a in tables[:20]) or "none"
        raise ScenarioError(f"{where}: no agent with id {key.split('.')[1]}; ids are {ids}")
    raise ScenarioError(
        f"{where}: unknown key '{key}'; keys start with one of: " + ", ".join(TOP_LEVEL))


def _check_table(table: Any, fields: Mapping[str, Field], where: str, name: str) -> dict:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: {name}: must be a table")
    for key in table:
        if key not in fields:
            raise ScenarioError(
                f"{where}: {name}.{_clip(key)}: unknown key; valid keys in {name}: "
                + ", ".join(fields))
    out = {}
    for key, f in fields.items():
        if key not in table:
            if f.default is REQUIRED:
                hint = f" ({f.doc})" if f.doc else ""
                raise ScenarioError(f"{where}: {name}.{key}: missing key{hint}")
            out[key] = f.default
            continue
        try:
            out[key] = f.check(table[key])
        except _Bad as bad:
            raise ScenarioError(
                f"{where}: {name}.{key}: {bad}, got {_shown(table[key])}") from None
    return out


def from_dict(data: Mapping[str, Any], *, where: str = "<scenario>",
              default_name: str = "scenario",
              checked: Callable[[Scenario], None] | None = None) -> Scenario:
    """Validate TOML data into a Scenario (``checked`` as in ``load``)."""
    for key in data:
        if key not in TOP_LEVEL:
            raise ScenarioError(
                f"{where}: {_clip(key)}: unknown key; valid top-level tables: "
                + ", ".join(TOP_LEVEL))
    sec = {name: _check_table(data.get(name, {}), fields, where, name)
           for name, fields in SECTIONS.items()}
    s, c = sec["scenario"], sec["controller"]
    _check_consistency(s, c, where)
    agents = _check_agents(data.get("agents"), where)
    ids = {a.id for a in agents}
    edges = _check_edges(data.get("edges", []), where, ids)
    latency = _check_latency(data.get("latency", {}), where, ids)
    sensing = _sensing(sec["sensing"], c)
    name = s["name"] or default_name
    resolved = {
        "scenario": {**s, "name": name},
        "controller": dict(c),
        "metrics": dict(sec["metrics"]),
        "sensing": {"mode": sensing.mode, "range": sensing.range, "noise": sensing.noise},
        "agents": [{"id": a.id, "position": list(a.position), "velocity": list(a.velocity)}
                   for a in agents],
        "edges": [{"from": e.src, "to": e.dst, "c": list(e.c)} for e in edges],
        "latency": latency.to_dict(),
    }
    scenario = Scenario(
        dt=s["dt"], duration=s["duration"], control=_control_params(s, c, where),
        agents=agents, edges=edges, latency=latency, sensing=sensing,
        name=name, path=where, description=s["description"], seed=s["seed"],
        agent_radius=s["agent_radius"], epsilon_setting=c["epsilon"],
        epsilon_margin=c["epsilon_margin"], convergence_tol=sec["metrics"]["convergence_tol"],
        resolved=resolved)
    if checked is not None:
        checked(scenario)
    return _with_warnings(scenario)


def _check_consistency(s: dict, c: dict, where: str) -> None:
    """What each key allows alone is checked; these are the rules between keys."""
    if c["d"] >= c["D"]:
        raise ScenarioError(
            f"{where}: controller.d: the safety distance d = {c['d']} must be below the "
            f"sensing distance D = {c['D']}")
    if c["switch_band"] >= c["D"] - c["d"]:
        raise ScenarioError(
            f"{where}: controller.switch_band: the band {c['switch_band']:g} m must end before "
            f"the safety distance: below D - d = {c['D'] - c['d']:g} m")
    if 2 * c["M1"] >= c["M2"]:
        raise ScenarioError(
            f"{where}: controller.M2: eq. (10) needs 2 M1 < M2, got M1 = {c['M1']}, "
            f"M2 = {c['M2']}; use M2 > {2 * c['M1']:g}")
    if s["dt"] > s["duration"]:
        raise ScenarioError(
            f"{where}: scenario.dt: dt = {s['dt']} must not exceed duration = {s['duration']}")
    steps = s["duration"] / s["dt"]  # inf when it overflows
    if not steps <= MAX_STEPS:
        raise ScenarioError(
            f"{where}: scenario.dt: duration / dt = {s['duration']:g} / {s['dt']:g} = "
            f"{steps:.3g} steps; at most 2^53 = {MAX_STEPS:.3g} (a larger dt or a shorter "
            "duration)")


def _check_agents(agents_raw: Any, where: str) -> tuple[AgentStart, ...]:
    if agents_raw is None:
        raise ScenarioError(f"{where}: agents: missing; add [[agents]] tables with id and "
                            "position")
    if not isinstance(agents_raw, list) or not agents_raw:
        raise ScenarioError(f"{where}: agents: must be a non-empty array of [[agents]] tables")
    agents = []
    seen: set[int] = set()
    for k, raw in enumerate(agents_raw):
        a = _check_table(raw, AGENT_KEYS, where, f"agents[{k}]")
        if a["id"] in seen:
            raise ScenarioError(
                f"{where}: agents[{k}].id: agent id {a['id']} is used twice; ids must be unique")
        seen.add(a["id"])
        agents.append(AgentStart(a["id"], a["position"], _vec2(list(a["velocity"]))))
    return tuple(sorted(agents, key=lambda a: a.id))


def _check_edges(edges_raw: Any, where: str, ids: set[int]) -> tuple[Edge, ...]:
    if not isinstance(edges_raw, list):
        raise ScenarioError(f"{where}: edges: must be an array of [[edges]] tables")
    edges = []
    pairs: set[tuple[int, int]] = set()
    for k, raw in enumerate(edges_raw):
        e = _check_table(raw, EDGE_KEYS, where, f"edges[{k}]")
        for end in ("from", "to"):
            if e[end] not in ids:
                raise ScenarioError(
                    f"{where}: edges[{k}].{end}: no agent has id {e[end]}; ids are "
                    + ", ".join(str(i) for i in sorted(ids)))
        if e["from"] == e["to"]:
            raise ScenarioError(f"{where}: edges[{k}]: an edge joins two different agents, "
                                f"got from = to = {e['from']}")
        if (e["from"], e["to"]) in pairs:
            raise ScenarioError(f"{where}: edges[{k}]: edge from {e['from']} to {e['to']} is "
                                "given twice")
        pairs.add((e["from"], e["to"]))
        edges.append(Edge(e["from"], e["to"], e["c"]))
    return tuple(edges)


def _sensing(t: dict, c: dict) -> Sensing:
    return Sensing(t["mode"], c["D"] if t["range"] is None else t["range"], t["noise"])


def _control_params(s: dict, c: dict, where: str) -> ControlParams:
    """The control law's parameters, with "auto" epsilon resolved to margin x Theorem 2."""
    if c["epsilon"] == "auto":
        bound = bounds.theorem2(c["D"], c["d"], c["M1"], c["M2"], c["alpha"])
        epsilon = c["epsilon_margin"] * bound
        if not math.isfinite(epsilon):
            raise ScenarioError(
                f"{where}: controller.epsilon: \"auto\" gives epsilon_margin x Theorem 2's "
                f"bound = {c['epsilon_margin']:g} x {bound:g}, not a finite number; give "
                "epsilon as a number, or smaller D, M1, M2, alpha or epsilon_margin")
    else:
        epsilon = c["epsilon"]
    law = {f.name: c[f.name] for f in dataclass_fields(ControlParams)
           if f.name not in ("method", "epsilon")}
    return ControlParams(method=s["method"], epsilon=epsilon, **law)


def _check_latency(raw: Any, where: str, ids: set[int]) -> LatencyModel:
    if not isinstance(raw, dict):
        raise ScenarioError(f"{where}: latency: must be a table")
    for key in raw:
        if key not in LATENCY_KEYS:
            raise ScenarioError(f"{where}: latency.{_clip(key)}: unknown key; valid keys in "
                                "latency: " + ", ".join(LATENCY_KEYS))
    seed = raw.get("seed", 0)
    try:
        seed = _integer(seed)
    except _Bad as bad:
        raise ScenarioError(f"{where}: latency.seed: {bad}, got {_shown(seed)}") from None
    channels = {ch: LinkModel(**_check_table(raw.get(ch, {}), LINK_KEYS, where, f"latency.{ch}"))
                for ch in CHANNELS}
    links_raw = raw.get("links", [])
    if not isinstance(links_raw, list):
        raise ScenarioError(f"{where}: latency.links: must be an array of [[latency.links]] "
                            "tables")
    links: dict[tuple[int, int], LinkModel] = {}
    for k, item in enumerate(links_raw):
        name = f"latency.links[{k}]"
        lk = _check_table(item, PEER_LINK_KEYS, where, name)
        for end in ("from", "to"):
            if lk[end] not in ids:
                raise ScenarioError(f"{where}: {name}.{end}: no agent has id {lk[end]}; ids are "
                                    + ", ".join(str(i) for i in sorted(ids)))
        base = channels["peer"]
        links[(lk["from"], lk["to"])] = LinkModel(
            delay=base.delay if lk["delay"] is None else lk["delay"],
            jitter=base.jitter if lk["jitter"] is None else lk["jitter"],
            loss=base.loss if lk["loss"] is None else lk["loss"])
    return LatencyModel(seed=seed, links=links, **channels)


# --------------------------------------------------------------------------------------------
# The paper's assumptions, checked as warnings.


def laplacian(scenario: Scenario) -> np.ndarray:
    """L = Delta - A_d (Definition 2), rows and columns in the order of ``scenario.ids``."""
    index = {a: k for k, a in enumerate(scenario.ids)}
    lap = np.zeros((scenario.n, scenario.n))
    for e in scenario.edges:
        i, j = index[e.dst], index[e.src]
        lap[i, j] -= 1.0
        lap[i, i] += 1.0
    return lap


def formation_offsets(scenario: Scenario) -> np.ndarray:
    """The vector c of eq. (7), shape (n, 2): row i is sum_{j in N_i} c_ji."""
    index = {a: k for k, a in enumerate(scenario.ids)}
    c = np.zeros((scenario.n, 2))
    for e in scenario.edges:
        c[index[e.dst]] += e.c
    return c


LSTSQ_MAX = 400  # agents; above, lstsq's SVD takes seconds to minutes (54 s for 2000)


def target_shape(scenario: Scenario) -> tuple[np.ndarray, float]:
    """A formation that satisfies every c_ji (least squares), centred on its mean, and the
    residual max |L z - c|: above zero when no formation satisfies the labels."""
    lap, c = laplacian(scenario), formation_offsets(scenario)
    if scenario.n > LSTSQ_MAX and has_spanning_tree(scenario):
        z = _centred_least_squares(lap, c)
    else:
        z, *_ = np.linalg.lstsq(lap, c, rcond=None)
    residual = float(np.max(np.abs(lap @ z - c))) if scenario.n else 0.0
    return z - z.mean(axis=0), residual


def _centred_least_squares(lap: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The least-squares z of L z = c with sum(z) = 0, by the normal equations (an LU
    factorisation: 3.5 s for 2000 agents where lstsq took 54 s) and two rounds of iterative
    refinement. When the graph has a spanning tree L's null space is span(1), so
    L^T L + 1 1^T is positive definite and its solution is the centred least-squares one."""
    a = lap.T @ lap + 1.0
    z = np.linalg.solve(a, lap.T @ c)
    for _ in range(2):
        z += np.linalg.solve(a, lap.T @ (c - lap @ z))
    return z


def has_spanning_tree(scenario: Scenario) -> bool:
    """Assumption 1: some agent reaches every other one along the edges j -> i. Only the
    agent a depth-first search finishes last can (every other one is reached from it or
    reaches nothing it does not), so one search and one check: O(n + |E|)."""
    out: dict[int, list[int]] = {a: [] for a in scenario.ids}
    for e in scenario.edges:
        out[e.src].append(e.dst)
    seen: set[int] = set()
    last = None
    for root in scenario.ids:
        if root in seen:
            continue
        seen.add(root)
        stack = [(root, iter(out[root]))]
        while stack:  # iterative DFS: a root is finished when its stack empties
            node, rest = stack[-1]
            nxt = next((x for x in rest if x not in seen), None)
            if nxt is None:
                stack.pop()
            else:
                seen.add(nxt)
                stack.append((nxt, iter(out[nxt])))
        last = root
    if last is None:
        return False
    reached, stack = {last}, [last]
    while stack:
        for nxt in out[stack.pop()]:
            if nxt not in reached:
                reached.add(nxt)
                stack.append(nxt)
    return len(reached) == scenario.n


def _close_pairs(s: Scenario, dist: float) -> list[tuple[int, int, float]]:
    """(i, j, |z_i - z_j|) of the agents that start within ``dist`` of each other, in the
    order of ``s.agents``: numpy finds the candidates a row at a time (quick for thousands),
    math.dist decides, as it always did."""
    pos = np.array([a.position for a in s.agents], dtype=float).reshape(-1, 2)
    out = []
    with np.errstate(over="ignore", invalid="ignore"):  # far-off agents: inf is "not close"
        for k in range(len(pos) - 1):
            d = np.hypot(*(pos[k + 1:] - pos[k]).T)
            for m in np.flatnonzero(d <= dist * (1 + 1e-9)):
                a, b = s.agents[k], s.agents[k + 1 + int(m)]
                if (exact := math.dist(a.position, b.position)) <= dist:
                    out.append((a.id, b.id, exact))
    return out


def _with_warnings(s: Scenario) -> Scenario:
    p = s.control
    w = []
    if s.n > 1 and not has_spanning_tree(s):
        w.append("Assumption 1: the formation graph has no spanning tree; the formation "
                 "cannot converge")
    _, residual = target_shape(s)
    if residual > 1e-9:
        w.append(f"formation vectors: no formation satisfies every c_ji (residual "
                 f"{residual:.3g} m); the agents settle on a compromise")
    for e in s.edges:
        norm = math.hypot(*e.c)
        if norm <= p.D:
            w.append(f"Assumption 2: |c_{e.src},{e.dst}| = {norm:.3g} is not above D = {p.D:g}")
    for i, j, dist in _close_pairs(s, p.D):
        w.append(f"Assumption 3: agents {i} and {j} start {dist:.3g} m apart, "
                 f"within D = {p.D:g}")
    sens = s.sensing
    if sens.mode == "sensor" and sens.range < p.D:
        w.append(f"sensing.range: the range sensor reaches {sens.range:g} m, less than "
                 f"D = {p.D:g}: the avoidance does not see agents between {sens.range:g} m "
                 "and D")
    if p.method == "rvf":
        t2 = bounds.theorem2(p.D, p.d, p.M1, p.M2, p.alpha)
        if p.epsilon <= t2:
            w.append(f"Theorem 2: epsilon = {p.epsilon:g} is not above its bound {t2:.4g} "
                     "(rho = 1); two agents meeting alone are not guaranteed to keep d")
    return replace(s, warnings=tuple(w))
