"""Motion API for lab scripts: move a running stage, wait on target, read and stream it.

In the style of PIPython (``MOV``, ``qPOS``, ``qONT``, ``WaitOnTarget``, ``STP``, travel
limits), over the Zenoh keys of a running system (docs/protocol.md; examples in
docs/lab_scripts.md)::

    from lau_platform.client import connect
    with connect("config/npps100_6d.toml") as stage:
        stage.move(z=2.5e-3, rx=20e-6)
        stage.wait_on_target(timeout=10.0)
        z, rx, ry = stage.position()

Axes are in SI units. A platform has ``z`` (m), ``rx`` and ``ry`` (rad), moved by its
coordinator (``lau/<platform>/move``); a bench (units without a coordinator) has one axis per
unit (``unit0``, m), moved by the unit's agent (``unit/<u>/setpoint``). The running system
checks every move (travel, tilt limit, every unit inside its travel): a refused move moves
nothing and raises :class:`~lau_platform.errors.MoveRefused` with the system's reason.

Measurements come from streams the system publishes anyway: on a platform the POSE frames of
the triple-beam interferometer (``lau/<platform>/pose``, every coordinator tick), per unit the
agents' ESTIMATE frames (``unit/<u>/estimate``, every ``zenoh.estimate_every_ticks``) with the
unit's measured position and force split. Dwell times and stream rates count in the system's
own time (tick x Ts); every timeout counts on the wall clock. A simulator slower than the wall
clock stretches the first on the wall clock, never the data.

Every call has a timeout and raises one of the project's errors instead of hanging:
:class:`~lau_platform.errors.NotConnected` (nothing answers),
:class:`~lau_platform.errors.StageTimeout` (a wait ran out),
:class:`~lau_platform.errors.StageFault` (the system reports a fault),
:class:`~lau_platform.errors.MoveRefused`, :class:`~lau_platform.errors.UsageError` (a call
given a value it cannot use).
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from lau_platform.errors import (
    FrameError,
    MoveRefused,
    NotConnected,
    StageFault,
    StageTimeout,
    TransportError,
    UsageError,
)
from lau_platform.params import ZenohConfig, check_endpoint
from lau_platform.platform_params import PlatformConfig
from lau_platform.signals import AGENT_SIGNALS
from lau_platform.system import REPO_CONFIG_DIR, System, load_config, system_of
from lau_platform.transport import codec
from lau_platform.transport.keys import COORDINATOR_ID, Keys
from lau_platform.transport.requests import query_telemetry, send_move, send_setpoint
from lau_platform.transport.security import client_security
from lau_platform.transport.session import open_client_session

#: Default wall-clock timeout of every call (s): a telemetry round trip takes milliseconds,
#: a first frame after connecting at most a few coordinator ticks.
DEFAULT_TIMEOUT_S = 5.0
#: How often wait_on_target asks the processes' telemetry for faults (wall clock, s).
FAULT_CHECK_S = 0.5
#: Longest telemetry query of a fault check (s): a frozen process answers nothing, and a
#: query waits for it until this runs out.
FAULT_QUERY_S = 1.0
#: Samples a stream buffers for a slow reader; older ones are dropped beyond it.
STREAM_BUFFER = 10000
#: Ticks of incomplete samples kept while the rest of their frames is on the way.
MAX_PENDING_TICKS = 64
#: Targets closer than this (m or rad) are the same target (unit conversions of a reply).
SAME_TARGET = 1e-12
#: Telemetry queries of one session are spaced this many times the hub's minimum interval
#: (1 / ``zenoh.telemetry_client_rate_hz``): a query the hub drops would read as a fault.
TELEMETRY_RATE_MARGIN = 1.25
PLATFORM_AXES = ("z", "rx", "ry")
#: Keys of the coordinator's move reply per platform axis, and their factor to SI units.
_MOVE_REPLY = (("z_mm", 1e-3), ("rx_urad", 1e-6), ("ry_urad", 1e-6))
_Z_NM, _TAU_C, _F_LOW, _F_HIGH = (AGENT_SIGNALS.index(n) for n in
                                  ("z_nm", "tau_c_n", "f_low_n", "f_high_n"))


@dataclass(frozen=True)
class OnTarget:
    """When the stage is on target: every axis inside its window around the target in every
    measured frame for ``dwell_s`` of system time, counted from the first frame at or after
    the tick from which the target is in force.

    Defaults: 10 nm, the servo error the NPS6D100 platform publishes (PARAMETERS.md, "The
    platform the thesis points to"); 0.1 urad, the same 10 nm at a 0.1 m lever arm (the
    units sit on a 0.12 m radius); 10 ms, ten coordinator ticks.
    """

    window_m: float = 10e-9
    window_rad: float = 0.1e-6
    dwell_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("window_m", "window_rad", "dwell_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    math.isfinite(v) and v >= 0):
                raise UsageError(f"OnTarget.{name}: expected a finite number >= 0, got {v!r}")


@dataclass(frozen=True, slots=True)
class UnitSample:
    """One unit's ESTIMATE frame: measured position and force split (agent signals)."""

    unit: str
    tick: int
    position_m: float    # position measurement the unit's EKF uses (interferometer), m
    force_n: float       # commanded total force tau_c (4.68), N
    pneumatic_n: float   # pneumatic share f_c,l (3.37), N
    coil_n: float        # coil share f_c,h (3.38), N


