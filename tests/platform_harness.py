"""A distributed platform running freely for the robustness tests, and a foreign Zenoh client.

:class:`RunningPlatform` runs the simulator in this process (the lockstep loop in a thread, no
record) with one agent process per unit and the coordinator process, floating at 2.5 mm from
tick 0; its plant keeps the true pose and unit heights of every tick. :func:`foreign_client`
opens a Zenoh session of its own on the simulator's endpoint, as any client could.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from lau_platform.platform_params import PlatformConfig
from lau_platform.runtime import Controls, run
from lau_platform.signals import ActuatorCommand
from lau_platform.system import load_config, system_of
from lau_platform.transport.keys import Keys
from lau_platform.transport.requests import query_telemetry
from lau_platform.transport.session import endpoints_for, open_session
from lau_platform.transport.zenoh_link import ZenohLink, zenoh_link
from sim.platform_plant import PlatformPlant
from tests.conftest import PLATFORM_TOML
from tests.platform_cases import floating
from tests.zenoh_cases import LEASE_MS, wait_matching

Z_OP_MM = 2.5
#: Generous waits: two shared cores, several sessions running tests at once.
WAIT_S = 120.0


def platform_config(hub_dir: Path, **zenoh: Any) -> PlatformConfig:
    """The 3-unit platform floating at 2.5 mm, its hub on a unix socket in ``hub_dir``."""
    cfg = load_config(str(PLATFORM_TOML))
    assert isinstance(cfg, PlatformConfig)
    zc = dataclasses.replace(cfg.zenoh, listen=(f"unixsock-stream/{hub_dir}/hub.sock",),
                             startup_timeout_s=90.0, **{"lease_ms": LEASE_MS, **zenoh})
    return floating(dataclasses.replace(cfg, zenoh=zc), Z_OP_MM)


class TracedPlant(PlatformPlant):
    """The platform plant that keeps ``(tick, z m, rx rad, ry rad, unit heights m, applied
    commands)`` of every tick it stepped."""

    def __init__(self, cfg: PlatformConfig) -> None:
        super().__init__(cfg)
        self.trace: list[tuple[int, float, float, float, tuple[float, ...]]] = []
        self.applied: list[list[ActuatorCommand]] = []
        self.stepped = threading.Condition()

    def step(self, cmds: list[ActuatorCommand]) -> None:
        super().step(cmds)
        heights = tuple(h for h, _ in self.unit_heights_speeds())
        with self.stepped:
            self.trace.append((self.tick, *self.pose, heights))
            self.applied.append(list(cmds))
            self.stepped.notify_all()

    def pose_array(self, since: int = 0) -> np.ndarray:
        """Rows ``(tick, z nm, rx nrad, ry nrad)`` of the ticks from index ``since`` on."""
        with self.stepped:
            rows = [(t, z * 1e9, rx * 1e9, ry * 1e9) for t, z, rx, ry, _ in self.trace[since:]]
        return np.array(rows, dtype=float).reshape(-1, 4)


class LiveSchedule(dict[int, Any]):
    """A schedule the test adds actions to while the loop runs (the loop keeps the dict it is
    given only if it is truthy)."""

    def __bool__(self) -> bool:
        return True


class RunningPlatform:
    """See module doc. ``schedule`` maps ticks to actions of the lockstep loop."""

    def __init__(self, cfg: PlatformConfig, schedule: dict[int, Any] | None = None,
                 spawn: bool = True) -> None:
        self.cfg = cfg
        self.system = system_of(cfg)
        self.keys = Keys(cfg.meta.platform)
        self.plant = TracedPlant(cfg)
        self.schedule = LiveSchedule(schedule or {})
        self.spawn = spawn
        self.stop = threading.Event()
        self.link: ZenohLink | None = None
        self._stack = ExitStack()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def __enter__(self) -> RunningPlatform:
        # Open mode: the foreign client of these tests stands for any client that got onto
        # the endpoint (secured, it could not connect at all: tests/test_security.py); what
        # the receivers' own checks do must hold without access control too.
        self.link = self._stack.enter_context(zenoh_link(self.system, tuning="improved",
                                                         spawn=self.spawn, stop=self.stop,
                                                         open_mode=True))

        def target(c: Controls) -> None:
            c.coordinator.set_target(z_m=Z_OP_MM * 1e-3, rx_rad=0.0, ry_rad=0.0)

        def loop() -> None:
            try:
                run(self.system, self.plant, self.link, 2**40, None, setup=target,
                    schedule=self.schedule, stop=self.stop)
            except BaseException as exc:      # reported by the test
                self.error = exc

        self._thread = threading.Thread(target=loop, name="lockstep", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        if self._thread is not None:
            self._thread.join(WAIT_S)
        self._stack.close()

    @property
    def tick(self) -> int:
        return self.plant.tick

    def wait_tick(self, k: int, timeout_s: float = WAIT_S) -> None:
        """Wait until the plant has stepped tick ``k``."""
        end = time.monotonic() + timeout_s
        with self.plant.stepped:
            while self.plant.tick <= k:
                if self.error is not None:
                    raise AssertionError(f"lockstep loop failed: {self.error!r}")
                left = end - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"platform stuck at tick {self.plant.tick} (< {k})")
                self.plant.stepped.wait(min(left, 1.0))

    def telemetry(self) -> dict[str, dict[str, Any]]:
        assert self.link is not None
        rows = query_telemetry(self.link.sim.session, self.keys.all_telemetry, 10.0)
        return {f"{r['role']}/{r['id']}": r for r in rows}

    def child_pid(self, name: str) -> int:
        """Process id of spawned child ``name`` (``agent/unit0``, ``coordinator``)."""
        assert self.link is not None
        return self.link.children.procs[name].pid

    def kill(self, name: str) -> None:
        """SIGKILL child ``name`` (it is no longer the run's child: its end is no crash)."""
        assert self.link is not None
        proc = self.link.children.procs.pop(name)
        proc.kill()
        proc.wait(WAIT_S)

    def restart(self, name: str) -> None:
        """Start child ``name`` again with its command line."""
        assert self.link is not None
        self.link.children.restart(name)


@contextmanager
def floating_platform(prefix: str) -> Iterator[RunningPlatform]:
    """A :class:`RunningPlatform` of the default config floating at 2.5 mm, past its first
    300 ticks (lockstep timeout 1 s), on a fresh unix socket named by ``prefix``."""
    with tempfile.TemporaryDirectory(prefix=prefix, dir="/tmp") as d, \
            RunningPlatform(platform_config(Path(d), lockstep_timeout_ms=1000.0)) as p:
        p.wait_tick(300)
        yield p


@contextmanager
def foreign_client(cfg: PlatformConfig) -> Iterator[zenoh.Session]:
    """A Zenoh session of its own on the simulator's endpoint (an ordinary client)."""
    ep = endpoints_for(cfg.zenoh, hub=False, listen=["none"])
    session = open_session(cfg.zenoh, ep, mode="client", connect_timeout_s=WAIT_S)
    try:
        yield session
    finally:
        session.close()


def publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher whose frames are not dropped on the way (a client's default drops them when
    a queue is full), matched with a subscriber before it is returned."""
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    wait_matching(pub)
    return pub


def rss_kb(pid: int) -> int:
    """Resident set size of process ``pid`` (kB, /proc/<pid>/status VmRSS)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for pid {pid}")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


def poll(cond: Callable[[], Any], timeout_s: float = WAIT_S, what: str = "") -> Any:
    """``cond()`` once it is truthy (re-evaluated each 0.05 s, at most ``timeout_s``)."""
    end = time.monotonic() + timeout_s
    while True:
        got = cond()
        if got:
            return got
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what or cond}")
        time.sleep(0.05)
