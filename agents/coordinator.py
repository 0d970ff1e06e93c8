"""Platform coordinator: pose control of z, rx, ry and allocation to the N units.

Pure logic, no transport: one :meth:`Coordinator.tick` takes the platform pose (triple-beam
interferometer) and one :class:`UnitReport` per unit, and returns the force command of every
unit. It is built from the blocks the unit's agent uses (the setpoint profile, the LQR design)
on the nominal platform model of :mod:`lau_platform.platform_model`. Per tick, in this order:

1. Faults: a unit reporting an actuator fault (or configured out, or whose agent the runtime
   lost) leaves service *now*: its column is removed from B, its force is frozen at its last
   command (the agent holds its pressure; the coil is gone), and the QP redistributes in this
   same tick. With three units the DoFs that can still be held are chosen by priority z, rx,
   ry (:func:`~lau_platform.allocation.effectiveness.holdable_dofs`); the others get zero
   weight. A unit whose reports show no fault for :data:`FAULT_CLEAR_TICKS` ticks in a row
   returns (an agent whose coil failed reports the fault for good: only a fault flag its own
   agent does not repeat is undone); a DoF held again starts its profile from the pose.
2. Setpoint profile per DoF (4.1-4.4, :class:`~lau_platform.setpoint_profile.SetpointProfile`
   in m or rad): rate limit, then the first-order filter with pole e^(-w_c Ts); its output
   lags the rate limiter by one tick. The rate limits share the unit speed budget:
   ``v_z = s_z v``, ``v_rx = s_rx v / max|y_i|``, ``v_ry = s_ry v / max|x_i|`` with
   ``s_z + s_rx + s_ry <= 1``, so ``|z_i'| <= v_z + |y_i| v_rx + |x_i| v_ry <= v`` for every
   unit (the filter has a positive impulse response and cannot raise the rate).
3. LQR with integrator per DoF (4.69-4.75, :func:`~lau_platform.lqr.design_lqr`) on
   ``q'' = -a_k q' + v_k``, states scaled to nm / nrad, plus the profile's speed and
   acceleration as feedforward.
4. Feedback linearisation of the rigid body (4.64-4.68 for the platform):
   ``tau_c = -G_p + M_q v + (D - M_q diag(a)) q' - B F_d``: gravity of plate and payload
   (``G_p``; each agent compensates its own mover's weight and magnetic force); the inertia
   of the whole body, movers included; the damping coupling beyond the diagonal the LQR model
   keeps; and the units' reported disturbance estimates mapped through the geometry
   (docs/platform.md and docs/architecture.md, force bookkeeping).
5. Allocation of ``tau_c`` minus the frozen forces of units out of service, within per-unit
   limits from the actuator ranges at the current positions and a rate limit per tick.
6. Anti-windup: a DoF's integrator does not integrate while the last allocation left a part
   of its wrench unallocated (above ``antiwindup_tol``) or while the DoF is not held.

Steps 2.-5. are compiled blocks (:func:`pose_profile_step`, :func:`pose_speed`,
:func:`pose_control`, :func:`allocation_inputs`) that :func:`coordinator_step` runs in one
call over the coordinator's state and constants arrays, and :func:`coordinator_finish` makes
the commands and step 6. With the QP allocation (the default) one compiled call,
:func:`coordinator_qp_tick`, runs the step, the allocation
(:func:`~lau_platform.allocation.qp.qp_allocate`, the solver called back in Python) and the
finish; the compiled lockstep loop calls it too. Other methods follow through their own
``allocate`` between the two calls.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numba
import numpy as np

from lau_platform import setpoint_profile as sp
from lau_platform.allocation import (
    AllocationResult,
    AllocationWeights,
    Allocator,
    all_finite,
    result_of,
)
from lau_platform.allocation.effectiveness import (
    DOF_NAMES,
    ActuatorRange,
    EffectivenessModel,
    limit_const,
    unit_force_limits,
)
from lau_platform.allocation.pseudo_inverse import PseudoInverseAllocator
from lau_platform.allocation.qp import INPUTS_OK, WARM_UP_SLOT, QpAllocator, qp_allocate
from lau_platform.errors import UsageError
from lau_platform.kernel_state import array_of, flag
from lau_platform.lqr import LQR_SCALE, design_lqr
from lau_platform.platform_model import matvec, platform_body
from lau_platform.platform_params import N_DOF, PlatformConfig
from lau_platform.setpoint_profile import (
    ProfileDesign,
    SetpointProfile,
    profile_from_rate,
    profile_reset,
    profile_step,
)

#: Time constant (s) of the null-space hand-over after a bumpless start (N > 3): slow against
#: the 3 Hz frequency split, so the pressures, not the coils, take it.
NULL_HANDOVER_S = 1.0
#: Coordinator ticks in a row without a reported fault after which a unit that left service
#: for a reported fault returns (10 ms at 1 kHz: a fault flag that is not repeated).
FAULT_CLEAR_TICKS = 10
#: Why a unit can be out of service; it is in service when none applies.
OUT_REASONS = ("config", "fault", "lost", "operator")

#: A null-space reference offset whose largest force is at most this (N) is numerically zero:
#: dropped, so that the reference is the plain static share again.
_NEGLIGIBLE_N = 1e-12

#: Slots of the coordinator's state array: flags (0 / 1) first; the integrators that run
#: (z, rx, ry: the last allocation left no wrench of theirs unallocated), the profiles'
#: states, the pose target, the integrals of (r - q), the pose of the last tick; then per
#: unit (n each, from P_UNITS): the last force command, the frozen force of a unit out of
#: service and the null-space reference offset of a bumpless start.
STARTED, TARGET_GIVEN, TAKING_OVER, HAVE_Q_PREV, OFFSET_ON = range(5)
INTEG = 5
P_PROFILE = INTEG + N_DOF
TARGET = P_PROFILE + N_DOF * sp.N_STATE
XI = TARGET + N_DOF
Q_PREV = XI + N_DOF
P_UNITS = Q_PREV + N_DOF
F_PREV, F_HELD, REF_OFFSET = range(3)
N_UNIT_STATE = 3
#: Slots of its constants array: Ts, the O-ring contact (mm), the hand-over decay per tick,
#: the pose speed source (1: the pose), the anti-windup tolerance, the held DoFs (0 / 1);
#: the profiles' constants, the LQR model's damping, K (3 x 3), the compensated gravity, M_q
#: and the damping coupling (3 x 3 each); then per unit (from C_UNITS, :func:`unit_const`):
#: B (3 x n), the pose speed from the unit speeds (3 x n), the static share (n x 3) and the
#: force-limit constants (n x 4).
TS, ORING_MM, HANDOVER_DECAY, SPEED_FROM_POSE, ANTIWINDUP_TOL = range(5)
HELD = 5
C_PROFILE = HELD + N_DOF
A_DAMP = C_PROFILE + N_DOF * sp.N_CONST
K_LQR = A_DAMP + N_DOF
G_COMP = K_LQR + N_DOF * N_DOF
M_Q = G_COMP + N_DOF
D_COUPLING = M_Q + N_DOF * N_DOF
C_UNITS = D_COUPLING + N_DOF * N_DOF
N_UNIT_CONST = 3 * N_DOF + 4
#: Columns of the reports array of a tick (:class:`UnitReport`'s fields).
X_MM, V_MM_S, F_DIST_N = range(3)
#: Slots of a tick's output array: the reference r, tau_c, tau_c less the frozen forces
#: (what is allocated); then f_min, f_max and f_ref (n each, from OUT_UNITS).
OUT_R, OUT_TAU_C, OUT_TAU_ALLOC = 0, N_DOF, 2 * N_DOF
OUT_UNITS = 3 * N_DOF


class UnitReport(NamedTuple):  # a named tuple, fast to build per tick (see SensorFrame)
    """What a unit's agent reports each coordinator tick."""

    x_mm: float          # mover position (EKF estimate or interferometer), mm
    v_mm_s: float        # mover speed (EKF), mm/s
    f_dist_n: float      # EKF disturbance estimate F_d (4.19-4.35), N, upward positive
    fault: bool = False  # actuator fault (e.g. coil open): leave service


