"""The lockstep loop's link over Zenoh: the simulator's side of a distributed run.

:class:`ZenohLink` is what :func:`lau_platform.runtime.run` calls between the plant and the
controllers when these run in their own processes: ``send`` publishes the tick's SENSOR
frame, one message with every unit's readings (and on a coordinator tick the POSE frame),
``receive`` waits for the units' ACTUATOR frames of a tick
(:class:`~lau_platform.transport.sim_node.SimNode`, with its deadline rule).
Per tick only these frames cross the link; the agents' and the coordinator's signals come from
their signal logs, fetched once after the last tick. Floats travel as IEEE-754 float64,
unchanged, and the processes run the same hosts as the in-process link, so a distributed run
gives the in-process record bit for bit.

With ``actuation_delay_ticks = 1`` the command of tick k is only needed at tick k+1, so the
simulator integrates tick k while the agents compute: that overlap is where the higher
real-time factor of the delayed mode comes from (docs/performance.md).

:func:`zenoh_link` opens the simulator's session (the hub), starts the controllers as child
processes unless they run elsewhere, waits until every one is alive and linked, and stops them
and closes the session on exit, whatever happened.
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lau_platform.errors import TransportError
from lau_platform.runtime import Controls
from lau_platform.runtime.units import KINDS
from lau_platform.signals import ActuatorCommand, SensorFrame, coordinator_signals
from lau_platform.system import System, write_config_json
from lau_platform.transport import codec
from lau_platform.transport.faults import FrameFaults
from lau_platform.transport.keys import COORDINATOR_ID, Keys
from lau_platform.transport.processes import Children
from lau_platform.transport.requests import query_telemetry, send_move, send_setpoint
from lau_platform.transport.security import run_security
from lau_platform.transport.session import ZenohSession, endpoints_for
from lau_platform.transport.sim_node import SimNode

log = logging.getLogger("lau_platform.transport")

#: How long a remote request (setpoint, move, telemetry) may take before it fails (s).
REQUEST_TIMEOUT_S = 5.0


class RemoteUnit:
    """A unit's agent seen from the simulator: what a schedule calls."""

    def __init__(self, sim: SimNode, unit: str) -> None:
        self.sim = sim
        self.unit = unit

    def set_setpoint_mm(self, r_mm: float) -> None:
        """Synchronous setpoint request; UsageError with the agent's reason if refused."""
        send_setpoint(self.sim.session, self.sim.keys, self.unit, {"r_mm": r_mm},
                      REQUEST_TIMEOUT_S)


class RemoteCoordinator:
    """The coordinator seen from the simulator: what a schedule calls."""

    def __init__(self, sim: SimNode) -> None:
        self.sim = sim

    def set_target(self, z_m: float | None = None, rx_rad: float | None = None,
                   ry_rad: float | None = None) -> dict[str, Any]:
        """Synchronous pose request (exact SI floats); UsageError with the reason if refused."""
        req = {k: v for k, v in (("z_m", z_m), ("rx_rad", rx_rad), ("ry_rad", ry_rad))
               if v is not None}
        return send_move(self.sim.session, self.sim.keys, req, REQUEST_TIMEOUT_S)

    def telemetry(self) -> dict[str, Any]:
        rows = query_telemetry(self.sim.session, self.sim.keys.telemetry(
            "coordinator", COORDINATOR_ID), REQUEST_TIMEOUT_S, fresh=True)
        if not rows:
            raise TransportError("coordinator: no telemetry reply")
        return rows[0]

    def held_dof_names(self) -> tuple[str, ...]:
        """DoFs the coordinator holds, from its telemetry."""
        return tuple(self.telemetry().get("coordinator", {}).get("held_dofs", ()))

    def qp_solve_times_s(self) -> list[float]:
        """Solve times of every QP of the logged run (wall clock; metrics only)."""
        for reply in self.sim.session.get(
                self.sim.keys.signal_log("coordinator", COORDINATOR_ID),
                payload=codec.encode_json({"op": "qp_times", "token": self.sim.log_token}),
                timeout=REQUEST_TIMEOUT_S):
            if reply.ok is not None:
                return [float(v) for v in codec.decode_json_object(
                    reply.ok.payload.to_bytes(), "qp times").get("qp_solve_s", [])]
        raise TransportError("coordinator: no reply with the QP solve times")


