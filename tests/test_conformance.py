"""The conformance kit (``formation conformance``): the project's own agent and the minimal
example agent (examples/minimal_agent.py, nothing of the project imported) pass every scene,
bit for bit, with real worlds and real agent processes; a deliberately broken agent (a_max
one ulp low, a wrong hash constant) fails with a line naming the scene, the step and the
array. Also: how an agent of another protocol version is told so, in one line."""

from __future__ import annotations

import ast
import json
import sys
import time

import numpy as np
import pytest

from agent.discovery import NoWorld, fetch_params
from agent.memory_bus import MemoryNetwork
from agent.protocol import Keys
from tools.conformance.compare import first_difference
from tools.conformance.kit import all_scenes
from world.trajectory import Trajectory

from .conftest import ROOT, TWO, run_formation
from .procs import start, stop

MINIMAL = ROOT / "examples" / "minimal_agent.py"
BROKEN = ROOT / "tests" / "data" / "broken_agent.py"
AGENT_ARGS = ["--run", "{run}", "--id", "{id}", "--connect", "{connect}",
              "--credentials", "{credentials}"]


def _kit(*command: str, scenes: tuple[str, ...] = ()):
    chosen = [a for s in scenes for a in ("--scene", s)]
    return run_formation("conformance", *chosen, "--", *command, timeout=600)


def test_the_minimal_agent_imports_nothing_of_the_project():
    tree = ast.parse(MINIMAL.read_text())
    imported = {n.name.split(".")[0] for node in ast.walk(tree)
                if isinstance(node, ast.Import) for n in node.names}
    imported |= {node.module.split(".")[0] for node in ast.walk(tree)
                 if isinstance(node, ast.ImportFrom) and node.module}
    assert "zenoh" in imported
    assert not imported & {"agent", "world", "tools", "numpy"}
    assert imported - {"zenoh", "__future__"} <= set(sys.stdlib_module_names)


