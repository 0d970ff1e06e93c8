"""Design numbers against the thesis and each block against an independent computation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from agents.lau_agent import LauAgent
from lau_platform import lau_model
from lau_platform.design import derive_design
from lau_platform.disturbance_observer import DisturbanceObserver
from lau_platform.errors import ModelError, UsageError
from lau_platform.frequency_split import FrequencySplit
from lau_platform.kf_compensation import KfCompensation
from lau_platform.pi_lead import PiLeadController
from lau_platform.setpoint_profile import SetpointProfile


@pytest.fixture(scope="module")
def thesis(bench):
    return derive_design(bench, "thesis")


def test_lqr_gains_and_eigenvalues_match_thesis_4_73_4_74(thesis) -> None:
    assert np.allclose(thesis.lqr.k, [3.3158e-7, 5.7100e-8, -7.0511e-7], rtol=0.01)   # (4.73)
    eig = sorted(thesis.lqr.eig_s, key=lambda e: (e.real, e.imag))
    ref = sorted([-2.1904 + 2.1902j, -2.1904 - 2.1902j, -73.6985 + 0j],
                 key=lambda e: (e.real, e.imag))                                        # (4.74)
    for a, b in zip(eig, ref, strict=True):
        assert abs(a - b) <= 0.01 * abs(b)


def test_pi_lead_phase_margin_and_gains(thesis) -> None:
    assert thesis.pi_lead.phase_margin_deg == pytest.approx(56.8, abs=0.5)     # Fig. 4.3
    assert thesis.pi_lead.crossover_rad_s == pytest.approx(20.9, rel=0.01)
    assert thesis.pi_lead.ki == pytest.approx(2.0772e3, rel=1e-3)              # (4.85)
    # Independent check of the margin: closed form of (4.83) after the cancellation (4.80).
    w, t, a = thesis.pi_lead.crossover_rad_s, 1 / 55, 12.0
    mag = 100 / w**2 * math.hypot(1, a * t * w) / math.hypot(1, t * w)
    assert mag == pytest.approx(1.0, rel=1e-6)


def test_butterworth_is_exactly_3_39(thesis) -> None:
    b, a = signal.butter(3, 3, fs=1e4)
    assert np.array_equal(thesis.split.b, b) and np.array_equal(thesis.split.a, a)
    printed_b = [8.356e-10, 2.506e-9, 2.506e-9, 8.356e-10]                    # (3.39) printed
    printed_a = [1, -2.996, 2.992, -0.996]
    assert np.allclose(thesis.split.b, printed_b, rtol=1e-3)
    assert np.allclose(thesis.split.a, printed_a, rtol=5e-4)   # printed to 4 digits


def test_profile_filter_derived_from_omega_c(thesis) -> None:
    assert thesis.profile.pole == math.exp(-200 * 1e-4)
    assert thesis.profile.gain == 1 - math.exp(-200 * 1e-4)
    assert thesis.profile.pole == pytest.approx(0.9801, abs=1e-4)              # (4.4) rounded


def test_pneumatic_z_and_inverse_current_gain(thesis) -> None:
    assert np.allclose(thesis.pneumatic_z_num, [4.4832e-5, 4.4658e-5], rtol=1e-4)   # (4.23)
    assert np.allclose(thesis.pneumatic_z_den, [1, -1.9883, 0.9884], atol=1e-4)
    assert thesis.inv_k_current == pytest.approx(1.0955, rel=1e-4)             # (3.59)


def test_frequency_split_matches_scipy(thesis) -> None:
    rng = np.random.default_rng(1)
    tau = 14.0 + 0.3 * rng.standard_normal(3000)
    fs = FrequencySplit(thesis.split, 0.0)
    out = np.array([fs.step(float(v)) for v in tau])
    ref = signal.lfilter(thesis.split.b, thesis.split.a, tau)
    assert np.allclose(out[:, 0], ref, rtol=1e-7, atol=1e-12)
    assert np.allclose(out[:, 0] + out[:, 1], tau, rtol=0, atol=1e-12)          # (3.38)


def test_setpoint_profile_against_explicit_recursion(thesis) -> None:
    p = SetpointProfile(thesis.profile, 0.0)
    out = [p.step(1e5, 1e-4) for _ in range(2000)]   # 100 um step
    q, m, ref = 0.0, 0.0, []
    for _ in range(2000):
        m_new = math.exp(-0.02) * m + (1 - math.exp(-0.02)) * q
        q = min(q + 100.0, 1e5)                       # 1 mm/s * 1e-4 s = 100 nm per sample
        m = m_new
        ref.append(m)
    assert np.allclose(out, ref, rtol=0, atol=1e-9)
    assert out[-1] == pytest.approx(1e5, abs=1.0)     # unit DC gain: no 13 um offset


def test_a_profile_reset_moving_starts_at_that_speed_and_stops_where_it_says(thesis) -> None:
    """(4.4) from m0 = 2e6 nm at -0.5 mm/s (-5e5 nm/s): m(k) = q + p^k (m0 - q) with q fixed
    where the filter's speed (g/Ts)(q - m0) is the given one, evaluated directly."""
    p = SetpointProfile(thesis.profile, 0.0)
    stop = p.reset_moving(2e6, -5e5, 1e-4)
    pole, gain = math.exp(-0.02), 1 - math.exp(-0.02)
    q = 2e6 - 5e5 * 1e-4 / gain                             # 2.5 um below (0.5 mm/s / 200/s)
    assert stop == pytest.approx(q, abs=1e-6) and p.speed == -5e5
    out = [p.step(stop, 1e-4) for _ in range(400)]
    ref = [q + pole ** k * (2e6 - q) for k in range(1, 401)]
    assert np.allclose(out, ref, rtol=0, atol=1e-6)
    assert (out[0] - 2e6) / 1e-4 == pytest.approx(-5e5, rel=1e-9)     # no speed step


