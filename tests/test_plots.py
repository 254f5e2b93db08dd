"""tools.plots.paper writes the Section 4 figures as real, non-blank PNGs for any number of
agents."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest

from tools.plots.paper import DPI, FIGSIZE, write_figures
from world import scenario as scenario_mod
from world.simulator import simulate

pytestmark = pytest.mark.slow  # full paper scenarios, seconds each

ROOT = Path(__file__).resolve().parents[1]
EXPECTED = ["trajectories.png", "relative_plane.png", "s_sdot.png", "position_errors.png",
            "control_inputs.png", "distances.png"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _check_pngs(written: list[Path], out_dir: Path) -> None:
    assert [p.name for p in written] == EXPECTED
    assert all(p.parent == out_dir for p in written)
    height, width = round(FIGSIZE[1] * DPI), round(FIGSIZE[0] * DPI)
    contents = set()
    for name in EXPECTED:
        path = out_dir / name
        assert path.is_file(), name
        data = path.read_bytes()
        assert data.startswith(PNG_SIGNATURE), name
        contents.add(data)
        img = mpimg.imread(path)
        assert img.shape[:2] == (height, width), (name, img.shape)
        rgba = np.round(img.reshape(-1, img.shape[-1]) * 255).astype(np.uint32)
        packed = sum(rgba[:, c] << (8 * c) for c in range(rgba.shape[1]))
        colours = np.unique(packed).size
        assert colours > 10, (name, colours)  # lines, text, markers: not a blank canvas
    assert len(contents) == len(EXPECTED)  # six different pictures
    assert plt.get_fignums() == []  # every figure closed


def _run(config: str, duration: float, out_dir: Path) -> list[Path]:
    sc = scenario_mod.load(ROOT / "configs" / config, overrides=[f"scenario.duration={duration}"])
    traj = simulate(sc)
    assert traj.steps == round(duration / sc.dt)
    return write_figures(traj, sc, out_dir)


def test_two_agents(tmp_path):
    out = tmp_path / "nested" / "figs"  # created by write_figures
    _check_pngs(_run("paper_two_agents.toml", 12, out), out)


def test_ten_agents(tmp_path):
    _check_pngs(_run("paper_ten_agents.toml", 5, tmp_path), tmp_path)


CONTROLLER = {"D": 1.0, "d": 0.5, "M1": 0.9, "M2": 2.0, "epsilon": 29.0}


def _scenario(name: str, agents: list, edges: list) -> scenario_mod.Scenario:
    return scenario_mod.from_dict({"scenario": {"name": name, "duration": 2.0},
                                   "controller": CONTROLLER, "agents": agents, "edges": edges})


def _ring(n: int) -> scenario_mod.Scenario:
    """n agents on a circle, each listening to the next one, all heading for the centre."""
    angles = 2 * np.pi * np.arange(n) / n
    pos = np.c_[6 * np.cos(angles), 6 * np.sin(angles)]
    goal = np.c_[3 * np.cos(angles + np.pi), 3 * np.sin(angles + np.pi)]
    agents = [{"id": k + 1, "position": [float(x), float(y)]} for k, (x, y) in enumerate(pos)]
    edges = [{"from": (k + 1) % n + 1, "to": k + 1,
              "c": [float(v) for v in goal[k] - goal[(k + 1) % n]]} for k in range(n)]
    return _scenario(f"ring{n}", agents, edges)


@pytest.mark.parametrize("n", [1, 14])
def test_one_agent_and_many_agents(tmp_path, n):
    """One agent (no pair: placeholder panels) and 14 agents (91 pairs, no agent legends)."""
    sc = _ring(n) if n > 1 else _scenario(
        "alone", [{"id": 1, "position": [0.0, 0.0], "velocity": [0.5, 0.0]}], [])
    _check_pngs(write_figures(simulate(sc), sc, tmp_path), tmp_path)


def test_distances_of_ten_agents_name_the_closest_pairs_and_d_and_D_apart():
    """45 pairs looked alike (issue 23): the five that came closest in colour, named with
    their minimum and closest first, the others grey; d and D black, named on the plot and
    not in the legend, so that neither reads as a pair."""
    from tools.plots import paper
    from world import metrics

    sc = scenario_mod.load(ROOT / "configs" / "paper_ten_agents.toml",
                           ["scenario.duration=5"])
    traj = simulate(sc)
    fig = paper._distances(traj, sc)
    try:
        ax = fig.axes[0]
        _, labels = ax.get_legend_handles_labels()
        lows = metrics.pairwise_distances(traj.z).min(axis=0)
        prs = metrics.pairs(sc.n)
        want = [f"{sc.ids[prs[q][0]]}-{sc.ids[prs[q][1]]} (min {lows[q]:.3f} m)"
                for q in np.argsort(lows, kind="stable")[:5]]
        assert labels == ["the other 40 pairs", *want]
        assert {t.get_text() for t in ax.texts} == {"D = 1 m", "d = 0.5 m"}
        bounds = [ln for ln in ax.lines if ln.get_linestyle() == "-."]
        assert len(bounds) == 2 and all(ln.get_color() == "black" for ln in bounds)
    finally:
        plt.close(fig)
