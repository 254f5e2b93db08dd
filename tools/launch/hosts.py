"""How ``formation launch --agents-per-process K`` packs a run's agents into processes.

K = 1 (the default) is one OS process per agent, as every paper scenario and the README run.
With K > 1, the agents in the scenario's order are cut into groups of K (the last may be
smaller), each group one process with one Zenoh session (agent/host.py), started as
``formation agent --id A-B`` and, in a closed run, with its own credentials, which allow
exactly its agents' keys (tools/launch/security.py).
"""

from __future__ import annotations

from collections.abc import Sequence

from agent.options import id_ranges


def partition(ids: Sequence[int], per_process: int) -> list[list[int]]:
    """The groups of ``per_process`` agents, in the scenario's order."""
    if per_process < 1:
        raise ValueError(f"agents per process must be >= 1, got {per_process}")
    ids = list(ids)
    return [ids[n:n + per_process] for n in range(0, len(ids), per_process)]


def process_name(group: Sequence[int]) -> str:
    """How the launcher names a group's process in what it says: "agent 3", or "host of
    agents 0-4" (its agents named, so that a host's death names every agent it took)."""
    if len(group) == 1:
        return f"agent {group[0]}"
    return f"host of agents {id_ranges(group)}"
