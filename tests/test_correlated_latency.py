"""Delays as they really come (issue 18): process stalls, shared stalls, bursty links (a
Markov chain per link or per channel), per-link values on every channel and empirical delay
tables. Each is a pure function of the run's hash, so the reference simulator, the batched
engine and a lockstep launch give the same trajectory bit for bit; each bad value is one line.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from agent.latency import WORLD, LatencyModel
from agent.links import Bursts, Chain, LinkModel
from agent.protocol.params import decode_params, encode_params
from agent.stalls import Schedule, SharedStalls, StallModel, Stalls
from agent.tables import Table
from world import metrics, scenario, simulator
from world.batch import simulate_and_summarize
from world.batch.plan import make_plan
from world.trajectory import Trajectory

from .conftest import TEN, TWO, run_formation

DT = 0.01
EVERYTHING = Path(__file__).parent / "data" / "every_latency_component.toml"


def ten_with_everything(duration: float, **sensing) -> dict:
    data = tomllib.loads(TEN.read_text())
    data["latency"] = tomllib.loads(EVERYTHING.read_text())["latency"]
    data["scenario"]["duration"] = duration
    data["sensing"] = dict(sensing)
    return data


# --- the rules, one part at a time ---------------------------------------------------------


def test_a_table_draws_the_first_entry_whose_cumulative_weight_exceeds_u():
    t = Table((0.1, 0.2, 0.3, 0.4), (1.0, 0.0, 2.0, 1.0))
    assert t.draw(0.0) == 0.1
    assert t.draw(0.2499999) == 0.1
    assert t.draw(0.25) == 0.3  # the zero weight is never drawn
    assert t.draw(0.7499999) == 0.3 and t.draw(0.75) == 0.4
    assert t.draw(0.9999999999) == 0.4
    assert abs(t.mean() - 0.275) < 1e-12


def test_a_stalled_sender_sends_nothing_and_a_stalled_receiver_takes_it_when_it_wakes():
    stalls = Stalls(agents=StallModel(rate=5.0, lengths=Table((0.05,), (1.0,))))
    m = LatencyModel(stalls=stalls, seed=3)
    s1, s2 = m.schedule(1, DT), m.schedule(2, DT)
    stalled1 = [k for k in range(3000) if s1.stalled(k)]
    assert stalled1, "agent 1 never stalled: the test could not fail"
    for k in range(3000):
        due = m.delivery("peer", 1, 2, k, DT)
        if s1.stalled(k):
            assert due is None
        else:
            assert due == s2.wake(k) and not s2.stalled(due)
            assert all(s2.stalled(j) for j in range(k, due))
    # the world's own schedule: it stalls as the agents do unless told otherwise
    assert any(m.schedule(WORLD, DT).stalled(k) for k in range(3000))
    spared = LatencyModel(stalls=Stalls(agents=stalls.agents, world=StallModel()), seed=3)
    assert not any(spared.schedule(WORLD, DT).stalled(k) for k in range(3000))


def test_stalls_last_their_length_and_overlapping_ones_merge():
    length = 0.07  # 7 steps
    sched = Schedule(Stalls(agents=StallModel(rate=20.0, lengths=Table((length,), (1.0,)))),
                     seed=1, process=4, dt=DT)
    flags = [sched.stalled(k) for k in range(20000)]
    runs, r = [], 0
    for f in flags + [False]:
        if f:
            r += 1
        elif r:
            runs.append(r)
            r = 0
    assert min(runs) >= 7  # every stall is at least its length
    assert max(runs) > 7  # at 20 stalls a second, some overlap and merge
    # starts at rate dt per step, each 7 steps: the stalled share of a renewal of that kind
    p = 20.0 * DT
    assert abs(np.mean(flags) - (1 - (1 - p) ** 7)) < 0.02


def test_shared_stalls_hit_many_processes_at_the_same_steps():
    shared = SharedStalls(rate=2.0, lengths=Table((0.1,), (1.0,)), share=0.8)
    m = LatencyModel(stalls=Stalls(shared=shared), seed=9)
    flags = np.array([[m.schedule(a, DT).stalled(k) for k in range(6000)] for a in range(1, 11)])
    together = flags.sum(axis=0)
    q = flags.mean()
    assert q > 0.05
    # independent processes with this stalled share would rarely have 6 of 10 at once
    assert (together >= 6).mean() > 0.5 * q
    nobody_else = LatencyModel(stalls=Stalls(shared=SharedStalls(rate=2.0, lengths=Table(
        (0.1,), (1.0,)), share=0.8, world=False)), seed=9)
    assert not any(nobody_else.schedule(WORLD, DT).stalled(k) for k in range(6000))


def test_a_two_state_chain_spends_its_share_of_time_bad_and_a_channel_chain_is_one():
    b = Bursts.gilbert_elliott(0.5, 0.1, LinkModel(delay=0.05), scope="link")
    chain = Chain(b, 3, 22, 1, 2, DT)
    bad = np.array([chain.state(k) for k in range(60000)])
    assert abs(bad.mean() - 0.1 / 0.6) < 0.03
    runs = np.diff(np.flatnonzero(np.diff(bad) != 0))
    assert 5 < runs.mean() < 40  # sojourns of 10 and 50 steps on average
    m = LatencyModel(peer=LinkModel(), bursts={"peer": b}, seed=3)
    a12 = [m.chain("peer", 1, 2, DT).state(k) for k in range(3000)]
    a13 = [m.chain("peer", 1, 3, DT).state(k) for k in range(3000)]
    assert a12 != a13  # one chain per link
    c = LatencyModel(peer=LinkModel(), seed=3,
                     bursts={"peer": Bursts.gilbert_elliott(0.5, 0.1, LinkModel(delay=0.05),
                                                            scope="channel")})
    assert [c.chain("peer", 1, 2, DT).state(k) for k in range(3000)] == \
        [c.chain("peer", 4, 3, DT).state(k) for k in range(3000)]
    # in the bad state the bad values apply, in the good one the channel's own
    for k in range(3000):
        due = c.delivery("peer", 1, 2, k, DT)
        assert due == k + (5 if c.chain("peer", 1, 2, DT).state(k) else 0)


def test_an_empirical_delay_table_gives_its_lags_in_its_shares():
    m = LatencyModel(actuate=LinkModel(delays=Table((0.0, 0.01, 0.03), (0.7, 0.2, 0.1))), seed=2)
    lags = np.array([m.delivery("actuate", 1, WORLD, k, DT) - k for k in range(20000)])
    for lag, share in ((0, 0.7), (1, 0.2), (3, 0.1)):
        assert abs((lags == lag).mean() - share) < 0.015
    assert m.min_delay_steps("actuate", 1, WORLD, DT) == 0 and m.max_delay() == 0.03


# --- the scenario's table ---------------------------------------------------------------------


def test_every_component_loads_and_survives_the_resolved_form_and_the_wire():
    sc = scenario.from_dict(ten_with_everything(5.0), where="every")
    lat = sc.latency
    assert lat.correlated and {"peer", "actuate"} <= set(lat.bursts)
    assert lat.stalls.by_agent and lat.stalls.world is not None and lat.link_bursts
    again = scenario.from_dict(json.loads(json.dumps(sc.resolved)), where="resolved")
    assert again.latency == lat
    wire = decode_params(encode_params(sc.run_spec(), sc.resolved, {})).spec.latency
    assert wire == lat
    # a Pareto length is a table over whole steps, its weights those of the law
    pareto = lat.stalls.agents.lengths
    assert pareto.form == {"pareto": 1.5, "min": 0.02, "max": 1.0}
    # lengths in (0.02, 0.03] s last 3 steps: the first value with any weight is 0.03
    assert pareto.values[0] == 0.03 and pareto.values[-1] == 1.0
    assert all(round(v / DT, 9) == round(v / DT) for v in pareto.values)
    assert pareto.weights[0] == pytest.approx(1 - (0.02 / 0.03) ** 1.5)


@pytest.mark.timeout(300)  # four 4 s ten-agent runs on the reference, beside the batch
@pytest.mark.parametrize("mode", ["sensor", "beacons"])
def test_reference_and_batched_engine_agree_bit_for_bit_with_every_component(mode):
    scs = [scenario.from_dict({**ten_with_everything(4.0, mode=mode),
                               "latency": {**ten_with_everything(4.0)["latency"], "seed": s}},
                              where="every") for s in (1, 2)]
    trajs, sums = simulate_and_summarize(scs)
    for sc, tr, sm in zip(scs, trajs, sums, strict=True):
        ref = simulator.simulate(sc)
        for f in ("z", "v", "u", "gamma", "beta", "active", "amax"):
            assert np.array_equal(getattr(tr, f), getattr(ref, f)), f
        assert tr.stats["lost"] == ref.stats["lost"] == sc.lost_counts()
        assert sm == metrics.summarize(ref, sc)
    # the components changed the run, so the comparison could have failed
    plain = scenario.from_dict({**ten_with_everything(4.0, mode=mode), "latency": {}})
    assert not simulator.simulate(plain).same_as(trajs[0])


@pytest.mark.timeout(300)
@pytest.mark.parametrize("mode", ["sensor", "beacons"])
def test_stalls_alone_batched_engine_is_the_reference_bit_for_bit(mode):
    """Stalls with no delay anywhere: every channel delivers at once except around stalls,
    the batched engine's own path for that (this step read from what was sent, the ring only
    for what a waking receiver takes)."""
    stalls = {"rate": 3.0, "length": {"values": [0.01, 0.05, 0.3], "weights": [6, 3, 1]}}
    shared = {"rate": 1.0, "length": 0.04, "share": 0.5, "world": True}
    scs = [scenario.from_dict({**ten_with_everything(4.0, mode=mode), "latency": {
        "seed": s, "stalls": stalls, "shared_stalls": shared}}, where="stalls") for s in (1, 2)]
    plan = make_plan(scs)
    assert all(ch.at_once and not ch.zero for ch in (plan.sense, plan.peer, plan.actuate))
    trajs, _ = simulate_and_summarize(scs)
    for sc, tr in zip(scs, trajs, strict=True):
        ref = simulator.simulate(sc)
        for f in ("z", "v", "u", "gamma", "beta", "active", "amax"):
            assert np.array_equal(getattr(tr, f), getattr(ref, f)), f
        assert tr.stats["lost"] == ref.stats["lost"] == sc.lost_counts()
    plain = scenario.from_dict({**ten_with_everything(4.0, mode=mode), "latency": {}})
    assert not simulator.simulate(plain).same_as(trajs[0])


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["sensor", "beacons"])
def test_a_lockstep_launch_is_the_reference_bit_for_bit_with_every_component(mode, tmp_path):
    config = tmp_path / "every.toml"
    config.write_text(TEN.read_text() + "\n" + EVERYTHING.read_text())
    overrides = ["scenario.duration=6", f"sensing.mode={mode}"]
    saved = tmp_path / "run.npz"
    sets = [x for o in overrides for x in ("--set", o)]
    r = run_formation("launch", config, *sets, "--save", saved, "--json", "--no-record",
                      timeout=600)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    sc = scenario.load(config, overrides)
    reference = simulator.simulate(sc)
    got = Trajectory.load(saved)
    assert got.same_as(reference)
    for f in ("active", "amax", "beta", "gamma"):
        assert np.array_equal(getattr(got, f), getattr(reference, f)), f
    assert summary["messages_lost"] == sc.lost_counts()
    assert all(summary["messages_lost"][ch] > 0 for ch in ("sense", "peer", "actuate"))


# --- bad values: one line each, exit status 2 ---------------------------------------------------


@pytest.mark.parametrize("override, needles", [
    ("latency.stalls.rate=-1", ["latency.stalls.rate", "stalls per second in [0, 1/dt = 100]"]),
    ("latency.stalls.rate=500", ["latency.stalls.rate", "got 500"]),
    ("latency.stalls.rate=1", ["latency.stalls.length", "missing key"]),
    ("latency.stalls.length=\"long\"", ["latency.stalls.length", "{pareto = ALPHA"]),
    ("latency.stalls.length=-0.1", ["latency.stalls.length", "> 0, got -0.1"]),
    ("latency.stalls.length={values=[0.1],weights=[]}", ["latency.stalls.length",
                                                         "same length"]),
    ("latency.stalls.length={values=[0.1,-1],weights=[1,1]}", ["latency.stalls.length.values",
                                                               "> 0, got -1"]),
    ("latency.stalls.length={values=[0.1],weights=[0]}", ["latency.stalls.length.weights",
                                                          "some weight must be > 0"]),
    ("latency.stalls.length={pareto=1.5,max=2}", ["latency.stalls.length", "pareto = ALPHA"]),
    ("latency.stalls.length={pareto=1.5,min=1,max=0.5}", ["latency.stalls.length.max",
                                                          "at least min"]),
    ("latency.stalls.length={exponential=0.1,max=1e9}", ["latency.stalls.length.max",
                                                         "at most 10000 steps"]),
    ("latency.shared_stalls.share=1.5", ["latency.shared_stalls.share", "in [0, 1]"]),
    ("latency.shared_stalls.share=-0.1", ["latency.shared_stalls.share", "got -0.1"]),
    ("latency.shared_stalls.world=3", ["latency.shared_stalls.world", "true or false"]),
    ("latency.peer.bursts.mean_good=0.001", ["latency.peer.bursts.mean_good", ">= dt = 0.01"]),
    ("latency.peer.bursts.loss=1.5", ["latency.peer.bursts.loss", "probability in [0, 1)"]),
    ("latency.peer.bursts.scope=\"planet\"", ["latency.peer.bursts.scope", "link, channel"]),
    ("latency.peer.loss=-0.5", ["latency.peer.loss", "probability in [0, 1)"]),
    ("latency.actuate.delays={values=[0.01],weights=[1]}", ["latency.actuate.delays"]),
    ("latency.actuate.delay=0.1", ["latency.actuate.delays", "replaces delay and jitter"]),
])
def test_a_bad_correlated_value_is_one_line(override, needles, formation):
    sets = ["--set", override]
    if override.startswith("latency.actuate.delay="):  # beside a table of delays
        sets += ["--set", "latency.actuate.delays={values=[0.01],weights=[1]}"]
    elif override.startswith("latency.actuate.delays"):  # valid: runs, and the lags are its
        r = formation("simulate", TWO, "--set", "scenario.duration=1", *sets, "--json")
        assert r.returncode == 0, r.stderr
        return
    r = formation("simulate", TWO, "--set", "scenario.duration=1", *sets, "--json")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


@pytest.mark.parametrize("table, needles", [
    ('[[latency.links]]\nchannel = "sense"\nfrom = 1\nto = 2\n', ["latency.links[0].from",
                                                                  "other end is the world"]),
    ('[[latency.links]]\nchannel = "actuate"\nfrom = 9\n', ["latency.links[0].from",
                                                           "no agent has id 9"]),
    ('[[latency.links]]\nchannel = "radio"\nfrom = 1\n', ["latency.links[0].channel"]),
    ('[[latency.links]]\nfrom = 1\nto = 2\nbursts = { loss = 0.5 }\n',
     ["latency.links[0].bursts", "no bursts for a link to differ from"]),
    ('[latency.actuate.bursts]\nstates = [{ mean = 1, next = [0, 1] }, { mean = 0.1, '
     'next = [0.5, 0.5] }]\n', ["latency.actuate.bursts.states[1].next", "its own (1) 0"]),
    ('[latency.actuate.bursts]\nstates = [{ mean = 1 }]\n',
     ["latency.actuate.bursts.states", "2 to 16 state tables"]),
    ('[latency.actuate.bursts]\nscope = "channel"\nmean_good = 1\nmean_bad = 0.1\nloss = 0.3\n'
     '[[latency.links]]\nchannel = "actuate"\nfrom = 1\nbursts = { mean_bad = 0.5 }\n',
     ["latency.links[0].bursts.mean_bad", "only the bad state's values may differ"]),
    ('[[latency.stalls.agent]]\nid = 7\nrate = 1\nlength = 0.1\n',
     ["latency.stalls.agent[0].id", "one of the scenario's agents"]),
])
def test_a_bad_latency_table_is_one_line(table, needles, tmp_path, formation):
    config = tmp_path / "bad.toml"
    config.write_text(TWO.read_text() + "\n" + table)
    r = formation("simulate", config, "--set", "scenario.duration=1")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def test_the_worked_example_of_latency_md():
    """docs/latency.md's worked example of stalls and bursts, to the step."""
    m = LatencyModel(peer=LinkModel(delay=0.01, loss=0.1), seed=7,
                     stalls=Stalls(agents=StallModel(rate=8.0, lengths=Table((0.02, 0.04),
                                                                             (3.0, 1.0)))),
                     bursts={"peer": Bursts.gilbert_elliott(0.08, 0.03, LinkModel(delay=0.03))})
    assert [m.delivery("peer", 2, 1, k, DT) for k in range(16)] == \
        [1, 2, 3, 6, None, None, None, None, 9, 14, 14, 14, 14, 14, 15, None]
    chain = m.chain("peer", 2, 1, DT)
    assert [chain.state(k) for k in range(16)] == [0, 0, 0, 0, 1, 1, 0, 0, 0, 1, 1, 0, 0, 0,
                                                   0, 0]
    assert [k for k in range(16) if m.schedule(2, DT).stalled(k)] == [4, 5, 6, 7, 15]
    assert [k for k in range(16) if m.schedule(1, DT).stalled(k)] == [4, 5, 12, 13]


def test_the_audit_names_only_the_parts_of_the_model_that_are_on():
    stalls = Stalls(agents=StallModel(rate=1.0, lengths=Table((0.02,), (1.0,))))
    assert LatencyModel(stalls=stalls).describe() == "communication latency: process stalls"
    assert LatencyModel(peer=LinkModel(delay=0.1)).describe() == \
        "communication latency: delays up to 0.1 s"
    both = LatencyModel(peer=LinkModel(loss=0.1), bursts={
        "peer": Bursts.gilbert_elliott(0.08, 0.03, LinkModel(delay=0.03))})
    assert both.describe() == "communication latency: delays up to 0.03 s, loss, bursts on peer"
