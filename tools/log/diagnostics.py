"""The ``/diagnostics`` channel: per step, what no single wire message says.

One message per world state: the smallest pairwise distance and its pair, the run's safety and
sensing distances d and D (constant: a plot draws them as lines beside it, whatever the run's
values), the formation error
max |ztilde_i| (ztilde = L z - c), the pairs whose repulsion is on, the agents whose a_max bound
acted, and per agent its applied input u_i (and |u_i|) and its nearest neighbour. Every
channel Foxglove plots does not depend on the run id, so one layout serves every run of a scenario.

The JSON Schema keeps to what Foxglove Studio 1.48's and Lichtblick's schema parser
(parseJsonSchema) reads: one type per field (no ``["number", "null"]``), no arrays of
arrays, every object with its properties. A value that does not exist (the nearest neighbour
of a lone agent) is left out of the message, and the field is not required.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from agent.protocol import CommandMsg, WorldState
from world.metrics import pairwise_distances
from world.scenario import Scenario

_INT = {"type": "integer"}
_NUM = {"type": "number"}
_VEC = {"type": "object", "properties": {"x": _NUM, "y": _NUM}, "required": ["x", "y"],
        "additionalProperties": False}
_PAIR = {"type": "object", "properties": {"a": _INT, "b": _INT}, "required": ["a", "b"],
         "additionalProperties": False}

SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "formation.Diagnostics",
    "type": "object",
    "properties": {
        "step": _INT,
        "t": _NUM,  # sim time [s]
        "min_distance": _NUM,  # absent with fewer than two agents
        "min_distance_pair": _PAIR,
        "safety_distance": _NUM,  # d
        "sensing_distance": _NUM,  # D
        "formation_error": _NUM,
        "active_pairs": {"type": "array", "items": _PAIR},
        "n_active_pairs": _INT,
        "amax_agents": {"type": "array", "items": _INT},
        "amax_acted": {"type": "boolean"},
        "max_abs_u": _NUM,  # the largest |u| component over the agents
        "agents": {"type": "array", "items": {
            "type": "object",
            "properties": {"id": _INT, "u": _VEC, "u_norm": _NUM, "nearest": _NUM,
                           "nearest_agent": _INT},
            "required": ["id", "u", "u_norm"], "additionalProperties": False}},
    },
    "required": ["step", "t", "safety_distance", "sensing_distance", "formation_error",
                 "active_pairs", "n_active_pairs", "amax_agents", "amax_acted", "max_abs_u",
                 "agents"],
    "additionalProperties": False,
}


def of_step(sc: Scenario, lap: np.ndarray, c: np.ndarray, st: WorldState,
            cmds: Mapping[int, CommandMsg]) -> tuple[dict[str, Any], list[tuple[int, int]]]:
    """The diagnostics of one world state (with the commands of its step), and its active
    pairs (a < b) for the scene."""
    ids = sc.ids
    z = np.array([a.z for a in st.agents], dtype=float).reshape(len(ids), 2)
    pairs = sorted({(min(a, j), max(a, j)) for a, cm in cmds.items() for j in cm.active})
    amax = sorted(a for a, cm in cmds.items() if cm.amax)
    err = lap @ z - c
    u = [a.u for a in st.agents]
    diag: dict[str, Any] = {"step": st.step, "t": st.t}
    agents = [{"id": a.id, "u": {"x": a.u[0], "y": a.u[1]}, "u_norm": math.hypot(*a.u)}
              for a in st.agents]
    if len(ids) >= 2:
        dist = pairwise_distances(z[None])[0]
        q = int(np.argmin(dist))
        iu, ju = np.triu_indices(len(ids), k=1)
        diag["min_distance"] = float(dist[q])
        diag["min_distance_pair"] = {"a": ids[iu[q]], "b": ids[ju[q]]}
        full = np.linalg.norm(z[:, None, :] - z[None, :, :], axis=2)
        np.fill_diagonal(full, np.inf)
        for k, entry in enumerate(agents):
            j = int(np.argmin(full[k]))
            entry["nearest"] = float(full[k, j])
            entry["nearest_agent"] = ids[j]
    diag.update({
        "safety_distance": sc.control.d, "sensing_distance": sc.control.D,
        "formation_error": float(np.max(np.abs(err))) if err.size else 0.0,
        "active_pairs": [{"a": a, "b": b} for a, b in pairs], "n_active_pairs": len(pairs),
        "amax_agents": amax, "amax_acted": bool(amax),
        "max_abs_u": float(np.max(np.abs(u))) if u else 0.0,
        "agents": agents})
    return diag, pairs
