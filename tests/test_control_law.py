"""The control law: gamma_i (eq. 10), beta_i (RVF eqs. 12-13, RPA), u_i (eq. 8, Section 4)."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from agent.avoidance import delta, rpa, rvf
from agent.control import bound_norm, control
from agent.formation import Neighbour, gamma, position_error
from agent.params import ControlParams

HARD = ControlParams()  # paper's numbers: M1 = 0.9, M2 = 2, eta = 1, D = 1, a_max = 2


def _close(a, b, tol=1e-12):
    return abs(a[0] - b[0]) <= tol and abs(a[1] - b[1]) <= tol


# ---------------------------------------------------------------------------------------------
# gamma_i, eq. (10), by hand
# ---------------------------------------------------------------------------------------------

# Case A: z_i = (1, 0), v_i = (0.2, -0.1), two neighbours.
#   z_j + c_ji: (-2 + 4, 0.5 + 0) = (2, 0.5) and (0.5 + 0, 3 - 2) = (0.5, 1)
#   ztilde = 2 (1, 0) - (2.5, 1.5) = (-0.5, -1.5)
#   eta ztilde + v = (-0.3, -1.6)   -> sigma_1 (M1 = 0.9): (-0.3, -0.9)   [x linear, y clipped]
#   n v_i - sum v_j = (0.4 - (-0.3), -0.2 - 1.1) = (0.7, -1.3)
#   outer = (0.7 - 0.3, -1.3 - 0.9) = (0.4, -2.2) -> sigma_2 (M2 = 2): (0.4, -2) [x lin, y clip]
#   gamma = (-0.4, 2)
CASE_A = dict(
    z=(1.0, 0.0), v=(0.2, -0.1),
    nbrs=[Neighbour((-2.0, 0.5), (0.1, 0.3), (4.0, 0.0)),
          Neighbour((0.5, 3.0), (-0.4, 0.8), (0.0, -2.0))],
    eta=1.0, ztilde=(-0.5, -1.5), gamma=(-0.4, 2.0))

# Case B: z_i = (0, 0), v_i = (0.5, 0), three neighbours, eta = 0.5.
#   z_j + c_ji: (1, 1), (-1, -1), (2, -3); sum (2, -3); ztilde = (-2, 3)
#   eta ztilde + v = (-1 + 0.5, 1.5) = (-0.5, 1.5) -> sigma_1: (-0.5, 0.9) [x lin, y clipped]
#   n v_i - sum v_j = (1.5 - 0.9, 0 - (-0.1)) = (0.6, 0.1)
#   outer = (0.1, 1.0) -> sigma_2 linear; gamma = (-0.1, -1.0)
CASE_B = dict(
    z=(0.0, 0.0), v=(0.5, 0.0),
    nbrs=[Neighbour((2.0, 1.0), (0.0, 0.0), (-1.0, 0.0)),
          Neighbour((-1.0, 2.0), (0.3, -0.2), (0.0, -3.0)),
          Neighbour((0.5, -4.0), (0.6, 0.1), (1.5, 1.0))],
    eta=0.5, ztilde=(-2.0, 3.0), gamma=(-0.1, -1.0))

# Case C: z_i = (-1.2, 0), v_i = (1.5, 0), one neighbour at (-1, 0) moving at (-1, 0), c = (1, 0).
#   ztilde = (-1.2 - 0, 0) ; eta ztilde + v = (0.3, 0) -> sigma_1 linear
#   n v_i - v_j = (2.5, 0); outer = (2.8, 0) -> sigma_2 clipped at 2; gamma = (-2, 0)
CASE_C = dict(
    z=(-1.2, 0.0), v=(1.5, 0.0),
    nbrs=[Neighbour((-1.0, 0.0), (-1.0, 0.0), (1.0, 0.0))],
    eta=1.0, ztilde=(-1.2, 0.0), gamma=(-2.0, 0.0))


@pytest.mark.parametrize("case", [CASE_A, CASE_B, CASE_C], ids=["A", "B", "C"])
def test_gamma_hand_values(case):
    p = ControlParams(eta=case["eta"])
    assert _close(position_error(case["z"], case["nbrs"]), case["ztilde"])
    assert _close(gamma(case["z"], case["v"], case["nbrs"], p), case["gamma"])


def test_gamma_smooth_hand_value():
    # Case A with the smooth saturation, L = 0.8 M: sigma_1 linear up to 0.72, sigma_2 up to 1.6
    p = ControlParams(saturation="smooth", saturation_linear_fraction=0.8)
    c = CASE_A
    # x: inner -0.3 and outer 0.4 are in the linear regions, gamma_x = -0.4
    inner_y = -(0.72 + 0.18 * math.tanh((1.6 - 0.72) / 0.18))
    outer_y = -1.3 + inner_y
    gamma_y = 1.6 + 0.4 * math.tanh((-outer_y - 1.6) / 0.4)
    g = gamma(c["z"], c["v"], c["nbrs"], p)
    assert g[0] == pytest.approx(-0.4, abs=1e-12)
    assert g[1] == pytest.approx(gamma_y, abs=1e-12)
    assert g[1] < 2.0  # the smooth one stays strictly below M2 here, unlike the hard clip


def test_gamma_without_neighbours_damps_velocity():
    # n_i = 0: the Laplacian row and ztilde_i vanish, gamma_i = -sigma_2(sigma_1(v_i))
    g = gamma((3.0, -7.0), (1.5, -0.3), [], HARD)
    assert _close(g, (-0.9, 0.3))


def test_gamma_zero_at_formation_and_rest():
    nbrs = [Neighbour((-2.0, 1.0), (0.0, 0.0), (4.0, 0.0))]
    assert _close(gamma((2.0, 1.0), (0.0, 0.0), nbrs, HARD), (0.0, 0.0))
    # a common velocity is not damped by the Laplacian term but by sigma_1's v_i
    nbrs_moving = [Neighbour((-2.0, 1.0), (0.5, 0.0), (4.0, 0.0))]
    assert _close(gamma((2.0, 1.0), (0.5, 0.0), nbrs_moving, HARD), (-0.5, 0.0))


# ---------------------------------------------------------------------------------------------
# RVF, eqs. (12)-(13)
# ---------------------------------------------------------------------------------------------


def test_rvf_hand_value_one_peer():
    # p = 0.3, q = 0.4: beta = -2 [p - q, p + q] = -2 [-0.1, 0.7] = [0.2, -1.4]
    beta, active = rvf((0.0, 0.0), [(0.3, 0.4)], D=1.0, epsilon=2.0)
    assert _close(beta, (0.2, -1.4))
    assert active == (True,)


def test_rvf_hand_value_translated():
    # the same relative position from a different origin gives the same beta
    beta, _ = rvf((5.0, -2.0), [(5.3, -1.6)], D=1.0, epsilon=2.0)
    assert _close(beta, (0.2, -1.4), tol=1e-12)


def test_rvf_sums_only_peers_within_d():
    # (0.3, 0.4) in: [0.2, -1.4]; (2, 0) out; (-0.5, 0.5) in: -2 [-1, 0] = [2, 0]
    beta, active = rvf((0.0, 0.0), [(0.3, 0.4), (2.0, 0.0), (-0.5, 0.5)], D=1.0, epsilon=2.0)
    assert active == (True, False, True)
    assert _close(beta, (2.2, -1.4))


def test_rvf_rotation_sense_hand():
    # Peer due east at distance 0.5: agent i sits west of z_j. beta = -eps [0.5, 0.5]:
    # pushed west (away) and south, i.e. counter-clockwise around z_j (from 180 deg to > 180).
    beta, _ = rvf((0.0, 0.0), [(0.5, 0.0)], D=1.0, epsilon=1.0)
    assert _close(beta, (-0.5, -0.5))
    # peer due north: agent south of z_j, CCW tangent there points east
    beta, _ = rvf((0.0, 0.0), [(0.0, 0.5)], D=1.0, epsilon=1.0)
    assert _close(beta, (0.5, -0.5))


coords = st.floats(min_value=-0.7, max_value=0.7, allow_nan=False)


@given(wx=coords, wy=coords, eps=st.floats(min_value=0.1, max_value=50.0))
def test_rvf_is_ccw_unstable_focus_around_peer(wx, wy, eps):
    # w = z_i - z_j. beta_i = eps [[1, -1], [1, 1]] w = eps sqrt(2) R(+45 deg) w:
    # outward (w . beta > 0) and counter-clockwise (w x beta > 0) by exactly 45 degrees.
    r2 = wx * wx + wy * wy
    if r2 < 1e-6:
        return
    zj = (0.2, -0.1)
    zi = (zj[0] + wx, zj[1] + wy)
    (bx, by), active = rvf(zi, [zj], D=1.0, epsilon=eps)
    assert active == (True,)
    wx, wy = zi[0] - zj[0], zi[1] - zj[1]
    dot = wx * bx + wy * by
    cross = wx * by - wy * bx
    assert dot > 0.0
    assert cross > 0.0
    assert dot == pytest.approx(eps * r2, rel=1e-9)
    assert cross == pytest.approx(eps * r2, rel=1e-9)


def test_rvf_trajectory_spirals_out_counter_clockwise():
    # Following the field alone around a fixed z_j, the polar angle and radius both grow.
    zj = (1.0, 1.0)
    zi = (1.3, 1.0)
    angles = []
    radii = []
    for _ in range(50):
        (bx, by), _ = rvf(zi, [zj], D=1.0, epsilon=1.0)
        zi = (zi[0] + 0.01 * bx, zi[1] + 0.01 * by)
        angles.append(math.atan2(zi[1] - zj[1], zi[0] - zj[0]))
        radii.append(math.hypot(zi[0] - zj[0], zi[1] - zj[1]))
    assert all(b > a for a, b in zip(angles, angles[1:], strict=False))
    assert all(b > a for a, b in zip(radii, radii[1:], strict=False))


def test_rvf_pair_relative_acceleration_matches_theorem2():
    # Proof of Theorem 2: beta_b - beta_a = 2 eps [p_ab - q_ab, p_ab + q_ab], p_ab = x_b - x_a
    za, zb = (0.1, 0.2), (0.5, -0.3)
    eps = 3.0
    ba, _ = rvf(za, [zb], D=1.0, epsilon=eps)
    bb, _ = rvf(zb, [za], D=1.0, epsilon=eps)
    p, q = zb[0] - za[0], zb[1] - za[1]
    assert _close((bb[0] - ba[0], bb[1] - ba[1]), (2 * eps * (p - q), 2 * eps * (p + q)))


def test_delta_switches_exactly_at_d():
    D = 1.0
    above = math.nextafter(D, 2.0)
    assert delta(D, D) is True
    assert delta(0.999, D) is True
    assert delta(0.0, D) is True
    assert delta(above, D) is False
    assert delta(1.5, D) is False


def test_rvf_on_at_d_off_just_above():
    eps = 2.0
    beta, active = rvf((0.0, 0.0), [(1.0, 0.0)], D=1.0, epsilon=eps)
    assert active == (True,)
    assert _close(beta, (-2.0, -2.0))
    # hypot(0.6, 0.8) == 1.0 exactly: still on
    beta, active = rvf((0.0, 0.0), [(0.6, 0.8)], D=1.0, epsilon=eps)
    assert active == (True,)
    assert _close(beta, (0.4, -2.8))
    beta, active = rvf((0.0, 0.0), [(math.nextafter(1.0, 2.0), 0.0)], D=1.0, epsilon=eps)
    assert active == (False,)
    assert beta == (0.0, 0.0)


# ---------------------------------------------------------------------------------------------
# RPA: Khatib's FIRAS term with radius D
# ---------------------------------------------------------------------------------------------


def test_rpa_hand_values():
    zi = (1.0, 1.0)
    # d = 0.5, D = 1: (1/0.5 - 1) / 0.25 = 4, along (z_i - z_j)/d = (-1, 0)
    beta, active = rpa(zi, [(1.5, 1.0)], D=1.0, gain=1.0)
    assert active == (True,)
    assert _close(beta, (-4.0, 0.0))
    # d = 0.25: (4 - 1) / 0.0625 = 48 along (0, 1)
    beta, _ = rpa(zi, [(1.0, 0.75)], D=1.0, gain=1.0)
    assert _close(beta, (0.0, 48.0), tol=1e-9)
    # both at once, with gain 2.5
    beta, active = rpa(zi, [(1.5, 1.0), (1.0, 0.75)], D=1.0, gain=2.5)
    assert active == (True, True)
    assert _close(beta, (-10.0, 120.0), tol=1e-9)
    # D = 2, d = 0.5: (2 - 0.5) / 0.25 = 6
    beta, _ = rpa(zi, [(1.5, 1.0)], D=2.0, gain=1.0)
    assert _close(beta, (-6.0, 0.0))
    # diagonal, d = 0.5: 4 along (-0.6, -0.8)
    beta, _ = rpa((0.0, 0.0), [(0.3, 0.4)], D=1.0, gain=1.0)
    assert _close(beta, (-2.4, -3.2))


def test_rpa_zero_beyond_d_and_continuous_at_d():
    beta, active = rpa((0.0, 0.0), [(1.2, 0.0)], D=1.0, gain=1.0)
    assert active == (False,)
    assert beta == (0.0, 0.0)
    beta, active = rpa((0.0, 0.0), [(1.0, 0.0)], D=1.0, gain=1.0)
    assert active == (True,)
    assert _close(beta, (0.0, 0.0))
    beta, _ = rpa((0.0, 0.0), [(0.999, 0.0)], D=1.0, gain=1.0)
    assert -0.002 < beta[0] < 0.0


def test_rpa_coincident_contributes_nothing():
    beta, active = rpa((0.0, 0.0), [(0.0, 0.0), (0.5, 0.0)], D=1.0, gain=1.0)
    assert active == (True, True)
    assert _close(beta, (-4.0, 0.0))


@given(wx=coords, wy=coords, gain=st.floats(min_value=0.1, max_value=10.0))
def test_rpa_points_away_from_peer(wx, wy, gain):
    r = math.hypot(wx, wy)
    if r < 1e-3 or r > 0.99:
        return
    zj = (-0.4, 0.3)
    zi = (zj[0] + wx, zj[1] + wy)
    (bx, by), _ = rpa(zi, [zj], D=1.0, gain=gain)
    wx, wy = zi[0] - zj[0], zi[1] - zj[1]
    r = math.hypot(wx, wy)
    assert wx * bx + wy * by > 0.0
    assert abs(wx * by - wy * bx) <= 1e-9 * math.hypot(bx, by) * r
    # magnitude k (1/d - 1/D) / d^2
    assert math.hypot(bx, by) == pytest.approx(gain * (1 / r - 1) / r**2, rel=1e-9)


# ---------------------------------------------------------------------------------------------
# control(): method selection, u = gamma + beta, the a_max norm bound
# ---------------------------------------------------------------------------------------------

# agent at the origin at rest, neighbour at (-4, 0) with c = (4.1, 0): ztilde = (-0.1, 0),
# gamma = (0.1, 0). One peer at (0.9, 0).
Z0, V0 = (0.0, 0.0), (0.0, 0.0)
NBRS0 = [Neighbour((-4.0, 0.0), (0.0, 0.0), (4.1, 0.0))]


def test_method_none_gives_zero_beta():
    p = ControlParams(method="none")
    cmd = control(Z0, V0, NBRS0, [(0.9, 0.0), (0.1, 0.1), (5.0, 5.0)], p)
    assert cmd.beta == (0.0, 0.0)
    assert cmd.active == (False, False, False)
    assert _close(cmd.u, (0.1, 0.0))
    assert cmd.u == cmd.gamma


def test_method_rpa_selected():
    p = ControlParams(method="rpa", rpa_gain=1.0, a_max_enabled=False)
    cmd = control(Z0, V0, NBRS0, [(0.5, 0.0)], p)
    assert _close(cmd.beta, (-4.0, 0.0))
    assert _close(cmd.u, (-3.9, 0.0))


def test_below_amax_u_is_gamma_plus_beta():
    # beta = -0.5 [0.9, 0.9] = (-0.45, -0.45); u = (-0.35, -0.45), ||u|| ~ 0.57 < 2
    p = ControlParams(epsilon=0.5)
    cmd = control(Z0, V0, NBRS0, [(0.9, 0.0)], p)
    assert _close(cmd.gamma, (0.1, 0.0))
    assert _close(cmd.beta, (-0.45, -0.45))
    assert _close(cmd.ztilde, (-0.1, 0.0))
    assert cmd.u == (cmd.gamma[0] + cmd.beta[0], cmd.gamma[1] + cmd.beta[1])
    assert cmd.amax_active is False
    assert cmd.active == (True,)


def test_above_amax_u_scaled_to_amax():
    # eps = 29, peer at (0.6, 0): beta = (-17.4, -17.4); gamma + beta = (-17.3, -17.4)
    p = ControlParams(epsilon=29.0)
    cmd = control(Z0, V0, NBRS0, [(0.6, 0.0)], p)
    raw = (0.1 - 17.4, -17.4)
    n = math.hypot(*raw)
    assert cmd.amax_active is True
    assert math.hypot(*cmd.u) <= 2.0
    assert _close(cmd.u, (2.0 * raw[0] / n, 2.0 * raw[1] / n))
    # the paper's u_i in [-2, 2] by component follows
    assert all(-2.0 <= c <= 2.0 for c in cmd.u)


def test_amax_disabled_leaves_u_unbounded():
    p = ControlParams(epsilon=29.0, a_max_enabled=False)
    cmd = control(Z0, V0, NBRS0, [(0.6, 0.0)], p)
    assert cmd.amax_active is False
    assert _close(cmd.u, (0.1 - 17.4, -17.4))
    assert math.hypot(*cmd.u) > 20.0


def test_bound_norm_hand_values():
    u, on = bound_norm((3.0, 4.0), 2.0)
    assert on is True
    assert _close(u, (1.2, 1.6))
    u, on = bound_norm((1.2, -1.6), 2.0)  # exactly at a_max: unchanged
    assert on is False
    assert u == (1.2, -1.6)
    u, on = bound_norm((0.3, 0.4), 2.0)
    assert on is False
    assert u == (0.3, 0.4)


big = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
amaxes = st.floats(min_value=0.01, max_value=100.0)


@given(ux=big, uy=big, a_max=amaxes)
def test_bound_norm_exact_and_direction_preserving(ux, uy, a_max):
    out, on = bound_norm((ux, uy), a_max)
    # the norm as the law computes it, sqrt(x x + y y) (the batched engine's formula too)
    n = math.sqrt(ux * ux + uy * uy)
    assert math.sqrt(out[0] * out[0] + out[1] * out[1]) <= a_max  # exactly, not approximately
    if n > a_max:
        assert on is True
        assert out[0] == pytest.approx(a_max * ux / n, rel=1e-12, abs=1e-12 * a_max)
        assert out[1] == pytest.approx(a_max * uy / n, rel=1e-12, abs=1e-12 * a_max)
        assert math.hypot(*out) >= a_max * (1.0 - 1e-12)
        # same direction: parallel and same sense
        assert ux * out[0] + uy * out[1] > 0.0
        assert abs(ux * out[1] - uy * out[0]) <= 1e-12 * n * a_max
    else:
        assert on is False
        assert out == (ux, uy)


# ---------------------------------------------------------------------------------------------
# property tests of the bounds on gamma (Remark 1) and beta (Remark 2)
# ---------------------------------------------------------------------------------------------

pos = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False)
vel = st.floats(min_value=-20.0, max_value=20.0, allow_nan=False)
vec_p = st.tuples(pos, pos)
vec_v = st.tuples(vel, vel)
neighbours = st.lists(st.builds(Neighbour, vec_p, vec_v, vec_p), max_size=5)


@given(
    kind=st.sampled_from(["hard", "smooth"]),
    M2=st.floats(min_value=0.1, max_value=10.0),
    ratio=st.floats(min_value=0.05, max_value=0.49),
    frac=st.floats(min_value=0.05, max_value=0.95),
    eta=st.floats(min_value=0.1, max_value=5.0),
    z=vec_p, v=vec_v, nbrs=neighbours,
)
# smooth, M2 = 0.9, L = 0.4 M2: the outer saturation returns 0.9000000000000001 (see
# tests/test_saturation.py), so |gamma_x| exceeds M2 by one ulp.
@example(kind="smooth", M2=0.9, ratio=0.4, frac=0.4, eta=1.0, z=(1e3, 0.0), v=(50.0, 0.0),
         nbrs=[Neighbour((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))])
def test_gamma_bounded_by_m2_by_component(kind, M2, ratio, frac, eta, z, v, nbrs):
    p = ControlParams(M1=ratio * M2, M2=M2, eta=eta, saturation=kind,
                      saturation_linear_fraction=frac)
    g = gamma(z, v, nbrs, p)
    assert abs(g[0]) <= M2
    assert abs(g[1]) <= M2


near = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)


@given(
    z=st.tuples(near, near),
    others=st.lists(st.tuples(near, near), max_size=9),
    D=st.floats(min_value=0.1, max_value=3.0),
    eps=st.floats(min_value=0.1, max_value=50.0),
)
def test_rvf_norm_bounded_by_remark2(z, others, D, eps):
    (bx, by), active = rvf(z, others, D, eps)
    expected = tuple(math.hypot(o[0] - z[0], o[1] - z[1]) <= D for o in others)
    assert active == expected
    rho = sum(active)
    if rho == 0:
        assert (bx, by) == (0.0, 0.0)
    assert math.hypot(bx, by) <= math.sqrt(2.0) * D * eps * rho * (1.0 + 1e-12)


def test_remark2_bound_is_attained_at_d():
    # one peer exactly at distance D: ||beta|| = eps sqrt(2 (p^2 + q^2)) = sqrt(2) D eps
    (bx, by), _ = rvf((0.0, 0.0), [(0.6, 0.8)], D=1.0, epsilon=3.0)
    assert math.hypot(bx, by) == pytest.approx(math.sqrt(2.0) * 3.0, rel=1e-12)
