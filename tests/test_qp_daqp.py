"""DAQP backend: persistent, warm-started solves against the KKT reference of tests.qp_cases."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lau_platform.allocation.qp_backend import QpProblem
from lau_platform.allocation.qp_daqp import DaqpBackend
from lau_platform.errors import AllocationError
from tests.qp_cases import B4, CASES, R, W, case


def _backend(b: np.ndarray = B4) -> DaqpBackend:
    backend = DaqpBackend()
    backend.setup(QpProblem.build(b, W, R))
    return backend


@pytest.mark.parametrize("kind", CASES)
def test_solution_and_active_bounds_match_the_kkt_reference(kind: str) -> None:
    c = case(kind)
    x, status, iters, active = _backend().solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
    assert status == "optimal"
    assert x is not None and active is not None
    # active set method on a well-conditioned H: exact to round-off
    np.testing.assert_allclose(x, c.x, atol=1e-10)
    np.testing.assert_array_equal(active, c.active)
    assert iters >= int(np.count_nonzero(c.active))


def test_unconstrained_solution_is_the_stationary_point() -> None:
    c = case("unconstrained")
    x, status, _, _ = _backend().solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
    assert status == "optimal"
    assert x is not None
    np.testing.assert_allclose(c.h @ x, -c.g, atol=1e-9)


def test_persistent_model_follows_each_ticks_data_and_a_new_setup() -> None:
    backend = _backend()
    for kind in ("both", "unconstrained", "upper", "both"):  # warm starts in both directions
        c = case(kind)
        x, status, _, _ = backend.solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
        assert status == "optimal"
        assert x is not None
        np.testing.assert_allclose(x, c.x, atol=1e-10)
    b3 = B4[:, :3]  # a unit out: a new problem with other sizes on the same backend
    backend.setup(QpProblem.build(b3, W, R))
    c = case("both", b3)
    x, status, _, _ = backend.solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
    assert status == "optimal"
    assert x is not None and x.shape == (3,)
    np.testing.assert_allclose(x, c.x, atol=1e-10)


def test_solve_before_setup_and_indefinite_h_are_refused() -> None:
    c = case("unconstrained")
    with pytest.raises(AllocationError, match="expected setup"):
        DaqpBackend().solve(c.g, c.lo, c.hi, c.tau, c.f_ref)
    p = QpProblem.build(B4, W, R)
    bad = dataclasses.replace(p, h=-p.h)
    with pytest.raises(AllocationError, match="DAQP set-up failed with exit flag"):
        DaqpBackend().setup(bad)


def test_backend_claims_an_exact_active_set() -> None:
    assert DaqpBackend.exact_active_set is True
