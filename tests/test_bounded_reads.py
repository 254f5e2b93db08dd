"""Bounded reads (issue 24, item 7): scenario files, --vary grids and logs are checked for
their kind (a regular file), size and count before they are read or built: one line, exit 2
(the `timeout` of each command is only a guard against the hang this used to be). A large
generated scenario loads in linear time."""

from __future__ import annotations

import os

import pytest

from .conftest import TWO, run_formation
from .test_bad_input import check_one_line_error

GUARD = 60  # [s] a hang fails the test instead of eating CI's time


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "fifo.toml"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("command", ["simulate", "launch"])
@pytest.mark.parametrize("source", ["/dev/zero", "/dev/urandom", "fifo", "dir", "big"])
def test_a_scenario_that_is_not_a_small_regular_file_is_one_line(command, source, fifo,
                                                                 tmp_path):
    path = {"fifo": fifo, "dir": tmp_path, "big": tmp_path / "big.toml"}.get(source, source)
    if source == "big":
        with open(path, "wb") as f:
            f.truncate(17 << 20)  # sparse: 17 MB that take no disk
    args = [command, path] + (["--no-record"] if command == "launch" else [])
    r = run_formation(*args, timeout=GUARD)
    line = check_one_line_error(r, str(path))
    assert {"/dev/zero": "not a regular file", "/dev/urandom": "not a regular file",
            "fifo": "not a regular file", "dir": "is a directory",
            "big": "at most"}[source] in line


def test_a_vary_of_too_many_values_is_refused_before_one_is_built():
    r = run_formation("sweep", TWO, "--vary", "controller.epsilon=1:1e12:1e-3", "--out",
                      "/nonexistent-never-written", timeout=GUARD)
    check_one_line_error(r, "--vary controller.epsilon=1:1e12:1e-3", "1e+15 values",
                         "at most 10000")


def test_a_grid_of_too_many_points_is_refused_before_one_is_built():
    r = run_formation("sweep", TWO, "--vary", "controller.epsilon=1:1000:1",
                      "--vary", "latency.peer.delay=0:0.1:0.0001", "--seeds", "2", "--out",
                      "/nonexistent-never-written", timeout=GUARD)
    check_one_line_error(r, "4e+06 points", "at most 1000000")  # x 2 methods x 2 seeds


@pytest.mark.parametrize("source", ["fifo", "/dev/zero", "dir"])
@pytest.mark.parametrize("command", ["report", "recover", "replay"])
def test_a_log_that_is_not_a_regular_file_is_one_line(command, source, fifo, tmp_path):
    path = {"fifo": fifo, "dir": tmp_path}.get(source, source)
    extra = {"recover": ["--out", str(tmp_path / "out.mcap")],
             "replay": ["--listen", "tcp/127.0.0.1:1"]}.get(command, [])
    r = run_formation(command, path, *extra, timeout=GUARD)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    assert str(path) in r.stderr
    if source != "/dev/zero" or command != "replay":
        assert ("not a regular file" in r.stderr or "is a directory" in r.stderr), r.stderr


@pytest.mark.slow  # 10 000 agents: seconds, more on a busy machine
def test_a_generated_swarm_loads_in_linear_time(tmp_path):
    """`formation ring --n 10000`: the scenario's checks (the target shape, the close pairs)
    are linear in the agents: 10 000 agents take about the work of 5 x 2 000 (counted, not
    timed: the number of pairs compared and the solver's path)."""
    from world import scenario
    from world.scenario import graph, pairs

    path = tmp_path / "ring.toml"
    r = run_formation("ring", "--n", "10000", "--out", path, timeout=GUARD)
    assert r.returncode == 0, r.stderr
    calls = {"dense": 0, "pairs": 0}
    dense, dist = graph._centred_least_squares, pairs.math.dist

    def counting_dense(*a):
        calls["dense"] += 1
        return dense(*a)

    def counting_dist(*a):
        calls["pairs"] += 1
        return dist(*a)

    graph._centred_least_squares = counting_dense
    pairs.math.dist = counting_dist
    try:
        sc = scenario.load(path)
    finally:
        graph._centred_least_squares = dense
        pairs.math.dist = dist
    assert sc.n == 10000 and calls["dense"] == 0  # no n x n solve
    assert calls["pairs"] <= 9 * 10000  # neighbours in nearby cells only, not n^2 / 2
    z, residual = graph.target_shape(sc)
    assert residual < 1e-6 and z.shape == (10000, 2)
