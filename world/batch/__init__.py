"""The batched engine: many runs of one scenario shape stepped together as numpy arrays.

``summarize_batch(scenarios)`` gives, for each scenario, exactly what
``metrics.summarize(simulator.simulate(sc), sc)`` gives, every key and the audit included,
tens of times faster than one run after the other; ``simulate_batch`` gives the trajectories
themselves. One shape: the same agent ids, formation graph, dt and duration. Within a batch
everything else may differ: latency (delays, jitter, loss, per-link models, seeds), the law's
values (epsilon, M1, M2, eta, a_max, ...), method (rvf, rpa, none), the switch, the
saturation, the initial states, the sensing mode, range and noise. ``batchable`` says why
scenarios cannot share a batch. docs/batch.md describes the engine and its exactness.

Exactness: no function differs from the reference. Every operation is the reference's, in
its order (where numpy's vectorised function and Python's scalar one disagreed, math.hypot
and numpy.hypot, numpy's pairwise sums, both sides now use one formula; the smooth
saturation's tanh is ``math.tanh`` element by element), so each run's trajectory is the
reference's bit for bit and its summary equal key for key (tests/test_batch.py).

How it is organised: this package's __init__ is its API; plan.py (the scenarios as arrays),
latency.py (the latency model for all messages of a step), law.py (the control law and the
sensor), engine.py (the step loop, the views, the actuation hold), metrics.py (the summary,
streamed step by step so that no trajectory is kept).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from agent.errors import FormationError
from agent.latency import LatencyModel
from world.batch.engine import Engine
from world.batch.metrics import Streams
from world.batch.plan import make_plan
from world.scenario import Scenario
from world.trajectory import Trajectory

MAX_BATCH = 250  # runs stepped together by default: see docs/batch.md for the measurements


class BatchError(FormationError, ValueError):
    """Scenarios the engine cannot run together; str() is the one-line reason."""


def shape(sc: Scenario) -> tuple:
    """What the runs of one batch must share: the agents, the formation graph with its
    labels, dt and the number of steps (a sweep cuts its grid into one group per shape)."""
    return (sc.ids, tuple(sorted((e.src, e.dst, e.c) for e in sc.edges)), sc.dt, sc.steps)


def batchable(scenarios: Sequence[Scenario]) -> str | None:
    """None if these scenarios can run in batches on the engine, else one line saying why
    not (different agents, graph, dt or duration, or a latency the engine does not model)."""
    if not scenarios:
        return None
    first = scenarios[0]
    for sc in scenarios:
        if type(sc.latency) is not LatencyModel:
            return (f"{sc.path}: its latency is {type(sc.latency).__name__} (recorded message "
                    "fates); the batched engine models only the scenario's latency model")
    for sc in scenarios[1:]:
        if sc.ids != first.ids:
            return (f"the scenarios differ in their agents ({first.n} agents {_ids(first)} vs "
                    f"{sc.n} agents {_ids(sc)}); a batch runs one shape")
        a, b = shape(first), shape(sc)
        if a[1] != b[1]:
            return (f"the scenarios differ in their formation graph ({first.path} vs "
                    f"{sc.path}); a batch runs one graph")
        if a[2] != b[2]:
            return f"the scenarios differ in dt ({first.dt:g} vs {sc.dt:g} s); a batch runs one"
        if a[3] != b[3]:
            return (f"the scenarios differ in their number of steps ({first.steps} vs "
                    f"{sc.steps}); a batch runs one duration")
    return None


def _ids(sc: Scenario) -> str:
    ids = sc.ids
    return f"{ids[0]}..{ids[-1]}" if len(ids) > 3 else ", ".join(map(str, ids))


def _check(scenarios: Sequence[Scenario]) -> None:
    why = batchable(scenarios)
    if why is not None:
        raise BatchError(why)


class _Recorder:
    """Keeps every run's whole trajectory (simulate_batch: small batches)."""

    def __init__(self, b: int, n: int, steps: int) -> None:
        self.z = np.zeros((b, steps + 1, n, 2))
        self.v = np.zeros((b, steps + 1, n, 2))
        self.u = np.zeros((b, steps, n, 2))
        self.gamma = np.zeros((b, steps, n, 2))
        self.beta = np.zeros((b, steps, n, 2))
        self.active = np.zeros((b, steps, n, n), dtype=bool)
        self.amax = np.zeros((b, steps, n), dtype=bool)

    def state(self, k, z, v, dpair) -> None:
        self.z[:, k], self.v[:, k] = z, v

    def step(self, k, u, gamma, beta, active, amax) -> None:
        self.u[:, k], self.gamma[:, k], self.beta[:, k] = u, gamma, beta
        self.active[:, k], self.amax[:, k] = active.dense(), amax


