"""``formation latency fit LOG``: the latency model fitted to a realtime run's log
(world/latency_fit.py), checked against the run it came from, and written out as a scenario
whose ``[latency]`` table is the fit.

The check compares the same statistics on the run's own message fates and on draws of the
fitted model: per channel the stale share, the longest stale run on one link and the share of
steps at which half of the agents were stale (what bursts are), the agents' stalls (runs of
steps with no new sense, their lengths and how often several agents stalled together), and
the lags until each message was first used (per channel, pooled over links, and per link in
``--json``). A draw's messages are read as the run's are: a message counts as used at the
first step its receiver held it, so one overtaken by a newer one is never used.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.latency import WORLD, LatencyModel
from world import latency_fit
from world.batch.fates import deliveries
from world.fates import MessageFates, fates_from_log
from world.latency_fit import Fit, runs


class NotRealtime(ValueError):
    """The log is not a realtime run's: its fates are its scenario's model, nothing to fit."""


@dataclass
class LogFit:
    log: Any  # tools.log.reader.Log
    fates: MessageFates
    fit: Fit
    check: dict  # statistic -> real and draws (see ``compare``)


def fit_log(log, *, states: int = 3, draws: int = 5) -> LogFit:
    mode = log.meta.get("mode", "?")
    if mode != "realtime":
        raise NotRealtime(f"{log.path}: a {mode} run: only a realtime run's log says which "
                          "beacons each command used, so only it has fates to fit (a lockstep "
                          "or simulated run's delays are its scenario's own latency model)")
    sc = log.scenario
    fates = fates_from_log(log)
    if not fates.table:
        raise NotRealtime(f"{log.path}: the log holds no command or state to read fates from")
    fit = latency_fit.fit(fates, sc.ids, sc.steps, sc.dt, sc.beacon_links(),
                          seed=sc.latency.seed, states=states)
    return LogFit(log, fates, fit, compare(fates, fit.model, sc, draws))


def compare(fates, model: LatencyModel, sc, draws: int) -> dict:
    """Each statistic of the run's fates beside the same of ``draws`` draws of ``model``
    (seeds 0 .. draws - 1): {"real": x, "draws": [x, ...]}."""
    real = statistics(real_lags(fates, sc), sc)
    drawn = [statistics(lags, sc) for lags in drawn_lags(model, sc, draws)]
    return {key: {"real": real[key], "draws": [d[key] for d in drawn]} for key in real}


def links_of(sc) -> dict[str, list[tuple[int, int]]]:
    return {"sense": [(WORLD, a) for a in sc.ids], "peer": sc.beacon_links(),
            "actuate": [(a, WORLD) for a in sc.ids]}


def real_lags(fates, sc) -> dict[str, np.ndarray]:
    """channel -> (links, steps): each message's lag until first used (-1: never)."""
    out = {}
    for ch, links in links_of(sc).items():
        rows = [latency_fit.lags(fates, ch, s, d, sc.steps, sc.dt) for s, d in links]
        out[ch] = np.array(rows) if rows else np.zeros((0, sc.steps), dtype=np.int64)
    return out


def drawn_lags(model: LatencyModel, sc, draws: int) -> list[dict[str, np.ndarray]]:
    """The same for draws of ``model`` with seeds 0 .. draws - 1 (on the batched engine's
    channels: the reference's fates), read as first use."""
    models = [dataclasses.replace(model, seed=s, _memo={}) for s in range(draws)]
    due = deliveries(models, sc.ids, sc.beacon_links(), sc.steps, sc.dt)
    k = np.arange(sc.steps)
    out = []
    for b in range(draws):
        lags = {}
        for ch, arr in due.items():
            lag = np.where(arr[b] >= 0, arr[b] - k, -1)
            lags[ch] = np.array([first_use(row) for row in lag]) if len(lag) else lag
        out.append(lags)
    return out


def statistics(lags: dict[str, np.ndarray], sc) -> dict:
    """The statistics of one set of fates, given as lags until first use."""
    out: dict[str, Any] = {}
    for ch in ("sense", "actuate"):
        lag = lags[ch]
        stale = lag != 0
        out[f"{ch}_stale"] = float(stale.mean())
        out[f"{ch}_longest"] = int(max((n for row in stale for _, n in runs(row)), default=0))
        out[f"{ch}_half"] = float((stale.sum(axis=0) * 2 >= len(stale)).mean())
        if ch == "sense":  # an agent that takes no new sense at a step: stalled, as seen
            lengths = [n for row in stale for _, n in runs(row)]
            out["stall_count"] = len(lengths)
            out["stall_p50"], out["stall_p99"] = _q(lengths, 0.5), _q(lengths, 0.99)
            out["stall_max"] = max(lengths, default=0)
            out["costall"] = float((stale.sum(axis=0) >= 2).mean())
        out[f"{ch}_lag"] = _quantiles(lag)
    peer = lags["peer"]
    out["peer_stale"] = float((peer != 0).mean()) if peer.size else 0.0
    out["peer_lag"] = _quantiles(peer)
    out["peer_links"] = {f"{j}->{i}": _quantiles(row[None])
                         for (j, i), row in zip(sc.beacon_links(), peer, strict=True)}
    return out


