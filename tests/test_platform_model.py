"""Nominal platform model (lau_platform.platform_model): mass matrix and gravity."""

from __future__ import annotations

import dataclasses

import numpy as np

from lau_platform.platform_model import platform_body
from lau_platform.platform_params import PlatformConfig
from sim.platform_dynamics import accel


def test_mass_matrix_and_gravity(cfg3: PlatformConfig) -> None:
    body = platform_body(cfg3)
    m = 2.0 + 0.5 + 3 * 0.401
    # Independent: symmetric ring -> diagonal M_q; Ixx = plate + sum m y^2 = 0.0113 + 0.401 *
    # 0.12^2 * (1 + 1/4 + 1/4)
    np.testing.assert_allclose(body.m_q, np.diag([m, 0.0113 + 0.401 * 0.0216,
                                                  0.0113 + 0.401 * 0.0216]), atol=1e-12)
    # free fall: no unit forces -> z'' = -g, no rotation
    np.testing.assert_allclose(accel(np.zeros(3), np.zeros(3), body, np.array(cfg3.units.x_m),
                                     np.array(cfg3.units.y_m), True), [-9.81, 0, 0], atol=1e-12)
    # offset payload: gravity moment -m g y_c about x, +m g x_c about y
    off = dataclasses.replace(cfg3, payload=dataclasses.replace(cfg3.payload, x_m=0.03,
                                                                  y_m=-0.02))
    b2 = platform_body(off)
    np.testing.assert_allclose(b2.gravity_wrench, [-m * 9.81, 0.5 * 0.02 * 9.81,
                                                   0.5 * 0.03 * 9.81], rtol=1e-12)
