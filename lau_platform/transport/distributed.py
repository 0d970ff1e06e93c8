"""Distributed runs: the simulator (this process) is the clock, agents are child processes.

:func:`run_lockstep_distributed` is :func:`lau_platform.runner.run_lockstep` with the agent on
the other side of Zenoh. It keeps the in-process order of operations and records the same
signals, so the same scenario, config and seed give bit-identical records (floats travel as
IEEE-754 float64, unchanged; the agent runs the same code on the same inputs).

With ``actuation_delay_ticks = 1`` the command of tick k is only needed at tick k+1, so the
simulator integrates tick k while the agent computes: that overlap is where the higher real-time
factor of the delayed mode comes from (docs/performance.md).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.lau_agent import SIGNALS
from lau_platform.config import to_dict
from lau_platform.errors import TransportError, UsageError
from lau_platform.records import Record
from lau_platform.runner import PlantLike, add_lockstep_signals, truth_fields_of
from lau_platform.signals import ActuatorCommand
from lau_platform.transport import codec
from lau_platform.transport.keys import Keys
from lau_platform.transport.session import Endpoints, ZenohSession, endpoints_for
from lau_platform.transport.sim_node import SimNode

ROOT = Path(__file__).resolve().parents[2]


class RemoteAgent:
    """The agent of one unit seen from the simulator: what scenario schedules call."""

    def __init__(self, sim: SimNode, unit: str) -> None:
        self.sim = sim
        self.unit = unit

    def set_setpoint_mm(self, r_mm: float) -> None:
        """Synchronous setpoint request; UsageError with the agent's reason if refused."""
        self.sim.request_setpoint(self.unit, r_mm)


Action = Callable[[Any], None]


#: Stats that depend on the wall clock: reported, never stored in the record.
_WALL_CLOCK = ("wall_s", "real_time_factor", "overruns")

