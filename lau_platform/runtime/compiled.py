"""The lockstep loop of a lone unit, compiled: ticks of the in-process bench without Python.

:func:`lau_platform.runtime.lockstep.run` hands every stretch of ticks between two events (a
scheduled action, a progress report, the end) to :func:`bench_ticks`, one compiled call
(numba) that runs, per tick k, what the Python loop does (:mod:`lau_platform.runtime.lockstep`,
steps 1-6) with the same kernels: the plant's sensors (``sim.plant.readings``), the host's
plausibility verdict (:func:`lau_platform.runtime.hosts.sensor_verdict`), the agent's tick
(``agents.lau_agent.agent_tick``), the command that acts (the actuation delay), the record's
row, and the plant's sample (``sim.plant.plant_sample``). The rows go into arrays of the
stretch's length that Python appends to the run's buffers once per stretch.

The call returns early, before the tick's agent runs, on what Python must handle: a frame the
host finds implausible (the Python loop runs that tick: its reason, the prediction in its
place), or after the tick, when the plant's kernel reports a used-up block of seeded draws (a
refill) or an error. So the same scenario, config and seed give the same record bit for bit
as the Python loop (tests/test_compiled_loop.py), which stays the path of everything else:
platforms, Zenoh links, real-time pacing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numba
import numpy as np

from agents.lau_agent import N_SIGNALS, LauAgent, agent_tick
from lau_platform.errors import UsageError
from lau_platform.runtime.hosts import PLAUSIBLE, AgentHost, sensor_verdict
from lau_platform.signals import ActuatorCommand, SensorFrame
from sim.plant import BenchPlant, bench_truth, coil_open, plant_sample, readings

if TYPE_CHECKING:
    from lau_platform.runtime.lockstep import Rows

#: Why :func:`bench_ticks` returned: the stretch is done, a frame was implausible (its tick is
#: not run), or the plant's kernel reported a status after the tick (:attr:`plant_status`).
DONE, IMPLAUSIBLE, PLANT_STATUS = range(3)
#: Columns of a tick's simulator row: the sensor frame (interferometer nm, its fault flag,
#: encoder um, pressure bar), then the truth of ``sim.plant.bench_truth``.
SIM_COLUMNS = 10
#: Slots of the last plausible frame: tick (-1: none), interferometer nm, its fault flag,
#: encoder um, pressure bar.
GOOD_TICK, GOOD_IFM, GOOD_FAULT, GOOD_ENC, GOOD_P = range(5)
#: Longest stretch of one call (1 s at 10 kHz): the rows' arrays are this long, and a stop
#: request is seen at least this often.
STRETCH_MAX_TICKS = 10000


@numba.njit(cache=True)
def bench_ticks(k0: int, k1: int, delay: int, pst: np.ndarray, pc: np.ndarray,
                table: np.ndarray, mem: np.ndarray, ast: np.ndarray, aco: np.ndarray,
                lim: np.ndarray, good: np.ndarray, last_cmd: np.ndarray, sim_rows: np.ndarray,
                agent_rows: np.ndarray, applied_rows: np.ndarray) -> tuple[int, int, int]:
    """Ticks ``k0 .. k1 - 1`` of the bench (module doc) over the plant's state row ``pst``
    and constants ``pc`` (magnet ``table``, ``mem``), the agent's state ``ast`` and
    constants ``aco``, the host's limits ``lim`` and last plausible frame ``good``;
    ``last_cmd`` holds the command sent at the tick before (it acts now with a delay of 1).
    Row ``k - k0`` of the three row arrays is tick k's. Returns ``(next tick, why,
    plant status)``."""
    for k in range(k0, k1):
        x_ifm, ifm_fault, x_enc, p = readings(pst, pc, k)                     # 1. sensors
        verdict = sensor_verdict(lim, good[GOOD_TICK], good[GOOD_IFM], good[GOOD_FAULT] != 0.0,
                                 good[GOOD_ENC], float(k), x_ifm, ifm_fault, x_enc, p)
        if verdict != PLAUSIBLE:
            return k, IMPLAUSIBLE, 0
        good[GOOD_TICK], good[GOOD_IFM], good[GOOD_ENC], good[GOOD_P] = (float(k), x_ifm,
                                                                         x_enc, p)
        good[GOOD_FAULT] = 1.0 if ifm_fault else 0.0
        p_cmd, i_cmd = agent_tick(ast, aco, float(k), x_ifm, ifm_fault, x_enc, p,   # 3. agent
                                  coil_open(pst))
        if delay == 0:                                                        # 4. applied
            p_app, i_app = p_cmd, i_cmd
        elif k == 0:
            p_app, i_app = p, 0.0        # the hold command: measured pressure, no current
        else:
            p_app, i_app = last_cmd[0], last_cmd[1]
        last_cmd[0], last_cmd[1] = p_cmd, i_cmd
        r = k - k0                                                            # 5. record
        row = sim_rows[r]
        row[0], row[1], row[2], row[3] = x_ifm, 1.0 if ifm_fault else 0.0, x_enc, p
        row[4], row[5], row[6], row[7], row[8], row[9] = bench_truth(pst, pc, table, mem)
        agent_rows[r, :] = ast[:N_SIGNALS]
        applied_rows[r, 0], applied_rows[r, 1] = p_app, i_app
        status = plant_sample(pst, pc, table, mem, p_app, i_app)             # 6. plant
        if status != 0:
            return k + 1, PLANT_STATUS, status
    return k1, DONE, 0


class CompiledBench:
    """The in-process bench's stretches of ticks through :func:`bench_ticks`, kept in step
    with the Python objects they stand for: the plant's tick counter and blocks of draws,
    the host's last plausible frame and log, the link's command of the last tick."""

    def __init__(self, link: Any, plant: BenchPlant) -> None:
        self._link = link
        self._host: AgentHost = link.hosts[0]
        agent = self._host.agent
        rules = self._host.rules
        if not isinstance(agent, LauAgent) or rules is None:
            raise UsageError("compiled bench loop: expected a LAU agent with sensor rules")
        self._agent = agent
        self._unit = plant.unit
        self._delay = link.system.delay_ticks
        self._lim = rules.limits.hot
        self._good = np.zeros(5)
        #: the frame of the last tick a stretch ran (plausible: the host's last good one)
        self.last_frame: SensorFrame | None = None
        self.ticks = 0     # ticks run compiled
        self._last_cmd = np.zeros(2)
        n = STRETCH_MAX_TICKS
        self._sim = np.zeros((n, SIM_COLUMNS))
        self._signals = np.zeros((n, N_SIGNALS))
        self._applied = np.zeros((n, 2))
        # Load (or compile) the kernel now, not in the run's first stretch: no ticks.
        unit = self._unit
        bench_ticks(0, 0, self._delay, unit.sample_state, unit.sample_constants,
                    unit.magnet_table, unit.magnet_memory, agent.state, agent.constants,
                    self._lim, self._good.copy(), self._last_cmd.copy(), self._sim,
                    self._signals, self._applied)

    def ready(self) -> bool:
        """Whether the next tick can be compiled: the agent has started (its first frame
        goes through Python)."""
        return self._agent.started and self._host.last_tick >= 0

    def run(self, k0: int, k1: int, rows: Rows | None) -> int:
        """Ticks ``k0 .. k1 - 1`` (at most :data:`STRETCH_MAX_TICKS`); returns the tick it
        stopped at: ``k1``, or an implausible frame's tick (not run: Python runs it). With
        ``rows``, the rows of every tick run are appended to them and to the host's log."""
        self._sync_in(k0)
        unit = self._unit
        k = k0
        while k < k1:
            k_next, why, status = bench_ticks(
                k, k1, self._delay, unit.sample_state, unit.sample_constants,
                unit.magnet_table, unit.magnet_memory, self._agent.state,
                self._agent.constants, self._lim, self._good, self._last_cmd, self._sim,
                self._signals, self._applied)
            if rows is not None:
                self._append(rows, k, k_next - k)
            if why == PLANT_STATUS:
                # the tick ran; the plant reports it (an error raises, as its step would)
                unit.tick = k_next - 1
                p_app, i_app = self._applied[k_next - 1 - k].tolist()
                unit.check_status(status, ActuatorCommand(k_next - 1, p_app, i_app))
            k = k_next
            if why == IMPLAUSIBLE:
                break
        self._sync_out(k0, k)
        self.ticks += k - k0
        return k

    def _sync_in(self, k0: int) -> None:
        good = self._host.last_good
        self._good[:] = ((-1.0, 0.0, 0.0, 0.0, 0.0) if good is None else
                         (float(good.tick), good.x_ifm_nm, 1.0 if good.ifm_fault else 0.0,
                          good.x_enc_um, good.p_sensor_bar))
        if self._delay:
            sent = self._link.take_sent(k0 - 1)
            if sent is not None:
                self._last_cmd[:] = sent.pressure_bar, sent.current_ma

    def _sync_out(self, k0: int, k: int) -> None:
        self._unit.tick = k
        if k == k0:
            return
        tick, x_ifm, fault, x_enc, p = self._good.tolist()
        frame = self.last_frame = SensorFrame(int(tick), x_ifm, fault != 0.0, x_enc, p,
                                              self._unit.coil_fault)
        self._host.ran_to(frame)
        if self._delay:
            p_cmd, i_cmd = self._last_cmd.tolist()
            self._link.keep_sent(k - 1, ActuatorCommand(k - 1, p_cmd, i_cmd))

    def _append(self, rows: Rows, k: int, n: int) -> None:
        rows.sim.frombytes(self._sim[:n].tobytes())
        rows.applied.frombytes(self._applied[:n].tobytes())
        self._host.log.extend_rows(k, self._signals[:n])
