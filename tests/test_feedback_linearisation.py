"""Feedback linearisation (4.68): the model (2.28) it is applied to becomes (4.66)-(4.67)."""

from __future__ import annotations

import numpy as np
import pytest

from lau_platform.feedback_linearisation import tau_c_n

M_KG, C_DAMP, G = 1.3174, 27.365, 9.81                                # Table 2.1
# (2.7) as printed, x in mm (PARAMETERS.md)
F_AVG_PRINTED = [-0.0002, 0.0053, -0.0614, 0.2793, -0.4125, 1.2795, -1.6558]


@pytest.mark.parametrize("x_mm", [0.5, 2.5, 2.555, 4.0])
def test_exact_model_leaves_the_linear_system_4_67(x_mm: float) -> None:
    # With x_hat = x and F_d_hat = F_d, tau_c in (2.28), m x'' = tau_c - m g - F_mag(x) - C x'
    # + F_d, gives x'' = -(C/m) x' + v (4.67): the damping stays in the linear part.
    rng = np.random.default_rng(3)
    f_mag = float(np.polyval(F_AVG_PRINTED, x_mm))
    for _ in range(20):
        v, speed, f_d = rng.normal(0.0, 0.5), rng.normal(0.0, 1e-3), rng.normal(0.0, 0.3)
        tau = tau_c_n(M_KG * G, f_mag, f_d, M_KG * v)
        acc = (tau - M_KG * G - f_mag - C_DAMP * speed + f_d) / M_KG
        assert acc == pytest.approx(-C_DAMP / M_KG * speed + v, abs=1e-12)


def test_at_rest_tau_c_carries_weight_and_magnetic_force_less_the_disturbance() -> None:
    f_mag = float(np.polyval(F_AVG_PRINTED, 2.555))
    assert tau_c_n(M_KG * G, f_mag, 0.0, 0.0) == pytest.approx(M_KG * G + f_mag, abs=1e-12)
    assert tau_c_n(M_KG * G, f_mag, 0.5, 0.0) == pytest.approx(M_KG * G + f_mag - 0.5,
                                                               abs=1e-12)
