"""QpAllocator as a facade: the backend registry, the refinement and the fallback with stub
backends (references from tests.qp_cases), and the config's backend names."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lau_platform.allocation import AllocationWeights
from lau_platform.allocation import qp as qp_module
from lau_platform.allocation.effectiveness import EffectivenessModel
from lau_platform.allocation.qp import (
    BACKENDS,
    QpAllocator,
    make_backend,
    solve_qp_cold,
)
from lau_platform.allocation.qp_backend import QpProblem, QpSolution
from lau_platform.allocation.qp_daqp import DaqpBackend
from lau_platform.allocation.qp_osqp import OsqpBackend
from lau_platform.allocation.qp_qpsolvers import QpsolversBackend
from lau_platform.errors import AllocationError
from lau_platform.platform_params import AllocationConfig
from tests.qp_cases import F_REF, TAU, WIDE_N, R, W, box_qp_by_enumeration, qp_of

WEIGHTS = AllocationWeights((W[0], W[1], W[2]), R)
#: Error put on the solver's answer by the stub backends (N).
ERROR_N = 1e-3


def _config_backend_names() -> tuple[str, ...]:
    field = next(f for f in dataclasses.fields(AllocationConfig) if f.name == "backend")
    return tuple(field.metadata["choices"])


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
        QpAllocator(_ring(3), WEIGHTS, np.ones(3), backend="qpsolvers:nope")


def _ring(n: int) -> EffectivenessModel:
    ang = np.deg2rad(90.0 + 360.0 * np.arange(n) / n)
    return EffectivenessModel(tuple(0.1 * np.cos(ang)), tuple(0.1 * np.sin(ang)), (True,) * n)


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
    model = _ring(n)
    h, g = qp_of(model.b, TAU, F_REF[:n])
    x_ref, _ = box_qp_by_enumeration(h, g, np.full(n, -WIDE_N), np.full(n, WIDE_N))
    stub = _Stub(exact, x_ref)
    monkeypatch.setitem(qp_module.PERSISTENT_BACKENDS, "stub", lambda: stub)
    big = np.full(n, WIDE_N)
    res = QpAllocator(model, WEIGHTS, big, backend="stub").allocate(
        TAU, F_REF[:n], -big, big, F_REF[:n])
    assert res.status == "optimal" and res.iterations == 7 and res.method == "qp/stub"
    return res.f, x_ref, stub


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


class _Broken:
    exact_active_set = True

    def setup(self, problem: QpProblem) -> None:
        pass

    def solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, tau_c: np.ndarray,
              f_ref: np.ndarray) -> QpSolution:
        raise RuntimeError("solver crashed")


def test_a_crashing_backend_falls_back_to_the_pseudo_inverse(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(qp_module.PERSISTENT_BACKENDS, "broken", _Broken)
    model = _ring(4)
    big = np.full(4, WIDE_N)
    res = QpAllocator(model, WEIGHTS, big, backend="broken").allocate(
        TAU, F_REF, -big, big, F_REF)
    assert res.status == "fallback: RuntimeError: solver crashed"
    # independent: with no bound active the pseudo-inverse (3.11) meets the wrench exactly
    np.testing.assert_allclose(model.b @ res.f, TAU, atol=1e-9)


def test_cold_call_matches_the_reference_and_refuses_unknown_solvers() -> None:
    model = _ring(3)
    lo, hi = np.zeros(3), np.full(3, 14.0)
    h, g = qp_of(model.b, TAU, F_REF[:3])
    x_ref, active = box_qp_by_enumeration(h, g, lo, hi)
    assert np.any(active)  # the box binds: not just the stationary point
    for solver in ("daqp", "osqp"):
        x = solve_qp_cold(model, WEIGHTS, TAU, lo, hi, F_REF[:3], solver=solver)
        np.testing.assert_allclose(x, x_ref, atol=1e-6)
    with pytest.raises(AllocationError, match="expected an installed qpsolvers solver"):
        solve_qp_cold(model, WEIGHTS, TAU, lo, hi, F_REF[:3], solver="nope")
