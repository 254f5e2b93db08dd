"""The hash every random draw of a run comes from, and the step rounding of a delay.

A run's random draws (message fates, stalls, burst states, sensor noise) are not drawn from a
stateful generator: each is a hash (splitmix64) of the latency seed and of what it is for,
so whoever needs one, in any process and in any order, computes the same number. Each use
has its own code (``CODES``), so no two draws share a hash. docs/latency.md states the hash
to the bit.
"""

from __future__ import annotations

import functools
import math

# What each hash is for: the second value hashed. 11-13 are the replay of recorded fates
# (world/fates.py).
CODES = {"sense": 1, "peer": 2, "actuate": 3, "sensor": 4, "stall": 5, "shared": 6,
         "bursts:sense": 21, "bursts:peer": 22, "bursts:actuate": 23}
MASK = (1 << 64) - 1
STEP_TOL = 1e-9  # a delay within 1e-9 steps of a whole number of steps is that number


def steps(seconds: float, dt: float) -> int:
    """ceil(seconds / dt), forgiving the rounding of a whole number of steps."""
    return max(0, math.ceil(seconds / dt - STEP_TOL))


def mix(x: int) -> int:
    """splitmix64's finaliser: a bijection of 64-bit integers that scrambles every bit."""
    x = (x + 0x9E3779B97F4A7C15) & MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & MASK
    return x ^ (x >> 31)


@functools.lru_cache(maxsize=65536)
def link_hash(seed: int, code: int, src: int, dst: int) -> int:
    """The hash of (seed, code, src, dst), computed once: each draw then costs two mixes."""
    h = mix(seed & MASK)
    for part in (code, src, dst):
        h = mix(h ^ (part & MASK))
    return h


def uniforms(seed: int, code: int, src: int, dst: int, step: int) -> tuple[float, float]:
    """Two independent uniforms on [0, 1), a pure function of their five arguments."""
    h = mix(link_hash(seed, code, src, dst) ^ (step & MASK))
    h2 = mix(h ^ 0x5DEECE66D)
    return (h >> 11) * 2.0**-53, (h2 >> 11) * 2.0**-53
