"""The reference of every key a scenario file may hold, written from the loader's own schema:
schema.py's fields (what each check accepts, asked of the check itself; the default; the
description) and latency.py's key lists with their descriptions. docs/scenario-keys.md is its
output, and tests/test_scenario_keys.py fails when the file differs from it or when a key the
loader accepts has no description, so the reference cannot go stale:

    .venv/bin/python -m world.scenario.reference > docs/scenario-keys.md
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping

from world.scenario import latency as lat
from world.scenario.schema import (
    AGENT_KEYS,
    EDGE_KEYS,
    LINK_KEYS,
    OWN_AGENT_KEYS,
    REQUIRED,
    SECTIONS,
    Bad,
    Field,
)

Row = tuple[str, str, str, str]  # key, what it may be, default, what it is

HEAD = """# Every key of a scenario file

Generated from the loader's own schema (`world/scenario/schema.py`, `world/scenario/latency.py`)
by `.venv/bin/python -m world.scenario.reference > docs/scenario-keys.md`; a test fails when
this file is not what that command writes. Any key can be given on the command line too:
`--set section.key=VALUE`, `--set agents.ID.key=VALUE` (an agent by its id),
`--set latency.peer.delay=0.1`. [latency.md](latency.md) explains the latency model's keys,
[heterogeneous.md](heterogeneous.md) an agent's own values.
"""


def _valid(f: Field) -> str:
    """What the field's check accepts, as its own error says (it refuses anything else)."""
    try:
        f.check(object())
    except Bad as bad:
        return str(bad).removeprefix("must be ")
    return "any value"


def _default(value) -> str:
    if value is REQUIRED:
        return "required"
    if value is None:
        return "(see text)"
    return f"`{json.dumps(value)}`" if not isinstance(value, tuple) else f"`{list(value)}`"


def field_rows(prefix: str, fields: Mapping[str, Field],
               unset: Mapping[str, str] = {}) -> Iterator[Row]:
    """The rows of ``fields``; ``unset``: what a key without a default (None) then is."""
    for key, f in fields.items():
        default = unset.get(key, "(see what)") if f.default is None else _default(f.default)
        yield f"{prefix}{key}", _valid(f), default, f.doc


def latency_rows() -> Iterator[Row]:
    """Every key of latency.py's lists, with its description in ``lat.DOCS`` (a KeyError
    names a key the loader accepts that has none)."""
    for prefix, keys in lat.KEY_LISTS:
        for key in keys:
            path = f"{prefix}{key}"
            if key in LINK_KEYS and path not in lat.DOCS:  # a link's values: their Field
                f = LINK_KEYS[key]
                yield path, _valid(f), _default(f.default), f.doc
            else:
                yield (path, *lat.DOCS[path])


def sections() -> Iterator[tuple[str, str, list[Row]]]:
    """(title, what it is, rows) of each table a scenario file may hold."""
    for name, fields in SECTIONS.items():
        yield f"[{name}]", "", list(field_rows(f"{name}.", fields))
    own = {k: "the [controller]'s" for k in OWN_AGENT_KEYS} | {"radius": "controller.d / 2"}
    yield ("[[agents]]", "one table per agent; a key of an agent's own law left out is the "
           "[controller]'s, its radius half the controller's d",
           list(field_rows("agents[].", AGENT_KEYS, own)))
    yield ("[[edges]]", "the formation graph: one table per edge (R_j, R_i) labelled c_ji",
           list(field_rows("edges[].", EDGE_KEYS)))
    yield ("[latency]", "`<channel>` is sense (world to agent), peer (agent to agent) or "
           "actuate (agent to world); every value is in sim time and seeded",
           list(latency_rows()))


def unit_of(key: str) -> str | None:
    """The unit of a scenario key as the reference writes it ("[s]" in its description), for
    an axis: ``latency.peer.delay`` -> "s"; None when it has none or is no key."""
    import re

    from agent.latency import CHANNELS

    parts = key.split(".")
    if parts[0] == "latency" and len(parts) > 1 and parts[1] in CHANNELS:
        parts[1] = "<channel>"
    elif parts[0] == "agents" and len(parts) == 3:
        parts = ["agents[]", parts[2]]
    name = ".".join(parts)
    for _, _, rows in sections():
        for k, _, _, what in rows:
            if k == name:
                found = re.search(r"\[([^\]]+)\]", what)
                return found.group(1) if found else None
    return None


def axis_label(key: str) -> str:
    """``key [unit]``, or the key alone."""
    unit = unit_of(key)
    return f"{key} [{unit}]" if unit else key


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def markdown() -> str:
    out = [HEAD]
    for title, what, rows in sections():
        out.append(f"## {title}\n")
        if what:
            out.append(f"{what[0].upper()}{what[1:]}.\n")
        out.append("| key | value | default | what |\n|---|---|---|---|")
        out += [f"| `{k}` | {_cell(v)} | {d} | {_cell(w)} |" for k, v, d, w in rows]
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(markdown(), end="")