def test_pi_lead_matches_lfilter_of_tustin_c(thesis, bench) -> None:
    c = PiLeadController(thesis.pi_lead, 1e-4)
    e = np.random.default_rng(2).standard_normal(500) * 1e-6
    out = np.array([c.step(float(v), False) for v in e])
    kp, ki, t, a = 100.0, 27.365 / 1.3174 * 100.0, 1 / 55, 12.0
    num = np.polymul([kp, ki], [a * t, 1.0])
    den = np.polymul([1.0, 0.0], [t, 1.0])
    bz, az, _ = signal.cont2discrete((num, den), 1e-4, method="bilinear")
    ref = signal.lfilter(np.squeeze(bz), az, e)
    assert np.allclose(out, ref, rtol=1e-6, atol=1e-12)


def test_ekf_unrolled_matches_numpy_reference(bench) -> None:
    """The unrolled EKF against a numpy EKF whose model is written here from the thesis:
    Table 2.1 constants, the (2.7)/(2.15) polynomials (printed coefficients), the (2.28)
    right-hand side and the (4.25) Jacobian entry, scaled to nm (4.30-4.31)."""
    d = derive_design(bench, "thesis").ekf
    m_kg, c_damp, area_m2, g = 1.3174, 27.365, 3.1466e-4, 9.81          # Table 2.1
    f_avg = np.poly1d(lau_model.F_AVG_COEFFS)                           # (2.7), x in mm
    k_mot = np.poly1d(lau_model.K_MOTOR_COEFFS)                         # (2.15), x in mm
    df_avg, dk_mot = f_avg.deriv(), k_mot.deriv()

    def rhs_nm(x_nm: float, v_nm_s: float, f_d: float, p_bar: float, i_ma: float) -> float:
        # (2.28): m a = A p + K_motor(x) i - m g - F_mag,avg(x) - C v + F_d, a in nm/s^2
        x_mm = x_nm * 1e-6
        f = (area_m2 * p_bar * 1e5 + k_mot(x_mm) * i_ma * 1e-3 - m_kg * g - f_avg(x_mm)
             - c_damp * v_nm_s * 1e-9 + f_d)
        return f * 1e9 / m_kg

    def a21(x_nm: float, i_ma: float) -> float:
        # (4.25): (dK_motor/dx_mm K_current u2[mA] - 1e3 dF_mag/dx_mm) / m; i_ma = K_current u2
        x_mm = x_nm * 1e-6
        return (dk_mot(x_mm) * i_ma - 1e3 * df_avg(x_mm)) / m_kg

    q = np.diag([1e9, 1e11, 1e3, 1e2])                                  # (4.34)
    r = 1e-3                                                            # (4.35)
    ts = 1e-4

    def a_k(x_nm: float, i_ma: float) -> np.ndarray:                    # (4.32)
        a = np.array([[0, 1, 0, 0], [a21(x_nm, i_ma), -c_damp / m_kg, 1e9 / m_kg, 0],
                      [0, 0, 0, 1], [0, 0, 0, 0]])
        return np.eye(4) + a * ts

    # One prediction from P0 = Q: P00 = 1e9 makes the (4.25) entry visible in P- (after a
    # correction P00 ~ R and the entry drops below the tolerance of the loop below).
    obs = DisturbanceObserver(d, 2.0e6)
    obs.predict(0.45, 50.0)
    ak = a_k(2.0e6, 50.0)
    assert np.allclose(np.array(obs.covariance()), ak @ q @ ak.T + q, rtol=1e-9, atol=1e-6)
    assert obs.x1 == pytest.approx(rhs_nm(2.0e6, 0.0, 0.0, 0.45, 50.0) * ts, rel=1e-12)

    obs = DisturbanceObserver(d, 2.5e6)
    x = np.array([2.5e6, 0.0, 0.0, 0.0])
    p = q.copy()
    rng = np.random.default_rng(3)
    for _ in range(200):
        z = 2.5e6 + rng.normal() * 0.3
        pb, ima = 0.46 + 1e-4 * rng.normal(), 0.5 * rng.normal()
        obs.correct(z)
        s = p[0, 0] + r
        k = p[:, 0] / s
        x = x + k * (z - x[0])
        p = (np.eye(4) - np.outer(k, [1, 0, 0, 0])) @ p
        assert np.allclose([obs.x0, obs.x1, obs.x2, obs.x3], x, rtol=1e-9, atol=1e-9)
        # the polynomials are used as printed: the state must stay inside their valid band
        assert lau_model.POLY_VALID_LO_MM < x[0] * 1e-6 < lau_model.POLY_VALID_HI_MM
        ak = a_k(x[0], ima)
        f = np.array([x[1], rhs_nm(x[0], x[1], x[2], pb, ima), x[3], 0.0])
        obs.predict(pb, ima)
        x = x + f * ts                                                       # (4.33)
        p = ak @ p @ ak.T + q
        assert np.allclose(np.array(obs.covariance()), p, rtol=1e-9, atol=1e-6)


