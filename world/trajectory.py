"""The whole record of a run: states, inputs, and what the controllers did, step by step."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np


@dataclass
class Trajectory:
    """Arrays indexed by step k (time k dt) and by agent, in the order of ``ids``.

    z, v: (K+1, n, 2), states at steps 0..K. u, gamma, beta: (K, n, 2), the command applied
    over [k dt, (k+1) dt) and the terms of the command each agent last computed.
    active: (K, n, n), active[k, i, j] is agent i's delta_ij at step k (its own view).
    amax: (K, n), the a_max bound scaled agent i's command at step k.
    """

    ids: tuple[int, ...]
    dt: float
    z: np.ndarray
    v: np.ndarray
    u: np.ndarray
    gamma: np.ndarray
    beta: np.ndarray
    active: np.ndarray
    amax: np.ndarray
    stats: dict = field(default_factory=dict)

    @classmethod
    def empty(cls, ids: tuple[int, ...], steps: int, dt: float) -> Trajectory:
        n = len(ids)
        return cls(
            ids=ids, dt=dt,
            z=np.zeros((steps + 1, n, 2)), v=np.zeros((steps + 1, n, 2)),
            u=np.zeros((steps, n, 2)), gamma=np.zeros((steps, n, 2)),
            beta=np.zeros((steps, n, 2)),
            active=np.zeros((steps, n, n), dtype=bool), amax=np.zeros((steps, n), dtype=bool))

    @cached_property
    def index(self) -> dict[int, int]:
        """Agent id -> its position in the arrays."""
        return {a: k for k, a in enumerate(self.ids)}

    def record_command(self, k: int, i: int, gamma: tuple[float, float],
                       beta: tuple[float, float], amax: bool, active: Iterable[int]) -> None:
        """What agent index i's command for step k was made of; ``active`` names the agents
        whose delta_ij was on (ids the run does not have are ignored)."""
        self.gamma[k, i] = gamma
        self.beta[k, i] = beta
        self.amax[k, i] = amax
        row = self.active[k, i]
        row[:] = False
        for j in active:
            col = self.index.get(j)
            if col is not None:
                row[col] = True

    def truncated(self, steps: int) -> Trajectory:
        """The trajectory cut to its first ``steps`` steps (states 0..steps): what is known of
        a run that ended early."""
        return Trajectory(ids=self.ids, dt=self.dt, z=self.z[:steps + 1], v=self.v[:steps + 1],
                          u=self.u[:steps], gamma=self.gamma[:steps], beta=self.beta[:steps],
                          active=self.active[:steps], amax=self.amax[:steps],
                          stats=dict(self.stats))

    @property
    def steps(self) -> int:
        return self.u.shape[0]

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.steps + 1) * self.dt

    ARRAYS = ("z", "v", "u", "gamma", "beta", "active", "amax")

    def save(self, path: str) -> None:
        """Write the arrays to an .npz file (bit-exact)."""
        np.savez(path, ids=np.array(self.ids), dt=np.array(self.dt),
                 **{name: getattr(self, name) for name in self.ARRAYS})

    @classmethod
    def load(cls, path: str) -> Trajectory:
        with np.load(path) as f:
            return cls(ids=tuple(int(a) for a in f["ids"]), dt=float(f["dt"]),
                       **{name: f[name] for name in cls.ARRAYS})

    def same_as(self, other: Trajectory) -> bool:
        """Bit-identical states and inputs."""
        return (self.ids == other.ids and np.array_equal(self.z, other.z)
                and np.array_equal(self.v, other.v) and np.array_equal(self.u, other.u))
