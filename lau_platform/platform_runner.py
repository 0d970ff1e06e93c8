"""The in-process lockstep loop of the platform: N agents at 10 kHz, the coordinator at its rate.

Each agent tick k (time k Ts), in this order:

1. ``frames = plant.measure()``                 - every unit's sensors at k;
2. scheduled actions for tick k                 - e.g. ``coordinator.set_target(...)``,
   ``plant.set_coil_fault(i)``;
3. ``cmd_i = agent_i.tick(frames[i])``          - every agent, in unit order, with the force
   command it holds (``set_platform_command_n``);
4. if ``k % ratio == 0`` (``ratio = (1 / coordinator.rate_hz) / Ts``, an integer):
   ``pose = plant.measure_pose()`` (triple beam), ``reports = [agent_i.report()]`` (the
   estimates after step 3), ``out = coordinator.tick(pose, reports)``, then
   ``agent_i.set_platform_command_n(out.f_cmd[i])``: the new forces act from tick k + 1;
5. applied commands: ``cmd`` (``simulation.actuation_delay_ticks = 0``) or those of k - 1
   (1; at k = 0 the hold command ``(frames[i].p_sensor_bar, 0)``);
6. ``plant.step(applied)``                       - integrate [k, k+1);
7. record (per agent tick and, with the ``coord_`` prefix, per coordinator tick).

A distributed runner reproduces this order to give the same record bit for bit. Nothing in the
record depends on wall-clock time: the QP solve times (``AllocationResult.solve_time_s``) are
returned separately in :class:`PlatformRunStats` for the metrics.
"""

from __future__ import annotations

import array
import operator
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from agents.coordinator import Coordinator, CoordinatorOutput, UnitReport
from agents.lau_agent import SIGNALS, LauAgent
from lau_platform.errors import ConfigError
from lau_platform.platform_params import PlatformConfig
from lau_platform.records import Record
from lau_platform.signals import ActuatorCommand, SensorFrame
from sim.platform_plant import PlatformPlant

#: Agent signals recorded per unit (``u<i>_<name>``), a subset of :data:`SIGNALS`.
AGENT_SIGNALS: tuple[str, ...] = ("x_hat_nm", "v_hat_nm_s", "f_d_hat_n", "tau_c_n", "f_low_n",
                                  "f_high_n", "cmd_pressure_bar", "cmd_current_ma", "saturated")


@dataclass
class PlatformSystem:
    """The parts of one in-process platform run."""

    cfg: PlatformConfig
    plant: PlatformPlant
    agents: list[LauAgent]
    coordinator: Coordinator
    ratio: int


@dataclass
class PlatformRunStats:
    """Wall-clock and event data of a run that must stay out of the (deterministic) record."""

    qp_solve_s: list[float] = field(default_factory=list)


Action = Callable[[PlatformSystem], None]


def coordinator_ratio(cfg: PlatformConfig) -> int:
    """Agent ticks per coordinator tick; the coordinator period must be a multiple of Ts."""
    ratio_f = 1.0 / (cfg.coordinator.rate_hz * cfg.simulation.ts_s)
    ratio = round(ratio_f)
    if ratio < 1 or abs(ratio - ratio_f) > 1e-9 * ratio_f:
        raise ConfigError("coordinator.rate_hz", "a rate whose period is a whole number of "
                          f"samples of {cfg.simulation.ts_s:g} s", cfg.coordinator.rate_hz)
    return ratio


def build_system(cfg: PlatformConfig, *, tuning: str = "improved") -> PlatformSystem:
    """Plant (seeded from ``cfg.meta.seed``), one agent per unit in platform mode, coordinator."""
    ratio = coordinator_ratio(cfg)
    plant = PlatformPlant(cfg)
    agents = []
    for i in range(cfg.n_units):
        a = LauAgent(cfg.unit_bench_config(i), tuning=tuning, unit=f"unit{i}")
        a.set_platform_command_n(0.0)
        agents.append(a)
    coord = Coordinator(cfg)
    if cfg.units.x0_mm > 0:
        # Floating start: hand over bumplessly from what the units deliver now (their
        # pressure sensors, the agents' own-weight and magnetic-force model).
        f0 = [a.platform_force_from_frame_n(fr) for a, fr in zip(agents, plant.measure(),
                                                                 strict=True)]
        coord.bumpless_start(f0)
        for a, f in zip(agents, f0, strict=True):
            a.set_platform_command_n(f)
    return PlatformSystem(cfg, plant, agents, coord, ratio)


def truth_row(plant: PlatformPlant, frames: Sequence[SensorFrame]) -> list[float]:
    """The simulator's part of one tick's record row (pose; per unit: interferometer reading,
    height, speed, pneumatic force, coil current); for a distributed runner's simulator."""
    row = list(plant.pose)
    for u, fr in zip(plant.units, frames, strict=True):
        row += (fr.x_ifm_nm, *u.state_row())
    return row


def coordinator_row(k: int, ts_s: float, pose: Sequence[float], out: CoordinatorOutput,
                    coord: Coordinator) -> tuple[float, ...]:
    """One coordinator tick's record row (the ``coord_*`` signals); for a coordinator
    process."""
    res = out.allocation
    return (k * ts_s, *pose, *out.reference, *out.tau_c, *res.unallocated, *out.f_cmd,
            *res.saturated.astype(float), *(float(b) for b in out.integrating),
            *coord.in_service.astype(float))


