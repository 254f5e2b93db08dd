"""bench/message_floor.py, which docs/performance.md quotes as the bound of the architecture,
still runs: real processes exchange a few lockstep steps of messages over Zenoh on loopback.
No speed is asserted here (speed is for the benchmarks); only that it completes, measures
something and leaves no process behind."""

from __future__ import annotations

import os
import sys

import pytest

from .conftest import ROOT
from .procs import children

sys.path.insert(0, str(ROOT / "bench"))

import message_floor  # noqa: E402

pytestmark = pytest.mark.slow  # real processes and real Zenoh sessions


def test_who_hears_whom():
    assert message_floor.heard_by(0, 4, None) == [1, 2, 3]
    assert message_floor.heard_by(3, 5, 2) == [4, 0]  # the next ids, wrapping
    assert message_floor.heard_by(1, 3, 6) == [0, 2]  # K >= N - 1: everyone


def test_payloads_have_the_protocol_sizes():
    from agent.protocol import BeaconMsg, Sense

    sizes = message_floor.payload_sizes()
    assert sizes["sense"] == len(Sense(7, 1, 0.0, 0, (0.0, 0.0), (0.0, 0.0)).encode())
    assert sizes["beacon"] == len(BeaconMsg(7, 1, 1, 0, (0.0, 0.0), (0.0, 0.0)).encode())


def test_the_floor_runs_with_all_peers_and_with_a_few():
    before = set(children(os.getpid()))
    for peers in (None, 1):
        m = message_floor.measure(3, 40, warmup=5, timeout=60, peers=peers)
        assert m["steps"] == 40 and m["peers"] == (2 if peers is None else 1)
        assert m["wall_s"] > 0 and m["rtf"] > 0
        assert m["world_cpu_ms"] > 0 and m["agents_cpu_ms"] > 0
    assert set(children(os.getpid())) <= before
