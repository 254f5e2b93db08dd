"""What a scenario file may hold: its sections, the keys of each with the check of its value
(what would be valid, for the one-line error) and its default; the check of a table against
its keys; ``ScenarioError``, the error of every mistake in a scenario or an override."""

from __future__ import annotations

import math
import unicodedata
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from agent.errors import FormationError
from agent.latency import CHANNELS
from agent.params import METHODS, SWITCHES, ControlParams
from agent.saturation import KINDS
from agent.sensing import MODES, Sensing

Vec = tuple[float, float]


class ScenarioError(FormationError, ValueError):
    """A scenario or an override that cannot be run; str() is the one-line message."""


# --------------------------------------------------------------------------------------------
# The schema: section -> key -> Field. A key not listed here is unknown.

REQUIRED = object()


@dataclass(frozen=True)
class Field:
    check: Callable[[Any], Any]  # returns the normalised value or raises Bad
    default: Any = REQUIRED
    doc: str = ""


class Bad(Exception):
    """Raised by a check with what would be valid."""


def _number(cond: Callable[[float], bool] = lambda x: True, what: str = "a number"):
    def check(x: Any) -> float:
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise Bad(f"must be {what}")
        if not cond(float(x)):
            raise Bad(f"must be {what}")
        return float(x)

    return check


def _positive(x: Any) -> float:
    return _number(lambda v: v > 0, "a number > 0")(x)


def _non_negative(x: Any) -> float:
    return _number(lambda v: v >= 0, "a number >= 0")(x)


def _probability(x: Any) -> float:
    return _number(lambda v: 0 <= v < 1, "a probability in [0, 1)")(x)


def integer(x: Any) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise Bad("must be an integer")
    return x


AGENT_ID_LIMIT = 2**32  # the wire carries agent ids as u32 (docs/protocol.md)


def _agent_id(x: Any) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < AGENT_ID_LIMIT:
        raise Bad("must be an integer in [0, 2^32)")
    return x


def _boolean(x: Any) -> bool:
    if not isinstance(x, bool):
        raise Bad("must be true or false")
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
            raise Bad(f"must be a string ({what})")
        if len(x) > limit:
            raise Bad(f"must be {what} of at most {limit} characters (it has {len(x)})")
        for k, ch in enumerate(x):
            if unicodedata.category(ch) in CONTROL and ch not in allowed:
                raise Bad(f"must be {what} without control characters (U+{ord(ch):04X} at "
                           f"character {k})")
        return x

    return check


def _choice(options: Iterable[str]):
    opts = tuple(options)

    def check(x: Any) -> str:
        if x not in opts:
            raise Bad("must be one of " + ", ".join(f'"{o}"' for o in opts))
        return x

    return check


def vec2(x: Any) -> Vec:
    if (
        not isinstance(x, list)
        or len(x) != 2
        or any(isinstance(e, bool) or not isinstance(e, int | float) for e in x)
        or not all(math.isfinite(e) for e in x)
    ):
        raise Bad("must be a list of two numbers, e.g. [1.0, 0.0]")
    if not all(abs(e) <= VEC_MAX for e in x):
        raise Bad(f"must be within +-{VEC_MAX:g} (a million kilometres, or m/s: beyond, "
                  "distances and their squares are not finite)")
    return (float(x[0]), float(x[1]))


VEC_MAX = 1e9  # of a position, a velocity or an offset c_ji



def _epsilon(x: Any) -> float | str:
    if x == "auto":
        return "auto"
    try:
        return _positive(x)
    except Bad:
        raise Bad('must be a number > 0 or "auto"') from None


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
        "description": Field(_text(DESCRIPTION_MAX, "a description", newlines=True), "",
                             "free text, kept in the run's log"),
        "method": Field(_choice(METHODS), _LAW.method, "collision avoidance: rvf, rpa or none"),
        "dt": Field(_positive, 0.01, "control period [s]"),
        "duration": Field(_positive, REQUIRED, "simulated time [s]"),
        "seed": Field(integer, 0, "kept in the log's metadata; the latency model draws with "
                      "latency.seed, the sensor's noise too"),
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
        "a_max_enabled": Field(_boolean, _LAW.a_max_enabled, "whether the a_max bound acts"),
        "rpa_gain": Field(_positive, _LAW.rpa_gain, "k of the repulsive potential"),
        "saturation": Field(_choice(KINDS), _LAW.saturation,
                            "the linear saturations sigma_1, sigma_2 (Definition 3)"),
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
    "id": Field(_agent_id, REQUIRED, "the agent's id (--set agents.ID.key=... names it)"),
    "position": Field(vec2, REQUIRED, "its initial position z_i(0) [m]"),
    "velocity": Field(vec2, [0.0, 0.0], "its initial velocity v_i(0) [m/s]"),
    # A heterogeneous team (docs/heterogeneous.md): what an agent sets for itself; a key it
    # leaves out is the [controller]'s (the radius: half the controller's d).
    "M1": Field(_positive, None, "its bound of sigma_1"),
    "M2": Field(_positive, None, "its bound of sigma_2"),
    "a_max": Field(_positive, None, "its norm bound of u [m/s^2]"),
    "eta": Field(_positive, None, "its eta [1/s], eq. (10)"),
    "epsilon": Field(_epsilon, None, 'its RVF gain, a number or "auto"'),
    "D": Field(_positive, None, "its sensing distance [m]"),
    "radius": Field(_positive, None, "its safety radius [m]: d_ab = r_a + r_b"),
}
OWN_AGENT_KEYS = ("M1", "M2", "a_max", "eta", "epsilon", "D", "radius")


EDGE_KEYS: dict[str, Field] = {
    "from": Field(_agent_id, REQUIRED, "j: the agent listened to"),
    "to": Field(_agent_id, REQUIRED, "i: the agent that listens"),
    "c": Field(vec2, REQUIRED, "c_ji: agent i wants z_i = z_j + c_ji"),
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


LATENCY_KEYS = ("seed", *CHANNELS, "links", "stalls", "shared_stalls")


TOP_LEVEL = (*SECTIONS, "latency", "agents", "edges")


def shown(value: Any, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters: an error line stays one short line."""
    try:
        text = repr(value)
    except RecursionError:
        text = f"a {type(value).__name__} nested too deeply to show"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def clip(text: str, limit: int = 60) -> str:
    """``text`` as it can be printed in one short line: control characters escaped, cut to
    ``limit`` characters."""
    shown = "".join(repr(ch)[1:-1] if unicodedata.category(ch) in CONTROL else ch
                    for ch in str(text)[:limit + 1])
    return shown if len(shown) <= limit else shown[:limit - 3] + "..."


def check_table(table: Any, fields: Mapping[str, Field], where: str, name: str,
                who: str = "") -> dict:
    """``table`` checked against ``fields``: every key known, each value valid, defaults
    filled in; a mistake is one line naming ``name.key`` (and ``who``, e.g. " (agent 3)")."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: {name}: must be a table")
    for key in table:
        if key not in fields:
            raise ScenarioError(
                f"{where}: {name}.{clip(key)}: unknown key; valid keys in {name}: "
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
        except Bad as bad:
            raise ScenarioError(
                f"{where}: {name}.{key}{who}: {bad}, got {shown(table[key])}") from None
    return out
