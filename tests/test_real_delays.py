"""Real delays (issue 13): measured where every message is received, in the summary and the
log; a realtime run replayed with its own message fates; load as a controlled variable."""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

from agent.delays import DelayBook, LinkDelays, bin_of, bin_upper_us
from world import scenario
from world.fates import fates_from_messages, sampled
from world.trajectory import Trajectory

from . import procs
from .conftest import TEN, TWO, run_formation


def test_a_link_s_quantiles_are_read_to_within_a_bin_and_merge():
    link = LinkDelays()
    delays = [10.0 * 1.3**k for k in range(40)]  # 10 us .. 280 ms
    for d in delays:
        link.add(d, late=d > 1e5)
    assert link.count == 40 and link.late == sum(d > 1e5 for d in delays)
    for q in (0.5, 0.95, 0.99):
        exact = sorted(delays)[int(np.ceil(q * 40)) - 1]
        assert exact <= link.quantile_us(q) <= exact * 1.05 + 1e-9
    assert link.quantile_us(1.0) == max(delays) == link.max_us
    back = LinkDelays.from_json(json.loads(json.dumps(link.to_json())))
    assert (back.count, back.late, back.hist) == (link.count, link.late, link.hist)
    back.merge(link)
    assert back.count == 80 and back.quantile_us(0.5) == link.quantile_us(0.5)
    assert bin_upper_us(bin_of(123.0)) >= 123.0 > bin_upper_us(bin_of(123.0) - 1)


def test_a_message_without_a_clock_is_not_counted_as_a_delay():
    book = DelayBook()
    book.arrived("peer", 2, 0)  # a simulated run's messages (replayed) have sent_ns = 0
    assert book.to_json() == []


def test_fates_say_when_each_message_was_first_used_and_sampling_keeps_the_lags():
    from agent.protocol import AgentState, CommandMsg, WorldState

    u = (0.0, 0.0)
    messages = [
        CommandMsg(1, 3, 0, u, u, u, False, (), 3, ((2, 1),)),
        CommandMsg(1, 4, 0, u, u, u, False, (), 4, ((2, 1),)),  # beacon 1 again: used at 3
        CommandMsg(1, 6, 0, u, u, u, False, (), 5, ((2, 5),)),  # sense 5 first used at 6
        WorldState(4, 0.04, (AgentState(1, u, u, u, 3), AgentState(2, u, u, u, -1))),
        WorldState(5, 0.05, (AgentState(1, u, u, u, 3), AgentState(2, u, u, u, -2))),
    ]
    f = fates_from_messages((1, 2), 10, 0.01, messages)
    assert f.delivery("sense", -1, 1, 3, 0.01) == 3 and f.delivery("sense", -1, 1, 5, 0.01) == 6
    assert f.delivery("peer", 2, 1, 1, 0.01) == 3 and f.delivery("peer", 2, 1, 5, 0.01) == 6
    assert f.delivery("actuate", 1, -1, 3, 0.01) == 4
    assert f.delivery("sense", -1, 1, 4, 0.01) == 4
    assert f.delivery("peer", 2, 1, 2, 0.01) is None  # never used: lost
    assert f.idle(4) == () and f.idle(5) == (1,) and f.idle(9) == (1,)
    s = sampled(f, (1, 2), seed=3)
    lags = {s.delivery("peer", 2, 1, k, 0.01) - k for k in range(200)
            if s.delivery("peer", 2, 1, k, 0.01) is not None}
    assert lags <= {1, 2} and lags  # the lags this link had, and no other
    assert s.delivery("peer", 1, 2, 0, 0.01) is None  # a link with nothing measured


def test_a_bad_load_is_one_line_and_status_2(capsys):
    from tools import cli

    for value, needle in (("-1", "expected a number >= 0"), ("nan", "expected a number"),
                          ("1000", "at most")):
        try:
            rc = cli.main(["launch", str(TWO), "--load", value, "--no-record"])
        except SystemExit as exc:  # argparse's own one-line errors end this way
            rc = exc.code
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and needle in err[0], (value, err)


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory):
    """A recorded realtime launch of the ten-agent scenario, 4 s, with load."""
    d = tmp_path_factory.mktemp("rt")
    r = run_formation("launch", TEN, "--mode", "realtime", "--set", "scenario.duration=4",
                      "--record", d / "rt.mcap", "--save", d / "rt.npz", "--load", "0.5",
                      "--json", timeout=300)
    assert r.returncode == 0, r.stderr
    return {"summary": json.loads(r.stdout), "dir": d}