class ZenohLink:
    """The simulator's side of the lockstep protocol (module doc)."""

    def __init__(self, system: System, sim: SimNode, children: Children | None = None) -> None:
        self.system = system
        self.sim = sim
        self.children = children if children is not None else Children()  # spawned here
        self.units = system.unit_ids
        self.coordinator = RemoteCoordinator(sim) if system.coordinated else None

    def controls(self, plant: Any) -> Controls:
        return Controls(plant, [RemoteUnit(self.sim, u) for u in self.units], self.coordinator)

    def compiled(self, plant: Any) -> None:
        """Every tick crosses the network: no compiled stretches."""
        return None

    def start(self, recording: bool, realtime: bool) -> None:
        sim = self.sim
        sim.realtime = realtime
        if not realtime:
            # the controllers spawned for this run: lockstep, no wall-clock deadline
            self.children.batch_scheduling()
        if recording:
            sim.start_signal_logs()
            if self.system.coordinated:
                sim.start_coordinator_log()
        sim.state = "running"

    def send(self, k: int, frames: Sequence[SensorFrame],
             pose: tuple[float, float, float] | None) -> None:
        self.sim.publish(dict(zip(self.units, frames, strict=True)))
        if pose is not None:
            self.sim.publish_pose(k, pose)

    def receive(self, k: int, fallback: list[ActuatorCommand],
                deadline: float | None) -> list[ActuatorCommand]:
        got = self.sim.collect_commands(k, dict(zip(self.units, fallback, strict=True)),
                                        deadline)
        return [got[u] for u in self.units]

    def finish(self, n_ticks: int, fallback: list[ActuatorCommand]) -> None:
        if self.system.delay_ticks and n_ticks:
            # The last tick's command is never applied; waiting for it means every agent has
            # handled (and logged) every frame before the logs are fetched.
            self.receive(n_ticks - 1, fallback, None)
        self.sim.tick = n_ticks
        self.sim.state = "finished"

    def agent_logs(self, n_ticks: int) -> list[np.ndarray]:
        """Every agent's signal log of the run; TransportError (one line, no record) if one is
        incomplete: a record never holds columns the run did not produce."""
        out: list[np.ndarray] = []
        missing: list[str] = []
        for spec in self.system.units:
            width = len(KINDS[spec.kind].recorded(self.system.coordinated))
            rows = self.sim.fetch_signal_log(spec.ident, n_ticks, width)
            if rows is None:
                missing.append(f"agent/{spec.ident}")
            else:
                out.append(rows)
        if missing:
            raise _incomplete(missing)
        return out

    def coordinator_log(self, n_rows: int) -> np.ndarray:
        width = len(coordinator_signals(self.system.n))
        rows = self.sim.fetch_signal_log(COORDINATOR_ID, n_rows, width, role="coordinator")
        if rows is None:
            raise _incomplete([f"coordinator/{COORDINATOR_ID}"])
        return rows

    def stats(self) -> dict[str, Any]:
        c = self.sim.counters
        return {"kind": "zenoh", "deadline_misses": c.deadline_misses, "rejected": c.rejected}

    def qp_solve_times(self) -> list[float]:
        return self.coordinator.qp_solve_times_s() if self.coordinator is not None else []

    def held_dofs(self) -> tuple[str, ...]:
        return self.coordinator.held_dof_names() if self.coordinator is not None else ()


@contextlib.contextmanager
def zenoh_link(system: System, *, tuning: str, spawn: bool = True,
               listen: Sequence[str] | None = None, connect: Sequence[str] | None = None,
               stop: threading.Event | None = None, credentials: str | Path | None = None,
               open_mode: bool = False) -> Iterator[ZenohLink]:
    """The simulator's session with the controllers ready (module doc); a child that crashed
    is reported with its exit code (TransportError). Secured unless ``open_mode``: with the
    credentials set ``credentials`` (the simulator's own folder is enough without ``spawn``),
    else a fresh set made for this run in its private temporary folder (docs/security.md)."""
    cfg = system.config
    ep = endpoints_for(cfg.zenoh, hub=True, listen=listen, connect=connect)
    children = Children()
    with tempfile.TemporaryDirectory(prefix="lau-run-") as tmp:
        run_sec = run_security(system, tmp, credentials, open_mode=open_mode, children=spawn)
        if open_mode:
            log.warning("open mode: no authentication and no access control on %s",
                        ", ".join(ep.listen))
        with ZenohSession(cfg.zenoh, ep, run_sec.hub, stop=stop,
                          hub_keys=Keys(system.platform)) as session:
            sim = SimNode(session, Keys(system.platform), list(system.unit_ids), zc=cfg.zenoh,
                          ts_s=system.ts_s, coordinated=system.coordinated,
                          early_commands=system.delay_ticks == 1,
                          injector=FrameFaults.of(cfg.zenoh, cfg.meta.seed, "sim/sim"))
            try:
                if spawn:
                    children.start_controllers(system, write_config_json(cfg, tmp), tuning, ep,
                                               tmp, direct=open_mode,
                                               own_args=run_sec.child_args)
                _wait_ready(sim, children, cfg.zenoh.startup_timeout_s, stop)
                yield ZenohLink(system, sim, children)
                _check_children(children, "")
            finally:
                sim.close()
                children.stop()


def _incomplete(missing: list[str]) -> TransportError:
    return TransportError(
        "distributed run: incomplete signal log of " + ", ".join(missing) + " (a process was "
        "lost or restarted during the run, or its log outgrew zenoh.signal_log_max_mb); no "
        "record written")


def _check_children(children: Children, when: str) -> None:
    crashed = children.crashed()
    if crashed:
        raise TransportError("distributed run: " + ", ".join(
            f"{n} exited with code {c}{when}" for n, c in crashed.items()))


def _wait_ready(sim: SimNode, children: Children, timeout_s: float,
                stop: threading.Event | None) -> None:
    end = time.monotonic() + timeout_s
    while True:
        _check_children(children, " before the run started")
        try:
            sim.wait_ready(min(0.5, max(0.0, end - time.monotonic())), stop)
            return
        except TransportError:
            if time.monotonic() >= end or (stop is not None and stop.is_set()):
                raise
