"""An agent host: several agents of a run in one process, over one Zenoh session.

A machine with fewer cores than agents spends most of a run's CPU on what every process does
for itself (its Zenoh session's threads, the hand-offs between them; docs/performance.md),
not on the agents' own work. A host runs K agents in one process, as ROS 2's component
containers run several nodes in one: each agent is the same ``AgentNode`` as in a process of
its own, in a thread of its own, on a bus of its own (``ZenohBus.share``: its declarations,
its mailbox, its waits) over the host's one session. So every agent still declares, publishes
and subscribes its own keys, and the world, the recorder, ``formation view`` and an agent of
someone else's see the same wire as with one process per agent. A beacon between two agents
of one host goes through the session (Zenoh delivers it to the session's own subscribers),
not around it: its latency is emulated on reception from its stamps like any other's, so a
lockstep run is the reference bit for bit whatever the hosting.

An agent that ends (the run is over, or it fails) undeclares its keys at once, so the world
sees it leave as it would see its process end; a host that dies takes its session, and so
every one of its agents' tokens, with it: the world reports each of them gone.

The threads are daemon threads and the main thread only waits for them: a signal (Ctrl-C,
SIGTERM, the launcher's end) reaches the main thread, which unwinds and closes the session;
the agents' threads, blocked in their receives, end with the process.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence

from agent.bus import BusError
from agent.node import AgentError, AgentNode, Timing
from agent.protocol import Keys
from agent.spec import RunSpec

EXIT_FAILED = 1  # agent/options.py's: an agent of the host did not complete the run
DEFAULT_TIMING = Timing()


def run_agents(bus, keys: Keys, ids: Sequence[int], spec: RunSpec, mode: str,
               log: Callable[[str], None], timing: Timing = DEFAULT_TIMING,
               clock: str = "monotonic") -> int:
    """Take part in the run as the agents ``ids``; the exit status (0: every one of them
    completed the run). One agent runs in this thread on ``bus`` itself, as it always has."""
    if len(ids) == 1:
        return AgentNode(bus, keys, ids[0], spec, mode, log, timing, clock).run()
    return Host(bus, keys, ids, spec, mode, log, timing, clock).run()


class Host:
    def __init__(self, bus, keys: Keys, ids: Sequence[int], spec: RunSpec, mode: str,
                 log: Callable[[str], None], timing: Timing = DEFAULT_TIMING,
                 clock: str = "monotonic") -> None:
        self.bus, self.log = bus, log
        # every id checked before any agent declares anything
        missing = [i for i in ids if i not in spec.ids]
        if missing:
            raise AgentError(f"--id {','.join(map(str, missing))}: the scenario of run "
                             f"'{keys.run}' has no agent {', '.join(map(str, missing))}; its "
                             f"ids are {', '.join(map(str, spec.ids))}")
        self.nodes = [AgentNode(bus.share(), keys, i, spec, mode, log, timing, clock,
                                shared=True) for i in ids]
        memo: dict = {}  # a status is decoded once for all (AgentNode._status)
        for node in self.nodes:
            node.status_memo = memo
        self.statuses: dict[int, int] = {}
        self.ended = threading.Condition()
        self.closing = False

    def run(self) -> int:
        self.bus.wake_on_signal(self._wake)
        threads = [threading.Thread(target=self._agent, args=(node,), daemon=True,
                                    name=f"agent-{node.id}") for node in self.nodes]
        try:
            for t in threads:
                t.start()
            with self.ended:
                while len(self.statuses) < len(self.nodes):
                    self.ended.wait()  # a signal wakes it too (_wake), and is raised here
        finally:
            self.closing = True  # what the threads meet from now on is the host's end
        return max(self.statuses.values())

    def _agent(self, node: AgentNode) -> None:
        status = EXIT_FAILED
        try:
            status = node.run()
        except (AgentError, BusError) as exc:
            if not self.closing:
                self.log(f"agent {node.id}: error: {exc}")
        except Exception as exc:  # noqa: BLE001 (the session closed under it, or a bug)
            if not self.closing:
                self.log(f"agent {node.id}: error: {type(exc).__name__}: {exc}")
        finally:
            node.bus.close()  # its tokens go now: the world sees it leave, as a process's end
            with self.ended:
                self.statuses[node.id] = status
                self.ended.notify()

    def _wake(self) -> None:
        with self.ended:
            self.ended.notify()
