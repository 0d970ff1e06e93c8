"""OSQP backend on the lifted form: solutions and active bounds against tests.qp_cases."""

from __future__ import annotations

import numpy as np
import pytest

from lau_platform.allocation.qp_backend import QpProblem
from lau_platform.allocation.qp_osqp import OsqpBackend
from lau_platform.errors import AllocationError
from tests.qp_cases import B4, CASES, R, W, case

#: OSQP_EPS = 1e-9 on data of size ~10 N leaves ~1e-7 N; the allocator's refinement adds the
#: rest, not tested here.
ATOL_N = 1e-6


@pytest.mark.parametrize("kind", CASES)
def test_lifted_form_has_the_optimum_of_the_qp(kind: str) -> None:
    c = case(kind)
    backend = OsqpBackend()
    backend.setup(QpProblem.build(B4, W, R))
    x, status, iters, active = backend.solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
    assert status == "optimal"
    assert x is not None and x.shape == (4,)  # the slacks s are not returned
    np.testing.assert_allclose(x, c.x, atol=ATOL_N)
    assert active is not None
    np.testing.assert_array_equal(active, c.active)
    assert iters > 0


def test_persistent_solver_follows_each_ticks_data_and_a_new_setup() -> None:
    backend = OsqpBackend()
    backend.setup(QpProblem.build(B4, W, R))
    for kind in ("both", "unconstrained", "upper"):
        c = case(kind)
        x, status, _, _ = backend.solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
        assert status == "optimal"
        assert x is not None
        np.testing.assert_allclose(x, c.x, atol=ATOL_N)
    b3 = B4[:, :3]
    backend.setup(QpProblem.build(b3, W, R))
    c = case("upper", b3)
    x, status, _, _ = backend.solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
    assert status == "optimal"
    assert x is not None
    np.testing.assert_allclose(x, c.x, atol=ATOL_N)


def test_solve_before_setup_is_refused_and_no_exact_active_set_is_claimed() -> None:
    c = case("unconstrained")
    with pytest.raises(AllocationError, match="expected setup"):
        OsqpBackend().solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
    assert OsqpBackend.exact_active_set is False
