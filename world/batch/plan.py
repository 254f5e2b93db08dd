"""What the batched engine knows before the first step: B scenarios of one shape as arrays.

One shape: the same agent ids, formation graph (edges and c_ji), dt and number of steps.
Everything else may differ from run to run: the latency model and its seed, the control
law's values, the method, the switch, the saturation, the initial states, the sensing mode,
range and noise. Per-run values are arrays of shape (B, 1, 1) (or (B, 1, 1, 1)) so they
broadcast against (B, N, 2) states and (B, N, N) pairs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from agent.latency import SENSOR_CODE, WORLD, LatencyModel
from agent.saturation import HARD
from agent.sensing import BEACONS, SENSOR
from world.batch.latency import Channel, link_hashes
from world.batch.stalls import Stalls
from world.scenario import Scenario


def _col(values: Sequence, dims: int = 3, dtype=float) -> np.ndarray:
    return np.array(values, dtype=dtype).reshape((-1,) + (1,) * (dims - 1))


def _agents(scs: Sequence[Scenario], value) -> np.ndarray:
    """(B, N, 1): ``value(law)`` of every agent's own law (a heterogeneous team)."""
    return np.array([[value(p) for p in s.laws] for s in scs], dtype=float)[..., None]


@dataclass
class Law:
    """The control law's values: per agent, shaped (B, N, 1) (an agent of a heterogeneous
    team has values of its own), or per run, shaped (B, 1, 1)."""

    eta: np.ndarray  # (B, N, 1)
    M1: np.ndarray  # (B, N, 1)
    M2: np.ndarray  # (B, N, 1)
    lin1: np.ndarray  # (B, N, 1), L = fraction x M of the smooth saturation
    lin2: np.ndarray  # (B, N, 1)
    smooth_sat: np.ndarray  # (B,) bool: the smooth saturation (else the hard clip)
    epsilon: np.ndarray  # (B, N, 1)
    D: np.ndarray  # (B, N, 1)
    band: np.ndarray  # (B, 1, 1), the smooth switch's band (0: eq. 13's step)
    D_minus_band: np.ndarray  # (B, N, 1)
    rpa_gain: np.ndarray  # (B, 1, 1)
    a_max: np.ndarray  # (B, N)
    a_max_on: np.ndarray  # (B, 1) bool
    rvf: np.ndarray  # (B,) bool
    rpa: np.ndarray  # (B,) bool

    @classmethod
    def of(cls, scs: Sequence[Scenario]) -> Law:
        ps = [s.control for s in scs]
        band = [p.switch_band if p.switch == "smooth" else 0.0 for p in ps]
        cut = {id(s): b for s, b in zip(scs, band, strict=True)}
        return cls(
            eta=_agents(scs, lambda p: p.eta), M1=_agents(scs, lambda p: p.M1),
            M2=_agents(scs, lambda p: p.M2),
            lin1=_agents(scs, lambda p: p.saturation_linear_fraction * p.M1),
            lin2=_agents(scs, lambda p: p.saturation_linear_fraction * p.M2),
            smooth_sat=np.array([p.saturation != HARD and p.saturation_linear_fraction < 1.0
                                 for p in ps]),
            epsilon=_agents(scs, lambda p: p.epsilon), D=_agents(scs, lambda p: p.D),
            band=_col(band),
            D_minus_band=np.array([[p.D - cut[id(s)] for p in s.laws] for s in scs])[..., None],
            rpa_gain=_col([p.rpa_gain for p in ps]),
            a_max=_agents(scs, lambda p: p.a_max)[..., 0],
            a_max_on=_col([p.a_max_enabled for p in ps], 2, bool),
            rvf=np.array([p.method == "rvf" for p in ps]),
            rpa=np.array([p.method == "rpa" for p in ps]))


@dataclass
class Graph:
    """The formation graph as index arrays: agent i's neighbours j in N_i (sorted by j, as the
    agent sums them), padded to the largest in-degree."""

    n_in: np.ndarray  # (N, 1) float: n_i
    nb: np.ndarray  # (N, Dm) int: the peer link (j -> i) of each neighbour (0: padding)
    c: np.ndarray  # (N, Dm, 2): c_ji (0 for padding)
    pad: list  # per d: (N, 1) bool, the padding (read as zeros), or None: there is none

    def __post_init__(self) -> None:
        # c[:, d] contiguous: numpy's broadcasting is slow on strided views
        self.cd = [np.ascontiguousarray(self.c[:, d]) for d in range(self.c.shape[1])]

