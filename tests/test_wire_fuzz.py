"""The wire fuzzer in CI (issue 24): a real closed ``formation launch`` of the two-agent
scenario, recorded, and beside its agent 1 a second process holding agent 1's own
credentials (tests/wire_fuzz.py) that sends hypothesis-generated garbage on agent 1's keys
while the run goes on. Afterwards: every process exited 0, the summary is there and counts
each payload the world was sent, the log counts each one on /rejected and passes `formation
report` and Foxglove's JS reader, and the trajectory is the reference bit for bit.

Under a minute by default; longer by hand:
    FORMATION_FUZZ_SECONDS=600 .venv/bin/python -m pytest tests/test_wire_fuzz.py -s
(the fuzzer stops earlier if the run nears its end: give it a longer run with
FORMATION_FUZZ_DURATION, in sim seconds).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from . import procs
from .conftest import ROOT, TWO, run_formation

pytestmark = pytest.mark.slow

# 20 s of fuzzing in a run of 6000 steps (the fuzzer stops at 80% of the run, so on a quiet
# machine it sends for a few seconds): payloads of every kind on all four keys, well over the
# 500 it asserts (2,500 in 20 s at load 18), each to be counted and change nothing. The defaults
# were 40 s and 12000 steps (3,600 payloads): 89 s of CPU for the test, now 47; a longer fuzz
# is one variable away (the docstring).
SECONDS = float(os.environ.get("FORMATION_FUZZ_SECONDS", "20"))
DURATION = os.environ.get("FORMATION_FUZZ_DURATION", "60")  # sim seconds: 6000 steps
SETS = [f"scenario.duration={DURATION}"]
NODE_CHECK = "/work/shared/checks/mcap-node/run.sh"


def _set_args() -> list[str]:
    return [a for s in SETS for a in ("--set", s)]


@pytest.mark.timeout(max(300, 4 * SECONDS + 240))
def test_an_authenticated_agent_fuzzing_its_own_keys_changes_nothing(tmp_path):
    from agent.protocol import Keys
    from world import scenario, simulator
    from world.trajectory import Trajectory

    sc = scenario.load(TWO, SETS)
    saved, log = tmp_path / "run.npz", tmp_path / "run.mcap"
    launcher = procs.start("launch", TWO, *_set_args(), "--save", saved, "--record", log,
                           "--json")
    fuzzer = None
    try:
        found = procs.run_processes(launcher, 2)
        assert found["credentials"], "the launch is not closed"
        procs.wait_step(found, min_step=1)
        fuzzer = subprocess.Popen(
            [sys.executable, "-m", "tests.wire_fuzz",
             os.path.join(found["credentials"], "agent-1.json5"), found["endpoint"],
             found["run"], str(TWO), *_set_args(), "--seconds", str(SECONDS),
             "--stop-at-step", str(int(0.8 * sc.steps)), "--out", str(tmp_path / "fuzz.json")],
            cwd=ROOT, env=procs.env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, start_new_session=True)
        f_out, f_err = fuzzer.communicate(timeout=SECONDS + 120)
        assert fuzzer.returncode == 0, f_err
        out, err = launcher.communicate(timeout=600)
    finally:
        if fuzzer is not None:
            procs.stop(fuzzer)
        procs.stop(launcher)
    stats = json.loads(f_out)
    print(f"fuzzer: {stats}")
    keys = Keys(found["run"])
    sent = stats["sent"]
    assert launcher.returncode == 0, err
    assert "Traceback" not in err
    summary = json.loads(out)
    assert summary["security"].startswith("closed")
    # the fuzzer ended before the run did: the world had every payload by its last step
    assert stats["last_step"] < sc.steps - 100, stats
    assert sum(sent.values()) >= 500 and set(sent) == {keys.cmd(1), keys.beacon(1),
                                                       keys.hello(1), keys.report(1)}
    to_world = {k: n for k, n in sent.items() if k in (keys.cmd(1), keys.report(1))}
    assert summary["malformed_by_key"] == to_world
    assert summary["malformed_messages"] == sum(to_world.values())
    for pid in (found["world"], *found["agents"].values()):
        assert not procs.alive(pid)
    # the log: every payload on /rejected's count, none on the run's channels
    with open(log, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        counts = {}
        for _, ch, _m in reader.iter_messages():
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
    rejected = meta["formation-lab-rejected"]
    assert int(rejected["total"]) == sum(sent.values())
    assert json.loads(rejected["by_key"]) == {k: n for k, n in sent.items()}
    assert counts[keys.cmd(1)] == sc.steps and counts[keys.state] == sc.steps + 1
    r = run_formation("report", log, "--json")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert json.loads(r.stdout)["min_distance"] == summary["min_distance"]
    if os.path.exists(NODE_CHECK) and shutil.which("node"):
        check = subprocess.run(["bash", NODE_CHECK, str(log)], capture_output=True, text=True,
                               timeout=300)
        assert check.returncode == 0 and "OK" in check.stdout, check.stdout + check.stderr
    assert Trajectory.load(saved).same_as(simulator.simulate(sc))
