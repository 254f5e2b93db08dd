"""A fuzz test of everything a user types: scenario files and ``--set`` values (issue 11).

Hypothesis builds scenario files from the loader's real schema (world/scenario/schema.py: every
section, key, agent, edge and latency link), each value either plausible for its key or any
TOML value of any type (NaN, infinities, huge numbers, strings with control characters,
arrays, tables), then mutates the data (a key dropped, an unknown key, a table replaced by a
scalar) or the text (bytes cut, inserted or repeated), and adds ``--set`` options built from
the real keys or from nothing at all. Each one goes through the loader and through
``formation simulate`` in this process (tools.cli.main, the ``formation`` entry point). The
test fails on anything but the project's own outcomes: a valid run (exit 0, a JSON summary),
a run that failed (exit 1, one line), or a user's error (exit 2, one line on stderr). Runs are
kept short: a valid scenario longer than MAX_STEPS agent-steps gets a shorter duration; a
hang fails by pytest-timeout's marker.

EXAMPLES (400; FUZZ_EXAMPLES=N for a longer hunt) is chosen to run in about 25 s on the
2 shared cores of these machines under a load of about 10 (measured: 22-25 s; a hunt of 5000
took 9 min at a load of 15, and found nothing), so that it stays within CI's minute; about
a third to half of the examples run a simulation, the rest are refused by the loader. On
the code before issue 11's point 5 it found a --set value that made a two-line error (a
'\x1e', at which str.splitlines breaks) and a scenario that ran without end. No example has
a deadline (a loaded machine is no bug): a hang is what the timeout marker catches.
"""

from __future__ import annotations

import json
import math
import string
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from agent.latency import CHANNELS
from world import scenario

MAX_STEPS = 400  # agent-steps a fuzzed run may simulate (steps x agents)
EXAMPLES = int(__import__("os").environ.get("FUZZ_EXAMPLES", "400"))

# --------------------------------------------------------------------------------------------
# Values


def _key_text():
    return st.text(alphabet=string.ascii_letters + "_-", min_size=1, max_size=8)


scalars = st.one_of(
    st.integers(min_value=-(2**64), max_value=2**64),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1, 2**31, 2**32, 2**53, 2**63 - 1, 1e-300, 1e300, -0.0, 0.5]),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(["auto", "rvf", "rpa", "none", "smooth", "step", "beacons", "sensor",
                     "hard", "\0", "名前", "a/b", "**"]),
)
any_value = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=3),
                            st.dictionaries(_key_text(), inner, max_size=3)),
    max_leaves=6,
)

positive = st.one_of(st.floats(min_value=1e-3, max_value=50.0), st.sampled_from([0.01, 0.5, 1.0]))
small_float = st.floats(min_value=-20.0, max_value=20.0)
vec2 = st.lists(small_float, min_size=2, max_size=2)
wild_vec2 = st.lists(st.one_of(small_float, st.floats(allow_nan=False, allow_infinity=False)),
                     min_size=2, max_size=2)


def plausible(section: str, key: str, field: scenario.Field):
    """A value that could be right for the key (or wrong by a little)."""
    if key in ("method",):
        return st.sampled_from(["rvf", "rpa", "none"])
    if key in ("saturation",):
        return st.sampled_from(["hard", "smooth"])
    if key == "switch":
        return st.sampled_from(["step", "smooth"])
    if key == "mode":
        return st.sampled_from(["sensor", "beacons"])
    if key in ("name", "description"):
        return st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=30)
    if key == "epsilon":
        return st.one_of(st.just("auto"), positive)
    if key in ("seed",):
        return st.integers(min_value=-5, max_value=2**40)
    if key in ("a_max_enabled",):
        return st.booleans()
    if key == "loss":
        return st.floats(min_value=0.0, max_value=0.99)
    if key == "saturation_linear_fraction":
        return st.floats(min_value=0.05, max_value=0.95)
    if key == "epsilon_margin":
        return st.floats(min_value=1.0, max_value=3.0)
    if key == "dt":
        return st.sampled_from([0.01, 0.05, 0.1, 0.25])
    if key == "duration":
        return st.sampled_from([0.1, 0.5, 1.0, 3.0])
    if key in ("delay", "jitter"):
        return st.floats(min_value=0.0, max_value=0.3)
    return positive


extreme = st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                    st.sampled_from([1e300, 1e-300, 5e-324, 1.7e308, 1e154]))


def value_for(section: str, key: str, field: scenario.Field, wild: bool):
    """Mostly a plausible value; in a wild example, one time in ten any value at all and one
    in ten (for a number) any finite float, 1e308 or 5e-324 included: one or two keys of a
    scenario go wild, so that the others let it reach what that value does further on."""
    if not wild:
        return plausible(section, key, field)
    numeric = field is not None and _takes_numbers(field)
    return st.integers(0, 9).flatmap(
        lambda k: any_value if k == 0 else extreme if k == 1 and numeric
        else plausible(section, key, field))