def test_kf_steady_state_gain_is_the_limit_of_the_recursion(thesis) -> None:
    kd = thesis.kf
    p = np.eye(3)
    for _ in range(5000):                       # (3.46)-(3.49) iterated
        pm = kd.f @ p @ kd.f.T + kd.q
        k = pm @ kd.h.T / float((kd.h @ pm @ kd.h.T)[0, 0] + kd.r)
        p = (np.eye(3) - k @ kd.h) @ pm
    assert np.allclose(kd.gain, k[:, 0], rtol=1e-6)
    # Settled on a constant command, the output equals it (G_pneumatic has unit DC gain).
    kf = KfCompensation(kd, 0.3)
    for _ in range(3000):
        u = kf.step(0.4)
    assert u == pytest.approx(0.4, abs=1e-9)


def test_compiled_polynomials_are_the_printed_ones_evaluated_by_numpy() -> None:
    # (2.5)-(2.7), (2.15) and the guarded forms (clamped band, K_motor floor, zero slope
    # outside the band), against numpy's Horner evaluation of the same coefficients.
    lo, hi = lau_model.POLY_VALID_LO_MM, lau_model.POLY_VALID_HI_MM
    for x in np.linspace(-1.0, 11.0, 241):
        x = float(x)
        xc = min(max(x, lo), hi)
        inside = lo <= x <= hi
        for fn, coeffs in ((lau_model.f_mag_up, lau_model.F_UP_COEFFS),
                           (lau_model.f_mag_down, lau_model.F_DOWN_COEFFS),
                           (lau_model.f_mag_avg, lau_model.F_AVG_COEFFS),
                           (lau_model.k_motor, lau_model.K_MOTOR_COEFFS)):
            assert fn(x) == pytest.approx(np.polyval(coeffs, x), rel=1e-12, abs=1e-12)
        assert lau_model.guarded_f_mag_avg(x) == pytest.approx(
            np.polyval(lau_model.F_AVG_COEFFS, xc), rel=1e-12, abs=1e-12)
        assert lau_model.guarded_k_motor(x) == pytest.approx(
            max(np.polyval(lau_model.K_MOTOR_COEFFS, xc), 0.5), rel=1e-12, abs=1e-12)
        assert lau_model.guarded_df_mag_avg_dx_mm(x) == pytest.approx(
            np.polyval(np.polyder(lau_model.F_AVG_COEFFS), x) if inside else 0.0, abs=1e-12)
        assert lau_model.guarded_dk_motor_dx_mm(x) == pytest.approx(
            np.polyval(np.polyder(lau_model.K_MOTOR_COEFFS), x) if inside else 0.0, abs=1e-12)
    with pytest.raises(ModelError, match="NaN"):
        lau_model.guarded_f_mag_avg(math.nan)


def test_guarded_k_motor_stays_positive() -> None:
    xs = np.linspace(0, 10.5, 200)
    assert min(lau_model.guarded_k_motor(float(v)) for v in xs) >= 0.5


def test_setpoint_validation(bench) -> None:
    agent = LauAgent(bench, tuning="improved")
    for bad in (float("nan"), float("inf"), -0.1, 11.0, "x"):
        with pytest.raises(UsageError, match="setpoint"):
            agent.set_setpoint_mm(bad)  # type: ignore[arg-type]
    with pytest.raises(UsageError, match="tuning"):
        LauAgent(bench, tuning="fast")
    for bad in (float("nan"), 150.0, "x"):
        with pytest.raises(UsageError, match="platform force command"):
            agent.set_platform_command_n(bad)  # type: ignore[arg-type]
    assert agent.mode == "position"
    agent.set_platform_command_n(2.0)
    assert agent.mode == "platform"
    agent.set_setpoint_mm(2.5)
    assert agent.mode == "position"
