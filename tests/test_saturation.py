"""Definition 3 (linear saturation) for the hard and the smooth saturation.

A linear saturation for (L, M), 0 < L <= M, is continuous, non-decreasing, x sigma(x) > 0 for
x != 0, sigma(x) = x for |x| <= L and |sigma(x)| <= M for every x.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from agent.saturation import HARD, KINDS, SMOOTH, hard, saturate, smooth

# ---------------------------------------------------------------------------------------------
# hand-computed values
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("x", "m", "expected"),
    [
        (0.0, 1.0, 0.0),
        (0.5, 1.0, 0.5),
        (1.0, 1.0, 1.0),
        (1.7, 1.0, 1.0),
        (-1.7, 1.0, -1.0),
        (-0.3, 0.9, -0.3),
        (2.5, 2.0, 2.0),
        (-1e12, 2.0, -2.0),
    ],
)
def test_hard_hand_values(x, m, expected):
    assert hard(x, m) == expected


def test_smooth_hand_values():
    # L = 0.8, M = 1: linear up to 0.8, then 0.8 + 0.2 tanh((|x| - 0.8) / 0.2).
    assert smooth(0.5, 0.8, 1.0) == 0.5
    assert smooth(-0.5, 0.8, 1.0) == -0.5
    assert smooth(0.8, 0.8, 1.0) == 0.8
    assert smooth(1.0, 0.8, 1.0) == pytest.approx(0.8 + 0.2 * math.tanh(1.0), rel=1e-14)
    assert smooth(-1.0, 0.8, 1.0) == pytest.approx(-(0.8 + 0.2 * math.tanh(1.0)), rel=1e-14)
    assert smooth(1.2, 0.8, 1.0) == pytest.approx(0.8 + 0.2 * math.tanh(2.0), rel=1e-14)
    # L = 0.5, M = 2: (3 - 0.5) / 1.5
    assert smooth(3.0, 0.5, 2.0) == pytest.approx(0.5 + 1.5 * math.tanh(2.5 / 1.5), rel=1e-14)
    # far out it approaches M but stays below it
    assert 0.999 < smooth(10.0, 0.8, 1.0) <= 1.0


def test_smooth_is_not_m_tanh():
    # M tanh(x / M) is not linear anywhere; the smooth saturation is exactly x below L.
    assert smooth(0.5, 0.8, 1.0) != pytest.approx(math.tanh(0.5), rel=1e-6)


def test_saturate_dispatch():
    # default is hard clipping at M
    assert saturate(1.5, 1.0) == 1.0
    assert saturate(0.9, 1.0) == 0.9
    assert saturate(1.5, 1.0, HARD, 0.8) == 1.0
    # smooth with L = linear_fraction * M
    assert saturate(1.0, 1.0, SMOOTH, 0.8) == pytest.approx(0.8 + 0.2 * math.tanh(1.0), rel=1e-14)
    assert saturate(0.75, 1.0, SMOOTH, 0.8) == 0.75
    assert saturate(3.0, 2.0, SMOOTH, 0.25) == pytest.approx(
        0.5 + 1.5 * math.tanh(2.5 / 1.5), rel=1e-14)
    # a linear fraction of 1 is L = M, the hard clip
    assert saturate(1.5, 1.0, SMOOTH, 1.0) == 1.0
    assert saturate(0.97, 1.0, SMOOTH, 1.0) == 0.97


# ---------------------------------------------------------------------------------------------
# Definition 3, property tests for both kinds
# ---------------------------------------------------------------------------------------------

xs = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
ms = st.floats(min_value=1e-3, max_value=1e3, allow_nan=False, allow_infinity=False)
fracs = st.floats(min_value=0.01, max_value=0.99, allow_nan=False, allow_infinity=False)
kinds = st.sampled_from(KINDS)


def _sigma(kind: str, m: float, frac: float):
    """sigma for (L, M) and its L: hard has L = M, smooth L = frac * M."""
    if kind == HARD:
        return (lambda x: saturate(x, m, HARD)), m
    return (lambda x: saturate(x, m, SMOOTH, frac)), frac * m


@given(kind=kinds, m=ms, frac=fracs, x=xs)
# M = 0.9, L = 0.4 M: L + (M - L) rounds to 0.9000000000000001 > M far out on the tanh branch.
@example(kind=SMOOTH, m=0.9, frac=0.4, x=1000.0)
def test_bounded_by_m(kind, m, frac, x):
    sigma, _ = _sigma(kind, m, frac)
    assert abs(sigma(x)) <= m


@pytest.mark.parametrize(("m", "frac"), [(0.9, 0.4), (1.2, 0.1), (1.8, 0.4)])
def test_smooth_bounded_by_m_at_known_rounding_cases(m, frac):
    # Deterministic form of the example above: |sigma(x)| <= M must hold exactly, also in
    # floating point. Far out tanh(.) is 1.0 and L + (M - L) rounds one ulp above M for
    # these (M, L / M), e.g. 0.36000000000000004 + 0.5399999999999999 = 0.9000000000000001.
    for x in (50.0, 1e3, 1e10, -1e3):
        assert abs(saturate(x, m, SMOOTH, frac)) <= m
    assert abs(smooth(1e3, 0.3, 0.9)) <= 0.9  # 0.3 + 0.6000000000000001 as well


@given(kind=kinds, m=ms, frac=fracs, data=st.data())
def test_identity_in_linear_region(kind, m, frac, data):
    sigma, lin = _sigma(kind, m, frac)
    x = data.draw(st.floats(min_value=-lin, max_value=lin, allow_nan=False))
    assert sigma(x) == x
    assert sigma(lin) == lin
    assert sigma(-lin) == -lin


@given(kind=kinds, m=ms, frac=fracs, x=xs.filter(lambda x: x != 0.0))
def test_same_sign(kind, m, frac, x):
    # x sigma(x) > 0 for x != 0. Stated through signs: the product x * sigma(x) of two tiny
    # floats underflows to 0.0 even when both are nonzero with the same sign.
    sigma, _ = _sigma(kind, m, frac)
    y = sigma(x)
    assert y != 0.0
    assert (y > 0.0) == (x > 0.0)
    if abs(x) > 1e-100:
        assert x * y > 0.0


@given(kind=kinds, m=ms, frac=fracs)
def test_zero_maps_to_zero(kind, m, frac):
    # continuity with x sigma(x) > 0 on both sides forces sigma(0) = 0
    sigma, _ = _sigma(kind, m, frac)
    assert sigma(0.0) == 0.0


@given(kind=kinds, m=ms, frac=fracs, a=xs, b=xs)
def test_non_decreasing(kind, m, frac, a, b):
    sigma, _ = _sigma(kind, m, frac)
    x1, x2 = min(a, b), max(a, b)
    assert sigma(x1) <= sigma(x2)


@given(kind=kinds, m=ms, frac=fracs, a=xs, b=xs)
def test_one_lipschitz_hence_continuous(kind, m, frac, a, b):
    # Both saturations have slope at most 1 everywhere, so they cannot jump anywhere.
    sigma, _ = _sigma(kind, m, frac)
    assert abs(sigma(a) - sigma(b)) <= abs(a - b) * (1.0 + 1e-12) + 1e-12 * m


@given(kind=kinds, m=ms, frac=fracs,
       h=st.floats(min_value=1e-9, max_value=1e-4, allow_nan=False))
def test_no_jump_near_l(kind, m, frac, h):
    sigma, lin = _sigma(kind, m, frac)
    step = h * m
    for sign in (1.0, -1.0):
        edge = sign * lin
        tol = step * (1.0 + 1e-9) + 4.0 * math.ulp(m)
        assert abs(sigma(edge + step) - edge) <= tol
        assert abs(sigma(edge - step) - edge) <= tol


def test_smooth_slope_one_at_l():
    # The smooth saturation is C1: slope 1 on both sides of L (no kink at L).
    lin, m = 0.8, 1.0
    h = 1e-7
    right = (smooth(lin + h, lin, m) - smooth(lin, lin, m)) / h
    left = (smooth(lin, lin, m) - smooth(lin - h, lin, m)) / h
    assert right == pytest.approx(1.0, abs=1e-5)
    assert left == pytest.approx(1.0, abs=1e-6)
    # and strictly below the identity beyond L
    assert smooth(0.9, lin, m) < 0.9


def test_hard_is_flat_beyond_m():
    # L = M: the hard saturation is constant M beyond M (slope 0, still continuous at M)
    assert hard(1.0 + 1e-12, 1.0) == 1.0
    assert hard(1.0 - 1e-12, 1.0) == 1.0 - 1e-12
