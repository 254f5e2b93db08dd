"""Exact zero-order-hold step of the double integrators (eqs. 1-2)."""

from __future__ import annotations

import numpy as np
import pytest

from world.dynamics import step


def test_one_step_hand_value():
    # z = (1, 2), v = (0.5, -1), u = (2, 4), dt = 0.1:
    # z + v dt + u dt^2 / 2 = (1 + 0.05 + 0.01, 2 - 0.1 + 0.02) = (1.06, 1.92)
    # v + u dt = (0.7, -0.6)
    z = np.array([[1.0, 2.0]])
    v = np.array([[0.5, -1.0]])
    u = np.array([[2.0, 4.0]])
    z1, v1 = step(z, v, u, 0.1)
    np.testing.assert_allclose(z1, [[1.06, 1.92]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(v1, [[0.7, -0.6]], rtol=0, atol=1e-15)


def test_step_does_not_mutate_inputs():
    z = np.array([[1.0, 2.0]])
    v = np.array([[0.5, -1.0]])
    u = np.array([[2.0, 4.0]])
    step(z, v, u, 0.1)
    assert z.tolist() == [[1.0, 2.0]]
    assert v.tolist() == [[0.5, -1.0]]


def test_zero_input_moves_at_constant_velocity():
    z = np.array([[0.0, 0.0], [1.0, -1.0]])
    v = np.array([[0.25, -0.5], [0.0, 2.0]])
    z1, v1 = step(z, v, np.zeros((2, 2)), 0.5)
    assert z1.tolist() == [[0.125, -0.25], [1.0, 0.0]]
    assert v1.tolist() == v.tolist()


@pytest.mark.parametrize(("dt", "steps"), [(0.01, 1000), (0.05, 200), (0.125, 80)])
def test_constant_input_matches_closed_form(dt, steps):
    # With u constant the exact solution is z0 + v0 t + u t^2 / 2, v0 + u t; a ZOH step is
    # exact, so many steps only accumulate rounding (an Euler step would be off by u dt t / 2).
    z0 = np.array([[1.3, -0.7], [-4.0, 2.5], [0.0, 0.0]])
    v0 = np.array([[0.4, 0.9], [-0.2, 0.0], [1.1, -1.3]])
    u = np.array([[-0.35, 0.6], [2.0, -2.0], [0.05, 0.3]])
    z, v = z0, v0
    for _ in range(steps):
        z, v = step(z, v, u, dt)
    t = steps * dt
    np.testing.assert_allclose(z, z0 + v0 * t + u * t * t / 2.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, v0 + u * t, rtol=0, atol=1e-12)


def test_piecewise_constant_input_is_exact():
    # u = a on [0, T1), b on [T1, T1 + T2): closed form of a double integrator
    z0 = np.array([[0.5, -0.5]])
    v0 = np.array([[1.0, 0.0]])
    a = np.array([[1.0, -0.5]])
    b = np.array([[-2.0, 1.0]])
    dt = 0.01
    z, v = z0, v0
    for _ in range(300):
        z, v = step(z, v, a, dt)
    for _ in range(200):
        z, v = step(z, v, b, dt)
    t1, t2 = 3.0, 2.0
    z1 = z0 + v0 * t1 + a * t1**2 / 2
    v1 = v0 + a * t1
    np.testing.assert_allclose(z, z1 + v1 * t2 + b * t2**2 / 2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, v1 + b * t2, rtol=0, atol=1e-12)