def run_lockstep_distributed(plant: PlantLike, sim: SimNode, remote: RemoteAgent, n_ticks: int,
                             record: Record | None, *, delay_ticks: int = 0,
                             schedule: Mapping[int, Action] | None = None,
                             realtime: bool = False, stop: threading.Event | None = None,
                             progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run ``n_ticks`` over Zenoh with the results of :mod:`lau_platform.runner` and record them
    (``record=None``: free run, nothing kept; returns transport statistics either way).

    Per tick only SENSOR and ACTUATOR frames cross the link; the agent's internal signals come
    from its signal log, fetched once after the last tick (module doc of
    :mod:`lau_platform.transport.agent_node`).
    """
    schedule = schedule or {}
    unit = remote.unit
    truth_fields = truth_fields_of(plant)
    attrs = [f[1] for f in truth_fields]
    frames: list[tuple[float, bool, float, float]] = []
    truths: list[tuple[float, ...]] = []
    applied_log: list[tuple[float, float]] = []
    prev_hold: dict[str, ActuatorCommand] = {}
    ts = plant.ts_s
    sim.realtime = realtime
    if record is not None:
        sim.start_signal_logs()
    sim.state = "running"
    t_wall0 = time.perf_counter()
    n_done = 0
    for k in range(n_ticks):
        if stop is not None and stop.is_set():
            break
        frame = plant.measure()
        tr = plant.truth()
        act = schedule.get(k)
        if act is not None:
            act(remote)   # acknowledged by the agent before frame k leaves: in force at tick k
        deadline = realtime_deadline(sim, t_wall0, k, ts) if realtime else None
        sim.publish({unit: frame})
        hold = {unit: ActuatorCommand(frame.tick, frame.p_sensor_bar, 0.0)}
        if delay_ticks == 0:
            applied = sim.collect_commands(frame.tick, hold, deadline)[unit]
        elif k == 0:
            applied = hold[unit]
        else:
            # Frame k is already on its way while we wait for command k-1, which is all that
            # step k needs: the agent always has the next frame queued (pipeline depth 2).
            applied = sim.collect_commands(frame.tick - 1, prev_hold, deadline)[unit]
        prev_hold = hold
        plant.step(applied)
        n_done += 1
        if progress is not None and k % 10000 == 0:
            progress(k)
        if record is None:
            continue
        frames.append((frame.x_ifm_nm, frame.ifm_fault, frame.x_enc_um, frame.p_sensor_bar))
        truths.append(tuple(getattr(tr, a) for a in attrs))
        applied_log.append((applied.pressure_bar, applied.current_ma))
    if delay_ticks and n_done:
        # The last tick's command is never applied; waiting for it means the agent has
        # handled (and logged) every frame before the log is fetched.
        sim.collect_commands(n_done - 1, prev_hold)
    sim.tick = n_done
    sim.state = "finished"
    wall = time.perf_counter() - t_wall0
    stats: dict[str, Any] = {
        "kind": "zenoh", "ticks": n_done, "wall_s": wall,
        "real_time_factor": (n_done * ts / wall) if wall > 0 else None,
        "deadline_misses": sim.counters.deadline_misses,
        "rejected": sim.counters.rejected, "realtime": realtime, "overruns": sim.overruns,
        "delay_ticks": delay_ticks,
    }
    if record is None:
        return stats
    sigs = sim.fetch_signal_log(unit, n_done)
    if sigs is None:
        # Keep what the simulator has (plant, frames, commands); the agent's part is unknown.
        sigs = np.full((n_done, len(SIGNALS)), np.nan)
        stats["signal_log"] = f"missing for {unit} (agent signals are NaN)"
    add_lockstep_signals(record, ts, truth_fields, frames, truths, sigs, applied_log)
    record.meta["transport"] = {k: v for k, v in stats.items() if k not in _WALL_CLOCK}
    record.timing.update({k: stats[k] for k in _WALL_CLOCK if k in stats})
    return stats


def realtime_deadline(sim: SimNode, t0: float, k: int, ts: float) -> float:
    """``--realtime``: pace tick ``k`` to the wall clock (``t0 + k ts``), count an overrun if
    its slot is already over, and return the deadline for this tick's commands."""
    t_k = t0 + k * ts
    now = time.perf_counter()
    if now < t_k:
        _pace_until(t_k)
    elif now > t_k + ts:
        sim.overruns += 1
    return max(t_k + ts, time.perf_counter())


def _pace_until(t: float) -> None:
    """Wait until ``perf_counter() >= t``: sleep while far, spin the last 0.2 ms."""
    while True:
        left = t - time.perf_counter()
        if left <= 0:
            return
        if left > 2e-4:
            time.sleep(left - 2e-4)


# --- child processes --------------------------------------------------------------------------

def child_env() -> dict[str, str]:
    """Environment for child programs: this source tree first on PYTHONPATH."""
    env = dict(os.environ)
    old = env.get("PYTHONPATH")
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + old if old else "")
    return env


def cli_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "lau_platform.cli", *args]


def write_config_json(cfg: Any, directory: str | Path) -> Path:
    """The exact config (after every override) as JSON, for child processes."""
    path = Path(directory) / "config.json"
    path.write_text(json.dumps(to_dict(cfg)))
    return path


class Children:
    """Child processes of a run: started together, stopped together, none left behind."""

    def __init__(self) -> None:
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.stopping = False

    def start(self, name: str, argv: Sequence[str], **kw: Any) -> subprocess.Popen[bytes]:
        # Own process group: a Ctrl-C in the terminal reaches us, and we forward it in order.
        proc = subprocess.Popen(list(argv), env=child_env(), start_new_session=True, **kw)
        self.procs[name] = proc
        return proc

    def crashed(self) -> dict[str, int]:
        """Children that exited on their own with a non-zero code: name -> exit code."""
        return {n: p.returncode for n, p in self.procs.items()
                if p.poll() is not None and p.returncode != 0}

    def stop(self, timeout_s: float = 5.0) -> dict[str, int]:
        """SIGTERM every running child, wait, SIGKILL stragglers; returns exit codes."""
        self.stopping = True
        for p in self.procs.values():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGTERM)
        end = time.monotonic() + timeout_s
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        return {n: p.returncode for n, p in self.procs.items()}


