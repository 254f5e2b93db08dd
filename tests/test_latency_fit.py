"""The latency fit (issue 18): a log made by a known model gives that model back, within
stated tolerances; ``formation latency fit`` refuses what it cannot fit in one line."""

from __future__ import annotations

import numpy as np
import pytest

from agent.latency import WORLD, LatencyModel
from agent.links import Bursts, BurstState, LinkModel
from agent.stalls import SharedStalls, StallModel, Stalls
from agent.tables import Table
from world import latency_fit, scenario

from .conftest import TEN
from .synthetic_fates import synthetic_fates

# a two-minute synthetic run and its fit: about 10 s on a quiet machine, more beside others
pytestmark = pytest.mark.timeout(300)

DT = 0.01
STEPS = 12000  # two minutes: enough events for the rates to be read to about 15 %


def late(p: float) -> LinkModel:
    return LinkModel(delays=Table((0.0, DT), (1.0 - p, p)))


def known_model(seed: int = 4) -> LatencyModel:
    """Own stalls of 1-3 steps, shared events of 4-8 steps stalling 70 % of the agents, a
    two-state actuate channel (one chain for all) with per-agent lateness, and peer links
    that use a beacon one step late 80 % of the time."""
    sc = scenario.load(TEN)
    lengths = Table((0.01, 0.02, 0.03), (6.0, 3.0, 1.0))
    own = {a: StallModel(rate=0.3 + 0.05 * k, lengths=lengths) for k, a in enumerate(sc.ids)}
    shared = SharedStalls(rate=0.25, lengths=Table((0.04, 0.08), (1.0, 1.0)), share=0.7,
                          world=False)
    good = {a: 0.01 + 0.004 * k for k, a in enumerate(sc.ids)}
    bad = {a: 0.5 + 0.04 * k for k, a in enumerate(sc.ids)}
    nxt = (Table((1.0,), (1.0,)), Table((0.0,), (1.0,)))

    def chain(p_bad: float) -> Bursts:
        return Bursts((BurstState(0.4, None, nxt[0]), BurstState(0.05, late(p_bad), nxt[1])),
                      scope="channel")

    return LatencyModel(
        seed=seed, stalls=Stalls(agents=StallModel(), world=StallModel(), by_agent=own,
                                 shared=shared),
        ends={("actuate", a): late(good[a]) for a in sc.ids},
        bursts={"actuate": chain(float(np.mean(list(bad.values()))))},
        link_bursts={("actuate", a, WORLD): chain(bad[a]) for a in sc.ids},
        peer=LinkModel(delays=Table((0.0, DT), (0.2, 0.8))))


@pytest.fixture(scope="module")
def fitted():
    sc = scenario.load(TEN)
    model = known_model()
    fates = synthetic_fates(model, sc.ids, sc.beacon_links(), STEPS, DT)
    return model, latency_fit.fit(fates, sc.ids, STEPS, DT, sc.beacon_links(), states=2), sc


def test_the_fit_finds_each_agents_stall_rate_and_the_lengths(fitted):
    model, fit, sc = fitted
    seconds = STEPS * DT
    wants = [model.stalls.by_agent[a].rate for a in sc.ids]
    gots = [fit.model.stalls.by_agent[a].rate for a in sc.ids]
    for a, want, got in zip(sc.ids, wants, gots, strict=True):
        # a count of stalls is Poisson: within three standard deviations of what was drawn
        assert abs(got - want) * seconds <= 3 * np.sqrt(want * seconds) + 2, (a, want, got)
    # merged with a neighbour or inside a shared event, a few stalls go unseen
    assert np.mean(gots) == pytest.approx(np.mean(wants), rel=0.1)
    lengths = fit.model.stalls.by_agent[sc.ids[0]].lengths
    assert lengths.mean() == pytest.approx(model.stalls.by_agent[sc.ids[0]].lengths.mean(),
                                           rel=0.15)


def test_the_fit_finds_the_shared_events(fitted):
    model, fit, _ = fitted
    want, got = model.stalls.shared, fit.model.stalls.shared
    assert got.rate == pytest.approx(want.rate, rel=0.25)
    assert got.share == pytest.approx(want.share, abs=0.12)
    assert got.lengths.mean() == pytest.approx(want.lengths.mean(), rel=0.25)
    assert not got.world


def test_the_fit_finds_the_actuate_channels_two_states(fitted):
    model, fit, sc = fitted
    b = fit.model.bursts["actuate"]
    assert b.scope == "channel" and len(b.states) == 2
    assert b.states[0].mean == pytest.approx(0.4, rel=0.3)
    assert b.states[1].mean == pytest.approx(0.05, rel=0.3)
    for a in sc.ids:
        p_good = 1 - fit.model.ends[("actuate", a)].delays.weights[0]
        want_good = 1 - model.ends[("actuate", a)].delays.weights[0]
        assert p_good == pytest.approx(want_good, abs=0.015), a
        bad = fit.model.link_bursts[("actuate", a, WORLD)].states[1].link.delays
        want_bad = model.link_bursts[("actuate", a, WORLD)].states[1].link.delays
        assert 1 - bad.weights[0] / bad.total == pytest.approx(
            1 - want_bad.weights[0] / want_bad.total, abs=0.1), a


def test_the_fit_finds_each_peer_links_lags(fitted):
    _, fit, sc = fitted
    for link in sc.beacon_links():
        d = fit.model.links[link].delays
        share_late = sum(w for v, w in zip(d.values, d.weights, strict=True) if v > 0) / d.total
        # a beacon overtaken before it was used counts as one step late: the share of late
        # ones comes out a little above the model's 0.8
        assert 0.78 <= share_late <= 0.86, (link, share_late)


def test_a_log_without_stalls_or_lateness_fits_a_model_without_them():
    sc = scenario.load(TEN)
    plain = LatencyModel(seed=1)
    fates = synthetic_fates(plain, sc.ids, sc.beacon_links(), 2000, DT)
    fit = latency_fit.fit(fates, sc.ids, 2000, DT, sc.beacon_links())
    assert fit.model.stalls.is_zero and not fit.model.bursts
    assert all(m.delays.values == (0.0,) for m in fit.model.links.values())
