"""The latency model: per-channel delay, jitter and loss, hashed (splitmix64), no state."""

from __future__ import annotations

import random
from collections import Counter

import pytest

from agent.latency import CHANNELS, WORLD, LatencyModel, LinkModel, _mix

from .conftest import TWO

DT = 0.01
N_MSG = 20000


def _fates(model: LatencyModel, channel: str, src: int, dst: int, n: int = N_MSG):
    return [model.delivery(channel, src, dst, k, DT) for k in range(n)]


def test_zero_model_delivers_at_send_step():
    m = LatencyModel()
    assert m.is_zero
    for ch in CHANNELS:
        for k in (0, 1, 17, 10**6):
            assert m.delivery(ch, WORLD if ch != "peer" else 2, 3, k, DT) == k
    assert m.max_delay() == 0.0


def test_zero_channels_deliver_at_send_step_when_others_are_not():
    m = LatencyModel(peer=LinkModel(delay=0.1, jitter=0.05, loss=0.5), seed=3)
    assert not m.is_zero
    for k in range(200):
        assert m.delivery("sense", WORLD, 1, k, DT) == k
        assert m.delivery("actuate", 1, WORLD, k, DT) == k


@pytest.mark.parametrize(
    ("delay", "steps"),
    [
        (0.05, 5),   # the brief's case: exactly 5 steps
        (0.07, 7),   # 0.07 / 0.01 = 7.000000000000001: the 1e-9 tolerance makes it 7
        (0.14, 14),  # 14.000000000000002
        (0.28, 28),  # 28.000000000000004
        (0.051, 6),  # not a whole number of steps: the next step
        (0.0501, 6),
        (0.001, 1),  # any positive delay below dt still waits one step
        (0.01, 1),
    ],
)
def test_fixed_delay_steps(delay, steps):
    m = LatencyModel(peer=LinkModel(delay=delay))
    for k in (0, 3, 1000):
        assert m.delivery("peer", 1, 2, k, DT) == k + steps
    assert m.min_delay_steps("peer", 1, 2, DT) == steps


def test_fixed_delay_on_every_channel():
    link = LinkModel(delay=0.05)
    m = LatencyModel(sense=link, peer=link, actuate=link)
    assert m.delivery("sense", WORLD, 0, 10, DT) == 15
    assert m.delivery("peer", 0, 1, 10, DT) == 15
    assert m.delivery("actuate", 0, WORLD, 10, DT) == 15


def test_jitter_spreads_within_delay_and_delay_plus_jitter():
    # delay 0.02 + jitter * U, U in [0, 1): the delay lies in [0.02, 0.05), so the delivery
    # is 2 to 5 steps after sending; 3, 4 and 5 each take about a third (2 only when U ~ 0).
    m = LatencyModel(peer=LinkModel(delay=0.02, jitter=0.03), seed=11)
    lags = [d - k for k, d in enumerate(_fates(m, "peer", 1, 2))]
    assert all(d is not None for d in lags)
    assert min(lags) >= 2
    assert max(lags) <= 5
    counts = Counter(lags)
    for lag in (3, 4, 5):
        assert abs(counts[lag] / N_MSG - 1 / 3) < 0.02
    assert m.max_delay() == pytest.approx(0.05)
    assert m.min_delay_steps("peer", 1, 2, DT) == 2


def test_jitter_is_uniform_in_finer_bins():
    # with jitter 0.1 over dt 0.01 the lag beyond the delay spreads over 10 steps evenly
    m = LatencyModel(actuate=LinkModel(delay=0.0, jitter=0.1), seed=5)
    lags = [d - k for k, d in enumerate(_fates(m, "actuate", 4, WORLD))]
    counts = Counter(lags)
    assert set(counts) <= set(range(0, 11))
    for lag in range(1, 11):
        assert abs(counts[lag] / N_MSG - 0.1) < 0.015


@pytest.mark.parametrize("loss", [0.3, 0.05, 0.8])
def test_loss_fraction_close_to_probability(loss):
    m = LatencyModel(peer=LinkModel(delay=0.03, loss=loss), seed=42)
    fates = _fates(m, "peer", 2, 7)
    lost = sum(f is None for f in fates)
    assert abs(lost / N_MSG - loss) < 0.02
    # what is not lost arrives with the delay
    assert all(f == k + 3 for k, f in enumerate(fates) if f is not None)


def test_no_loss_never_drops():
    m = LatencyModel(sense=LinkModel(jitter=0.02), seed=1)
    assert all(f is not None for f in _fates(m, "sense", WORLD, 0, 2000))


def test_determinism_same_inputs_same_fate():
    link = LinkModel(delay=0.02, jitter=0.05, loss=0.3)
    m1 = LatencyModel(sense=link, peer=link, actuate=link, seed=1234)
    m2 = LatencyModel(sense=link, peer=link, actuate=link, seed=1234)
    keys = [(ch, src, dst, k) for ch in CHANNELS for src in (WORLD, 0, 3) for dst in (0, 5)
            for k in range(300)]
    first = {key: m1.delivery(key[0], key[1], key[2], key[3], DT) for key in keys}
    shuffled = list(keys)
    random.Random(7).shuffle(shuffled)
    # another model object with the same seed, asked in another order, agrees on every message
    for key in shuffled:
        assert m2.delivery(key[0], key[1], key[2], key[3], DT) == first[key]
        assert m1.delivery(key[0], key[1], key[2], key[3], DT) == first[key]


