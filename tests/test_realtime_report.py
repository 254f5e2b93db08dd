"""A realtime run's log gives what the run said (issue 23, points 2 and 3): ``formation
report`` the live summary's metrics, equal, with its mode, real-time factor and deadline
counts; ``simulate --latency-from`` every array of the run's own record; and a run that could
not keep real time says so, while it runs and in its summary."""

from __future__ import annotations

import json

import numpy as np
import pytest

from world.summary import REAL_TIME_SHARE, behind_real_time, format_summary
from world.trajectory import Trajectory

from .conftest import TWO, run_formation

# What only the live run knows (counted in its processes) or says of its own files
LIVE_ONLY = ("deliveries", "delays", "processes", "security", "log", "load",
             "malformed_messages", "malformed_by_key", "malformed_by_reason",
             "malformed_at_agents", "trajectory", "plots", "overrides")

# The applied command is then seldom the one of its step, nor the newest that reached the
# world: the record of a realtime run must say which one was applied (world/step.py).
JITTERY = ["scenario.duration=8", "latency.actuate.delay=0.03", "latency.actuate.jitter=0.03",
           "latency.actuate.loss=0.1"]


def sets(overrides) -> list[str]:
    return [x for o in overrides for x in ("--set", o)]


def check_report_is_the_summary(live: dict, log) -> dict:
    """``formation report LOG`` (JSON and text) against the run's own summary; the report."""
    r = run_formation("report", log, "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    for key, value in live.items():
        if key not in LIVE_ONLY:
            assert rep.get(key) == value, (key, rep.get(key), value)
    assert rep["mode"] == "realtime" and set(rep["realtime"]) >= {
        "missed_deadline", "late_commands", "overruns", "dead_agents"}
    assert rep["real_time_factor"] == live["duration"] / live["wall_time"]
    text = run_formation("report", log)
    assert text.returncode == 0, text.stderr
    said = format_summary({k: v for k, v in live.items() if k not in LIVE_ONLY}).splitlines()
    missing = [line for line in said if line not in text.stdout.splitlines()]
    assert missing == [], (missing, text.stdout)
    return rep


@pytest.fixture(scope="module")
def jittery(tmp_path_factory):
    d = tmp_path_factory.mktemp("rt-report")
    r = run_formation("launch", TWO, "--mode", "realtime", *sets(JITTERY), "--record",
                      d / "rt.mcap", "--save", d / "rt.npz", "--json", timeout=300)
    assert r.returncode == 0, r.stderr
    return {"summary": json.loads(r.stdout), "dir": d}


@pytest.mark.slow
def test_report_of_a_realtime_log_is_its_live_summary(jittery):
    live = jittery["summary"]
    assert live["rvf_switches"] > 0 and live["amax_active_time"] >= 0  # something to count
    check_report_is_the_summary(live, jittery["dir"] / "rt.mcap")


@pytest.mark.slow
def test_latency_from_a_realtime_log_gives_every_array_of_the_run(jittery):
    d = jittery["dir"]
    r = run_formation("simulate", TWO, *sets(JITTERY), "--latency-from", d / "rt.mcap",
                      "--save", d / "replayed.npz", "--json")
    assert r.returncode == 0, r.stderr
    real, replayed = Trajectory.load(d / "rt.npz"), Trajectory.load(d / "replayed.npz")
    for name in Trajectory.ARRAYS:
        assert np.array_equal(getattr(real, name), getattr(replayed, name)), name
    assert json.loads(r.stdout)["rvf_switches"] == jittery["summary"]["rvf_switches"]


@pytest.mark.slow
def test_a_realtime_run_that_cannot_keep_real_time_says_so(tmp_path):
    """A step every 20 us: no world process keeps that pace, whatever the machine, so the run
    is certainly behind; the warning comes on stderr (not a terminal here), the summary's
    second line says it, and so does the report of its log."""
    over = ["scenario.duration=0.06", "scenario.dt=0.00002"]
    log = tmp_path / "slow.mcap"
    r = run_formation("launch", TWO, "--mode", "realtime", *sets(over), "--record", log,
                      timeout=300)
    assert r.returncode == 0, r.stderr
    warned = [x for x in r.stderr.splitlines() if "NOT REAL TIME" in x]
    assert len(warned) == 1 and warned[0].startswith("formation: warning: NOT REAL TIME: the "
                                                     "run went at 0."), r.stderr
    line = r.stdout.splitlines()[1]
    assert line.startswith("  NOT REAL TIME: the run went at 0.") and "steps began late" in line
    text = run_formation("report", log)
    assert text.returncode == 0, text.stderr
    assert text.stdout.splitlines()[1] == line


def test_behind_real_time_is_said_below_the_share_only():
    assert behind_real_time(REAL_TIME_SHARE, 10.0, 3, 1000) is None
    line = behind_real_time(0.68, 60.0, 5999, 6000)
    assert line.startswith("NOT REAL TIME: the run went at 0.68x real time (60 s of sim time "
                           "in 88.2 s, 5999 of 6000 steps began late)")
    base = {"scenario": "s", "method": "rvf", "agents": 2, "steps": 6000, "dt": 0.01,
            "duration": 60.0, "epsilon": 29.0, "min_distance": None, "collisions": [],
            "converged": False, "convergence_tol": 0.01, "final_formation_error": 1.0,
            "shape_error": 0.0, "max_abs_u_xy": [1, 1], "max_abs_u": 1, "max_norm_u": 1,
            "amax_active_time": 0, "max_speed": 1, "rvf_switches": 0, "rvf_jumps": 0,
            "u_total_variation": 0, "warnings": [], "run": "r", "mode": "realtime",
            "realtime": {"missed_deadline": 0, "late_commands": 0, "overruns": 5999,
                         "dead_agents": {}}}
    assert "NOT REAL TIME" in format_summary({**base, "wall_time": 88.2}).splitlines()[1]
    assert "NOT REAL TIME" not in format_summary({**base, "wall_time": 60.1})
    assert "NOT REAL TIME" not in format_summary({**base, "wall_time": 88.2,
                                                  "mode": "lockstep"})


def test_the_launcher_says_it_once_while_the_run_goes(capsys):
    """After 2 s of wall-clock time at 0.5x (not a terminal: no progress bar), one line; not
    before, and not again."""
    from tools.launch.supervisor import Launch, _Progress, _Supervisor

    sup = _Supervisor(Launch("x.toml", mode="realtime"), (1, 2), _Progress(enabled=False))

    def progress(step: int, rtf: float) -> str:
        sup.on_line(json.dumps({"event": "progress", "step": step, "steps": 6000,
                                "t": step * 0.01, "rtf": rtf, "overruns": step - 1}))
        return capsys.readouterr().err

    assert progress(50, 0.5) == ""  # 1 s of wall-clock time: too soon to judge
    assert progress(150, 0.97) == ""  # 1.5 s of sim time in 1.55 s: real time
    err = progress(150, 0.5)  # 3 s of wall-clock time
    assert err.startswith("formation: warning: NOT REAL TIME: the run went at 0.50x real time "
                          "(1.5 s of sim time in 3.0 s, 149 of 150 steps began late)"), err
    assert err.count("\n") == 1
    assert progress(300, 0.5) == ""
    lockstep = _Supervisor(Launch("x.toml"), (1, 2), _Progress(enabled=False))
    lockstep.on_line(json.dumps({"event": "progress", "step": 150, "steps": 6000, "t": 1.5,
                                 "rtf": 0.5}))
    assert capsys.readouterr().err == ""


def test_a_launch_whose_stderr_is_no_terminal_says_where_it_is_every_5_s(capsys):
    """Piped, a launch printed nothing for minutes (issue 23): a plain line each time the
    run passes a multiple of 5 s of sim time (capsys is no terminal)."""
    from tools.launch.supervisor import _Progress

    p = _Progress(enabled=True)
    said = []
    for step in (100, 400, 515, 700, 1041, 1100):
        p.show({"step": step, "steps": 1200, "t": step / 100, "rtf": 1.2,
                "min_distance": 0.9})
        said.append(capsys.readouterr().err)
    p.clear()
    assert said[0] == said[1] == said[3] == said[5] == ""
    assert said[2] == "formation: step 515 of 1200 (t = 5.15 s), rtf 1.20x, min distance " \
        "0.900 m\n"
    assert said[4].startswith("formation: step 1041 of 1200 (t = 10.41 s)")
