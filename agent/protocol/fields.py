"""The typed reading of a message's JSON form: each value checked for its type before it
becomes a field of a message, so that only what a kind's JSON Schema describes is accepted
(a string where a count goes, a NaN, a list where a record goes: a ``ProtocolError``, never
a KeyError or a TypeError in whoever reads it next), and ``loads``, JSON text parsed with its
size bounded and without the constants (NaN, Infinity) strict JSON does not have.

The ranges that depend on the run (its steps, its agents) are checked by
``agent.protocol.window``; what is checked here holds for every run.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from agent.protocol.base import ProtocolError

I64 = (-(2**63), 2**63 - 1)
U32 = (0, 2**32 - 1)
COUNT = (0, 2**53)  # counts: exact as a double, so a JavaScript reader (Foxglove) reads them


def loads(text: bytes, what: str, limit: int) -> Any:
    """Strict JSON of at most ``limit`` bytes: no NaN or Infinity. (A number too large for a
    double parses as an infinity, which ``number`` refuses; JSON nested deeper than Python's
    recursion limit is refused here, and any deeper than a kind's schema by its reader, which
    only goes where the schema goes.)"""
    if len(text) > limit:
        raise ProtocolError(f"{what}: {len(text)} bytes of JSON, more than {limit}", "size")
    try:
        return _DECODER.decode(text.decode("utf-8"))
    except RecursionError:
        raise ProtocolError(f"{what}: JSON nested too deeply", "form") from None
    except UnicodeDecodeError as exc:
        raise ProtocolError(f"{what}: not UTF-8 (byte {exc.start})", "form") from None
    except ProtocolError:
        raise
    except ValueError as exc:  # JSONDecodeError, an integer of too many digits
        raise ProtocolError(f"{what}: not JSON ({_short(exc)})", "form") from None


def _constant(name: str) -> Any:
    raise ProtocolError(f"{name} is not a JSON number", "nonfinite")


_DECODER = json.JSONDecoder(parse_constant=_constant)  # one: json.loads makes one a call


def _short(exc: Exception) -> str:
    text = str(exc)
    return text if len(text) <= 80 else text[:77] + "..."


def shown(x: Any) -> str:
    """A value in an error message, short (it may be anything an attacker sent)."""
    try:
        text = repr(x)
    except RecursionError:  # a list of lists thousands deep
        text = type(x).__name__
    return text if len(text) <= 40 else text[:37] + "..."


def record(d: Any, required: Sequence[str], optional: Sequence[str] = (),
           what: str = "record") -> dict[str, Any]:
    """``d`` as an object with every key of ``required``, perhaps some of ``optional``, and
    nothing else."""
    if type(d) is dict and len(d) == len(required) and all(k in d for k in required):
        return d  # the usual case, quickly (a log holds millions of these)
    if not isinstance(d, dict):
        raise ProtocolError(f"{what}: must be an object, got {shown(d)}", "form")
    missing = [k for k in required if k not in d]
    if missing:
        raise ProtocolError(f"{what}: missing {', '.join(missing)}", "form")
    extra = [k for k in d if k not in required and k not in optional]
    if extra:
        raise ProtocolError(f"{what}: unknown key {shown(extra[0])}", "form")
    return d


def integer(x: Any, what: str, lo: int = I64[0], hi: int = I64[1]) -> int:
    if type(x) is int and lo <= x <= hi:
        return x
    if isinstance(x, bool) or not isinstance(x, int):
        raise ProtocolError(f"{what}: must be an integer, got {shown(x)}", "form")
    if not lo <= x <= hi:
        raise ProtocolError(f"{what}: {shown(x)} is outside [{lo}, {hi}]", "range")
    return x


def count(x: Any, what: str) -> int:
    return integer(x, what, *COUNT)


def number(x: Any, what: str) -> float:
    """A finite number (an integer is one too), as a float."""
    if type(x) is float and x - x == 0.0:  # finite (inf - inf and NaN - NaN are NaN)
        return x
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ProtocolError(f"{what}: must be a number, got {shown(x)}", "form")
    try:
        f = float(x)
    except OverflowError:  # an integer beyond a double
        raise ProtocolError(f"{what}: {shown(x)} does not fit a double", "nonfinite") from None
    if not math.isfinite(f):  # 1e999 in JSON text
        raise ProtocolError(f"{what}: {shown(x)} is not finite", "nonfinite")
    return f


def flag(x: Any, what: str) -> bool:
    if not isinstance(x, bool):
        raise ProtocolError(f"{what}: must be true or false, got {shown(x)}", "form")
    return x


def text(x: Any, what: str, limit: int) -> str:
    if not isinstance(x, str):
        raise ProtocolError(f"{what}: must be a string, got {shown(x)}", "form")
    if len(x) > limit:
        raise ProtocolError(f"{what}: a string of {len(x)} characters, at most {limit}",
                            "size")
    return x


def array(x: Any, what: str) -> list:
    if not isinstance(x, list):
        raise ProtocolError(f"{what}: must be an array, got {shown(x)}", "form")
    return x


def vector(d: Any, what: str) -> tuple[float, float]:
    """A vector's JSON form, {"x": ..., "y": ...}."""
    if type(d) is dict and len(d) == 2:
        x, y = d.get("x"), d.get("y")
        if type(x) is float and type(y) is float and x - x == 0.0 and y - y == 0.0:
            return (x, y)
    d = record(d, ("x", "y"), what=what)
    return (number(d["x"], what), number(d["y"], what))
