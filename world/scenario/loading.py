"""A scenario file (or its TOML data) into a ``Scenario``: read, overridden, every table
checked against its keys and the rules between keys, then the paper's assumptions as
warnings."""

from __future__ import annotations

import math
import os
import stat
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import Any

import numpy as np

from agent import bounds
from agent.params import ControlParams
from agent.sensing import Sensing
from agent.spec import Edge, RunSpec
from world.scenario import assumptions, team
from world.scenario.latency import check_latency
from world.scenario.overrides import apply_overrides, table
from world.scenario.schema import (
    AGENT_ID_LIMIT,
    AGENT_KEYS,
    EDGE_KEYS,
    MAX_STEPS,
    OWN_AGENT_KEYS,
    SECTIONS,
    TOP_LEVEL,
    ScenarioError,
    check_table,
    clip,
)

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
    radii: tuple[float, ...] = ()  # each agent's safety radius, in id order; (): all d / 2

    @property
    def radius(self) -> tuple[float, ...]:
        """Every agent's safety radius (id order): a pair keeps d_ab = r_a + r_b."""
        return self.radii or (0.5 * self.control.d,) * self.n

    def safety(self) -> np.ndarray:
        """(n, n): d_ab of every pair (the diagonal is 2 r_a, not a pair)."""
        r = np.array(self.radius, dtype=float)
        return r[:, None] + r[None, :]

    def pair_safety(self) -> np.ndarray:
        """(P,): d_ab of the pairs i < j in ``world.metrics.pairs`` order (the paper's d
        itself for a team without radii)."""
        i, j = np.triu_indices(self.n, k=1)
        if not self.radii:
            return np.full(len(i), self.control.d)
        r = np.array(self.radii, dtype=float)
        return r[i] + r[j]

    @property
    def heterogeneous(self) -> bool:
        """Some agent has a value of its own: of its law, its radius or its sensor."""
        return RunSpec.heterogeneous.fget(self) or bool(self.radii) or \
            bool(self.sensing.ranges)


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
    where = clip(str(path), 4096)  # a file name may hold a newline too
    try:
        text = _bounded(path, where).decode("utf-8-sig")  # a byte-order mark is no key
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{where}: not a text file (TOML is UTF-8): byte {exc.start} "
                            "is not UTF-8") from None
    return _toml(text, where), where


# The largest scenario file read: about 70 000 agents as `formation ring` writes them (some
# 230 bytes an agent with its two edges). Checked before it is read: /dev/zero is endless.
MAX_BYTES = 16 << 20


