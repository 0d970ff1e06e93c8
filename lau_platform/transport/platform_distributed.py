"""Distributed platform runs: simulator (the clock), N agents and the coordinator as processes.

:func:`run_platform_distributed` is ``lau_platform.platform_runner.run_platform`` with the
agents and the coordinator on the other side of Zenoh. Per agent tick k, in the in-process
order:

1. ``frames = plant.measure()``; scheduled actions of tick k (a pose target is a ``move``
   query the coordinator acknowledges before frame k leaves, so it is in force at the first
   coordinator tick >= k; a coil fault is local to the plant);
2. SENSOR k of every unit; if ``k % ratio == 0`` the POSE k frame (triple beam) as well;
3. each agent ticks k with the force command of the last coordinator tick before k (it waits
   for that FORCE frame if it is not there yet) and returns ACTUATOR k; on coordinator ticks it
   also sends REPORT k, from which the coordinator (with POSE k) computes FORCE k for tick k+1;
4. the simulator applies ACTUATOR k (delay 0) or k-1 (delay 1), steps, and records the truth.

Agents' signals and the coordinator's rows come from their signal logs after the last tick, so
the per-tick traffic is SENSOR + ACTUATOR per unit, and POSE + N REPORT + N FORCE per
coordinator tick. The record has the columns of the in-process runner (its
``_add_signals``); the test compares the two bit for bit.
"""

from __future__ import annotations

import contextlib
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.lau_agent import SIGNALS
from lau_platform.errors import TransportError
from lau_platform.records import Record
from lau_platform.signals import ActuatorCommand
from lau_platform.transport.coordinator_node import row_floats, send_move
from lau_platform.transport.distributed import (
    Children,
    _connectable,
    _wait_ready,
    cli_command,
    realtime_deadline,
    write_config_json,
)
from lau_platform.transport.keys import Keys
from lau_platform.transport.session import Endpoints, ZenohSession, endpoints_for
from lau_platform.transport.sim_node import SimNode


class RemoteCoordinator:
    """The coordinator seen from the simulator: what scenario schedules call."""

    def __init__(self, sim: SimNode, timeout_s: float = 5.0) -> None:
        self.sim = sim
        self.timeout_s = timeout_s
        self.last_telemetry: dict[str, Any] = {}

    def telemetry(self) -> dict[str, Any]:
        """The coordinator process's telemetry (kept in ``last_telemetry``)."""
        from lau_platform.transport.commands import query_telemetry

        rows = query_telemetry(self.sim.session, self.sim.keys.telemetry("coordinator",
                                                                           "coord"),
                               self.timeout_s)
        if not rows:
            raise TransportError("coordinator: no telemetry reply")
        self.last_telemetry = rows[0]
        return rows[0]

    def held_dof_names(self) -> tuple[str, ...]:
        """DoFs the coordinator holds, from its last telemetry (as Coordinator's)."""
        t = self.last_telemetry or self.telemetry()
        return tuple(t.get("coordinator", {}).get("held_dofs", ()))

    def qp_solve_times_s(self) -> list[float]:
        """Solve times of every QP of the logged run (wall clock; metrics only)."""
        from lau_platform.transport.codec import decode_json_object, encode_json

        for reply in self.sim.session.get(
                self.sim.keys.signal_log("coordinator", "coord"),
                payload=encode_json({"op": "qp_times"}), timeout=self.timeout_s):
            if reply.ok is not None:
                return [float(v) for v in decode_json_object(
                    reply.ok.payload.to_bytes(), "qp times").get("qp_solve_s", [])]
        raise TransportError("coordinator: no reply with the QP solve times")

    def set_target(self, z_m: float | None = None, rx_rad: float | None = None,
                   ry_rad: float | None = None) -> dict[str, Any]:
        """Synchronous pose request (exact SI floats); UsageError with the reason if refused."""
        req = {k: v for k, v in (("z_m", z_m), ("rx_rad", rx_rad), ("ry_rad", ry_rad))
               if v is not None}
        return send_move(self.sim.session, self.sim.keys, req, self.timeout_s)


@dataclass
class DistributedPlatformSystem:
    """What a platform scenario's schedule actions get in a distributed run: the real plant
    (coil faults are the simulator's), the remote coordinator, the config and the ratio."""

    cfg: Any
    plant: Any
    coordinator: RemoteCoordinator
    ratio: int
    agents: tuple[()] = ()


#: Stats that depend on the wall clock: reported, never stored in the record.
_WALL_CLOCK = ("wall_s", "real_time_factor", "overruns")

