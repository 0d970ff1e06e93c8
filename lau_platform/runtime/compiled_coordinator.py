"""The coordinator's tick inside the compiled stretches of a platform.

:func:`coordinate` runs, for coordinator tick c of
:func:`lau_platform.runtime.compiled.platform_ticks`, what the in-process link does between
the agents' tick c and the plant's sample c
(:meth:`lau_platform.runtime.lockstep.InProcessLink.coordinate`), with the same kernels:
every unit's report (``agents.lau_agent.agent_report``) and its plausibility
(:func:`~lau_platform.runtime.hosts.report_plausible`), the triple-beam pose
(``sim.platform_dynamics.beam_measure``) and its plausibility
(:func:`~lau_platform.runtime.hosts.pose_verdict`), the coordinator's tick with the QP
allocation (``agents.coordinator.coordinator_qp_tick``: DAQP is called from it through
:func:`lau_platform.allocation.qp.solve_registered`), the log row, and the force commands
installed in the agents for tick c + 1 (``agents.lau_agent.platform_command``).

It runs a tick only when nothing in it needs Python, and otherwise returns, having changed
nothing but the beams' draws: a report that is implausible or flags a fault the coordinator
would act on (``Coordinator.compiled_faults``), a pose that is
implausible (it is kept, :data:`MEASURED`, for the Python tick), a used-up block of beam
draws, a coordinator that is taking over or whose tick needs its Python bookkeeping
(``Coordinator.compiled_ok``), or a full row buffer. Python then runs the tick as the Python
loop does. :class:`CoordinatorMirror` keeps the Python objects in step: before every
stretch and every Python tick (:meth:`~CoordinatorMirror.sync_in`) and after them
(:meth:`~CoordinatorMirror.sync_out`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numba
import numpy as np

from agents.coordinator import OUT_R, OUT_TAU_C, OUT_UNITS, UnitReport, coordinator_qp_tick
from agents.lau_agent import LauAgent, agent_report, platform_command
from lau_platform.allocation.qp import INPUTS_OK, WARM_UP_SLOT, QpAllocator
from lau_platform.platform_params import N_DOF
from lau_platform.runtime.hosts import (
    POSE_OK,
    AgentHost,
    CoordinatorHost,
    Report,
    pose_verdict,
    report_plausible,
)
from sim.platform_dynamics import beam_measure, beams_used_up

#: What :func:`coordinate` did: the tick ran; Python runs it (nothing changed); the
#: allocation's inputs were refused (the error's code is in :data:`CODE`); a force command
#: is not one an agent takes (Python installs them, and fails as it would).
RAN, IN_PYTHON, ALLOCATION_ERROR, BAD_FORCE = range(4)
#: Slots of the mirror's scalars: whether a tick may run compiled, whether this tick's pose
#: was measured (then it is at POSE), the last plausible pose's tick (-1: none) and pose, the
#: host's highest plausible height (mm), the agent sample time (s), whether the host logs,
#: since the last sync the log rows and ticks run and the first row's coordinator tick, the
#: last tick run, its iterations, solve time (s) and integrators, the allocation's code.
FAST, MEASURED = 0, 1
POSE = 2
GOOD_TICK = POSE + N_DOF
GOOD_POSE = GOOD_TICK + 1
X_HI, TS, LOG, ROWS, TICKS, FIRST, LAST, ITERS, DT = range(GOOD_POSE + N_DOF,
                                                         GOOD_POSE + N_DOF + 9)
INTEG = DT + 1
CODE = INTEG + N_DOF
N_SCALARS = CODE + 1


@numba.njit(cache=True)
def _reports(ast: Any, press: np.ndarray, f_unit: np.ndarray, faults: np.ndarray,
             x_hi: float, rep: np.ndarray) -> bool:
    """Every unit's report into ``rep`` (``UnitReport``'s columns); False if one is
    implausible or its fault flag is not the one in ``faults``
    (``Coordinator.compiled_faults``)."""
    for i in range(rep.shape[0]):
        x, v, f_d, fault = agent_report(ast[i], press[i])
        flag = 1.0 if fault else 0.0
        if flag != faults[i] or not report_plausible(x, v, f_d, f_unit[i], x_hi):
            return False
        rep[i, 0], rep[i, 1], rep[i, 2], rep[i, 3] = x, v, f_d, flag
    return True


@numba.njit(cache=True)
def _log_row(k: int, sc: np.ndarray, pose: np.ndarray, out: np.ndarray, res: np.ndarray,
             flags: np.ndarray, f_cmd: np.ndarray, in_service: np.ndarray, rows: np.ndarray,
             solve_s: np.ndarray, dt: float) -> None:
    """The host's log row of tick ``k`` (``coordinator_signals``' columns)."""
    n = f_cmd.size
    r = int(sc[ROWS])
    if r == 0:
        sc[FIRST] = k
    row = rows[r]
    row[0] = k * sc[TS]
    for j in range(N_DOF):
        row[1 + j] = pose[j]
        row[4 + j] = out[OUT_R + j]
        row[7 + j] = out[OUT_TAU_C + j]
        row[10 + j] = res[n + N_DOF + j]                 # unallocated
        row[13 + 2 * n + j] = sc[INTEG + j]
    for i in range(n):
        row[13 + i] = f_cmd[i]
        row[13 + n + i] = 1.0 if flags[i] or flags[n + i] else 0.0      # saturated
        row[16 + 2 * n + i] = 1.0 if in_service[i] else 0.0
    solve_s[r] = dt
    sc[ROWS] = r + 1


@numba.njit(cache=True)
def coordinate(k: int, q: np.ndarray, ast: Any, co: Any) -> int:
    """Coordinator tick ``k`` (module doc) on the plant's pose ``q`` and the agents' states
    ``ast``, over the mirror's arrays ``co`` (:meth:`CoordinatorMirror.arrays`); returns
    :data:`RAN` or why not."""
    (sc, rep, f_unit, f_rep, faults, press, heights, good_heights, coord, beams, out, res,
     flags, f_cmd, rows, solve_s) = co
    s, c, in_service, coil_ok, b_all, alloc = coord
    draws, beam_xy, inv, res_m, exact = beams
    sc[MEASURED] = 0.0
    if (sc[FAST] == 0.0 or beams_used_up(draws) or sc[ROWS] >= rows.shape[0]
            or not _reports(ast, press, f_unit, faults, sc[X_HI], rep)):
        return IN_PYTHON
    read = np.empty(N_DOF)
    pose = np.empty(N_DOF)
    pose[0], pose[1], pose[2] = beam_measure(q[0], q[1], q[2], draws, beam_xy, inv, res_m,
                                             exact, read)
    sc[MEASURED] = 1.0
    sc[POSE:POSE + N_DOF] = pose
    if pose_verdict(b_all, pose[0], pose[1], pose[2], heights, int(sc[GOOD_TICK]),
                    good_heights, k, sc[X_HI], sc[TS]) != POSE_OK:
        return IN_PYTHON
    sc[GOOD_TICK] = k
    sc[GOOD_POSE:GOOD_POSE + N_DOF] = pose
    good_heights[:] = heights
    code, iters, dt, i_z, i_rx, i_ry = coordinator_qp_tick(s, c, pose, rep, in_service,
                                                           coil_ok, alloc, out, res, flags,
                                                           f_cmd)
    if code != INPUTS_OK:
        sc[CODE] = code
        return ALLOCATION_ERROR
    sc[INTEG], sc[INTEG + 1], sc[INTEG + 2] = i_z, i_rx, i_ry
    for i in range(f_cmd.size):           # installed for tick k + 1 (they act from there)
        if not platform_command(ast[i], f_cmd[i]):
            return BAD_FORCE
    if sc[LOG] != 0.0:
        _log_row(k, sc, pose, out, res, flags, f_cmd, in_service, rows, solve_s, dt)
    sc[TICKS] += 1.0
    sc[LAST], sc[ITERS], sc[DT] = k, iters, dt
    f_rep[:] = f_unit             # the forces the reports gave: in force until this tick
    f_unit[:] = f_cmd
    return RAN


class CoordinatorMirror:
    """The coordinator host's, the coordinator's and the agent hosts' side of the compiled
    coordinator ticks (module doc)."""

    def __init__(self, host: CoordinatorHost, hosts: Sequence[AgentHost],
                 agents: Sequence[LauAgent], beams: tuple[Any, ...], max_ticks: int) -> None:
        self.host = host
        self._hosts = list(hosts)
        n = len(self._hosts)
        self.sc = np.zeros(N_SCALARS)
        self.sc[X_HI], self.sc[TS] = host.x_hi_mm, host.ts_s
        self._rep = np.zeros((n, 4))
        self._f_unit = np.zeros(n)      # the force in force per unit (its report's)
        self._f_rep = np.zeros(n)       # that of the last tick run's reports
        self._faults = np.zeros(n)
        self.ticks = 0                  # coordinator ticks run compiled
        self._press = np.array([a.reports_pressure for a in agents])
        self._heights = np.zeros(n)
        self._good_heights = np.zeros(n)
        self._beams = beams
        self._out = np.zeros(OUT_UNITS + 3 * n)
        self._res = np.zeros(n + 2 * N_DOF)
        self._flags = np.zeros(3 * n, dtype=bool)
        self._f_cmd = np.zeros(n)
        self._rows = np.zeros((max_ticks, len(host.schema)))
        self._solve_s = np.zeros(max_ticks)
        self._no_qp = (WARM_UP_SLOT, np.zeros(n), np.zeros(0, dtype=np.int64),
                       np.zeros((0, N_DOF)), 0.0, np.zeros((N_DOF, 0)))
        self.arrays: tuple[Any, ...] = ()
        self.sync_in()

    @property
    def measured_pose(self) -> tuple[float, float, float] | None:
        """The pose :func:`coordinate` measured for a tick it left to Python, if it did."""
        sc = self.sc
        if sc[MEASURED] == 0.0:
            return None
        return float(sc[POSE]), float(sc[POSE + 1]), float(sc[POSE + 2])

    @property
    def forces(self) -> list[float]:
        """The force commands of the last tick :func:`coordinate` computed."""
        return self._f_cmd.tolist()

    def raise_allocation_error(self) -> None:
        """The error of the allocation inputs :func:`coordinate` refused."""
        self.host.coord.raise_allocation_error(int(self.sc[CODE]), self._out)

    def sync_in(self) -> None:
        """Take up the Python objects' state: the next ticks may run compiled."""
        host, coord, sc = self.host, self.host.coord, self.sc
        a = coord.allocator
        faults = coord.compiled_faults()
        sc[FAST] = 1.0 if host.in_control and faults is not None else 0.0
        if faults is not None:
            self._faults[:] = faults
        good = host.good_pose
        sc[GOOD_TICK] = -1.0 if good is None else good[0]
        if good is not None:
            sc[GOOD_POSE:GOOD_POSE + N_DOF] = good[1]
            self._good_heights[:] = good[2]
        sc[LOG] = 1.0 if host.log.active else 0.0
        sc[ROWS] = sc[TICKS] = sc[MEASURED] = 0.0
        self._f_unit[:] = [h.force_n for h in self._hosts]
        alloc = a.kernel_args() if isinstance(a, QpAllocator) else self._no_qp
        self.arrays = (sc, self._rep, self._f_unit, self._f_rep, self._faults, self._press,
                       self._heights, self._good_heights,
                       (coord.s, coord.c, coord.in_service, coord.coil_ok, coord.b_all, alloc),
                       self._beams, self._out, self._res, self._flags, self._f_cmd, self._rows,
                       self._solve_s)

    def sync_out(self) -> None:
        """Hand the ticks run compiled since :meth:`sync_in` to the Python objects."""
        sc = self.sc
        ticks = int(sc[TICKS])
        if ticks == 0:
            return
        c_tick = int(sc[LAST])
        reports = [Report(c_tick, UnitReport(x, v, f_d, fault != 0.0), f)
                   for (x, v, f_d, fault), f in zip(self._rep.tolist(), self._f_rep.tolist(),
                                                    strict=True)]
        m = int(sc[ROWS])
        self.host.ran_compiled(reports, sc[GOOD_POSE:GOOD_POSE + N_DOF].copy(),
                               self._good_heights.copy(), ticks, float(sc[DT]),
                               self._rows[:m], int(sc[FIRST]) // self.host.ratio,
                               self._solve_s[:m])
        coord = self.host.coord
        coord.tick_count += ticks - 1
        coord.took(self._out.copy(), self._res.copy(), self._flags.copy(), self._f_cmd.copy(),
                   int(sc[ITERS]), float(sc[DT]),
                   (bool(sc[INTEG]), bool(sc[INTEG + 1]), bool(sc[INTEG + 2])))
        for h, f, f_d in zip(self._hosts, self._f_cmd.tolist(), self._rep[:, 2].tolist(),
                             strict=True):
            h.installed(c_tick, f, f_d)
        self.ticks += ticks
        sc[ROWS] = sc[TICKS] = 0.0
