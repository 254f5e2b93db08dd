"""A distribution given as a table, drawn from with one uniform and comparisons only.

Stall lengths and empirical link delays are such tables. A parametric form (a fixed value,
an exponential or a Pareto law) is turned into one when the scenario is loaded
(world/scenario.py), so every process draws from the same table whatever its maths library.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Table:
    """``values`` with their ``weights`` (any positive numbers; they need not sum to 1).
    ``form`` keeps what the scenario said (a parametric form), for its resolved form."""

    values: tuple[float, ...] = (0.0,)
    weights: tuple[float, ...] = (1.0,)
    form: Any = field(default=None, compare=False)

    def __post_init__(self) -> None:
        cum, total = [], 0.0
        for w in self.weights:  # left to right: the order is part of the rule
            total += w
            cum.append(total)
        object.__setattr__(self, "cum", tuple(cum))
        object.__setattr__(self, "total", total)

    def draw(self, u: float) -> float:
        """The value of the first entry whose cumulative weight exceeds u times the total
        (the last entry if none does)."""
        i = bisect.bisect_right(self.cum, u * self.total)
        return self.values[min(i, len(self.values) - 1)]

    def mean(self) -> float:
        return sum(v * w for v, w in zip(self.values, self.weights, strict=True)) / self.total

    def to_dict(self, explicit: bool = False) -> Any:
        """As the scenario said it, or (``explicit``: the wire's form) the table itself."""
        if self.form is not None and not explicit:
            return self.form
        return {"values": list(self.values), "weights": list(self.weights)}
