"""Progress of long work on stderr, through tqdm: a bar with rate and time left when stderr is
a terminal, nothing otherwise (logs and pipes stay clean)."""

from __future__ import annotations

import sys
from collections.abc import Callable

from tqdm import tqdm


def bar(total: float | None, desc: str, unit: str, **kw) -> tqdm:
    """A bar on stderr, disabled when stderr is not a terminal."""
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False,
                dynamic_ncols=True, disable=not sys.stderr.isatty(), **kw)


def counter(b: tqdm) -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback that moves ``b`` to ``done``."""

    def show(done: int, total: int) -> None:
        b.update(done - b.n)

    return show