@dataclass(frozen=True, slots=True)
class Sample:
    """What the stage measured at one tick: ``position`` in :attr:`Stage.axes` order (the
    pose on a platform, the unit positions on a bench) and every unit's sample."""

    tick: int
    time_s: float
    position: tuple[float, ...]
    units: tuple[UnitSample, ...]


@dataclass(frozen=True)
class StageState:
    """``state`` is ``running``, ``degraded`` (works with less: a unit out of service or with
    a coil fault, a DoF not held, an interferometer that lost counts so that the unit's
    position comes from its 1 um encoder, a process not in its running state, e.g. a
    simulator that missed deadlines, or a link between two processes lost) or ``fault`` (a
    process the stage needs is gone or does not answer); ``reasons`` says why, one line
    each."""

    state: str
    reasons: tuple[str, ...]


class _Tracker:
    """On-target bookkeeping over measured frames (:class:`OnTarget`)."""

    def __init__(self, rule: OnTarget, windows: tuple[float, ...], ts_s: float) -> None:
        self.windows = windows
        self.dwell_ticks = round(rule.dwell_s / ts_s)   # the frames come on whole ticks
        self.target: tuple[float, ...] | None = None
        self.from_tick = 0
        self.since: int | None = None
        self.last = -1

    def set_target(self, target: tuple[float, ...], from_tick: int) -> None:
        self.target, self.from_tick, self.since = target, from_tick, None

    def update(self, tick: int, position: tuple[float, ...]) -> None:
        if self.target is None or tick < self.from_tick:
            return
        inside = all(abs(p - t) <= w for p, t, w in
                     zip(position, self.target, self.windows, strict=True))
        if not inside:
            self.since = None
        elif self.since is None:
            self.since = tick
        self.last = tick

    @property
    def on_target(self) -> bool:
        return self.since is not None and self.last - self.since >= self.dwell_ticks


class _Listener:
    """One stream's buffer and decimation (every ``step`` ticks)."""

    def __init__(self, step: int) -> None:
        self.step = step
        self.next_tick = 0
        self.queue: queue.Queue[Sample] = queue.Queue(STREAM_BUFFER)

    def put(self, s: Sample) -> None:
        """Buffer ``s`` if it is due; a full buffer loses its oldest sample."""
        if s.tick < self.next_tick:
            return
        self.next_tick = s.tick + self.step
        while True:
            try:
                self.queue.put_nowait(s)
                return
            except queue.Full:
                with contextlib.suppress(queue.Empty):
                    self.queue.get_nowait()


