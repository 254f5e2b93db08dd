"""Every bad input of issue 2 gets one line naming file and key, and exit status 2.

Broken assumptions of the paper are warnings: the run goes on and they are kept."""

from __future__ import annotations

import json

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
                          ["agents[0].position", "two numbers"]),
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
