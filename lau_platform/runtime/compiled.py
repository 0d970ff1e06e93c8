"""The lockstep loop compiled: stretches of in-process ticks without Python.

:func:`lau_platform.runtime.lockstep.run` hands every stretch of ticks between two events to
one compiled call (numba) that runs, per tick k, what the Python loop does (module doc of
:mod:`lau_platform.runtime.lockstep`, steps 1-6) with the same kernels: the plant's sensors,
the host's plausibility verdict (:func:`lau_platform.runtime.hosts.sensor_verdict`), every
unit's agent tick (``agents.lau_agent.agent_tick``), the command that acts (the actuation
delay), the record's row, and the plant's sample. :func:`bench_ticks` runs the single-unit
bench (``sim.plant.plant_sample``), :func:`platform_ticks` a platform's units, rigid body
(``sim.platform_plant.platform_sample``) and coordinator, whose tick (every ``ratio``-th,
after the agents') runs in the same call (:mod:`.compiled_coordinator`; its QP solver is
called back in Python). Every scheduled action stays Python. The rows go into arrays of the
stretch's length that Python appends to the run's buffers and the hosts' logs once per
stretch.

A call returns early, before the tick's agents run, on what Python must handle: a frame a host
finds implausible (the Python loop runs that tick: its reason, the prediction in its place);
after the agents, on a coordinator tick that needs Python (:mod:`.compiled_coordinator`); or
after the tick, when the plant's kernel reports a used-up block of seeded draws (a refill)
or an error. So the same scenario, config and seed give the same record bit for bit as the
Python loop (tests/test_compiled_loop.py), which stays the path of everything else: Zenoh
links, real-time pacing, other kinds of unit.
"""

from __future__ import annotations

from array import array
from typing import Any, Protocol

import numba
import numpy as np

from agents.lau_agent import N_SIGNALS, LauAgent, agent_tick
from lau_platform.errors import UsageError
from lau_platform.runtime.compiled_coordinator import (
    ALLOCATION_ERROR,
    BAD_FORCE,
    RAN,
    CoordinatorMirror,
    coordinate,
)
from lau_platform.runtime.hosts import PLAUSIBLE, AgentHost, sensor_verdict
from lau_platform.signals import ActuatorCommand, SensorFrame
from sim.plant import BenchPlant, bench_truth, coil_open, plant_sample, readings, unit_state
from sim.platform_plant import PlatformPlant, platform_readings, platform_sample

#: Why a stretch returned: done, a frame was implausible (its tick is not run), the plant's
#: kernel reported a status after the tick, or a coordinator tick's agents ran (Python runs
#: the coordinator, then the call resumes there).
DONE, IMPLAUSIBLE, PLANT_STATUS, COORDINATOR = range(4)
#: Columns of a bench tick's simulator row: the sensor frame (interferometer nm, its fault
#: flag, encoder um, pressure bar), then the truth of ``sim.plant.bench_truth``.
SIM_COLUMNS = 10
#: A platform tick's simulator row: the true pose, then per unit its interferometer reading
#: and true state (``sim.platform_plant.unit_truth``).
POSE_COLUMNS, UNIT_COLUMNS = 3, 5
#: Slots of a unit's last plausible frame: tick (-1: none), interferometer nm, its fault flag,
#: encoder um, pressure bar.
GOOD_TICK, GOOD_IFM, GOOD_FAULT, GOOD_ENC, GOOD_P = range(5)
#: Longest stretch of one call (1 s at 10 kHz): the rows' arrays are this long, and a stop
#: request is seen at least this often.
STRETCH_MAX_TICKS = 10000


class Rows(Protocol):
    """The run's per-tick buffers (``lau_platform.runtime.lockstep.Rows``)."""

    sim: array[float]
    applied: array[float]


@numba.njit(cache=True)
def _plausible(lim: np.ndarray, good: np.ndarray, k: int, x_ifm: float, fault: bool,
               x_enc: float, p: float) -> bool:
    """The host's verdict on one unit's frame of tick ``k``; a plausible one becomes ``good``."""
    if sensor_verdict(lim, good[GOOD_TICK], good[GOOD_IFM], good[GOOD_FAULT] != 0.0,
                      good[GOOD_ENC], float(k), x_ifm, fault, x_enc, p) != PLAUSIBLE:
        return False
    good[GOOD_TICK], good[GOOD_IFM], good[GOOD_ENC], good[GOOD_P] = float(k), x_ifm, x_enc, p
    good[GOOD_FAULT] = 1.0 if fault else 0.0
    return True


