"""The ``/plots`` channel: what the layout's plots draw, about PLOT_POINTS samples a run.

Foxglove Studio 1.48's Plot draws every sample as a point 30 % darker than its series' colour;
at /diagnostics' 100 Hz the points cover the line, and a red, orange and blue came out near
black, brown and navy. With PLOT_POINTS samples over the run (one a second of a minute's run:
a plot's chart is about 320 px wide at 1600 x 900, so about 5 px between two points; at 120
the points still hid the constant lines d and D) the line shows between the points, in its
legend's colour. Nothing is lost by the
thinning: each sample is the extreme of its window (the smallest distance, the largest error
and input), so a dip below d lasting one step still shows; /diagnostics keeps every step.
"""

from __future__ import annotations

from typing import Any

_NUM = {"type": "number"}
_INT = {"type": "integer"}

PLOT_POINTS = 60  # samples a run, whatever its length

SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "formation.Plots",
    "type": "object",
    "properties": {
        "t": _NUM,  # the window's end [s]
        "min_distance": _NUM,  # the smallest over the window (absent with one agent)
        "safety_distance": _NUM, "sensing_distance": _NUM,  # d (the smallest d_ab), D
        "formation_error": _NUM,  # the largest over the window
        "max_abs_u": _NUM,  # the largest over the window
        "agents": {"type": "array", "items": {
            "type": "object", "properties": {"id": _INT, "u_norm": _NUM},
            "required": ["id", "u_norm"], "additionalProperties": False}},
    },
    "required": ["t", "safety_distance", "sensing_distance", "formation_error", "max_abs_u",
                 "agents"],
    "additionalProperties": False,
}


def window_steps(steps: int) -> int:
    """Steps a sample covers, for a run of ``steps`` steps."""
    return max(1, round(steps / PLOT_POINTS))


class Window:
    """The extremes of the /diagnostics messages since the last sample."""

    def __init__(self) -> None:
        self.acc: dict[str, Any] | None = None

    def add(self, diag: dict[str, Any]) -> None:
        a = self.acc
        u = {e["id"]: e["u_norm"] for e in diag["agents"]}
        if a is None:
            self.acc = {"min_distance": diag.get("min_distance"),
                        "safety_distance": diag["safety_distance"],
                        "sensing_distance": diag["sensing_distance"],
                        "formation_error": diag["formation_error"],
                        "max_abs_u": diag["max_abs_u"], "u": u}
            return
        if "min_distance" in diag:
            a["min_distance"] = (diag["min_distance"] if a["min_distance"] is None
                                 else min(a["min_distance"], diag["min_distance"]))
        a["formation_error"] = max(a["formation_error"], diag["formation_error"])
        a["max_abs_u"] = max(a["max_abs_u"], diag["max_abs_u"])
        for k, v in u.items():
            a["u"][k] = max(a["u"].get(k, v), v)

    def take(self, t: float) -> dict[str, Any] | None:
        """The sample of the window ending at sim time t (None if it saw nothing)."""
        a, self.acc = self.acc, None
        if a is None:
            return None
        out = {"t": t}
        if a["min_distance"] is not None:
            out["min_distance"] = a["min_distance"]
        out.update({k: a[k] for k in ("safety_distance", "sensing_distance", "formation_error",
                                      "max_abs_u")})
        out["agents"] = [{"id": k, "u_norm": v} for k, v in a["u"].items()]
        return out
