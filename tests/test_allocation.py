"""Allocation: effectiveness model, QP and redistributed pseudo-inverse against independent code.

The reference solver is scipy.optimize.lsq_linear (bounded-variable least squares, BVLS) on the
stacked least-squares form of the same problem, which shares no code with lau_platform.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from lau_platform.allocation import AllocationWeights
from lau_platform.allocation.effectiveness import (
    ActuatorRange,
    EffectivenessModel,
    force_limits,
    holdable_dofs,
)
from lau_platform.allocation.pseudo_inverse import PseudoInverseAllocator
from lau_platform.allocation.qp import QpAllocator, solve_qp_cold
from lau_platform.errors import AllocationError
from lau_platform.lau_model import f_mag_avg, k_motor
from lau_platform.platform_model import effectiveness_matrix

WEIGHTS = AllocationWeights((1e3, 1e3, 1e3), 1e-2)


def ring(n: int, radius: float = 0.1, phase_deg: float = 90.0) -> EffectivenessModel:
    ang = np.deg2rad(phase_deg + 360.0 * np.arange(n) / n)
    return EffectivenessModel(tuple(radius * np.cos(ang)), tuple(radius * np.sin(ang)),
                              (True,) * n)


def reference(b: np.ndarray, tau: np.ndarray, f_ref: np.ndarray, lo: np.ndarray,
              hi: np.ndarray, w: AllocationWeights) -> np.ndarray:
    """min ||W(Bf - tau)||^2 + r^2 ||f - f_ref||^2 on [lo, hi], solved by BVLS."""
    wv = np.asarray(w.w)
    a = np.vstack([wv[:, None] * b, w.r * np.eye(b.shape[1])])
    y = np.concatenate([wv * tau, w.r * f_ref])
    free = hi > lo
    x = lo.copy()
    if np.any(free):
        y2 = y - a[:, ~free] @ lo[~free]
        sol = lsq_linear(a[:, free], y2, bounds=(lo[free], hi[free]), method="bvls",
                         tol=1e-14, max_iter=10_000)
        assert sol.status > 0, sol.message  # converged (the default max_iter = n may not)
        x[free] = sol.x
    return x


def cost(b, tau, f, f_ref, w):
    wv = np.asarray(w.w)
    return float(np.sum((wv * (b @ f - tau)) ** 2) + w.r ** 2 * np.sum((f - f_ref) ** 2))


def test_effectiveness_matrix_is_r_cross_f() -> None:
    # Independent: wrench of vertical forces about the origin via the cross product.
    rng = np.random.default_rng(1)
    x, y, f = rng.normal(size=5), rng.normal(size=5), rng.normal(size=5)
    m = sum(np.cross([x[i], y[i], 0.0], [0.0, 0.0, f[i]]) for i in range(5))
    b = effectiveness_matrix(x, y)
    np.testing.assert_allclose(b @ f, [f.sum(), m[0], m[1]], rtol=1e-12, atol=1e-12)
    # Virtual work: the same matrix maps the pose to unit heights (small angles):
    # a rotation rx about x lifts a point at y by y*rx, a rotation ry lifts x by -x*ry.
    model = EffectivenessModel(tuple(x), tuple(y), (True,) * 5)
    q = np.array([1e-3, 2e-5, -3e-5])
    np.testing.assert_allclose(model.unit_heights(q), q[0] + y * q[1] - x * q[2], rtol=1e-12)


def test_rank_check_refuses_collinear_and_too_few_units() -> None:
    with pytest.raises(AllocationError, match=r"not all on one line.*rank 2"):
        EffectivenessModel((0.0, 0.1, 0.2), (0.0, 0.05, 0.1), (True,) * 3)
    with pytest.raises(AllocationError, match="at least 3 units"):
        EffectivenessModel((0.0, 0.1), (0.0, 0.1), (True, True))
    with pytest.raises(AllocationError, match="at least 3 units in service"):
        ring(3).with_mask((True, False, True))
    with pytest.raises(AllocationError, match="expected 3 flags"):
        EffectivenessModel((0.0, 0.1, 0.0), (0.0, 0.0, 0.1), (True, True))


def test_two_of_three_units_hold_z_and_ry_only() -> None:
    # Unit 0 at (0, R) is out; units at (-a, -R/2), (+a, -R/2) share y, so Mx = -R/2 Fz:
    # Fz and My are independent, Mx is tied to Fz.
    model = ring(3).with_mask((False, True, True), allow_deficient=True)
    assert model.rank == 2
    assert model.held_dof_names() == ("z", "ry")
    b = model.b
    assert np.allclose(b[1], -0.05 * b[0])
    # Priority order matters: tilt first would choose rx and ry instead.
    assert holdable_dofs(b, priority=(1, 2, 0)) == (1, 2)


def test_force_limits_follow_actuator_ranges_and_position() -> None:
    rng_ = ActuatorRange(area_m2=3.1466e-4, p_min_bar=0.0, p_max_bar=2.0, i_max_a=1.2)
    lo, hi = force_limits([2.5, 1.0], [rng_, rng_])
    for i, x in enumerate((2.5, 1.0)):
        # (2.8), (2.15), (2.7): p A + K_motor(x) i - F_mag,avg(x); band 0.4-4.5 mm: as printed
        assert hi[i] == pytest.approx(2e5 * 3.1466e-4 + k_motor(x) * 1.2 - f_mag_avg(x))
        assert lo[i] == pytest.approx(-k_motor(x) * 1.2 - f_mag_avg(x))
    lo2, hi2 = force_limits([2.5, 1.0], [rng_, rng_], coil_ok=[False, True])
    assert lo2[0] == pytest.approx(-f_mag_avg(2.5))
    assert hi2[0] == pytest.approx(2e5 * 3.1466e-4 - f_mag_avg(2.5))
    assert hi2[1] == hi[1]


def _random_case(rng: np.random.Generator):
    n = int(rng.integers(3, 9))
    while True:
        r = rng.uniform(0.05, 0.2, n)
        a = rng.uniform(0, 2 * np.pi, n)
        x, y = r * np.cos(a), r * np.sin(a)
        b = effectiveness_matrix(x, y)
        if np.linalg.cond(b @ b.T) < 1e4:
            break
    f_min = rng.uniform(-5.0, 5.0, n)
    f_max = f_min + rng.uniform(5.0, 40.0, n)
    f_prev = rng.uniform(f_min, f_max)
    df = rng.uniform(0.5, 20.0, n)
    lo = np.maximum(f_min, f_prev - df)
    hi = np.minimum(f_max, f_prev + df)
    f_ref = rng.uniform(f_min, f_max)
    if rng.random() < 0.5:  # attainable: the wrench of a force vector inside the box
        tau = b @ rng.uniform(lo, hi)
        attainable = True
    else:  # anything, usually outside the attainable set
        tau = b @ rng.uniform(lo - 30, hi + 30)
        attainable = False
    return x, y, f_min, f_max, f_prev, df, lo, hi, f_ref, tau, attainable


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_qp_matches_independent_solver_on_random_problems(backend: str) -> None:
    rng = np.random.default_rng(20261213)
    n_cases = 2000 if backend == "daqp" else 300
    worst_res = worst_df = 0.0
    n_att = 0
    for _ in range(n_cases):
        x, y, f_min, f_max, f_prev, df, lo, hi, f_ref, tau, att = _random_case(rng)
        model = EffectivenessModel(tuple(x), tuple(y), (True,) * len(x))
        alloc = QpAllocator(model, WEIGHTS, df, backend=backend)
        res = alloc.allocate(tau, f_prev, f_min, f_max, f_ref)
        ref = reference(model.b, tau, f_ref, lo, hi, WEIGHTS)
        # bounds respected exactly (box and rates)
        assert np.all(res.f >= lo) and np.all(res.f <= hi)
        # same optimum as BVLS: cost not worse (relative), forces equal (strictly convex)
        c_ref = cost(model.b, tau, ref, f_ref, WEIGHTS)
        c = cost(model.b, tau, res.f, f_ref, WEIGHTS)
        assert c <= c_ref * (1 + 1e-7) + 1e-9
        worst_df = max(worst_df, float(np.max(np.abs(res.f - ref))))
        np.testing.assert_allclose(res.achieved + res.unallocated, tau, atol=1e-9)
        if att:
            n_att += 1
            worst_res = max(worst_res, float(np.max(np.abs(res.unallocated))))
        # saturation flags agree with the reference where it is clearly at/off a bound
        clear_lo = ref <= lo + 1e-9
        clear_in = (ref > lo + 1e-4) & (ref < hi - 1e-4)
        assert np.all(res.sat_low[clear_lo])
        assert not np.any(res.saturated[clear_in])
    assert n_att > n_cases // 3
    assert worst_res <= 1e-6, worst_res  # target: residual <= 1e-6 N when attainable
    assert worst_df <= 1e-5, worst_df


def test_pseudo_inverse_agrees_with_qp_when_no_bound_is_active() -> None:
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(300):
        n = int(rng.integers(3, 7))
        model = ring(n, radius=float(rng.uniform(0.05, 0.2)), phase_deg=float(rng.uniform(0, 360)))
        f_ref = rng.uniform(5, 15, n)
        tau = model.b @ (f_ref + rng.normal(0, 1.0, n))
        big = np.full(n, 1e3)
        qp = QpAllocator(model, WEIGHTS, big).allocate(tau, f_ref, -big, big, f_ref)
        pi = PseudoInverseAllocator(model, WEIGHTS, big).allocate(tau, f_ref, -big, big, f_ref)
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
    res = PseudoInverseAllocator(model, WEIGHTS, df).allocate(tau, f_ref, f_min, f_max, f_ref)
    assert res.f[0] == pytest.approx(11.0) and res.sat_high[0]
    assert res.iterations == 2
    np.testing.assert_allclose(res.achieved, tau, atol=1e-9)
    qp = QpAllocator(model, WEIGHTS, df).allocate(tau, f_ref, f_min, f_max, f_ref)
    np.testing.assert_allclose(qp.achieved, tau, atol=1e-6)


def test_unit_out_redistributes_within_one_call() -> None:
    model = ring(4)
    n = 4
    f_min, f_max, df = np.full(n, -5.0), np.full(n, 60.0), np.full(n, 100.0)
    w_static = np.array([60.0, 0.3, -0.2])
    alloc = QpAllocator(model, WEIGHTS, df)
    f_ref = model.static_load_share(w_static)
    before = alloc.allocate(w_static, f_ref, f_min, f_max, f_ref)
    np.testing.assert_allclose(before.achieved, w_static, atol=1e-6)
    out = model.with_mask((True, False, True, True))
    alloc.set_model(out)
    f_ref2 = out.static_load_share(w_static)
    after = alloc.allocate(w_static, before.f, f_min, f_max, f_ref2)
    assert after.f[1] == 0.0
    np.testing.assert_allclose(after.achieved, w_static, atol=1e-6)  # 3 left: still rank 3
    # Independent: the remaining three units are determined by B_active f = tau.
    np.testing.assert_allclose(after.f[[0, 2, 3]], np.linalg.solve(out.b, w_static), atol=1e-6)


def test_two_units_left_hold_z_first_then_ry() -> None:
    model = ring(3).with_mask((False, True, True), allow_deficient=True)
    big = np.full(3, 1e3)
    tau = np.array([40.0, 0.5, 0.3])  # Mx = 0.5 N m is not reachable with Fz = 40 N
    res = QpAllocator(model, WEIGHTS, big).allocate(tau, np.zeros(3), -big, big, np.zeros(3))
    # z and ry held (within the trade-off that W sets), rx follows from Fz
    assert abs(res.unallocated[0]) < 0.5 and abs(res.unallocated[2]) < 1e-6
    assert res.achieved[1] == pytest.approx(-0.05 * res.achieved[0])
    # independent: weighted least squares for the two active forces
    wv = np.asarray(WEIGHTS.w)
    f2 = np.linalg.lstsq(wv[:, None] * model.b, wv * tau, rcond=None)[0]
    np.testing.assert_allclose(res.f[1:], f2, atol=1e-4)


def test_cold_qpsolvers_call_gives_same_answer_as_persistent() -> None:
    model = ring(3)
    rng = np.random.default_rng(3)
    for _ in range(20):
        tau = np.array([rng.uniform(20, 60), rng.normal(0, 0.5), rng.normal(0, 0.5)])
        lo, hi = np.zeros(3), np.full(3, 20.0)
        f_ref = np.full(3, 10.0)
        a = QpAllocator(model, WEIGHTS, np.full(3, 1e3)).allocate(tau, f_ref, lo, hi, f_ref)
        x = solve_qp_cold(model, WEIGHTS, tau, lo, hi, f_ref, solver="daqp")
        np.testing.assert_allclose(a.f, x, atol=1e-6)


def test_bad_inputs_give_one_line_errors() -> None:
    model = ring(3)
    alloc = QpAllocator(model, WEIGHTS, np.ones(3))
    z = np.zeros(3)
    with pytest.raises(AllocationError, match="tau_c: expected 3 finite"):
        alloc.allocate(np.array([1.0, np.nan, 0.0]), z, z - 1, z + 1, z)
    with pytest.raises(AllocationError, match="f_prev: expected 3 finite"):
        alloc.allocate(z, np.zeros(4), z - 1, z + 1, z)
    with pytest.raises(AllocationError, match=r"f_min <= f_max.*unit 1"):
        alloc.allocate(z, z, np.array([0.0, 2.0, 0.0]), z + 1, z)
    with pytest.raises(AllocationError, match="QP backend: expected one of"):
        QpAllocator(model, WEIGHTS, np.ones(3), backend="gurobi")
    with pytest.raises(AllocationError, match="rate limits: expected 3 values"):
        QpAllocator(model, WEIGHTS, np.ones(4))
