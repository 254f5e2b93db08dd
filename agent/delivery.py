"""Book-keeping of emulated delivery, shared by every receiver (agents, world, simulator).

A message is held in an ``Inbox`` until the step the latency model delivers it at; a
``Contiguous`` counter says up to which send step every message of a link has physically
arrived, which is what a lockstep receiver waits on.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any


@dataclass
class Contiguous:
    """The highest step s such that every message with steps 0..s has arrived."""

    upto: int = -1
    early: set[int] = field(default_factory=set)

    def add(self, step: int) -> None:
        if step <= self.upto:
            return
        self.early.add(step)
        while self.upto + 1 in self.early:
            self.upto += 1
            self.early.discard(self.upto)


class Inbox:
    """Messages waiting for their delivery step (a heap ordered by that step, then by arrival)."""

    def __init__(self) -> None:
        self._heap: list = []
        self._seq = itertools.count()

    def put(self, due: int, item: Any) -> None:
        heapq.heappush(self._heap, (due, next(self._seq), item))

    def pop_due(self, step: int) -> Iterator[Any]:
        while self._heap and self._heap[0][0] <= step:
            yield heapq.heappop(self._heap)[2]

    def __len__(self) -> int:
        return len(self._heap)
