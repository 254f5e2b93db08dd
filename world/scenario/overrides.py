"""``--set KEY=VALUE``: an override parsed and applied to a scenario's TOML data, before it
is validated; a key no scenario has is an error that lists the valid ones."""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Iterable
from typing import Any

from agent.latency import CHANNELS
from world.scenario.latency import SETTABLE
from world.scenario.schema import (
    AGENT_KEYS,
    SECTIONS,
    TOP_LEVEL,
    ScenarioError,
    clip,
    shown,
)


def parse_override(text: str) -> tuple[list[str], Any]:
    """'controller.epsilon=10' -> (['controller', 'epsilon'], 10). Values are TOML values;
    a bare word that is not one (rpa, auto) is taken as a string."""
    where = f"--set {clip(text)}"
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ScenarioError(f"{where}: expected KEY=VALUE, e.g. controller.epsilon=10")
    parts = [p.strip() for p in key.split(".")]
    if not all(parts):
        raise ScenarioError(f"{where}: the key '{clip(key)}' has an empty part; keys are "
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
        _set_key(data, parts, value, f"--set {clip(text)}", source)
    return data


def table(data: dict, key: str, where: str, name: str | None = None, *,
           source: str = "the file") -> dict:
    """``data[key]``, a table (made if missing), or the error that the file's is not one."""
    table = data.setdefault(key, {})
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: {name or key} in {source} is {shown(table, 30)}, not a "
                            f"table, so it has no keys to set")
    return table


def _set_key(data: dict, parts: list[str], value: Any, where: str, source: str) -> None:
    head = parts[0]
    key = clip(".".join(parts))
    if head in SECTIONS:
        fields = SECTIONS[head]
        if len(parts) != 2 or parts[1] not in fields:
            raise ScenarioError(
                f"{where}: unknown key '{key}'; valid keys: "
                + ", ".join(f"{head}.{k}" for k in fields))
        table(data, head, where, source=source)[parts[1]] = value
        return
    if head == "latency":
        if parts[1:] == ["seed"]:
            table(data, "latency", where, source=source)["seed"] = value
            return
        path = tuple(parts[1:-1])
        if path in SETTABLE and parts[-1] in SETTABLE[path]:
            section = table(data, "latency", where, source=source)
            for k in range(len(path)):
                section = table(section, path[k], where, "latency." + ".".join(path[:k + 1]),
                                source=source)
            section[parts[-1]] = value
            return
        raise ScenarioError(
            f"{where}: unknown key '{key}'; valid keys: latency.seed, latency.CHANNEL.KEY "
            f"(CHANNEL one of {', '.join(CHANNELS)}, KEY one of {', '.join(SETTABLE[('peer',)])}"
            "), latency.CHANNEL.bursts.KEY, latency.stalls.KEY, latency.stalls.world.KEY, "
            "latency.shared_stalls.KEY")
    if head == "agents":
        if len(parts) != 3 or parts[2] not in AGENT_KEYS or parts[2] == "id":
            raise ScenarioError(
                f"{where}: unknown key '{key}'; agents are set as agents.ID.KEY, ID being an "
                "agent's id and KEY one of "
                + ", ".join(k for k in AGENT_KEYS if k != "id"))
        agents = data.get("agents", [])
        if not isinstance(agents, list):
            raise ScenarioError(f"{where}: agents in {source} is {shown(agents, 30)}, not an "
                                "array of [[agents]] tables, so it has no agent to set")
        tables = [a for a in agents if isinstance(a, dict)]
        for agent in tables:
            if str(agent.get("id")) == parts[1]:
                agent[parts[2]] = value
                return
        ids = ", ".join(shown(a.get("id"), 20) for a in tables[:20]) or "none"
        raise ScenarioError(f"{where}: no agent with id {key.split('.')[1]}; ids are {ids}")
    raise ScenarioError(
        f"{where}: unknown key '{key}'; keys start with one of: " + ", ".join(TOP_LEVEL))