def coordinator_ratio(cfg: Any) -> int:
    """Agent ticks per coordinator tick (the rule of ``platform_runner.coordinator_ratio``:
    the coordinator period must be a whole number of samples)."""
    from lau_platform.errors import ConfigError

    ratio_f = 1.0 / (cfg.coordinator.rate_hz * cfg.simulation.ts_s)
    ratio = round(ratio_f)
    if ratio < 1 or abs(ratio - ratio_f) > 1e-9 * ratio_f:
        raise ConfigError("coordinator.rate_hz", "a rate whose period is a whole number of "
                          f"samples of {cfg.simulation.ts_s:g} s", cfg.coordinator.rate_hz)
    return ratio


def is_platform(cfg: Any) -> bool:
    """True for a PlatformConfig (it has units), False for a single-unit BenchConfig."""
    return hasattr(cfg, "units") and hasattr(cfg, "coordinator")


def unit_ids(cfg: Any) -> list[str]:
    """Unit ids of a platform config: ``unit0 .. unit<N-1>``."""
    return [f"unit{i}" for i in range(cfg.n_units)]


def run_platform_distributed(system: DistributedPlatformSystem, sim: SimNode, n_ticks: int,
                             record: Record | None, *,
                             schedule: Mapping[int, Callable[[Any], None]] | None = None,
                             realtime: bool = False, stop: threading.Event | None = None,
                             progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run ``n_ticks`` agent ticks over Zenoh (module doc); returns transport statistics and,
    with a record, adds the in-process runner's signals to it."""
    from lau_platform.platform_runner import AGENT_SIGNALS, _add_signals, truth_row

    schedule = schedule or {}
    plant, ratio = system.plant, system.ratio
    units = list(sim.units)
    n = len(units)
    delay = system.cfg.simulation.actuation_delay_ticks
    ts = plant.ts_s
    sim_rows: list[tuple[float, ...]] = []
    applied_rows: list[tuple[float, ...]] = []
    prev_hold: dict[str, ActuatorCommand] = {}
    if record is not None:
        sim.start_signal_logs()
        sim.start_coordinator_log()
    sim.realtime = realtime
    sim.state = "running"
    t0 = time.perf_counter()
    n_done = 0
    for k in range(n_ticks):
        if stop is not None and stop.is_set():
            break
        frames = plant.measure()
        act = schedule.get(k)
        if act is not None:
            act(system)
            frames = plant.measure()
        deadline = realtime_deadline(sim, t0, k, ts) if realtime else None
        sim.publish(dict(zip(units, frames, strict=True)))
        if k % ratio == 0:
            sim.publish_pose(k, plant.measure_pose())
        hold = {u: ActuatorCommand(fr.tick, fr.p_sensor_bar, 0.0)
                for u, fr in zip(units, frames, strict=True)}
        if delay == 0:
            got = sim.collect_commands(k, hold, deadline)
        elif k == 0:
            got = hold
        else:
            got = sim.collect_commands(k - 1, prev_hold, deadline)
        prev_hold = hold
        applied = [got[u] for u in units]
        if record is not None:
            sim_rows.append(tuple(truth_row(plant, frames)))
            applied_rows.append(tuple(v for c in applied
                                      for v in (c.pressure_bar, c.current_ma)))
        plant.step(applied)
        n_done += 1
        if progress is not None and k % 10000 == 0:
            progress(k)
    if delay and n_done:
        sim.collect_commands(n_done - 1, prev_hold)   # every agent has logged its last tick
    sim.tick = n_done
    sim.state = "finished"
    wall = time.perf_counter() - t0
    stats: dict[str, Any] = {
        "kind": "zenoh", "ticks": n_done, "wall_s": wall, "units": n,
        "real_time_factor": (n_done * ts / wall) if wall > 0 else None,
        "deadline_misses": sim.counters.deadline_misses, "rejected": sim.counters.rejected,
        "realtime": realtime, "overruns": sim.overruns, "delay_ticks": delay,
    }
    if record is None:
        return stats
    names = [name for name, _ in SIGNALS]
    idx = [names.index(s) for s in AGENT_SIGNALS]
    agent_cols = []
    for u in units:
        log_u = sim.fetch_signal_log(u, n_done)
        if log_u is None:
            log_u = np.full((n_done, len(SIGNALS)), np.nan)
            stats.setdefault("signal_log_missing", []).append(u)
        agent_cols.append(log_u[:, idx])
    n_coord = (n_done + ratio - 1) // ratio
    coord = sim.fetch_coordinator_log(n_coord, row_floats(n))
    if coord is None:
        coord = np.full((n_coord, row_floats(n)), np.nan)
        stats["coordinator_log_missing"] = True
    rows = np.hstack([np.array(sim_rows, dtype=float).reshape(n_done, -1), *agent_cols,
                      np.array(applied_rows, dtype=float).reshape(n_done, 2 * n)])
    _add_signals(record, rows, coord, n, ts)
    record.meta["transport"] = {k: v for k, v in stats.items() if k not in _WALL_CLOCK}
    record.timing.update({k: stats[k] for k in _WALL_CLOCK if k in stats})
    return stats


def coordinator_argv(config_path: str, hub: Endpoints, extra: Sequence[str] = ()) -> list[str]:
    """Command line of a coordinator child that connects to the simulator's endpoints."""
    argv = cli_command("coordinator", "--config", str(config_path))
    for ep in hub.listen:
        argv += ["--zenoh-connect", _connectable(ep)]
    return [*argv, *extra]


def direct_links(socket_dir: str, units: Sequence[str]) -> tuple[dict[str, list[str]], list[str]]:
    """Explicit agent <-> coordinator links: each agent listens on its own unix socket in
    ``socket_dir`` and the coordinator connects to all of them (and to the hub).

    Peers do not route for each other, so the coordinator needs a direct link to every agent.
    Learning the agents' locators by gossip through the simulator works, but under load a
    locator could arrive too late and a start-up then timed out; explicit links make the
    topology deterministic. Returns (extra agent argv per unit, extra coordinator argv).
    """
    eps = {u: f"unixsock-stream/{socket_dir}/agent-{u}.sock" for u in units}
    return ({u: ["--zenoh-listen", ep] for u, ep in eps.items()},
            [arg for ep in eps.values() for arg in ("--zenoh-connect", ep)])


def platform_agent_argv(config_path: str, unit: str, tuning: str, hub: Endpoints,
                        extra: Sequence[str] = ()) -> list[str]:
    argv = cli_command("agent", "--config", str(config_path), "--unit", unit, "--tuning", tuning)
    for ep in hub.listen:
        argv += ["--zenoh-connect", _connectable(ep)]
    return [*argv, *extra]


@contextlib.contextmanager
def distributed_platform(cfg: Any, *, tuning: str, spawn: bool = True,
                         listen: Sequence[str] | None = None,
                         connect: Sequence[str] | None = None,
                         stop: threading.Event | None = None) -> Iterator[SimNode]:
    """The simulator's session (hub) with one agent per unit and the coordinator as children
    (``spawn``), ready to run: every process alive, subscribed and matched."""
    ep = endpoints_for(cfg.zenoh, hub=True, listen=listen, connect=connect)
    units = unit_ids(cfg)
    children = Children()
    with tempfile.TemporaryDirectory(prefix="lau-plat-") as tmp, \
            ZenohSession(cfg.zenoh, ep) as session:
        sim = SimNode(session, Keys(cfg.meta.platform), units, zc=cfg.zenoh,
                      ts_s=cfg.simulation.ts_s, platform=True)
        try:
            if spawn:
                path = str(write_config_json(cfg, tmp))
                agent_extra, coord_extra = direct_links(tmp, units)
                for u in units:
                    children.start(f"agent/{u}",
                                   platform_agent_argv(path, u, tuning, ep, agent_extra[u]))
                children.start("coordinator", coordinator_argv(path, ep, coord_extra))
            _wait_ready(sim, children, cfg.zenoh.startup_timeout_s, stop)
            yield sim
            crashed = children.crashed()
            if crashed:
                raise TransportError("distributed platform run: " + ", ".join(
                    f"{n} exited with code {c}" for n, c in crashed.items()))
        finally:
            sim.close()
            children.stop()


def run_platform_scenario_zenoh(ctx: Any, cfg: Any, schedule: Mapping[int, Any],
                                record: Record, n: int,
                                target: tuple[float, float, float]) -> tuple[Any, Any]:
    """What ``lau_platform.scenarios.platform`` runs for ``--transport zenoh``: the same
    system as ``build_system`` (improved tuning), ``target`` set before tick 0, the run, then
    ``(system, PlatformRunStats)`` for the scenario's metrics. ``ctx.options`` as for the
    single-unit runner (``spawn_agents``, ``zenoh_listen``/``zenoh_connect``, ``realtime``,
    ``stop``)."""
    from lau_platform.platform_runner import PlatformRunStats
    from sim.platform_plant import PlatformPlant

    opts = ctx.options
    stop = opts.get("stop")
    with distributed_platform(cfg, tuning="improved", spawn=opts.get("spawn_agents", True),
                              listen=opts.get("zenoh_listen"), connect=opts.get("zenoh_connect"),
                              stop=stop) as sim:
        remote = RemoteCoordinator(sim)
        system = DistributedPlatformSystem(cfg, PlatformPlant(cfg), remote,
                                           coordinator_ratio(cfg))
        remote.set_target(z_m=target[0], rx_rad=target[1], ry_rad=target[2])
        run_platform_distributed(system, sim, n, record, schedule=schedule,
                                 realtime=bool(opts.get("realtime")), stop=stop)
        stats = PlatformRunStats(qp_solve_s=remote.qp_solve_times_s())
        remote.telemetry()
    return system, stats


__all__ = ["DistributedPlatformSystem", "RemoteCoordinator", "distributed_platform",
           "run_platform_distributed", "unit_ids"]