def _bounded(path: Path, where: str) -> bytes:
    """The bytes of a regular file of at most MAX_BYTES; a ScenarioError (one line) for
    anything else: a device, a FIFO (opened without blocking, so it cannot hang), a socket,
    a directory, a file too large."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise ScenarioError(f"{where}: no such file") from None
    except OSError as exc:
        raise ScenarioError(f"{where}: cannot read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ScenarioError(f"{where}: is a directory, not a scenario file (TOML)")
        if not stat.S_ISREG(st.st_mode):
            raise ScenarioError(f"{where}: not a regular file (a device, a FIFO or a socket); "
                                "a scenario is a TOML file")
        if st.st_size > MAX_BYTES:
            raise ScenarioError(f"{where}: {st.st_size} bytes; a scenario file is at most "
                                f"{MAX_BYTES} bytes")
        chunks, n = [], 0
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
            n += len(chunk)
            if n > MAX_BYTES:  # it grew while read
                raise ScenarioError(f"{where}: more than {MAX_BYTES} bytes; a scenario file is "
                                    f"at most {MAX_BYTES} bytes")
    except OSError as exc:
        raise ScenarioError(f"{where}: cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    return b"".join(chunks)


def from_data(data: dict, overrides: Iterable[str] = (), method: str | None = None, *,
              where: str, default_name: str,
              checked: Callable[[Scenario], None] | None = None) -> Scenario:
    """The scenario of a file's TOML (``read``) with ``overrides`` and ``method``, validated;
    ``data`` itself is not changed (a sweep builds every point from one reading)."""
    try:
        data = apply_overrides(data, overrides, source=where)
        if method is not None:
            table(data, "scenario", f"--method {method}", source=where)["method"] = method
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


def from_dict(data: Mapping[str, Any], *, where: str = "<scenario>",
              default_name: str = "scenario",
              checked: Callable[[Scenario], None] | None = None) -> Scenario:
    """Validate TOML data into a Scenario (``checked`` as in ``load``)."""
    for key in data:
        if key not in TOP_LEVEL:
            raise ScenarioError(
                f"{where}: {clip(key)}: unknown key; valid top-level tables: "
                + ", ".join(TOP_LEVEL))
    sec = {name: check_table(data.get(name, {}), fields, where, name)
           for name, fields in SECTIONS.items()}
    s, c = sec["scenario"], sec["controller"]
    _check_consistency(s, c, where)
    tables = _check_agents(data.get("agents"), where)
    control = _control_params(s, c, where)
    crew = team.resolve(tables, c, control, sec["sensing"]["range"] is not None, where)
    agents = crew.agents
    ids = {a.id for a in agents}
    edges = _check_edges(data.get("edges", []), where, ids)
    latency = check_latency(data.get("latency", {}), where, ids, s["dt"])
    sensing = replace(_sensing(sec["sensing"], c), ranges=crew.ranges)
    name = s["name"] or default_name
    resolved = {
        "scenario": {**s, "name": name},
        "controller": dict(c),
        "metrics": dict(sec["metrics"]),
        "sensing": {"mode": sensing.mode, "range": sensing.range, "noise": sensing.noise},
        "agents": [_resolved_agent(t) for t in sorted(tables, key=lambda t: t["id"])],
        "edges": [{"from": e.src, "to": e.dst, "c": list(e.c)} for e in edges],
        "latency": latency.to_dict(),
    }
    if crew.ranges:  # each agent's sensor reaches its own D: no range of the run's to write
        del resolved["sensing"]["range"]
    scenario = Scenario(
        dt=s["dt"], duration=s["duration"], control=control,
        agents=agents, edges=edges, latency=latency, sensing=sensing,
        name=name, path=where, description=s["description"], seed=s["seed"],
        agent_radius=s["agent_radius"], epsilon_setting=c["epsilon"],
        epsilon_margin=c["epsilon_margin"], convergence_tol=sec["metrics"]["convergence_tol"],
        resolved=resolved, radii=crew.radii)
    if checked is not None:
        checked(scenario)
    return _with_warnings(scenario)


def _with_warnings(s: Scenario) -> Scenario:
    return replace(s, warnings=assumptions.warnings_of(s))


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


def _check_agents(agents_raw: Any, where: str) -> list[dict]:
    """The [[agents]] tables, each checked (in file order)."""
    if agents_raw is None:
        raise ScenarioError(f"{where}: agents: missing; add [[agents]] tables with id and "
                            "position")
    if not isinstance(agents_raw, list) or not agents_raw:
        raise ScenarioError(f"{where}: agents: must be a non-empty array of [[agents]] tables")
    tables = []
    seen: set[int] = set()
    for k, raw in enumerate(agents_raw):
        ident = raw.get("id") if isinstance(raw, dict) else None
        # by its id, as --set agents.ID.key names it (issue 23); by its place without one
        valid = isinstance(ident, int) and not isinstance(ident, bool) \
            and 0 <= ident < AGENT_ID_LIMIT
        a = check_table(raw, AGENT_KEYS, where, f"agents.{ident}" if valid else f"agents[{k}]")
        if a["id"] in seen:
            raise ScenarioError(
                f"{where}: agents[{k}].id: agent id {a['id']} is used twice; ids must be unique")
        seen.add(a["id"])
        tables.append(a)
    return tables


def _resolved_agent(t: dict) -> dict:
    """An agent's table as the resolved scenario writes it: its keys of its own only when it
    has them (a team that has none reads as it always did)."""
    out = {"id": t["id"], "position": list(t["position"]), "velocity": list(t["velocity"])}
    out.update({k: t[k] for k in OWN_AGENT_KEYS if t[k] is not None})
    return out


def _check_edges(edges_raw: Any, where: str, ids: set[int]) -> tuple[Edge, ...]:
    if not isinstance(edges_raw, list):
        raise ScenarioError(f"{where}: edges: must be an array of [[edges]] tables")
    edges = []
    pairs: set[tuple[int, int]] = set()
    for k, raw in enumerate(edges_raw):
        e = check_table(raw, EDGE_KEYS, where, f"edges[{k}]")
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