def first_use(lag: np.ndarray) -> np.ndarray:
    """Delivery lags (-1: lost) as lags until first use: the receiver holds the newest
    message delivered so far, so a message overtaken before it was delivered is never used."""
    steps = len(lag)
    k = np.arange(steps)
    due = np.where(lag >= 0, k + lag, -1)
    newest = np.full(steps, -1, dtype=np.int64)
    ok = (due >= 0) & (due < steps)
    np.maximum.at(newest, due[ok], k[ok])
    held = np.maximum.accumulate(newest)
    out = np.full(steps, -1, dtype=np.int64)
    change = np.flatnonzero(np.diff(np.concatenate(([-1], held))) != 0)
    firsts = held[change]
    good = firsts >= 0
    out[firsts[good]] = change[good] - firsts[good]
    return out


def _q(values, q: float) -> float:
    return float(np.quantile(values, q)) if len(values) else 0.0


def _quantiles(lag: np.ndarray) -> dict:
    used = lag[lag >= 0]
    if not used.size:
        return {"p50": None, "p95": None, "p99": None, "never": 1.0 if lag.size else 0.0}
    return {"p50": float(np.quantile(used, 0.5)), "p95": float(np.quantile(used, 0.95)),
            "p99": float(np.quantile(used, 0.99)),
            "never": float((lag < 0).mean())}


# --- the output --------------------------------------------------------------------------------


def scenario_data(log, model: LatencyModel) -> dict:
    """The recorded run's scenario with ``model`` as its latency, as TOML data."""
    data = {k: v for k, v in log.scenario.resolved.items() if k != "latency"}
    return {**data, "latency": model.to_dict(explicit=True)}


ROWS = [  # (key, label, unit): what the text report shows, in order
    ("sense_stale", "sense: stale share", ""), ("sense_longest", "sense: longest stale run",
                                                 " steps"),
    ("sense_half", "sense: steps with half the agents stale", ""),
    ("actuate_stale", "actuate: stale share", ""),
    ("actuate_longest", "actuate: longest stale run", " steps"),
    ("actuate_half", "actuate: steps with half the agents stale", ""),
    ("peer_stale", "peer: stale share", ""),
    ("stall_count", "stalls (runs of steps without a new sense)", ""),
    ("stall_p50", "stall length p50", " steps"), ("stall_p99", "stall length p99", " steps"),
    ("stall_max", "stall length max", " steps"),
    ("costall", "steps with two agents or more stalled", ""),
]


def text(lf: LogFit) -> list[str]:
    sc, fit = lf.log.scenario, lf.fit
    notes = fit.notes
    n = len(lf.check["sense_stale"]["draws"])
    lines = [f"latency fit of {lf.log.path}: {sc.n} agents, {sc.steps} steps of {sc.dt:g} s"]
    own = fit.model.stalls.by_agent
    rates = sorted(m.rate for m in own.values())
    shared = fit.model.stalls.shared
    lines.append(f"  stalls: {notes.get('own_stalls', 0)} of the agents' own"
                 + (f" (rate {rates[0]:.3g}-{rates[-1]:.3g} /s per agent)" if rates else "")
                 + f"; {notes.get('shared_events', 0)} shared events"
                 + (f" ({shared.rate:.3g} /s, each stalling {shared.share:.0%} of the agents)"
                    if not shared.is_zero else ""))
    act = notes.get("actuate", {})
    if act.get("states"):
        means = ", ".join(f"{m * sc.dt * 1000:.0f}" for m in act["mean_steps"])
        late = "; ".join(f"{min(r):.2%}-{max(r):.2%}" for r in act["late"])
        lines.append(f"  actuate: {act['states']} states, mean {means} ms; late in each: {late}")
    lines.append(f"  {'statistic':<44} {'real':>10}   {'fitted model, ' + str(n) + ' draws':>24}")
    for key, label, unit in ROWS:
        c = lf.check[key]
        lines.append(f"  {label:<44} {_fmt(c['real']):>10}   "
                     f"{_fmt(min(c['draws'])) + ' - ' + _fmt(max(c['draws'])):>24}{unit}")
    for ch in ("peer", "actuate"):
        c = lf.check[f"{ch}_lag"]
        real = _lag_text(c["real"])
        drawn = _lag_text(c["draws"][0]) if c["draws"] else "-"
        lines.append(f"  {ch} lag until used, p50/p95/p99 [steps]: real {real}; draw 0 {drawn}")
    return lines


def _lag_text(q: dict) -> str:
    if q["p50"] is None:
        return "never used"
    return f"{q['p50']:g}/{q['p95']:g}/{q['p99']:g} ({q['never']:.1%} never)"


def _fmt(x) -> str:
    return f"{x:.4f}" if isinstance(x, float) else str(x)