@numba.njit(cache=True)
def _applied(delay: int, k: int, p_cmd: float, i_cmd: float, p_sensor: float,
             last_cmd: np.ndarray) -> tuple[float, float]:
    """The command that acts during [k, k+1) (:mod:`lau_platform.actuation`): the one just
    sent (delay 0), the hold command (measured pressure, no current) before the first one
    acts, or the one of tick k - 1, kept in ``last_cmd`` (which takes the one just sent)."""
    if delay == 0:
        p_app, i_app = p_cmd, i_cmd
    elif k == 0:
        p_app, i_app = p_sensor, 0.0
    else:
        p_app, i_app = last_cmd[0], last_cmd[1]
    last_cmd[0], last_cmd[1] = p_cmd, i_cmd
    return p_app, i_app


@numba.njit(cache=True)
def bench_ticks(k0: int, k1: int, delay: int, pst: np.ndarray, pc: np.ndarray,
                table: np.ndarray, mem: np.ndarray, ast: np.ndarray, aco: np.ndarray,
                lim: np.ndarray, good: np.ndarray, last_cmd: np.ndarray, sim_rows: np.ndarray,
                agent_rows: np.ndarray, applied_rows: np.ndarray) -> tuple[int, int, int]:
    """Ticks ``k0 .. k1 - 1`` of the bench (module doc) over the plant's state row ``pst``
    and constants ``pc`` (magnet ``table``, ``mem``), the agent's state ``ast`` and
    constants ``aco``, the host's limits ``lim`` and last plausible frame ``good``;
    ``last_cmd`` holds the command sent at the tick before. Row ``k - k0`` of the three row
    arrays is tick k's. Returns ``(next tick, why, plant status)``."""
    for k in range(k0, k1):
        x_ifm, fault, x_enc, p = readings(pst, pc, k)                         # 1. sensors
        if not _plausible(lim, good, k, x_ifm, fault, x_enc, p):
            return k, IMPLAUSIBLE, 0
        p_cmd, i_cmd = agent_tick(ast, aco, float(k), x_ifm, fault, x_enc, p,  # 3. agent
                                  coil_open(pst))
        p_app, i_app = _applied(delay, k, p_cmd, i_cmd, p, last_cmd)          # 4. applied
        r = k - k0                                                            # 5. record
        row = sim_rows[r]
        row[0], row[1], row[2], row[3] = x_ifm, 1.0 if fault else 0.0, x_enc, p
        row[4], row[5], row[6], row[7], row[8], row[9] = bench_truth(pst, pc, table, mem)
        agent_rows[r, :] = ast[:N_SIGNALS]
        applied_rows[r, 0], applied_rows[r, 1] = p_app, i_app
        status = plant_sample(pst, pc, table, mem, p_app, i_app)             # 6. plant
        if status != 0:
            return k + 1, PLANT_STATUS, status
    return k1, DONE, 0


@numba.njit(cache=True)
def _platform_agents(k: int, states: np.ndarray, consts: np.ndarray, frames: np.ndarray,
                     cmds: np.ndarray, ast: Any, aco: Any, lim: np.ndarray, good: np.ndarray,
                     last_cmd: np.ndarray, delay: int) -> bool:
    """Steps 1-4 of tick ``k`` on a platform: every unit's sensors, its host's verdict, its
    agent's tick and the command that acts, into ``cmds``; False (nothing run) if a frame is
    implausible."""
    platform_readings(states, consts, k, frames)
    for i in range(states.shape[0]):
        if not _plausible(lim[i], good[i], k, frames[i, 0], frames[i, 1] != 0.0,
                          frames[i, 2], frames[i, 3]):
            return False
    for i in range(states.shape[0]):
        p_sensor = frames[i, 3]
        p_cmd, i_cmd = agent_tick(ast[i], aco[i], float(k), frames[i, 0], frames[i, 1] != 0.0,
                                  frames[i, 2], p_sensor, coil_open(states[i]))
        cmds[i, 0], cmds[i, 1] = _applied(delay, k, p_cmd, i_cmd, p_sensor, last_cmd[i])
    return True


