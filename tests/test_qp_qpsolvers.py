"""qpsolvers backend (cold solve_qp): solutions against tests.qp_cases, solver check."""

from __future__ import annotations

import numpy as np
import pytest

from lau_platform.allocation.qp_backend import QpProblem
from lau_platform.allocation.qp_qpsolvers import QpsolversBackend
from lau_platform.errors import AllocationError
from tests.qp_cases import B4, CASES, R, W, case


@pytest.mark.parametrize("kind", CASES)
def test_cold_daqp_solves_each_case(kind: str) -> None:
    c = case(kind)
    backend = QpsolversBackend("daqp")
    backend.setup(QpProblem.build(B4, W, R))
    x, status, iters, active = backend.solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
    assert status == "optimal"
    assert x is not None
    np.testing.assert_allclose(x, c.x, atol=1e-9)
    assert active is None and iters == 0  # solve_qp reports neither


def test_solver_options_reach_the_solver() -> None:
    c = case("both")
    backend = QpsolversBackend("osqp", {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True})
    backend.setup(QpProblem.build(B4, W, R))
    x, status, _, _ = backend.solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
    assert status == "optimal"
    assert x is not None
    np.testing.assert_allclose(x, c.x, atol=1e-8)
    bad = QpsolversBackend("osqp", {"no_such_option": 1})
    bad.setup(QpProblem.build(B4, W, R))
    with pytest.raises(ValueError, match="no_such_option"):  # passed on to OSQP, refused
        bad.solve(c.g, c.lo, c.hi, c.tau, c.f_ref)


def test_unknown_solver_and_solve_before_setup_are_refused() -> None:
    with pytest.raises(AllocationError, match=r"expected an installed qpsolvers solver .*'nope'"):
        QpsolversBackend("nope")
    c = case("unconstrained")
    with pytest.raises(AllocationError, match="expected setup"):
        QpsolversBackend("daqp").solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
    assert QpsolversBackend.exact_active_set is False
