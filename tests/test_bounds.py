"""The epsilon bounds of Theorems 2 and 3 and the RVF bound of Remark 2."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent.bounds import rvf_norm_bound, theorem2, theorem3

PAPER = dict(D=1.0, d=0.5, M1=0.9, M2=2.0)


def test_theorem2_paper_numbers():
    # K = 4 (0.81)(1)/(0.75) + sqrt(2)(1)(2) = 4.32 + 2.8284 = 7.1484; K / 0.25 = 28.5937
    x = theorem2(**PAPER)
    assert abs(x - 28.59) < 0.005
    assert x == pytest.approx((4.32 + 2.0 * math.sqrt(2.0)) / 0.25, rel=1e-12)
    # the paper's eps = 29 is above it (Section 4.1)
    assert x < 29.0


def test_theorem3_paper_numbers():
    # 2 K / (0.25 (2 + 8 sqrt 2)) = 4.2954 (the paper prints 4.29); eps = 5 is above it
    x = theorem3(rho=9, **PAPER)
    assert abs(x - 4.295) < 0.0005
    assert x < 5.0


def test_hand_formula_of_k():
    # D = 2, d = 1, M1 = 0.5, alpha = 0.25 (M1bar = 0.75), M2 = 1.5:
    # K = 4 (0.5625)(4)/(4 - 1) + sqrt(2)(2)(1.5) = 3 + 3 sqrt 2
    k = 3.0 + 3.0 * math.sqrt(2.0)
    assert theorem2(D=2.0, d=1.0, M1=0.5, M2=1.5, alpha=0.25) == pytest.approx(k, rel=1e-12)
    # d = 0.5 divides by d^2 = 0.25
    k2 = 4 * 0.5625 * 4 / (4 - 0.25) + 3.0 * math.sqrt(2.0)
    assert theorem2(D=2.0, d=0.5, M1=0.5, M2=1.5, alpha=0.25) == pytest.approx(k2 / 0.25, rel=1e-12)
    # Theorem 3 with rho = 3: 2 K / (2 + 2 sqrt 2) = K / (1 + sqrt 2) = 3
    assert theorem3(D=2.0, d=1.0, M1=0.5, M2=1.5, rho=3, alpha=0.25) == pytest.approx(3.0,
                                                                                   rel=1e-12)


def test_alpha_enters_as_m1bar():
    # M1 = 0.6 with alpha = 0.3 is the same bound as M1 = 0.9 with alpha = 0
    a = theorem2(D=1.0, d=0.5, M1=0.6, M2=2.0, alpha=0.3)
    assert a == pytest.approx(theorem2(**PAPER), rel=1e-12)


params = dict(
    D=st.floats(min_value=0.2, max_value=10.0),
    d_frac=st.floats(min_value=0.05, max_value=0.95),
    M1=st.floats(min_value=0.01, max_value=5.0),
    M2=st.floats(min_value=0.01, max_value=10.0),
    alpha=st.floats(min_value=0.0, max_value=2.0),
)


@given(**params)
def test_theorem3_rho1_is_theorem2(D, d_frac, M1, M2, alpha):
    d = d_frac * D
    assert theorem3(D, d, M1, M2, rho=1, alpha=alpha) == pytest.approx(
        theorem2(D, d, M1, M2, alpha=alpha), rel=1e-14)


def test_theorem3_rho1_is_theorem2_paper():
    assert theorem3(rho=1, **PAPER) == pytest.approx(theorem2(**PAPER), rel=1e-15)
    assert abs(theorem3(rho=1, **PAPER) - 28.59) < 0.005


@given(**params, rho=st.integers(min_value=1, max_value=50))
def test_theorem3_decreasing_in_rho(D, d_frac, M1, M2, alpha, rho):
    d = d_frac * D
    assert theorem3(D, d, M1, M2, rho + 1, alpha) < theorem3(D, d, M1, M2, rho, alpha)


def test_theorem3_decreasing_paper():
    values = [theorem3(rho=r, **PAPER) for r in range(1, 11)]
    assert all(b < a for a, b in zip(values, values[1:], strict=False))
    # ratio to Theorem 2 is 2 / (2 + (rho - 1) sqrt 2)
    for r, v in zip(range(1, 11), values, strict=True):
        assert v / values[0] == pytest.approx(2.0 / (2.0 + (r - 1) * math.sqrt(2.0)), rel=1e-12)


@given(**params, extra=st.floats(min_value=0.01, max_value=2.0),
       rho=st.integers(min_value=1, max_value=20))
def test_alpha_increases_bound(D, d_frac, M1, M2, alpha, extra, rho):
    d = d_frac * D
    assert theorem2(D, d, M1, M2, alpha + extra) > theorem2(D, d, M1, M2, alpha)
    assert theorem3(D, d, M1, M2, rho, alpha + extra) > theorem3(D, d, M1, M2, rho, alpha)


def test_alpha_hand_value():
    # alpha = 0.1: M1bar = 1, K = 4 / 0.75 + 2 sqrt 2
    k = 4.0 / 0.75 + 2.0 * math.sqrt(2.0)
    assert theorem2(alpha=0.1, **PAPER) == pytest.approx(k / 0.25, rel=1e-12)
    assert theorem2(alpha=0.1, **PAPER) > theorem2(**PAPER)


def test_theorem3_rejects_rho_below_one():
    with pytest.raises(ValueError):
        theorem3(rho=0, **PAPER)


def test_rvf_norm_bound_remark2():
    assert rvf_norm_bound(D=1.0, epsilon=29.0, rho=1) == pytest.approx(29.0 * math.sqrt(2.0))
    assert rvf_norm_bound(D=2.0, epsilon=5.0, rho=3) == pytest.approx(30.0 * math.sqrt(2.0))
    assert rvf_norm_bound(D=1.0, epsilon=5.0, rho=0) == 0.0
