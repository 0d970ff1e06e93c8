"""``LauPlant``: one simulated LAU on the thesis test bench (Fig. 2.1 / 2.3, eq. (2.28)).

Signal chain per sample Ts (everything held constant over the sample by the DACs):

    ActuatorCommand -> DAC (16 bit, clipped) -> G_pneumatic (2.16) + d_p (2.18) -> p A
                                             -> G_current (2.19) -> K_motor(x) I
    -> mechanics (2.28) with hysteretic F_magnetic and end-stop contact
    -> interferometer (0.3955 nm, noise, count loss), encoder (1 um), pressure sensor

Integration: the linear actuators are discretised exactly (ZOH) and evaluated at the RK4 stage
times; the mechanics use ``substeps`` RK4 steps per sample; the Preisach memory is committed
after every sub-step. One compiled kernel (:func:`integrate_sample`) does the whole sample's
stage outputs, RK4 steps and commits; :func:`plant_sample` wraps it with the DAC latch
(:func:`latch`) and the end-of-sample advance of the actuators, the disturbance and the
interferometer (:func:`finish`), so that a step is one compiled call. The unit's state is one
float64 row (layout ``_X`` .. below: mover, actuator states, latched inputs, then the
disturbance's and the interferometer's own states, ``sim.disturbance``, ``sim.sensors``) and its
constants another (``_C*``); the platform stacks the units' rows for its own kernel. The seeded
streams stay numpy Generators: the kernels use blocks of their draws, Python refills a block
when the kernel reports it used up (the same draws in the same order). The plant applies a
command in the sample it is given (the runtime, not the plant, implements
``simulation.actuation_delay_ticks``). It imports nothing from ``agents/``: inputs are
setpoints, outputs are sensor readings, the truth is for analysis only.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numba
import numpy as np

from lau_platform.errors import ModelError, UsageError
from lau_platform.params import BAR_TO_PA, BenchConfig
from lau_platform.rng import child_rng
from lau_platform.signals import (
    BENCH_TRUTH,
    SENSOR_SIGNALS,
    ActuatorCommand,
    Schema,
    SensorFrame,
)
from sim.contact import contact_force_n
from sim.current import current_zoh
from sim.dac import Dac, dac_quantise
from sim.disturbance import (
    DIST_CONST_SIZE,
    DIST_STATE_SIZE,
    PressureDisturbance,
    disturbance_advance,
    disturbance_value,
)
from sim.lau_dynamics import MechParams, rk4_substep
from sim.magnetic import PreisachMagnet, build_curves, preisach_commit, preisach_force
from sim.pneumatic import pneumatic_zoh
from sim.sensors import (
    IFM_CONST_SIZE,
    IFM_FAULT,
    IFM_STATE_SIZE,
    Interferometer,
    encoder_read,
    ifm_advance,
    ifm_read,
)

#: Fixed-point iteration of the rest position on the O-ring: at most this many steps, done
#: once a step moves less than _REST_TOL_M (the O-ring is stiff: a few steps suffice).
_REST_ITERATIONS = 50
_REST_TOL_M = 1e-15

#: A unit's state row: position m, speed m/s, pneumatic state [p bar, dp/dt bar/s], coil
#: current A, latched pressure / current setpoints (DAC outputs), d_p of the sample (bar), open
#: coil (1.0 / 0.0), the position a diverged sample reached; then the disturbance's and the
#: interferometer's states.
_X, _V, _Z1, _Z2, _I, _UP, _UI, _DP, _COIL, _XBAD = range(10)
_DIST = _XBAD + 1
_IFM = _DIST + DIST_STATE_SIZE
#: Entries of a unit's state row (:attr:`LauPlant.sample_state`).
STATE_SIZE = _IFM + IFM_STATE_SIZE
#: A unit's constants row: :meth:`MechParams.hot_array` first (what ``rk4_substep`` reads as
#: ``hot``), then the DACs' (lo, LSB, 1/LSB, top) for pressure and current, the full-sample ZOH
#: of (2.16) (a11, a12, a21, a22, b1, b2) and of (2.19) (phi, gamma), Ts, the sub-step, the
#: area (m^2), the encoder count (um); then the disturbance's and the interferometer's
#: constants, then the stage table (rows of :func:`integrate_sample`'s ``stage``, flattened).
_HOT_SIZE = 12
#: The unit's spread inside ``hot``: K_motor factor, F_magnetic offset (N).
_HOT_K_SCALE, _HOT_F_OFFSET = 10, 11
(_CPLO, _CPLSB, _CPINV, _CPTOP, _CILO, _CILSB, _CIINV, _CITOP, _CA11, _CA12, _CA21, _CA22,
 _CB1, _CB2, _CPHI, _CGAM, _CTS, _CH, _CAREA, _CENC) = range(_HOT_SIZE, _HOT_SIZE + 20)
_CDIST = _CENC + 1
_CIFM = _CDIST + DIST_CONST_SIZE
_CSTAGE = _CIFM + IFM_CONST_SIZE
#: Columns of the stage table (phi11, phi12, gamma1, e^(-a tau), gamma).
_STAGE_COLUMNS = 5
#: Kernel status: 0 done; a non-finite pressure / current command (nothing latched); a
#: diverged integration (latched, not finished); bits for a used-up block of draws.
_BAD_PRESSURE, _BAD_CURRENT, _DIVERGED = 1, 2, 3
_ERROR_MASK = 3
_REFILL_DIST, _REFILL_IFM = 4, 8


@numba.njit(cache=True)
def integrate_sample(x_m: float, v_m_s: float, h_s: float, z1: float, z2: float, i0: float,
                     u_p: float, u_i: float, dp: float, stage: np.ndarray, hot: np.ndarray,
                     table: np.ndarray, mem: np.ndarray) -> tuple[float, float]:
    """The mechanics over one sample: ``(x_m, v_m_s)`` at its end (compiled).

    Row j of ``stage`` gives the exact ZOH actuator outputs at stage time tau_j (module doc):
    chamber pressure p = phi11 z1 + phi12 z2 + gamma1 u_p + d_p of (2.16), (2.18) and coil current
    i = e^(-a tau) i0 + gamma u_i of (2.19), as columns (phi11, phi12, gamma1, e^(-a tau),
    gamma). Each sub-step is one :func:`sim.lau_dynamics.rk4_substep` of (2.28) and a commit of
    the reached position into the magnet's memory ``mem``. A NaN position commits nothing (the
    caller's divergence check reports it).
    """
    n = (stage.shape[0] - 1) // 2
    p0 = stage[0, 0] * z1 + stage[0, 1] * z2 + stage[0, 2] * u_p + dp
    c0 = stage[0, 3] * i0 + stage[0, 4] * u_i
    x, v = x_m, v_m_s
    for s in range(n):
        jm, j1 = 2 * s + 1, 2 * s + 2
        pm = stage[jm, 0] * z1 + stage[jm, 1] * z2 + stage[jm, 2] * u_p + dp
        p1 = stage[j1, 0] * z1 + stage[j1, 1] * z2 + stage[j1, 2] * u_p + dp
        cm = stage[jm, 3] * i0 + stage[jm, 4] * u_i
        c1 = stage[j1, 3] * i0 + stage[j1, 4] * u_i
        x, v = rk4_substep(x, v, h_s, p0, pm, p1, c0, cm, c1, hot, table, mem)
        preisach_commit(table, mem, x * 1e3)
        p0, c0 = p1, c1
    return x, v


@numba.njit(cache=True)
def latch(st: np.ndarray, c: np.ndarray, pressure_bar: float, current_ma: float) -> int:
    """Latch a command through the DACs into the state row ``st`` (compiled): the pressure and
    current setpoints held over this sample, and d_p (2.18) of this sample (the state advanced
    at the end of the last one, scaled by the setpoint). An open coil latches 0 A and loses its
    current at once. Returns 0, or the status of a non-finite command (nothing latched)."""
    u_p = dac_quantise(pressure_bar, c[_CPLO], c[_CPLSB], c[_CPINV], c[_CPTOP])
    if u_p != u_p:
        return _BAD_PRESSURE
    fault = st[_COIL] != 0.0
    u_i = 0.0
    if not fault:
        u_i = dac_quantise(current_ma * 1e-3, c[_CILO], c[_CILSB], c[_CIINV], c[_CITOP])
        if u_i != u_i:
            return _BAD_CURRENT
    else:
        st[_I] = 0.0
    if u_p != st[_UP]:
        st[_DP] = disturbance_value(st[_DIST:_IFM], c[_CDIST:_CIFM], u_p)
    st[_UP] = u_p
    st[_UI] = u_i
    return 0


@numba.njit(cache=True)
def finish(st: np.ndarray, c: np.ndarray, x_m: float, v_m_s: float) -> int:
    """End the sample with the mover at ``(x_m, v_m_s)`` (compiled): the full-sample ZOH of the
    pneumatics (2.16) and the current (2.19) with the latched setpoints, the disturbance's next
    d_p (2.18), the interferometer's count loss and next noise. Returns the refill bits of the
    blocks of draws it used up."""
    st[_X] = x_m
    st[_V] = v_m_s
    z1, z2, u_p = st[_Z1], st[_Z2], st[_UP]
    st[_Z1] = c[_CA11] * z1 + c[_CA12] * z2 + c[_CB1] * u_p
    st[_Z2] = c[_CA21] * z1 + c[_CA22] * z2 + c[_CB2] * u_p
    st[_I] = c[_CPHI] * st[_I] + c[_CGAM] * st[_UI]
    dist, dc = st[_DIST:_IFM], c[_CDIST:_CIFM]
    flags = _REFILL_DIST if disturbance_advance(dist, dc) else 0
    st[_DP] = disturbance_value(dist, dc, u_p)
    if ifm_advance(st[_IFM:], c[_CIFM:_CSTAGE], v_m_s, c[_CTS]):
        flags |= _REFILL_IFM
    return flags


@numba.njit(cache=True)
def stage_table(c: np.ndarray) -> np.ndarray:
    """The stage table of :func:`integrate_sample` inside the constants row ``c`` (a view)."""
    return c[_CSTAGE:].reshape(((c.shape[0] - _CSTAGE) // _STAGE_COLUMNS, _STAGE_COLUMNS))


@numba.njit(cache=True)
def plant_sample(st: np.ndarray, c: np.ndarray, table: np.ndarray, mem: np.ndarray,
                 pressure_bar: float, current_ma: float) -> int:
    """One sample of the unit on the bench (compiled): :func:`latch` the command,
    :func:`integrate_sample` the mechanics (2.28), :func:`finish` the sample. Returns 0, an
    error status (a diverged position is kept in the row, the sample is not finished) or the
    refill bits of :func:`finish`."""
    status = latch(st, c, pressure_bar, current_ma)
    if status != 0:
        return status
    x, v = integrate_sample(st[_X], st[_V], c[_CH], st[_Z1], st[_Z2], st[_I], st[_UP],
                            st[_UI], st[_DP], stage_table(c), c, table, mem)
    if not (abs(x) < 1.0):  # NaN or a runaway: never silently continue
        st[_XBAD] = x
        return _DIVERGED
    return finish(st, c, x, v)


@numba.njit(cache=True)
def latched_inputs(st: np.ndarray, out: np.ndarray) -> None:
    """The latched sample's actuator inputs (z1, z2, i0, u_p, u_i, d_p) of the state row ``st``
    into ``out`` (the form of :meth:`LauPlant.begin_sample_inputs`, compiled): the row keeps
    them in that order from ``_Z1`` on."""
    for k in range(6):
        out[k] = st[_Z1 + k]


@numba.njit(cache=True)
def readings(st: np.ndarray, c: np.ndarray, tick: int) -> tuple[float, bool, float, float]:
    """The unit's sensors at sample ``tick`` (compiled): interferometer reading (nm) and its
    fault flag, encoder reading (um), pressure-sensor reading p = z1 + d_p (bar, (2.18))."""
    x = st[_X]
    ifm = st[_IFM:]
    return (ifm_read(ifm, c[_CIFM:_CSTAGE], x, tick * c[_CTS]), ifm[IFM_FAULT] != 0.0,
            encoder_read(x, c[_CENC]), st[_Z1] + st[_DP])


@numba.njit(cache=True)
def coil_open(st: np.ndarray) -> bool:
    """True while the unit of state row ``st`` has an open coil (compiled)."""
    return st[_COIL] != 0.0


@numba.njit(cache=True)
def bench_truth(st: np.ndarray, c: np.ndarray, table: np.ndarray, mem: np.ndarray
                ) -> tuple[float, float, float, float, float, float]:
    """(x_m, v_m_s, p_bar, i_a, f_mag_n, f_coil_n) of :class:`PlantTruth` now, in the order of
    :data:`lau_platform.signals.BENCH_TRUTH` (compiled): F_magnetic and K_motor with the unit's
    spread, p = z1 + d_p (2.18), F_coil = K_motor I."""
    x, i = st[_X], st[_I]
    f_raw, k_raw = preisach_force(table, mem, x * 1e3)
    return (x, st[_V], st[_Z1] + st[_DP], i, f_raw + c[_HOT_F_OFFSET],
            k_raw * c[_HOT_K_SCALE] * i)


@numba.njit(cache=True)
def unit_state(st: np.ndarray, c: np.ndarray) -> tuple[float, float, float, float]:
    """(position m, speed m/s, pneumatic force (p bar * 1e5) * A N, coil current A) now."""
    return st[_X], st[_V], (st[_Z1] + st[_DP]) * BAR_TO_PA * c[_CAREA], st[_I]


class PlantTruth(NamedTuple):
    """True state of the plant at time ``t_s`` = tick * Ts (for analysis, never for control).

    A named tuple, as :class:`~lau_platform.signals.SensorFrame`: a recorded run builds one
    per tick.
    """

    t_s: float
    x_m: float                # position (0 = at rest on the O-ring at 0 bar)
    v_m_s: float              # speed
    p_bar: float              # chamber pressure, incl. d_p (2.18)
    dp_bar: float             # pressure disturbance d_p
    i_a: float                # coil current
    f_mag_n: float            # magnetic force (acts downward in (2.28))
    f_coil_n: float           # K_motor(x) * I
    f_contact_n: float        # O-ring (>= 0) / limiter (<= 0) force, upward positive
    k_motor_n_a: float        # motor factor at x
    pressure_set_bar: float   # DAC output of the last pressure command
    current_set_a: float      # DAC output of the last current command
    hyst_h_n: float           # Preisach output H (F_mag = R(x) - H)
    hyst_ascending: bool      # True while the registered input segment is increasing
    hyst_extrema: int         # registered extrema in the Preisach memory
    ifm_lost_nm: float        # interferometer error from lost counts (reading - truth)


class LauPlant:
    """One LAU: setpoints in (:meth:`step`), sensor readings out (:meth:`measure`)."""

    def __init__(self, cfg: BenchConfig, *, unit: str = "unit0", seed: int | None = None,
                 x0_mm: float | None = None, k_motor_scale: float = 1.0,
                 f_mag_offset_n: float = 0.0) -> None:
        self.cfg = cfg
        self.unit = unit
        self.seed = cfg.meta.seed if seed is None else int(seed)
        sim = cfg.simulation
        self.ts_s: float = sim.ts_s
        self.tick: int = 0
        n = sim.substeps
        self._n = n
        self._h = sim.ts_s / n
        self._mp = MechParams.from_config(cfg)
        self._pz = pneumatic_zoh(cfg.pneumatic, sim.ts_s, n)
        self._cz = current_zoh(cfg.current, sim.ts_s, n)
        self._p_stage = self._pz.stage
        self._c_stage = self._cz.stage
        # the same, side by side, for the compiled sample (columns as in integrate_sample)
        self._stage = np.array([(*ps, *cs) for ps, cs in zip(self._p_stage, self._c_stage,
                                                             strict=True)], dtype=np.float64)
        self._dac_p = Dac(cfg.dac.pressure_bar, "ActuatorCommand.pressure_bar")
        self._dac_i = Dac(cfg.dac.current_a, "ActuatorCommand.current_ma")
        self._curves = build_curves(cfg.magnetic)
        self._dist = PressureDisturbance(cfg.pressure_disturbance, sim.ts_s,
                                         child_rng(self.seed, unit, "pressure_disturbance"))
        self._ifm = Interferometer(cfg.interferometer,
                                   child_rng(self.seed, unit, "interferometer"))
        x0 = self._initial_position_m(x0_mm)
        self._mag = PreisachMagnet(self._curves, cfg.magnetic, x0 * 1e3)
        self._k_scale = float(k_motor_scale)
        self._f_off = float(f_mag_offset_n)
        self.mag_force = self._spread_force()
        self.mech = self._mp
        self._hot = self._mp.hot_array(self._k_scale, self._f_off)
        # the state row (actuator states, setpoints and d_p start at 0) and the constants row
        self._st = np.zeros(STATE_SIZE)
        self._st[_X] = x0
        self._dist.bind(self._st[_DIST:_IFM])
        self._ifm.bind(self._st[_IFM:])
        self._c = self._constants()
        #: the raw (spread-free) magnet for hot loops that apply the spread themselves (the
        #: compiled kernel bound to this magnet's arrays: no Python method in between)
        self.mag_raw: Callable[[float], tuple[float, float]] = functools.partial(
            preisach_force, self._mag.table, self._mag.mem)
        self.k_motor_scale = self._k_scale
        self.f_mag_offset_n = self._f_off
        self._coil_fault = False
        self._frame: SensorFrame | None = None
        #: Pressure setpoint (bar) that holds the initial position (0 at rest on the O-ring).
        self.initial_pressure_bar = 0.0
        if x0_mm is not None:
            # Start in equilibrium at x0: the chamber is pre-filled to the holding pressure
            # (the pressure controller's state at steady state; its setpoint is the same).
            mp = self._mp
            f_mag, _ = self.mag_force(x0 * 1e3)
            self.prefill(mp.weight_n + f_mag - contact_force_n(x0, 0.0, mp.contact))

    def _constants(self) -> np.ndarray:
        """The unit's constants row (layout ``_C*`` of the module)."""
        pz, cz = self._pz, self._cz
        row = [*self._hot, *self._dac_p.consts, *self._dac_i.consts, pz.a11, pz.a12, pz.a21,
               pz.a22, pz.b1, pz.b2, cz.phi, cz.gamma, self.ts_s, self._h, self._mp.area_m2,
               self.cfg.encoder.resolution_um, *self._dist.consts, *self._ifm.consts,
               *self._stage.ravel()]
        return np.array(row, dtype=np.float64)

    def _initial_position_m(self, x0_mm: float | None) -> float:
        """The start position: at rest on the O-ring (None) or ``x0_mm`` (checked)."""
        if x0_mm is None:
            return self._rest_position_m()
        lim = self.cfg.contact.limiter_mm + 1.0
        if not (x0_mm == x0_mm) or x0_mm < -1.0 or x0_mm > lim:
            raise UsageError(f"x0_mm: expected a position in [-1, {lim:g}] mm, got {x0_mm!r}")
        return x0_mm * 1e-3

    def _spread_force(self) -> Callable[[float], tuple[float, float]]:
        """Magnetic force and motor factor as the mechanics see them: a unit of the platform
        may carry a seeded spread (K_motor factor, constant F_mag offset), the bench does not."""
        raw, ks, fo = self._mag.force, self._k_scale, self._f_off
        if ks == 1.0 and fo == 0.0:
            return raw

        def spread(x_mm: float) -> tuple[float, float]:
            fm, k = raw(x_mm)
            return fm + fo, k * ks

        return spread

    def prefill(self, f_pneumatic_n: float) -> None:
        """Pre-fill the chamber (and the pressure controller's setpoint, rounded to a DAC code)
        to the steady pressure that gives ``f_pneumatic_n`` (clipped at 0 bar)."""
        cfg = self.cfg
        p0 = max(0.0, f_pneumatic_n / (BAR_TO_PA * self._mp.area_m2))
        # setpoint = a DAC code (so that holding it changes nothing), DC gain of (2.16)
        u0 = self._dac_p(p0 * cfg.pneumatic.a0_1_s2 / cfg.pneumatic.gain_k_1_s2)
        st = self._st
        st[_Z1] = u0 * cfg.pneumatic.gain_k_1_s2 / cfg.pneumatic.a0_1_s2
        st[_Z2] = 0.0
        st[_UP] = u0
        self.initial_pressure_bar = u0
        st[_DP] = self._dist.value(u0)
        self._frame = None

    def set_coil_fault(self, fault: bool = True) -> None:
        """Inject (or clear) an open-circuit coil: no current flows from the next sample on, and
        the current controller raises its fault flag (``SensorFrame.coil_fault``)."""
        self._coil_fault = bool(fault)
        self._st[_COIL] = 1.0 if fault else 0.0
        self._frame = None

    # --------------------------------------------------------------------------------------
    def _rest_position_m(self) -> float:
        """Equilibrium on the O-ring at 0 bar, 0 A (initial branch of the magnetic memory)."""
        mp = self._mp
        c = mp.contact
        x = 0.0
        for _ in range(_REST_ITERATIONS):
            mag = PreisachMagnet(self._curves, self.cfg.magnetic, x * 1e3)
            f_mag, _ = mag.force(x * 1e3)
            x_new = c.oring_free_m - (mp.weight_n + f_mag) / c.oring_k
            if abs(x_new - x) < _REST_TOL_M:
                break
            x = x_new
        if x >= c.oring_free_m:
            raise ModelError("plant: the mover does not rest on the O-ring at 0 bar "
                             f"(weight + magnetic force = {mp.weight_n + f_mag:.4g} N)")
        return x

    @property
    def t_s(self) -> float:
        """Simulated time of the current sample (s)."""
        return self.tick * self.ts_s

    def measure(self) -> SensorFrame:
        """Sensor readings at time tick * Ts (the same frame if called twice in a sample)."""
        fr = self._frame
        tick = self.tick
        if fr is not None and fr.tick == tick:
            return fr
        x_ifm, ifm_fault, x_enc, p = readings(self._st, self._c, tick)
        fr = SensorFrame(tick, x_ifm, ifm_fault, x_enc, p, self._coil_fault)
        self._frame = fr
        return fr

    def step(self, cmd: ActuatorCommand) -> None:
        """Apply ``cmd`` through the DACs for one sample Ts, integrate, and advance ``tick``."""
        mag = self._mag
        status = plant_sample(self._st, self._c, mag.table, mag.mem, cmd.pressure_bar,
                              cmd.current_ma)
        if status:
            self.check_status(status, cmd)
        self.tick += 1

    def check_status(self, status: int, cmd: ActuatorCommand) -> None:
        """Report the status of a kernel that sampled this unit with ``cmd`` (raises for an
        error), or refill the blocks of draws it used up."""
        err = status & _ERROR_MASK
        if err == _BAD_PRESSURE:
            raise self._dac_p.error(cmd.pressure_bar)
        if err == _BAD_CURRENT:
            raise self._dac_i.error(cmd.current_ma * 1e-3)
        if err == _DIVERGED:
            raise ModelError(f"plant {self.unit}: integration diverged at tick {self.tick} "
                             f"(x = {float(self._st[_XBAD])!r} m)")
        self.refill_draws()

    def refill_draws(self) -> None:
        """Refill the disturbance's and the interferometer's blocks of draws that are used up
        (their seeded streams, in order)."""
        self._dist.refill_if_used()
        self._ifm.refill_if_used()

    # -- the unit's actuators along an imposed mover trajectory (platform simulator) --------
    def begin_sample(self, cmd: ActuatorCommand) -> tuple[list[float], list[float]]:
        """Latch ``cmd`` through the DACs and return the chamber pressure (bar) and coil
        current (A) at the ``2 substeps + 1`` stage times of this sample (start, mid, end of
        every sub-step): the exact ZOH actuator outputs the mechanics integrate with."""
        z1, z2, i0, u_p, u_i, dp = self.begin_sample_inputs(cmd)
        ps = [a * z1 + b * z2 + g * u_p + dp for a, b, g in self._p_stage]
        cs = [e * i0 + g * u_i for e, g in self._c_stage]
        return ps, cs

    def begin_sample_inputs(self, cmd: ActuatorCommand
                            ) -> tuple[float, float, float, float, float, float]:
        """Latch ``cmd`` through the DACs (as :meth:`begin_sample`) and return the sample's
        actuator inputs ``(z1, z2, i0, u_p, u_i, d_p)``: with the rows of :attr:`stage_table`
        they give the pressure and current at the stage times (a compiled caller's form)."""
        status = latch(self._st, self._c, cmd.pressure_bar, cmd.current_ma)
        if status:
            self.check_status(status, cmd)
        z1, z2, i0, u_p, u_i, dp = self._st[_Z1:_COIL].tolist()
        return z1, z2, i0, u_p, u_i, dp

    @property
    def stage_table(self) -> np.ndarray:
        """The exact ZOH actuator outputs at the stage times, one row per stage time:
        columns (phi11, phi12, gamma1, e^(-a tau), gamma) of :func:`integrate_sample`."""
        return self._stage

    @property
    def magnet_table(self) -> np.ndarray:
        """The magnet's read-only curve table (:attr:`PreisachMagnet.table`)."""
        return self._mag.table

    @property
    def magnet_memory(self) -> np.ndarray:
        """The magnet's memory array (:attr:`PreisachMagnet.mem`; compiled callers update it)."""
        return self._mag.mem

    @property
    def sample_state(self) -> np.ndarray:
        """The unit's state row (layout ``_X`` .. of the module; the compiled kernels' form)."""
        return self._st

    @property
    def sample_constants(self) -> np.ndarray:
        """The unit's constants row (layout ``_C*`` of the module; do not change it)."""
        return self._c

    def move_magnet_memory(self, into: np.ndarray) -> None:
        """Keep the magnet's memory in ``into`` (:meth:`PreisachMagnet.move_memory`; a
        platform stacks its units' memories for its compiled kernel)."""
        self._mag.move_memory(into)
        self.mag_raw = functools.partial(preisach_force, self._mag.table, self._mag.mem)

    def move_state(self, into: np.ndarray) -> None:
        """Keep the state row in ``into`` (a writeable C-contiguous float64 array of
        ``STATE_SIZE`` entries, e.g. one row of a platform's stacked states, which its compiled
        kernel updates in place): the state is copied there and used from now on."""
        if (into.shape != self._st.shape or into.dtype != np.float64
                or not into.flags.c_contiguous or not into.flags.writeable):
            raise ModelError(f"plant state: expected a writeable C-contiguous float64 array "
                             f"of shape {self._st.shape}, got {into.dtype} {into.shape}")
        into[...] = self._st
        self._st = into
        self._dist.bind(into[_DIST:_IFM])
        self._ifm.bind(into[_IFM:])

    def commit_position(self, x_m: float) -> None:
        """Register the accepted mover position of a sub-step in the magnetic memory."""
        self._mag.commit(x_m * 1e3)

    def end_sample(self, x_m: float, v_m_s: float) -> None:
        """Finish the sample with the mover at ``(x_m, v_m_s)``: advance the actuator, the
        disturbance and the interferometer states (:func:`finish`), and ``tick``."""
        if finish(self._st, self._c, x_m, v_m_s):
            self.refill_draws()
        self.tick += 1

    @property
    def substeps(self) -> int:
        return self._n

    def truth(self) -> PlantTruth:
        """The true state at time tick * Ts."""
        x, v, z1, _, i, u_p, u_i, dp = self._st[_X:_COIL].tolist()
        f_raw, k_raw, hyst = self._mag.evaluate(x * 1e3)
        f_mag, k = f_raw + self._f_off, k_raw * self._k_scale  # the spread, as mag_force
        p = z1 + dp
        return PlantTruth(
            t_s=self.tick * self.ts_s, x_m=x, v_m_s=v, p_bar=p, dp_bar=dp, i_a=i,
            f_mag_n=f_mag, f_coil_n=k * i,
            f_contact_n=contact_force_n(x, v, self._mp.contact), k_motor_n_a=k,
            pressure_set_bar=u_p, current_set_a=u_i,
            hyst_h_n=hyst, hyst_ascending=self._mag.ascending,
            hyst_extrema=self._mag.n_extrema, ifm_lost_nm=self._ifm.lost_nm,
        )

    def bench_truth(self) -> tuple[float, float, float, float, float, float]:
        """The :data:`lau_platform.signals.BENCH_TRUTH` values of :meth:`truth` now, in that
        order, from one compiled call (:func:`bench_truth`)."""
        mag = self._mag
        return bench_truth(self._st, self._c, mag.table, mag.mem)

    def position_speed(self) -> tuple[float, float]:
        """True (position m, speed m/s) now: a cheap subset of :meth:`truth` for loops."""
        x, v = self._st[_X:_Z1].tolist()
        return x, v

    def state_row(self) -> tuple[float, float, float, float]:
        """(position m, speed m/s, pneumatic force N, coil current A) now, for recording."""
        return unit_state(self._st, self._c)

    @property
    def coil_fault(self) -> bool:
        """True while the coil is open (:meth:`set_coil_fault`)."""
        return self._coil_fault

    @property
    def coil_current_a(self) -> float:
        """True coil current now (A)."""
        return float(self._st[_I])

    def magnetic_force_n(self) -> float:
        """True magnetic force now (N), without building a full :class:`PlantTruth`."""
        return self.mag_force(float(self._st[_X]) * 1e3)[0]

    @property
    def pneumatic_force_n(self) -> float:
        """Current pneumatic force p A in N (convenience for analysis)."""
        return unit_state(self._st, self._c)[2]


