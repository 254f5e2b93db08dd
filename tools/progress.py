"""Progress of long work on stderr, through tqdm: a bar with rate and time left when stderr is
a terminal; otherwise nothing (logs and pipes stay clean), or, for a launch, a plain line now
and then (``Lines``: a run of minutes is not silent)."""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable

from tqdm import tqdm


def bar(total: float | None, desc: str, unit: str, **kw) -> tqdm:
    """A bar on stderr, disabled when stderr is not a terminal."""
    tty = sys.stderr.isatty()
    # A pseudo-terminal nobody sized (a script's, say) says it has 0 columns and 0 lines, and
    # tqdm then draws nothing (it hides bars below the last line): give it 100 x 24.
    size = shutil.get_terminal_size((0, 0)) if tty else None
    sizing = {"dynamic_ncols": True} if size and size.columns > 0 and size.lines > 0 else \
        {"ncols": 100, "nrows": 24}
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False,
                disable=not tty, **sizing, **kw)


def counter(b: tqdm) -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback that moves ``b`` to ``done``."""

    def show(done: int, total: int) -> None:
        b.update(done - b.n)

    return show


class Lines:
    """Plain progress lines on stderr when it is not a terminal (where a bar shows instead):
    one each time the work passes a multiple of ``every`` (its own units: seconds of sim
    time, say)."""

    def __init__(self, every: float) -> None:
        self.every, self.next = every, every

    def due(self, at: float) -> bool:
        if at < self.next or sys.stderr.isatty():
            return False
        self.next = (at // self.every + 1) * self.every
        return True

    def say(self, text: str) -> None:
        print(f"formation: {text}", file=sys.stderr, flush=True)
