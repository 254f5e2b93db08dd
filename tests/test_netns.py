"""A closed run across "hosts": Linux network namespaces joined by veth pairs (issue 11.6).

The world runs in namespace 0 (10.201.0.1 on a bridge), agents 1 and 2 in namespaces 1 and 2
(10.201.0.2, .3), each process started with ``ip netns exec``. Credentials come from
``formation credentials --endpoint ...`` for the namespaces' addresses; the world and the
agents are ``formation world/agent --credentials DIR --listen/--connect ...``, authenticated
(usrpwd) and access-controlled as on one host, once over tcp and once over mutual TLS; the
lockstep run equals the reference simulator bit for bit. Zactor sessions check that an
intruder from another namespace is refused and that an agent cannot speak for another.

Skipped, with the reason printed, where namespaces cannot be made. Everything the tests make
is removed after them, also when they fail: processes first (by pid), then the namespaces.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from .actors import Actors
from .conftest import ROOT, TWO, run_formation
from .netns import LabUnavailable, NetnsLab, _namespaces
from .procs import env

pytestmark = pytest.mark.slow  # namespaces, real processes

PORT = 7447  # inside the world's namespace nothing else listens


@pytest.fixture
def lab():
    """Three namespaces (world, agent 1, agent 2), torn down whatever the test does."""
    try:
        net = NetnsLab(3).up()
    except LabUnavailable as exc:
        print(f"skipping: cannot create network namespaces: {exc}")
        pytest.skip(f"cannot create network namespaces: {exc}")
    try:
        yield net
    finally:
        net.down()
        assert not set(net.names) & set(_namespaces()), "namespaces left behind"


def test_namespaces_are_isolated(lab):
    for k in range(lab.n):
        # One route, to our subnet: no default route, nothing reaches the host or beyond.
        routes = lab.routes(k)
        assert len(routes) == 1 and routes[0].startswith("10.201.0.0/24"), routes
    out = lab.run(1, "ip", "-4", "-br", "addr").stdout.split()
    assert "10.201.0.2/24" in out and "127.0.0.1/8" in out


def _formation(lab, k, *args) -> subprocess.Popen:
    return subprocess.Popen([*lab.prefix(k), sys.executable, "-m", "tools", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env(), cwd=ROOT, start_new_session=True)


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:  # by pid: ip netns exec execs the command, so it is the process
        os.kill(p.pid, signal.SIGKILL)
    p.communicate(timeout=10)


@pytest.mark.parametrize("transport", ["tcp", "tls"])
def test_a_closed_run_across_namespaces_equals_the_reference(lab, tmp_path, transport):
    """formation credentials for the world's address (mutual TLS: --tls-address), then the
    world in namespace 0 and agents 1 and 2 in namespaces 1 and 2, as the README says; tls in
    beacons mode (wildcard rules), tcp in sensor mode (exact keys)."""
    from world import scenario, simulator
    from world.trajectory import Trajectory

    mode = "sensor" if transport == "tcp" else "beacons"
    sets = ["scenario.duration=2", f"sensing.mode={mode}"]
    set_args = [a for s in sets for a in ("--set", s)]
    world_ep = f"{transport}/{lab.address(0)}:{PORT}"
    creds = tmp_path / "creds"
    tls = ["--tls-address", lab.address(0)] if transport == "tls" else []
    r = run_formation("credentials", TWO, *set_args, "--out", creds, "--run", "ns",
                      "--endpoint", world_ep, *tls)
    assert r.returncode == 0, r.stderr
    saved = tmp_path / "run.npz"
    world = _formation(lab, 0, "world", TWO, *set_args, "--run", "ns", "--credentials", creds,
                       "--listen", world_ep, "--json", "--save", saved)
    agents = []
    actors = Actors()
    try:
        agents = [_formation(lab, a, "agent", "--run", "ns", "--id", a, "--credentials", creds,
                             "--connect", world_ep) for a in (1, 2)]
        # meanwhile, from agent 2's namespace: a client with a wrong password gets no session
        bad = json.loads((creds / "agent-1.json5").read_text())
        bad["transport"]["auth"]["usrpwd"]["password"] = "wrong"
        cfg = tmp_path / "bad.json5"
        cfg.write_text(json.dumps(bad))
        intruder = actors.start(cfg, "intruder", prefix=lab.prefix(2), expect_open=False)
        ev = intruder.wait_open(timeout=30)
        out, err = world.communicate(timeout=180)
        assert world.returncode == 0, err
        for a in agents:
            _, aerr = a.communicate(timeout=30)
            assert a.returncode == 0, aerr
    finally:
        actors.close_all()
        for p in [world, *agents]:
            _stop(p)
    assert ev["ev"] == "open_error", ev  # the world was listening all along (the run ran)
    summary = json.loads(out)
    assert summary["steps"] == 200 and summary["malformed_messages"] == 0
    assert Trajectory.load(saved).same_as(simulator.simulate(scenario.load(TWO, sets)))


def test_an_agent_across_namespaces_cannot_speak_for_another(lab, tmp_path):
    """Zactor sessions with `formation credentials`' configs: agent 2's session (namespace 2)
    puts on cmd/1 through a publisher that matches the world's subscriber; the world drops
    it, while agent 1's own (namespace 1) and agent 2's own pass; the links cross the
    namespaces."""
    creds = tmp_path / "creds"
    ep = f"tcp/{lab.address(0)}:{PORT}"
    r = run_formation("credentials", TWO, "--out", creds, "--run", "ns", "--endpoint", ep)
    assert r.returncode == 0, r.stderr
    p = "formation/ns"
    actors = Actors()
    try:
        w = actors.start(creds / "world.json5", "world", prefix=lab.prefix(0))
        w.cmd("sub", id="cmd", key=f"{p}/cmd/*")
        w.cmd("queryable", id="params", key=f"{p}/params", reply="PARAMS")
        a = {}
        for i in (1, 2):
            a[i] = actors.start(creds / f"agent-{i}.json5", f"agent-{i}", prefix=lab.prefix(i))
            a[i].cmd("pub", id="cmd", key=f"{p}/cmd/{i}")
            assert [x["ok"] for x in a[i].get("q", f"{p}/params")] == ["PARAMS"]
        a[1].matching("cmd")
        a[1].cmd("put", pub="cmd", payload="C1")
        w.sample("cmd", key=f"{p}/cmd/1", payload="C1")
        a[2].cmd("pub", id="spoof", key=f"{p}/cmd/1")
        a[2].matching("spoof")
        a[2].cmd("put", pub="spoof", payload="SPOOF")
        a[2].matching("cmd")
        a[2].cmd("put", pub="cmd", payload="C2")  # the fence
        w.sample("cmd", key=f"{p}/cmd/2", payload="C2")
        assert [s["payload"] for s in w.samples("cmd")] == ["C1", "C2"]
        w.cmd("links")
        links = w.wait(lambda e: e["ev"] == "links")["links"]
        assert sorted(lk["dst"].split("/")[1].rsplit(":", 1)[0] for lk in links) == \
            [lab.address(1), lab.address(2)]
    finally:
        actors.close_all()


def test_lab_skips_cleanly_without_root(monkeypatch):
    """Where namespaces cannot be made, up() raises LabUnavailable (the fixture skips with
    its reason) and leaves nothing behind."""
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    lab = NetnsLab(3)
    with pytest.raises(LabUnavailable, match="root"):
        lab.up()
    assert lab.created == []
