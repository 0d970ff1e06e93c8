"""Hysteretic magnetic force of the LAU and the position-dependent motor factor (sim side).

Block "F_magnetic" and "K_motor" of Fig. 2.3 / (2.28). Two parts:

**Branch curves.** The thesis gives the up and down branches of the magnetic force as 6th-order
polynomials (2.5), (2.6) and the motor factor as (2.15), x in mm. Their coefficients are
printed truncated to 4 decimals, so they are used only on ``[poly_lo_mm, poly_hi_mm]`` (0.4-4.5 mm);
outside, monotone piecewise cubics through the ``[magnetic]`` anchor points take over. The
anchors encode the characteristic-curve landmarks of section 2.3.1 / Fig. 2.4 (lift-off at
0.375 bar, the up branch's maximum of 6.333 N at 6.345 mm, the down branch's 4.949 N at
4.979 mm and its minimum near 10.11 mm) and make the branches merge at both travel ends. The
polynomial is sampled densely with its exact slopes; anchor slopes are PCHIP slopes
(Fritsch-Carlson), so the join is C1 and the extension adds no spurious extrema.

**Hysteresis.** F(x, history) = R(x) - H(x, history), with R a smooth reversible part and H a
Preisach operator (I. D. Mayergoyz, *Mathematical Models of Hysteresis*, Springer 1991,
ch. 1) built from 0/1 relays (on when x >= alpha, off when x <= beta, alpha >= beta) whose
non-negative density lies on the curve alpha = T(beta) = C^-1(D(beta)), with

    C(x) = R(x) - F_up(x),  D(x) = R(x) - F_down(x),  R'(x) = max(F_up', F_down', 0) + k_h.

C and D are increasing (slope >= k_h), C <= D because F_up >= F_down, and C = D = 0 at the
lower end. The Everett function is then closed-form, E(a, b) = max(0, C(a) - D(b)), and the
major ascending / descending branches are exactly F_up / F_down. The output is evaluated from
the memory of alternating dominant extrema (wiping-out property, Mayergoyz sec. 1.2):

    H = sum_j t_j + (current segment),  t_j = +E(s_j, s_{j-1}) (j odd, max)
                                               -E(s_{j-1}, s_j) (j even, min),  s_0 = x_lo.

Prefix sums P_j (= H at extremum s_j) make one evaluation O(1) except on push/pop.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numba
import numpy as np
from scipy.interpolate import CubicHermiteSpline, PchipInterpolator

from lau_platform import lau_model
from lau_platform.errors import ConfigError, ModelError
from lau_platform.params import ANCHOR_LISTS, MagneticConfig

#: Uniform table step (mm) of the curve tables.
TABLE_STEP_MM = 0.005
#: Spacing (mm) of the polynomial samples that the extension splines pass through.
POLY_SAMPLE_MM = 0.05
#: Memory cap: at most this many (max, min) pairs; beyond it the innermost pair is merged away.
MAX_PAIRS = 64
#: Bisection steps of the relay width: 2^-60 of the travel, below double precision.
_BISECT_STEPS = 60
#: Grid of the branch shape checks: 21001 points, 0.5 um over a 10.5 mm travel.
_CHECK_POINTS = 21001
#: Rounding slack (mm) when deciding whether a sample lies in the polynomial band.
_BAND_EPS_MM = 1e-12
#: Gauss-Legendre points per table interval for the integral R of R'.
_GAUSS_POINTS = 5


def _hermite_extension(
    coeffs: tuple[float, ...], lo: float, hi: float,
    ax: tuple[float, ...], af: tuple[float, ...],
) -> CubicHermiteSpline:
    """Polynomial on [lo, hi] joined C1 to PCHIP-sloped cubics through the anchors outside
    (``MagneticConfig.validate`` has checked that none lies inside the band)."""
    n = max(2, round((hi - lo) / POLY_SAMPLE_MM) + 1)
    xb = np.linspace(lo, hi, n)
    poly = np.array(coeffs)
    fb = np.polyval(poly, xb)
    keep = [(x, f) for x, f in zip(ax, af, strict=True) if not math.isclose(x, lo)
            and not math.isclose(x, hi)]
    xs = np.concatenate([xb, [x for x, _ in keep]])
    fs = np.concatenate([fb, [f for _, f in keep]])
    order = np.argsort(xs)
    xs, fs = xs[order], fs[order]
    slopes = PchipInterpolator(xs, fs).derivative()(xs)
    inband = (xs >= lo - _BAND_EPS_MM) & (xs <= hi + _BAND_EPS_MM)
    slopes[inband] = np.polyval(np.polyder(poly), xs[inband])
    return CubicHermiteSpline(xs, fs, slopes)


@dataclass(frozen=True)
class MagneticCurves:
    """Branch curves, motor factor and the Preisach tables for one ``MagneticConfig``.

    ``rows[i]`` holds cubic coefficients (in t = x_mm - i*h) of R, C, D, K_motor on interval i:
    ``(r0, r1, r2, r3, c0, c1, c2, c3, d0, d1, d2, d3, k0, k1, k2, k3)``; ``table`` is the same
    as a read-only (n, 16) float64 array for the compiled kernels.
    """

    x_lo_mm: float
    x_hi_mm: float
    h_mm: float
    n: int
    rows: tuple[tuple[float, ...], ...]
    total_n: float  # C(x_hi) = D(x_hi): total Preisach mass
    up: CubicHermiteSpline
    down: CubicHermiteSpline
    kmotor: CubicHermiteSpline
    k_h_n_per_mm: float
    table: np.ndarray = field(repr=False, compare=False)

    # --- pure-Python evaluation (table) --------------------------------------------------
    def _row(self, x_mm: float) -> tuple[tuple[float, ...], float]:
        x = min(max(x_mm, self.x_lo_mm), self.x_hi_mm) - self.x_lo_mm
        i = int(x / self.h_mm)
        if i >= self.n:
            i = self.n - 1
        return self.rows[i], x - i * self.h_mm

    def eval_all(self, x_mm: float) -> tuple[float, float, float, float]:
        """(R, C, D, K_motor) at x_mm (clipped to the travel), from the table."""
        row, t = self._row(x_mm)
        r = ((row[3] * t + row[2]) * t + row[1]) * t + row[0]
        c = ((row[7] * t + row[6]) * t + row[5]) * t + row[4]
        d = ((row[11] * t + row[10]) * t + row[9]) * t + row[8]
        k = ((row[15] * t + row[14]) * t + row[13]) * t + row[12]
        return r, c, d, k

    def f_up(self, x_mm: float) -> float:
        """Up branch F_up(x) in N (= R - C), table evaluation."""
        r, c, _, _ = self.eval_all(x_mm)
        return r - c

    def f_down(self, x_mm: float) -> float:
        """Down branch F_down(x) in N (= R - D), table evaluation."""
        r, _, d, _ = self.eval_all(x_mm)
        return r - d

    def k_motor(self, x_mm: float) -> float:
        """Motor factor K_motor(x) in N/A (extended (2.15)), table evaluation."""
        return self.eval_all(x_mm)[3]

    def c_of(self, x_mm: float) -> float:
        return self.eval_all(x_mm)[1]

    def d_of(self, x_mm: float) -> float:
        return self.eval_all(x_mm)[2]

    def width_mm(self, beta_mm: float) -> float:
        """Width T(beta) - beta of the relay at beta (mm); T = C^-1(D(beta))."""
        target = self.d_of(beta_mm)
        lo, hi = beta_mm, self.x_hi_mm
        if self.c_of(hi) <= target:
            return hi - beta_mm
        for _ in range(_BISECT_STEPS):
            mid = 0.5 * (lo + hi)
            if self.c_of(mid) < target:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi) - beta_mm


def _validate_branches(mc: MagneticConfig, up: CubicHermiteSpline,
                       down: CubicHermiteSpline, km: CubicHermiteSpline) -> tuple[float, float]:
    """Curve-shape checks on the built branches; returns the travel (lo, hi) in mm.

    The structural anchor checks (band sides, travel ends, limiter) are config validation
    (``MagneticConfig.validate``, ``params.check_travel_ends``); :func:`build_curves` re-runs
    the former for configs changed in code (``replace_path``), the end check below covers the
    latter without the contact table. A shape violation inside the polynomial band is the
    band's fault ((2.5) and (2.6) as printed cross at 5.0 mm), outside it the
    anchors'.
    """
    lo = mc.up_anchor_x_mm[0]
    hi = mc.up_anchor_x_mm[-1]
    ends = {k: getattr(mc, k)[-1] for k in ANCHOR_LISTS}
    if len(set(ends.values())) != 1:
        raise ConfigError("magnetic.*_anchor_x_mm", "the same last anchor (the travel end "
                          "contact.limiter_mm) in all three lists", ends)

    xs_band = np.linspace(lo, hi, _CHECK_POINTS)
    in_band = (xs_band >= mc.poly_lo_mm) & (xs_band <= mc.poly_hi_mm)

    def blame(bad: np.ndarray, score: np.ndarray, outside_key: str) -> tuple[str, float]:
        """Key and position of a violation: inside the band the band edge nearer to it is
        named (the polynomials are fixed), outside it the anchors."""
        if (bad & in_band).any():
            x = float(xs_band[bad & in_band][np.argmin(score[bad & in_band])])
            mid = 0.5 * (mc.poly_lo_mm + mc.poly_hi_mm)
            return ("magnetic.poly_hi_mm" if x > mid else "magnetic.poly_lo_mm"), x
        return outside_key, float(xs_band[np.argmin(score)])

    for end in (lo, hi):
        fu, fd = float(up(end)), float(down(end))
        if abs(fu - fd) > 1e-9:
            raise ConfigError("magnetic.up_anchor_f_n / magnetic.down_anchor_f_n",
                              f"branches that merge at the travel end {end:g} mm (F_up = "
                              f"{fu:g} N there)", fd)
    gap = up(xs_band) - down(xs_band)
    if gap.min() < -1e-9:
        key, x_bad = blame(gap < -1e-9, gap, "magnetic.up_anchor_f_n / magnetic.down_anchor_f_n")
        raise ConfigError(key, f"branches with F_up >= F_down everywhere (violated at "
                          f"{x_bad:.3f} mm)", f"F_up - F_down = {gap.min():.4f} N")
    kv = km(xs_band)
    if kv.min() <= 0.0:
        key, x_bad = blame(kv <= 0.0, kv, "magnetic.kmotor_anchor_n_a")
        raise ConfigError(key, "K_motor > 0 everywhere",
                          f"min {kv.min():.4f} N/A at {x_bad:.3f} mm")
    return lo, hi


def _hermite_rows(f: np.ndarray, df: np.ndarray, h: float) -> np.ndarray:
    """Per-interval cubic coefficients (c0..c3 in t) of the Hermite interpolant of (f, df)."""
    f0, f1, d0, d1 = f[:-1], f[1:], df[:-1], df[1:]
    c2 = (3.0 * (f1 - f0) / h - 2.0 * d0 - d1) / h  # cubic Hermite basis on [0, h]
    c3 = (d0 + d1 - 2.0 * (f1 - f0) / h) / (h * h)
    return np.stack([f0, d0, c2, c3], axis=1)


@functools.lru_cache(maxsize=8)  # the few magnetic configs of one process
def build_curves(mc: MagneticConfig) -> MagneticCurves:
    """Build (and cache) the branch splines and the Preisach tables for ``mc``."""
    mc.validate("magnetic", None)   # again: a config changed in code skipped the load checks
    lo_b, hi_b = mc.poly_lo_mm, mc.poly_hi_mm
    up = _hermite_extension(lau_model.F_UP_COEFFS, lo_b, hi_b, mc.up_anchor_x_mm,
                            mc.up_anchor_f_n)
    down = _hermite_extension(lau_model.F_DOWN_COEFFS, lo_b, hi_b, mc.down_anchor_x_mm,
                              mc.down_anchor_f_n)
    km = _hermite_extension(lau_model.K_MOTOR_COEFFS, lo_b, hi_b, mc.kmotor_anchor_x_mm,
                            mc.kmotor_anchor_n_a)
    lo, hi = _validate_branches(mc, up, down, km)
    n = max(1, round((hi - lo) / TABLE_STEP_MM))
    h = (hi - lo) / n
    xg = lo + h * np.arange(n + 1)
    k_h = mc.hysteron_stiffness_n_per_mm

    def r_prime(x: np.ndarray) -> np.ndarray:
        return np.maximum(np.maximum(up.derivative()(x), down.derivative()(x)), 0.0) + k_h

    # R by Gauss-Legendre per interval (R' is piecewise smooth, kinks are harmless).
    gx, gw = np.polynomial.legendre.leggauss(_GAUSS_POINTS)
    mids = 0.5 * (xg[:-1] + xg[1:])
    pts = mids[:, None] + 0.5 * h * gx[None, :]
    incr = (r_prime(pts) * gw[None, :]).sum(axis=1) * 0.5 * h
    r0 = float(up(lo))
    rg = r0 + np.concatenate([[0.0], np.cumsum(incr)])
    drg = r_prime(xg)
    fu, dfu = up(xg), up.derivative()(xg)
    fd, dfd = down(xg), down.derivative()(xg)
    rr = _hermite_rows(rg, drg, h)
    cr = rr - _hermite_rows(fu, dfu, h)
    dr = rr - _hermite_rows(fd, dfd, h)
    kr = _hermite_rows(km(xg), km.derivative()(xg), h)
    table = np.concatenate([rr, cr, dr, kr], axis=1)
    rows = tuple(tuple(float(v) for v in row) for row in table)
    total = float(rg[-1] - fu[-1])
    table = np.ascontiguousarray(table, dtype=np.float64)
    table.setflags(write=False)  # shared by every magnet of this config (cached)
    return MagneticCurves(lo, hi, h, n, rows, total, up, down, km, k_h, table)


# The memory of one magnet lives in one float64 array ``mem`` of shape (5, MEM_COLUMNS), so that
# the compiled kernels below read and update it in place: rows _S, _C, _D, _P hold the stack of
# extrema (columns 0 .. top: s, C(s), D(s), H at s), the row _SC its scalars.
_S, _C, _D, _P, _SC = 0, 1, 2, 3, 4
# scalar row: travel ends (mm), table step and its inverse, last table row, epsilon (mm), then
# the registered direction (1 up, 0 down), the running extremum r, C(r), D(r), the stack top.
_LO, _HI, _INV_H, _H, _IMAX, _EPS, _UP, _R, _CR, _DR, _TOP = range(11)
#: Columns of ``mem``: the lower saturation and MAX_PAIRS (max, min) pairs (at least the scalars).
MEM_COLUMNS = max(2 * MAX_PAIRS + 1, _TOP + 1)
#: Rows of ``mem``: the four stack rows and the scalar row.
MEM_ROWS = _SC + 1


@numba.njit(cache=True)
def preisach_eval(table: np.ndarray, mem: np.ndarray, x_mm: float
                  ) -> tuple[float, float, float]:
    """(F_magnetic [N], K_motor [N/A], H [N]) at a trial position; the memory is unchanged.

    F = R(x) - H(x, history) of the module doc, with the Everett closed form
    E(a, b) = max(0, C(a) - D(b)) along the registered extrema (wiping-out property). The
    position is clipped to the travel (the operator saturates at both ends). This is the hot
    path of the plant (called at every RK4 stage), hence written out in full.
    """
    sc = mem[_SC]
    lo = sc[_LO]
    hi = sc[_HI]
    x = lo if x_mm < lo else (hi if x_mm > hi else x_mm)
    xl = x - lo
    i = int(xl * sc[_INV_H])
    imax = int(sc[_IMAX])
    if i > imax:
        i = imax
    t = xl - i * sc[_H]
    row = table[i]
    rx = ((row[3] * t + row[2]) * t + row[1]) * t + row[0]
    kx = ((row[15] * t + row[14]) * t + row[13]) * t + row[12]
    s, cs, ds, p = mem[_S], mem[_C], mem[_D], mem[_P]
    top = int(sc[_TOP])
    r = sc[_R]
    if sc[_UP] != 0.0:
        if x >= r:
            cx = ((row[7] * t + row[6]) * t + row[5]) * t + row[4]
            while top >= 2 and x > s[top - 1]:
                top -= 2
            e = cx - ds[top]
            h = p[top] + (e if e > 0.0 else 0.0)
        else:
            dx = ((row[11] * t + row[10]) * t + row[9]) * t + row[8]
            e = sc[_CR] - ds[top]
            base = p[top] + (e if e > 0.0 else 0.0)
            # trial reversal at r; wipe-out of minima that x passes below
            if top >= 1 and x < s[top]:
                top -= 1  # now s[top] is a maximum; walk down the stack
                while top >= 2 and x < s[top - 1]:
                    top -= 2
                e = cs[top] - dx
                h = p[top] - (e if e > 0.0 else 0.0)
            else:
                e = sc[_CR] - dx
                h = base - (e if e > 0.0 else 0.0)
    else:
        if x <= r:
            dx = ((row[11] * t + row[10]) * t + row[9]) * t + row[8]
            while top >= 2 and x < s[top - 1]:
                top -= 2
            e = cs[top] - dx
            h = p[top] - (e if e > 0.0 else 0.0)
        else:
            cx = ((row[7] * t + row[6]) * t + row[5]) * t + row[4]
            e = cs[top] - sc[_DR]
            base = p[top] - (e if e > 0.0 else 0.0)
            if x > s[top]:
                top -= 1  # s[top] is a minimum
                while top >= 2 and x > s[top - 1]:
                    top -= 2
                e = cx - ds[top]
                h = p[top] + (e if e > 0.0 else 0.0)
            else:
                e = cx - sc[_DR]
                h = base + (e if e > 0.0 else 0.0)
    return rx - h, kx, h


@numba.njit(cache=True)
def preisach_force(table: np.ndarray, mem: np.ndarray, x_mm: float) -> tuple[float, float]:
    """(F_magnetic [N], K_motor [N/A]) of :func:`preisach_eval`."""
    f, k, _ = preisach_eval(table, mem, x_mm)
    return f, k


@numba.njit(cache=True)
def _set_r(table: np.ndarray, sc: np.ndarray, x: float) -> None:
    """Running extremum r = x, with C(r) and D(r) from the table."""
    xl = x - sc[_LO]
    i = int(xl / sc[_H])
    imax = int(sc[_IMAX])
    if i > imax:
        i = imax
    t = xl - i * sc[_H]
    row = table[i]
    sc[_R] = x
    sc[_CR] = ((row[7] * t + row[6]) * t + row[5]) * t + row[4]
    sc[_DR] = ((row[11] * t + row[10]) * t + row[9]) * t + row[8]


@numba.njit(cache=True)
def _push(mem: np.ndarray, x: float, c: float, d: float, h_at: float) -> None:
    """Register the extremum x (C, D and H there) on top of the stack."""
    sc = mem[_SC]
    top = int(sc[_TOP])
    if top >= 2 * MAX_PAIRS:
        # Merge away the innermost (most recent, smallest) pair: the new extremum then
        # follows the extremum before it; H is recomputed from there (documented error).
        top -= 2
        if sc[_UP] != 0.0:
            e = c - mem[_D, top]
            h_at = mem[_P, top] + (e if e > 0.0 else 0.0)
        else:
            e = mem[_C, top] - d
            h_at = mem[_P, top] - (e if e > 0.0 else 0.0)
    top += 1
    mem[_S, top] = x
    mem[_C, top] = c
    mem[_D, top] = d
    mem[_P, top] = h_at
    sc[_TOP] = top


@numba.njit(cache=True)
def _wipe_out(mem: np.ndarray, x: float, rising: bool) -> None:
    """Delete the (max, min) pairs whose older extremum ``x`` has passed (deletion rule): a
    stack top >= 2 holds its base and at least one pair."""
    sc = mem[_SC]
    s = mem[_S]
    top = int(sc[_TOP])
    if rising:
        while top >= 2 and x > s[top - 1]:
            top -= 2
    else:
        while top >= 2 and x < s[top - 1]:
            top -= 2
    sc[_TOP] = top


@numba.njit(cache=True)
def preisach_commit(table: np.ndarray, mem: np.ndarray, x_mm: float) -> None:
    """Accept position ``x_mm`` (end of a sub-step) into the memory (clipped to the travel).

    A reversal is registered only after the input moved back by more than epsilon; a NaN
    position changes nothing (the callers check for it).
    """
    sc = mem[_SC]
    lo = sc[_LO]
    hi = sc[_HI]
    x = lo if x_mm < lo else (hi if x_mm > hi else x_mm)
    r = sc[_R]
    top = int(sc[_TOP])
    if sc[_UP] != 0.0:
        if x >= r:
            _set_r(table, sc, x)
            _wipe_out(mem, x, True)
        elif x < r - sc[_EPS]:
            e = sc[_CR] - mem[_D, top]
            _push(mem, r, sc[_CR], sc[_DR], mem[_P, top] + (e if e > 0.0 else 0.0))
            sc[_UP] = 0.0
            _set_r(table, sc, x)
            _wipe_out(mem, x, False)
    else:
        if x <= r:
            _set_r(table, sc, x)
            _wipe_out(mem, x, False)
        elif x > r + sc[_EPS]:
            e = mem[_C, top] - sc[_DR]
            _push(mem, r, sc[_CR], sc[_DR], mem[_P, top] - (e if e > 0.0 else 0.0))
            sc[_UP] = 1.0
            _set_r(table, sc, x)
            _wipe_out(mem, x, True)


class PreisachMagnet:
    """History state of the magnetic force: the Preisach memory of alternating extrema.

    ``force(x_mm)`` evaluates (F_magnetic [N], K_motor [N/A]) for a trial position without
    changing the memory (used at RK4 stages); ``commit(x_mm)`` accepts a position (end of a
    sub-step) and updates the memory. Positions are clipped to the travel [x_lo, x_hi] (the
    operator saturates there). A reversal is registered only after the input moved back by
    more than ``memory_epsilon_nm``; until then the exact trial-reversal value is returned,
    so the output is continuous in x.

    The memory is the array :attr:`mem` (layout above), evaluated and updated by the compiled
    kernels :func:`preisach_eval` and :func:`preisach_commit`; compiled plant code calls them
    with :attr:`table` and :attr:`mem` directly.
    """

    __slots__ = ("curves", "mem", "table")

    def __init__(self, curves: MagneticCurves, mc: MagneticConfig, x0_mm: float) -> None:
        self.curves = curves
        self.table = curves.table
        lo, hi = curves.x_lo_mm, curves.x_hi_mm
        mem = np.zeros((MEM_ROWS, MEM_COLUMNS))
        sc = mem[_SC]
        sc[_LO], sc[_HI], sc[_INV_H], sc[_H] = lo, hi, 1.0 / curves.h_mm, curves.h_mm
        sc[_IMAX] = curves.n - 1
        sc[_EPS] = mc.memory_epsilon_nm * 1e-6
        self.mem = mem
        x0 = min(max(x0_mm, lo), hi)
        _, c_lo, d_lo, _ = curves.eval_all(lo)
        # column 0: the lower saturation, H = 0 there
        mem[_S, 0], mem[_C, 0], mem[_D, 0], mem[_P, 0] = lo, c_lo, d_lo, 0.0
        if mc.initial_branch == "down":
            # as if the mover came down from the top: one maximum at the upper saturation
            _, c_hi, d_hi, _ = curves.eval_all(hi)
            mem[_S, 1], mem[_C, 1], mem[_D, 1] = hi, c_hi, d_hi
            mem[_P, 1] = max(0.0, c_hi - d_lo)
            sc[_TOP] = 1.0
            sc[_UP] = 0.0
        else:
            sc[_UP] = 1.0
        _set_r(self.table, sc, float(mem[_S, int(sc[_TOP])]))
        self.commit(x0)

    # ------------------------------------------------------------------------------------
    @property
    def ascending(self) -> bool:
        """True while the current input segment is (registered as) increasing."""
        return bool(self.mem[_SC, _UP] != 0.0)

    @property
    def n_extrema(self) -> int:
        """Number of registered extrema in the memory (excluding the lower saturation)."""
        return int(self.mem[_SC, _TOP])

    @property
    def r(self) -> float:
        """The running extremum of the current input segment (mm)."""
        return float(self.mem[_SC, _R])

    def force(self, x_mm: float) -> tuple[float, float]:
        """(F_magnetic [N], K_motor [N/A]) at a trial position; the memory is unchanged."""
        return preisach_force(self.table, self.mem, x_mm)

    def evaluate(self, x_mm: float) -> tuple[float, float, float]:
        """(F_magnetic [N], K_motor [N/A], H [N]) at a trial position, in one evaluation."""
        return preisach_eval(self.table, self.mem, x_mm)

    def hysteresis_n(self, x_mm: float) -> float:
        """The Preisach output H(x) in N (F = R - H) at a trial position."""
        return float(preisach_eval(self.table, self.mem, x_mm)[2])

    def commit(self, x_mm: float) -> None:
        """Accept position ``x_mm`` (end of a sub-step) into the memory."""
        if x_mm != x_mm:
            raise ModelError("magnetic force: position must be a number, got NaN")
        preisach_commit(self.table, self.mem, x_mm)

    def move_memory(self, into: np.ndarray) -> None:
        """Keep the memory in ``into`` from now on (a float64 C-contiguous array of the shape
        of :attr:`mem`, e.g. one row of a platform's stacked memories, which its compiled
        kernel updates in place): the state is copied there and :attr:`mem` becomes it."""
        if (into.shape != self.mem.shape or into.dtype != np.float64
                or not into.flags.c_contiguous or not into.flags.writeable):
            raise ModelError(f"magnetic memory: expected a writeable C-contiguous float64 "
                             f"array of shape {self.mem.shape}, got {into.dtype} "
                             f"{into.shape}")
        into[...] = self.mem
        self.mem = into