@numba.njit(cache=True)
def platform_ticks(k0: int, k1: int, resume: bool, ratio: int, delay: int, q: np.ndarray,
                   h_s: float, states: np.ndarray, consts: np.ndarray, act: np.ndarray,
                   stage: np.ndarray, body: np.ndarray, units: np.ndarray, tables: np.ndarray,
                   mems: np.ndarray, hv: np.ndarray, frames: np.ndarray, cmds: np.ndarray,
                   ast: Any, aco: Any, lim: np.ndarray, good: np.ndarray, last_cmd: np.ndarray,
                   logged: np.ndarray, sim_rows: np.ndarray, agent_rows: np.ndarray,
                   applied_rows: np.ndarray, co: Any) -> tuple[int, int, int, int]:
    """Ticks ``k0 .. k1 - 1`` of a platform (module doc): the pose and speeds ``q`` (6, in
    place), the rigid body's and units' arrays of ``sim.platform_plant.platform_sample``,
    unit i's agent arrays ``ast[i]``, ``aco[i]`` (tuples of the agents' own arrays: one
    compilation per number of units), its host's ``lim[i]``, ``good[i]`` and
    ``last_cmd[i]``; ``logged`` the agent signals the logs keep. A coordinator tick (every
    ``ratio``-th) runs after the agents (:mod:`.compiled_coordinator`, over the arrays
    ``co``), or the call returns for Python to run it (why: the plant status slot); called
    again with ``resume`` from that tick, it finishes it. Row ``k - k0`` of the row
    arrays is tick k's (``agent_rows[i]`` unit i's). Returns ``(next tick, why, plant
    status, unit of an input error or -1)``."""
    n = states.shape[0]
    for k in range(k0, k1):
        if not (resume and k == k0):
            if not _platform_agents(k, states, consts, frames, cmds, ast, aco, lim, good,
                                    last_cmd, delay):                       # 1.-4.
                return k, IMPLAUSIBLE, 0, -1
            if k % ratio == 0:
                how = coordinate(k, q, ast, co)
                if how != RAN:
                    return k, COORDINATOR, how, -1
        r = k - k0                                                        # 5. record
        for i in range(n):
            a = ast[i]
            for j in range(logged.shape[0]):
                agent_rows[i, r, j] = a[logged[j]]
            applied_rows[r, 2 * i], applied_rows[r, 2 * i + 1] = cmds[i, 0], cmds[i, 1]
        row = sim_rows[r]
        row[0], row[1], row[2] = q[0], q[1], q[2]
        for i in range(n):
            c = POSE_COLUMNS + UNIT_COLUMNS * i
            row[c] = frames[i, 0]
            row[c + 1], row[c + 2], row[c + 3], row[c + 4] = unit_state(states[i], consts[i])
        status, unit, q[0], q[1], q[2], q[3], q[4], q[5] = platform_sample(   # 6. plant
            q[0], q[1], q[2], q[3], q[4], q[5], h_s, cmds, states, consts, act, stage, body,
            units, tables, mems, hv)
        if status != 0:
            return k + 1, PLANT_STATUS, status, unit
    return k1, DONE, 0, -1