@dataclass(frozen=True)
class CoordinatorOutput:
    """One tick's result: unit force commands (N) and what produced them."""

    tick: int
    f_cmd: np.ndarray
    tau_c: np.ndarray
    reference: np.ndarray
    allocation: AllocationResult
    integrating: tuple[bool, bool, bool]


class PoseProfile:
    """The setpoint profiles of z, rx and ry (4.1)-(4.4) and the pose target they run to
    (:func:`pose_profile_step` over the state ``s``, constants ``c`` and ``target``, views
    of an owner's arrays if given)."""

    def __init__(self, designs: Sequence[ProfileDesign], ts_s: float,
                 state: np.ndarray | None = None, const: np.ndarray | None = None,
                 target: np.ndarray | None = None) -> None:
        ns, nc = sp.N_STATE, sp.N_CONST
        self.s = array_of(N_DOF * ns, state)
        self.c = array_of(N_DOF * nc, const)
        self.dofs = tuple(SetpointProfile(d, 0.0, self.s[k * ns:(k + 1) * ns],
                                          self.c[k * nc:(k + 1) * nc])
                          for k, d in enumerate(designs))
        self.ts = ts_s
        self.target = array_of(N_DOF, target)

    def reset(self, q: np.ndarray) -> None:
        """Rest at the pose ``q`` (rate limiters and filters settled there; target kept)."""
        for prof, v in zip(self.dofs, q, strict=True):
            prof.reset(float(v))

    def reset_moving(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """At the pose ``q`` moving at ``qd`` (per s), coming to rest at the returned pose
        (:meth:`SetpointProfile.reset_moving`; target kept)."""
        return np.array([prof.reset_moving(float(v), float(w), self.ts)
                         for prof, v, w in zip(self.dofs, q, qd, strict=True)])

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance one tick towards the target; returns (r, r', r'') of the filter outputs
        (m or rad, per s, per s^2)."""
        r, rd, rdd = np.empty(N_DOF), np.empty(N_DOF), np.empty(N_DOF)
        pose_profile_step(self.s, self.c, self.target, self.ts, r, rd, rdd)
        return r, rd, rdd


@numba.njit(cache=True)
def pose_profile_step(s: np.ndarray, c: np.ndarray, target: np.ndarray, ts_s: float,
                      r: np.ndarray, rd: np.ndarray, rdd: np.ndarray) -> None:
    """(4.1)-(4.4) for z, rx and ry (compiled, :class:`PoseProfile`): ``r``, ``rd``, ``rdd``
    = the filter outputs, their speeds and accelerations."""
    ns, nc = sp.N_STATE, sp.N_CONST
    for k in range(N_DOF):
        sk = s[k * ns:(k + 1) * ns]
        r[k] = profile_step(sk, c[k * nc:(k + 1) * nc], target[k], ts_s)
        rd[k] = sk[sp.SPEED]
        rdd[k] = sk[sp.ACC]


@numba.njit(cache=True)
def unit_const(c: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Views of the per-unit constants in the coordinator's constants ``c`` for ``n`` units:
    B (3 x n), the pose speed from the unit speeds (3 x n), the static share (n x 3) and the
    force-limit constants (n x 4, :func:`~lau_platform.allocation.effectiveness.limit_const`)."""
    m = N_DOF * n
    u = c[C_UNITS:C_UNITS + N_UNIT_CONST * n]
    return (u[:m].reshape((N_DOF, n)), u[m:2 * m].reshape((N_DOF, n)),
            u[2 * m:3 * m].reshape((n, N_DOF)), u[3 * m:].reshape((n, 4)))


@numba.njit(cache=True)
def start_profile(s: np.ndarray, q: np.ndarray) -> None:
    """Let the profiles rest at the pose ``q``; on the first tick the target is ``q``
    unless a target was given (compiled)."""
    if s[STARTED] == 0.0:
        if s[TARGET_GIVEN] == 0.0:
            s[TARGET:TARGET + N_DOF] = q
        s[STARTED] = 1.0
    for k in range(N_DOF):
        profile_reset(s[P_PROFILE + k * sp.N_STATE:P_PROFILE + (k + 1) * sp.N_STATE], q[k])


@numba.njit(cache=True)
def pose_speed(s: np.ndarray, c: np.ndarray, q: np.ndarray, rep: np.ndarray) -> np.ndarray:
    """Speed of the pose: from the pose itself, or from every unit's speed (LS; compiled)."""
    if c[SPEED_FROM_POSE] == 0.0:
        v = np.empty(rep.shape[0])
        for i in range(v.size):
            v[i] = rep[i, V_MM_S] * 1e-3
        return matvec(unit_const(c, v.size)[1], v)
    # backward difference of the triple-beam pose: 0.45 um/s noise at 1 kHz, half a tick
    # of delay; the units' EKF speeds are worse on the platform (docs/platform.md)
    qd = np.zeros(N_DOF)
    q_prev = s[Q_PREV:Q_PREV + N_DOF]
    if s[HAVE_Q_PREV] != 0.0:
        for k in range(N_DOF):
            qd[k] = (q[k] - q_prev[k]) / c[TS]
    q_prev[:] = q
    s[HAVE_Q_PREV] = 1.0
    return qd


@numba.njit(cache=True)
def pose_control(c: np.ndarray, xi: np.ndarray, q: np.ndarray, qd: np.ndarray, r: np.ndarray,
                 rd: np.ndarray, rdd: np.ndarray, integ: np.ndarray, f_dist: np.ndarray,
                 tau_c: np.ndarray) -> None:
    """``tau_c`` of the LQR with integrator per DoF (4.69)-(4.75) and the feedback
    linearisation (4.64)-(4.68) (module doc, 3. and 4.; compiled); the integrals ``xi``
    advance where ``integ`` is 1."""
    k = c[K_LQR:K_LQR + N_DOF * N_DOF].reshape((N_DOF, N_DOF))
    ts, sc = c[TS], LQR_SCALE
    v = np.empty(N_DOF)
    for j in range(N_DOF):
        xi[j] = xi[j] + ts * (r[j] - q[j]) * integ[j]
        v[j] = rdd[j] + c[A_DAMP + j] * rd[j] - (k[j, 0] * (q[j] - r[j]) * sc
                                                 + k[j, 1] * (qd[j] - rd[j]) * sc
                                                 + k[j, 2] * xi[j] * sc)
    m_v = matvec(c[M_Q:M_Q + N_DOF * N_DOF].reshape((N_DOF, N_DOF)), v)
    d_qd = matvec(c[D_COUPLING:C_UNITS].reshape((N_DOF, N_DOF)), qd)
    b_fd = matvec(unit_const(c, f_dist.size)[0], f_dist)
    for j in range(N_DOF):
        tau_c[j] = -c[G_COMP + j] + m_v[j] + d_qd[j] - b_fd[j]


@numba.njit(cache=True)
def allocation_inputs(s: np.ndarray, c: np.ndarray, tau_c: np.ndarray, rep: np.ndarray,
                      in_service: np.ndarray, coil_ok: np.ndarray, out: np.ndarray) -> None:
    """What is allocated (module doc, 5.; compiled): ``out`` gets ``tau_c`` less the frozen
    forces of the units out of service, and f_min, f_max (the force limits at the units'
    positions) and f_ref (the static share of gravity less the frozen forces, plus the
    null-space hand-over of a bumpless start)."""
    n = in_service.size
    b_all, _, share, lim = unit_const(c, n)
    units = s[P_UNITS:P_UNITS + N_UNIT_STATE * n].reshape((N_UNIT_STATE, n))
    out_idx = np.flatnonzero(~in_service)
    b_out = np.empty((N_DOF, out_idx.size))
    f_out = np.empty(out_idx.size)
    for j in range(out_idx.size):
        b_out[:, j] = b_all[:, out_idx[j]]
        f_out[j] = units[F_HELD, out_idx[j]]
    frozen = matvec(b_out, f_out)
    f_min = out[OUT_UNITS:OUT_UNITS + n]
    f_max = out[OUT_UNITS + n:OUT_UNITS + 2 * n]
    f_ref = out[OUT_UNITS + 2 * n:OUT_UNITS + 3 * n]
    unit_force_limits(rep[:, X_MM], lim, coil_ok, f_min, f_max)
    load = np.empty(N_DOF)
    for j in range(N_DOF):
        load[j] = -c[G_COMP + j] - frozen[j]
        out[OUT_TAU_ALLOC + j] = tau_c[j] - frozen[j]
    f_ref[:] = matvec(share, load)
    if s[OFFSET_ON] != 0.0:
        off = units[REF_OFFSET]
        left = False
        for i in range(n):
            f_ref[i] = f_ref[i] + off[i]
            off[i] = off[i] * c[HANDOVER_DECAY]
            left = left or abs(off[i]) > _NEGLIGIBLE_N
        if not left:
            s[OFFSET_ON] = 0.0


@numba.njit(cache=True)
def coordinator_step(s: np.ndarray, c: np.ndarray, q: np.ndarray, rep: np.ndarray,
                     in_service: np.ndarray, coil_ok: np.ndarray, out: np.ndarray
                     ) -> tuple[bool, bool, bool]:
    """Steps 2.-5. of a tick (module doc; compiled) for the pose ``q`` and the reports
    ``rep`` (one row per unit, columns :data:`X_MM` ...) into ``out`` (slots
    :data:`OUT_R` ...); returns which integrators ran."""
    n = in_service.size
    # Resting on the O-rings (any unit in service below the contact threshold): the
    # agents ramp their force up (lift-off ramp); the reference waits at the pose and the
    # integrators do not wind up, as for one unit (lau_agent, lift-off).
    resting = False
    for i in range(n):
        resting = resting or (in_service[i] and rep[i, X_MM] < c[ORING_MM])
    if s[STARTED] == 0.0 or resting:
        start_profile(s, q)
    r = out[OUT_R:OUT_R + N_DOF]
    rd, rdd = np.empty(N_DOF), np.empty(N_DOF)
    pose_profile_step(s[P_PROFILE:TARGET], c[C_PROFILE:A_DAMP], s[TARGET:XI], c[TS], r, rd,
                      rdd)
    qd = pose_speed(s, c, q, rep)
    if s[TAKING_OVER] != 0.0:   # take_over: this tick's speed counts as zero
        qd[:] = 0.0
        s[TAKING_OVER] = 0.0
    # integrators (anti-windup from the previous tick's allocation, and while resting)
    integ = np.zeros(N_DOF) if resting else s[INTEG:INTEG + N_DOF].copy()
    f_dist = np.empty(n)
    for i in range(n):
        f_dist[i] = rep[i, F_DIST_N]
    tau_c = out[OUT_TAU_C:OUT_TAU_C + N_DOF]
    pose_control(c, s[XI:Q_PREV], q, qd, r, rd, rdd, integ, f_dist, tau_c)
    allocation_inputs(s, c, tau_c, rep, in_service, coil_ok, out)
    return integ[0] != 0.0, integ[1] != 0.0, integ[2] != 0.0


@numba.njit(cache=True)
def coordinator_finish(s: np.ndarray, c: np.ndarray, f: np.ndarray, unallocated: np.ndarray,
                       in_service: np.ndarray, f_cmd: np.ndarray) -> None:
    """The units' commands ``f_cmd`` (the allocation's forces ``f``, the frozen ones for
    units out of service) and step 6. (anti-windup) from the allocation (compiled)."""
    n = in_service.size
    units = s[P_UNITS:P_UNITS + N_UNIT_STATE * n].reshape((N_UNIT_STATE, n))
    for i in range(n):
        f_cmd[i] = f[i] if in_service[i] else units[F_HELD, i]
    units[F_PREV] = f_cmd
    for k in range(N_DOF):
        ok = c[HELD + k] != 0.0 and abs(unallocated[k]) <= c[ANTIWINDUP_TOL]
        s[INTEG + k] = 1.0 if ok else 0.0


@numba.njit(cache=True)
def coordinator_qp_tick(s: np.ndarray, c: np.ndarray, q: np.ndarray, rep: np.ndarray,
                        in_service: np.ndarray, coil_ok: np.ndarray, alloc: Any,
                        out: np.ndarray, res: np.ndarray, flags: np.ndarray, f_cmd: np.ndarray
                        ) -> tuple[int, int, float, bool, bool, bool]:
    """Steps 2.-6. of a tick with the QP allocation, in one compiled call:
    :func:`coordinator_step`, :func:`~lau_platform.allocation.qp.qp_allocate` of what is
    allocated (``alloc``: :meth:`QpAllocator.kernel_args`; its arrays into ``res`` and
    ``flags``) and :func:`coordinator_finish` (``f_cmd``). Returns ``(code of the
    allocation's inputs, iterations, solve time s, integrators that ran)``; nothing is
    allocated or commanded unless the code is ``INPUTS_OK``."""
    integ = coordinator_step(s, c, q, rep, in_service, coil_ok, out)
    n = in_service.size
    units = s[P_UNITS:P_UNITS + N_UNIT_STATE * n].reshape((N_UNIT_STATE, n))
    lim = out[OUT_UNITS:OUT_UNITS + 3 * n].reshape((3, n))
    code, iters, dt = qp_allocate(alloc, out[OUT_TAU_ALLOC:OUT_UNITS], units[F_PREV], lim[0],
                                  lim[1], lim[2], res, flags)
    if code == INPUTS_OK:
        coordinator_finish(s, c, res[:n], res[n + N_DOF:], in_service, f_cmd)
    return code, iters, dt, integ[0], integ[1], integ[2]


class Coordinator:
    """The platform coordinator (module doc). ``cfg`` is a validated PlatformConfig.

    Its state lives in one float64 array ``s`` (slots :data:`STARTED` ...), its constants in
    another, ``c`` (slots :data:`TS` ...); the profiles, the integrals ``xi``, the forces
    ``f_prev`` and ``f_held``, K and the body's matrices are views into them, and a tick runs
    the blocks over both in two compiled calls around the allocation
    (:func:`coordinator_step`, :func:`coordinator_finish`).
    """

    _started = flag(STARTED, "The profiles have started (first tick, or hold_here).")
    _target_given = flag(TARGET_GIVEN, "set_target gave a target.")
    _taking_over = flag(TAKING_OVER, "take_over on this tick (its speed counts as zero).")

    def __init__(self, cfg: PlatformConfig) -> None:
        self.cfg = cfg
        c = cfg.coordinator
        self.ts = 1.0 / c.rate_hz
        n = cfg.n_units
        self.n = n
        self.s = np.zeros(P_UNITS + N_UNIT_STATE * n)
        co = self.c = np.zeros(C_UNITS + N_UNIT_CONST * n)
        self.x = np.asarray(cfg.units.x_m, dtype=float)
        self.y = np.asarray(cfg.units.y_m, dtype=float)
        self.body = platform_body(cfg)
        self.model_full = EffectivenessModel(tuple(self.x), tuple(self.y), (True,) * n)
        self.b_all, self._qd_pinv, self._share, self._limits = unit_const(co, n)
        self.b_all[:] = self.model_full.b_full
        self._qd_pinv[:] = np.linalg.pinv(self.b_all.T)  # pose speed from unit speeds (LS)
        # gravity the coordinator compensates: plate + payload (the agents carry their movers)
        self.g_comp = co[G_COMP:M_Q]
        self.g_comp[:] = platform_body(cfg, [0.0] * n).gravity_wrench
        co[M_Q:D_COUPLING] = self.body.m_q.ravel()
        co[TS], co[ORING_MM] = self.ts, cfg.control.oring_contact_mm
        co[HANDOVER_DECAY] = math.exp(-self.ts / NULL_HANDOVER_S)
        co[SPEED_FROM_POSE] = 1.0 if c.speed_source == "pose" else 0.0
        co[ANTIWINDUP_TOL] = c.antiwindup_tol
        # damping in generalised coordinates, D = B C B^T, and the diagonal the LQR keeps
        self.d_gen = (self.b_all * cfg.plant.c_damp_n_s_m) @ self.b_all.T
        self.a_damp = co[A_DAMP:K_LQR]
        self.a_damp[:] = np.diag(self.body.m_q_inv @ self.d_gen)
        self.d_coupling = co[D_COUPLING:C_UNITS].reshape((N_DOF, N_DOF))
        self.d_coupling[:] = self.d_gen - self.body.m_q @ np.diag(self.a_damp)
        self._design_lqr()
        self.profile = PoseProfile(self._profile_designs(), self.ts, self.s[P_PROFILE:TARGET],
                                   co[C_PROFILE:A_DAMP], self.s[TARGET:XI])
        self.in_service = np.array(cfg.units.in_service, dtype=bool)
        self.out_reasons: list[set[str]] = [set() if ok else {"config"}
                                            for ok in self.in_service]
        self._fault_clear = [0] * n          # fault-free reports in a row, per unit
        self._reheld: set[int] = set()       # DoFs held again: profile restarts at the pose
        self._oring_mm = cfg.control.oring_contact_mm
        self.coil_ok = np.ones(n, dtype=bool)
        units = self.s[P_UNITS:].reshape((N_UNIT_STATE, n))
        self.f_prev, self.f_held, self._ref_offset = units[F_PREV], units[F_HELD], \
            units[REF_OFFSET]
        self._make_allocator()
        self.xi = self.s[XI:Q_PREV]  # integral of (r - q), m and rad
        self.s[INTEG:P_PROFILE] = 1.0
        self.tick_count = 0
        self._last: CoordinatorOutput | None = None
        # Load (or compile) the kernels now, not in the first tick of a real-time loop.
        self._warm_up()

    @property
    def integrating(self) -> tuple[bool, bool, bool]:
        """Which integrators run on the next tick (the last allocation left none of their
        wrench unallocated, module doc 6.)."""
        i = self.s[INTEG:P_PROFILE]
        return bool(i[0] != 0.0), bool(i[1] != 0.0), bool(i[2] != 0.0)

    # -- design -----------------------------------------------------------------------------
    def _design_lqr(self) -> None:
        """K (one row per DoF) and the continuous closed-loop eigenvalues, (4.69)-(4.75)."""
        c = self.cfg.coordinator
        self.k = self.c[K_LQR:G_COMP].reshape((N_DOF, N_DOF))
        self.eig_s: list[np.ndarray] = []
        for i, w in enumerate((c.z, c.rx, c.ry)):
            d = design_lqr(w, float(self.a_damp[i]), self.ts, LQR_SCALE)
            self.k[i] = d.k
            self.eig_s.append(np.array(d.eig_s))

    def _profile_designs(self) -> list[ProfileDesign]:
        """Profiles of z (m), rx and ry (rad) within the shared unit speed budget (module doc)."""
        c = self.cfg.coordinator
        v = c.max_unit_speed_mm_s * 1e-3
        rates = (c.speed_share_z * v, c.speed_share_rx * v / float(np.max(np.abs(self.y))),
                 c.speed_share_ry * v / float(np.max(np.abs(self.x))))
        return [profile_from_rate(rate, c.profile_omega_c_rad_s, self.ts) for rate in rates]

    def _make_allocator(self) -> None:
        """Weights, per-unit rate limit and actuator ranges, and the allocation method."""
        cfg = self.cfg
        a = cfg.coordinator.allocation
        self.weights = AllocationWeights((a.w_fz_1_n, a.w_mx_1_nm, a.w_my_1_nm), a.r_1_n)
        self.df = np.full(self.n, a.rate_n_per_tick)
        i_max = a.coil_share * cfg.dac.current_a.max_value * cfg.current.k_current
        self.ranges = [ActuatorRange(cfg.plant.area_m2, max(cfg.dac.pressure_bar.min_value, 0.0),
                                     min(a.p_max_bar, cfg.dac.pressure_bar.max_value,
                                         cfg.pneumatic.supply_bar), i_max,
                                     cfg.plant.weight_n)] * self.n
        self._limits[:] = limit_const(self.ranges)
        model = self.model_full.with_mask(self.in_service, allow_deficient=True)
        self.allocator: Allocator
        if a.method == "qp":
            self.allocator = QpAllocator(model, self.weights, self.df, a.backend)
        else:
            self.allocator = PseudoInverseAllocator(model, self.weights, self.df)
        self._apply_model(model)

    # -- configuration changes --------------------------------------------------------------
    def _apply_model(self, model: EffectivenessModel) -> None:
        """Install an in-service mask; DoFs that cannot be held get zero weight in W, so they
        do not trade against the held ones (R keeps the QP strictly convex)."""
        self.model = model
        # f_ref = static load share of a wrench: linear, so one matrix per in-service set
        self._share[:] = np.column_stack([model.static_load_share(e) for e in np.eye(N_DOF)])
        self.c[HELD:C_PROFILE] = [1.0 if k in model.held_dofs else 0.0 for k in range(N_DOF)]
        w_z, w_rx, w_ry = (wk if k in model.held_dofs else 0.0
                           for k, wk in enumerate(self.weights.w))
        self.allocator.set_model(model, AllocationWeights((w_z, w_rx, w_ry), self.weights.r))

    @property
    def target(self) -> np.ndarray:
        """The pose target [z m, rx rad, ry rad] the profiles run to (a copy)."""
        return self.profile.target.copy()

    def set_unit_out(self, i: int, out: bool = True, reason: str = "operator") -> None:
        """Take unit ``i`` out of service for ``reason`` (its force frozen at its last
        command), or clear that reason; the unit is back in service when no reason is left
        (:data:`OUT_REASONS`), and the DoFs it makes holdable again restart their profiles
        from the pose at the next tick (no step back to an old reference)."""
        if not 0 <= i < self.n:
            raise UsageError(f"unit: expected an index in [0, {self.n - 1}], got {i}")
        if reason not in OUT_REASONS:
            raise UsageError(f"reason: expected one of {', '.join(OUT_REASONS)}, got {reason!r}")
        reasons = self.out_reasons[i]
        if out:
            reasons.add(reason)
        else:
            reasons.discard(reason)
        mask = self.in_service.copy()
        mask[i] = not reasons
        if mask[i] == self.in_service[i]:
            return
        self.f_held[i] = 0.0 if mask[i] else self.f_prev[i]
        held = set(self.model.held_dofs)
        self.in_service = mask
        self._apply_model(self.model_full.with_mask(mask, allow_deficient=True))
        self._reheld |= set(self.model.held_dofs) - held

    def _book_fault(self, i: int, fault: bool) -> None:
        """A unit's reported fault flag (module doc, 1.)."""
        if fault:
            self._fault_clear[i] = 0
            if "fault" not in self.out_reasons[i]:
                self.coil_ok[i] = False
                self.set_unit_out(i, True, "fault")
        elif "fault" in self.out_reasons[i]:
            self._fault_clear[i] += 1
            if self._fault_clear[i] >= FAULT_CLEAR_TICKS:
                self.coil_ok[i] = True
                self.set_unit_out(i, False, "fault")

    def unit_heights_mm(self, pose: Sequence[float] | np.ndarray) -> np.ndarray:
        """Every unit's height (mm) at the pose [z m, rx rad, ry rad] (small angles, B^T q)."""
        return (self.b_all.T @ np.asarray(pose, dtype=float)) * 1e3

    def floating(self, reports: Sequence[UnitReport]) -> bool:
        """Whether every unit is above the O-ring contact (``control.oring_contact_mm``): a
        first tick then takes over from the forces the units deliver (bumpless_start)."""
        return all(rep.x_mm >= self._oring_mm for rep in reports)

    def set_initial_forces(self, f_n: Sequence[float] | None = None) -> None:
        """Start from these unit forces (default: the static load share), e.g. when taking
        over a platform that already floats; the rate limit counts from them."""
        f = (self.model.static_load_share(-self.g_comp) if f_n is None
             else np.asarray(f_n, dtype=float))
        if f.shape != (self.n,) or not np.all(np.isfinite(f)):
            raise UsageError(f"initial forces: expected {self.n} finite values (N), got {f_n}")
        self.f_prev[:] = f

    def bumpless_start(self, f_n: Sequence[float]) -> None:
        """Take over a floating platform whose units already deliver ``f_n`` (N, e.g. from
        their measured pressures): the rate limit counts from them and the integrators start
        where the first tick's wrench equals ``B f`` (with the pose at its reference), so the
        hand-over does not kick the platform."""
        f = np.asarray(f_n, dtype=float)
        if f.shape != (self.n,) or not np.all(np.isfinite(f)):
            raise UsageError(f"initial forces: expected {self.n} finite values (N), got {f_n}")
        self.f_prev[:] = f
        v = np.linalg.lstsq(self.body.m_q, self.b_all @ f + self.g_comp, rcond=None)[0]
        self.xi[:] = -v / (self.k[:, 2] * LQR_SCALE)
        # N > 3: the measured split may differ from the preferred one in B's null space; hand
        # that part over slowly (time constant NULL_HANDOVER_S) so that the coils, which take
        # every fast force change, do not carry a step in it
        b = self.model.b
        a = self.model.active
        null = np.eye(a.size) - np.linalg.pinv(b) @ b
        off = np.zeros(self.n)
        off[a] = null @ (f[a] - (self._share @ (-self.g_comp))[a])
        # N = 3: no null space, no offset
        self._ref_offset[:] = off
        self.s[OFFSET_ON] = 1.0 if np.any(np.abs(off) > _NEGLIGIBLE_N) else 0.0

    def take_over(self, pose: Sequence[float], f_n: Sequence[float]) -> None:
        """Take over a floating platform at ``pose`` [z m, rx rad, ry rad] whose units deliver
        ``f_n`` (N): :meth:`bumpless_start` from the forces, :meth:`hold_here` at the pose,
        and the pose speed taken as zero for this tick (the platform may still move, its units
        landing on their own), so the output is the wrench the units already deliver; once
        they all follow, :meth:`track` takes a motion left over."""
        self.bumpless_start(f_n)
        self.hold_here(pose)
        self._taking_over = True

    def hold_here(self, pose: Sequence[float]) -> None:
        """Let the profiles rest at ``pose`` and make it the target (unless :meth:`set_target`
        gave one)."""
        q = np.asarray(pose, dtype=float)
        if not self._target_given:
            self.profile.target[:] = q
        self._started = True
        self.profile.reset(q)

    def track(self, pose: Sequence[float], speed: Sequence[float]) -> None:
        """The profiles at ``pose`` moving at ``speed`` (m/s, rad/s), coming to rest with their
        filter's time constant where the target is put (unless :meth:`set_target` gave one): a
        platform taken over while it still moves (units that were landing) is stopped along
        the profile, not pulled back to where the take-over began."""
        stop = self.profile.reset_moving(np.asarray(pose, dtype=float),
                                         np.asarray(speed, dtype=float))
        if not self._target_given:
            self.profile.target[:] = stop

    def set_target(self, z_m: float | None = None, rx_rad: float | None = None,
                   ry_rad: float | None = None) -> None:
        """Set the pose target; refuses values outside the travel or the tilt limit."""
        c = self.cfg
        lim = c.platform.tilt_limit_urad * 1e-6
        travel_mm = (0.0, c.contact.limiter_mm)
        new = self.profile.target.copy()
        for k, (val, name) in enumerate(((z_m, "z"), (rx_rad, "rx"), (ry_rad, "ry"))):
            if val is None:
                continue
            if not math.isfinite(val):
                raise UsageError(f"{name}: expected a finite number, got {val}")
            if k == 0 and not (travel_mm[0] < val * 1e3 < travel_mm[1]):
                raise UsageError(f"z: expected a height inside the travel ({travel_mm[0]:g}, "
                                 f"{travel_mm[1]:g}) mm, got {val * 1e3:g} mm")
            if k > 0 and abs(val) > lim:
                raise UsageError(f"{name}: expected |{name}| <= {lim * 1e6:g} urad "
                                 f"(platform.tilt_limit_urad), got {val * 1e6:g} urad")
            new[k] = val
        heights_mm = self.unit_heights_mm(new)
        if np.any(heights_mm <= travel_mm[0]) or np.any(heights_mm >= travel_mm[1]):
            raise UsageError("pose: expected every unit inside its travel, got unit heights "
                             + ", ".join(f"{h:.4g}" for h in heights_mm) + " mm")
        self._target_given = True
        self.profile.target[:] = new

    # -- one tick ---------------------------------------------------------------------------
    def tick(self, pose: Sequence[float], reports: Sequence[UnitReport]) -> CoordinatorOutput:
        """One coordinator tick (module doc). ``pose`` = [z m, rx rad, ry rad]."""
        q = self._checked_pose(pose, reports)
        for i, rep in enumerate(reports):
            self._book_fault(i, rep.fault)
        for k in self._reheld:
            self.profile.dofs[k].reset(float(q[k]))
        self._reheld.clear()
        n = self.n
        out = np.empty(OUT_UNITS + 3 * n)
        rep_rows = np.array(reports, dtype=float)
        f_cmd = np.empty(n)
        a = self.allocator
        if isinstance(a, QpAllocator):
            res = np.empty(n + 2 * N_DOF)
            flags = np.empty(3 * n, dtype=bool)
            code, iters, dt, i_z, i_rx, i_ry = coordinator_qp_tick(
                self.s, self.c, q, rep_rows, self.in_service, self.coil_ok, a.kernel_args(), out,
                res, flags, f_cmd)
            if code != INPUTS_OK:
                self.raise_allocation_error(code, out)
            return self.took(out, res, flags, f_cmd, iters, dt, (i_z, i_rx, i_ry))
        integ = coordinator_step(self.s, self.c, q, rep_rows, self.in_service, self.coil_ok,
                                 out)
        result = a.allocate(out[OUT_TAU_ALLOC:OUT_UNITS], self.f_prev,
                            out[OUT_UNITS:OUT_UNITS + n], out[OUT_UNITS + n:OUT_UNITS + 2 * n],
                            out[OUT_UNITS + 2 * n:])
        coordinator_finish(self.s, self.c, result.f, result.unallocated, self.in_service, f_cmd)
        return self._output(f_cmd, out, result, integ)

    def compiled_faults(self) -> np.ndarray | None:
        """What the next tick may run as :func:`coordinator_qp_tick` alone: None if it may
        not (another allocation method, a DoF to be held again), else per unit the fault flag
        (1.0 / 0.0) its report must carry for step 1. to change nothing (a unit out for a
        fault that reports it again; one in service that reports none), -1.0 if it needs
        Python whatever it reports (its fault clearing is being counted)."""
        if not isinstance(self.allocator, QpAllocator) or self._reheld:
            return None
        return np.array([(1.0 if self._fault_clear[i] == 0 else -1.0) if "fault" in r else 0.0
                         for i, r in enumerate(self.out_reasons)])

    def raise_allocation_error(self, code: int, out: np.ndarray) -> None:
        """The error of a tick whose allocation inputs (``out``) :func:`coordinator_qp_tick`
        refused with ``code``."""
        a = self.allocator
        if not isinstance(a, QpAllocator):
            raise UsageError("coordinator_qp_tick: expected the QP allocation")
        a.raise_for(code, out[OUT_TAU_ALLOC:OUT_UNITS], self.f_prev,
                    *out[OUT_UNITS:].reshape((3, self.n)))

    def took(self, out: np.ndarray, res: np.ndarray, flags: np.ndarray, f_cmd: np.ndarray,
             iters: int, dt: float, integ: tuple[bool, bool, bool]) -> CoordinatorOutput:
        """The output of a tick :func:`coordinator_qp_tick` ran (its arrays), counted."""
        a = self.allocator
        if not isinstance(a, QpAllocator):
            raise UsageError("coordinator_qp_tick: expected the QP allocation")
        status = a.status if a.model.active.size else "no units in service"
        return self._output(f_cmd, out, result_of(res, flags, status, iters, dt, a.method),
                            integ)

    def _output(self, f_cmd: np.ndarray, out: np.ndarray, result: AllocationResult,
                integ: tuple[bool, bool, bool]) -> CoordinatorOutput:
        self.tick_count += 1
        self._last = CoordinatorOutput(self.tick_count - 1, f_cmd, out[OUT_TAU_C:OUT_TAU_ALLOC],
                                       out[OUT_R:OUT_TAU_C], result, integ)
        return self._last

    def _checked_pose(self, pose: Sequence[float], reports: Sequence[UnitReport]
                      ) -> np.ndarray:
        q = np.asarray(pose, dtype=float)
        if q.shape != (N_DOF,) or not all_finite(q):
            raise UsageError(f"pose: expected {N_DOF} finite values [z m, rx rad, ry rad], got "
                             f"{pose}")
        if len(reports) != self.n:
            raise UsageError(f"reports: expected {self.n} unit reports, got {len(reports)}")
        return q

    def _warm_up(self) -> None:
        """One tick of every compiled call on copies of the state (loads or compiles them)."""
        s, n = self.s.copy(), self.n
        out = np.empty(OUT_UNITS + 3 * n)
        rep = np.zeros((n, 4))
        rep[:, X_MM] = self._oring_mm
        coordinator_step(s, self.c, np.zeros(N_DOF), rep, self.in_service, self.coil_ok, out)
        coordinator_finish(s, self.c, np.zeros(n), np.zeros(N_DOF), self.in_service,
                           np.empty(n))
        a = self.allocator
        if isinstance(a, QpAllocator):   # its solver not called: WARM_UP_SLOT
            alloc = (WARM_UP_SLOT, *a.kernel_args()[1:])
            coordinator_qp_tick(s, self.c, np.zeros(N_DOF), rep, self.in_service,
                                self.coil_ok, alloc, out, np.empty(n + 2 * N_DOF),
                                np.empty(3 * n, dtype=bool), np.empty(n))

    def held_dof_names(self) -> tuple[str, ...]:
        return tuple(DOF_NAMES[k] for k in self.model.held_dofs)

    def telemetry(self) -> dict[str, Any]:
        """JSON-able state: wrench, allocation, residual, saturation (for queries/records)."""
        o = self._last
        if o is None:
            return {"tick": 0, "started": False}
        a = o.allocation
        return {
            "tick": o.tick, "tau_c": o.tau_c.tolist(), "f_cmd": o.f_cmd.tolist(),
            "unallocated": a.unallocated.tolist(), "saturated": a.saturated.tolist(),
            "rate_limited": a.rate_limited.tolist(), "status": a.status,
            "in_service": self.in_service.tolist(), "held_dofs": list(self.held_dof_names()),
            "out_of_service": {str(i): sorted(r) for i, r in enumerate(self.out_reasons) if r},
            "integrating": list(o.integrating), "reference": o.reference.tolist(),
        }