class _Feed:
    """Measured frames as they arrive (Zenoh callback threads): the latest position, the
    on-target tracker and the streams, under one condition variable."""

    def __init__(self, system: System, tracker: _Tracker) -> None:
        self.coordinated = system.coordinated
        self.units = system.unit_ids
        self.ts_s = system.ts_s
        self.tracker = tracker
        self.cond = threading.Condition()
        self.latest: tuple[int, tuple[float, ...]] | None = None
        self._pending: dict[int, dict[str, Any]] = {}
        self._listeners: list[_Listener] = []

    # --- Zenoh callbacks ----------------------------------------------------------------------
    def on_pose(self, sample: zenoh.Sample) -> None:
        try:
            tick, pose = codec.decode_pose(sample.payload.to_bytes())
        except FrameError:
            return
        with self.cond:
            self._measured(tick, pose)
            self._add(tick, "pose", pose)

    def on_estimate(self, sample: zenoh.Sample) -> None:
        try:
            est = codec.decode_estimate(sample.payload.to_bytes())
        except FrameError:
            return
        if est.unit not in self.units:
            return
        v = est.values
        us = UnitSample(est.unit, est.tick, v[_Z_NM] * 1e-9, v[_TAU_C], v[_F_LOW], v[_F_HIGH])
        with self.cond:
            self._add(est.tick, est.unit, us)

    # --- under the lock -----------------------------------------------------------------------
    def _measured(self, tick: int, position: tuple[float, ...]) -> None:
        if self.latest is None or tick > self.latest[0]:
            self.latest = (tick, position)
            self.tracker.update(tick, position)
            self.cond.notify_all()

    def _add(self, tick: int, part: str, value: Any) -> None:
        """A sample is complete when its pose (platform) and every unit's frame of that tick
        are here; older incomplete ticks are dropped then (a lost frame)."""
        parts = self._pending.setdefault(tick, {})
        parts[part] = value
        if len(self._pending) > MAX_PENDING_TICKS:
            del self._pending[min(self._pending)]
        if not all(u in parts for u in self.units) or (self.coordinated and "pose" not in parts):
            return
        for old in [t for t in self._pending if t <= tick]:
            del self._pending[old]
        units = tuple(parts[u] for u in self.units)
        position = parts["pose"] if self.coordinated else tuple(u.position_m for u in units)
        if not self.coordinated:
            self._measured(tick, position)
        s = Sample(tick, tick * self.ts_s, tuple(position), units)
        for lis in self._listeners:
            lis.put(s)

    # --- for the Stage ------------------------------------------------------------------------
    def listen(self, step: int) -> _Listener:
        lis = _Listener(step)
        with self.cond:
            self._listeners.append(lis)
        return lis

    def unlisten(self, lis: _Listener) -> None:
        with self.cond:
            if lis in self._listeners:
                self._listeners.remove(lis)

    def fresh(self, timeout_s: float) -> tuple[int, tuple[float, ...]] | None:
        """The first measured frame newer than the newest at the call, or None."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            seen = -1 if self.latest is None else self.latest[0]
            while self.latest is None or self.latest[0] <= seen:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)
            return self.latest

    def wait_on_target(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not self.tracker.on_target:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
            return True


class _Alive:
    """Which processes of the platform hold their liveliness token (seen by this client)."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self.cond = threading.Condition()
        self.alive: set[str] = set()

    def on_token(self, sample: zenoh.Sample) -> None:
        parsed = self.keys.parse_alive(str(sample.key_expr))
        if parsed is None:
            return
        name = "/".join(parsed)
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)
            self.cond.notify_all()

    def missing(self, names: Sequence[str]) -> list[str]:
        with self.cond:
            return [n for n in names if n not in self.alive]

    def wait(self, names: Sequence[str], timeout_s: float) -> list[str]:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                missing = [n for n in names if n not in self.alive]
                left = deadline - time.monotonic()
                if not missing or left <= 0:
                    return missing
                self.cond.wait(left)


