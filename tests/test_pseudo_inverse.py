"""Redistributed pseudo-inverse allocation (lau_platform.allocation.pseudo_inverse)."""

from __future__ import annotations

import numpy as np
import pytest

from lau_platform.allocation.pseudo_inverse import PseudoInverseAllocator
from lau_platform.allocation.qp import QpAllocator
from tests.allocation_cases import W_PLATFORM, ring


def test_pseudo_inverse_agrees_with_qp_when_no_bound_is_active() -> None:
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(300):
        n = int(rng.integers(3, 7))
        model = ring(n, radius=float(rng.uniform(0.05, 0.2)), phase_deg=float(rng.uniform(0, 360)))
        f_ref = rng.uniform(5, 15, n)
        tau = model.b @ (f_ref + rng.normal(0, 1.0, n))
        big = np.full(n, 1e3)
        qp = QpAllocator(model, W_PLATFORM, big).allocate(tau, f_ref, -big, big, f_ref)
        pi = PseudoInverseAllocator(model, W_PLATFORM, big).allocate(tau, f_ref, -big, big, f_ref)
        # (3.11)-(3.12) with W = I is the minimum-||f - f_ref|| exact solution; so is the QP
        np.testing.assert_allclose(pi.f, qp.f, atol=1e-6)
        assert np.max(np.abs(pi.unallocated)) < 1e-9
        checked += 1
    assert checked == 300


def test_pseudo_inverse_redistributes_and_respects_bounds() -> None:
    model = ring(4)
    f_ref = np.full(4, 10.0)
    f_min, f_max = np.zeros(4), np.array([11.0, 30.0, 30.0, 30.0])
    df = np.full(4, 100.0)
    # Unit 0 (at +y) would need > 11 N for this Mx; the others take it over exactly.
    tau = np.array([44.0, 0.1 * 2.0, 0.0])
    res = PseudoInverseAllocator(model, W_PLATFORM, df).allocate(tau, f_ref, f_min, f_max, f_ref)
    assert res.f[0] == pytest.approx(11.0) and res.sat_high[0]
    assert res.iterations == 2
    np.testing.assert_allclose(res.achieved, tau, atol=1e-9)
    qp = QpAllocator(model, W_PLATFORM, df).allocate(tau, f_ref, f_min, f_max, f_ref)
    np.testing.assert_allclose(qp.achieved, tau, atol=1e-6)