def _takes_numbers(field) -> bool:
    try:
        field.check(1.0)
        return True
    except Exception:
        return False


@st.composite
def table(draw, section: str, fields: dict, wild: bool, keep_required: bool = True):
    out = {}
    for key, f in fields.items():
        required = f.default is scenario.REQUIRED
        if (required and keep_required) or draw(st.integers(0, 3)) == 0:
            out[key] = draw(value_for(section, key, f, wild))
    return out


PAPER = {"D": 1.0, "d": 0.5, "M1": 0.9, "M2": 2.0, "epsilon": 29.0, "switch_band": 0.1}


@st.composite
def scenario_data(draw, wild: bool) -> dict:
    """A scenario's data: tame (every value plausible, the paper's controller, distinct ids:
    mostly valid, so that it runs) or wild (any value anywhere, and mutations)."""
    data: dict = {}
    for name, fields in scenario.SECTIONS.items():
        if name in ("scenario", "controller") or draw(st.booleans()):
            data[name] = draw(table(name, fields, wild))
    if not wild or draw(st.booleans()):  # the paper's controller, so that runs get simulated
        data["controller"].update({k: v for k, v in PAPER.items()
                                   if k in data["controller"] or k in ("D", "d", "M1", "M2")})
    n = draw(st.integers(1, 4))
    ids = draw(st.lists(st.one_of(st.integers(0, 6), st.sampled_from([2**32, -1, 2**31]))
                        if wild else st.one_of(st.integers(0, 9), st.integers(0, 2**32 - 1)),
                        min_size=n, max_size=n,
                        unique=not wild))
    data["agents"] = [{"id": i, "position": draw(wild_vec2 if wild else vec2)} | (
        {"velocity": draw(st.one_of(wild_vec2, any_value) if wild else vec2)}
        if draw(st.booleans()) else {}) for i in ids]
    if wild:
        for a in data["agents"]:
            if not draw(st.integers(0, 4)):
                a["position"] = draw(any_value)
    pairs = [(a, b) for a in ids for b in ids if a != b or wild]
    if pairs:
        chosen = draw(st.lists(st.sampled_from(pairs), max_size=4, unique=not wild))
        data["edges"] = [{"from": a, "to": b, "c": draw(wild_vec2 if wild else vec2)}
                         for a, b in chosen]
    if draw(st.booleans()):
        lat = {ch: draw(table("latency", scenario.LINK_KEYS, wild, False))
               for ch in CHANNELS if draw(st.booleans())}
        if draw(st.booleans()):
            lat["seed"] = draw(st.one_of(st.integers(-3, 2**70), any_value) if wild
                               else st.integers(0, 2**40))
        if pairs and draw(st.booleans()):
            lat["links"] = [dict(draw(table("latency", scenario.PEER_LINK_KEYS, wild, False)),
                                 **dict(zip(("from", "to"), draw(st.sampled_from(pairs)),
                                            strict=True)))
                            for _ in range(draw(st.integers(1, 2)))]
        data["latency"] = lat
    return draw(mutated(data)) if wild else data


@st.composite
def mutated(draw, data: dict) -> dict:
    """Up to three changes anywhere in the tree: a key dropped, an unknown key added, a value
    (a table, an array) replaced by any value."""
    for _ in range(draw(st.integers(0, 3))):
        node = data
        while draw(st.booleans()):
            inner = [k for k in (node if isinstance(node, dict) else range(len(node)))
                     if isinstance(node[k], dict | list) and node[k]]
            if not inner:
                break
            node = node[draw(st.sampled_from(inner))]
        if not node:
            continue
        key = draw(st.sampled_from(list(node) if isinstance(node, dict) else range(len(node))))
        how = draw(st.sampled_from(["drop", "replace", "add"]))
        if how == "drop":
            del node[key]
        elif how == "replace":
            node[key] = draw(any_value)
        elif isinstance(node, dict):
            node[draw(_key_text())] = draw(any_value)
    return data


# --------------------------------------------------------------------------------------------
# TOML text


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        text = repr(v)
        return text if any(c in text for c in ".e") else text + ".0"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def toml_text(data: dict) -> str:
    """The data as a TOML file: scalars first, then tables, then arrays of tables (so that
    a scalar never lands in the table above it)."""
    lines = [f"{json.dumps(k)} = {toml_value(v)}" for k, v in data.items()
             if not isinstance(v, dict) and not _array_of_tables(v)]
    for k, v in data.items():
        if isinstance(v, dict):
            sub = {kk: vv for kk, vv in v.items() if not _array_of_tables(vv)}
            lines += ["", f"[{json.dumps(k)}]"]
            lines += [f"{json.dumps(kk)} = {toml_value(vv)}" for kk, vv in sub.items()]
            for kk, vv in v.items():
                if _array_of_tables(vv):
                    for t in vv:
                        lines += ["", f"[[{json.dumps(k)}.{json.dumps(kk)}]]"]
                        lines += [f"{json.dumps(a)} = {toml_value(b)}" for a, b in t.items()]
    for k, v in data.items():
        if _array_of_tables(v):
            for t in v:
                lines += ["", f"[[{json.dumps(k)}]]"]
                lines += [f"{json.dumps(a)} = {toml_value(b)}" for a, b in t.items()]
    return "\n".join(lines) + "\n"