def assess(system: System, rows: Sequence[dict[str, Any]], missing: Sequence[str]) -> StageState:
    """The stage's state from the processes' telemetry ``rows`` and the processes ``missing``
    (no liveliness token); see :class:`StageState`."""
    fault: list[str] = [f"{n}: not alive (no liveliness token)" for n in missing]
    degraded: list[str] = []
    by_name = {_name(r): r for r in rows}
    for name in required_processes(system):
        row = by_name.get(name)
        if row is None:
            if name not in missing:
                fault.append(f"{name}: no telemetry reply")
            continue
        if row.get("state") != "running":
            degraded.append(f"{name}: state {row.get('state')}")
        # a link between two processes that this client still sees alive
        degraded += [f"{name}: lost its link to {p}" for p in row.get("lost_peers", [])]
        agent = row.get("agent") if name.startswith("agent/") else None
        if isinstance(agent, dict):
            if agent.get("ifm_fault"):   # sticky until a re-reference (sim/sensors.py)
                degraded.append(f"{name}: interferometer lost counts; position from the "
                                "1 um encoder")
            if agent.get("coil_fault"):
                degraded.append(f"{name}: coil fault")
    coord = by_name.get(f"coordinator/{COORDINATOR_ID}", {}).get("coordinator", {})
    if isinstance(coord, dict) and "in_service" in coord:
        degraded += [f"{u}: out of service" for u, ok in
                     zip(system.unit_ids, coord["in_service"], strict=False) if not ok]
        not_held = [d for d in PLATFORM_AXES if d not in coord.get("held_dofs", PLATFORM_AXES)]
        if not_held:
            degraded.append(f"coordinator: does not hold {', '.join(not_held)}")
    if fault:
        return StageState("fault", tuple(fault + degraded))
    return StageState("degraded" if degraded else "running", tuple(degraded))


def _name(row: dict[str, Any]) -> str:
    """``role/id`` of a telemetry reply."""
    return f"{row.get('role')}/{row.get('id')}"


def required_processes(system: System) -> tuple[str, ...]:
    """``role/id`` of every process the stage needs: simulator (or bridge), agents,
    coordinator."""
    out = ("sim/sim", *(f"agent/{u}" for u in system.unit_ids))
    return (*out, f"coordinator/{COORDINATOR_ID}") if system.coordinated else out


