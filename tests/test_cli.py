"""The ``formation`` command's outputs: bound, and simulate's summary."""

from __future__ import annotations

import json
import re

from .conftest import TWO

SIMULATE_KEYS = {"min_distance", "min_distance_time", "min_distance_pair", "collisions",
                 "converged", "convergence_time", "final_formation_error", "max_abs_u",
                 "max_norm_u", "max_speed", "rvf_switches", "steps", "agents"}


def test_bound_with_the_papers_numbers(formation):
    r = formation("bound", "--D", "1", "--d", "0.5", "--M1", "0.9", "--M2", "2")
    assert r.returncode == 0, r.stderr
    rows = dict(re.findall(r"rho =\s+(\d+):\s+epsilon > ([\d.]+)", r.stdout))
    assert sorted(map(int, rows)) == list(range(1, 10))  # rho = 1 .. n-1 with n = 10
    assert round(float(rows["1"]), 2) == 28.59
    assert round(float(rows["9"]), 3) == 4.295
    assert "Theorem 2 (two agents):  epsilon > 28.59" in r.stdout


def test_bound_single_rho_alpha_and_json(formation):
    r = formation("bound", "--D", "1", "--d", "0.5", "--M1", "0.9", "--M2", "2", "--rho", "9",
                  "--json")
    out = json.loads(r.stdout)
    assert list(out["theorem3"]) == ["9"]
    assert round(out["theorem3"]["9"], 3) == 4.295
    r2 = formation("bound", "--D", "1", "--d", "0.5", "--M1", "0.9", "--M2", "2", "--alpha",
                   "0.5", "--json")
    # M1bar = 1.4: K = 4 * 1.96 / 0.75 + 2 sqrt 2; bound = K / 0.25
    assert json.loads(r2.stdout)["theorem2"] == (4 * 1.4**2 / 0.75 + 2 * 2**0.5) / 0.25


def test_simulate_json_has_every_key(formation):
    r = formation("simulate", TWO, "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert SIMULATE_KEYS <= s.keys()
    assert s["agents"] == 2 and s["steps"] == 3000
    assert s["min_distance_pair"] == [1, 2]
    assert s["converged"] is True and 10 < s["convergence_time"] < 25


def test_simulate_readable_summary(formation):
    r = formation("simulate", TWO)
    assert r.returncode == 0, r.stderr
    assert "min distance      0.85" in r.stdout
    assert "converged" in r.stdout and "collisions        none" in r.stdout
    r = formation("simulate", TWO, "--method", "rpa")
    assert "not converged" in r.stdout


def test_simulate_plots_flag_writes_figures(formation, tmp_path):
    out = tmp_path / "figs"
    r = formation("simulate", TWO, "--set", "scenario.duration=12", "--plots", out, "--json")
    assert r.returncode == 0, r.stderr
    written = json.loads(r.stdout)["plots"]
    assert len(written) >= 6
    for p in written:
        with open(p, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"
