"""Each test has the time its work needs (issue 23, point 4): a test of the shared ten-agent
launch, which may have to run that launch in its own setup (the timeout counts it), is given
the launch's time and its own; a quick test FAST_TIMEOUT; a test's own mark wins."""

from __future__ import annotations

import pytest

from .conftest import FAST_TIMEOUT, SHARED_LAUNCH_TIMEOUT, pytest_collection_modifyitems


class Item:
    """What the hook reads of a collected test (a fake: this is the hook's logic alone)."""

    def __init__(self, fixtures=(), marks=()) -> None:
        self.fixturenames = list(fixtures)
        self.marks = {m.name: m for m in marks}

    def get_closest_marker(self, name):
        return self.marks.get(name)

    def add_marker(self, mark) -> None:
        self.marks[mark.name] = mark

    def timeout(self) -> float | None:
        mark = self.marks.get("timeout")
        return None if mark is None else mark.args[0]


def test_each_test_gets_the_time_its_work_needs():
    shared = Item(["ten_launch", "tmp_path"], [pytest.mark.slow])
    slow = Item(["tmp_path"], [pytest.mark.slow])
    quick = Item(["tmp_path"])
    own = Item(["ten_launch"], [pytest.mark.slow, pytest.mark.timeout(2000)])
    pytest_collection_modifyitems([shared, slow, quick, own])
    assert shared.timeout() == SHARED_LAUNCH_TIMEOUT >= 900 + 300
    assert slow.timeout() is None  # pyproject's 300 s
    assert quick.timeout() == FAST_TIMEOUT
    assert own.timeout() == 2000