class BenchPlant:
    """The thesis test bench as the runtime sees a plant: one :class:`LauPlant`, lists of one
    frame and one command per tick, and the bench record's part of a tick's row."""

    #: No system-level truth: the single unit's part is all of it.
    truth_signals = Schema([])
    unit_truth_signals = SENSOR_SIGNALS + BENCH_TRUTH

    def __init__(self, unit: LauPlant) -> None:
        self.unit = unit
        self.units = [unit]
        self.ts_s = unit.ts_s
        self._frame = SENSOR_SIGNALS.getter()

    def measure(self) -> list[SensorFrame]:
        return [self.unit.measure()]

    def measure_pose(self) -> tuple[float, float, float]:
        raise UsageError("the single-unit bench has no platform pose")

    def step(self, cmds: Sequence[ActuatorCommand]) -> None:
        if len(cmds) != 1:
            raise UsageError(f"bench plant: expected 1 actuator command, got {len(cmds)}")
        self.unit.step(cmds[0])

    def truth_row(self, frames: Sequence[SensorFrame]) -> tuple[float, ...]:
        """Sensor frame and true state at this tick (:data:`unit_truth_signals`): the true
        state as :meth:`LauPlant.bench_truth` gives it, without a :class:`PlantTruth`."""
        return self._frame(frames[0]) + self.unit.bench_truth()

    def set_coil_fault(self, i: int, fault: bool = True) -> None:
        if i != 0:
            raise UsageError(f"unit: expected 0 on the single-unit bench, got {i}")
        self.unit.set_coil_fault(fault)
