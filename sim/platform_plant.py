"""``PlatformPlant``: the rigid z / tip / tilt platform on N simulated LAUs.

One :class:`sim.plant.LauPlant` per unit supplies everything that is the unit's own: DACs,
pressure controller (2.16) with its seeded disturbance d_p (2.18), current controller (2.19),
hysteretic F_magnetic and K_motor (Preisach, ``sim.magnetic``), O-ring and limiter contact,
interferometer and encoder. Each unit gets a seeded parameter spread
(:func:`lau_platform.platform_params.unit_spread`: mover mass, area, damping, K_motor,
F_magnetic offset) and its own random streams (``child_rng(seed, "unit<i>", ...)``).

The movers do not integrate themselves: they are rigidly attached to the plate at
``(x_i, y_i)``, so their heights and speeds follow from the pose (``sim.platform_dynamics``,
exact or small-angle kinematics). Per sample, for every unit: its command is latched (DACs,
d_p), which gives the exact actuator outputs at the RK4 stage times; the rigid body
``M_q q'' = J^T f_units + G`` (movers' mass and weight included in ``M_q`` and ``G``) is
integrated with ``substeps`` RK4 steps, ``f_i`` = :func:`sim.lau_dynamics.unit_force_n` at the
unit's point (pressure, coil, magnetic, damping, contact); after every sub-step each unit's
magnetic memory commits its height; at the end its actuator, disturbance and interferometer
states advance along the imposed trajectory.

The whole sample's mechanics are one compiled numba kernel, :func:`integrate_platform_sample`:
the units' pressures and currents at the stage times (from their latched actuator inputs), the
RK4 steps whose stage function :func:`body_accel` sums the unit forces (the exact or
small-angle kinematics, :func:`sim.contact.contact_force`, :func:`sim.magnetic.preisach_force`
per unit) through the unrolled 3x3 inverse mass matrix, and the commits
(:func:`sim.magnetic.preisach_commit`). :func:`platform_sample` wraps it with every unit's
latch and end of sample (:func:`sim.plant.latch`, :func:`sim.plant.finish`), so that a step is
one compiled call. The units' constants are one 2-D float64 array (a row per unit, columns
``_UX`` ..), their magnets' tables one stacked 3-D array, their memories one 3-D array whose
rows the units' :class:`sim.magnetic.PreisachMagnet` objects use as their ``mem``, their state
rows (``sim.plant``) one 2-D array whose rows the :class:`sim.plant.LauPlant` objects use as
their own, their (fixed) constants rows a stacked copy. Python refills a unit's block of random
draws when the kernel reports it used up.

Sensors: each unit's own interferometer + encoder (as ``LauPlant.measure``, all units in one
compiled call, :func:`platform_readings`) at every sample, and the triple-beam interferometer
under the plate (``TripleBeamInterferometer``), read when the coordinator asks
(:meth:`measure_pose`, at its own rate).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from lau_platform.errors import ModelError, UsageError
from lau_platform.params import BAR_TO_PA
from lau_platform.platform_model import (
    RigidBody,
    effectiveness_matrix,
    platform_body,
    static_share,
)
from lau_platform.platform_params import N_DOF, PlatformConfig, unit_spread
from lau_platform.signals import POSE_TRUTH, UNIT_TRUTH, ActuatorCommand, SensorFrame
from sim.contact import contact_force
from sim.lau_dynamics import unit_force_n
from sim.magnetic import (
    MEM_COLUMNS,
    MEM_ROWS,
    PreisachMagnet,
    build_curves,
    preisach_commit,
    preisach_force,
)
from sim.plant import (
    STATE_SIZE,
    LauPlant,
    finish,
    latch,
    latched_inputs,
    readings,
    unit_state,
)
from sim.platform_dynamics import (
    TripleBeamInterferometer,
    accel,
    point_heights,
    point_jacobian,
)

#: Fixed-point iteration of the rest pose on the O-rings: at most this many steps, done once
#: a step moves the pose less than _REST_TOL_M.
_REST_ITERATIONS = 30
_REST_TOL_M = 1e-15


#: Columns of the units' constants (:attr:`PlatformPlant.unit_params`, one row per unit):
#: attachment point (m), O-ring free height, stiffness, damping, limiter height, stiffness,
#: damping (SI), area * 1e5 (N/bar), C_damp (N s/m), K_motor factor, F_mag offset (N).
(_UX, _UY, _OFREE, _OK, _OC, _LIM, _LK, _LC, _FA, _CD, _KS, _FO) = range(12)
#: The body's constants (:attr:`PlatformPlant.body_params`): M_q^-1 row-major (9), the gravity
#: wrench G (3), then 1.0 for exact kinematics (0.0: small angles).
_MINV, _GRAV, _EXACT = 0, 9, 12
#: :func:`platform_sample`'s status of a diverged integration (as ``sim.plant``'s).
_DIVERGED = 3


@numba.njit(cache=True)
def body_accel(z: float, rx: float, ry: float, vz: float, vrx: float, vry: float, j: int,
               pc: np.ndarray, body: np.ndarray, units: np.ndarray, tables: np.ndarray,
               mems: np.ndarray) -> tuple[float, float, float]:
    """q'' = M_q^-1 (J^T f_units + G) of the rigid body at pose (q, q') with the unit forces at
    stage time ``j`` (compiled; module doc).

    ``pc[i, j]`` is unit i's (chamber pressure bar, coil current A) at stage j; ``body``, ``units``
    as :attr:`PlatformPlant.body_params`, :attr:`PlatformPlant.unit_params`; ``tables[i]`` /
    ``mems[i]`` unit i's magnet (not changed). The unit force is
    :func:`sim.lau_dynamics.unit_force_n` (2.28, weight in G) at the unit's point:
    ``p A + K_motor(x) k_s I - F_mag - F_off - C_damp v + F_contact``;
    :meth:`PlatformPlant.accel_reference` builds the same from that function and
    :func:`sim.platform_dynamics.accel`, and tests/test_platform_plant.py compares them.
    """
    if body[_EXACT] != 0.0:
        srx, crx, sry, cry = math.sin(rx), math.cos(rx), math.sin(ry), math.cos(ry)
    else:
        srx, crx, sry, cry = rx, 1.0, ry, 1.0
    gz = body[_GRAV]
    gx = body[_GRAV + 1]
    gy = body[_GRAV + 2]
    for i in range(units.shape[0]):
        u = units[i]
        xi = u[_UX]
        yi = u[_UY]
        jx = yi * crx + xi * sry * srx
        jy = -xi * cry * crx
        h = z + yi * srx - xi * sry * crx
        hv = vz + jx * vrx + jy * vry
        fm, k = preisach_force(tables[i], mems[i], h * 1e3)
        fc = contact_force(h, hv, u[_OFREE], u[_OK], u[_OC], u[_LIM], u[_LK], u[_LC])
        f = pc[i, j, 0] * u[_FA] + k * u[_KS] * pc[i, j, 1] - fm - u[_FO] - u[_CD] * hv + fc
        gz += f
        gx += jx * f
        gy += jy * f
    m = body
    return (m[0] * gz + m[1] * gx + m[2] * gy, m[3] * gz + m[4] * gx + m[5] * gy,
            m[6] * gz + m[7] * gx + m[8] * gy)


@numba.njit(cache=True)
def integrate_platform_sample(z: float, rx: float, ry: float, vz: float, vrx: float,
                              vry: float, h_s: float, act: np.ndarray, stage: np.ndarray,
                              body: np.ndarray, units: np.ndarray, tables: np.ndarray,
                              mems: np.ndarray, hv_out: np.ndarray
                              ) -> tuple[float, float, float, float, float, float]:
    """The rigid body ``M_q q'' = J^T f_units + G`` over one sample: the pose and its speeds
    (z, rx, ry, vz, vrx, vry) at its end (compiled; module doc).

    ``act[i]`` holds unit i's latched inputs (z1, z2, i0, u_p, u_i, d_p): pneumatic state,
    coil current, setpoints, disturbance
    (:meth:`sim.plant.LauPlant.begin_sample_inputs`), ``stage[i]`` its
    :attr:`sim.plant.LauPlant.stage_table`: pressure p = phi11 z1 + phi12 z2 + gamma1 u_p + d_p
    (2.16), (2.18) and current i = e^(-a tau) i0 + gamma u_i (2.19) at the ``2 substeps + 1``
    stage times. Each sub-step is one classical RK4 step of the body with :func:`body_accel`,
    then every unit's height is committed into its magnet's memory ``mems[i]``. ``hv_out[i]``
    receives unit i's (height m, speed m/s) at the end. A NaN height commits nothing (the
    caller's divergence check reports it).
    """
    n = units.shape[0]
    ns = stage.shape[1]
    pc = np.empty((n, ns, 2))
    for i in range(n):
        y1, y2, i0, u_p, u_i, dp = act[i, 0], act[i, 1], act[i, 2], act[i, 3], act[i, 4], act[i, 5]
        st = stage[i]
        for j in range(ns):
            pc[i, j, 0] = st[j, 0] * y1 + st[j, 1] * y2 + st[j, 2] * u_p + dp
            pc[i, j, 1] = st[j, 3] * i0 + st[j, 4] * u_i
    exact = body[_EXACT] != 0.0
    h = h_s
    hh = 0.5 * h
    for s in range((ns - 1) // 2):
        j = 2 * s
        a1 = body_accel(z, rx, ry, vz, vrx, vry, j, pc, body, units, tables, mems)
        z2, rx2, ry2 = z + hh * vz, rx + hh * vrx, ry + hh * vry
        v2 = (vz + hh * a1[0], vrx + hh * a1[1], vry + hh * a1[2])
        a2 = body_accel(z2, rx2, ry2, v2[0], v2[1], v2[2], j + 1, pc, body, units, tables,
                        mems)
        z3, rx3, ry3 = z + hh * v2[0], rx + hh * v2[1], ry + hh * v2[2]
        v3 = (vz + hh * a2[0], vrx + hh * a2[1], vry + hh * a2[2])
        a3 = body_accel(z3, rx3, ry3, v3[0], v3[1], v3[2], j + 1, pc, body, units, tables,
                        mems)
        z4, rx4, ry4 = z + h * v3[0], rx + h * v3[1], ry + h * v3[2]
        v4 = (vz + h * a3[0], vrx + h * a3[1], vry + h * a3[2])
        a4 = body_accel(z4, rx4, ry4, v4[0], v4[1], v4[2], j + 2, pc, body, units, tables,
                        mems)
        h6 = h / 6.0  # RK4 weights h/6 (1, 2, 2, 1)
        z += h6 * (vz + 2.0 * (v2[0] + v3[0]) + v4[0])
        rx += h6 * (vrx + 2.0 * (v2[1] + v3[1]) + v4[1])
        ry += h6 * (vry + 2.0 * (v2[2] + v3[2]) + v4[2])
        vz += h6 * (a1[0] + 2.0 * (a2[0] + a3[0]) + a4[0])
        vrx += h6 * (a1[1] + 2.0 * (a2[1] + a3[1]) + a4[1])
        vry += h6 * (a1[2] + 2.0 * (a2[2] + a3[2]) + a4[2])
        # the units' heights and speeds at the reached pose (as PlatformPlant._kinematics)
        if exact:
            srx, crx, sry, cry = math.sin(rx), math.cos(rx), math.sin(ry), math.cos(ry)
        else:
            srx, crx, sry, cry = rx, 1.0, ry, 1.0
        for i in range(n):
            xi = units[i, _UX]
            yi = units[i, _UY]
            hi = z + yi * srx - xi * sry * crx
            hv_out[i, 0] = hi
            hv_out[i, 1] = vz + (yi * crx + xi * sry * srx) * vrx - xi * cry * crx * vry
            preisach_commit(tables[i], mems[i], hi * 1e3)
    return z, rx, ry, vz, vrx, vry


@numba.njit(cache=True)
def platform_sample(z: float, rx: float, ry: float, vz: float, vrx: float, vry: float,
                    h_s: float, cmds: np.ndarray, states: np.ndarray, consts: np.ndarray,
                    act: np.ndarray, stage: np.ndarray, body: np.ndarray, units: np.ndarray,
                    tables: np.ndarray, mems: np.ndarray, hv_out: np.ndarray
                    ) -> tuple[int, int, float, float, float, float, float, float]:
    """One sample of the platform (compiled): every unit latches its command ``cmds[i]``
    (pressure bar, current mA) through its DACs (:func:`sim.plant.latch`, state row
    ``states[i]``, constants ``consts[i]``), :func:`integrate_platform_sample` moves the body,
    every unit finishes the sample at its height and speed (:func:`sim.plant.finish`).

    Returns (status, unit, pose and speeds at the end): status 0 or the OR of the units'
    refill bits; an input error status of the first unit ``unit`` whose command is not
    finite (the units before it latched); the diverged status with the pose reached (the
    units not finished).
    """
    for i in range(states.shape[0]):
        status = latch(states[i], consts[i], cmds[i, 0], cmds[i, 1])
        if status != 0:
            return status, i, z, rx, ry, vz, vrx, vry
        latched_inputs(states[i], act[i])
    z, rx, ry, vz, vrx, vry = integrate_platform_sample(
        z, rx, ry, vz, vrx, vry, h_s, act, stage, body, units, tables, mems, hv_out)
    if not (abs(z) < 1.0 and abs(rx) < 1.0 and abs(ry) < 1.0):
        return _DIVERGED, -1, z, rx, ry, vz, vrx, vry
    flags = 0
    for i in range(states.shape[0]):
        flags |= finish(states[i], consts[i], hv_out[i, 0], hv_out[i, 1])
    return flags, -1, z, rx, ry, vz, vrx, vry


@numba.njit(cache=True)
def platform_readings(states: np.ndarray, consts: np.ndarray, tick: int, out: np.ndarray
                      ) -> None:
    """Every unit's :func:`sim.plant.readings` at sample ``tick`` into the rows of ``out``
    (interferometer nm, its fault flag 1.0 / 0.0, encoder um, pressure sensor bar)."""
    for i in range(states.shape[0]):
        x_ifm, fault, x_enc, p = readings(states[i], consts[i], tick)
        out[i, 0] = x_ifm
        out[i, 1] = 1.0 if fault else 0.0
        out[i, 2] = x_enc
        out[i, 3] = p


@numba.njit(cache=True)
def platform_unit_states(states: np.ndarray, consts: np.ndarray, out: np.ndarray) -> None:
    """Every unit's :func:`sim.plant.unit_state` (position, speed, pneumatic force, coil
    current) into the rows of ``out``."""
    for i in range(states.shape[0]):
        x, v, f, c = unit_state(states[i], consts[i])
        out[i, 0] = x
        out[i, 1] = v
        out[i, 2] = f
        out[i, 3] = c


@dataclass(frozen=True, slots=True)
class PlatformTruth:
    """True pose, speeds and per-unit quantities at time ``t_s`` (analysis only)."""

    t_s: float
    q: tuple[float, float, float]          # z m, rx rad, ry rad
    qd: tuple[float, float, float]         # m/s, rad/s, rad/s
    x_m: tuple[float, ...]                 # unit heights
    v_m_s: tuple[float, ...]               # unit speeds
    f_pneu_n: tuple[float, ...]            # p A per unit
    f_coil_n: tuple[float, ...]            # K_motor(x) I per unit
    f_mag_n: tuple[float, ...]             # magnetic force per unit (downward positive)
    f_contact_n: tuple[float, ...]         # O-ring (>= 0) / limiter (<= 0) per unit
    p_bar: tuple[float, ...]               # chamber pressure per unit
    i_a: tuple[float, ...]                 # coil current per unit


class PlatformPlant:
    """The platform simulator (module doc). ``seed`` overrides ``meta.seed``."""

    def __init__(self, cfg: PlatformConfig, *, seed: int | None = None) -> None:
        self.cfg = cfg
        self.seed = cfg.meta.seed if seed is None else int(seed)
        if seed is not None:
            cfg = dataclasses.replace(cfg, meta=dataclasses.replace(cfg.meta, seed=self.seed))
            self.cfg = cfg
        self.n = cfg.n_units
        self.ts_s = cfg.simulation.ts_s
        self.tick = 0
        self._nsub = cfg.simulation.substeps
        self._h = self.ts_s / self._nsub
        self.exact = cfg.platform.kinematics == "exact"
        self.x = np.asarray(cfg.units.x_m, dtype=float)
        self.y = np.asarray(cfg.units.y_m, dtype=float)
        self.spread = [unit_spread(cfg, i) for i in range(self.n)]
        ucfgs = [cfg.unit_bench_config(i, with_spread=True) for i in range(self.n)]
        self.body: RigidBody = platform_body(cfg, [u.plant.mass_kg for u in ucfgs])
        q0 = self._initial_pose()
        h0 = self._heights(q0)
        self.units: list[LauPlant] = []
        for i, ucfg in enumerate(ucfgs):
            s = self.spread[i]
            self.units.append(LauPlant(ucfg, unit=f"unit{i}", seed=self.seed,
                                       x0_mm=float(h0[i]) * 1e3, k_motor_scale=s["k_motor"],
                                       f_mag_offset_n=s["f_mag_offset_n"]))
        self._q = [float(v) for v in q0]
        self._qd = [0.0, 0.0, 0.0]
        if cfg.units.x0_mm > 0:
            # floating start: every chamber pre-filled to its static share of the body
            share = static_share(effectiveness_matrix(self.x, self.y), -self.body.gravity_wrench)
            for u, f_i, hi in zip(self.units, share, h0, strict=True):
                u.prefill(float(f_i) + float(u.mag_force(float(hi) * 1e3)[0]))
        else:
            for u in self.units:
                u.prefill(0.0)
        self.ifm = TripleBeamInterferometer(cfg, self.seed)
        # the compiled sample's arrays (integrate_platform_sample): the units' magnets keep
        # their memories in the rows of one stacked array from here on
        self.mems = np.zeros((self.n, MEM_ROWS, MEM_COLUMNS))
        for u, row in zip(self.units, self.mems, strict=True):
            u.move_magnet_memory(row)
        rows = max(u.magnet_table.shape[0] for u in self.units)
        self.tables = np.zeros((self.n, rows, self.units[0].magnet_table.shape[1]))
        for u, t in zip(self.units, self.tables, strict=True):
            t[:u.magnet_table.shape[0]] = u.magnet_table  # rows beyond a magnet's own: unread
        self.tables.setflags(write=False)
        self.stages = np.stack([u.stage_table for u in self.units])
        self.body_params = np.array([*self.body.m_q_inv.ravel(), *self.body.gravity_wrench,
                                     1.0 if self.exact else 0.0], dtype=np.float64)
        self.unit_params = np.array(
            [(self.x[i], self.y[i], *u.mech.hot[:7], u.mech.hot[8], u.k_motor_scale,
              u.f_mag_offset_n) for i, u in enumerate(self.units)], dtype=np.float64)
        self._act = np.zeros((self.n, 6))
        self._hv = np.zeros((self.n, 2))
        # the units' state rows stacked (their own arrays from here on), constants stacked,
        # the commands of a sample (filled through the flat view) and the per-unit outputs
        self.states = np.zeros((self.n, STATE_SIZE))
        for u, row in zip(self.units, self.states, strict=True):
            u.move_state(row)
        self.consts = np.stack([u.sample_constants for u in self.units])
        self._cmds = np.zeros((self.n, 2))
        self._cmds_flat = self._cmds.reshape(-1)
        self._out = np.zeros((self.n, 4))
        self._unit_rows = [(float(self.x[i]), float(self.y[i]), u.mag_raw, u.mech,
                            u.k_motor_scale, u.f_mag_offset_n)
                           for i, u in enumerate(self.units)]
        self._frames: list[SensorFrame] | None = None

    # ------------------------------------------------------------------------------ set-up
    def _heights(self, q: np.ndarray) -> np.ndarray:
        return point_heights(q, self.x, self.y, self.exact)

    def _initial_pose(self) -> np.ndarray:
        """Floating at ``units.x0_mm`` (level), or at rest on the O-rings at 0 bar: the
        linear-spring equilibrium ``k B B^T q = B (k s_free - F_mag) + G``, iterated on the
        magnetic force of each unit's initial branch at its height."""
        cfg = self.cfg
        if cfg.units.x0_mm > 0:
            return np.array([cfg.units.x0_mm * 1e-3, 0.0, 0.0])
        c = cfg.contact
        k = c.oring_stiffness_n_m
        s_free = c.oring_free_mm * 1e-3
        b = np.vstack([np.ones(self.n), self.y, -self.x])
        curves = build_curves(cfg.magnetic)
        g = self.body.gravity_wrench
        q = np.zeros(N_DOF)
        offs = np.array([s["f_mag_offset_n"] for s in self.spread])
        for _ in range(_REST_ITERATIONS):
            h = b.T @ q
            fmag = np.array([PreisachMagnet(curves, cfg.magnetic, hi * 1e3).force(hi * 1e3)[0]
                             for hi in h]) + offs
            q_new = np.linalg.lstsq(k * b @ b.T, b @ (k * s_free - fmag) + g, rcond=None)[0]
            if np.max(np.abs(q_new - q)) < _REST_TOL_M:
                q = q_new
                break
            q = q_new
        if np.any(b.T @ q >= s_free):
            raise ModelError("platform: the body does not rest on the O-rings at 0 bar")
        return q

    # ----------------------------------------------------------------------------- sensors
    def measure(self) -> list[SensorFrame]:
        """Every unit's sensor frame at time tick * Ts."""
        fr = self._frames
        tick = self.tick
        if fr is not None and fr[0].tick == tick:
            return fr
        out = self._out
        platform_readings(self.states, self.consts, tick, out)
        fr = [SensorFrame(tick, x_ifm, fault != 0.0, x_enc, p, u.coil_fault)
              for (x_ifm, fault, x_enc, p), u in zip(out.tolist(), self.units, strict=True)]
        self._frames = fr
        return fr

    def measure_pose(self) -> tuple[float, float, float]:
        """Triple-beam interferometer: (z m, rx rad, ry rad) reconstructed from the beams."""
        q, _ = self.ifm.measure(self._q)
        return float(q[0]), float(q[1]), float(q[2])

    def set_coil_fault(self, i: int, fault: bool = True) -> None:
        if not 0 <= i < self.n:
            raise UsageError(f"unit: expected an index in [0, {self.n - 1}], got {i}")
        self.units[i].set_coil_fault(fault)
        self._frames = None

    # -------------------------------------------------------------------------------- step
    def _accel(self, z: float, rx: float, ry: float, vz: float, vrx: float, vry: float,
               j: int, stages: list[tuple[list[float], list[float]]]
               ) -> tuple[float, float, float]:
        """q'' of the rigid body with the unit forces at stage ``j``: the compiled stage
        function :func:`body_accel` over the units' ``(pressures, currents)`` at the stage
        times (:meth:`sim.plant.LauPlant.begin_sample`); the tests compare it with
        :meth:`accel_reference`."""
        pc = np.array([list(zip(ps, cs, strict=True)) for ps, cs in stages], dtype=np.float64)
        return body_accel(z, rx, ry, vz, vrx, vry, j, pc, self.body_params, self.unit_params,
                          self.tables, self.mems)

    def accel_reference(self, z: float, rx: float, ry: float, vz: float, vrx: float,
                        vry: float, j: int, stages: list[tuple[list[float], list[float]]]
                        ) -> tuple[float, float, float]:
        """:meth:`_accel` from :func:`sim.lau_dynamics.unit_force_n` and
        :func:`sim.platform_dynamics.accel` (readable reference for the tests)."""
        q = np.array([z, rx, ry])
        qd = np.array([vz, vrx, vry])
        jac = point_jacobian(q, self.x, self.y, self.exact)
        hts, hv = self._heights(q), jac @ qd
        f = np.array([unit_force_n(float(hts[i]), float(hv[i]), ps[j], cs[j], mag, mp, ks, fo)
                      for i, ((_, _, mag, mp, ks, fo), (ps, cs))
                      in enumerate(zip(self._unit_rows, stages, strict=True))])
        a = accel(q, f, self.body, self.x, self.y, self.exact)
        return float(a[0]), float(a[1]), float(a[2])

    def step(self, cmds: list[ActuatorCommand]) -> None:
        """Apply one command per unit for one sample Ts and integrate the rigid body."""
        if len(cmds) != self.n:
            raise UsageError(f"platform plant: expected {self.n} actuator commands, got "
                             f"{len(cmds)}")
        flat = self._cmds_flat
        j = 0
        for c in cmds:
            flat[j] = c.pressure_bar
            flat[j + 1] = c.current_ma
            j += 2
        z, rx, ry = self._q
        vz, vrx, vry = self._qd
        status, unit, z, rx, ry, vz, vrx, vry = platform_sample(
            z, rx, ry, vz, vrx, vry, self._h, self._cmds, self.states, self.consts, self._act,
            self.stages, self.body_params, self.unit_params, self.tables, self.mems, self._hv)
        if status:
            self._check_status(status, unit, cmds, (z, rx, ry))
        self._q = [z, rx, ry]
        self._qd = [vz, vrx, vry]
        for u in self.units:
            u.tick += 1
        self.tick += 1

    def _check_status(self, status: int, unit: int, cmds: list[ActuatorCommand],
                      q: tuple[float, float, float]) -> None:
        """Report :func:`platform_sample`'s error status (raises), or refill the units' used-up
        blocks of draws."""
        if unit >= 0:
            self.units[unit].check_status(status, cmds[unit])
        if status == _DIVERGED:
            raise ModelError(f"platform: integration diverged at tick {self.tick} "
                             f"(q = {q[0]!r}, {q[1]!r}, {q[2]!r})")
        for u in self.units:
            u.refill_draws()

    def _kinematics(self, z: float, rx: float, ry: float, vz: float, vrx: float, vry: float
                    ) -> list[tuple[float, float]]:
        """(height m, speed m/s) of every unit's attachment point at pose (q, q')."""
        if self.exact:
            srx, crx, sry, cry = math.sin(rx), math.cos(rx), math.sin(ry), math.cos(ry)
        else:
            srx, crx, sry, cry = rx, 1.0, ry, 1.0
        return [(z + yi * srx - xi * sry * crx,
                 vz + (yi * crx + xi * sry * srx) * vrx - xi * cry * crx * vry)
                for xi, yi, *_ in self._unit_rows]

    # ------------------------------------------------------------------------------ truth
    #: The platform's part of a tick's row, then each unit's (:meth:`truth_row`).
    truth_signals = POSE_TRUTH
    unit_truth_signals = UNIT_TRUTH

    def truth_row(self, frames: Sequence[SensorFrame]) -> list[float]:
        """True pose, then per unit its interferometer reading and true state (position,
        speed, pneumatic force, coil current), at this tick."""
        out = self._out
        platform_unit_states(self.states, self.consts, out)
        row = list(self._q)
        for fr, state in zip(frames, out.tolist(), strict=True):
            row.append(fr.x_ifm_nm)
            row.extend(state)
        return row

    @property
    def pose(self) -> tuple[float, float, float]:
        """True pose (z m, rx rad, ry rad) now."""
        return self._q[0], self._q[1], self._q[2]

    @property
    def velocity(self) -> tuple[float, float, float]:
        """True speeds (z m/s, rx rad/s, ry rad/s) now."""
        return self._qd[0], self._qd[1], self._qd[2]

    # -- for compiled callers of :func:`platform_sample` (the runtime's compiled stretches)
    @property
    def substep_s(self) -> float:
        """The RK4 sub-step (s)."""
        return self._h

    @property
    def latched(self) -> np.ndarray:
        """The units' latched actuator inputs of a sample (:func:`platform_sample`'s ``act``)."""
        return self._act

    @property
    def unit_motion(self) -> np.ndarray:
        """The units' (height m, speed m/s) at the end of a sample (``hv_out``)."""
        return self._hv

    def advance_to(self, tick: int, q: np.ndarray) -> None:
        """Samples up to ``tick`` ran outside :meth:`step` (a compiled caller of
        :func:`platform_sample` over these arrays), ending at pose and speeds ``q`` (6)."""
        z, rx, ry, vz, vrx, vry = q.tolist()
        self._q = [z, rx, ry]
        self._qd = [vz, vrx, vry]
        for u in self.units:
            u.tick = tick
        self.tick = tick

    def check_status(self, status: int, unit: int, cmds: list[ActuatorCommand],
                     q: tuple[float, float, float]) -> None:
        """Report a status of :func:`platform_sample` (raises for an error, else refills)."""
        self._check_status(status, unit, cmds, q)

    def unit_heights_speeds(self) -> list[tuple[float, float]]:
        """True (height m, speed m/s) of every unit's mover now."""
        return self._kinematics(*self._q, *self._qd)

    def truth(self) -> PlatformTruth:
        hv = self.unit_heights_speeds()
        ts = [u.truth() for u in self.units]
        fa = [u.mech.area_m2 * BAR_TO_PA for u in self.units]
        return PlatformTruth(
            t_s=self.tick * self.ts_s, q=self.pose, qd=tuple(self._qd),  # type: ignore[arg-type]
            x_m=tuple(h for h, _ in hv), v_m_s=tuple(v for _, v in hv),
            f_pneu_n=tuple(t.p_bar * a for t, a in zip(ts, fa, strict=True)),
            f_coil_n=tuple(t.f_coil_n for t in ts), f_mag_n=tuple(t.f_mag_n for t in ts),
            f_contact_n=tuple(t.f_contact_n for t in ts), p_bar=tuple(t.p_bar for t in ts),
            i_a=tuple(t.i_a for t in ts))
