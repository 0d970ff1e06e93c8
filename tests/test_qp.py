"""QpAllocator (lau_platform.allocation.qp): the backend registry, the refinement and the
fallback with stub backends (references from tests.qp_cases), the config's backend names, and
random problems against an independent BVLS solver.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lau_platform.allocation import AllocationWeights
from lau_platform.allocation import qp as qp_module
from lau_platform.allocation.effectiveness import EffectivenessModel
from lau_platform.allocation.qp import BACKENDS, QpAllocator, make_backend, solve_qp_cold
from lau_platform.allocation.qp_backend import QpProblem, QpSolution
from lau_platform.allocation.qp_daqp import DaqpBackend
from lau_platform.allocation.qp_osqp import OsqpBackend
from lau_platform.allocation.qp_qpsolvers import QpsolversBackend
from lau_platform.errors import AllocationError
from lau_platform.platform_model import effectiveness_matrix
from lau_platform.platform_params import AllocationConfig
from tests.allocation_cases import W_PLATFORM, cost, reference, ring
from tests.qp_cases import F_REF, TAU, WIDE_N, R, W, box_qp_by_enumeration, qp_of

WEIGHTS = AllocationWeights((W[0], W[1], W[2]), R)


#: Error put on the solver's answer by the stub backends (N).
ERROR_N = 1e-3


def _config_backend_names() -> tuple[str, ...]:
    field = next(f for f in dataclasses.fields(AllocationConfig) if f.name == "backend")
    return tuple(field.metadata["choices"])


class _Stub:
    """A backend that answers the reference optimum plus ERROR_N on every force."""

    def __init__(self, exact: bool, x_ref: np.ndarray) -> None:
        self.exact_active_set = exact
        self.x_ref = x_ref
        self.problems: list[QpProblem] = []

    def setup(self, problem: QpProblem) -> None:
        self.problems.append(problem)

    def solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, tau_c: np.ndarray,
              f_ref: np.ndarray) -> QpSolution:
        return self.x_ref + ERROR_N, "optimal", 7, None


def _allocate_with(monkeypatch: pytest.MonkeyPatch, n: int, exact: bool
                   ) -> tuple[np.ndarray, np.ndarray, _Stub]:
    model = ring(n)
    h, g = qp_of(model.b, TAU, F_REF[:n])
    x_ref, _ = box_qp_by_enumeration(h, g, np.full(n, -WIDE_N), np.full(n, WIDE_N))
    stub = _Stub(exact, x_ref)
    monkeypatch.setitem(qp_module.PERSISTENT_BACKENDS, "stub", lambda: stub)
    big = np.full(n, WIDE_N)
    res = QpAllocator(model, WEIGHTS, big, backend="stub").allocate(
        TAU, F_REF[:n], -big, big, F_REF[:n])
    assert res.status == "optimal" and res.iterations == 7 and res.method == "qp/stub"
    return res.f, x_ref, stub


class _Broken:
    exact_active_set = True

    def setup(self, problem: QpProblem) -> None:
        pass

    def solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, tau_c: np.ndarray,
              f_ref: np.ndarray) -> QpSolution:
        raise RuntimeError("solver crashed")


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


def test_every_config_backend_name_makes_its_backend() -> None:
    kinds = {"daqp": DaqpBackend, "osqp": OsqpBackend}
    for name in _config_backend_names():
        backend = make_backend(name)
        expected = QpsolversBackend if name.startswith("qpsolvers:") else kinds[name]
        assert type(backend) is expected
        assert name.startswith("qpsolvers:") or name in BACKENDS
    cold = make_backend("qpsolvers:osqp")
    assert isinstance(cold, QpsolversBackend) and cold.solver == "osqp"


def test_unknown_backends_are_refused_in_one_line() -> None:
    for name in ("gurobi", "DAQP", "qpsolvers"):
        with pytest.raises(AllocationError, match="QP backend: expected one of daqp, osqp or "
                                                  "'qpsolvers:<solver>'") as err:
            make_backend(name)
        assert "\n" not in str(err.value)
    with pytest.raises(AllocationError, match="expected an installed qpsolvers solver"):
        QpAllocator(ring(3), WEIGHTS, np.ones(3), backend="qpsolvers:nope")


@pytest.mark.parametrize("exact", [True, False])
def test_refinement_recovers_the_optimum_in_the_null_space(monkeypatch: pytest.MonkeyPatch,
                                                           exact: bool) -> None:
    # 4 free forces: a null space, so the refinement runs whatever the backend claims
    f, x_ref, stub = _allocate_with(monkeypatch, 4, exact)
    np.testing.assert_allclose(f, x_ref, atol=1e-10)
    assert len(stub.problems) == 1 and stub.problems[0].n == 4


def test_refinement_is_skipped_only_for_an_exact_active_set(
        monkeypatch: pytest.MonkeyPatch) -> None:
    f, x_ref, _ = _allocate_with(monkeypatch, 3, exact=True)  # 3 free: trusted as is
    np.testing.assert_allclose(f, x_ref + ERROR_N, atol=1e-12)
    f, x_ref, _ = _allocate_with(monkeypatch, 3, exact=False)
    np.testing.assert_allclose(f, x_ref, atol=1e-10)


def test_a_crashing_backend_falls_back_to_the_pseudo_inverse(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(qp_module.PERSISTENT_BACKENDS, "broken", _Broken)
    model = ring(4)
    big = np.full(4, WIDE_N)
    res = QpAllocator(model, WEIGHTS, big, backend="broken").allocate(
        TAU, F_REF, -big, big, F_REF)
    assert res.status == "fallback: RuntimeError: solver crashed"
    # independent: with no bound active the pseudo-inverse (3.11) meets the wrench exactly
    np.testing.assert_allclose(model.b @ res.f, TAU, atol=1e-9)


def test_cold_call_matches_the_reference_and_refuses_unknown_solvers() -> None:
    model = ring(3)
    lo, hi = np.zeros(3), np.full(3, 14.0)
    h, g = qp_of(model.b, TAU, F_REF[:3])
    x_ref, active = box_qp_by_enumeration(h, g, lo, hi)
    assert np.any(active)  # the box binds: not just the stationary point
    for solver in ("daqp", "osqp"):
        x = solve_qp_cold(model, WEIGHTS, TAU, lo, hi, F_REF[:3], solver=solver)
        np.testing.assert_allclose(x, x_ref, atol=1e-6)
    with pytest.raises(AllocationError, match="expected an installed qpsolvers solver"):
        solve_qp_cold(model, WEIGHTS, TAU, lo, hi, F_REF[:3], solver="nope")


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_qp_matches_independent_solver_on_random_problems(backend: str) -> None:
    rng = np.random.default_rng(20261213)
    n_cases = 2000 if backend == "daqp" else 300
    worst_res = worst_df = 0.0
    n_att = 0
    for _ in range(n_cases):
        x, y, f_min, f_max, f_prev, df, lo, hi, f_ref, tau, att = _random_case(rng)
        model = EffectivenessModel(tuple(x), tuple(y), (True,) * len(x))
        alloc = QpAllocator(model, W_PLATFORM, df, backend=backend)
        res = alloc.allocate(tau, f_prev, f_min, f_max, f_ref)
        ref = reference(model.b, tau, f_ref, lo, hi, W_PLATFORM)
        # bounds respected exactly (box and rates)
        assert np.all(res.f >= lo) and np.all(res.f <= hi)
        # same optimum as BVLS: cost not worse (relative), forces equal (strictly convex)
        c_ref = cost(model.b, tau, ref, f_ref, W_PLATFORM)
        c = cost(model.b, tau, res.f, f_ref, W_PLATFORM)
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


def test_unit_out_redistributes_within_one_call() -> None:
    model = ring(4)
    n = 4
    f_min, f_max, df = np.full(n, -5.0), np.full(n, 60.0), np.full(n, 100.0)
    w_static = np.array([60.0, 0.3, -0.2])
    alloc = QpAllocator(model, W_PLATFORM, df)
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
    res = QpAllocator(model, W_PLATFORM, big).allocate(tau, np.zeros(3), -big, big, np.zeros(3))
    # z and ry held (within the trade-off that W sets), rx follows from Fz
    assert abs(res.unallocated[0]) < 0.5 and abs(res.unallocated[2]) < 1e-6
    assert res.achieved[1] == pytest.approx(-0.05 * res.achieved[0])
    # independent: weighted least squares for the two active forces
    wv = np.asarray(W_PLATFORM.w)
    f2 = np.linalg.lstsq(wv[:, None] * model.b, wv * tau, rcond=None)[0]
    np.testing.assert_allclose(res.f[1:], f2, atol=1e-4)


def test_cold_qpsolvers_call_gives_same_answer_as_persistent() -> None:
    model = ring(3)
    rng = np.random.default_rng(3)
    for _ in range(20):
        tau = np.array([rng.uniform(20, 60), rng.normal(0, 0.5), rng.normal(0, 0.5)])
        lo, hi = np.zeros(3), np.full(3, 20.0)
        f_ref = np.full(3, 10.0)
        a = QpAllocator(model, W_PLATFORM, np.full(3, 1e3)).allocate(tau, f_ref, lo, hi, f_ref)
        x = solve_qp_cold(model, W_PLATFORM, tau, lo, hi, f_ref, solver="daqp")
        np.testing.assert_allclose(a.f, x, atol=1e-6)


def test_bad_inputs_give_one_line_errors() -> None:
    model = ring(3)
    alloc = QpAllocator(model, W_PLATFORM, np.ones(3))
    z = np.zeros(3)
    with pytest.raises(AllocationError, match="tau_c: expected 3 finite"):
        alloc.allocate(np.array([1.0, np.nan, 0.0]), z, z - 1, z + 1, z)
    with pytest.raises(AllocationError, match="f_prev: expected 3 finite"):
        alloc.allocate(z, np.zeros(4), z - 1, z + 1, z)
    with pytest.raises(AllocationError, match=r"f_min <= f_max.*unit 1"):
        alloc.allocate(z, z, np.array([0.0, 2.0, 0.0]), z + 1, z)
    with pytest.raises(AllocationError, match="QP backend: expected one of"):
        QpAllocator(model, W_PLATFORM, np.ones(3), backend="gurobi")
    with pytest.raises(AllocationError, match="rate limits: expected 3 values"):
        QpAllocator(model, W_PLATFORM, np.ones(4))
