"""The agent process: one LAU's controller behind its Zenoh keys.

Receives SENSOR frames of its unit, runs ``agent.tick`` and publishes the ACTUATOR frame (same
tick) and an ESTIMATE frame; answers setpoint queries (JSON) with a JSON reply or a JSON error
reply that says why nothing moved. Everything that reaches the controller passes through the
single main-loop thread, in arrival order: sensor frames and setpoint requests share one queue,
so a setpoint acknowledged before tick k's frame was sent is in force at tick k (this is what
makes distributed runs with setpoint schedules deterministic).

Per tick only the ACTUATOR frame is required; the ESTIMATE stream is decimated
(``zenoh.estimate_every_ticks``, default every 10th tick = 1 kHz, what a coordinator or a
monitor needs). A recording simulator asks for the agent's *signal log* instead: ``{"op":
"start"}`` on ``proc/agent/<unit>/log`` before the clock starts, ``{"op": "fetch"}`` after the
last tick; the agent keeps every tick's :data:`~lau_platform.transport.codec.ESTIMATE_FIELDS`
in a compact float64 array and replies with LOG frames. This halves the per-tick messages of
a recorded run (docs/performance.md).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import re
import sys
import threading
import time
from array import array
from collections import deque
from typing import Any, Protocol

import zenoh

from lau_platform.errors import FrameError, LauError
from lau_platform.signals import ActuatorCommand, SensorFrame
from lau_platform.transport import codec
from lau_platform.transport.keys import Keys
from lau_platform.transport.node import Node, direct_callback
from lau_platform.transport.session import congestion_of, priority_of

log = logging.getLogger("lau_platform.transport")

#: Accepted forms of a setpoint value: a number (mm) or a string with a unit.
_LENGTH_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(mm|um|µm|nm|m)?\s*$")
_TO_MM = {"mm": 1.0, None: 1.0, "um": 1e-3, "µm": 1e-3, "nm": 1e-6, "m": 1e3}


class AgentLike(Protocol):
    """What the agent node needs from a controller (agents.lau_agent.LauAgent)."""

    def tick(self, frame: SensorFrame) -> ActuatorCommand: ...
    def set_setpoint_mm(self, r_mm: float) -> None: ...
    def signal_values(self) -> tuple[float, ...]: ...
    def telemetry(self) -> dict[str, Any]: ...


def parse_length_mm(value: Any) -> float:
    """Setpoint value in mm from ``2.555``, ``"2.555mm"``, ``"2555 um"``; FrameError otherwise."""
    if isinstance(value, bool):
        raise FrameError(f"setpoint: expected a length like 2.555 or '2.555mm', got {value!r}")
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        m = _LENGTH_RE.match(value)
        if m:
            return float(m.group(1)) * _TO_MM[m.group(2)]
    raise FrameError(f"setpoint: expected a length like 2.555 or '2.555mm', got {value!r}")


def parse_setpoint_request(payload: bytes | None) -> float:
    """Target in mm from a setpoint request ``{"r_mm": 2.555}`` or ``{"to": "2.555mm"}``."""
    obj = codec.decode_json_object(payload, "setpoint request")
    keys = set(obj) & {"r_mm", "to"}
    if len(keys) != 1:
        raise FrameError("setpoint request: expected exactly one of 'r_mm' (number, mm) or "
                         f"'to' (e.g. '2.555mm'), got keys {sorted(obj)}")
    return parse_length_mm(obj[keys.pop()])


class AgentNode(Node):
    """Zenoh front end of one agent (see module doc)."""

    def __init__(self, session: zenoh.Session, keys: Keys, unit: str, agent: AgentLike, *,
                 zc: Any, ts_s: float, platform_ratio: int | None = None,
                 floating_start: bool = False) -> None:
        super().__init__(session, keys, "agent", unit, ts_s=ts_s)
        self.unit = unit
        self.agent = agent
        self.last_tick = -1
        self.gaps = 0
        self.setpoints_accepted = 0
        self.setpoints_refused = 0
        self._est_every = int(zc.estimate_every_ticks)
        self._log: array | None = None      # float64 rows of ESTIMATE_FIELDS, from _log_first
        self._log_first = 0
        self._n_fields = len(codec.ESTIMATE_FIELDS)
        # Platform mode: the coordinator runs every `ratio` ticks; its force command of tick c
        # (computed from this agent's report of tick c) is in force from tick c + 1 on, as in
        # lau_platform/platform_runner.py. A frame that needs a command not yet here waits
        # for it (lockstep), at most zenoh.lockstep_timeout_ms (then: last command, a miss).
        self._ratio = platform_ratio
        self._forces: dict[int, float] = {}
        self._force_tick = -1                 # coordinator tick of the command in force
        # Floating start (units.x0_mm > 0): the first command is what the unit delivers at
        # tick 0 (platform_force_from_frame_n of frame 0), as platform_runner.build_system.
        self._floating = floating_start
        self.f_start_n = 0.0
        self.force_n = 0.0
        self.force_misses = 0
        self._backlog: deque[SensorFrame] = deque()   # frames waiting for their command
        self._pending_deadline = 0.0
        self._force_timeout_s = zc.lockstep_timeout_ms * 1e-3
        self._inbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        qos = {"priority": priority_of(zc.priority), "express": zc.express,
               "congestion_control": congestion_of(zc.congestion_control)}
        self._act_pub = session.declare_publisher(
            keys.actuator(unit), encoding=codec.ENCODING_FRAME, **qos)
        self._est_pub = session.declare_publisher(
            keys.estimate(unit), encoding=codec.ENCODING_FRAME, **qos)
        self._setpoint_q = session.declare_queryable(
            keys.setpoint(unit), zenoh.handlers.Callback(self._on_setpoint))
        self._log_q = session.declare_queryable(
            keys.signal_log("agent", unit), zenoh.handlers.Callback(self._on_log))
        self._platform_ents: list[Any] = []
        if platform_ratio is not None:
            agent.set_platform_command_n(0.0)  # type: ignore[attr-defined]
            self._report_pub = session.declare_publisher(
                keys.report(unit), encoding=codec.ENCODING_FRAME, **qos)
            self._platform_ents = [self._report_pub, session.declare_subscriber(
                keys.force(unit), direct_callback(self._on_force))]
        self._sensor_sub = session.declare_subscriber(
            keys.sensor(unit), direct_callback(self._on_sensor))
        self.state = "waiting"
        if platform_ratio is None:
            self.announce()
        # platform mode: announced by serve() once the coordinator's report subscriber is
        # linked (Node.announce_when_matched)

    def _on_sensor(self, sample: zenoh.Sample) -> None:
        self._inbox.put(("sensor", sample.payload.to_bytes()))

    def _on_setpoint(self, query: zenoh.Query) -> None:
        self._inbox.put(("setpoint", query))

    def _on_log(self, query: zenoh.Query) -> None:
        self._inbox.put(("log", query))

    def _on_force(self, sample: zenoh.Sample) -> None:
        self._inbox.put(("force", sample.payload.to_bytes()))

    def extra_telemetry(self) -> dict[str, Any]:
        out: dict[str, Any] = {"unit": self.unit, "frame_gaps": self.gaps,
                               "platform": None if self._ratio is None else {
                                   "coordinator_every_ticks": self._ratio,
                                   "force_n": self.force_n, "force_tick": self._force_tick,
                                   "force_misses": self.force_misses},
                               "setpoints": {"accepted": self.setpoints_accepted,
                                             "refused": self.setpoints_refused}}
        try:
            out["agent"] = self.agent.telemetry()
        except LauError as exc:
            out["agent"] = {"error": str(exc)}
        return out

    def handle_sensor(self, data: bytes) -> None:
        self.counters.received += 1
        try:
            _, frame = codec.decode_sensor(data, self.unit)
        except FrameError as exc:
            self.reject("sensor", exc)
            return
        if frame.tick <= self.last_tick:
            self.reject("sensor", f"sensor frame: expected tick > {self.last_tick}, got "
                                  f"{frame.tick} (stale or duplicate)")
            return
        if frame.tick != self.last_tick + 1 and self.last_tick >= 0:
            self.gaps += frame.tick - self.last_tick - 1
        self.last_tick = frame.tick
        self.tick = frame.tick
        self.state = "running"
        if self._ratio is None:
            self._run(frame)
            return
        self._backlog.append(frame)
        self._drain()

    def _drain(self) -> None:
        """Run the queued frames whose force command is here, in tick order."""
        bl = self._backlog
        while bl and self._force_ready(bl[0].tick):
            self._run(bl.popleft())
            self._pending_deadline = 0.0
        if bl and not self._pending_deadline:
            self._pending_deadline = time.perf_counter() + self._force_timeout_s

    def _needed_force_tick(self, k: int) -> int:
        """Coordinator tick whose command must be in force at agent tick ``k`` (-1: initial)."""
        return -1 if k == 0 else ((k - 1) // self._ratio) * self._ratio  # type: ignore[operator]

    def _force_ready(self, k: int) -> bool:
        """Install the command needed at tick ``k`` if it is here; False if still missing."""
        need = self._needed_force_tick(k)
        if need <= self._force_tick:
            return True
        if need not in self._forces:
            return False
        for t in [t for t in self._forces if t <= need]:
            f = self._forces.pop(t)
            if t == need:
                self.force_n = f
        self._force_tick = need
        self.agent.set_platform_command_n(self.force_n)  # type: ignore[attr-defined]
        return True

    def handle_force(self, data: bytes) -> None:
        self.counters.received += 1
        try:
            tick, f = codec.decode_force(data, self.unit)
        except FrameError as exc:
            self.reject("force", exc)
            return
        if self._ratio is None or tick % self._ratio or tick <= self._force_tick:
            self.reject("force", f"force frame: expected a new coordinator tick (multiple of "
                                 f"{self._ratio}, > {self._force_tick}), got {tick}")
            return
        if not -100.0 <= f <= 100.0:
            self.reject("force", f"force frame: expected |f| <= 100 N, got {f!r}")
            return
        self._forces[tick] = f
        self._drain()

    def _force_deadline(self) -> None:
        """The pending frame's command did not come in time: tick with the last one."""
        if not self._backlog:
            return
        frame = self._backlog.popleft()
        self._pending_deadline = 0.0
        self.force_misses += 1
        self.counters.deadline_misses += 1
        if self.force_misses <= 10 or self.force_misses % 1000 == 0:
            log.warning("agent/%s: tick %d: no force command of coordinator tick %d; keeping "
                        "%.6g N (miss #%d)", self.unit, frame.tick,
                        self._needed_force_tick(frame.tick), self.force_n, self.force_misses)
        self._force_tick = self._needed_force_tick(frame.tick)
        self._run(frame)
        self._drain()

    def _run(self, frame: SensorFrame) -> None:
        if self._floating and frame.tick == 0:
            a: Any = self.agent
            self.f_start_n = self.force_n = a.platform_force_from_frame_n(frame)
            a.set_platform_command_n(self.force_n)
        cmd = self.agent.tick(frame)
        if cmd.tick != frame.tick:  # the controller answers for the frame it was given
            cmd = ActuatorCommand(frame.tick, cmd.pressure_bar, cmd.current_ma)
        values = self.agent.signal_values()
        log_ = self._log
        if log_ is not None:
            # A skipped tick (gap) repeats the last values, as a sample-and-hold would.
            missing = frame.tick - self._log_first - len(log_) // self._n_fields
            if missing > 0 and len(log_):
                log_.extend(log_[-self._n_fields:] * missing)
            log_.extend(values)
        self._act_pub.put(codec.encode_actuator(self.unit, cmd))
        self.counters.published += 1
        if self._ratio is not None and frame.tick % self._ratio == 0:
            x, v, f_d, fault = self.agent.report()  # type: ignore[attr-defined]
            self._report_pub.put(codec.encode_report(self.unit, frame.tick, x, v, f_d, fault,
                                                     self.f_start_n))
            self.counters.published += 1
        if frame.tick % self._est_every == 0:
            self._est_pub.put(codec.encode_estimate(self.unit, frame.tick, values))
            self.counters.published += 1

    def handle_log(self, query: zenoh.Query) -> None:
        """``{"op": "start"}``: log from the next tick on; ``{"op": "fetch"}``: reply with the
        log as LOG frames (several replies of at most LOG_CHUNK_TICKS ticks), then drop it."""
        key = self.keys.signal_log("agent", self.unit)
        with query:
            try:
                req = codec.decode_json_object(query.payload.to_bytes() if query.payload
                                               else None, "signal-log request")
                op = req.get("op")
                if op not in ("start", "fetch"):
                    raise FrameError(f"signal-log request: expected op 'start' or 'fetch', "
                                     f"got {op!r}")
                if op == "fetch" and self._log is None:
                    raise FrameError("signal-log fetch: expected a started log, got none "
                                     "(send {\"op\": \"start\"} before the run)")
            except FrameError as exc:
                self.reject("log", exc)
                query.reply_err(codec.encode_json({"ok": False, "unit": self.unit,
                                                   "error": str(exc)}),
                                encoding=codec.ENCODING_JSON)
                return
            if op == "start":
                self._log = array("d")
                self._log_first = self.last_tick + 1
                query.reply(key, codec.encode_json({"ok": True, "unit": self.unit,
                                                    "from_tick": self._log_first}),
                            encoding=codec.ENCODING_JSON)
                return
            log_ = self._log or array("d")   # not None (checked above); may be empty
            self._log = None
            if sys.byteorder != "little":
                log_.byteswap()
            nf = self._n_fields
            n = len(log_) // nf
            step = codec.LOG_CHUNK_TICKS
            for a in range(0, n, step):
                b = min(n, a + step)
                query.reply(key, codec.encode_log(self.unit, self._log_first + a,
                                                  log_[a * nf:b * nf].tobytes()),
                            encoding=codec.ENCODING_FRAME)
            if n == 0:
                query.reply(key, codec.encode_log(self.unit, self._log_first, b""),
                            encoding=codec.ENCODING_FRAME)

    def handle_setpoint(self, query: zenoh.Query) -> None:
        with query:  # always finalised, whatever the outcome
            try:
                r_mm = parse_setpoint_request(query.payload.to_bytes() if query.payload
                                              else None)
                self.agent.set_setpoint_mm(r_mm)
            except FrameError as exc:
                self.reject("setpoint", exc)
                self.setpoints_refused += 1
                query.reply_err(codec.encode_json({"ok": False, "unit": self.unit,
                                                   "error": str(exc)}),
                                encoding=codec.ENCODING_JSON)
                return
            except LauError as exc:  # the controller refused it (range, speed): nothing moves
                self.setpoints_refused += 1
                log.warning("agent/%s: refused setpoint: %s", self.unit, exc)
                query.reply_err(codec.encode_json({"ok": False, "unit": self.unit,
                                                   "error": str(exc)}),
                                encoding=codec.ENCODING_JSON)
                return
            self.setpoints_accepted += 1
            log.info("agent/%s: setpoint %.6g mm accepted at tick %d", self.unit, r_mm,
                     self.last_tick + 1)
            query.reply(self.keys.setpoint(self.unit),
                        codec.encode_json({"ok": True, "unit": self.unit, "r_mm": r_mm,
                                           "from_tick": self.last_tick + 1}),
                        encoding=codec.ENCODING_JSON)

    def serve(self, stop: threading.Event, max_ticks: int | None = None) -> None:
        """Main loop until ``stop`` is set (or ``max_ticks`` frames were handled)."""
        handled = 0
        if (self._ratio is not None and self._token is None
                and not self.announce_when_matched([self._report_pub], stop)):
            return
        while not stop.is_set():
            if self._backlog:
                timeout = min(0.1, max(0.0, self._pending_deadline - time.perf_counter()))
            else:
                timeout = 0.1
            try:
                kind, item = self._inbox.get(timeout=timeout)
            except queue.Empty:
                if self._backlog and time.perf_counter() >= self._pending_deadline:
                    self._force_deadline()
                continue
            if kind == "sensor":
                self.handle_sensor(item)
                handled += 1
                if max_ticks is not None and handled >= max_ticks and not self._backlog:
                    return
            elif kind == "force":
                self.handle_force(item)
            elif kind == "setpoint":
                self.handle_setpoint(item)
            else:
                self.handle_log(item)

    def close(self) -> None:
        for ent in (self._sensor_sub, self._setpoint_q, self._log_q, self._act_pub,
                    self._est_pub, *self._platform_ents):
            with contextlib.suppress(zenoh.ZError):
                ent.undeclare()
        super().close()