def _array_of_tables(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(t, dict) for t in v)


# --------------------------------------------------------------------------------------------
# --set values

SET_KEYS = ([f"{s}.{k}" for s, fields in scenario.SECTIONS.items() for k in fields]
            + ["latency.seed"] + [f"latency.{ch}.{k}" for ch in CHANNELS
                                  for k in scenario.LINK_KEYS]
            + [f"agents.{i}.{k}" for i in (0, 1, 2, 7) for k in ("position", "velocity", "id")])

plausible_sets = st.sampled_from(
    [(s, k, f) for s, fields in scenario.SECTIONS.items() for k, f in fields.items()
     if (s, k) not in (("controller", "D"), ("controller", "d"), ("controller", "M1"),
                       ("controller", "M2"))]).flatmap(
    lambda skf: plausible(*skf).map(lambda v: f"{skf[0]}.{skf[1]}={toml_value(v)}"))
set_values = st.one_of(
    plausible_sets,
    st.builds(lambda k, v: f"{k}={toml_value(v)}", st.sampled_from(SET_KEYS), any_value),
    st.builds(lambda k, v: f"{k}={v}", st.sampled_from(SET_KEYS),
              st.text(alphabet=string.printable, max_size=12)),
    st.text(max_size=20),
)



@st.composite
def cases(draw) -> tuple[str, list[str]]:
    """(scenario text, --set values): tame or wild alike; a wild one's text may be damaged
    and its --set values may be any text."""
    wild = draw(st.booleans())
    text = toml_text(draw(scenario_data(wild)))
    if wild and draw(st.integers(0, 2)) == 0:  # damage the text itself
        at = draw(st.integers(0, len(text)))
        how = draw(st.sampled_from(["cut", "insert", "repeat"]))
        if how == "cut":
            text = text[:at] + text[at + draw(st.integers(1, 40)):]
        elif how == "insert":
            text = text[:at] + draw(st.text(min_size=1, max_size=8)) + text[at:]
        else:
            text = text[:at] + text[max(0, at - 30):at] + text[at:]
    sets = draw(st.lists(set_values if wild else plausible_sets, max_size=3 if wild else 2))
    return text, sets


# --------------------------------------------------------------------------------------------
# The test


def _load(path: Path, sets: list[str]):
    """The loader's own outcome: a Scenario, or None for its one-line ScenarioError."""
    try:
        return scenario.load(path, sets)
    except scenario.ScenarioError as exc:
        assert "\n" not in str(exc), str(exc)
        assert len(str(exc)) < 1000, str(exc)
        return None


def _shortened(sc, sets: list[str]) -> list[str]:
    """``sets`` with a duration of a few steps added when the run would be long."""
    if sc is None or sc.steps * sc.n <= MAX_STEPS:
        return sets
    steps = max(1, MAX_STEPS // sc.n)
    return [*sets, f"scenario.duration={sc.dt * steps!r}"]


@pytest.mark.timeout(max(120, EXAMPLES * 0.3))  # ~5x the time measured per example
@settings(max_examples=EXAMPLES, deadline=None, derandomize=False,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.function_scoped_fixture])
@given(case=cases())
def test_any_scenario_and_set_is_a_run_or_one_line(case, tmp_path, capsys):
    from tools import cli

    text, sets = case
    path = tmp_path / "fuzz.toml"
    path.write_text(text, encoding="utf-8")
    sc = _load(path, sets)
    sets = _shortened(sc, sets)
    args = ["simulate", str(path), "--json"]
    for s in sets:
        args += ["--set", s]
    capsys.readouterr()
    try:
        rc = cli.main(args)
    except SystemExit as exc:  # argparse: a --set value that looks like an option, say
        rc = exc.code
    out, err = capsys.readouterr()
    event(f"exit {rc}" + (", loader refused" if sc is None else ""))
    assert "Traceback" not in err, err
    if rc == 0:
        summary = json.loads(out)
        assert summary["steps"] >= 1 and "error" not in summary, out
        assert all(line.startswith("formation: warning: ") for line in err.splitlines()), err
    elif rc == 1:  # a run that failed: its states left the floats
        assert err.strip().splitlines()[-1].startswith("formation: error: the run failed"), err
    else:
        assert rc == 2, (rc, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("formation"), err
        assert out == ""
    if sc is None:
        assert rc == 2, (rc, err)
    elif rc == 2:  # the loader accepted it: only the machine may refuse it
        assert "memory" in err or "argument" in err, err