class Stage:
    """A running stage seen from a lab script (module doc); made by :func:`connect`."""

    def __init__(self, session: zenoh.Session, system: System, *, timeout: float,
                 on_target: OnTarget) -> None:
        self._session = session
        self.system = system
        self.keys = Keys(system.platform)
        self.timeout = timeout
        #: Axis names, in the order of :meth:`position` and :attr:`Sample.position`.
        self.axes: tuple[str, ...] = PLATFORM_AXES if system.coordinated else system.unit_ids
        windows = ((on_target.window_m, on_target.window_rad, on_target.window_rad)
                   if system.coordinated else (on_target.window_m,) * system.n)
        self._feed = _Feed(system, _Tracker(on_target, windows, system.ts_s))
        self._alive = _Alive(self.keys)
        self._move_lock = threading.Lock()
        # The hub passes on telemetry_client_rate_hz queries per second from one session and
        # drops the others unanswered: this Zenoh session keeps below that (with a margin).
        self._query_lock = threading.Lock()
        rate_hz = system.config.zenoh.telemetry_client_rate_hz
        self._query_interval_s = TELEMETRY_RATE_MARGIN / rate_hz
        self._next_query = 0.0
        cb = zenoh.handlers.Callback
        self._subs: list[Any] = [session.liveliness().declare_subscriber(
            self.keys.all_alive, cb(self._alive.on_token), history=True)]
        self._subs += [session.declare_subscriber(self.keys.estimate(u),
                                                  cb(self._feed.on_estimate))
                       for u in system.unit_ids]
        if system.coordinated:
            self._subs.append(session.declare_subscriber(self.keys.pose,
                                                         cb(self._feed.on_pose)))

    # --- connection ---------------------------------------------------------------------------
    def _ready(self) -> None:
        """Wait until every process needed is alive, a first frame was measured and no process
        is still starting (state ``waiting``: a system just launched); then take the system's
        current target."""
        deadline = time.monotonic() + self.timeout
        missing = self._alive.wait(required_processes(self.system), self.timeout)
        if missing:
            raise NotConnected(f"platform {self.system.platform!r}: expected "
                               f"{', '.join(required_processes(self.system))} alive within "
                               f"{self.timeout:g} s, missing {', '.join(missing)}")
        self.position()
        while True:
            starting = [r for r in self.state().reasons if r.endswith(": state waiting")]
            if not starting:
                return
            if time.monotonic() >= deadline:
                raise NotConnected(f"platform {self.system.platform!r}: expected every process "
                                   f"running within {self.timeout:g} s, still starting: "
                                   + "; ".join(starting))

    def close(self) -> None:
        """Undeclare the subscriptions and close the session (idempotent)."""
        for sub in self._subs:
            # a closed session has nothing left to undeclare
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        self._subs = []
        if not self._session.is_closed():
            self._session.close()

    def __enter__(self) -> Stage:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"Stage(platform={self.system.platform!r}, axes={self.axes}, "
                f"units={self.system.unit_ids})")

    # --- motion -------------------------------------------------------------------------------
    def move(self, *, timeout: float | None = None, **targets: float) -> tuple[float, ...]:
        """Move the given axes (SI units; e.g. ``z=2.5e-3, rx=20e-6``, or ``unit0=2.5e-3`` on
        a bench); the others keep their target. Returns the whole target in :attr:`axes`
        order once the system acknowledged it (it acts from its next tick), within
        ``timeout`` s. Raises MoveRefused with the system's reason; nothing moves then."""
        values = self._checked_targets(targets)
        t = self.timeout if timeout is None else timeout
        # One move at a time: each reply carries the whole target, and the tracker must end
        # with the last one (devices of several axes may move from several threads).
        with self._move_lock:
            return self._move(values, t)

    def _move(self, values: dict[str, float], timeout_s: float) -> tuple[float, ...]:
        tracker = self._feed.tracker
        if self.system.coordinated:
            reply = self._request(send_move, timeout_s, {f"{a}_{'m' if a == 'z' else 'rad'}": v
                                                         for a, v in values.items()})
            # the axes given exactly as given; the others as the reply has them (mm, urad)
            target: tuple[float, ...] = tuple(
                values.get(a, float(reply[key]) * scale)
                for a, (key, scale) in zip(PLATFORM_AXES, _MOVE_REPLY, strict=True))
            from_tick = int(reply["from_coordinator_tick"])
        else:
            old = tracker.target or (math.nan,) * len(self.axes)
            new = dict(zip(self.axes, old, strict=True))
            from_tick = 0
            for unit, v in values.items():
                reply = self._request(send_setpoint, timeout_s, unit, {"r_mm": v * 1e3})
                new[unit] = float(reply["r_mm"]) * 1e-3
                from_tick = max(from_tick, int(reply["from_tick"]))
            target = tuple(new[a] for a in self.axes)
        with self._feed.cond:
            tracker.set_target(target, from_tick)
        return target

    def stop(self, timeout: float | None = None) -> tuple[float, ...]:
        """Hold where the stage is now: a move to the position measured at this call (the
        setpoint profile brings it back there from whatever speed it had). Returns that
        target."""
        here = self.position(timeout)
        return self.move(timeout=timeout, **dict(zip(self.axes, here, strict=True)))

    def _checked_targets(self, targets: dict[str, float]) -> dict[str, float]:
        if not targets:
            raise UsageError(f"move: expected one or more of {', '.join(self.axes)}, got none")
        out = {}
        for axis, v in targets.items():
            if axis not in self.axes:
                raise UsageError(f"move: expected axes among {', '.join(self.axes)} "
                                 f"(SI units), got {axis!r}")
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise UsageError(f"move: {axis}: expected a finite number (SI units), "
                                 f"got {v!r}")
            out[axis] = float(v)
        return out

    def _request(self, send: Any, timeout_s: float, *args: Any) -> dict[str, Any]:
        try:
            reply: dict[str, Any] = send(self._session, self.keys, *args, timeout_s)
        except MoveRefused:
            raise
        except UsageError as exc:   # the receiver's refusal, with its reason
            raise MoveRefused(str(exc)) from exc
        except (TransportError, zenoh.ZError) as exc:
            raise NotConnected(str(exc)) from exc
        return reply

    # --- measurements -------------------------------------------------------------------------
    def position(self, timeout: float | None = None) -> tuple[float, ...]:
        """The position measured in the first frame after this call, in :attr:`axes` order
        (platform: the triple-beam pose z m, rx rad, ry rad; bench: each unit's
        interferometer, m)."""
        t = self.timeout if timeout is None else timeout
        got = self._feed.fresh(t)
        if got is None:
            raise self._silence(f"no measured frame within {t:g} s")
        return got[1]

    def on_target(self) -> bool:
        """True when on target (:class:`OnTarget`); False without a target."""
        with self._feed.cond:
            return self._feed.tracker.on_target

    @property
    def target(self) -> tuple[float, ...] | None:
        """The target in :attr:`axes` order: the last one set here or, before, the one the
        system reported (None for a bench that has had no setpoint yet)."""
        return self._feed.tracker.target

    def wait_on_target(self, timeout: float | None = None) -> None:
        """Return once on target; StageTimeout after ``timeout`` s (wall clock), StageFault
        as soon as the system reports a fault (liveliness at once, telemetry every
        FAULT_CHECK_S)."""
        t = self.timeout if timeout is None else timeout
        if self.target is None:
            raise UsageError("wait_on_target: expected a target, got none (move first)")
        deadline = time.monotonic() + t
        while True:
            now = time.monotonic()
            if self._feed.wait_on_target(min(FAULT_CHECK_S, max(0.0, deadline - now))):
                return
            missing = self._alive.missing(required_processes(self.system))
            if missing:
                raise StageFault("stage fault while waiting on target",
                                 tuple(f"{n}: not alive" for n in missing))
            left = deadline - time.monotonic()
            if left <= 0:
                raise StageTimeout(f"not on target within {t:g} s: target {self.target}, "
                                   f"last position {self._last_position()}")
            st = self.state(timeout=min(FAULT_QUERY_S, left))
            if st.state == "fault":
                raise StageFault("stage fault while waiting on target", st.reasons)

    def _last_position(self) -> tuple[float, ...] | None:
        with self._feed.cond:
            return None if self._feed.latest is None else self._feed.latest[1]

    def limits(self) -> dict[str, tuple[float, float]]:
        """Travel limits per axis (SI units), as the system checks them: ``z`` in the open
        interval (0, limiter) with every unit inside its travel as well, ``|rx|, |ry|`` up to
        ``platform.tilt_limit_urad``; a bench unit in the closed interval [0, limiter]."""
        cfg = self.system.config
        travel = (0.0, cfg.contact.limiter_mm * 1e-3)
        if isinstance(cfg, PlatformConfig):
            tilt = cfg.platform.tilt_limit_urad * 1e-6
            return {"z": travel, "rx": (-tilt, tilt), "ry": (-tilt, tilt)}
        return {a: travel for a in self.axes}

    def state(self, timeout: float | None = None) -> StageState:
        """Running, degraded or fault, with the reasons (:class:`StageState`), from every
        process's telemetry and liveliness. Also takes the system's target if another client
        changed it."""
        needed = required_processes(self.system)
        rows = self.telemetry(timeout)
        missing = self._alive.missing(needed)
        if not rows and len(missing) == len(needed):
            raise NotConnected(f"platform {self.system.platform!r}: no process answers")
        self._adopt_target(rows)
        return assess(self.system, rows, missing)

    def telemetry(self, timeout: float | None = None) -> list[dict[str, Any]]:
        """Every process's telemetry reply (JSON objects: role, id, pid, tick, state,
        counters, peers and the role's own fields; docs/protocol.md), by role and id.

        A process that is alive but did not answer is asked once more: one reply can be lost
        on the way (the hub drops a query that comes too soon after another on a busy
        machine). Silent twice, it is left out (:meth:`state` calls that a fault)."""
        rows = self._query_telemetry(timeout)
        needed = required_processes(self.system)
        missing = self._alive.missing(needed)
        answered = {_name(r) for r in rows}
        if any(n not in answered and n not in missing for n in needed):
            again = {_name(r): r for r in self._query_telemetry(timeout)}
            rows = [r for r in rows if _name(r) not in again] + list(again.values())
        return rows

    def _query_telemetry(self, timeout: float | None) -> list[dict[str, Any]]:
        t = self.timeout if timeout is None else timeout
        with self._query_lock:
            wait_s = self._next_query - time.monotonic()
            if wait_s > 0:
                time.sleep(wait_s)
            self._next_query = time.monotonic() + self._query_interval_s
            try:
                # fresh: a lab script reads what is, not a copy from before its last move
                return query_telemetry(self._session, self.keys.all_telemetry, t, fresh=True)
            except zenoh.ZError as exc:
                raise NotConnected(f"telemetry query failed: {exc}") from exc

    def _adopt_target(self, rows: Sequence[dict[str, Any]]) -> None:
        """Take the target the system reports if it differs from the tracked one, but only
        from a reply at or after the tick the tracked target acts from: an older (or cached)
        reply does not know the last move yet."""
        by_name = {_name(r): r for r in rows}
        if self.system.coordinated:
            rows_used = [by_name.get(f"coordinator/{COORDINATOR_ID}", {})]
            got = rows_used[0].get("target")
            reported = tuple(float(v) for v in got) if isinstance(got, list) else None
        else:
            rows_used = [by_name.get(f"agent/{u}", {}) for u in self.axes]
            mm = [r.get("agent", {}).get("setpoint_mm") for r in rows_used]
            reported = None if None in mm else tuple(float(v) * 1e-3 for v in mm)
        tick = min(int(r.get("tick", -1)) for r in rows_used)
        tracker = self._feed.tracker
        with self._feed.cond:
            if reported is None or len(reported) != len(self.axes) or tick < tracker.from_tick:
                return
            if tracker.target is None or any(abs(a - b) > SAME_TARGET for a, b in
                                             zip(reported, tracker.target, strict=True)):
                tracker.set_target(reported, tick)

    def stream(self, rate_hz: float = 100.0, *, timeout: float | None = None
               ) -> Iterator[Sample]:
        """Samples (:class:`Sample`: position and every unit's force split) as they come, one
        per ``1 / rate_hz`` s of system time at most (every measured sample at rates above
        the frame rate). Each sample must come within ``timeout`` s (wall clock)."""
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | float) or not (
                math.isfinite(rate_hz) and rate_hz > 0):
            raise UsageError(f"stream: rate_hz: expected a positive number, got {rate_hz!r}")
        t = self.timeout if timeout is None else timeout
        return self._samples(max(1, round(1.0 / (rate_hz * self.system.ts_s))), t)

    def _samples(self, step: int, timeout_s: float) -> Iterator[Sample]:
        lis = self._feed.listen(step)
        try:
            while True:
                try:
                    yield lis.queue.get(timeout=timeout_s)
                except queue.Empty:
                    raise self._silence(f"no sample within {timeout_s:g} s") from None
        finally:
            self._feed.unlisten(lis)

    def _silence(self, what: str) -> NotConnected | StageTimeout:
        """The error for a stream that went quiet: NotConnected if no process is alive."""
        needed = required_processes(self.system)
        missing = self._alive.missing(needed)
        if len(missing) == len(needed):
            return NotConnected(f"platform {self.system.platform!r}: {what}; no process alive")
        return StageTimeout(f"platform {self.system.platform!r}: {what}"
                            + (f"; not alive: {', '.join(missing)}" if missing else ""))