def _minimal():
    import importlib.util

    spec = importlib.util.spec_from_file_location("minimal_agent", MINIMAL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_minimal_agent_meets_the_spec_vectors():
    """What an outsider checks first: its own hash, fates and law against docs/spec/vectors
    (read as any program would, JSON only)."""
    m = _minimal()
    vectors = ROOT / "docs" / "spec" / "vectors"
    fates = json.loads((vectors / "fates.json").read_text())
    for c in fates["uniforms"]:
        assert m.uniforms(c["seed"], c["code"], c["a"], c["b"], c["k"]) == (c["u1"], c["u2"])
    for case in fates["models"]:
        lat = m.Latency(case["latency"], case["dt"])
        for link in case["deliveries"]:
            if link["channel"] == "actuate":
                continue  # the world's side: the minimal agent computes sense and peer fates
            got = [lat.delivery(link["channel"], link["from"], link["to"], k)
                   for k in range(case["steps"])]
            assert got == link["delivered"], (case["name"], link["from"], link["to"])
        for w in case["min_delay_steps"]:
            assert lat.min_delay(w["from"], w["to"]) == w["steps"]
    for c in json.loads((vectors / "law.json").read_text())["cases"]:
        nbrs = [(tuple(n["z"]), tuple(n["v"]), tuple(n["c"])) for n in c["neighbours"]]
        u, g, b, on, amax = m.law_command(c["control"], tuple(c["z"]), tuple(c["v"]), nbrs,
                                          [tuple(o) for o in c["others"]])
        exact = [[x.hex() for x in vec] for vec in (u, g, b, c["u"], c["gamma"], c["beta"])]
        assert exact[:3] == exact[3:], c["note"]  # bit for bit: -0.0 is not 0.0
        assert (on, amax) == (c["active"], c["amax"]), c["note"]


def test_the_scenes_cover_what_the_issue_lists():
    scenes = {s.name: s for s in all_scenes()}
    assert len(scenes) >= 10
    modes = {s.data.get("sensing", {}).get("mode", "sensor") for s in scenes.values()}
    assert modes == {"sensor", "beacons"}
    assert any(s.closed for s in scenes.values())
    assert any(s.mode == "realtime" for s in scenes.values())
    assert {s.data["scenario"]["method"] for s in scenes.values()} >= {"rvf", "rpa"}
    assert any(len(s.data["agents"]) == 10 for s in scenes.values())
    lat = [s.data["latency"] for s in scenes.values() if "latency" in s.data]
    assert any(all(x[ch].get("jitter", 0) > 0 and x[ch].get("loss", 0) > 0
                   for ch in ("sense", "peer", "actuate")) for x in lat)
    assert any({"stalls", "shared_stalls"} <= set(x) for x in lat)


def _traj(steps: int = 4) -> Trajectory:
    t = Trajectory.empty((1, 2), steps, 0.01)
    t.z[:] = np.arange(t.z.size, dtype=float).reshape(t.z.shape)
    return t


def test_first_difference_names_step_array_and_agent():
    want, got = _traj(), _traj()
    assert first_difference(want, got, ("u", "z", "v")) is None
    got.u[2, 1, 0] = np.nextafter(0.0, 1.0)
    got.z[2, 0, 1] = 99.5  # the state at step 2 comes from step 1's u: it comes first
    line = first_difference(want, got, ("gamma", "u", "z", "v"))
    assert line.startswith("differs at step 1, array z (state at step 2), agent 1:")
    got.z[2, 0, 1] = want.z[2, 0, 1]
    line = first_difference(want, got, ("gamma", "u", "z", "v"))
    assert line == "differs at step 2, array u, agent 2: expected (0.0, 0.0), received " \
                   "(5e-324, 0.0)"
    got.u[2, 1, 0] = -0.0  # a sign of zero is a different bit
    assert "array u" in first_difference(want, got, ("u",))


@pytest.mark.slow
def test_the_minimal_agent_passes_every_scene():
    t0 = time.monotonic()
    r = _kit(sys.executable, str(MINIMAL), *AGENT_ARGS)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.strip().splitlines()
    assert sum("identical (" in line for line in lines) == len(all_scenes()), r.stdout
    assert lines[-1] == f"{len(all_scenes())} of {len(all_scenes())} scenes identical"
    print(f"kit, minimal agent: {time.monotonic() - t0:.1f} s")


@pytest.mark.slow
def test_the_project_agent_passes_every_scene():
    r = _kit(sys.executable, "-m", "agent", *AGENT_ARGS)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.slow
@pytest.mark.parametrize(("fault", "scene"), [("amax", "two"), ("hash", "latency-noise"),
                                              ("hash", "realtime")])
def test_a_broken_agent_fails_naming_scene_step_and_array(fault, scene):
    r = _kit(sys.executable, str(BROKEN), fault, *AGENT_ARGS, scenes=(scene,))
    assert r.returncode == 1, r.stdout + r.stderr
    line = next(x for x in r.stdout.splitlines() if x.startswith(scene + " "))
    assert " differs at step " in line and ", array " in line and "expected" in line, line
    assert "0 of 1 scenes identical" in r.stdout


def test_a_command_without_id_is_one_line():
    r = run_formation("conformance", "--", sys.executable, str(MINIMAL), "--run", "{run}")
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "{id}" in r.stderr


def test_an_agent_of_another_version_is_told_in_one_line():
    net = MemoryNetwork()
    keys = Keys("r")
    world = net.bus("world")
    world.serve(keys.params, json.dumps({"version": 4, "spec": {}, "scenario": {},
                                         "run": {}}).encode())
    t0 = time.monotonic()
    with pytest.raises(NoWorld) as err:
        fetch_params(net.bus("agent"), keys, wait=20.0)
    assert time.monotonic() - t0 < 10.0  # at once, not after the whole wait
    assert str(err.value) == ("the world of run 'r' speaks protocol version 4; this agent "
                              "speaks version 3")


@pytest.mark.slow
def test_a_world_started_by_hand_without_credentials_says_it_is_open():
    """docs/security.md: the by-hand way to open a run; its summary says so."""
    from agent.zenoh_bus import free_port, loopback

    ep = loopback(free_port())
    world = start("world", TWO, "--run", "byhand", "--listen", ep, "--json",
                  "--set", "scenario.duration=0.1")
    agents = [start("agent", "--run", "byhand", "--id", a, "--connect", ep) for a in (1, 2)]
    try:
        out, err = world.communicate(timeout=120)
    finally:
        for p in [world, *agents]:
            stop(p)
    assert world.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["security"].startswith("open (--insecure)")
