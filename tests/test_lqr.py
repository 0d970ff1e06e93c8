"""LQR design with integrator (lau_platform.lqr) against the thesis (4.73), (4.74)."""

from __future__ import annotations

import numpy as np
import pytest

from lau_platform.lqr import design_lqr
from lau_platform.platform_params import DofLqrConfig


def test_lqr_design_with_platform_weights_reproduces_thesis_4_73_and_4_74() -> None:
    d = design_lqr(DofLqrConfig(0.5, 5.0, 500.0, 1e15), 27.365 / 1.3174, 1e-4)
    np.testing.assert_allclose(d.k, [3.3158e-7, 5.7100e-8, -7.0511e-7], rtol=0.01)  # (4.73)
    eig = sorted(d.eig_s, key=lambda e: e.real)
    assert eig[0].real == pytest.approx(-73.6985, rel=0.01)  # (4.74)
    assert eig[1].real == pytest.approx(-2.1904, rel=0.01)
    assert abs(eig[1].imag) == pytest.approx(2.1902, rel=0.01)