class _Stretches:
    """What the compiled stretches of a run share: the hosts' side of the Python objects
    they stand for (the last plausible frames, the logs, the links' kept commands)."""

    def __init__(self, link: Any) -> None:
        self._link = link
        self._hosts: list[AgentHost] = list(link.hosts)
        self._agents: list[LauAgent] = []
        for h in self._hosts:
            if not isinstance(h.agent, LauAgent) or h.rules is None:
                raise UsageError("compiled loop: expected LAU agents with sensor rules")
            self._agents.append(h.agent)
        self._delay = link.system.delay_ticks
        n = len(self._hosts)
        self._lim = np.stack([h.rules.limits.hot for h in self._hosts if h.rules is not None])
        self._good = np.zeros((n, 5))
        self._last_cmd = np.zeros((n, 2))
        #: the frames of the last tick a stretch ran (plausible: the hosts' last good ones)
        self.last_frames: list[SensorFrame] = []
        self.ticks = 0     # ticks run compiled

    @property
    def coordinator_ticks(self) -> int:
        """The coordinator ticks that ran compiled."""
        return 0

    def ready(self, k: int) -> bool:
        """Whether tick ``k`` can be compiled: every agent has started (its first frame goes
        through Python) and none holds on its own (a lost coordinator's units)."""
        return all(a.started for a in self._agents) and all(
            h.last_tick >= 0 and h.hold is None for h in self._hosts)

    def stretch_end(self, k: int) -> int:
        """Where a stretch from ``k`` ends at the latest."""
        return k + STRETCH_MAX_TICKS

    def _sync_in(self, k0: int) -> None:
        for i, h in enumerate(self._hosts):
            g = h.last_good
            self._good[i] = ((-1.0, 0.0, 0.0, 0.0, 0.0) if g is None else
                             (float(g.tick), g.x_ifm_nm, 1.0 if g.ifm_fault else 0.0,
                              g.x_enc_um, g.p_sensor_bar))
        if self._delay:
            sent = self._link.take_sent(k0 - 1)
            if sent is not None:
                self._last_cmd[:] = [(c.pressure_bar, c.current_ma) for c in sent]

    def _append(self, rows: Rows, k: int, n: int, sim: np.ndarray, applied: np.ndarray,
                signals: Any) -> None:
        """The first ``n`` rows of a call from tick ``k`` on: the simulator's and the applied
        commands' to the run's buffers, host i's signals (``signals[i]``) to its log."""
        rows.sim.frombytes(sim[:n].tobytes())
        rows.applied.frombytes(applied[:n].tobytes())
        for h, sig in zip(self._hosts, signals, strict=True):
            h.log.extend_rows(k, sig[:n])

    def _sync_out(self, k0: int, k: int, coil_faults: list[bool]) -> None:
        if k == k0:
            return
        frames = []
        for host, g, coil in zip(self._hosts, self._good.tolist(), coil_faults, strict=True):
            tick, x_ifm, fault, x_enc, p = g
            frame = SensorFrame(int(tick), x_ifm, fault != 0.0, x_enc, p, coil)
            host.ran_to(frame)
            frames.append(frame)
        self.last_frames = frames
        if self._delay:
            self._link.keep_sent(k - 1, [ActuatorCommand(k - 1, p, i)
                                         for p, i in self._last_cmd.tolist()])
        self.ticks += k - k0


class CompiledBench(_Stretches):
    """The in-process bench's stretches of ticks through :func:`bench_ticks`, kept in step
    with the plant's tick counter and blocks of draws, the host and the link."""

    def __init__(self, link: Any, plant: BenchPlant) -> None:
        super().__init__(link)
        self._agent = self._agents[0]
        self._unit = plant.unit
        n = STRETCH_MAX_TICKS
        self._sim = np.zeros((n, SIM_COLUMNS))
        self._signals = np.zeros((n, N_SIGNALS))
        self._applied = np.zeros((n, 2))
        self._call(0, 0)   # load (or compile) the kernel now, not in the first stretch

    def _call(self, k0: int, k1: int) -> tuple[int, int, int]:
        u, a = self._unit, self._agent
        return bench_ticks(k0, k1, self._delay, u.sample_state, u.sample_constants,
                           u.magnet_table, u.magnet_memory, a.state, a.constants,
                           self._lim[0], self._good[0], self._last_cmd[0], self._sim,
                           self._signals, self._applied)

    def run(self, k0: int, k1: int, rows: Rows | None) -> int:
        """Ticks ``k0 .. k1 - 1`` (at most :data:`STRETCH_MAX_TICKS`); returns the tick it
        stopped at: ``k1``, or an implausible frame's tick (not run: Python runs it). With
        ``rows``, the rows of every tick run are appended to them and to the host's log."""
        self._sync_in(k0)
        unit = self._unit
        k = k0
        while k < k1:
            k_next, why, status = self._call(k, k1)
            if rows is not None:
                self._append(rows, k, k_next - k, self._sim, self._applied, [self._signals])
            if why == PLANT_STATUS:
                # the tick ran; the plant reports it (an error raises, as its step would)
                unit.tick = k_next - 1
                p_app, i_app = self._applied[k_next - 1 - k].tolist()
                unit.check_status(status, ActuatorCommand(k_next - 1, p_app, i_app))
            k = k_next
            if why == IMPLAUSIBLE:
                break
        unit.tick = k
        self._sync_out(k0, k, [unit.coil_fault])
        return k


