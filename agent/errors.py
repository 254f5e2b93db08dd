"""The one base class of every error formation-lab reports, and the tree under it.

Every error below says what went wrong in one line (``str(exc)``), naming the file, key,
option or process concerned; the command line prints it and exits with status 2 for a user's
mistake, 1 for a run that failed. Errors of the libraries underneath (Zenoh, mcap, tomllib,
argparse) are converted into one of these where they are raised, with ``raise ... from exc``.

    FormationError              agent/errors.py
    ├── UsageError              agent/options.py            a command-line mistake (exit 2)
    ├── ScenarioError           world/scenario/values.py    a scenario file or --set value
    ├── ProtocolError           agent/protocol/base.py      a payload or key off the protocol
    ├── BusError                agent/bus.py                a bus (Zenoh session) that fails
    ├── NoWorld                 agent/discovery.py          no world answered the params query
    ├── AgentError              agent/node.py               an agent process cannot go on
    ├── RunFailed               world/node.py               the world cannot complete the run
    ├── LaunchFailed            tools/launch/supervisor.py  a launch that did not complete
    ├── RecorderError           tools/log/record_node.py
    ├── LogError                tools/log/records.py        a file that is not a readable log
    ├── LogExists               tools/log/recorder.py       a log already at the path
    ├── ReplayError             tools/live/replay.py
    ├── ViewError               tools/live/view.py
    └── SweepError              tools/sweep/grid.py         a bad --vary or sweep directory
"""

from __future__ import annotations


class FormationError(Exception):
    """Anything formation-lab reports to a user; str() is one line."""
