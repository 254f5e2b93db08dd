"""Where two trajectories first differ, bit for bit: the step, the array, the agent, and the
values expected and received.

Floats are compared as their 64-bit patterns (so -0.0 differs from 0.0, and a NaN from
anything); within a step the arrays are looked at in the order they are made: what the agent
computed (gamma, beta, active, amax, u) and then the state it led to (z and v at k + 1).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# (array, its offset in steps): z and v hold step 0 too, so row k + 1 follows step k's u
_ROW = {"gamma": 0, "beta": 0, "active": 0, "amax": 0, "u": 0, "z": 1, "v": 1}


def _bits(a: np.ndarray) -> np.ndarray:
    return a.view(np.uint64) if a.dtype == np.float64 else a


def _where(want: np.ndarray, got: np.ndarray) -> np.ndarray:
    """Per step (first axis), whether any entry differs."""
    diff = _bits(want) != _bits(got)
    return diff.reshape(diff.shape[0], -1).any(axis=1)


def first_difference(want, got, arrays: Sequence[str]) -> str | None:
    """None when every array is bit for bit the same; else one line saying where."""
    if tuple(want.ids) != tuple(got.ids) or want.u.shape != got.u.shape:
        return (f"the run has agents {list(got.ids)} and {got.u.shape[0]} steps, the reference "
                f"{list(want.ids)} and {want.u.shape[0]}")
    steps = want.u.shape[0]
    first = {}
    for name in arrays:
        a, b = getattr(want, name), getattr(got, name)
        off = _ROW[name]
        rows = np.flatnonzero(_where(a[off:off + steps], b[off:off + steps]))
        if rows.size:
            first[name] = int(rows[0])
    if not first:
        return None
    k = min(first.values())
    name = next(n for n in arrays if first.get(n) == k)
    row = k + _ROW[name]
    a, b = getattr(want, name)[row], getattr(got, name)[row]
    agent = int(np.flatnonzero(_where(a, b))[0])
    where = f"step {k}, array {name}" + (f" (state at step {row})" if _ROW[name] else "")
    return (f"differs at {where}, agent {want.ids[agent]}: expected {_shown(a[agent])}, "
            f"received {_shown(b[agent])}")


def _shown(x: np.ndarray) -> str:
    if x.dtype == bool:
        return str(x.astype(int).tolist()) if x.ndim else str(bool(x))
    return "(" + ", ".join(repr(float(c)) for c in np.atleast_1d(x)) + ")"