def agent_argv(config_path: Path | str, unit: str, tuning: str, hub: Endpoints,
               extra: Sequence[str] = ()) -> list[str]:
    """Command line of an agent child that connects to the simulator's endpoints."""
    argv = cli_command("agent", "--config", str(config_path), "--unit", unit, "--tuning", tuning)
    for ep in hub.listen:
        argv += ["--zenoh-connect", _connectable(ep)]
    return [*argv, *extra]


def _connectable(ep: str) -> str:
    """An endpoint a client can connect to for a listen endpoint (0.0.0.0 -> loopback)."""
    return ep.replace("tcp/0.0.0.0:", "tcp/127.0.0.1:").replace("tcp/[::]:", "tcp/[::1]:")


@contextlib.contextmanager
def distributed_sim(cfg: Any, units: Sequence[str], *, tuning: str,
                    spawn_agents: bool = True, listen: Sequence[str] | None = None,
                    connect: Sequence[str] | None = None,
                    stop: threading.Event | None = None) -> Iterator[SimNode]:
    """Open the simulator's session (the hub), start agent children, wait until all are ready.

    On exit the children are stopped (SIGTERM) and the session closed, whatever happened; a
    child that crashed is reported with its exit code (TransportError).
    """
    ep = endpoints_for(cfg.zenoh, hub=True, listen=listen, connect=connect)
    keys = Keys(cfg.meta.platform)
    children = Children()
    with tempfile.TemporaryDirectory(prefix="lau-run-") as tmp, \
            ZenohSession(cfg.zenoh, ep) as session:
        sim = SimNode(session, keys, list(units), zc=cfg.zenoh, ts_s=cfg.simulation.ts_s)
        try:
            if spawn_agents:
                cfg_path = write_config_json(cfg, tmp)
                for u in units:
                    children.start(f"agent/{u}", agent_argv(cfg_path, u, tuning, ep))
            _wait_ready(sim, children, cfg.zenoh.startup_timeout_s, stop)
            yield sim
            crashed = children.crashed()
            if crashed:
                raise TransportError("distributed run: " + ", ".join(
                    f"{n} exited with code {c}" for n, c in crashed.items()))
        finally:
            sim.close()
            children.stop()


def _wait_ready(sim: SimNode, children: Children, timeout_s: float,
                stop: threading.Event | None) -> None:
    end = time.monotonic() + timeout_s
    while True:
        crashed = children.crashed()
        if crashed:
            raise TransportError("distributed run: " + ", ".join(
                f"{n} exited with code {c} before the run started" for n, c in crashed.items()))
        try:
            sim.wait_ready(min(0.5, max(0.0, end - time.monotonic())), stop)
            return
        except TransportError:
            if time.monotonic() >= end or (stop is not None and stop.is_set()):
                raise


def run_closed_loop_zenoh(ctx: Any, plant: PlantLike, tuning: str, r_mm: float, n_ticks: int,
                          record: Record, schedule: Mapping[int, Action] | None = None,
                          unit: str = "unit0") -> Record:
    """What ``lau_platform.scenarios.closed_loop`` runs for ``--transport zenoh``.

    ``ctx.options``: ``spawn_agents`` (default True; False when ``launch`` started them),
    ``zenoh_listen`` / ``zenoh_connect`` (endpoint overrides), ``realtime`` (pace to the wall
    clock), ``stop`` (threading.Event ending the run early).
    """
    opts = ctx.options
    cfg = ctx.config
    stop = opts.get("stop")
    with distributed_sim(cfg, [unit], tuning=tuning,
                         spawn_agents=opts.get("spawn_agents", True),
                         listen=opts.get("zenoh_listen"), connect=opts.get("zenoh_connect"),
                         stop=stop) as sim:
        remote = RemoteAgent(sim, unit)
        remote.set_setpoint_mm(r_mm)
        run_lockstep_distributed(plant, sim, remote, n_ticks, record,
                                 delay_ticks=cfg.simulation.actuation_delay_ticks,
                                 schedule=schedule, realtime=bool(opts.get("realtime")),
                                 stop=stop)
    return record


def check_tuning(t: str) -> str:
    if t not in ("thesis", "improved"):
        raise UsageError(f"--tuning: expected thesis or improved, got {t!r}")
    return t


__all__ = ["RemoteAgent", "codec", "distributed_sim", "run_closed_loop_zenoh",
           "run_lockstep_distributed"]