# --- connecting ---------------------------------------------------------------------------------

def _discover(session: zenoh.Session, endpoint: str, timeout_s: float) -> str:
    """The platform whose simulator answers telemetry on this Zenoh session."""
    try:
        rows = query_telemetry(session, "lau/*/proc/sim/*/telemetry", timeout_s)
    except zenoh.ZError as exc:
        raise NotConnected(f"telemetry query on {endpoint} failed: {exc}") from exc
    names = sorted({str(r.get("platform")) for r in rows})
    if not names:
        raise NotConnected(f"no simulator answers on {endpoint} within {timeout_s:g} s")
    if len(names) > 1:
        raise UsageError(f"connect: several platforms answer on {endpoint} ({', '.join(names)}):"
                         " connect with the config file of the one you mean")
    return names[0]


def _config_of_platform(name: str, endpoint: str) -> Any:
    """The repository's config whose ``meta.platform`` is ``name``."""
    for path in sorted(REPO_CONFIG_DIR.glob("*.toml")):
        cfg = load_config(str(path))
        if cfg.meta.platform == name:
            return cfg
    raise UsageError(f"connect: platform {name!r} answers on {endpoint}, but no config in "
                     f"{REPO_CONFIG_DIR} names it: connect with its config file and "
                     "endpoint=")


