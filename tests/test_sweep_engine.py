"""formation sweep on the batched engine and on a Dask cluster (issue 14): the same
results.csv as the reference simulator's local sweep, a worker killed mid-sweep, bad
--cluster addresses, the heat maps."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from agent.zenoh_bus import free_port
from tools.sweep import plots as sweep_plots

from . import procs
from .conftest import TEN, TWO

# The sweeps (the CLI, its worker processes, a Dask cluster) are marked slow; the one-line
# errors, which stop before any run, are not.

# a small grid with every latency feature on the peer channel, so seeds differ
GRID = ["--vary", "latency.peer.delay=0:0.1:0.05", "--methods", "rvf,rpa", "--seeds", "2",
        "--set", "scenario.duration=6", "--set", "latency.peer.jitter=0.02",
        "--set", "latency.peer.loss=0.1", "--set", "latency.sense.delay=0.01"]


def rows_of(path) -> tuple[list[str], set[tuple[str, ...]]]:
    """The header and the rows of a results.csv, as a set (rows come back in any order);
    a row written twice would make the set smaller than the file, so that is checked too."""
    with open(path, newline="") as f:
        lines = list(csv.reader(f))
    rows = {tuple(r) for r in lines[1:]}
    assert len(rows) == len(lines) - 1, "a row was written twice"
    return lines[0], rows


def one_line_error(r: subprocess.CompletedProcess, needle: str) -> None:
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert needle in lines[0] and "Traceback" not in r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("config, extra", [
    (TWO, []),
    (TEN, ["--set", "latency.actuate.jitter=0.02", "--set", "controller.switch=smooth"]),
])
def test_batch_engine_writes_the_reference_rows(config, extra, tmp_path, formation):
    ref = formation("sweep", config, *GRID, *extra, "--engine", "reference", "--jobs", "2",
                    "--out", tmp_path / "ref")
    assert ref.returncode == 0, ref.stderr
    bat = formation("sweep", config, *GRID, *extra, "--engine", "batch", "--jobs", "2",
                    "--max-batch", "4", "--out", tmp_path / "bat")
    assert bat.returncode == 0, bat.stderr
    assert "on the batched engine" in bat.stderr
    cols, a = rows_of(tmp_path / "ref" / "results.csv")
    cols_b, b = rows_of(tmp_path / "bat" / "results.csv")
    assert cols == cols_b and len(a) == 12
    assert a == b  # every metric column, cell for cell
    # auto picks the batched engine for this grid, without a line about falling back
    auto = formation("sweep", config, *GRID, *extra, "--out", tmp_path / "auto")
    assert auto.returncode == 0 and "on the batched engine" in auto.stderr, auto.stderr
    assert rows_of(tmp_path / "auto" / "results.csv")[1] == a


@pytest.mark.slow
def test_runs_that_fly_apart_fail_alone_on_both_engines(tmp_path, formation):
    # 1e-101 m apart with no a_max bound: the RPA's 1 / d^3 overflows and its state stops
    # being finite; the RVF runs of the same chunks do not
    wild = ["--vary", "latency.peer.delay=0:0.1:0.05", "--methods", "rvf,rpa", "--seeds", "2",
            "--set", "scenario.duration=1", "--set", "controller.a_max_enabled=false",
            "--set", "agents.1.position=[1e-101, 0.0]",
            "--set", "agents.2.position=[-1e-101, 0.0]", "--jobs", "2"]
    got = {}
    for engine in ("reference", "batch"):
        r = formation("sweep", TWO, *wild, "--engine", engine, "--out", tmp_path / engine)
        assert r.returncode == 1, r.stderr  # some runs failed, and the summary says so
        assert "6 runs done, 0 already" in r.stderr and "6 failed" in r.stderr, r.stderr
        failed = {ln for ln in r.stderr.splitlines() if ln.startswith("sweep: failed: ")}
        assert len(failed) == 6 and all(", rpa: " in ln for ln in failed), failed
        assert "Traceback" not in r.stderr
        got[engine] = failed, rows_of(tmp_path / engine / "results.csv")
    assert got["batch"] == got["reference"]  # the same rows, the same failures
    assert {r[1] for r in got["batch"][1][1]} == {"rvf"}


def test_engine_batch_where_it_cannot_run_is_one_line(tmp_path, formation):
    r = formation("sweep", TWO, "--vary", "latency.peer.delay=0:0.1:0.1", "--engine", "batch",
                  "--distributed", "--out", tmp_path / "x")
    one_line_error(r, "--engine batch")
    assert not (tmp_path / "x" / "results.csv").exists()


# --- a Dask cluster on loopback --------------------------------------------------------------


@pytest.fixture
def cluster(tmp_path):
    """A LocalCluster (2 worker processes, 127.0.0.1, no dashboard) in a child process;
    yields (address, the child, its stdin/stdout to ask it which worker is busy)."""
    log = open(tmp_path / "cluster.log", "w")
    p = subprocess.Popen([sys.executable, "-m", "tests.dask_cluster"], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=log, text=True, env=procs.env(),
                         cwd=procs.ROOT, start_new_session=True)
    tree: set[int] = set()
    try:
        hello = json.loads(p.stdout.readline() or "null")
        assert hello is not None, (tmp_path / "cluster.log").read_text()
        tree |= _descendants(p.pid)
        yield hello["address"], p
    finally:
        tree |= _descendants(p.pid)
        if p.poll() is None:
            p.stdin.write("quit\n")
            p.stdin.flush()
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(timeout=10)
        for pid in tree:  # a nanny or worker the cluster did not close (by pid)
            if procs.alive(pid):
                os.kill(pid, signal.SIGKILL)
        p.stdin.close()
        p.stdout.close()
        log.close()


def _descendants(pid: int) -> set[int]:
    out, todo = set(), [pid]
    while todo:
        for c in procs.children(todo.pop()):
            out.add(c)
            todo.append(c)
    return out


def _busy(p: subprocess.Popen) -> dict[int, int]:
    p.stdin.write("processing\n")
    p.stdin.flush()
    return {int(k): v for k, v in json.loads(p.stdout.readline()).items()}


@pytest.mark.slow
def test_cluster_sweep_writes_the_local_csv(cluster, tmp_path, formation):
    address, _ = cluster
    local = formation("sweep", TWO, *GRID, "--jobs", "2", "--out", tmp_path / "local")
    assert local.returncode == 0, local.stderr
    r = formation("sweep", TWO, *GRID, "--cluster", address, "--out", tmp_path / "dask")
    assert r.returncode == 0, r.stderr
    assert f"on the Dask cluster at {address}" in r.stderr
    assert rows_of(tmp_path / "local" / "results.csv") == \
        rows_of(tmp_path / "dask" / "results.csv")
    # resumable: a second run on the cluster has nothing to do
    again = formation("sweep", TWO, *GRID, "--cluster", address, "--out", tmp_path / "dask")
    assert again.returncode == 0 and "0 runs done, 12 already" in again.stderr, again.stderr


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_has_its_chunk_redone(cluster, tmp_path, formation):
    address, helper = cluster
    grid = ["--vary", "latency.peer.delay=0:0.35:0.05", "--methods", "rvf,rpa", "--seeds", "2",
            "--set", "scenario.duration=4", "--set", "latency.peer.jitter=0.02",
            "--max-batch", "2"]  # 32 runs in chunks of at most 2: both workers stay busy
    out = tmp_path / "kill"
    p = procs.start("sweep", TEN, *grid, "--cluster", address, "--out", out)
    try:
        results = out / "results.csv"
        procs.wait_for(lambda: results.exists() and len(results.read_text().splitlines()) > 1,
                       120, "the first row")
        victim = procs.wait_for(lambda: next((pid for pid, n in _busy(helper).items()
                                              if n > 0), None), 30, "a busy worker")
        os.kill(victim, signal.SIGKILL)
        _, err = p.communicate(timeout=240)
    finally:
        procs.stop(p)
    assert p.returncode == 0, err
    assert "32 runs done, 0 already" in err and "0 failed" in err, err
    _, rows = rows_of(results)
    keys = [r[:3] for r in rows]
    assert len(rows) == 32 and len(set(keys)) == 32  # every run, once
    # the cluster replaced the worker it lost (its nanny restarted it)
    procs.wait_for(lambda: len(_busy(helper)) == 2, 30, "the nanny to restart the worker")
    assert victim not in _busy(helper)
    # and the rows are the local sweep's
    local = formation("sweep", TEN, *grid, "--jobs", "2", "--out", tmp_path / "local")
    assert local.returncode == 0, local.stderr
    assert rows_of(tmp_path / "local" / "results.csv")[1] == rows


@pytest.mark.parametrize("address, needle", [
    ("garbage", "not a scheduler address"),
    ("tcp://127.0.0.1:99999", "port in 1-65535"),
    ("FREE", "cannot connect"),
])
def test_bad_cluster_address_is_one_line(address, needle, tmp_path, formation):
    if address == "FREE":
        address = f"tcp://127.0.0.1:{free_port()}"  # nothing listens there
    r = formation("sweep", TWO, "--vary", "latency.peer.delay=0:0.1:0.1", "--cluster", address,
                  "--out", tmp_path / "x", timeout=30)
    one_line_error(r, needle)
    assert not (tmp_path / "x" / "results.csv").exists()


def test_cluster_without_dask_says_how_to_install_it(tmp_path):
    code = ("import sys; sys.modules['distributed'] = None\n"  # as if the extra were missing
            "from tools.cli import main\n"
            f"sys.exit(main(['sweep', {str(TWO)!r}, '--vary', 'latency.peer.delay=0:0.1:0.1', "
            f"'--cluster', 'tcp://127.0.0.1:8786', '--out', {str(tmp_path / 'x')!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=procs.env(), cwd=procs.ROOT, timeout=60)
    one_line_error(r, "pip install -e '.[cluster]'")


# --- heat maps ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_two_keys_give_heat_maps_of_each_method(tmp_path, formation):
    from matplotlib import image

    out = tmp_path / "map"
    r = formation("sweep", TWO, "--vary", "latency.peer.delay=0:0.3:0.15",
                  "--vary", "controller.epsilon=5:29:12", "--methods", "rvf,rpa", "--seeds", "2",
                  "--set", "scenario.duration=12", "--set", "latency.sense.delay=0.1",
                  "--set", "latency.sense.jitter=0.05", "--jobs", "2", "--out", out)
    assert r.returncode == 0, r.stderr
    name = "latency_peer_delay_x_controller_epsilon"
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for metric in ("min_distance", "collision_rate"):
        png = out / f"{metric}_map_{name}.png"
        img = image.imread(png)  # a real PNG, read back
        # two panels side by side: 2 x 5.2 in wide, 4.4 in high, at 110 dpi
        assert img.shape[:2] == (484, 1144)
        assert img[..., :3].std() > 0.05  # not a blank canvas
    # the map's values are the CSV's, aggregated over the two seeds of each cell
    xs, ys, z = sweep_plots.heat_grid(rows, "latency.peer.delay", "controller.epsilon", "rpa",
                                      "min_distance")
    assert xs == [0.0, 0.15, 0.3] and ys == [5.0, 17.0, 29.0]
    for iy, y in enumerate(ys):
        for ix, x in enumerate(xs):
            cell = [float(r["min_distance"]) for r in rows if r["method"] == "rpa"
                    and float(r["latency.peer.delay"]) == x
                    and float(r["controller.epsilon"]) == y]
            assert len(cell) == 2 and z[iy, ix] == min(cell)
    _, _, rate = sweep_plots.heat_grid(rows, "latency.peer.delay", "controller.epsilon", "rpa",
                                       "collision_rate")
    within = [[np.mean([r["collisions"] != "[]" for r in rows if r["method"] == "rpa"
                        and float(r["latency.peer.delay"]) == x
                        and float(r["controller.epsilon"]) == y]) for x in xs] for y in ys]
    assert np.array_equal(rate, np.array(within))
    # one method, one panel: half as wide
    one = sweep_plots.write_heatmaps([r for r in rows if r["method"] == "rvf"],
                                     "latency.peer.delay", "controller.epsilon", 0.5,
                                     tmp_path / "one")
    assert [image.imread(p).shape[:2] for p in one] == [(484, 572), (484, 572)]
