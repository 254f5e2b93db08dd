"""Real delays, measured where each message is received.

Every SENSE, BEACON and COMMAND carries its sender's clock (``sent_ns``); the receiver
subtracts it from its own clock when the message arrives. On one host both are
CLOCK_MONOTONIC, one clock for every process; across hosts the run uses the wall clock
(``clock = "wall"`` in the params), and a delay is then only as good as the hosts' clock
synchronisation (NTP keeps it to about a millisecond on a LAN; docs/delay-study.md).

``DelayBook`` keeps, per (channel, sender), the count, the largest delay, how many arrived
too late to be used at the step they were for, and a histogram on fixed logarithmic bins (5 %
wide, from 1 us to 100 s) from which p50/p95/p99 are read to within a bin: memory does not
grow with the run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

CLOCKS = ("monotonic", "wall")
BIN_RATIO = 1.05
BIN_MIN_US = 1.0
BINS = int(math.ceil(math.log(1e8 / BIN_MIN_US) / math.log(BIN_RATIO))) + 1  # to 100 s
_LOG_RATIO = math.log(BIN_RATIO)


def now_ns(clock: str) -> int:
    return time.monotonic_ns() if clock == "monotonic" else time.time_ns()


def bin_of(delay_us: float) -> int:
    if delay_us <= BIN_MIN_US:
        return 0
    return min(int(math.log(delay_us / BIN_MIN_US) / _LOG_RATIO) + 1, BINS - 1)


def bin_upper_us(b: int) -> float:
    """The upper edge of bin b, in microseconds (bin 0 holds everything up to 1 us)."""
    return BIN_MIN_US * BIN_RATIO ** b


@dataclass
class LinkDelays:
    count: int = 0
    late: int = 0
    max_us: float = 0.0
    hist: dict[int, int] = field(default_factory=dict)  # bin -> count (sparse)

    def add(self, delay_us: float, late: bool) -> None:
        self.count += 1
        self.late += late
        if delay_us > self.max_us:
            self.max_us = delay_us
        b = bin_of(delay_us)
        self.hist[b] = self.hist.get(b, 0) + 1

    def merge(self, other: LinkDelays) -> None:
        self.count += other.count
        self.late += other.late
        self.max_us = max(self.max_us, other.max_us)
        for b, n in other.hist.items():
            self.hist[b] = self.hist.get(b, 0) + n

    def quantile_us(self, q: float) -> float:
        """The q-quantile, as the upper edge of the bin it falls in (at most 5 % high)."""
        if not self.count:
            return 0.0
        rank = q * self.count
        seen = 0
        for b in sorted(self.hist):
            seen += self.hist[b]
            if seen >= rank:
                return min(bin_upper_us(b), self.max_us)
        return self.max_us

    def to_json(self) -> dict[str, Any]:
        """Delays in milliseconds, the histogram as {"bin", "count"} records (not pairs: a
        schema-typed viewer such as Foxglove cannot type an array of arrays)."""
        return {"count": self.count, "late": self.late, "p50": self.quantile_us(0.5) / 1e3,
                "p95": self.quantile_us(0.95) / 1e3, "p99": self.quantile_us(0.99) / 1e3,
                "max": self.max_us / 1e3,
                "hist": [{"bin": b, "count": n} for b, n in sorted(self.hist.items())]}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> LinkDelays:
        return cls(int(d["count"]), int(d["late"]), float(d["max"]) * 1e3,
                   {int(h["bin"]): int(h["count"]) for h in d.get("hist", [])})


class DelayBook:
    """The delays one receiver measured, per (channel, sender)."""

    def __init__(self, clock: str = "monotonic") -> None:
        self.clock = clock
        self.links: dict[tuple[str, int], LinkDelays] = {}
        self.closed = False  # after ``close``, nothing more is counted

    def close(self) -> None:
        """The run is over: what arrives from now on is not measured (so the book the world
        publishes with "done" and the one its summary is made of are the same)."""
        self.closed = True

    def arrived(self, channel: str, sender: int, sent_ns: int, late: bool = False) -> None:
        if sent_ns <= 0 or self.closed:  # a sender without a clock (a replayed simulation)
            return
        delay_us = max(now_ns(self.clock) - sent_ns, 0) / 1e3
        link = self.links.get((channel, sender))
        if link is None:
            link = self.links[(channel, sender)] = LinkDelays()
        link.add(delay_us, late)

    def to_json(self) -> list[dict[str, Any]]:
        return [{"channel": ch, "from": src, **link.to_json()}
                for (ch, src), link in sorted(self.links.items())]


def by_channel(entries: Iterable[dict[str, Any]]) -> dict[str, LinkDelays]:
    """Per channel, every link's delays together (from ``to_json`` entries)."""
    out: dict[str, LinkDelays] = {}
    for e in entries:
        out.setdefault(e["channel"], LinkDelays()).merge(LinkDelays.from_json(e))
    return out
