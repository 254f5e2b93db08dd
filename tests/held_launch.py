"""``python -m tests.held_launch N MARKER ARGS...``: ``formation ARGS`` (a launch) that holds
its spawning of agents once N of them are started, for tests/test_supervision.py.

A test that wants its signal to land while the launcher starts the agents cannot hope for it
on a busy machine (20 signals aimed at that moment landed there 0 to 6 times at load 20,
issue 23): this launcher writes MARKER (the pid of the N-th agent) and then waits before
spawning the next, so a signal sent once MARKER exists lands, certainly, between two spawns
with N agents started. Nothing else of the launcher changes: the hold is a wait of the
launcher's main thread, where the spawning loop runs, and it ends by itself after HOLD
seconds (a test that never signals still ends).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

HOLD = 60.0  # [s]


def _hold_after(n: int, marker: Path) -> None:
    from tools.launch import supervisor

    spawn = supervisor.Launch._spawn
    started = 0

    def held(self, name, args, stdout=None, agents=()):
        nonlocal started
        child = spawn(self, name, args, stdout, agents)
        if agents:  # an agent's process (or a host's)
            started += 1
            if started == n:
                marker.write_text(str(child.proc.pid))
                end = time.monotonic() + HOLD
                while time.monotonic() < end:  # where the signal lands
                    time.sleep(0.01)
        return child

    supervisor.Launch._spawn = held


def main() -> None:
    n, marker, args = int(sys.argv[1]), Path(sys.argv[2]), sys.argv[3:]
    from agent.lifeline import enter_command

    def command() -> int:
        _hold_after(n, marker)
        from tools.cli import main as formation

        return formation(args)

    enter_command(command, "formation")


if __name__ == "__main__":
    main()
