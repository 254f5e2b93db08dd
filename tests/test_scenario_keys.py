"""docs/scenario-keys.md is the loader's own schema written out (issue 23, point 5): the file is
what world/scenario/reference.py writes, every key has a description, and a key added to the
loader without one fails here."""

from __future__ import annotations

import tomllib

import pytest

from world.scenario import reference
from world.scenario import schema as S

from .conftest import CONFIGS, ROOT

DOC = ROOT / "docs" / "scenario-keys.md"


def undocumented() -> list[str]:
    """The keys of the reference without a description, or whose description is missing
    (a KeyError: a latency key with no entry in latency.DOCS)."""
    try:
        rows = [r for _, _, rows in reference.sections() for r in rows]
    except KeyError as exc:
        return [str(exc)]
    return [key for key, _, _, what in rows if not what.strip()]


def test_the_key_reference_is_what_the_schema_writes():
    assert DOC.read_text() == reference.markdown(), (
        "docs/scenario-keys.md is stale: .venv/bin/python -m world.scenario.reference > "
        "docs/scenario-keys.md")


def test_every_key_has_a_description():
    assert undocumented() == []


@pytest.mark.parametrize("where", ["metrics", "agents", "latency"])
def test_a_key_added_without_a_description_fails(where, monkeypatch):
    if where == "metrics":
        monkeypatch.setitem(S.SECTIONS["metrics"], "new_key", S.Field(S.integer, 0))
    elif where == "agents":
        monkeypatch.setattr(reference, "AGENT_KEYS", {**S.AGENT_KEYS, "new_key": S.Field(
            S.integer, 0)})
    else:
        lists = reference.lat.KEY_LISTS
        monkeypatch.setattr(reference.lat, "KEY_LISTS",
                            (*lists[:-1], (lists[-1][0], (*lists[-1][1], "new_key"))))
    assert any("new_key" in k for k in undocumented())
    assert where == "latency" or DOC.read_text() != reference.markdown()


def _paths(data, prefix=""):
    """Every key path of a scenario's data in the reference's spelling (arrays as ``[]``,
    a latency channel as ``<channel>``)."""
    for key, value in data.items():
        part = "<channel>" if prefix == "latency." and key in ("sense", "peer", "actuate") \
            else key
        path = f"{prefix}{part}"
        yield path
        if isinstance(value, dict):
            yield from _paths(value, f"{path}.")
        elif isinstance(value, list) and value and all(isinstance(e, dict) for e in value):
            for e in value:
                yield from _paths(e, f"{path}[].")


def test_every_key_of_the_shipped_scenarios_is_in_the_reference():
    keys = {r[0] for _, _, rows in reference.sections() for r in rows}
    keys |= {name for name in S.TOP_LEVEL}  # the tables themselves
    for config in CONFIGS.glob("*.toml"):
        data = tomllib.loads(config.read_text())
        missing = [p for p in _paths(data) if p not in keys]
        assert missing == [], (config.name, missing)


@pytest.mark.parametrize("key, label", [
    ("latency.peer.delay", "latency.peer.delay [s]"), ("controller.D", "controller.D [m]"),
    ("latency.stalls.rate", "latency.stalls.rate [1/s]"), ("agents.3.a_max",
                                                           "agents.3.a_max [m/s^2]"),
    ("controller.epsilon", "controller.epsilon"), ("launch.load", "launch.load")])
def test_a_sweep_axis_has_the_unit_the_reference_gives(key, label):
    assert reference.axis_label(key) == label
