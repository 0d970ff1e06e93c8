"""QpProblem: H, g and the lifted rows against the stacked least-squares form (tests.qp_cases)."""

from __future__ import annotations

import numpy as np

from lau_platform.allocation.qp_backend import QpProblem
from tests.qp_cases import B4, F_REF, TAU, R, W, qp_of


def test_problem_matches_the_stacked_least_squares_form() -> None:
    p = QpProblem.build(B4, W, R)
    h, g = qp_of(B4, TAU, F_REF)
    assert p.n == 4
    np.testing.assert_allclose(p.h, h, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(p.gradient(TAU, F_REF), g, rtol=1e-13, atol=1e-12)
    np.testing.assert_array_equal(p.wb, np.diag(W) @ B4)
    assert p.r2 == R * R


def test_zero_axis_weight_drops_that_wrench_component() -> None:
    # a DoF that cannot be held gets w = 0: its moment must not enter H or g at all
    w = np.array([1.0, 0.0, 10.0])
    p = QpProblem.build(B4, w, R)
    tau_other_mx = TAU + np.array([0.0, 5.0, 0.0])
    np.testing.assert_array_equal(p.gradient(TAU, F_REF), p.gradient(tau_other_mx, F_REF))
    b_rows = B4[[0, 2]]
    expected = 2.0 * (b_rows.T @ np.diag(w[[0, 2]] ** 2) @ b_rows + R * R * np.eye(4))
    np.testing.assert_allclose(p.h, expected, rtol=1e-13, atol=1e-13)
