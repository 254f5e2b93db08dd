"""Every bad input of issue 2 gets one line naming file and key, and exit status 2.

Broken assumptions of the paper are warnings: the run goes on and they are kept."""

from __future__ import annotations

import json
import tomllib

import pytest

from .conftest import TWO

BASE = TWO.read_text()


def write(tmp_path, text, name="bad.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def edit(old, new):
    assert old in BASE, old
    return BASE.replace(old, new, 1)


def check_one_line_error(result, *needles):
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert lines[0].startswith("formation")
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert result.stdout == ""
    return lines[0]


CASES = {
    # id: (scenario text, strings the one line must contain)
    "toml-syntax": (BASE.replace("dt = 0.01", "dt = = 0.01"), ["TOML syntax error", "line"]),
    "unknown-key": (edit("eta = 1.0", "eta = 1.0\nkappa = 3"), ["controller.kappa", "unknown key",
                                                                "valid keys"]),
    "unknown-table": (BASE + "\n[bogus]\nx = 1\n", ["bogus", "unknown key"]),
    "missing-key": (edit("D = 1.0 ", "# no D "), ["controller.D", "missing key"]),
    "wrong-type": (edit("M1 = 0.9", 'M1 = "fast"'), ["controller.M1", "must be a number"]),
    "wrong-type-vector": (edit("position = [3.0, 0.0]", "position = [3.0]"),
                          ["agents.1.position", "two numbers"]),
    "D-non-positive": (edit("D = 1.0 ", "D = 0.0 "), ["controller.D", "> 0"]),
    "d-non-positive": (edit("d = 0.5 ", "d = -0.5 "), ["controller.d", "> 0"]),
    "dt-non-positive": (edit("dt = 0.01", "dt = 0"), ["scenario.dt", "> 0"]),
    "duration-non-positive": (edit("duration = 30.0", "duration = -1"),
                              ["scenario.duration", "> 0"]),
    "d-not-below-D": (edit("d = 0.5 ", "d = 1.5 "), ["controller.d", "below", "D = 1"]),
    "2M1-not-below-M2": (edit("M2 = 2.0", "M2 = 1.8"), ["controller.M2", "2 M1 < M2"]),
    "duplicate-id": (edit("id = 2", "id = 1"), ["agents[1].id", "used twice"]),
    "edge-to-nobody": (edit("from = 2\nto = 1", "from = 7\nto = 1"),
                       ["edges[0].from", "no agent has id 7", "ids are 1, 2"]),
    "bad-method": (edit('method = "rvf"', 'method = "magic"'),
                   ["scenario.method", '"rvf"', '"rpa"', '"none"']),
    "bad-epsilon": (edit("epsilon = 29.0", 'epsilon = "big"'), ["controller.epsilon", '"auto"']),
    "latency-loss": (BASE + "\n[latency.peer]\nloss = 1.5\n", ["latency.peer.loss", "[0, 1)"]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scenario(case, tmp_path, formation):
    text, needles = CASES[case]
    path = write(tmp_path, text)
    line = check_one_line_error(formation("simulate", path), *needles)
    assert str(path) in line  # names the file


@pytest.mark.parametrize("override, needles", [
    ("controller.nope=1", ["--set controller.nope=1", "unknown key", "controller.epsilon"]),
    ("nope.x=1", ["unknown key 'nope.x'", "scenario"]),
    ("scenario=1", ["unknown key 'scenario'"]),
    ("agents.9.position=[0,0]", ["no agent with id 9"]),
    ("latency.peer.speed=3", ["latency.peer.speed", "delay"]),
    ("justakey", ["KEY=VALUE"]),
    ("controller.epsilon=-3", ["controller.epsilon", "> 0"]),
])
def test_bad_set(override, needles, formation):
    check_one_line_error(formation("simulate", TWO, "--set", override), *needles)


@pytest.mark.parametrize("args, needles", [
    (["simulate", "/no/such/file.toml"], ["/no/such/file.toml", "no such file"]),
    (["simulate", TWO, "--method", "magic"], ["--method", "invalid choice"]),
    (["bound", "--D", "1", "--d", "x", "--M1", "0.9", "--M2", "2"], ["--d", "number"]),
    (["bound", "--D", "1", "--d", "2", "--M1", "0.9", "--M2", "2"], ["--d", "below"]),
    (["bound", "--D", "1", "--d", "0.5", "--M1", "0.9", "--M2", "2", "--rho", "0"], ["--rho"]),
])
def test_bad_command_line(args, needles, formation):
    check_one_line_error(formation(*args), *needles)


def test_set_overrides_a_key(formation):
    r = formation("simulate", TWO, "--set", "controller.epsilon=40", "--set",
                  "scenario.duration=2", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["epsilon"] == 40 and s["steps"] == 200


def test_set_string_value_and_method_flag(formation):
    r = formation("simulate", TWO, "--set", "scenario.method=rpa", "--set", "scenario.duration=1",
                  "--json")
    assert json.loads(r.stdout)["method"] == "rpa"
    r = formation("simulate", TWO, "--method", "none", "--set", "scenario.duration=1", "--json")
    assert json.loads(r.stdout)["method"] == "none"


WARNINGS = {
    "no-spanning-tree": (
        # drop both edges into agent 1 and agent 2 -> two isolated agents
        BASE.split("[[edges]]")[0] + "\n[[agents]]\nid = 3\nposition = [0.0, 5.0]\n"
        "\n[[edges]]\nfrom = 1\nto = 2\nc = [4.0, 0.0]\n", "Assumption 1"),
    "inconsistent-formation": (edit("c = [4.0, 0.0]", "c = [5.0, 0.0]"), "no formation satisfies"),
    "short-formation-vector": (edit("c = [-4.0, 0.0]", "c = [-0.8, 0.0]").replace(
        "c = [4.0, 0.0]", "c = [0.8, 0.0]"), "Assumption 2"),
    "start-within-D": (edit("position = [-3.0, 0.0]", "position = [2.5, 0.0]"), "Assumption 3"),
    "epsilon-below-theorem-2": (edit("epsilon = 29.0", "epsilon = 20.0"), "Theorem 2"),
}


@pytest.mark.parametrize("case", sorted(WARNINGS))
def test_broken_assumption_is_a_warning(case, tmp_path, formation):
    text, needle = WARNINGS[case]
    path = write(tmp_path, text)
    r = formation("simulate", path, "--set", "scenario.duration=1", "--json")
    assert r.returncode == 0, r.stderr
    assert any(needle in line and "warning" in line for line in r.stderr.splitlines()), r.stderr
    summary = json.loads(r.stdout)
    assert any(needle in w for w in summary["warnings"])
    assert summary["steps"] == 100  # the run went on


def test_paper_scenario_has_no_warning(formation):
    r = formation("simulate", TWO, "--set", "scenario.duration=1", "--json")
    assert r.returncode == 0 and r.stderr == ""
    assert json.loads(r.stdout)["warnings"] == []


def test_epsilon_auto_uses_theorem_2_with_margin(formation):
    r = formation("simulate", TWO, "--set", "controller.epsilon=auto", "--set",
                  "controller.epsilon_margin=1.1", "--set", "scenario.duration=1", "--json")
    s = json.loads(r.stdout)
    assert s["epsilon"] == pytest.approx(1.1 * 28.5937, rel=1e-4)
    assert s["warnings"] == []


# --------------------------------------------------------------------------------------------
# Issue 11, point 5: every input that gave a traceback or a wrong outcome on simulate or launch
# is one line naming the file and key (or option) and what would be valid, exit status 2,
# before any process starts. The command runs in this process (tools.cli.main, the
# ``formation`` entry point), except where the bug was in a child process. The two log inputs
# of the list (a corrupted chunk, absurd metadata) are in tests/test_logrecover.py:
# test_a_corrupt_chunk_is_skipped_and_the_rest_read, test_damage_anywhere_is_never_more_than_a_
# one_line_error, test_absurd_metadata_is_one_line and test_metadata_that_does_not_fit_the_log.


@pytest.fixture
def cli(capsys):
    """``formation ARGS`` in this process: (returncode, stdout, stderr), as a subprocess's."""
    from types import SimpleNamespace

    from tools import cli as entry

    def run(*args):
        capsys.readouterr()
        try:
            rc = entry.main([str(a) for a in args])
        except SystemExit as exc:  # argparse's errors
            rc = exc.code
        out, err = capsys.readouterr()
        return SimpleNamespace(returncode=rc, stdout=out, stderr=err)

    return run


@pytest.fixture
def no_process(monkeypatch):
    """Any attempt to start a process fails the test: what is refused is refused first."""
    import subprocess

    def refuse(*args, **kw):
        raise AssertionError(f"a process was started: {args}")

    monkeypatch.setattr(subprocess, "Popen", refuse)


def named(name: str) -> str:
    return edit('name = "paper_two_agents"', f"name = {json.dumps(name)}")


NOT_A_TABLE = "scenario = 5\n[controller]\n" + BASE.split("[controller]")[1]

ISSUE_11 = {
    # id: (scenario text, extra arguments, strings the one line must contain)
    "duration-1e12": (edit("duration = 30.0", "duration = 1e12"), [],
                      ["scenario.duration", "100,000,000,000,000 steps", "need about",
                       "available", "shorten scenario.duration"]),
    "dt-1e-300": (edit("dt = 0.01 ", "dt = 1e-300 "), [],
                  ["scenario.dt", "3e+301 steps", "at most 2^53"]),
    "steps-overflow": (edit("dt = 0.01 ", "dt = 1e-300 ").replace("duration = 30.0",
                                                                 "duration = 1e300"), [],
                       ["scenario.dt", "inf steps", "at most 2^53"]),
    "nested-3000": ("x = " + "[" * 3000 + "]" * 3000 + "\n" + BASE, [],
                    ["nested too deeply", "three levels at most"]),
    "nested-in-a-key": (edit("position = [3.0, 0.0]", "position = " + "[" * 3000 + "]" * 3000),
                        [], ["nested too deeply"]),
    "name-100000": (named("a" * 100_000), [],
                    ["scenario.name", "at most 200 characters (it has 100000)", "..."]),
    "name-NUL": (named("a\0b"), [], ["scenario.name", "without control characters", "U+0000",
                                     r"'a\x00b'"]),
    "name-escape": (named("\x1b[2J"), [], ["scenario.name", "U+001B"]),
    "agent-id-2^32": (edit("id = 2", "id = 4294967296"), [],
                      ["agents[1].id", "an integer in [0, 2^32)", "4294967296"]),
    "edge-to-2^32": (edit("from = 2\nto = 1", "from = 4294967296\nto = 1"), [],
                     ["edges[0].from", "[0, 2^32)"]),
    "set-into-latency-5": ("latency = 5\n" + BASE, ["--set", "latency.seed=1"],
                           ["--set latency.seed=1", "latency in", "bad.toml is 5, not a table"]),
    "set-into-latency-peer-5": ("latency = {peer = 5}\n" + BASE,
                                ["--set", "latency.peer.delay=0.1"],
                                ["--set latency.peer.delay=0.1", "latency.peer in",
                                 "bad.toml is 5"]),
    "set-into-agents-5": ("agents = 5\n" + BASE.split("[[agents]]")[0],
                          ["--set", "agents.1.position=[0,0]"],
                          ["--set agents.1.position=[0,0]", "agents in", "bad.toml is 5",
                           "not an array of [[agents]] tables"]),
    "set-into-scenario-5": (NOT_A_TABLE, ["--set", "scenario.dt=0.1"],
                            ["--set scenario.dt=0.1", "scenario in", "bad.toml is 5"]),
    "method-into-scenario-5": (NOT_A_TABLE, ["--method", "rpa"],
                               ["--method rpa", "scenario in", "bad.toml is 5"]),
    "epsilon-auto-overflows": (BASE, ["--set", "controller.epsilon=auto", "--set",
                                      "controller.epsilon_margin=1e308"],
                               ["controller.epsilon", "not a finite number"]),
}


@pytest.mark.parametrize("case", sorted(ISSUE_11))
def test_issue_11_input_is_one_line(case, tmp_path, cli, no_process, monkeypatch):
    from world import options

    monkeypatch.setattr(options, "available_memory", lambda: 16 * 2**30)
    text, extra, needles = ISSUE_11[case]
    path = write(tmp_path, text)
    line = check_one_line_error(cli("simulate", path, *extra), *needles)
    assert str(path) in line  # names the file
    # launch refuses it with the same line, before any process starts
    assert check_one_line_error(cli("launch", path, "--no-record", *extra)) == line


def test_agent_id_2_to_the_32_on_the_agent_command_line(cli, no_process):
    line = check_one_line_error(cli("agent", "--run", "r", "--id", str(2**32)),
                                "--id", "an agent id (an integer in [0, 2^32))")
    assert line.startswith("formation agent: error:")
    assert cli("agent", "--run", "r", "--id", "-1").returncode == 2


@pytest.mark.parametrize("depth", [10, 100, 300, 1000, 3000])
def test_nesting_at_any_depth_is_one_line(depth, tmp_path, cli):
    """Wherever Python's recursion gives out (in tomllib, in copying, in showing the value),
    the outcome is one line: the position that is not two numbers, or the nesting itself."""
    deep = "[" * depth + "1.0, 2.0" + "]" * depth
    path = write(tmp_path, edit("position = [3.0, 0.0]", f"position = {deep}"))
    for args in (["simulate", path], ["simulate", TWO, "--set", f"agents.1.position={deep}"]):
        line = check_one_line_error(cli(*args))
        assert "agents.1.position" in line or (depth >= 100 and "nested too deeply" in line), \
            line


@pytest.mark.parametrize("name", ["ünïcødé 名前", "a/b", "**"])
def test_a_name_that_is_no_run_id_runs_and_records(name, tmp_path, cli):
    """A run id is derived from any name (agent/protocol/keys.py): simulate --record writes a
    whole log under it, nothing beside the log, and report reads it back."""
    from agent.protocol import check_run, run_id_for
    from tools.log import reader as logread

    path = write(tmp_path, named(name))
    out = tmp_path / "out"
    out.mkdir()
    log = out / "run.mcap"
    r = cli("simulate", path, "--set", "scenario.duration=0.2", "--record", log, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["scenario"] == name
    assert sorted(p.name for p in out.iterdir()) == ["run.layout.json", "run.mcap"]
    opened = logread.open_log(log)
    assert opened.recovery.complete and opened.scenario.name == name
    assert opened.meta["run"] == run_id_for(name) == check_run(run_id_for(name))
    assert logread.trajectory(opened).steps == 20
    assert cli("report", log, "--json").returncode == 0


@pytest.mark.parametrize("name", ["ünïcødé 名前", "a/b", "**"])
def test_default_log_path_is_a_file_name_for_any_name(name, tmp_path):
    from tools.log.recorder import default_log_path

    p = default_log_path(name, tmp_path)
    assert p.parent == tmp_path and "/" not in p.name and "*" not in p.name


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ünïcødé 名前", "a/b", "**"])
def test_launch_of_a_name_that_is_no_run_id(name, tmp_path):
    """The bug was in the launched processes (a --run the user never gave was blamed): a real
    launch, recorded to its default path under runs/ in its own directory."""
    from .conftest import run_formation

    path = write(tmp_path, named(name))
    r = run_formation("launch", path, "--set", "scenario.duration=0.2", "--json",
                      cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "--run" not in r.stderr
    s = json.loads(r.stdout)
    assert s["scenario"] == name and s["steps"] == 20
    logs = list((tmp_path / "runs").iterdir())
    assert {p.suffix for p in logs} == {".mcap", ".npz", ".json"}, logs  # flat: no runs/a/


@pytest.mark.parametrize("option", ["--listen", "--connect"])
@pytest.mark.parametrize("value, needle", [
    ("garbage", "expected a Zenoh endpoint PROTOCOL/HOST:PORT"),
    ("tcp/127.0.0.1:99999", "the port must be a number in 1-65535"),
    ("tcp/foo", "the address needs a port"),
    ("tcp/", "expected a Zenoh endpoint"),
    ("xyz/127.0.0.1:7447", "unknown protocol 'xyz'"),
    ("tcp/[nope]:7447", "not an IPv6 address"),
    ("tcp/a b:7447", "expected a Zenoh endpoint"),
])
def test_a_bad_endpoint_is_one_line_before_anything_starts(option, value, needle, cli,
                                                           no_process):
    commands = {"--listen": [["world", TWO], ["launch", TWO, "--no-record"],
                             ["replay", "no-such.mcap"]],
                "--connect": [["agent", "--run", "r", "--id", "1"], ["record", "--run", "r",
                                                                     "--out", "x.mcap"],
                              ["view", "--run", "r"], ["replay", "no-such.mcap"]]}
    for args in commands[option]:
        line = check_one_line_error(cli(*args, option, value), f"argument {option}", needle)
        assert line.startswith(f"formation {args[0]}: error:")


def test_good_endpoints_pass():
    from agent.options import endpoint

    for e in ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447", "udp/10.0.0.1:1",
              "tls/host.example:7447", "tcp/127.0.0.1:7447#iface=lo", "unixsock-stream/x.sock"]:
        assert endpoint(e) == e


def test_zenoh_refusing_an_endpoint_is_a_bus_error():
    from agent.bus import BusError
    from agent.zenoh_bus import make_config

    with pytest.raises(BusError, match="--listen garbage: .*Endpoints must be of the form"):
        make_config("peer", listen=["garbage"])


def ring(n: int) -> str:
    from tools.swarm import ring_scenario

    return ring_scenario(n)


@pytest.fixture
def no_assumption_checks(monkeypatch):
    """The paper's assumptions (work in n^3) must not be reached."""
    from world.scenario import loading

    def refuse(sc):
        raise AssertionError("the assumptions were checked")

    monkeypatch.setattr(loading, "_with_warnings", refuse)


def test_2000_agents_simulate_refuses_at_once(tmp_path, cli, monkeypatch, no_assumption_checks):
    """2000 agents over the ring's 60 s need hundreds of GB: refused in one line before the
    checks that grow as n^3."""
    from world import options

    monkeypatch.setattr(options, "available_memory", lambda: 16 * 2**30)
    path = write(tmp_path, ring(2000))
    check_one_line_error(cli("simulate", path), "scenario.duration", "2000 agents over 6,000 "
                         "steps", "need about 716 GB", "16 GB available")


def test_2000_agents_launch_is_capped_at_once(tmp_path, cli, monkeypatch, no_process,
                                               no_assumption_checks):
    from tools.launch import capacity

    monkeypatch.setattr(capacity, "meminfo_mb", lambda field: 8192.0)
    path = write(tmp_path, ring(2000))
    check_one_line_error(cli("launch", path, "--no-record"), str(path), "2000 agents are more "
                         "than this machine holds in one launch: at most 389",
                         "8.0 GB of memory available at 20 MB per agent")


def test_2000_agents_that_fit_say_so_before_the_long_checks(tmp_path, monkeypatch, capsys):
    """A scenario of thousands of agents that is run: a line on stderr before the checks
    whose work grows as n^3 (seconds; lstsq took a minute before)."""
    from world import options
    from world.scenario import loading

    monkeypatch.setattr(options, "available_memory", lambda: 2**50)
    seen = []

    def spy(sc):
        seen.append(capsys.readouterr().err)
        return sc

    monkeypatch.setattr(loading, "_with_warnings", spy)
    path = write(tmp_path, ring(2000))
    args = argparse_args(path)
    assert options.load_scenario(args).n == 2000
    assert seen and "2000 agents: checking the paper's assumptions" in seen[0]


def argparse_args(path, *overrides):
    from types import SimpleNamespace

    return SimpleNamespace(config=str(path), overrides=list(overrides), method=None)


def test_many_agents_checks_equal_the_exact_ones(monkeypatch):
    """Above LSTSQ_MAX agents the target shape comes from the normal equations: it equals
    lstsq's, for consistent labels and for labels no formation satisfies."""
    import dataclasses

    import numpy as np

    from agent.spec import Edge
    from world import scenario
    from world.scenario import graph

    sc = scenario.from_dict(tomllib.loads(ring(60)))
    bent = dataclasses.replace(sc, edges=(Edge(sc.edges[0].src, sc.edges[0].dst, (0.5, -0.25)),
                                          *sc.edges[1:]))
    for s in (sc, bent):
        monkeypatch.setattr(graph, "LSTSQ_MAX", 10**9)
        exact, exact_residual = graph.target_shape(s)
        monkeypatch.setattr(graph, "LSTSQ_MAX", 10)
        fast, residual = graph.target_shape(s)
        assert np.allclose(fast, exact, rtol=0, atol=1e-9)
        assert residual == pytest.approx(exact_residual, abs=1e-9)
    assert residual > 1e-3  # the bent one: the warning's condition holds either way


def _graph(n, edges):
    import dataclasses

    from agent.spec import AgentStart, Edge
    from world import scenario

    return dataclasses.replace(
        scenario.from_dict(tomllib.loads(BASE)),
        agents=tuple(AgentStart(i, (10.0 * i, 0.0)) for i in range(1, n + 1)),
        edges=tuple(Edge(a, b, (1.0, 0.0)) for a, b in edges))


def _reaches_all_from_some_root(n, edges):
    """Assumption 1 the slow way: a search from every agent."""
    for root in range(1, n + 1):
        seen, stack = {root}, [root]
        while stack:
            x = stack.pop()
            for a, b in edges:
                if a == x and b not in seen:
                    seen.add(b)
                    stack.append(b)
        if len(seen) == n:
            return True
    return False


@pytest.mark.parametrize("n, edges, tree", [
    (3, [(1, 2), (2, 3)], True), (3, [(2, 1), (3, 1)], False), (3, [(3, 1), (1, 2)], True),
    (4, [(1, 2), (3, 4)], False), (4, [(4, 3), (3, 2), (2, 1), (1, 4)], True),
    (4, [(2, 1), (3, 1), (4, 1), (1, 2)], False), (1, [], True),
])
def test_spanning_tree_in_one_search(n, edges, tree):
    from world import scenario

    assert scenario.has_spanning_tree(_graph(n, edges)) is tree


def test_spanning_tree_in_one_search_agrees_with_a_search_from_every_agent():
    import random

    from world import scenario

    rnd = random.Random(5)
    answers = set()
    for _ in range(300):
        n = rnd.randint(1, 7)
        edges = list({(a, b) for a, b in ((rnd.randint(1, n), rnd.randint(1, n))
                                          for _ in range(rnd.randint(0, 2 * n))) if a != b})
        tree = _reaches_all_from_some_root(n, edges)
        assert scenario.has_spanning_tree(_graph(n, edges)) is tree, (n, edges)
        answers.add(tree)
    assert answers == {True, False}


# --------------------------------------------------------------------------------------------
# Beyond the issue's list: files that are not scenarios, --set syntax, outputs that cannot be
# written (refused before the run, which would otherwise end by losing what it made).


def special_files(tmp_path) -> dict:
    (tmp_path / "empty.toml").write_text("")
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "nul.toml").write_bytes(b"\0\0\0")
    (tmp_path / "adir.toml").mkdir()
    return {name: tmp_path / f"{name}.toml" for name in ("empty", "binary", "nul", "adir")}


@pytest.mark.parametrize("file, needles", [
    ("empty", ["scenario.duration: missing key"]),
    ("binary", ["not a text file (TOML is UTF-8): byte 128 is not UTF-8"]),
    ("nul", ["TOML syntax error"]),
    ("adir", ["is a directory, not a scenario file"]),
    ("missing", ["no such file"]),
])
@pytest.mark.parametrize("command", ["simulate", "launch", "world", "layout", "credentials"])
def test_a_file_that_is_no_scenario(file, needles, command, tmp_path, cli, no_process):
    path = special_files(tmp_path).get(file, tmp_path / "missing.toml")
    extra = {"launch": ["--no-record"], "credentials": ["--out", tmp_path / "creds"]}
    line = check_one_line_error(cli(command, path, *extra.get(command, [])), *needles)
    assert str(path) in line


def test_a_byte_order_mark_is_no_key(tmp_path, cli):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + BASE.encode())
    r = cli("simulate", path, "--set", "scenario.duration=0.1", "--json")
    assert r.returncode == 0, r.stderr
    r = cli("sweep", path, "--set", "scenario.duration=0.1", "--vary",  # reads it as simulate
            "controller.eta=1:2:1", "--methods", "rvf", "--out", tmp_path / "sweep")
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("override, needles", [
    ("=1", ["--set =1", "KEY=VALUE"]),
    ("controller..eta=1", ["the key 'controller..eta' has an empty part"]),
    (".=1", ["has an empty part"]),
    ("controller.eta=[1", ["controller.eta", "must be a number > 0", "'[1'"]),
    ("controller.eta={a=1}", ["controller.eta", "must be a number > 0"]),
    ("controller.eta=\0", ["controller.eta", r"'\x00'"]),
    # named by the id typed, not by the table's place (issue 23)
    ("agents.1.position=[3.0]", ["agents.1.position", "two numbers"]),
    ("agents.2.position=[3.0]", ["agents.2.position", "two numbers"]),
    ("agents.1.position=[nan, 0]", ["agents.1.position", "two numbers"]),
    ("agents.1.position=[inf, 0]", ["agents.1.position", "two numbers"]),
    ("agents.x.position=[1,0]", ["no agent with id x; ids are 1, 2"]),
    ("agents.1.position.x=1", ["unknown key 'agents.1.position.x'"]),
    ("agents.1.id=7", ["unknown key 'agents.1.id'"]),
    ("latency.peer=1", ["unknown key 'latency.peer'"]),
    ("latency.links.0.delay=1", ["unknown key 'latency.links.0.delay'"]),
    ("edges.0.c=[1,1]", ["unknown key 'edges.0.c'"]),
    ("scenario.dt=inf", ["scenario.dt", "must be a number > 0, got inf"]),
    ("scenario.dt=nan", ["scenario.dt", "must be a number > 0, got nan"]),
    ("scenario.seed=1e400", ["scenario.seed", "must be an integer"]),
    ("scenario.seed=1.5", ["scenario.seed", "must be an integer"]),
    ("scenario.name=" + "x" * 300, ["scenario.name", "at most 200 characters (it has 300)"]),
    ("scenario.description=\"\\u0007\"", ["scenario.description", "U+0007"]),
    ("x" * 5000 + "=1", ["unknown key", "..."]),
    # the fuzzer's finding (tests/test_fuzz_scenarios.py): str.splitlines breaks at these
    ("\x1e", [r"--set \x1e: expected KEY=VALUE"]),
    ("a\u2028b", [r"--set a\u2028b: expected KEY=VALUE"]),
    ("scenario.name=\"a\u2029b\"", ["scenario.name", "U+2029"]),
    ("scenario.nope\x85=1", [r"--set scenario.nope\x85=1: unknown key 'scenario.nope'"]),
])
def test_bad_set_in_process(override, needles, cli):
    line = check_one_line_error(cli("simulate", TWO, "--set", override), *needles)
    assert len(line) < 400


@pytest.mark.parametrize("args, needles", [
    (["simulate", TWO, "--save", "/proc/nope.npz"], ["--save /proc/nope.npz", "cannot write"]),
    (["simulate", TWO, "--plots", "/proc/nope"], ["--plots /proc/nope", "cannot write"]),
    (["launch", TWO, "--record", "/proc/x.mcap"], ["--record /proc/x.mcap", "cannot write"]),
    (["launch", TWO, "--no-record", "--save", "/proc/x.npz"], ["--save /proc/x.npz"]),
    (["world", TWO, "--save", "/proc/x.npz"], ["--save /proc/x.npz", "cannot write"]),
    (["record", "--run", "r", "--out", "/proc/x.mcap"], ["--out /proc/x.mcap", "cannot write"]),
])
def test_an_output_that_cannot_be_written_is_refused_before_the_run(args, needles, cli,
                                                                     no_process):
    check_one_line_error(cli(*args), *needles)


# Issue 23, point 1: an --out that is a file or cannot be made was a traceback (sweep) or a raw
# [Errno 17] after the whole log had been read (report).
SWEEP = ["sweep", TWO, "--vary", "latency.peer.delay=0:0.1:0.05", "--methods", "rvf", "--set",
         "scenario.duration=0.1"]


@pytest.mark.parametrize("where, needles", [
    ("file", ["--out", "is a file; give a directory"]),
    ("/proc/nope", ["--out /proc/nope", "cannot write"]),
    ("under-file", ["--out", "cannot write"]),
])
def test_sweep_out_that_is_no_directory_is_one_line(where, needles, tmp_path, cli, no_process):
    (tmp_path / "file").write_text("kept\n")
    out = {"file": tmp_path / "file", "under-file": tmp_path / "file" / "sub"}.get(where, where)
    line = check_one_line_error(cli(*SWEEP, "--out", out), *needles)
    assert str(out) in line
    assert (tmp_path / "file").read_text() == "kept\n"


@pytest.mark.parametrize("where", ["file", "/proc/nope"])
def test_report_out_that_is_no_directory_is_refused_before_the_log_is_read(
        where, tmp_path, cli, monkeypatch):
    from tools.log import reader

    (tmp_path / "file").write_text("kept\n")
    log = tmp_path / "run.mcap"
    r = cli("simulate", TWO, "--set", "scenario.duration=0.2", "--record", log)
    assert r.returncode == 0, r.stderr

    def refuse(*args, **kw):
        raise AssertionError("the log was read before --out was checked")

    monkeypatch.setattr(reader, "open_log", refuse)
    out = tmp_path / "file" if where == "file" else where
    check_one_line_error(cli("report", log, "--out", out), "--out", str(out))
    assert (tmp_path / "file").read_text() == "kept\n"


def test_save_into_a_directory_is_refused(tmp_path, cli):
    check_one_line_error(cli("simulate", TWO, "--save", tmp_path), "is a directory")


def test_a_start_that_would_overflow_is_refused_before_the_run(cli):
    """Valid types whose dynamics would leave the floats (a start at 1e308 m moving at 1e308
    m/s): refused in one line before the run, naming the key (a trajectory that is not
    finite all the same is still reported as an error: world/metrics.py)."""
    r = cli("simulate", TWO, "--set", "agents.1.position=[1e308,0]", "--set",
            "agents.1.velocity=[1e308,0]", "--set", "scenario.duration=1")
    check_one_line_error(r, "position", "1e+09")


WRONG = ["x", True, [], [1.0, 2.0], {"a": 1}, float("nan"), float("inf"), -1, 0, 10**30, 1e308,
         5, [[1, 2]], "auto"]


def _leaf_keys(data, path=()):
    """Every key path of a scenario's data; of arrays of tables, the first two entries."""
    if isinstance(data, dict):
        for k, v in data.items():
            yield path + (k,)
            yield from _leaf_keys(v, path + (k,))
    elif isinstance(data, list) and data and all(isinstance(e, dict) for e in data):
        for i, e in enumerate(data[:2]):
            yield from _leaf_keys(e, path + (i,))


# swarm_50 and swarm_100 have swarm_25's keys (tools/swarm.py writes all three), 9 s more
@pytest.mark.parametrize("config", sorted(p.name for p in TWO.parent.glob("*.toml")
                                          if p.stem not in ("swarm_50", "swarm_100")))
def test_every_key_of_the_shipped_scenarios_with_every_wrong_value(config):
    """Each key of configs/*.toml given each of WRONG's values: valid, or one ScenarioError
    line that names the file; never anything else."""
    import copy

    from world import scenario

    base = tomllib.loads((TWO.parent / config).read_text())
    outcomes = set()
    for path in _leaf_keys(base):
        for value in WRONG:
            data = copy.deepcopy(base)
            node = data
            for p in path[:-1]:
                node = node[p]
            node[path[-1]] = value
            try:
                scenario.from_dict(data, where=config)
                outcomes.add("valid")
            except scenario.ScenarioError as exc:
                assert "\n" not in str(exc) and str(exc).startswith(config), exc
                outcomes.add("refused")
    assert outcomes == {"valid", "refused"}


@pytest.mark.parametrize("args, needles", [
    (["--D", "1e308", "--d", "0.5", "--M1", "1e308", "--M2", "1e308"], ["the bounds overflow"]),
    (["--D", "1", "--d", "0.5", "--M1", "0.9", "--M2", "2", "--n", "1000000000"],
     ["--n 1000000000", "at most 10000"]),
])
def test_bound_that_overflows_or_never_ends(args, needles, cli):
    check_one_line_error(cli("bound", *args), *needles)