class CompiledPlatform(_Stretches):
    """A platform's stretches of ticks through :func:`platform_ticks`, kept in step with the
    plant (pose, tick counters, blocks of draws), the hosts and the link; on a coordinator
    tick the agents' reports go to the coordinator host and its force commands to the
    hosts, in Python, as in :meth:`lau_platform.runtime.lockstep.InProcessLink.send`."""

    def __init__(self, link: Any, plant: PlatformPlant) -> None:
        super().__init__(link)
        self._plant = plant
        self._ratio = link.system.ratio
        n = len(self._agents)
        self._ast = tuple(a.state for a in self._agents)
        self._aco = tuple(a.constants for a in self._agents)
        self._logged = np.array(self._hosts[0].logged_columns, dtype=np.int64)
        self._q = np.zeros(6)
        self._frames = np.zeros((n, 4))
        self._cmds = np.zeros((n, 2))
        m = STRETCH_MAX_TICKS
        self._sim = np.zeros((m, POSE_COLUMNS + UNIT_COLUMNS * n))
        self._signals = np.zeros((n, m, self._logged.shape[0]))
        self._applied = np.zeros((m, 2 * n))
        if link.coordinator is None:
            raise UsageError("compiled platform: expected a coordinator")
        self._mirror = CoordinatorMirror(link.coordinator, self._hosts, self._agents,
                                         plant.ifm.kernel_args, m // self._ratio + 2)
        self._call(0, 0, False)   # load (or compile) the kernel now, not in the first stretch

    @property
    def coordinator_ticks(self) -> int:
        return self._mirror.ticks

    def _call(self, k0: int, k1: int, resume: bool) -> tuple[int, int, int, int]:
        p = self._plant
        return platform_ticks(k0, k1, resume, self._ratio, self._delay, self._q, p.substep_s,
                              p.states, p.consts, p.latched, p.stages, p.body_params,
                              p.unit_params, p.tables, p.mems, p.unit_motion, self._frames,
                              self._cmds, self._ast, self._aco, self._lim, self._good,
                              self._last_cmd, self._logged, self._sim, self._signals,
                              self._applied, self._mirror.arrays)

    def run(self, k0: int, k1: int, rows: Rows | None) -> int:
        """Ticks ``k0 .. k1 - 1``; returns the tick it stopped at (:meth:`CompiledBench.run`)."""
        plant, hosts = self._plant, self._hosts
        for h in hosts:
            h.force_ready(k0)   # in one process the coordinator's command is always there
        self._sync_in(k0)
        self._mirror.sync_in()
        self._q[:] = (*plant.pose, *plant.velocity)
        k, resume = k0, False
        while k < k1:
            k_next, why, status, unit = self._call(k, k1, resume)
            n = k_next - k
            if rows is not None:
                self._append(rows, k, n, self._sim, self._applied, self._signals)
            plant.advance_to(k_next, self._q)
            if why == PLANT_STATUS:
                cmds = [ActuatorCommand(k_next - 1, p, i)
                        for p, i in self._applied[n - 1].reshape(-1, 2).tolist()]
                plant.tick -= 1     # the plant reports the tick it ran
                plant.check_status(status, unit, cmds, plant.pose)
                plant.tick += 1
            k, resume = k_next, why == COORDINATOR
            if resume:
                self._coordinate(k, status)
            elif why == IMPLAUSIBLE:
                break
        self._mirror.sync_out()
        self._sync_out(k0, k, [u.coil_fault for u in plant.units])
        return k

    def _coordinate(self, c: int, how: int) -> None:
        """Coordinator tick ``c`` in Python, its agents ticked (``how``: why not compiled):
        their reports, the coordinator's tick on the pose at ``c``, its force commands
        offered and installed for tick ``c + 1``."""
        mirror = self._mirror
        mirror.sync_out()
        if how == ALLOCATION_ERROR:
            mirror.raise_allocation_error()
        if how == BAD_FORCE:
            for h, f in zip(self._hosts, mirror.forces, strict=True):
                h.offer_force(c, f)
                h.force_ready(c + 1)     # fails as the Python loop's install does
        else:
            self._python_coordinate(c, mirror.measured_pose or self._plant.measure_pose())
        mirror.sync_in()

    def _python_coordinate(self, c: int, pose: tuple[float, float, float]) -> None:
        reports = []
        for h, g, u in zip(self._hosts, self._good.tolist(), self._plant.units, strict=True):
            h.ran_to(SensorFrame(c, g[GOOD_IFM], g[GOOD_FAULT] != 0.0, g[GOOD_ENC], g[GOOD_P],
                                 u.coil_fault))
            reports.append(h.report(c))
        self._link.coordinate(c, pose, reports)
        for h in self._hosts:
            h.force_ready(c + 1)