def test_different_seed_different_pattern():
    link = LinkModel(delay=0.02, jitter=0.05, loss=0.3)
    a = _fates(LatencyModel(peer=link, seed=1), "peer", 1, 2, 2000)
    b = _fates(LatencyModel(peer=link, seed=2), "peer", 1, 2, 2000)
    lost_a = {k for k, f in enumerate(a) if f is None}
    lost_b = {k for k, f in enumerate(b) if f is None}
    assert lost_a != lost_b
    # independent patterns overlap about loss^2 of the time, far from identical
    assert len(lost_a & lost_b) / 2000 < 0.2
    assert sum(x != y for x, y in zip(a, b, strict=True)) > 1000


def test_channel_and_link_enter_the_hash():
    link = LinkModel(loss=0.5)
    m = LatencyModel(sense=link, peer=link, actuate=link, seed=9)
    peer12 = _fates(m, "peer", 1, 2, 2000)
    assert peer12 != _fates(m, "peer", 2, 1, 2000)
    assert peer12 != _fates(m, "peer", 1, 3, 2000)
    assert _fates(m, "sense", 1, 2, 2000) != _fates(m, "actuate", 1, 2, 2000)
    assert peer12 != _fates(m, "sense", 1, 2, 2000)


def test_per_link_override_applies_only_to_named_peer_link():
    m = LatencyModel(
        sense=LinkModel(delay=0.02),
        peer=LinkModel(delay=0.03),
        actuate=LinkModel(delay=0.04),
        links={(1, 2): LinkModel(delay=0.1)},
    )
    assert m.delivery("peer", 1, 2, 0, DT) == 10   # the override
    assert m.delivery("peer", 2, 1, 0, DT) == 3    # reverse direction: channel default
    assert m.delivery("peer", 1, 3, 0, DT) == 3
    assert m.delivery("peer", 0, 2, 0, DT) == 3
    assert m.delivery("sense", 1, 2, 0, DT) == 2   # other channels ignore peer overrides
    assert m.delivery("actuate", 1, 2, 0, DT) == 4
    assert m.link("peer", 1, 2) == LinkModel(delay=0.1)
    assert m.min_delay_steps("peer", 1, 2, DT) == 10
    assert m.max_delay() == pytest.approx(0.1)


def test_per_link_override_can_make_one_link_perfect():
    m = LatencyModel(peer=LinkModel(delay=0.05, loss=0.9), links={(3, 4): LinkModel()}, seed=2)
    assert not m.is_zero
    assert all(m.delivery("peer", 3, 4, k, DT) == k for k in range(500))
    lost = sum(m.delivery("peer", 4, 3, k, DT) is None for k in range(500))
    assert lost > 350


def test_lossy_override_on_zero_model():
    m = LatencyModel(links={(0, 1): LinkModel(loss=0.5)}, seed=0)
    assert not m.is_zero
    assert any(m.delivery("peer", 0, 1, k, DT) is None for k in range(100))
    assert all(m.delivery("peer", 1, 0, k, DT) == k for k in range(100))


def test_mix_is_splitmix64():
    # Reference outputs of splitmix64 seeded with 0 (state advances by the golden gamma).
    gamma = 0x9E3779B97F4A7C15
    mask = (1 << 64) - 1
    expected = [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F, 0xF88BB8A8724C81EC]
    assert [_mix((k * gamma) & mask) for k in range(4)] == expected


def test_jitter_independent_of_loss():
    # The delay of the messages that get through is spread as evenly as without loss: the
    # jitter and the loss draws are independent (lost messages are not the quick ones).
    m = LatencyModel(peer=LinkModel(delay=0.0, jitter=0.1, loss=0.5), seed=21)
    lags = [f - k for k, f in enumerate(_fates(m, "peer", 0, 1, 40000)) if f is not None]
    counts = Counter(lags)
    for lag in range(1, 11):
        assert abs(counts[lag] / len(lags) - 0.1) < 0.015


def test_simulator_counts_the_losses_the_model_predicts():
    from agent.latency import lost_counts
    from world import scenario, simulator

    sc = scenario.load(TWO,
                       ["scenario.duration=3", "latency.peer.loss=0.2", "latency.sense.loss=0.1",
                        "latency.actuate.loss=0.3", "latency.seed=4"])
    live = simulator.simulate(sc).stats["lost"]
    assert live == sc.lost_counts()
    assert live == lost_counts(sc.latency, sc.ids, sc.steps, sc.dt, sc.beacon_links())
    assert live["peer"] > 0 and live["sense"] > 0 and live["actuate"] > 0