def simulate_batch(scenarios: Sequence[Scenario]) -> list[Trajectory]:
    """The trajectories of one batch, as ``world.simulator.simulate`` gives them (bit for
    bit). A run whose state stops being finite is handed to the reference simulator, which
    raises ``StateNotFinite`` for it as it would alone."""
    _check(scenarios)
    if not scenarios:
        return []
    plan = make_plan(scenarios)
    rec = _Recorder(plan.b, plan.n, plan.steps)
    engine = Engine(plan)
    lost = engine.run(rec)
    _reference_for_broken(scenarios, engine.finite)
    return _trajectories(plan, rec, lost)


class _Both:
    """Records the trajectories and streams the summaries of one engine run."""

    def __init__(self, *observers) -> None:
        self.observers = observers

    def state(self, *a) -> None:
        for o in self.observers:
            o.state(*a)

    def step(self, *a) -> None:
        for o in self.observers:
            o.step(*a)


def simulate_and_summarize(scenarios: Sequence[Scenario]
                           ) -> tuple[list[Trajectory], list[dict]]:
    """``simulate_batch`` and ``summarize_batch`` of one batch from one run of the engine."""
    _check(scenarios)
    if not scenarios:
        return [], []
    plan = make_plan(scenarios)
    rec, streams = _Recorder(plan.b, plan.n, plan.steps), Streams(plan)
    engine = Engine(plan)
    lost = engine.run(_Both(rec, streams))
    _reference_for_broken(scenarios, engine.finite)
    return _trajectories(plan, rec, lost), streams.summaries(lost)


def _trajectories(plan, rec: _Recorder, lost: dict[str, np.ndarray]) -> list[Trajectory]:
    return [Trajectory(ids=plan.ids, dt=plan.dt, z=rec.z[b], v=rec.v[b], u=rec.u[b],
                       gamma=rec.gamma[b], beta=rec.beta[b], active=rec.active[b],
                       amax=rec.amax[b],
                       stats={"lost": {ch: int(lost[ch][b]) for ch in lost}})
            for b in range(plan.b)]


def _reference_for_broken(scenarios: Sequence[Scenario], finite: np.ndarray) -> None:
    """Runs that flew apart (NaN or infinity) end as the reference ends them."""
    from world import simulator

    for b in np.flatnonzero(~finite).tolist():
        simulator.simulate(scenarios[b])  # raises StateNotFinite, with its step and agent


def summarize_batch(scenarios: Sequence[Scenario], *, max_batch: int = MAX_BATCH,
                    progress: Callable[[int], None] | None = None) -> list[dict]:
    """For each scenario, exactly what ``metrics.summarize(simulator.simulate(sc), sc)``
    returns (every key, the audit included), computed ``max_batch`` runs at a time;
    ``progress(k)`` is called with the number of runs finished. A run whose state stops
    being finite raises the reference's ``StateNotFinite``, as its reference run would."""
    _check(scenarios)
    out: list[dict] = []
    for start in range(0, len(scenarios), max(1, max_batch)):
        chunk = scenarios[start:start + max(1, max_batch)]
        plan = make_plan(chunk)
        streams = Streams(plan)
        engine = Engine(plan)
        lost = engine.run(streams)
        _reference_for_broken(chunk, engine.finite)
        out += streams.summaries(lost)
        if progress is not None:
            progress(len(out))
    return out
