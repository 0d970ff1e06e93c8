"""The outer-loop strategies against independent computations of (4.1)-(4.4), (4.75), (4.78).

The profile is the rate limiter (4.1)-(4.3) and ``g / (z - p)`` (4.4) with ``p = exp(-w_c Ts)``
written out here; the PI-lead is the Tustin discretisation of (4.78) by scipy; the LQR law is
(4.75) with its integrator advanced by forward Euler.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import signal

from lau_platform.config import replace_path
from lau_platform.design import derive_design
from lau_platform.disturbance_observer import DisturbanceObserver, OringContact
from lau_platform.outer_loop import PlatformLoop, PositionLoop
from lau_platform.signals import SensorFrame

TS = 1e-4
M_KG, C_DAMP, AREA_M2 = 1.3174, 27.365, 3.1466e-4                      # Table 2.1
W_C, RATE_NM_S = 200.0, 1e6                                           # (4.4), r_dot_max 1 mm/s
FRAME = SensorFrame(0, 0.0, False, 0.0, 0.47)


def _sig() -> SimpleNamespace:
    return SimpleNamespace(r_nm=0.0, r0_nm=0.0, v_m_s2=0.0)


def _ekf(bench, x_nm: float) -> DisturbanceObserver:
    return DisturbanceObserver(derive_design(bench, "thesis").ekf, x_nm)


def _profile(r_nm: float, start_nm: float, n: int) -> np.ndarray:
    p = math.exp(-W_C * TS)
    q = m = start_nm
    out = np.empty(n)
    for k in range(n):
        m = p * m + (1.0 - p) * q                                     # (4.4), one tick behind
        q += min(max(r_nm - q, -RATE_NM_S * TS), RATE_NM_S * TS)       # (4.1)-(4.3)
        out[k] = m
    return out


def _free() -> OringContact:
    return OringContact(0.05)


def test_position_loop_is_profile_then_pi_lead(bench) -> None:
    # thesis tuning: PI-lead (4.78), no feedforward; the mover held at 2.5 mm, r = 2.5001 mm
    sig = _sig()
    loop = PositionLoop(bench, derive_design(bench, "thesis"), sig)
    x = 2.5e6
    ekf = _ekf(bench, x)
    loop.start(x)
    loop.set_setpoint_nm(x + 100.0)
    n = 3000
    out = np.array([loop.step(ekf, _free(), False, FRAME, 0.47) for _ in range(n)])
    r0 = _profile(x + 100.0, x, n)
    kp = 100.0                                                        # (4.82): w_s^2
    ki, t, a = C_DAMP / M_KG * kp, 1 / 55, 12.0                       # (4.81), (4.86)-(4.87)
    num = np.polymul([kp, ki], [a * t, 1.0])
    den = np.polymul([1.0, 0.0], [t, 1.0])
    bz, az, _ = signal.cont2discrete((num, den), TS, method="bilinear")
    v = signal.lfilter(np.squeeze(bz), az, (r0 - x) * 1e-9)
    assert np.allclose(out[:, 0], M_KG * v, rtol=1e-6, atol=1e-15)    # m v
    assert np.all(out[:, 1] == ekf.x2) and np.all(out[:, 2] == 0.0)   # F_d_hat compensated
    assert sig.r0_nm == pytest.approx(r0[-1], abs=1e-6) and sig.r_nm == x + 100.0
    assert sig.v_m_s2 == pytest.approx(v[-1], rel=1e-6)


def test_position_loop_lqr_law_4_75(bench) -> None:
    cfg = replace_path(bench, "control.thesis.controller", "lqr")
    d = derive_design(cfg, "thesis")
    loop = PositionLoop(cfg, d, _sig())
    x, v_hat = 1.0e6, 2e3
    ekf = _ekf(cfg, x)
    ekf.x1 = v_hat
    loop.start(x)
    loop.set_setpoint_nm(x + 50.0)
    n = 500
    r0 = _profile(x + 50.0, x, n)
    k1, k2, k3 = d.lqr.k                                              # (4.73), checked elsewhere
    integral = 0.0
    for k in range(n):
        m_v, _, _ = loop.step(ekf, _free(), k >= 400, FRAME, 0.47)    # frozen from tick 400
        e = x - r0[k]
        assert m_v / M_KG == pytest.approx(-(k1 * e + k2 * v_hat + k3 * integral), rel=1e-9)
        if k < 400:
            integral -= e * TS


def test_feedforward_adds_the_damping_force_of_the_ramp(bench) -> None:
    # On the rate-limited ramp the profile's acceleration dies out: (C/m) r_dot remains.
    d_on = derive_design(bench, "improved")
    off = replace_path(bench, "control.improved.output.reference_feedforward", False)
    loops = [PositionLoop(bench, d_on, _sig()), PositionLoop(off, derive_design(off, "improved"),
                                                                _sig())]
    ekf = _ekf(bench, 1e6)
    for lp in loops:
        lp.start(1e6)
        lp.set_setpoint_nm(2e6)
    for _ in range(1000):                                            # 0.1 s = 20 / w_c
        f_on, f_off = (lp.step(ekf, _free(), True, FRAME, 0.47)[0] for lp in loops)
    rate_m_s = bench.control.improved.profile.rate_max_mm_s * 1e-3
    assert (f_on - f_off) / M_KG == pytest.approx(C_DAMP / M_KG * rate_m_s, rel=1e-3)


def test_lift_off_re_anchors_the_profile_at_the_estimate(bench) -> None:
    sig = _sig()
    loop = PositionLoop(bench, derive_design(bench, "thesis"), sig)
    loop.start(0.0)
    loop.set_setpoint_nm(0.0)
    assert not loop.lifting                                           # setpoint on the O-ring
    ekf = _ekf(bench, 60_000.0)
    c = OringContact(0.05)
    ekf.x0 = 10_000.0
    c.apply(ekf)                                                      # resting
    ekf.x0 = 60_000.0
    c.apply(ekf)                                                      # lifted off
    loop.step(ekf, c, False, FRAME, 0.47)
    assert sig.r0_nm == pytest.approx(60_000.0, abs=1e-6)             # no jump of r0 - x_hat
    loop.set_setpoint_nm(2.5e6)
    assert loop.lifting
    loop.wait_at(70_000.0)
    assert sig.r0_nm == 70_000.0 and loop.profile.output == 70_000.0


def test_platform_loop_applies_the_command_and_reports_the_pressure_error(bench) -> None:
    sig = _sig()
    loop = PlatformLoop(bench, sig)
    loop.f_cmd_n = 3.0
    ekf = _ekf(bench, 2.5e6)
    free, resting = _free(), OringContact(0.05)
    resting.contact = True
    frame = SensorFrame(0, 2.5e6, False, 2500.0, 0.4719)
    assert loop.step(ekf, free, False, frame, 0.4710) == (3.0, 0.0, 0.0)
    assert loop.load_n == 3.0 and loop.lifting
    assert sig.r0_nm == 2.5e6 and sig.v_m_s2 == pytest.approx(3.0 / M_KG)
    assert loop.p_dist_n == pytest.approx(AREA_M2 * 1e5 * 0.0009, rel=1e-9)   # A dp
    loop.step(ekf, resting, False, SensorFrame(0, 2.5e6, False, 2500.0, 0.5), 0.4710)
    loop.step(ekf, free, False, SensorFrame(0, 2.5e6, False, 2500.0, math.nan), 0.4710)
    assert loop.p_dist_n == pytest.approx(AREA_M2 * 1e5 * 0.0009, rel=1e-9)   # kept


def test_platform_fault_hold_is_a_pi_on_the_height(bench) -> None:
    loop = PlatformLoop(bench, _sig())
    w = bench.control.fault_hold_omega_rad_s
    kp, ki = C_DAMP * w, C_DAMP * w * w / 4.0                         # crossover w = K_p / C
    ekf = _ekf(bench, 2.5e6)
    loop.on_coil_fault(2.5e6)
    ekf.x0 = 2.5e6 - 200.0                                            # 200 nm low
    e = 200e-9
    for k in range(1, 101):
        _, _, hold = loop.step(ekf, _free(), False, FRAME, 0.47)
        assert hold == pytest.approx(kp * e + ki * e * k * TS, rel=1e-9)
    _, _, frozen = loop.step(ekf, _free(), True, FRAME, 0.47)         # anti-windup
    assert frozen == pytest.approx(kp * e + ki * e * 100 * TS, rel=1e-9)
