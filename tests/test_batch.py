"""The batched engine (world/batch/) against the reference simulator: every trajectory bit
for bit and every summary equal, on the paper's scenarios, the smooth switch, RPA, both
sensing modes and random scenes with delay, jitter and loss on every channel."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from world import metrics, scenario, simulator
from world.batch import (
    BatchError,
    batchable,
    simulate_and_summarize,
    simulate_batch,
    summarize_batch,
)
from world.fates import MessageFates
from world.step import StateNotFinite
from world.trajectory import Trajectory

from .conftest import TEN, TWO


def reference(sc):
    traj = simulator.simulate(sc)
    return traj, metrics.summarize(traj, sc)


def assert_same(got: Trajectory, want: Trajectory, what: str) -> None:
    assert got.ids == want.ids and got.dt == want.dt, what
    for name in Trajectory.ARRAYS:
        a, b = getattr(got, name), getattr(want, name)
        assert a.shape == b.shape and a.dtype == b.dtype, f"{what}: {name}"
        if not np.array_equal(a, b):
            k = int(np.flatnonzero(~(a == b).reshape(a.shape[0], -1).all(axis=1))[0])
            raise AssertionError(f"{what}: {name} differs first at step {k}")
    assert got.stats == want.stats, what


def check(scenarios, names, batch=None):
    """Every run of one batch against its reference run; the summaries."""
    trajs, sums = batch or simulate_and_summarize(scenarios)
    assert len(trajs) == len(sums) == len(scenarios)
    for sc, traj, summary, name in zip(scenarios, trajs, sums, names, strict=True):
        want_traj, want_summary = reference(sc)
        assert_same(traj, want_traj, name)
        assert summary == want_summary, name
    # the runs differ, so the batch kept them apart
    assert len({t.z[-1].tobytes() for t in trajs}) == len(trajs)
    return sums


@pytest.mark.slow  # the paper scenarios at full length, twice (engine and reference)
def test_both_paper_scenarios_rvf_and_rpa():
    two = check([scenario.load(TWO, method=m) for m in ("rvf", "rpa")],
                ["two agents rvf (Section 4.1)", "two agents rpa"])
    assert two[0]["converged"] and not two[1]["converged"]  # the paper's 4.1 outcome
    ten = check([scenario.load(TEN, method=m) for m in ("rvf", "rpa")],
                ["ten agents rvf (Section 4.2)", "ten agents rpa"])
    assert all(s["converged"] and s["min_distance"] > 0.5 for s in ten)


def test_the_smooth_switch_rpa_and_both_sensing_modes_in_one_batch():
    cases = {
        "smooth switch": (['controller.switch="smooth"'], "rvf"),
        "smooth saturation": (['controller.saturation="smooth"'], "rvf"),
        "beacons mode with delays": (['sensing.mode="beacons"', "latency.peer.delay=0.05",
                                      "latency.peer.jitter=0.03", "latency.peer.loss=0.2"],
                                     "rvf"),
        "sensor noise, short range, sense delay": (
            ["sensing.noise=0.02", "sensing.range=0.9", "latency.sense.delay=0.02",
             "latency.sense.jitter=0.03", "latency.sense.loss=0.1", "latency.seed=5"], "rvf"),
        "rpa with actuation delay": (["latency.actuate.delay=0.03", "latency.actuate.jitter=0.02",
                                      "latency.actuate.loss=0.1"], "rpa"),
        "no avoidance": (["controller.eta=1.5"], "none"),
        "a_max off, alpha, its own start": (["controller.a_max_enabled=false",
                                             "controller.alpha=0.1",
                                             "agents.1.position=[2.5, 0.3]"], "rvf"),
    }
    scs = [scenario.load(TWO, ["scenario.duration=15", *ov], method=m)
           for ov, m in cases.values()]
    sums = check(scs, list(cases))
    assert sums[0]["rvf_jumps"] == 0 < sums[2]["rvf_jumps"]  # the smooth switch never jumps


def random_scene(seed: int) -> scenario.Scenario:
    """The ten-agent graph with random starts (close together, so that agents meet), law,
    method, switch, sensing and latency: delay, jitter and loss on every channel, and a
    peer link of its own."""
    g = np.random.default_rng(seed)
    angles = np.sort(g.uniform(0, 2 * np.pi, 10))
    radius = g.uniform(1.5, 3.5)
    ov = [f"agents.{a}.position=[{radius * np.cos(t):.6f}, {radius * np.sin(t):.6f}]"
          for a, t in zip(range(1, 11), angles, strict=True)]
    ov += [f"agents.{a}.velocity=[{g.uniform(-0.5, 0.5):.4f}, {g.uniform(-0.5, 0.5):.4f}]"
           for a in (1, 5, 9)]
    ov += ["scenario.duration=4", f"latency.seed={seed}",
           f"controller.epsilon={g.uniform(3, 40):.3f}", f"controller.eta={g.uniform(0.5, 2):.3f}",
           f"controller.a_max={g.uniform(1.5, 4):.3f}",
           f'controller.switch="{g.choice(["step", "smooth"])}"',
           f'sensing.mode="{g.choice(["sensor", "beacons"])}"',
           f"sensing.range={g.uniform(0.8, 1.4):.3f}", f"sensing.noise={g.choice([0, 0.01])}"]
    for ch in ("sense", "peer", "actuate"):
        ov += [f"latency.{ch}.delay={g.uniform(0, 0.06):.3f}",
               f"latency.{ch}.jitter={g.uniform(0.005, 0.05):.3f}",
               f"latency.{ch}.loss={g.uniform(0.01, 0.3):.3f}"]
    sc = scenario.load(TEN, ov, method=str(g.choice(["rvf", "rpa"])))
    return scenario.from_dict({**sc.resolved, "latency": {
        **sc.resolved["latency"], "links": [{"from": 3, "to": 2, "delay": 0.08, "loss": 0.5}]}},
        where=f"random scene {seed}")


@pytest.fixture(scope="module")
def scenes():
    scs = [random_scene(s) for s in range(20)]
    return scs, simulate_and_summarize(scs)


def test_twenty_random_scenes_with_latency_on_every_channel_in_one_batch(scenes):
    scs, batch = scenes
    sums = check(scs, [f"random scene {s}" for s in range(20)], batch)
    assert {s["method"] for s in sums} == {"rvf", "rpa"}
    assert all(all(s["messages_lost"].values()) for s in sums)  # every channel lost some
    assert sum(bool(s["collisions"]) for s in sums) > 0  # the scenes are not all trivial


def test_batches_split_by_max_batch_give_the_same_summaries_and_report_progress(scenes):
    scs, (_, sums) = scenes
    seen = []
    assert summarize_batch(scs[:5], max_batch=2, progress=seen.append) == sums[:5]
    assert seen == [2, 4, 5]


def test_batchable_names_why_scenarios_cannot_share_a_batch():
    two, ten = scenario.load(TWO), scenario.load(TEN)
    assert batchable([ten, scenario.load(TEN, ["controller.epsilon=9"], method="rpa")]) is None
    why = batchable([two, ten])
    assert why is not None and "agents" in why and "\n" not in why
    with pytest.raises(BatchError, match="agents"):
        summarize_batch([two, ten])
    assert "dt" in batchable([two, scenario.load(TWO, ["scenario.dt=0.02"])])
    assert "steps" in batchable([two, scenario.load(TWO, ["scenario.duration=10"])])
    other = scenario.from_dict({**two.resolved, "edges": two.resolved["edges"][:1]})
    assert "graph" in batchable([two, other])
    replayed = dataclasses.replace(two, latency=MessageFates(dt=two.dt, steps=two.steps))
    assert "latency" in batchable([two, replayed])


def test_a_run_that_flies_apart_ends_as_its_reference_run_does():
    ok = scenario.load(TWO, ["scenario.duration=1"])
    # 1e-101 m apart: the RPA's 1 / d^3 overflows, and with no a_max bound so does the state
    wild = scenario.load(TWO, ["scenario.duration=1", "controller.a_max_enabled=false",
                               "agents.1.position=[1e-101, 0.0]",
                               "agents.2.position=[-1e-101, 0.0]"], method="rpa")
    with pytest.raises(StateNotFinite) as want:
        simulator.simulate(wild)
    for run in (simulate_batch, summarize_batch):
        with pytest.raises(StateNotFinite) as got:
            run([ok, wild])
        assert str(got.value) == str(want.value)
    assert simulate_batch([ok])[0].same_as(simulator.simulate(ok))
