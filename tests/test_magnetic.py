"""Branch curves, K_motor and the hysteresis properties of sim.magnetic."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lau_platform.errors import ModelError
from lau_platform.params import BenchConfig, MagneticConfig
from sim.magnetic import MAX_PAIRS, MagneticCurves, PreisachMagnet, build_curves

# Thesis polynomials (2.5), (2.6), (2.15), typed in from the thesis (x in mm).
UP = [-0.0002, 0.0061, -0.0715, 0.3441, -0.6299, 1.6490, -1.5349]


DOWN = [-0.0001, 0.0045, -0.0510, 0.2130, -0.1912, 0.9059, -1.7757]


KM = [-0.0002, 0.0052, -0.0617, 0.3445, -0.9160, 1.1171, 2.7123]


W_N = 1.3174 * 9.81


A_M2 = 3.1466e-4


@pytest.fixture(scope="module")
def curves(bench: BenchConfig) -> MagneticCurves:
    return build_curves(bench.magnetic)


def _magnet(bench: BenchConfig, x0: float, branch: str = "down", eps_nm: float = 0.0
            ) -> PreisachMagnet:
    mc = dataclasses.replace(bench.magnetic, initial_branch=branch, memory_epsilon_nm=eps_nm)
    return PreisachMagnet(build_curves(mc), mc, x0)


def test_branches_equal_thesis_polynomials_in_band(curves: MagneticCurves) -> None:
    xs = np.linspace(0.4, 4.5, 83)
    up = np.array([curves.f_up(x) for x in xs])
    down = np.array([curves.f_down(x) for x in xs])
    km = np.array([curves.k_motor(x) for x in xs])
    assert np.max(np.abs(up - np.polyval(UP, xs))) < 0.05
    assert np.max(np.abs(down - np.polyval(DOWN, xs))) < 0.05
    assert np.max(np.abs(km - np.polyval(KM, xs))) < 0.02


def test_extension_is_physical_on_full_travel(curves: MagneticCurves) -> None:
    xs = np.linspace(0.0, 10.5, 2101)
    up = np.array([curves.f_up(x) for x in xs])
    down = np.array([curves.f_down(x) for x in xs])
    km = np.array([curves.k_motor(x) for x in xs])
    assert np.all(up >= down - 1e-9)
    assert up[0] == pytest.approx(down[0], abs=1e-9)
    assert up[-1] == pytest.approx(down[-1], abs=1e-9)
    assert km.min() > 0.0
    # K_motor falls as the coil leaves the gap (section 2.5.1), monotonically above 4.5 mm
    beyond = km[xs >= 4.5]
    assert np.all(np.diff(beyond) < 0.0)
    # the printed polynomials (2.5), (2.6) would be far off above 5 mm: stays bounded
    assert np.abs(up).max() < 10 and np.abs(down).max() < 10


def test_landmark_forces_of_fig_2_4(curves: MagneticCurves) -> None:
    """Section 2.3.1 via (2.1): F_mag = p A - m g at the reported pressures."""
    f_612 = 0.612e5 * A_M2 - W_N
    f_613 = 0.613e5 * A_M2 - W_N
    xs = np.linspace(4.5, 10.5, 6001)
    up = np.array([curves.f_up(x) for x in xs])
    assert f_612 < up.max() < f_613           # smooth up to 0.612 bar, jump above
    assert xs[np.argmax(up)] == pytest.approx(6.345, abs=0.01)
    down = np.array([curves.f_down(x) for x in xs])
    f_568 = 0.568e5 * A_M2 - W_N
    f_569 = 0.569e5 * A_M2 - W_N
    i_min = int(np.argmin(np.where(xs > 8.0, down, np.inf)))
    assert f_568 < down[i_min] < f_569        # down branch drops at 0.568 bar
    assert xs[i_min] == pytest.approx(10.11, abs=0.05)


def test_closed_form_matches_brute_force_relays(bench: BenchConfig,
                                                curves: MagneticCurves) -> None:
    """Many 0/1 relays (alpha = C^-1(D(beta)), weight dD) vs the Everett closed form."""
    lo, hi = curves.x_lo_mm, curves.x_hi_mm
    n = 20000
    beta_edges = np.linspace(lo, hi, n + 1)
    d_edges = np.array([curves.d_of(b) for b in beta_edges])
    w = np.diff(d_edges)
    beta = 0.5 * (beta_edges[1:] + beta_edges[:-1])
    d_mid = np.array([curves.d_of(b) for b in beta])
    xg = np.linspace(lo, hi, 100001)
    cg = np.array([curves.c_of(x) for x in xg])
    alpha = np.interp(d_mid, cg, xg)
    assert np.all(w >= 0.0) and np.all(alpha >= beta - 1e-9)
    rng = np.random.default_rng(7)
    path = [3.0]
    for _ in range(120):
        target = float(np.clip(path[-1] + rng.normal(0.0, 1.5), lo, hi))
        path.extend(np.linspace(path[-1], target, 6)[1:].tolist())
    mag = _magnet(bench, path[0], "down")
    on = np.ones(n, dtype=bool)
    worst = 0.0
    for x in path:
        on[alpha <= x] = True
        on[beta >= x] = False
        mag.commit(x)
        worst = max(worst, abs(mag.hysteresis_n(x) - float(w[on].sum())))
    # discretisation error of the reference is about one relay weight per switching front
    assert worst < 3.0 * w.max() + 1e-6


def test_force_stays_between_branches(bench: BenchConfig, curves: MagneticCurves) -> None:
    rng = np.random.default_rng(3)
    mag = _magnet(bench, 5.0)
    x = 5.0
    for _ in range(3000):
        x = float(np.clip(x + rng.normal(0.0, 0.3), -0.5, 11.0))
        mag.commit(x)
        f, _ = mag.force(x)
        xc = min(max(x, 0.0), 10.5)
        assert curves.f_down(xc) - 1e-9 <= f <= curves.f_up(xc) + 1e-9


@pytest.mark.parametrize("start", [1.0, 3.0, 6.0])
def test_monotone_sweeps_converge_to_the_major_branches(bench: BenchConfig,
                                                        curves: MagneticCurves,
                                                        start: float) -> None:
    rng = np.random.default_rng(11)
    mag = _magnet(bench, start)
    x = start
    hist_max = start
    for _ in range(200):  # scramble the memory first
        x = float(np.clip(x + rng.normal(0.0, 0.2), 0.5, 9.5))
        hist_max = max(hist_max, x)
        mag.commit(x)
    width = max(curves.width_mm(b) for b in np.linspace(0.0, 10.5, 211))
    off_branch = 0.0
    x_end = x
    for x in np.linspace(x_end, 10.5, 4000):
        mag.commit(float(x))
        f = mag.force(float(x))[0]
        if x > hist_max + width:  # past the history's largest maximum and one relay width
            assert f == pytest.approx(curves.f_up(float(x)), abs=1e-9)
        else:
            off_branch = max(off_branch, curves.f_up(float(x)) - f)
    assert off_branch > 1e-3  # it really started inside the loop
    for x in np.linspace(10.5, 0.0, 4000):
        mag.commit(float(x))
        assert mag.force(float(x))[0] == pytest.approx(curves.f_down(float(x)), abs=1e-9)


def test_periodic_input_converges_to_a_persistent_loop(bench: BenchConfig) -> None:
    """Fig. 2.9: after the first cycle, every cycle retraces the same loop exactly."""
    mag = _magnet(bench, 4.5, "up")  # came up to 4.5 mm, above the loop
    t = np.linspace(0.0, 1.0, 400, endpoint=False)
    cycle = 3.0 + 0.8 * np.sin(2 * np.pi * t) + 0.3 * np.sin(6 * np.pi * t)
    loops = []
    for _ in range(4):
        out = []
        for x in cycle:
            mag.commit(float(x))
            out.append(mag.force(float(x))[0])
        loops.append(np.array(out))
    assert np.max(np.abs(loops[0] - loops[1])) > 1e-3     # the first cycle differs
    assert np.max(np.abs(loops[2] - loops[1])) < 1e-12
    assert np.max(np.abs(loops[3] - loops[2])) < 1e-12
    # and it is a loop: same x on the way up and down gives different forces
    assert np.ptp(loops[3]) > 0.1


def test_final_value_depends_on_input_history(bench: BenchConfig) -> None:
    """Fig. 2.8: the same end position reached via different histories: different force."""
    a = _magnet(bench, 2.0)
    b = _magnet(bench, 2.0)
    for x in np.linspace(2.0, 3.0, 50):
        a.commit(float(x))
    for x in list(np.linspace(2.0, 3.6, 50)) + list(np.linspace(3.6, 3.0, 50)):
        b.commit(float(x))
    fa, fb = a.force(3.0)[0], b.force(3.0)[0]
    assert abs(fa - fb) > 0.05


def test_wiping_out_of_inner_loops(bench: BenchConfig) -> None:
    a = _magnet(bench, 2.0)
    b = _magnet(bench, 2.0)
    for x in np.linspace(2.0, 4.0, 40):
        a.commit(float(x))
        b.commit(float(x))
    for x in [3.5, 3.8, 3.6, 3.7]:   # inner minor loops in b only
        for y in np.linspace(b.r, x, 10):
            b.commit(float(y))
    for x in np.linspace(3.7, 4.5, 40):
        b.commit(float(x))
    for x in np.linspace(4.0, 4.5, 20):
        a.commit(float(x))
    assert b.force(4.5)[0] == pytest.approx(a.force(4.5)[0], abs=1e-12)
    assert b.n_extrema == a.n_extrema


@pytest.mark.parametrize("x_op", [0.5, 1.0, 2.5, 2.555, 4.0, 5.0, 6.3, 8.0, 10.0])
def test_100nm_move_changes_force_by_less_than_1mN(bench: BenchConfig, x_op: float) -> None:
    rng = np.random.default_rng(int(x_op * 1000))
    mag = _magnet(bench, x_op)
    x = x_op
    for _ in range(100):
        x = float(np.clip(x + rng.normal(0.0, 0.1), 0.45, 10.4))
        mag.commit(x)
    for y in np.linspace(x, x_op, 50):
        mag.commit(float(y))
    f0 = mag.force(x_op)[0]
    for dx in (1e-4, -1e-4):  # 100 nm in mm, both directions, with and without commit
        assert abs(mag.force(x_op + dx)[0] - f0) < 1e-3
    mag.commit(x_op + 1e-4)
    mag.commit(x_op)
    assert abs(mag.force(x_op)[0] - f0) < 1e-3


def test_memory_is_capped_and_stays_between_branches(bench: BenchConfig,
                                                     curves: MagneticCurves) -> None:
    mag = _magnet(bench, 5.0)
    # a decaying oscillation creates ever more nested extrema
    for k in range(300):
        amp = 4.0 * 0.985**k
        mag.commit(5.0 + (amp if k % 2 == 0 else -amp))
    assert mag.n_extrema <= 2 * MAX_PAIRS + 1
    f, _ = mag.force(5.0)
    assert curves.f_down(5.0) - 1e-9 <= f <= curves.f_up(5.0) + 1e-9


def test_epsilon_ignores_tiny_reversals_without_changing_the_output(bench: BenchConfig) -> None:
    a = _magnet(bench, 2.0, eps_nm=1.0)
    for x in np.linspace(2.0, 3.0, 20):
        a.commit(float(x))
    n0 = a.n_extrema
    f_before = a.force(3.0)[0]
    a.commit(3.0 - 0.5e-6)  # 0.5 nm back: below epsilon, not registered
    assert a.n_extrema == n0
    assert a.force(3.0)[0] == pytest.approx(f_before, abs=1e-12)


def test_anchors_inside_band_or_crossing_branches_are_config_errors(
        bench: BenchConfig) -> None:
    from lau_platform.errors import ConfigError

    mc: MagneticConfig = bench.magnetic
    bad = dataclasses.replace(mc, up_anchor_f_n=tuple(f - 2.0 if 5 < x < 10 else f for x, f in
                                                       zip(mc.up_anchor_x_mm, mc.up_anchor_f_n,
                                                           strict=True)))
    with pytest.raises(ConfigError, match="F_up >= F_down") as info:
        build_curves(bad)
    assert info.value.key == "magnetic.up_anchor_f_n / magnetic.down_anchor_f_n"  # outside band
    # K_motor <= 0 outside the band: the K_motor anchors are named
    neg = dataclasses.replace(mc, kmotor_anchor_n_a=(*mc.kmotor_anchor_n_a[:-1], -0.5))
    with pytest.raises(ConfigError, match="K_motor > 0") as info:
        build_curves(neg)
    assert info.value.key == "magnetic.kmotor_anchor_n_a"
    # the printed (2.5)/(2.6) cross at 5.0 mm: a band reaching past it is the band's fault
    keep = [i for i, x in enumerate(mc.down_anchor_x_mm) if not 4.5 < x < 5.4]
    wide = dataclasses.replace(mc, poly_hi_mm=5.4,
                               down_anchor_x_mm=tuple(mc.down_anchor_x_mm[i] for i in keep),
                               down_anchor_f_n=tuple(mc.down_anchor_f_n[i] for i in keep))
    with pytest.raises(ConfigError, match="F_up >= F_down") as info:
        build_curves(wide)
    assert info.value.key == "magnetic.poly_hi_mm"
    xs = (*mc.kmotor_anchor_x_mm[:2], 3.0, *mc.kmotor_anchor_x_mm[2:])
    fs = (*mc.kmotor_anchor_n_a[:2], 3.2, *mc.kmotor_anchor_n_a[2:])
    with pytest.raises(ConfigError, match="outside the polynomial band") as info:
        build_curves(dataclasses.replace(mc, kmotor_anchor_x_mm=xs, kmotor_anchor_n_a=fs))
    assert info.value.key == "magnetic.kmotor_anchor_x_mm"


def test_configs_are_hashable_for_the_curve_cache(bench: BenchConfig) -> None:
    m = dataclasses.replace(bench.magnetic)
    assert hash(m) == hash(bench.magnetic)


def test_moved_memory_keeps_the_state_and_is_checked(bench: BenchConfig) -> None:
    mag = _magnet(bench, 2.0)
    for x in (3.0, 2.5, 2.8):
        mag.commit(x)
    f0 = mag.force(2.6)
    into = np.zeros((3, *mag.mem.shape))
    mag.move_memory(into[1])
    assert np.shares_memory(mag.mem, into[1])
    assert mag.force(2.6) == f0
    mag.commit(2.2)
    assert into[1, -1].any() and not into[0].any()
    with pytest.raises(ModelError):
        mag.move_memory(np.zeros(mag.mem.shape[::-1]))