def connect(config_or_endpoint: str | Path, *, endpoint: str | None = None,
            credentials: str | Path | None = None, timeout: float = DEFAULT_TIMEOUT_S,
            on_target: OnTarget | None = None) -> Stage:
    """Connect to a running stage; returns a :class:`Stage` (a context manager).

    ``config_or_endpoint``: the config file the system runs (its platform, units and limits;
    the endpoint is its ``zenoh.listen`` + ``zenoh.connect``, as for the command-line
    clients), or a Zenoh endpoint such as ``tcp/127.0.0.1:7447``, where the platform is the
    one whose simulator answers and its config the repository's of that platform name.
    ``endpoint`` replaces the config's endpoint. ``timeout`` (s) bounds connecting and is the
    default of every call. Returns once every process the stage needs is alive and running;
    raises NotConnected if nothing answers, or if a process is not alive or still starting,
    within ``timeout``.
    """
    if isinstance(timeout, bool) or not isinstance(timeout, int | float) or not (
            math.isfinite(timeout) and timeout > 0):
        raise UsageError(f"connect: timeout: expected a positive number of s, got {timeout!r}")
    arg = str(config_or_endpoint)
    if endpoint is not None and (reason := check_endpoint(endpoint)):
        raise UsageError(f"connect: endpoint: expected {reason}, got {endpoint!r}")
    cfg = None if not check_endpoint(arg) else load_config(arg)
    zc = ZenohConfig() if cfg is None else cfg.zenoh
    if endpoint is not None:
        targets = [endpoint]
    else:
        targets = [arg] if cfg is None else [*zc.listen, *zc.connect]
    # found as the command-line clients find it (docs/security.md)
    security = client_security(cfg, credentials, endpoints=targets)
    if cfg is None and security.identity is not None:
        cfg = _config_of_platform(security.identity.platform, targets[0])
    try:
        session = open_client_session(zc, security, timeout_s=timeout, connect=targets)
    except TransportError as exc:
        raise NotConnected(f"connect: {exc}") from exc
    try:
        if cfg is None:
            cfg = _config_of_platform(_discover(session, targets[0], timeout), targets[0])
        stage = Stage(session, system_of(cfg), timeout=timeout,
                      on_target=on_target or OnTarget())
    except BaseException:
        session.close()
        raise
    try:
        stage._ready()
    except BaseException:
        stage.close()
        raise
    return stage


__all__ = ["OnTarget", "Sample", "Stage", "StageState", "UnitSample", "assess", "connect",
           "open_client_session", "required_processes"]
