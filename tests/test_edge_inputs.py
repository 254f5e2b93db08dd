"""The smaller points of issue 24, item 9, each as it was found: a position of 1e200, a
recover over its own source, a --listen address that is not this machine's."""

from __future__ import annotations

import pytest

from .conftest import TWO, run_formation
from .test_bad_input import check_one_line_error


@pytest.mark.parametrize("command", ["simulate", "launch"])
def test_a_position_beyond_a_million_kilometres_is_one_line(command, tmp_path):
    """It gave "min distance inf m", a raw numpy RuntimeWarning and exit 0."""
    bad = tmp_path / "far.toml"
    text = TWO.read_text()
    assert "position = [3.0, 0.0]" in text
    bad.write_text(text.replace("position = [3.0, 0.0]", "position = [1e200, 0.0]", 1))
    extra = ["--no-record"] if command == "launch" else []
    line = check_one_line_error(run_formation(command, bad, *extra), str(bad),
                                "agents.1.position", "1e+09")
    assert "RuntimeWarning" not in line
    over = run_formation(command, TWO, "--set", "agents.1.velocity=[0.0, -1e12]", *extra)
    check_one_line_error(over, "velocity", "1e+09")


def test_recover_over_its_own_source_counts_its_states(tmp_path):
    """`recover X --out X --overwrite` said "(0 world states)": it counted after the file was
    replaced."""
    log = tmp_path / "sim.mcap"
    r = run_formation("simulate", TWO, "--set", "scenario.duration=0.5", "--record", log)
    assert r.returncode == 0, r.stderr
    r = run_formation("recover", log, "--out", log, "--overwrite")
    assert r.returncode == 0, r.stderr
    assert "(51 world states)" in r.stdout, r.stdout


def test_a_listen_address_that_is_not_this_machines_is_one_line_before_anything_starts():
    """It exited 1 with three lines after the world had started."""
    r = run_formation("launch", TWO, "--no-record", "--listen", "tcp/192.0.2.1:7447")
    check_one_line_error(r, "--listen tcp/192.0.2.1:7447", "cannot listen there")
    assert "world" not in r.stderr
