"""formation sweep, the guarantee audit and the smooth switch (issue 5), on small grids."""

from __future__ import annotations

import csv
import os
import signal

import numpy as np
import pytest

from agent import bounds
from tools.sweep import grid as sw
from world import metrics, scenario, simulator

from . import procs
from .conftest import TEN, TWO

pytestmark = pytest.mark.slow  # real processes and real Zenoh sessions


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_sweep_writes_rows_and_plots_and_resumes(tmp_path, formation):
    out = tmp_path / "s"
    args = ["sweep", TWO, "--vary", "latency.peer.delay=0:0.2:0.1", "--methods", "rvf,rpa",
            "--seeds", "2", "--jobs", "2", "--set", "scenario.duration=15",
            "--set", "latency.peer.jitter=0.02", "--set", "latency.peer.loss=0.1",
            "--out", out]
    r = formation(*args)
    assert r.returncode == 0, r.stderr
    rows = read_rows(out / "results.csv")
    assert len(rows) == 3 * 2 * 2  # delays x methods x seeds, one row per run
    cols = set(rows[0])
    assert {"latency.peer.delay", "method", "seed", *sw.METRICS, "audit_verdict",
            "audit_latency"} <= cols
    keys = {(r["latency.peer.delay"], r["method"], r["seed"]) for r in rows}
    assert len(keys) == 12
    # seeds change the jitter and loss, so rows differ between seeds of one point
    by_seed = {r["seed"]: r["min_distance"] for r in rows
               if r["method"] == "rvf" and r["latency.peer.delay"] == "0.1"}
    assert by_seed["0"] != by_seed["1"]
    for name in ("min_distance", "collision_rate", "convergence"):
        png = out / f"{name}_vs_latency_peer_delay.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob("*_map_*"))  # heat maps need two varied keys
    # a row equals the same point run directly
    sc = scenario.load(TWO, ["scenario.duration=15", "latency.peer.jitter=0.02",
                             "latency.peer.loss=0.1", "latency.peer.delay=0.2",
                             "latency.seed=1"], method="rpa")
    direct = metrics.summarize(simulator.simulate(sc), sc)
    row = next(r for r in rows if (r["latency.peer.delay"], r["method"], r["seed"])
               == ("0.2", "rpa", "1"))
    assert float(row["min_distance"]) == direct["min_distance"]
    # again: nothing to do
    before = (out / "results.csv").read_bytes()
    r2 = formation(*args)
    assert r2.returncode == 0 and "0 runs done, 12 already" in r2.stderr
    assert (out / "results.csv").read_bytes() == before


def test_interrupted_sweep_keeps_its_rows(tmp_path):
    out = tmp_path / "i"
    # the reference engine writes each run's row as it finishes (a batch's come together)
    args = ["sweep", TEN, "--vary", "controller.epsilon=5:14:1", "--methods", "rvf",
            "--engine", "reference", "--jobs", "1", "--set", "scenario.duration=20", "--out", out]
    p = procs.start(*args)
    try:
        results = out / "results.csv"
        procs.wait_for(lambda: results.exists() and len(read_rows(results)) >= 2, 120,
                       "two finished rows")
        workers = procs.children(p.pid)
        os.kill(p.pid, signal.SIGINT)
        p.communicate(timeout=30)
    finally:
        procs.stop(p)
    assert p.returncode == 130
    kept = read_rows(results)
    assert 2 <= len(kept) < 10
    assert all(r["min_distance"] for r in kept)  # complete rows only
    procs.wait_for(lambda: not any(procs.alive(w) for w in workers), 10, "workers to exit")
    # running it again does only what is left
    r = procs.start(*args)
    _, err = r.communicate(timeout=300)
    assert r.returncode == 0, err
    assert f"{10 - len(kept)} runs done, {len(kept)} already" in err
    assert len(read_rows(results)) == 10


def test_distributed_point_equals_simulated_point(tmp_path, formation):
    common = ["--vary", "latency.peer.delay=0.05:0.05:0.1", "--methods", "rvf",
              "--set", "scenario.duration=12", "--set", "latency.peer.jitter=0.03",
              "--set", "latency.actuate.loss=0.1", "--set", "latency.sense.delay=0.02"]
    r1 = formation("sweep", TWO, *common, "--out", tmp_path / "sim")
    r2 = formation("sweep", TWO, *common, "--distributed", "--out", tmp_path / "dist")
    assert r1.returncode == 0, r1.stderr
    assert r2.returncode == 0, r2.stderr
    sim = (tmp_path / "sim" / "results.csv").read_text().splitlines()
    dist = (tmp_path / "dist" / "results.csv").read_text().splitlines()
    assert len(sim) == len(dist) == 2
    assert sim == dist


