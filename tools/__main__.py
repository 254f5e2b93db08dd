"""``python -m tools COMMAND``: the ``formation`` command (the launcher starts its recorder
so)."""

import os
import signal
import sys


def _early(signum, frame):  # until agent.lifeline's own handler is in place
    raise KeyboardInterrupt


if not os.environ.get("FORMATION_PARENT"):  # a user's command: from its very first line
    signal.signal(signal.SIGINT, _early)
    signal.signal(signal.SIGTERM, _early)
try:
    from agent.lifeline import ENV, bind_to_parent, enter, enter_command, unwind_on_signals
except KeyboardInterrupt:
    sys.stderr.write("formation: interrupted\n")
    sys.exit(130)

if os.environ.get(ENV):  # a child of a launcher: its lifeline says how it ends
    bind_to_parent()  # before the heavy imports: a launcher that dies meanwhile takes us along
    enter("tools.cli")
unwind_on_signals()  # a user's command: a signal during the imports ends it with one line


def _main() -> int:
    from tools.cli import main

    return main()


enter_command(_main, "formation")
