"""The fixed scenes of ``formation conformance``: each a scenario (as the TOML data of a file),
a mode and whether the run is closed.

They are short (a second of sim time or less) so that the whole kit costs seconds, and each
starts where its part of the law acts from the first steps: the two agents already close and
closing in (RVF, RPA, the smooth switch within D at once), every input large enough for the
a_max bound, latency with jitter and loss on every channel, stalls, shared stalls, bursts and
delay tables (the parts of the fates an agent computes).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

# Two agents swapping places on the x axis (configs/paper_two_agents.toml), started 0.9 m
# apart (within D) and closing at 1 m/s: the avoidance and the a_max bound act at once.
TWO: dict[str, Any] = {
    "scenario": {"name": "conformance-two", "method": "rvf", "dt": 0.01, "duration": 0.8,
                 "seed": 0, "agent_radius": 0.2},
    "controller": {"D": 1.0, "d": 0.5, "M1": 0.9, "M2": 2.0, "eta": 1.0, "epsilon": 29.0,
                   "a_max": 2.0, "a_max_enabled": True},
    "agents": [{"id": 1, "position": [0.45, 0.05], "velocity": [-0.5, 0.0]},
               {"id": 2, "position": [-0.45, 0.0], "velocity": [0.5, 0.0]}],
    "edges": [{"from": 2, "to": 1, "c": [-4.0, 0.0]}, {"from": 1, "to": 2, "c": [4.0, 0.0]}],
}

# jitter and loss on every channel
EVERY_CHANNEL = {"seed": 11,
                 "sense": {"delay": 0.01, "jitter": 0.03, "loss": 0.1},
                 "peer": {"delay": 0.02, "jitter": 0.04, "loss": 0.15},
                 "actuate": {"delay": 0.0, "jitter": 0.02, "loss": 0.1}}

# stalls (own, the world's, one agent's), shared stalls, bursts on a link and on a channel,
# delay tables, a per-link value on every channel
CORRELATED = {
    "seed": 5,
    "sense": {"delay": 0.0, "jitter": 0.01, "loss": 0.05},
    "peer": {"delay": 0.01, "jitter": 0.02, "loss": 0.05,
             "bursts": {"mean_good": 0.1, "mean_bad": 0.05, "delay": 0.05, "loss": 0.3}},
    "actuate": {"delays": {"values": [0.0, 0.01, 0.02], "weights": [0.9, 0.08, 0.02]},
                "bursts": {"scope": "channel", "states": [
                    {"mean": 0.2, "next": [0, 0.7, 0.3]},
                    {"mean": 0.05, "next": [1, 0, 0], "delay": 0.01},
                    {"mean": 0.03, "next": [1, 0, 0], "loss": 0.8}]}},
    "links": [{"from": 2, "to": 1, "delay": 0.03, "bursts": {"mean_bad": 0.1, "loss": 0.5}},
              {"channel": "sense", "to": 2,
               "delays": {"values": [0.0, 0.02], "weights": [0.5, 0.5]}},
              {"channel": "actuate", "from": 1, "delay": 0.01}],
    "stalls": {"rate": 3.0, "length": {"pareto": 1.5, "min": 0.02, "max": 0.1},
               "world": {"rate": 2.0, "length": 0.03},
               "agent": [{"id": 2, "rate": 5.0,
                          "length": {"exponential": 0.02, "max": 0.08}}]},
    "shared_stalls": {"rate": 4.0, "length": {"values": [0.01, 0.03], "weights": [2, 1]},
                      "share": 0.6},
}


@dataclass(frozen=True)
class Scene:
    name: str
    what: str
    data: dict[str, Any]
    mode: str = "lockstep"
    closed: bool = False
    # realtime: the reference is the run's own message fates replayed (formation simulate
    # --latency-from), so only u, z and v are compared (what a command was made of is
    # recorded from the newest command, not the one applied)
    arrays: tuple[str, ...] = field(default=("gamma", "beta", "active", "amax", "u", "z", "v"))


def _two(**over: Any) -> dict[str, Any]:
    data = copy.deepcopy(TWO)
    for key, value in over.items():
        section, _, name = key.partition(".")
        if name:
            data.setdefault(section, {})[name] = value
        else:
            data[section] = value
    return data


def _ten(paper_ten: dict[str, Any], **over: Any) -> dict[str, Any]:
    data = copy.deepcopy(paper_ten)
    data["scenario"] = {**data["scenario"], "name": "conformance-ten", "duration": 0.6}
    for a in data["agents"]:  # the paper's start pulled together: every agent within D of
        a["position"] = [0.35 * x for x in a["position"]]  # another from the first step
    for key, value in over.items():
        section, _, name = key.partition(".")
        data.setdefault(section, {})[name] = value
    return data


def scenes(paper_ten: dict[str, Any]) -> list[Scene]:
    """Every scene, in the order they run; ``paper_ten``: configs/paper_ten_agents.toml."""
    hetero = _two(**{"controller.switch": "smooth", "controller.switch_band": 0.3,
                     "controller.saturation": "smooth",
                     "controller.saturation_linear_fraction": 0.7})
    hetero["agents"][0] = {**hetero["agents"][0], "a_max": 2.5, "epsilon": 35.0, "D": 1.2}
    return [
        Scene("two", "the paper's two agents, RVF, sensor mode", _two()),
        Scene("two-beacons", "two agents, beacons mode", _two(**{"sensing.mode": "beacons"})),
        Scene("ten", "the paper's ten agents, sensor mode", _ten(paper_ten)),
        Scene("ten-latency-beacons", "ten agents, beacons mode, jitter and loss on every "
              "channel", _ten(paper_ten, **{"sensing.mode": "beacons"}) | {
                  "latency": EVERY_CHANNEL}),
        Scene("latency-noise", "two agents, jitter and loss on every channel, sensor noise",
              _two(latency=EVERY_CHANNEL, **{"sensing.noise": 0.02})),
        Scene("stalls-bursts", "stalls, shared stalls, bursts, delay tables, per-link values",
              _two(latency=CORRELATED)),
        Scene("rpa", "the repulsive potential (RPA)", _two(**{"scenario.method": "rpa"})),
        Scene("smooth-hetero", "smooth switch, smooth saturation, an agent's own a_max, "
              "epsilon and D", hetero),
        Scene("closed", "a closed run (credentials)", _two(), closed=True),
        Scene("realtime", "a realtime run, jitter and loss on every channel",
              _two(latency=EVERY_CHANNEL), mode="realtime", arrays=("u", "z", "v")),
    ]
