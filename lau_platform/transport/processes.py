"""Child processes of a distributed system: their command lines, start-up and shutdown.

The simulator (or ``launch``) starts one agent per unit and, on a platform, the coordinator,
each as ``python -m lau_platform.cli <program>`` with this source tree on ``PYTHONPATH``.
Agents connect to the simulator's endpoints (the hub). On a platform each agent also listens on
its own unix socket and the coordinator connects to all of them (:func:`direct_links`):
peers do not route for each other, so the coordinator needs a direct link to every agent, and
explicit links make the topology deterministic (learning locators by gossip could arrive too
late under load and fail a start-up).
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from lau_platform.system import System
from lau_platform.transport.keys import COORDINATOR_ID
from lau_platform.transport.security import connectable
from lau_platform.transport.session import Endpoints

ROOT = Path(__file__).resolve().parents[2]


def child_env() -> dict[str, str]:
    """Environment for child programs: this source tree first on PYTHONPATH."""
    env = dict(os.environ)
    old = env.get("PYTHONPATH")
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + old if old else "")
    return env


def cli_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "lau_platform.cli", *args]


def _connect_args(hub: Endpoints) -> list[str]:
    return [arg for ep in hub.listen for arg in ("--zenoh-connect", connectable(ep))]


def agent_argv(config_path: str | Path, unit: str, tuning: str, hub: Endpoints,
               extra: Sequence[str] = ()) -> list[str]:
    """Command line of an agent child that connects to the simulator's endpoints."""
    return [*cli_command("agent", "--config", str(config_path), "--unit", unit, "--tuning",
                         tuning), *_connect_args(hub), *extra]


def coordinator_argv(config_path: str | Path, hub: Endpoints,
                     extra: Sequence[str] = ()) -> list[str]:
    """Command line of a coordinator child that connects to the simulator's endpoints."""
    return [*cli_command("coordinator", "--config", str(config_path)), *_connect_args(hub),
            *extra]


def direct_links(socket_dir: str, units: Sequence[str]) -> tuple[dict[str, list[str]], list[str]]:
    """Explicit agent <-> coordinator links (module doc): extra agent argv per unit, extra
    coordinator argv."""
    eps = {u: f"unixsock-stream/{socket_dir}/agent-{u}.sock" for u in units}
    return ({u: ["--zenoh-listen", ep] for u, ep in eps.items()},
            [arg for ep in eps.values() for arg in ("--zenoh-connect", ep)])


#: How long ``Children.stop`` waits after SIGTERM before it kills (s): every program ends
#: within a second of SIGTERM (lau_platform.programs.SHUTDOWN_GRACE_S), so this is spare.
STOP_TIMEOUT_S = 0.9


class Children:
    """Child processes of a run: started together, stopped together, none left behind; one
    that exited can be started again with the same command line (:meth:`restart`)."""

    def __init__(self) -> None:
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.argv: dict[str, list[str]] = {}
        self._kw: dict[str, dict[str, Any]] = {}

    def start(self, name: str, argv: Sequence[str], **kw: Any) -> subprocess.Popen[bytes]:
        # Own process group: a Ctrl-C in the terminal reaches us, and we forward it in order.
        proc = subprocess.Popen(list(argv), env=child_env(), start_new_session=True, **kw)
        self.procs[name] = proc
        self.argv[name] = list(argv)
        self._kw[name] = kw
        return proc

    def restart(self, name: str) -> subprocess.Popen[bytes]:
        """Start child ``name`` again with its command line; a unix socket it listened on is
        removed first (the dead process left it behind, and a listen on it would fail)."""
        argv = self.argv[name]
        for flag, ep in itertools.pairwise(argv):
            if flag == "--zenoh-listen" and ep.startswith("unixsock-stream/"):
                with contextlib.suppress(OSError):
                    Path(ep.removeprefix("unixsock-stream")).unlink()
        return self.start(name, argv, **self._kw[name])

    def exited(self) -> dict[str, int]:
        """Children that have exited on their own (not stopped by us): name -> exit code
        (negative: killed by that signal)."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def start_controllers(self, system: System, config_path: str | Path, tuning: str,
                          hub: Endpoints, socket_dir: str, extra: Sequence[str] = (), *,
                          direct: bool = True,
                          own_args: Callable[[str, str], Sequence[str]] | None = None) -> None:
        """One agent per unit and, on a platform, the coordinator (module doc). ``direct``:
        the agent <-> coordinator links (the open mode's peer mesh; secured, every process is
        a client of the hub); ``own_args(role, id)``: a child's own arguments (its
        credentials)."""
        units = system.unit_ids
        agent_extra, coord_extra = (direct_links(socket_dir, units)
                                    if system.coordinated and direct
                                    else ({u: [] for u in units}, []))
        mine = own_args or (lambda _role, _ident: ())
        for u in units:
            self.start(f"agent/{u}", agent_argv(config_path, u, tuning, hub,
                                                [*extra, *agent_extra[u], *mine("agent", u)]))
        if system.coordinated:
            self.start("coordinator", coordinator_argv(
                config_path, hub, [*extra, *coord_extra, *mine("coordinator", COORDINATOR_ID)]))

    def batch_scheduling(self) -> None:
        """Every thread of every running child on the SCHED_BATCH policy (Linux; best
        effort): its wake-ups then no longer preempt the process that runs, so that on a
        machine with fewer cores than processes each runs its tick to its next wait instead
        of being switched out at every frame another one receives (measured for the 3-unit
        platform, docs/performance.md). Same share of the CPU; for lockstep runs only, where
        no wall-clock deadline is waited for."""
        batch = getattr(os, "SCHED_BATCH", None)
        if batch is None:
            return
        param = os.sched_param(0)
        for p in self.procs.values():
            if p.poll() is not None:
                continue
            try:
                tids = os.listdir(f"/proc/{p.pid}/task")
            except OSError:
                continue
            for tid in tids:
                with contextlib.suppress(OSError, ValueError):
                    os.sched_setscheduler(int(tid), batch, param)

    def crashed(self) -> dict[str, int]:
        """Children that exited on their own with a non-zero code: name -> exit code."""
        return {n: p.returncode for n, p in self.procs.items()
                if p.poll() is not None and p.returncode != 0}

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> dict[str, int]:
        """SIGTERM every running child, wait, SIGKILL stragglers; returns exit codes."""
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