@pytest.mark.parametrize("vary, needle", [
    ("controller.nope=0:1:0.5", "unknown key"),
    ("latency.peer.delay=0.3:0.1:0.1", "empty range"),
    ("latency.peer.delay=0:0.3:0", "STEP must be > 0"),
    ("latency.peer.delay=0:0.3", "KEY=START:STOP:STEP"),
    ("latency.peer.delay=a:b:c", "must be numbers"),
    ("latency.peer.loss=0:1:0.5", "probability in [0, 1)"),  # 1.0, the last value, is not
])
def test_bad_vary_is_one_line(vary, needle, tmp_path, formation):
    r = formation("sweep", TWO, "--vary", vary, "--out", tmp_path / "x")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "x" / "results.csv").exists()


def test_audit_flags_epsilon_5_for_rho_1_encounters():
    sc = scenario.load(TEN)
    traj = simulator.simulate(sc)
    s = metrics.summarize(traj, sc)
    rho = traj.active.sum(axis=2)
    assert (rho == 1).any()  # the ten-agent run has encounters with rho = 1
    broken = {b["assumption"]: b for b in s["audit"]["broken"]}
    assert "eps_below_theorem2" in broken and "eps_below_theorem3" in broken
    first_rho1 = int(np.argwhere(rho == 1)[0][0])
    assert broken["eps_below_theorem2"]["first_time"] == pytest.approx(first_rho1 * sc.dt)
    assert broken["eps_below_theorem2"]["count"] == int((rho == 1).sum())
    assert s["audit"]["verdict"] == "kept d outside the guarantee"
    assert "latency" not in broken
    # with an epsilon above every bound for the rho met, those two flags go away
    high = scenario.load(TEN, ["controller.epsilon=30", "scenario.duration=10"])
    s_high = metrics.summarize(simulator.simulate(high), high)
    assert 30 > bounds.theorem2(1, 0.5, 0.9, 2)
    flagged = {b["assumption"] for b in s_high["audit"]["broken"]}
    assert not flagged & {"eps_below_theorem2", "eps_below_theorem3"}


@pytest.mark.parametrize("key", ["latency.peer.delay=0.01", "latency.sense.loss=0.01",
                                 "latency.actuate.jitter=0.01"])
def test_audit_flags_any_latency(key):
    sc = scenario.load(TWO, ["scenario.duration=2", key])
    s = metrics.summarize(simulator.simulate(sc), sc)
    assert "latency" in {b["assumption"] for b in s["audit"]["broken"]}
    plain = scenario.load(TWO, ["scenario.duration=2"])
    s0 = metrics.summarize(simulator.simulate(plain), plain)
    assert "latency" not in {b["assumption"] for b in s0["audit"]["broken"]}


def test_smooth_switch_removes_the_jumps_and_most_of_the_chatter():
    step = scenario.load(TEN)
    smooth = scenario.load(TEN, ["controller.switch=smooth", "controller.switch_band=0.2"])
    a = metrics.summarize(simulator.simulate(step), step)
    b = metrics.summarize(simulator.simulate(smooth), smooth)
    # measured on this scenario: step switch 84 on/off switches, 42 jumps of delta_ij and an
    # input total variation of 333 m/s^2; smooth switch 52 on/off, 0 jumps, 185 m/s^2
    assert a["rvf_jumps"] >= 40 and b["rvf_jumps"] == 0
    assert b["rvf_switches"] <= 0.65 * a["rvf_switches"]
    assert b["u_total_variation"] <= 0.75 * a["u_total_variation"]
    assert b["min_distance"] > 0.5 and b["converged"]
    assert b["collisions"] == []


def test_smooth_delta_is_continuous_and_monotone():
    from agent.avoidance import smooth_delta

    xs = np.linspace(0, 1.2, 2001)
    w = np.array([smooth_delta(x, 1.0, 0.2) for x in xs])
    assert w[0] == 1.0 and w[-1] == 0.0
    assert np.all(np.diff(w) <= 0)
    assert np.max(np.abs(np.diff(w))) < 0.01  # no jump anywhere
    assert smooth_delta(0.8, 1.0, 0.2) == 1.0 and smooth_delta(1.0, 1.0, 0.2) == 0.0
    assert smooth_delta(0.9, 1.0, 0.2) == pytest.approx(0.5)


def test_smooth_band_must_end_before_d(formation):
    r = formation("simulate", TWO, "--set", "controller.switch=smooth", "--set",
                  "controller.switch_band=0.6")
    assert r.returncode == 2 and "controller.switch_band" in r.stderr
