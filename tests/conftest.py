"""Shared test helpers: paths, and running the installed ``formation`` command."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
TWO = CONFIGS / "paper_two_agents.toml"
TEN = CONFIGS / "paper_ten_agents.toml"


# A shell that starts a job in the background (`cmd &`, nohup) ignores SIGINT in it, and an
# ignored signal stays ignored across exec: every process a test starts would then ignore the
# Ctrl-C that the tests of Ctrl-C send it, and Python would install no KeyboardInterrupt.
# Children of a pytest that handles SIGINT get the default disposition instead.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# [s] for a test of the quick lane (pytest -m "not slow"): a net for a hang, not a speed
# check (bench/ does those). A quick test takes a few seconds alone, but on a two-core machine
# at load average 25-30 several of them took over 30 s and failed for nothing but the load.
FAST_TIMEOUT = 180
# [s] for a test of the shared ten-agent launch (ten_launch): the first test to need it runs
# the launch in its own setup, which the timeout counts, and the launch alone may take up to
# LAUNCH_TIMEOUT; the test's own work comes after. With the 300 s of any slow test, one such
# test timed out in the full suite beside two busy processes (issue 23).
LAUNCH_TIMEOUT = 900
SHARED_LAUNCH_TIMEOUT = LAUNCH_TIMEOUT + 300


def pytest_collection_modifyitems(items):
    for item in items:
        if item.get_closest_marker("timeout") is not None:
            continue
        if "ten_launch" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.timeout(SHARED_LAUNCH_TIMEOUT))
        elif item.get_closest_marker("slow") is None:
            item.add_marker(pytest.mark.timeout(FAST_TIMEOUT))


def run_formation(*args: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    """Run ``python -m tools`` (the ``formation`` command) in a child process."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "tools", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env, cwd=kw.pop("cwd", ROOT), **kw)


@pytest.fixture
def formation():
    return run_formation


@pytest.fixture(scope="session")
def ten_launch(tmp_path_factory):
    """One recorded lockstep launch of the ten-agent scenario, shared by the tests that check
    its trajectory and its log (a full run takes about a minute on two cores). Under
    pytest-xdist a session fixture is made once in each worker: the workers share this one
    through their common temporary directory, the first to need it launching under a file
    lock while the others wait for its result (two launches at once cost the suite a minute)."""
    import fcntl
    import json
    import shutil

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # every worker's base directory is below the run's own
    d = root / "ten-launch"
    with open(root / "ten-launch.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, also on a failure
        done = d / "summary.json"
        if not done.exists():  # nobody launched it yet, or the launch failed: launch again
            shutil.rmtree(d, ignore_errors=True)
            d.mkdir()
            r = run_formation("launch", TEN, "--save", d / "traj.npz", "--record",
                              d / "run.mcap", "--json", timeout=LAUNCH_TIMEOUT)
            assert r.returncode == 0, r.stderr
            done.write_text(r.stdout)
    return {"summary": json.loads(done.read_text()), "npz": d / "traj.npz",
            "mcap": d / "run.mcap", "dir": d}


@pytest.fixture(scope="session")
def sim_log(tmp_path_factory):
    """The MCAP log of a 3 s simulated two-agent run, read (never changed) by the replay and
    viewer tests."""
    path = tmp_path_factory.mktemp("sim-log") / "sim.mcap"
    r = run_formation("simulate", TWO, "--set", "scenario.duration=3", "--record", path)
    assert r.returncode == 0, r.stderr
    return path
