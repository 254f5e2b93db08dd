"""The real delays of a distributed run, from what every receiver measured (agent/delays.py):
per channel and per link, with the messages sent that never arrived."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from agent.delays import DelayBook, LinkDelays, by_channel
from agent.latency import WORLD
from agent.protocol import Report
from agent.spec import RunSpec


def channel_stats(link: LinkDelays) -> dict[str, Any]:
    d = link.to_json()
    d.pop("hist")
    return d


def summarize_delays(spec: RunSpec, world: DelayBook, reports: Mapping[int, Report],
                     senses_sent: int) -> dict[str, Any]:
    """``delays`` of a run's summary: per channel (sense, peer, actuate) the count, p50, p95,
    p99 and max in ms, how many arrived after the step they were for, and how many were sent
    and never arrived; per link the same, with the histogram."""
    links = world.to_json() + [
        {**e, "to": a} for a, r in sorted(reports.items()) for e in r.delays]
    for e in links:
        e.setdefault("to", WORLD)
    channels = {ch: channel_stats(v) for ch, v in by_channel(links).items()}
    received_beacons = {(j, a): n for a, r in reports.items() for j, n in r.beacons}
    sent_beacons = {a: r.beacons_sent for a, r in reports.items()}
    lost = {
        "sense": senses_sent - sum(r.senses for r in reports.values()),
        "peer": sum(sent_beacons.get(j, 0) - received_beacons.get((j, i), 0)
                    for i in reports for j in spec.hears(i)),
        "actuate": sum(r.steps for r in reports.values())
        - sum(v.count for (ch, _), v in world.links.items() if ch == "actuate"),
    }
    for ch, n in lost.items():
        channels.setdefault(ch, channel_stats(LinkDelays()))["never_arrived"] = max(n, 0)
    return {"clock": world.clock, "channels": channels, "links": links}
