"""The agent process: one LAU's controller behind its Zenoh keys.

Receives SENSOR frames of its unit, runs ``agent.tick`` and publishes the ACTUATOR frame (same
tick) and an ESTIMATE frame; answers setpoint queries (JSON) with a JSON reply or a JSON error
reply that says why nothing moved. Everything that reaches the controller passes through the
single main-loop thread, in arrival order: sensor frames and setpoint requests share one queue,
so a setpoint acknowledged before tick k's frame was sent is in force at tick k (this is what
makes distributed runs with setpoint schedules deterministic).

On a platform the agent also takes FORCE frames from the coordinator and sends it a REPORT
frame every coordinator tick; a sensor frame whose force command is not here yet waits for it
(lockstep) at most ``zenoh.lockstep_timeout_ms``, then ticks with the command in force (a
deadline miss). The agent itself runs inside :class:`~lau_platform.runtime.hosts.AgentHost`,
as in one process, so both give the same commands bit for bit.

Per tick only the ACTUATOR frame is required; the ESTIMATE stream is decimated
(``zenoh.estimate_every_ticks``, default every 10th tick = 1 kHz, what a coordinator or a
monitor needs). A recording simulator asks for the agent's *signal log* instead: ``{"op":
"start"}`` on ``proc/agent/<unit>/log`` before the clock starts, ``{"op": "fetch"}`` after the
last tick; the host keeps every tick's recorded signals in a compact float64 array and the
agent replies with LOG frames. This halves the per-tick messages of a recorded run
(docs/performance.md).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh

from lau_platform.errors import FrameError, LauError
from lau_platform.runtime.hosts import AgentHost
from lau_platform.signals import SensorFrame
from lau_platform.transport import codec
from lau_platform.transport.keys import Keys
from lau_platform.transport.node import POLL_S, Node, direct_callback, undeclare_all, worth_logging
from lau_platform.transport.requests import parse_setpoint_request
from lau_platform.transport.session import congestion_of, priority_of

log = logging.getLogger("lau_platform.transport")

#: A force command beyond +-MAX_FORCE_N is far above what one unit can produce: refused as a
#: corrupt frame.
MAX_FORCE_N = 100.0


class AgentNode(Node):
    """Zenoh front end of one agent (see module doc)."""

    def __init__(self, session: zenoh.Session, keys: Keys, host: AgentHost, *, zc: Any,
                 ts_s: float) -> None:
        super().__init__(session, keys, "agent", host.unit, ts_s=ts_s, zc=zc)
        self.unit = host.unit
        self.host = host
        self.last_tick = -1
        self.gaps = 0
        self.setpoints_accepted = 0
        self.setpoints_refused = 0
        self.force_misses = 0
        self._est_every = int(zc.estimate_every_ticks)
        self._backlog: deque[SensorFrame] = deque()   # frames waiting for their command
        self._pending_deadline = 0.0
        self._force_timeout_s = zc.lockstep_timeout_ms * 1e-3
        self._inbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        qos = {"priority": priority_of(zc.priority), "express": zc.express,
               "congestion_control": congestion_of(zc.congestion_control)}
        unit = self.unit
        self._act_pub = session.declare_publisher(
            keys.actuator(unit), encoding=codec.ENCODING_FRAME, **qos)
        self._est_pub = session.declare_publisher(
            keys.estimate(unit), encoding=codec.ENCODING_FRAME, **qos)
        self._setpoint_q = session.declare_queryable(
            keys.setpoint(unit), zenoh.handlers.Callback(self._enqueue("setpoint")))
        self._log_q = session.declare_queryable(
            keys.signal_log("agent", unit), zenoh.handlers.Callback(self._enqueue("log")))
        self._platform_ents: list[Any] = []
        self._report_pub: Any = None
        if host.coordinated:
            self._report_pub = session.declare_publisher(
                keys.report(unit), encoding=codec.ENCODING_FRAME, **qos)
            self._platform_ents = [self._report_pub, session.declare_subscriber(
                keys.force(unit), direct_callback(self._enqueue_bytes("force")))]
        self._sensor_sub = session.declare_subscriber(
            keys.sensor(unit), direct_callback(self._enqueue_bytes("sensor")))
        self.state = "waiting"
        if not host.coordinated:
            self.announce()
        # on a platform: announced by serve() once the coordinator's report subscriber is
        # linked (Node.announce_when_matched)

    # --- callbacks: enqueue only ------------------------------------------------------------
    def _enqueue_bytes(self, kind: str) -> Any:
        put = self._inbox.put

        def cb(sample: zenoh.Sample) -> None:
            put((kind, sample.payload.to_bytes()))
        return cb

    def _enqueue(self, kind: str) -> Any:
        put = self._inbox.put

        def cb(query: zenoh.Query) -> None:
            put((kind, query))
        return cb

    def extra_telemetry(self) -> dict[str, Any]:
        h = self.host
        out: dict[str, Any] = {"unit": self.unit, "frame_gaps": self.gaps,
                               "platform": None if h.ratio is None else {
                                   "coordinator_every_ticks": h.ratio,
                                   "force_n": h.force_n, "force_tick": h.force_tick,
                                   "force_misses": self.force_misses},
                               "setpoints": {"accepted": self.setpoints_accepted,
                                             "refused": self.setpoints_refused}}
        try:
            out["agent"] = h.agent.telemetry()
        except LauError as exc:
            out["agent"] = {"error": str(exc)}
        return out

    # --- frames -----------------------------------------------------------------------------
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
        self._backlog.append(frame)
        self._drain()

    def handle_force(self, data: bytes) -> None:
        self.counters.received += 1
        try:
            tick, f = codec.decode_force(data, self.unit)
        except FrameError as exc:
            self.reject("force", exc)
            return
        h = self.host
        if h.ratio is None or tick % h.ratio or tick <= h.force_tick:
            self.reject("force", f"force frame: expected a new coordinator tick (multiple of "
                                 f"{h.ratio}, > {h.force_tick}), got {tick}")
            return
        if not -MAX_FORCE_N <= f <= MAX_FORCE_N:
            self.reject("force", f"force frame: expected |f| <= {MAX_FORCE_N:g} N, got {f!r}")
            return
        h.offer_force(tick, f)
        self._drain()

    def _drain(self) -> None:
        """Run the queued frames whose force command is here, in tick order."""
        bl = self._backlog
        while bl and self.host.force_ready(bl[0].tick):
            self._run(bl.popleft())
            self._pending_deadline = 0.0
        if bl and not self._pending_deadline:
            self._pending_deadline = time.perf_counter() + self._force_timeout_s

    def _force_deadline(self) -> None:
        """The pending frame's command did not come in time: tick with the one in force."""
        if not self._backlog:
            return
        frame = self._backlog.popleft()
        self._pending_deadline = 0.0
        self.force_misses += 1
        self.counters.deadline_misses += 1
        if worth_logging(self.force_misses):
            log.warning("agent/%s: tick %d: no force command in time; keeping %.6g N "
                        "(miss #%d)", self.unit, frame.tick, self.host.force_n,
                        self.force_misses)
        self.host.keep_last_force(frame.tick)
        self._run(frame)
        self._drain()

    def _run(self, frame: SensorFrame) -> None:
        cmd, report = self.host.tick(frame)
        self._act_pub.put(codec.encode_actuator(self.unit, cmd))
        self.counters.published += 1
        if report is not None:
            r = report.unit
            self._report_pub.put(codec.encode_report(self.unit, report.tick, r.x_mm, r.v_mm_s,
                                                     r.f_dist_n, r.fault, report.f_start_n))
            self.counters.published += 1
        if frame.tick % self._est_every == 0:
            self._est_pub.put(codec.encode_estimate(self.unit, frame.tick,
                                                    self.host.agent.signal_values()))
            self.counters.published += 1

    # --- requests ---------------------------------------------------------------------------
    def handle_log(self, query: zenoh.Query) -> None:
        """``{"op": "start"}``: log from the next tick on; ``{"op": "fetch"}``: reply with the
        log as LOG frames (several replies of at most ``codec.LOG_CHUNK_BYTES``), then drop it."""
        key = self.keys.signal_log("agent", self.unit)
        log_ = self.host.log
        with query:
            try:
                req = codec.decode_json_object(query.payload.to_bytes() if query.payload
                                               else None, "signal-log request",
                                               max_bytes=codec.REQUEST_MAX_BYTES)
                op = req.get("op")
                if op not in ("start", "fetch"):
                    raise FrameError(f"signal-log request: expected op 'start' or 'fetch', "
                                     f"got {op!r}")
                if op == "fetch" and not log_.active:
                    raise FrameError("signal-log fetch: expected a started log, got none "
                                     "(send {\"op\": \"start\"} before the run)")
            except FrameError as exc:
                self.reject("log", exc)
                query.reply_err(codec.encode_json({"ok": False, "unit": self.unit,
                                                   "error": str(exc)}),
                                encoding=codec.ENCODING_JSON)
                return
            if op == "start":
                log_.start(self.last_tick + 1)
                query.reply(key, codec.encode_json({"ok": True, "unit": self.unit,
                                                    "from_tick": log_.first}),
                            encoding=codec.ENCODING_JSON)
                return
            first = log_.first
            for part in codec.log_frames(self.unit, first, log_.take(), len(log_.schema)):
                query.reply(key, part, encoding=codec.ENCODING_FRAME)

    def handle_setpoint(self, query: zenoh.Query) -> None:
        with query:  # always finalised, whatever the outcome
            if self.host.coordinated:
                # On a platform the unit's motion comes from the coordinator's force
                # commands only: a position setpoint would fight the other units.
                self._refuse_setpoint(query, f"unit {self.unit} is part of platform "
                                      f"{self.keys.platform!r}: its agent takes no setpoints; "
                                      "move the platform (move --z / --rx / --ry)")
                return
            try:
                r_mm = parse_setpoint_request(query.payload.to_bytes() if query.payload
                                              else None)
                self.host.agent.set_setpoint_mm(r_mm)
            except FrameError as exc:
                self.reject("setpoint", exc)
                self._refuse_setpoint(query, exc)
                return
            except LauError as exc:  # the controller refused it (range, speed): nothing moves
                log.warning("agent/%s: refused setpoint: %s", self.unit, exc)
                self._refuse_setpoint(query, exc)
                return
            self.setpoints_accepted += 1
            log.info("agent/%s: setpoint %.6g mm accepted at tick %d", self.unit, r_mm,
                     self.last_tick + 1)
            query.reply(self.keys.setpoint(self.unit),
                        codec.encode_json({"ok": True, "unit": self.unit, "r_mm": r_mm,
                                           "from_tick": self.last_tick + 1}),
                        encoding=codec.ENCODING_JSON)

    def _refuse_setpoint(self, query: zenoh.Query, exc: Exception | str) -> None:
        self.setpoints_refused += 1
        query.reply_err(codec.encode_json({"ok": False, "unit": self.unit, "error": str(exc)}),
                        encoding=codec.ENCODING_JSON)

    # --- main loop --------------------------------------------------------------------------
    def serve(self, stop: threading.Event, max_ticks: int | None = None) -> None:
        """Main loop until ``stop`` is set (or ``max_ticks`` frames were handled)."""
        handled = 0
        if (self.host.coordinated and self._token is None
                and not self.announce_when_matched([self._report_pub], stop)):
            return
        handlers: dict[str, Callable[[Any], None]] = {
            "force": self.handle_force, "setpoint": self.handle_setpoint, "log": self.handle_log}
        while not stop.is_set():
            timeout = POLL_S
            if self._backlog:
                timeout = min(POLL_S, max(0.0, self._pending_deadline - time.perf_counter()))
            try:
                kind, item = self._inbox.get(timeout=timeout)
            except queue.Empty:
                if self._backlog and time.perf_counter() >= self._pending_deadline:
                    self._force_deadline()
                continue
            if kind != "sensor":
                handlers[kind](item)
                continue
            self.handle_sensor(item)
            handled += 1
            if max_ticks is not None and handled >= max_ticks and not self._backlog:
                return

    def close(self) -> None:
        undeclare_all((self._sensor_sub, self._setpoint_q, self._log_q, self._act_pub,
                       self._est_pub, *self._platform_ents))
        super().close()