@pytest.mark.slow
def test_every_message_sent_is_measured_or_counted_as_never_arrived(realtime_run):
    s = realtime_run["summary"]
    sc = scenario.load(TEN, ["scenario.duration=4"])
    ch = s["delays"]["channels"]
    reports = s["deliveries"]
    assert ch["sense"]["count"] + ch["sense"]["never_arrived"] == sc.n * sc.steps
    assert ch["sense"]["count"] == reports["sense"]
    assert ch["peer"]["count"] == reports["beacon"]
    assert ch["actuate"]["count"] == reports["command"]
    for c in ch.values():
        assert 0 < c["p50"] <= c["p95"] <= c["p99"] <= c["max"] < 10_000  # ms
    links = {(e["channel"], e["from"], e["to"]) for e in s["delays"]["links"]}
    assert {("sense", -1, a) for a in sc.ids} <= links
    assert {("peer", e.src, e.dst) for e in sc.edges} == {x for x in links if x[0] == "peer"}


@pytest.mark.slow
def test_the_log_holds_the_delays_and_report_draws_them(realtime_run):
    d = realtime_run["dir"]
    r = run_formation("report", d / "rt.mcap", "--json", "--out", d / "plots")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["delays"]["channels"] == realtime_run["summary"]["delays"]["channels"]
    png = d / "plots" / "delay_histograms.png"
    assert str(png) in rep["plots"] and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from mcap.reader import make_reader

    with open(d / "rt.mcap", "rb") as f:
        rows = [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages()
                if ch.topic == "/delays"]
    assert {r["channel"] for r in rows} == {"sense", "peer", "actuate"}
    assert {r["source"] for r in rows} >= {"world", "agent 1"}
    # the run's bursts: the stale counts at each step are the shares and half-shares it prints
    sc = scenario.load(TEN, ["scenario.duration=4"])
    b = rep["bursts"]
    assert (d / "plots" / "bursts.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for ch in ("sense", "actuate"):
        c = b[ch]
        assert len(c["stale_agents"]) == sc.steps
        assert sum(c["stale_agents"]) == round(c["stale_share"] * sc.n * sc.steps)
        assert c["half_share"] == sum(2 * x >= sc.n for x in c["stale_agents"]) / sc.steps
        assert c["longest"] == max(c["longest_by_agent"].values())
        assert sum(int(k) * v for k, v in c["run_lengths"].items()) == sum(c["stale_agents"])
    text = run_formation("report", d / "rt.mcap")
    assert text.returncode == 0 and f"longest stale run {b['actuate']['longest']} steps" in \
        text.stdout, text.stdout


@pytest.mark.slow
def test_the_report_of_the_ten_agents_realtime_log_is_its_live_summary(realtime_run):
    """Issue 23: 116 switches against the live 100, the a_max bound and the audit's times
    apart, no mode, real-time factor or deadlines."""
    from .test_realtime_report import check_report_is_the_summary

    check_report_is_the_summary(realtime_run["summary"], realtime_run["dir"] / "rt.mcap")


@pytest.mark.slow
def test_a_realtime_run_replayed_with_its_own_fates_is_its_trajectory(realtime_run):
    d = realtime_run["dir"]
    r = run_formation("simulate", TEN, "--set", "scenario.duration=4", "--latency-from",
                      d / "rt.mcap", "--save", d / "replayed.npz")
    assert r.returncode == 0, r.stderr
    real, replayed = Trajectory.load(d / "rt.npz"), Trajectory.load(d / "replayed.npz")
    assert real.same_as(replayed)  # bit for bit, not just within rounding
    for name in Trajectory.ARRAYS:  # and the record of what was applied (issue 23)
        assert np.array_equal(getattr(real, name), getattr(replayed, name)), name
    # the run's own fates: a plain simulation of the scenario is another trajectory
    plain = run_formation("simulate", TEN, "--set", "scenario.duration=4", "--save",
                          d / "plain.npz")
    assert plain.returncode == 0
    assert not Trajectory.load(d / "plain.npz").same_as(real)


@pytest.mark.slow
def test_the_load_runs_with_the_run_and_leaves_nothing(tmp_path):
    launcher = procs.start("launch", TWO, "--mode", "realtime", "--set", "scenario.duration=3",
                           "--load", "1.5", "--no-record", "--json")
    try:
        procs.run_processes(launcher, 2)

        def burners():
            return [p for p in procs.children(launcher.pid)
                    if "tools.launch.load" in procs.cmdline(p)]

        found = procs.wait_for(lambda: len(burners()) == 2 and burners(), 30, "2 busy processes")
        assert sorted(procs.cmdline(p)[-1] for p in found) == ["0.5", "1.0"]
        out, err = launcher.communicate(timeout=120)
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    assert json.loads(out)["load"] == 1.5
    assert not any(procs.alive(p) for p in found)
    for p in found:
        try:
            os.kill(p, 0)
        except ProcessLookupError:
            continue
        os.kill(p, signal.SIGKILL)  # ours: never leave it behind, even when failing
        pytest.fail(f"busy process {p} outlived the run")


def test_latency_from_a_log_that_is_not_realtime_is_one_line(sim_log, formation):
    """A simulated (or lockstep) log names no beacon fates: replaying it would silently be
    another run (every beacon lost: 0.56 m where the run kept 0.856 m), so it is refused."""
    r = formation("simulate", TWO, "--latency-from", sim_log)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "a simulate run" in lines[0] and "realtime" in lines[0], r.stderr


@pytest.mark.slow
def test_latency_fit_of_a_realtime_log_writes_a_scenario_that_replays_the_fitted_model(
        realtime_run):
    d = realtime_run["dir"]
    r = run_formation("latency", "fit", d / "rt.mcap", "--out", d / "fit.toml", "--draws", "3",
                      "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    check = out["check"]
    for key in ("sense_stale", "actuate_stale", "actuate_longest", "actuate_half", "costall"):
        assert len(check[key]["draws"]) == 3 and check[key]["real"] is not None, key
    # the real run's stale share is what the fit reproduces first of all
    lo, hi = min(check["actuate_stale"]["draws"]), max(check["actuate_stale"]["draws"])
    assert 0.5 * lo - 0.01 <= check["actuate_stale"]["real"] <= 2 * hi + 0.01
    fitted = scenario.load(d / "fit.toml")
    assert fitted.ids == scenario.load(TEN).ids and fitted.steps == 400
    runs = [run_formation("simulate", d / "fit.toml", "--set", f"latency.seed={s}", "--json")
            for s in (0, 1)]
    assert all(x.returncode == 0 for x in runs), runs[0].stderr
    # a second run over the same output is refused, and replaced with --overwrite
    again = run_formation("latency", "fit", d / "rt.mcap", "--out", d / "fit.toml")
    assert again.returncode == 2 and "--overwrite" in again.stderr
    # --latency-mode sampled draws from that fitted model
    s = run_formation("simulate", TEN, "--set", "scenario.duration=4", "--latency-from",
                      d / "rt.mcap", "--latency-mode", "sampled", "--latency-seed", "1",
                      "--save", d / "sampled.npz")
    assert s.returncode == 0, s.stderr
    fit1 = run_formation("simulate", d / "fit.toml", "--set", "latency.seed=1", "--save",
                         d / "fit1.npz")
    assert fit1.returncode == 0, fit1.stderr
    assert Trajectory.load(d / "sampled.npz").same_as(Trajectory.load(d / "fit1.npz"))


def test_latency_fit_of_a_log_that_is_not_realtime_is_one_line(sim_log, formation, tmp_path):
    r = formation("latency", "fit", sim_log)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "a simulate run" in lines[0] and "realtime" in lines[0]
    bad = tmp_path / "no.mcap"
    bad.write_bytes(b"not a log")
    r = formation("latency", "fit", bad)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = formation("latency", "fit", sim_log, "--states", "0")
    assert r.returncode == 2 and "--states" in r.stderr
