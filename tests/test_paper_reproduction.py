"""Section 4 of the paper, reproduced on the reference simulator (issue 2's "Done when")."""

from __future__ import annotations

import numpy as np
import pytest

from world import metrics, scenario, simulator
from world.scenario import target_shape

from .conftest import TEN, TWO

pytestmark = pytest.mark.slow  # full paper scenarios, seconds each


def run(path, method):
    sc = scenario.load(path, method=method)
    traj = simulator.simulate(sc)
    return sc, traj, metrics.summarize(traj, sc)


@pytest.fixture(scope="module")
def two_rvf():
    return run(TWO, "rvf")


def test_two_agents_rvf_swap_without_collision(two_rvf):
    sc, traj, s = two_rvf
    assert s["min_distance"] > sc.control.d
    assert s["min_distance"] == pytest.approx(0.86, abs=0.02)  # the brief's 0.856
    assert s["collisions"] == []
    # The agents swap sides: agent 1 starts at x = 3 and ends at x = -2, agent 2 the reverse.
    assert traj.z[0, 0, 0] == 3.0 and traj.z[0, 1, 0] == -3.0
    np.testing.assert_allclose(traj.z[-1], [[-2.0, 0.0], [2.0, 0.0]], atol=1e-2)
    # The formation error falls below 1e-2 m and stays there.
    err = metrics.formation_error(traj, sc)
    assert s["converged"] and s["convergence_time"] is not None
    k = int(round(s["convergence_time"] / sc.dt))
    assert np.all(err[k:] < 1e-2) and err[k - 1] >= 1e-2
    # Every |u_i| within a_max (Section 4's norm bound), exactly, in the law's own norm
    # sqrt(x x + y y) (np.hypot may round a last bit higher: 2.0000000000000004).
    assert metrics.norms(traj.u).max() <= sc.control.a_max
    assert s["amax_active_time"] > 0  # the bound did act during the encounter


def test_two_agents_rpa_stops_short_of_swapping():
    sc, traj, s = run(TWO, "rpa")
    assert not s["converged"]
    assert s["final_formation_error"] > 1.0
    # the undesired equilibrium: still on their own sides, facing each other near +-0.35
    assert traj.z[-1, 0, 0] > 0 > traj.z[-1, 1, 0]
    np.testing.assert_allclose(np.abs(traj.z[-1, :, 0]), 0.35, atol=0.05)
    np.testing.assert_allclose(traj.v[-1], 0.0, atol=1e-3)


@pytest.mark.parametrize("method", ["rvf", "rpa"])
def test_ten_agents_reach_the_rectangle(method):
    sc, traj, s = run(TEN, method)
    assert s["min_distance"] > 0.5
    assert s["collisions"] == []
    assert s["converged"]
    # The c_ji describe the perimeter of an 8 m x 6 m rectangle; compare relative shapes.
    target, residual = target_shape(sc)
    assert residual < 1e-12
    assert np.ptp(target[:, 0]) == pytest.approx(8.0) and np.ptp(target[:, 1]) == pytest.approx(6.0)
    final = traj.z[-1] - traj.z[-1].mean(axis=0)
    np.testing.assert_allclose(final, target, atol=1e-2)
    assert np.ptp(traj.z[-1, :, 0]) == pytest.approx(8.0, abs=1e-2)
    assert np.ptp(traj.z[-1, :, 1]) == pytest.approx(6.0, abs=1e-2)


def test_same_scenario_twice_is_bit_identical():
    sc = scenario.load(TEN, ["scenario.duration=10"])
    a, b = simulator.simulate(sc), simulator.simulate(sc)
    assert a.same_as(b)
    assert np.array_equal(a.active, b.active) and np.array_equal(a.beta, b.beta)
    # and a different scenario does differ, so the comparison can fail
    c = simulator.simulate(scenario.load(TEN, ["scenario.duration=10", "controller.epsilon=6"]))
    assert not a.same_as(c)
