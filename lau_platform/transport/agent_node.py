"""The agent process: one LAU's controller behind its Zenoh keys.

Receives the SENSOR frames (one per tick, every unit's readings) and takes its unit's entry,
runs ``agent.tick`` and publishes the ACTUATOR frame (same tick) and an ESTIMATE frame;
answers setpoint queries (JSON) with a JSON reply or a JSON error reply that says why nothing
moved. Everything that reaches the controller passes through the single main-loop thread. The
sensor and force frames come straight from Zenoh's channels (one wake-up per frame,
:mod:`lau_platform.transport.channels`); requests and liveliness changes come through the
inbox and wake the main loop. A request is handled after every frame that arrived before it (the
simulator sends frames and requests over the same link, in order), so a setpoint acknowledged
before tick k's frame was sent is in force at tick k (this is what makes distributed runs with
setpoint schedules deterministic).

On a platform the agent also takes FORCE frames from the coordinator and sends it a REPORT
frame every coordinator tick; a sensor frame whose force command is not here yet waits for it
(lockstep) at most ``zenoh.lockstep_timeout_ms``. The agent itself runs inside
:class:`~lau_platform.runtime.hosts.AgentHost`, as in one process, so both give the same
commands bit for bit.

Faults (docs/platform.md): a force command that misses its deadline, or the coordinator's
liveliness token gone, makes the agent hold its unit's own height locally (bumpless, on top of
the last force command) and, after ``control.coordinator_lost_hold_s``, land at
``control.landing_speed_mm_s``; it no longer waits for force commands until the coordinator is
heard again (a force frame, not its liveliness token), and the first command that arrives in
time ends the hold. The simulator's token gone (or no sensor frame for :data:`SIM_SILENT_S`)
stops the agent commanding: frames waiting for their command are dropped and telemetry says
``simulator lost``. Every frame is untrusted (:mod:`lau_platform.runtime.hosts`): ticks
outside the window are rejected, a sensor frame without a valid entry of this unit is
rejected before it counts as the newest frame let in, an implausible reading is replaced by
the agent's prediction, the inbox and the sensor channel are bounded
(:mod:`lau_platform.transport.guards`, :mod:`lau_platform.transport.channels`).

Per tick only the ACTUATOR frame is required; the ESTIMATE stream is decimated
(``zenoh.estimate_every_ticks``, default every 10th tick = 1 kHz, what a coordinator or a
monitor needs). A recording simulator asks for the agent's *signal log* instead: ``{"op":
"start", "token": T}`` on ``proc/agent/<unit>/log`` before the clock starts, ``{"op": "fetch",
"token": T}`` after the last tick (T: the run's token; while the run records nobody else may
start or fetch the log); the host keeps every tick's recorded signals in a compact float64
array and the agent replies with LOG frames. This halves the per-tick messages of a recorded
run (docs/performance.md).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh

from lau_platform.errors import FrameError, LauError
from lau_platform.runtime.hosts import TICK_WINDOW, AgentHost, TickWindow
from lau_platform.signals import SensorFrame
from lau_platform.transport import codec
from lau_platform.transport.channels import Channels
from lau_platform.transport.guards import (
    Inbox,
    LogAccess,
    frame_tick,
    guarded,
    log_request,
    refuse,
)
from lau_platform.transport.keys import COORDINATOR_ID, Keys
from lau_platform.transport.node import POLL_S, Node, undeclare_all, worth_logging
from lau_platform.transport.requests import parse_setpoint_request
from lau_platform.transport.session import congestion_of, priority_of

log = logging.getLogger("lau_platform.transport")

#: No sensor frame for this long (s) after the first: the simulator counts as silent.
SIM_SILENT_S = 1.0
#: A force command beyond +-MAX_FORCE_N is far above what one unit can produce: refused as a
#: corrupt frame.
MAX_FORCE_N = 100.0
#: Frames at most waiting for their force command; beyond, the oldest ticks on the command in
#: force (a deadline miss) so that a lost coordinator cannot make the backlog grow.
MAX_BACKLOG = 1000
#: A sensor frame this many ticks older than the newest one that arrived is skipped: the
#: simulator has given up waiting for its command (with the one-tick actuation delay it still
#: waits for the previous tick's, hence two), so ticking on it only delays the frames that
#: count. A restarted agent, or one that fell behind, starts again at the newest frame.
STALE_BEHIND = 2
#: Sensor frames taken from the channel at once (what arrived while the agent was busy); the
#: newest of them decides which are stale (STALE_BEHIND).
MAX_BATCH = 64
#: Requests are handled after the sensor frames that arrived before them (module doc).
REQUESTS = ("setpoint", "log")


class AgentNode(Node):
    """Zenoh front end of one agent (see module doc)."""

    def __init__(self, session: zenoh.Session, keys: Keys, host: AgentHost, *, zc: Any,
                 ts_s: float, injector: Any = None) -> None:
        self._inbox = Inbox()            # before Node's liveliness callbacks can use it
        self._channels: Channels | None = None
        self._injector = injector        # (and before its telemetry can be asked for)
        self._reject_lock = threading.Lock()     # rejects come from Zenoh's threads too
        super().__init__(session, keys, "agent", host.unit, ts_s=ts_s, zc=zc)
        self.unit = host.unit
        self.host = host
        self.last_tick = -1
        self.gaps = 0
        self.setpoints_accepted = 0
        self.setpoints_refused = 0
        self.force_misses = 0
        self.coordinator = "present"        # present | late | lost
        self.simulator = "present"          # present | lost | silent
        self._window = TickWindow()
        self._arrived = -1               # newest sensor tick let into the inbox
        self.skipped = 0                 # frames skipped for a newer one (STALE_BEHIND)
        self._last_frame_t = 0.0
        self._stall_s = zc.lockstep_timeout_ms * 1e-3
        self._log_access = LogAccess()
        self._log_max_rows = int(zc.signal_log_max_mb * 2**20) // (8 * len(host.log.schema))
        self._est_every = int(zc.estimate_every_ticks)
        self._backlog: deque[SensorFrame] = deque()   # frames waiting for their command
        self._pending_deadline = 0.0
        self._force_timeout_s = zc.lockstep_timeout_ms * 1e-3
        qos = {"priority": priority_of(zc.priority), "express": zc.express,
               "congestion_control": congestion_of(zc.congestion_control)}
        unit = self.unit
        self._act_pub = session.declare_publisher(
            keys.actuator(unit), encoding=codec.ENCODING_FRAME, **qos)
        self._est_pub = session.declare_publisher(
            keys.estimate(unit), encoding=codec.ENCODING_FRAME, **qos)
        self._put_act = self._act_pub.put if injector is None else injector.wrap(
            "actuator", keys.actuator(unit), self._act_pub.put)
        self._setpoint_q = session.declare_queryable(
            keys.setpoint(unit), zenoh.handlers.Callback(self._enqueue("setpoint")))
        self._log_q = session.declare_queryable(
            keys.signal_log("agent", unit), zenoh.handlers.Callback(self._enqueue("log")))
        self._platform_ents: list[Any] = []
        self._report_pub: Any = None
        self._put_report: Any = None
        if host.coordinated:
            self._report_pub = session.declare_publisher(
                keys.report(unit), encoding=codec.ENCODING_FRAME, **qos)
            self._put_report = self._report_pub.put if injector is None else injector.wrap(
                "report", keys.report(unit), self._report_pub.put)
            self._platform_ents = [self._report_pub]
        # Declared before the liveliness token, over the same link: the simulator takes the
        # token as the sign that this agent receives the sensor stream (SimNode.wait_ready).
        streams = {"sensor": keys.sensor}
        if host.coordinated:
            streams["force"] = keys.force(unit)
        self._channels = Channels(session, streams, name=f"agent-{unit}",
                                  pending=lambda: self._inbox.qsize() > 0)
        self._handled = 0                # sensor frames handled (serve's max_ticks)
        self.state = "waiting"
        if not host.coordinated:
            self.announce()
        # on a platform: announced by serve() once the coordinator's report subscriber is
        # linked (Node.announce_when_matched)

    # --- callbacks: enqueue only, then wake the main loop ---------------------------------
    def _put(self, item: tuple[str, Any]) -> None:
        self._inbox.put(item)
        if self._channels is not None:
            self._channels.wake()

    def _admit_sensor(self, data: bytes) -> SensorFrame | None:
        """A sensor frame taken from the channel, decoded before any frame of its batch is
        handled, so that a frame this agent cannot use (none of its unit's, corrupt) never
        counts as the newest one let in: it would make the real frames before it look stale
        (STALE_BEHIND)."""
        tick = frame_tick(data)
        if not self._sensor_ticks_ok(tick):
            self.reject("sensor", f"sensor frame ({len(data)} B, tick {tick}): refused on "
                                  "arrival, not a tick this agent can use")
            return None
        try:
            frame = codec.decode_sensor(data, self.unit)
        except FrameError as exc:
            self.reject("sensor", exc)
            return None
        self._arrived = max(self._arrived, tick)
        return frame

    def _frames(self, deadline: float | None) -> bool:
        """Handle the frames that are there: the force commands, then the sensor frames
        (:data:`MAX_BATCH` at most). With a ``deadline`` it first waits for the stream the
        agent needs next: the force command a queued frame waits for, else the next sensor
        frame. False if nothing came."""
        channels = self._channels
        assert channels is not None
        first, stream = None, "sensor"
        if deadline is not None:
            stream = "force" if self._backlog else "sensor"
            first = channels.wait(stream, deadline)
        got = first is not None
        if self.host.coordinated:
            data = first if stream == "force" else channels.take("force")
            while data is not None:
                self._force_frame(data)
                data = channels.take("force")
                got = True
        batch = [first] if first is not None and stream == "sensor" else []
        while len(batch) < MAX_BATCH and (data := channels.take("sensor")) is not None:
            batch.append(data)
        if batch:
            frames = [f for f in map(self._admit_sensor, batch) if f is not None]
            for frame in frames:
                guarded(self.reject, "sensor", self.handle_sensor, frame)
            self._handled += len(batch)
        return got or bool(batch)

    def _force_frame(self, data: bytes) -> None:
        """A force frame taken from the channel: refused at once unless the host may take its
        tick (or it is one already past: a sign that the coordinator is there)."""
        tick = frame_tick(data)
        if self._force_usable(tick):
            guarded(self.reject, "force", self.handle_force, data)
        else:
            self.reject("force", f"force frame ({len(data)} B, tick {tick}): refused on "
                                 "arrival, not a tick this agent can use")

    def reject(self, kind: str, exc: FrameError | str) -> None:
        with self._reject_lock:
            super().reject(kind, exc)

    def _sensor_ticks_ok(self, tick: int) -> bool:
        """A sensor tick the window may admit: newer than the last one handled, not far ahead
        of the last one let in (frames may wait in the channel: an agent slower than the
        simulator's clock); a stalled stream: any."""
        w = self._window
        return (w.last < 0 or (w.last < tick <= self._arrived + w.span)
                or time.perf_counter() - self._last_frame_t > self._stall_s)

    def _force_usable(self, tick: int) -> bool:
        """A force tick the host may take (hosts.AgentHost.offer_force), or
        one already past: a sign that the coordinator is there (handle_force)."""
        h = self.host
        ratio = h.ratio or 1
        return h.last_tick < 0 or tick <= h.last_tick + TICK_WINDOW * ratio

    def _enqueue(self, kind: str) -> Any:
        put = self._put

        def cb(query: zenoh.Query) -> None:
            put((kind, query))
        return cb

    def _book_alive(self, key: str, kind: zenoh.SampleKind) -> None:
        # (service thread) the coordinator's and the simulator's tokens also reach the main
        # loop, which reacts to their loss (module doc)
        super()._book_alive(key, kind)
        peer = self.keys.parse_alive(key)
        if peer in (("coordinator", COORDINATOR_ID), ("sim", "sim")):
            self._put(("peer", (peer[0], kind == zenoh.SampleKind.PUT)))

    def extra_telemetry(self) -> dict[str, Any]:
        h = self.host
        hold = h.hold
        out: dict[str, Any] = {
            "unit": self.unit, "frame_gaps": self.gaps, "simulator": self.simulator,
            "frames": {"implausible": h.implausible, "inbox_dropped": self._inbox.dropped + (
                           self._channels.dropped if self._channels is not None else 0),
                       "skipped": self.skipped},
            "platform": None if h.ratio is None else {
                "coordinator_every_ticks": h.ratio, "coordinator": self.coordinator,
                "force_n": h.force_n, "force_tick": h.force_tick,
                "force_misses": self.force_misses,
                "local_hold": None if hold is None else {
                    "ticks": hold.ticks, "landing": hold.landing,
                    "target_mm": hold.target_nm * 1e-6}},
            "setpoints": {"accepted": self.setpoints_accepted,
                          "refused": self.setpoints_refused}}
        if self._injector is not None:
            out["faults_injected"] = dict(self._injector.counts)
        try:
            out["agent"] = h.agent.telemetry()
        except LauError as exc:
            out["agent"] = {"error": str(exc)}
        return out

    # --- frames -----------------------------------------------------------------------------
    def handle_sensor(self, frame: SensorFrame) -> None:
        """A decoded sensor frame of this unit (:meth:`_admit_sensor`)."""
        self.counters.received += 1
        if frame.tick < self._arrived - STALE_BEHIND and self._window.last < frame.tick:
            self._window.pass_over(frame.tick)
            self.skipped += 1
            return
        now = time.perf_counter()
        reason = self._window.admit(frame.tick, now - self._last_frame_t > self._stall_s)
        if reason:
            self.reject("sensor", f"sensor frame: {reason}")
            return
        if frame.tick != self.last_tick + 1 and self.last_tick >= 0:
            self.gaps += abs(frame.tick - self.last_tick - 1)
        self._last_frame_t = now
        self.last_tick = frame.tick
        self.tick = frame.tick
        self.state = "running"
        self.simulator = "present"
        self._backlog.append(frame)
        if len(self._backlog) > MAX_BACKLOG:
            self._force_deadline()
        self._drain()

    def handle_force(self, data: bytes) -> None:
        self.counters.received += 1
        try:
            tick, f = codec.decode_force(data, self.unit)
        except FrameError as exc:
            self.reject("force", exc)
            return
        if not -MAX_FORCE_N <= f <= MAX_FORCE_N:
            self.reject("force", f"force frame: expected |f| <= {MAX_FORCE_N:g} N, got {f!r}")
            return
        if self.coordinator == "late":
            self.coordinator = "present"     # it is heard again: wait for its commands
        reason = self.host.offer_force(tick, f)
        if reason:
            self.reject("force", f"force frame: {reason}")
            return
        self._drain()

    def _drain(self) -> None:
        """Run the queued frames whose force command is here (or, the coordinator absent,
        on the local hold), in tick order."""
        bl = self._backlog
        host = self.host
        while bl:
            k = bl[0].tick
            if not host.force_ready(k):
                if self.coordinator == "present":
                    break
                host.hold_locally(k)
            self._run(bl.popleft())
            self._pending_deadline = 0.0
        if bl and not self._pending_deadline:
            self._pending_deadline = time.perf_counter() + self._force_timeout_s

    def _force_deadline(self) -> None:
        """The pending frame's command did not come in time: the coordinator counts as late,
        the unit holds locally (module doc)."""
        if not self._backlog:
            return
        frame = self._backlog.popleft()
        self._pending_deadline = 0.0
        self.force_misses += 1
        self.counters.deadline_misses += 1
        if self.coordinator == "present":
            self.coordinator = "late"
        if worth_logging(self.force_misses):
            log.warning("agent/%s: tick %d: no force command in time; holding locally on "
                        "%.6g N (miss #%d)", self.unit, frame.tick, self.host.force_n,
                        self.force_misses)
        self.host.hold_locally(frame.tick)
        self._run(frame)
        self._drain()

    def _run(self, frame: SensorFrame) -> None:
        try:
            cmd, report = self.host.tick(frame)
        except FrameError as exc:        # an implausible first frame: nothing to predict from
            self.reject("sensor", exc)
            return
        if self.host.last_rejection:
            self.reject("sensor", f"sensor frame {frame.tick}: {self.host.last_rejection}; "
                                  "ticked on the prediction")
        self._put_act(codec.encode_actuator(self.unit, cmd))
        self.counters.published += 1
        if report is not None:
            r = report.unit
            self._put_report(codec.encode_report(self.unit, report.tick, r.x_mm, r.v_mm_s,
                                                 r.f_dist_n, r.fault, report.f_unit_n))
            self.counters.published += 1
        if frame.tick % self._est_every == 0:
            self._est_pub.put(codec.encode_estimate(self.unit, frame.tick,
                                                    self.host.agent.signal_values()))
            self.counters.published += 1

    def handle_peer(self, item: tuple[str, bool]) -> None:
        """The coordinator's or the simulator's liveliness token appeared or went (module
        doc)."""
        role, alive = item
        if role == "coordinator":
            if not alive:
                self.coordinator = "lost"
                log.warning("agent/%s: coordinator lost: holding locally", self.unit)
                self._drain()
            elif self.coordinator == "lost":
                # not waited for before its first command: a restarted coordinator announces
                # itself before it can run a tick, and units that stopped for it would stand
                # on their last actuator command at the simulator's deadline, unevenly
                self.coordinator = "late"
            return
        if not alive:
            self._simulator_lost("lost")
        elif self.simulator != "present":
            self.simulator = "present"

    def _simulator_lost(self, how: str) -> None:
        if self.simulator == "present":
            log.log(logging.WARNING if how == "lost" else logging.INFO,
                    "agent/%s: simulator %s after tick %d: not commanding", self.unit, how,
                    self.last_tick)
        self.simulator = how
        self.state = f"simulator {how}"
        self._backlog.clear()
        self._pending_deadline = 0.0

    # --- requests ---------------------------------------------------------------------------
    def handle_log(self, query: zenoh.Query) -> None:
        """``{"op": "start", "token": T}``: log from the next tick on; ``{"op": "fetch",
        "token": T}``: reply with the log as LOG frames (several replies of at most
        ``codec.LOG_CHUNK_BYTES``), then drop it (module doc: only the run's token)."""
        key = self.keys.signal_log("agent", self.unit)
        log_ = self.host.log
        try:
            req = log_request(query)
            op = req.get("op")
            if op not in ("start", "fetch"):
                raise FrameError(f"signal-log request: expected op 'start' or 'fetch', "
                                 f"got {op!r}")
            if op == "fetch" and not log_.active:
                raise FrameError("signal-log fetch: expected a started log, got none "
                                 "(send {\"op\": \"start\"} before the run)")
            self._log_access.admit(req, log_.active)
        except FrameError as exc:
            self.reject("log", exc)
            refuse(query, str(exc), unit=self.unit)
            return
        with query:
            if op == "start":
                log_.start(self.last_tick + 1, self._log_max_rows)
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
        if (self.host.coordinated and self._token is None
                and not self.announce_when_matched([self._report_pub], stop)):
            return
        handlers: dict[str, Callable[[Any], None]] = {
            "setpoint": self.handle_setpoint, "log": self.handle_log, "peer": self.handle_peer}
        inbox = self._inbox
        while not stop.is_set():
            if inbox.qsize():
                kind, item = inbox.get_nowait()
                if kind in REQUESTS:
                    self._frames(None)     # the frames that came before it (module doc)
                guarded(self.reject, kind, handlers[kind], item)
                # one queued item, then the frames that are there: a flood in the inbox must
                # not hold back the sensor stream (nor make it look stalled)
                self._frames(None)
            else:
                now = time.perf_counter()
                timeout = POLL_S
                if self._backlog:
                    timeout = min(POLL_S, max(0.0, self._pending_deadline - now))
                if not self._frames(now + timeout):
                    self._idle()
            if max_ticks is not None and self._handled >= max_ticks and not self._backlog:
                return

    def _idle(self) -> None:
        """Nothing arrived: a pending frame past its deadline, a silent simulator."""
        if self._backlog and time.perf_counter() >= self._pending_deadline:
            guarded(self.reject, "force", lambda _: self._force_deadline(), None)
        elif (self.simulator == "present" and self.last_tick >= 0
              and time.perf_counter() - self._last_frame_t > SIM_SILENT_S):
            self._simulator_lost("silent")

    def close(self) -> None:
        if self._channels is not None:
            self._channels.close()
        undeclare_all((self._setpoint_q, self._log_q, self._act_pub, self._est_pub,
                       *self._platform_ents))
        if self._injector is not None:
            self._injector.close()
        super().close()
