"""Emulated-delivery book-keeping and the in-memory bus's key matching."""

from __future__ import annotations

import pytest

from agent.delivery import Contiguous, Inbox
from agent.memory_bus import MemoryNetwork, key_matches


def test_contiguous_counts_only_gapless_prefixes():
    c = Contiguous()
    for s in (0, 2, 3):
        c.add(s)
    assert c.upto == 0
    c.add(1)
    assert c.upto == 3 and not c.early
    c.add(2)  # a duplicate changes nothing
    assert c.upto == 3


def test_inbox_releases_by_due_step_then_arrival():
    box = Inbox()
    for due, item in ((5, "a"), (3, "b"), (5, "c"), (9, "d")):
        box.put(due, item)
    assert list(box.pop_due(5)) == ["b", "a", "c"] and list(box.pop_due(8)) == []
    assert len(box) == 1


@pytest.mark.parametrize("pattern, key, hit", [
    ("formation/r/beacon/*", "formation/r/beacon/3", True),
    ("formation/r/beacon/*", "formation/r/beacon/3/x", False),
    ("formation/r/**", "formation/r/alive/agent/1", True),
    ("formation/r/**", "formation/r", True),
    ("formation/**/7", "formation/r/cmd/7", True),
    ("formation/r/cmd/1", "formation/r/cmd/10", False),
])
def test_key_expressions_match_as_in_zenoh(pattern, key, hit):
    assert key_matches(pattern, key) is hit


def test_memory_tokens_reach_watchers_before_and_after_and_go_with_their_endpoint():
    net = MemoryNetwork()
    a, b = net.bus("a"), net.bus("b")
    a.token("formation/r/alive/agent/1")
    b.watch("formation/r/alive/agent/*", "alive")
    a.token("formation/r/alive/agent/2")
    a.close()
    assert [(e.key[-1], e.data) for e in b.events()] == [
        ("1", True), ("2", True), ("1", False), ("2", False)]
