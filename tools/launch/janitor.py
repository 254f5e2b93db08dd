"""The launcher's temporary directory (the run's credentials, the children's stderr), made
and removed by a process of its own, so that no way the launcher ends leaves it behind.

    python -m tools.launch.janitor

Started by the launcher before anything else (tools/launch/supervisor.py), in a session of
its own (a Ctrl-C or a signal to the launcher's group does not reach it), with a pipe on its
stdin whose other end only the launcher holds. It makes the directory (``mkdtemp``, 0700),
writes its path on stdout, then reads its stdin until the end: that comes when the launcher
closes the pipe or dies, however (SIGKILL included: the kernel closes a dead process's
files). Then it removes the directory and exits. A launcher killed at any moment thus leaves
nothing: before the janitor made the directory there is none, after it the janitor removes
it. (The children also remove it when they see the launcher die: agent/lifeline.py.)
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import tempfile

PREFIX = "formation-launch-"  # agent/lifeline.py's DIR_PREFIX


def main() -> int:
    # Only the end of stdin ends it: the launcher's signals are the launcher's.
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)
    path = tempfile.mkdtemp(prefix=PREFIX)
    try:
        os.write(1, (path + "\n").encode())
        while os.read(0, 4096):
            pass
    except OSError:
        pass
    finally:
        shutil.rmtree(path, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
