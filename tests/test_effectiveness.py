"""Effectiveness model of the platform (lau_platform.allocation.effectiveness): geometry, rank,
holdable DoFs, force limits.
"""

from __future__ import annotations

import numpy as np
import pytest

from lau_platform.allocation.effectiveness import (
    ActuatorRange,
    EffectivenessModel,
    force_limits,
    holdable_dofs,
)
from lau_platform.errors import AllocationError
from lau_platform.lau_model import f_mag_avg, k_motor
from lau_platform.platform_model import effectiveness_matrix, matvec
from tests.allocation_cases import ring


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


@pytest.mark.parametrize("shape", [(3, 3), (3, 4), (3, 7), (4, 3), (7, 3), (1, 3), (3, 1),
                                   (3, 0)])
@pytest.mark.parametrize("order", ["C", "F"])
def test_compiled_products_equal_numpys_matmul_bit_for_bit(shape: tuple[int, int],
                                                           order: str) -> None:
    # The coordinator's and the allocation's kernels compute B f, M_q v, the static share
    # and the QP's gradient with matvec; numpy's own matmul is the reference.
    rng = np.random.default_rng(4)
    for _ in range(50):
        a = np.asarray(rng.normal(size=shape) * 10.0 ** rng.integers(-4, 4, shape), order=order)
        v = rng.normal(size=shape[1]) * 10.0 ** rng.integers(-4, 4, shape[1])
        assert np.array_equal(matvec(a, v), a @ v)