@dataclass
class Plan:
    scenarios: tuple[Scenario, ...]
    ids: tuple[int, ...]
    dt: float
    steps: int
    z0: np.ndarray  # (B, N, 2)
    v0: np.ndarray
    law: Law
    graph: Graph
    links: list[tuple[int, int]]  # peer links (sender id, receiver id)
    src: np.ndarray  # (L,) the sender's index of each peer link
    others: np.ndarray  # (N, N): the peer link (j -> i) at [i, j] (0 where i = j)
    sensor: np.ndarray  # (B,) bool: sensor mode (else beacons)
    range: np.ndarray  # (B, N, 1): each agent's sensor
    noise: np.ndarray  # (B, 1, 1)
    noise_hash: np.ndarray | None  # (B, N, N) uint64 of the sensor noise's links (j -> i)
    sense: Channel
    peer: Channel
    actuate: Channel
    dst: np.ndarray  # (L,): the receiving agent's index of each peer link
    stalls: Stalls

    @property
    def b(self) -> int:
        return len(self.scenarios)

    @cached_property
    def range_uniform(self) -> bool:
        """Every agent of a run has the run's sensor range (no heterogeneous sensing)."""
        return bool((self.range == self.range[:, :1]).all())

    @property
    def n(self) -> int:
        return len(self.ids)


def _graph(sc: Scenario, index: dict[tuple[int, int], int]) -> Graph:
    ids = sc.ids
    nbrs = [sc.neighbours_of(a) for a in ids]
    dm = max((len(x) for x in nbrs), default=0)
    # the padding is read as zeros, with c = 0: it adds 0.0 + 0.0
    nb = np.zeros((len(ids), dm), dtype=np.int64)
    pad = np.ones((len(ids), dm, 1), dtype=bool)
    c = np.zeros((len(ids), dm, 2))
    for i, row in enumerate(nbrs):
        for d, (j, cj) in enumerate(row):
            nb[i, d], pad[i, d], c[i, d] = index[(j, ids[i])], False, cj
    return Graph(np.array([[float(len(x))] for x in nbrs]), nb, c,
                 [pad[:, d] if pad[:, d].any() else None for d in range(dm)])


def _peer_links(scs: Sequence[Scenario]) -> tuple[list[tuple[int, int]], np.ndarray]:
    """Every (sender, receiver) link a beacon of some run travels on, and which runs use it."""
    ids = scs[0].ids
    if any(s.sensing.mode == BEACONS for s in scs):
        links = [(j, i) for i in ids for j in ids if j != i]
    else:
        links = scs[0].beacon_links()
    used = [set(s.beacon_links()) for s in scs]
    exists = np.array([[link in u for link in links] for u in used],
                      dtype=bool).reshape(len(scs), len(links))
    return links, exists


def make_plan(scs: Sequence[Scenario]) -> Plan:
    """The arrays of a batch; the scenarios must be ``batchable`` together."""
    first = scs[0]
    ids, n, dt = first.ids, first.n, first.dt
    links, exists = _peer_links(scs)
    index = {link: k for k, link in enumerate(links)}
    pos = {a: k for k, a in enumerate(ids)}
    others = np.zeros((n, n), dtype=np.int64)
    for i, a in enumerate(ids):
        for j, b in enumerate(ids):
            others[i, j] = index.get((b, a), 0)
    states = [s.initial_state() for s in scs]
    lats: list[LatencyModel] = [s.latency for s in scs]
    noise = [s.sensing.noise if s.sensing.mode == SENSOR else 0.0 for s in scs]
    noise_hash = None
    if any(x > 0 for x in noise):  # src = the sensed agent, dst = the sensing one
        pairs = [(b, a) for a in ids for b in ids]
        noise_hash = link_hashes([s.latency.seed for s in scs], SENSOR_CODE,
                                 pairs).reshape(len(scs), n, n)
    every = np.ones((len(scs), n), dtype=bool)
    return Plan(
        scenarios=tuple(scs), ids=ids, dt=dt, steps=first.steps,
        z0=np.array([z for z, _ in states]), v0=np.array([v for _, v in states]),
        law=Law.of(scs), graph=_graph(first, index), links=links,
        src=np.array([pos[a] for a, _ in links], dtype=np.int64), others=others,
        sensor=np.array([s.sensing.mode == SENSOR for s in scs]),
        range=np.array([[s.sensing.range_of(a) for a in ids] for s in scs])[..., None],
        noise=_col(noise), noise_hash=noise_hash,
        sense=Channel("sense", lats, [(WORLD, a) for a in ids], every, dt),
        peer=Channel("peer", lats, links, exists, dt),
        actuate=Channel("actuate", lats, [(a, WORLD) for a in ids], every, dt),
        dst=np.array([pos[b] for _, b in links], dtype=np.int64),
        stalls=Stalls(lats, ids, dt))