def run_platform(system: PlatformSystem, n_ticks: int, record: Record, *,
                 schedule: Mapping[int, Action] | None = None,
                 progress: Callable[[int], None] | None = None) -> PlatformRunStats:
    """Run ``n_ticks`` agent ticks (module doc), adding every signal to ``record``."""
    schedule = schedule or {}
    plant, agents, coord, ratio = system.plant, system.agents, system.coordinator, system.ratio
    n = plant.n
    delay = system.cfg.simulation.actuation_delay_ticks
    if delay not in (0, 1):
        raise ConfigError("simulation.actuation_delay_ticks", "0 or 1 ticks", delay)
    pick = operator.itemgetter(*[[name for name, _ in SIGNALS].index(s) for s in AGENT_SIGNALS])
    stats = PlatformRunStats()
    # per-tick values go straight into a flat buffer of doubles (8 bytes each, no Python
    # float objects kept): a 60 s hold is 600k rows
    rows = array.array("d")
    coord_rows: list[tuple[float, ...]] = []
    prev: list[ActuatorCommand] | None = None
    extend = rows.extend
    for k in range(n_ticks):
        frames = plant.measure()
        act = schedule.get(k)
        if act is not None:
            act(system)
            frames = plant.measure()
        cmds = [a.tick(fr) for a, fr in zip(agents, frames, strict=True)]
        if k % ratio == 0:
            pose = plant.measure_pose()
            reports = [UnitReport(*a.report()) for a in agents]
            out = coord.tick(pose, reports)
            for a, f in zip(agents, out.f_cmd, strict=True):
                a.set_platform_command_n(float(f))
            stats.qp_solve_s.append(out.allocation.solve_time_s)
            coord_rows.append(coordinator_row(k, plant.ts_s, pose, out, coord))
        if delay == 0:
            applied = cmds
        else:
            applied = prev if prev is not None else [
                ActuatorCommand(fr.tick, fr.p_sensor_bar, 0.0) for fr in frames]
            prev = cmds
        # truth at k (before the step), as the single-unit runner records it
        extend(truth_row(plant, frames))
        for a in agents:
            extend(pick(a.signal_values()))
        for c in applied:
            extend((c.pressure_bar, c.current_ma))
        plant.step(applied)
        if progress is not None and k % 10000 == 0:
            progress(k)
    _add_signals(record, rows, coord_rows, n, plant.ts_s)
    return stats


def _add_signals(record: Record, rows: array.array | Sequence[Sequence[float]],
                 coord_rows: Sequence[Sequence[float]], n: int, ts: float) -> None:
    """Name the columns of the per-tick rows (truth row, agent signals, applied commands;
    a flat double buffer or a list of rows) and of the coordinator rows."""
    width = 3 + n * (5 + len(AGENT_SIGNALS) + 2)
    a = (np.frombuffer(rows, dtype=float) if isinstance(rows, array.array)
         else np.asarray(rows, dtype=float)).reshape(-1, width)
    record.add("t_s", np.arange(a.shape[0]) * ts, "s")
    record.add("z_true_nm", a[:, 0] * 1e9, "nm")
    record.add("rx_true_nrad", a[:, 1] * 1e9, "nrad")
    record.add("ry_true_nrad", a[:, 2] * 1e9, "nrad")
    col = 3
    per_unit = (("x_ifm_nm", 1.0, "nm"), ("x_true_nm", 1e9, "nm"), ("v_true_mm_s", 1e3, "mm/s"),
                ("f_pneu_n", 1.0, "N"), ("i_true_ma", 1e3, "mA"))
    for i in range(n):
        for name, scale, unit in per_unit:
            record.add(f"u{i}_{name}", a[:, col] * scale, unit)
            col += 1
    units = dict(SIGNALS)
    for i in range(n):
        for name in AGENT_SIGNALS:
            record.add(f"u{i}_{name}", a[:, col], units[name])
            col += 1
    for i in range(n):
        record.add(f"u{i}_applied_pressure_bar", a[:, col], "bar")
        record.add(f"u{i}_applied_current_ma", a[:, col + 1], "mA")
        col += 2
    c = np.array(coord_rows, dtype=float).reshape(len(coord_rows), -1)
    record.add("coord_t_s", c[:, 0], "s")
    j = 1
    for name, scale, unit in (("pose_z_nm", 1e9, "nm"), ("pose_rx_nrad", 1e9, "nrad"),
                              ("pose_ry_nrad", 1e9, "nrad"), ("ref_z_nm", 1e9, "nm"),
                              ("ref_rx_nrad", 1e9, "nrad"), ("ref_ry_nrad", 1e9, "nrad"),
                              ("tau_fz_n", 1.0, "N"), ("tau_mx_nm", 1.0, "N*m"),
                              ("tau_my_nm", 1.0, "N*m"), ("unalloc_fz_n", 1.0, "N"),
                              ("unalloc_mx_nm", 1.0, "N*m"), ("unalloc_my_nm", 1.0, "N*m")):
        record.add(f"coord_{name}", c[:, j] * scale, unit)
        j += 1
    for group, unit in (("f_cmd_n", "N"), ("saturated", "bool")):
        for i in range(n):
            record.add(f"coord_u{i}_{group}", c[:, j], unit)
            j += 1
    for dof in ("z", "rx", "ry"):
        record.add(f"coord_integrating_{dof}", c[:, j], "bool")
        j += 1
    for i in range(n):
        record.add(f"coord_u{i}_in_service", c[:, j], "bool")
        j += 1
    record.meta["time_bases"] = {"t_s": "agent ticks", "coord_t_s": "coordinator ticks "
                                 "(signals prefixed coord_)"}
