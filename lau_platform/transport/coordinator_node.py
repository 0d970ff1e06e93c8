"""The coordinator process: pose control and allocation of the platform behind its Zenoh keys.

Every ``ratio`` agent ticks (``coordinator.rate_hz``; 10 at 1 kHz over 10 kHz agents) the
simulator (or a hardware bridge) publishes the POSE frame of tick c (triple-beam
interferometer) and every agent the REPORT frame of its tick c (x_hat, v_hat, F_d_hat, fault,
after its tick c). When the pose and all N reports of tick c are here, the coordinator runs
:meth:`agents.coordinator.Coordinator.tick` and publishes one FORCE frame of tick c per unit;
the agents apply it from their tick c + 1 on. The coordinator runs inside
:class:`~lau_platform.runtime.hosts.CoordinatorHost`, as in one process, so distributed and
in-process runs agree bit for bit.

Pose setpoints arrive as JSON queries on ``lau/<platform>/move`` (``lau-platform move --z
2.5mm --rx 20urad``); they are checked by :meth:`Coordinator.set_target` (travel, tilt limit,
every unit inside its travel) and a refused request moves nothing and gets an error reply with
the reason. A request acknowledged before the pose frame of tick c left the simulator is in
force at coordinator tick c: poses and reports come straight from Zenoh's channels
(:mod:`lau_platform.transport.channels`), requests through the inbox, and a request is handled
after every frame that arrived before it, as in the agent.

Faults (docs/platform.md): a unit whose agent is lost - its liveliness token gone, or its
report missing at the deadline (``zenoh.lockstep_timeout_ms``) - is taken out of service at
that tick, its last command a known load (:meth:`agents.coordinator.Coordinator.set_unit_out`);
the remaining units hold what they can. It is not waited for again until its token is there
and a report from it arrives; from the next tick on it is awaited, and its first report of a
tick brings it back into service (no bump: the coordinator's rate limit counts from the frozen
force). Every frame is untrusted (:mod:`lau_platform.runtime.hosts`): poses and reports
outside the tick window are rejected, the newest report of a tick counts, the buffers of
pending poses and reports are bounded, a pose that no report of its tick ever joins is
dropped instead of run (a spoofed tick is never adopted; reports of its tick or older that
come later are refused), implausible poses and reports are replaced by the last plausible
ones.
"""

from __future__ import annotations

import functools
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import zenoh

from agents.coordinator import UnitReport
from lau_platform.errors import FrameError, LauError, UsageError
from lau_platform.runtime.hosts import CoordinatorHost, Report, TickWindow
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
from lau_platform.transport.node import (
    POLL_S,
    Node,
    log,
    undeclare_all,
)
from lau_platform.transport.requests import parse_move_request
from lau_platform.transport.session import congestion_of, priority_of

#: Coordinator ticks over which telemetry reports tick and QP solve-time percentiles.
TIMING_WINDOW = 1000
#: Poses, and reports per unit, kept for coordinator ticks not run yet; beyond, the farthest
#: tick is dropped, so a flood of future ticks cannot push out the ones needed next.
MAX_PENDING = 4
#: A pose this many coordinator ticks older than the newest one that arrived is skipped: a
#: coordinator that fell behind (restarted while the agents held on their own) goes on from
#: the present, where the agents are, instead of working through a backlog they are past.
STALE_POSES = 1
#: Frames taken from one stream at once (what arrived while the coordinator was busy).
MAX_BATCH = 64
#: Requests are handled after the frames that arrived before them (module doc).
REQUESTS = ("move", "log")


class CoordinatorNode(Node):
    """Zenoh front end of the coordinator (see module doc)."""

    def __init__(self, session: zenoh.Session, keys: Keys, host: CoordinatorHost,
                 units: Sequence[str], *, zc: Any, ts_s: float, injector: Any = None) -> None:
        self.units = tuple(units)        # before Node's liveliness callbacks can use them
        self._inbox = Inbox()
        self._reject_lock = threading.Lock()     # rejects come from Zenoh's threads too
        super().__init__(session, keys, "coordinator", COORDINATOR_ID, ts_s=ts_s, zc=zc)
        self.host = host
        self.coord = host.coord
        if len(self.units) != self.coord.n:
            raise UsageError(f"coordinator: expected {self.coord.n} units, got "
                             f"{list(self.units)}")
        self.ratio = host.ratio
        self.timeout_s = zc.lockstep_timeout_ms * 1e-3
        self._window = TickWindow(self.ratio)
        self._pose_arrived = -1          # newest pose tick let into the inbox
        self._last_pose_t = 0.0
        self._poses: dict[int, tuple[float, float, float]] = {}
        self._reports: dict[str, dict[int, Report]] = {u: {} for u in self.units}
        self._last_report: dict[str, Report | None] = {u: None for u in self.units}
        self._alive = {u: True for u in self.units}     # liveliness token seen (or assumed)
        self.lost: dict[str, str] = {}                  # unit -> why it is lost
        self._heard: set[str] = set()                   # lost units heard from again
        self.lost_at: dict[str, int] = {}               # unit -> coordinator tick taken out
        self._waiting_since = 0.0
        self.last_coord_tick = -1
        self._dropped_upto = -1          # newest pose tick dropped without running
        self.moves_accepted = 0
        self.moves_refused = 0
        self.poses_dropped = 0
        self.poses_skipped = 0
        self.qp_solve_us: deque[float] = deque(maxlen=TIMING_WINDOW)
        self.tick_us: deque[float] = deque(maxlen=TIMING_WINDOW)
        self._log_access = LogAccess()
        self._log_max_rows = int(zc.signal_log_max_mb * 2**20) // (8 * len(host.schema))
        self._pending_fetch: tuple[zenoh.Query, int, float] | None = None
        qos = {"priority": priority_of(zc.priority), "express": zc.express,
               "congestion_control": congestion_of(zc.congestion_control)}
        self._force_pubs = {u: session.declare_publisher(
            keys.force(u), encoding=codec.ENCODING_FRAME, **qos) for u in self.units}
        self._injector = injector
        self._put_force = {u: p.put if injector is None else injector.wrap(
            "force", keys.force(u), p.put) for u, p in self._force_pubs.items()}
        # the frames come straight from Zenoh's channels (transport.channels), one stream
        # per key: the poses, each unit's reports
        self._report_streams = {keys.report(u): u for u in self.units}
        self._channels = Channels(session, {keys.pose: keys.pose,
                                            **{k: k for k in self._report_streams}},
                                  name="coordinator", pending=lambda: self._inbox.qsize() > 0)
        self._move_q = session.declare_queryable(
            keys.move, zenoh.handlers.Callback(self._on_query("move")))
        self._log_q = session.declare_queryable(
            keys.signal_log("coordinator", COORDINATOR_ID),
            zenoh.handlers.Callback(self._on_query("log")))
        self.state = "waiting"
        # announced by serve() once every agent's force subscriber is linked

    # --- frames as they arrive (before any of their batch is handled) -----------------------
    def _admit_pose(self, data: bytes) -> bool:
        """Whether a pose frame goes on to :meth:`handle_pose`: newer than the last pose
        handled, not far ahead of the last one let in (poses may wait in the channel); a
        stalled stream: any. Refused (and counted) otherwise."""
        tick, w = frame_tick(data), self._window
        in_window = w.last < 0 or w.last < tick <= self._pose_arrived + w.span
        if in_window or time.perf_counter() - self._last_pose_t > self.timeout_s:
            if in_window:
                # a tick let in only because the stream stalled counts once the main loop's
                # window adopts it: a foreign far-future tick must not make every real pose
                # look stale
                self._pose_arrived = max(self._pose_arrived, tick)
            return True
        self.reject("pose", f"pose frame ({len(data)} B, tick {tick}): refused on arrival, "
                            "outside the tick window")
        return False

    def _admit_report(self, unit: str, data: bytes) -> bool:
        """Whether a report frame goes on to :meth:`handle_report`: a report of a tick already
        run, or ahead of the pose, is of no use (_report_tick_refused); a lost unit's is a
        sign of life: kept."""
        tick = frame_tick(data)
        ahead = max(self.last_coord_tick, self._pose_arrived)
        if unit in self.lost or (tick > self.last_coord_tick
                                 and (ahead < 0 or tick <= ahead + self._window.span)):
            return True
        self.reject("report", f"report frame of {unit} ({len(data)} B, tick {tick}): "
                              "refused on arrival, not a tick to come")
        return False

    def _frames(self, stream: str | None, deadline: float) -> bool:
        """Handle the frames that are there, in tick order (a pose before the reports of its
        tick, as they come); with a ``stream``, first wait for its next frame until
        ``deadline``. False if nothing came."""
        channels = self._channels
        first = channels.wait(stream, deadline) if stream is not None else None
        poses: list[bytes] = []
        reports: list[tuple[str, bytes]] = []
        pose_key = self.keys.pose
        if first is not None:
            if stream == pose_key:
                poses.append(first)
            else:
                reports.append((self._report_streams[stream or ""], first))
        while len(poses) < MAX_BATCH and (data := channels.take(pose_key)) is not None:
            poses.append(data)
        for key, unit in self._report_streams.items():
            n = 0
            while n < MAX_BATCH and (data := channels.take(key)) is not None:
                reports.append((unit, data))
                n += 1
        if not poses and not reports:
            return False
        todo: list[tuple[int, int, str, bytes]] = [
            (frame_tick(d), 0, "", d) for d in poses if self._admit_pose(d)]
        todo += [(frame_tick(d), 1, u, d) for u, d in reports if self._admit_report(u, d)]
        todo.sort(key=lambda t: (t[0], t[1]))
        reject = self.reject
        for _tick, is_report, unit, data in todo:
            if is_report:
                guarded(reject, "report", functools.partial(self.handle_report, unit), data)
            else:
                guarded(reject, "pose", self.handle_pose, data)
        return True

    def _put(self, item: tuple[str, Any, Any]) -> None:
        self._inbox.put(item)
        channels = getattr(self, "_channels", None)    # (liveliness may come before it)
        if channels is not None:
            channels.wake()

    def reject(self, kind: str, exc: FrameError | str) -> None:
        with self._reject_lock:
            super().reject(kind, exc)

    def _on_query(self, kind: str) -> Any:
        put = self._put

        def cb(query: zenoh.Query) -> None:
            put((kind, None, query))
        return cb

    def _book_alive(self, key: str, kind: zenoh.SampleKind) -> None:
        # (service thread) agents' and the simulator's tokens also reach the main loop
        super()._book_alive(key, kind)
        peer = self.keys.parse_alive(key)
        if peer is not None and (peer[0] == "sim" or (peer[0] == "agent"
                                                      and peer[1] in self.units)):
            self._put(("peer", peer, kind == zenoh.SampleKind.PUT))

    # --- telemetry ----------------------------------------------------------------------------
    def extra_telemetry(self) -> dict[str, Any]:
        qp = np.array(self.qp_solve_us)
        tk = np.array(self.tick_us)
        out: dict[str, Any] = {
            "units": list(self.units), "coordinator_every_ticks": self.ratio,
            "coordinator_ticks": self.host.ticks, "last_coordinator_tick": self.last_coord_tick,
            "moves": {"accepted": self.moves_accepted, "refused": self.moves_refused},
            "target": self.coord.target.tolist(),   # [z m, rx rad, ry rad] the profiles run to
            "units_lost": {u: {"why": why, "at_coordinator_tick": self.lost_at.get(u)}
                           for u, why in self.lost.items()},
            "frames": {"implausible": self.host.implausible, "poses_dropped": self.poses_dropped,
                       "poses_skipped": self.poses_skipped,
                       "inbox_dropped": self._inbox.dropped + self._channels.dropped},
            "qp_solve_us": {"p50": float(np.percentile(qp, 50)) if qp.size else None,
                            "p99": float(np.percentile(qp, 99)) if qp.size else None},
            "tick_us": {"p50": float(np.percentile(tk, 50)) if tk.size else None,
                        "p99": float(np.percentile(tk, 99)) if tk.size else None},
        }
        if self._injector is not None:
            out["faults_injected"] = dict(self._injector.counts)
        try:
            c = self.coord.telemetry()
            # wrench, allocation, residual (unallocated), saturation, in service, held DoFs
            out["coordinator"] = c
            if "unallocated" in c:
                out["residual_norm"] = float(np.linalg.norm(c["unallocated"]))
        except LauError as exc:
            out["coordinator"] = {"error": str(exc)}
        return out

    # --- frames -------------------------------------------------------------------------------
    def handle_pose(self, data: bytes) -> None:
        self.counters.received += 1
        try:
            tick, pose = codec.decode_pose(data)
        except FrameError as exc:
            self.reject("pose", exc)
            return
        if tick < self._pose_arrived - STALE_POSES * self.ratio and self._window.last < tick:
            self._window.pass_over(tick)       # a newer pose is here: this one is stale
            self.poses_skipped += 1
            return
        now = time.perf_counter()
        was = self._window.last
        reason = self._window.admit(tick, now - self._last_pose_t > self.timeout_s)
        if reason:
            self.reject("pose", f"pose frame: {reason}")
            return
        if not (was < 0 or was < tick <= was + self._window.span):
            self._pose_arrived = tick          # the window re-synced to this stream
        self._last_pose_t = now
        # A newer pose while an older one still waits: the older tick runs now (a miss).
        for old in sorted(t for t in self._poses if t < tick):
            self._run_late(old)
        self._poses[tick] = pose
        _bound(self._poses)
        if not self._waiting_since:
            self._waiting_since = now
        self._try_run()

    def handle_report(self, unit: str, data: bytes) -> None:
        self.counters.received += 1
        try:
            tick, (x, v, f, fault, f_unit) = codec.decode_report(data, unit)
        except FrameError as exc:
            self.reject("report", exc)
            return
        if unit in self.lost and self._alive[unit]:
            self._heard.add(unit)            # a sign of life: wait for it from the next tick
        reason = self._report_tick_refused(unit, tick)
        if reason:
            self.reject("report", f"report frame of {unit}: {reason}")
            return
        pending = self._reports[unit]
        pending[tick] = Report(tick, UnitReport(x, v, f, fault), f_unit)
        _bound(pending)
        self._try_run()

    def _report_tick_refused(self, unit: str, tick: int) -> str:
        """Why a report of ``tick`` is refused (module doc): not a new coordinator tick, or
        more than the tick window ahead of the newest pose (agents that hold locally run
        ahead of a coordinator that is catching up, by less than that)."""
        last = max(self.last_coord_tick, self._dropped_upto)
        ahead = max(last, self._pose_arrived)
        if tick % self.ratio or tick <= last:
            return (f"expected a new coordinator tick (multiple of {self.ratio}, > {last}), "
                    f"got {tick}")
        if ahead >= 0 and tick > ahead + self._window.span:
            return (f"expected a coordinator tick <= {ahead + self._window.span}, got {tick} "
                    "(ahead of the pose)")
        return ""

    def _awaited(self) -> list[str]:
        """Units whose report a tick waits for: not lost, or lost but alive and heard from
        again (module doc)."""
        return [u for u in self.units if u not in self.lost or u in self._heard]

    def _try_run(self) -> None:
        while self._poses:
            k = min(self._poses)
            if not all(k in self._reports[u] for u in self._awaited()):
                return
            self._run(k)

    def check_deadline(self) -> None:
        """Called by the main loop: a pose that waited longer than the timeout runs now."""
        if self._poses and time.perf_counter() - self._waiting_since > self.timeout_s:
            self._run_late(min(self._poses))

    def _run_late(self, k: int) -> None:
        """Pose ``k``'s deadline passed: units whose report is missing are lost; a pose that
        no report of its tick joined is dropped (module doc), and so is one that not every
        unit's report joined before the first tick: a (re)started coordinator takes over only
        once it knows what every unit delivers."""
        have = [k in self._reports[u] for u in self.units]
        if not any(have) or (self.host.ticks == 0 and not all(have)):
            del self._poses[k]
            self.poses_dropped += 1
            # no tick up to k runs any more: reports of those ticks, pending or still on
            # their way, would only fill the bounded buffer, whose newest entries - the
            # ones needed next - are then dropped (a coordinator stalled for good)
            self._dropped_upto = max(self._dropped_upto, k)
            for pending in self._reports.values():
                for t in [t for t in pending if t <= k]:
                    del pending[t]
            self.counters.deadline_misses += 1
            self._waiting_since = time.perf_counter() if self._poses else 0.0
            return
        for u in self._awaited():
            if k not in self._reports[u]:
                self._lose(u, "no report at the deadline")
        self._run(k)

    def _lose(self, unit: str, why: str) -> None:
        self._heard.discard(unit)
        if unit in self.lost:
            return
        self.lost[unit] = why
        self.lost_at[unit] = self.last_coord_tick + self.ratio
        self.counters.deadline_misses += 1
        self.host.set_unit_lost(self.units.index(unit), True)
        log.warning("coordinator: unit %s out of service from tick %d: agent lost (%s)", unit,
                    self.lost_at[unit], why)

    def _run(self, k: int) -> None:
        pose = self._poses.pop(k)
        reports = [self._report_of(u, k, pose) for u in self.units]
        t0 = time.perf_counter()
        try:
            forces = self.host.tick(k, pose, reports)
        except FrameError as exc:          # an implausible first pose: nothing to hold
            self.reject("pose", exc)
            return
        finally:
            self._waiting_since = time.perf_counter() if self._poses else 0.0
        if self.host.last_rejection:
            self.reject("plausibility", self.host.last_rejection)
        self.tick_us.append((time.perf_counter() - t0) * 1e6)
        self.qp_solve_us.append(self.host.last_solve_time_s * 1e6)
        # State first, then the forces: whoever has received tick k's forces and then queries
        # telemetry must see tick k counted.
        self.last_coord_tick = k
        self.tick = k
        self.state = "running"
        for u, f in zip(self.units, forces, strict=True):
            self._put_force[u](codec.encode_force(u, k, float(f)))
        self.counters.published += len(self.units)
        self._answer_fetch()

    def _report_of(self, unit: str, k: int, pose: Sequence[float]) -> Report:
        """Unit ``unit``'s report of tick ``k``; a lost unit's stand-in, or - a lost unit
        whose token is back and whose report came - the report, and the unit is back."""
        pending = self._reports[unit]
        rep = pending.pop(k, None)
        for t in [t for t in pending if t < k]:      # older reports are of no use any more
            del pending[t]
        i = self.units.index(unit)
        if unit in self.lost:
            if rep is None or not self._alive[unit]:
                return self.host.lost_report(i, k, pose)
            log.warning("coordinator: unit %s back in service at tick %d", unit, k)
            del self.lost[unit]
            self._heard.discard(unit)
            self.host.set_unit_lost(i, False)
        if rep is None:     # not awaited in time although not lost: the last one
            rep = self._last_report[unit] or self.host.lost_report(i, k, pose)
            self.counters.deadline_misses += 1
        self._last_report[unit] = rep
        return rep

    def handle_peer(self, peer: tuple[str, str], alive: bool) -> None:
        """An agent's or the simulator's liveliness token appeared or went (module doc)."""
        role, ident = peer
        if role == "sim":
            if not alive:
                log.warning("coordinator: simulator lost: dropping %d pending poses",
                            len(self._poses))
                self.state = "simulator lost"
                self._poses.clear()
                self._waiting_since = 0.0
            return
        self._alive[ident] = alive
        if not alive:
            self._lose(ident, "liveliness token gone")
            self._try_run()

    # --- requests -----------------------------------------------------------------------------
    def handle_move(self, query: zenoh.Query) -> None:
        with query:
            try:
                req = parse_move_request(query.payload.to_bytes() if query.payload else None)
            except FrameError as exc:
                self.reject("move", exc)
                self.moves_refused += 1
                query.reply_err(codec.encode_json({"ok": False, "error": str(exc)}),
                                encoding=codec.ENCODING_JSON)
                return
            try:
                self.coord.set_target(z_m=req.get("z"), rx_rad=req.get("rx"),
                                      ry_rad=req.get("ry"))
            except LauError as exc:   # travel, tilt limit, unit heights: nothing moves
                self.moves_refused += 1
                log.warning("coordinator: refused move %s: %s", req, exc)
                query.reply_err(codec.encode_json({"ok": False, "error": str(exc)}),
                                encoding=codec.ENCODING_JSON)
                return
            self.moves_accepted += 1
            target = self.coord.target
            query.reply(self.keys.move, codec.encode_json({
                "ok": True, "z_mm": float(target[0]) * 1e3, "rx_urad": float(target[1]) * 1e6,
                "ry_urad": float(target[2]) * 1e6,
                "from_coordinator_tick": self.last_coord_tick + self.ratio}),
                encoding=codec.ENCODING_JSON)

    def handle_log(self, query: zenoh.Query) -> None:
        """Signal log of the coordinator rows (the agents' protocol and token rule; ``{"op":
        "fetch", "rows": n}`` waits until n rows are logged, at most the lockstep timeout)."""
        key = self.keys.signal_log("coordinator", COORDINATOR_ID)
        try:
            req = log_request(query)
            op = req.get("op")
            if op not in ("start", "fetch", "qp_times"):
                raise FrameError(f"signal-log request: expected op 'start', 'fetch' or "
                                 f"'qp_times', got {op!r}")
            if op == "fetch" and not self.host.log.active:
                raise FrameError("signal-log fetch: expected a started log, got none")
            self._log_access.admit(req, self.host.log.active)
        except FrameError as exc:
            self.reject("log", exc)
            refuse(query, str(exc))
            return
        if op == "qp_times":
            # wall-clock solve times of the logged run: for metrics, never for the record
            with query:
                query.reply(key, codec.encode_json({"ok": True, "qp_solve_s": list(
                    self.host.qp_solve_s)}), encoding=codec.ENCODING_JSON)
            return
        if op == "start":
            self.host.start_log(self._log_max_rows)
            with query:
                query.reply(key, codec.encode_json({"ok": True}), encoding=codec.ENCODING_JSON)
            return
        want = req.get("rows")
        want = want if isinstance(want, int) and not isinstance(want, bool) else 0
        if self._pending_fetch is not None:
            refuse(self._pending_fetch[0], "signal-log fetch: superseded by a later fetch")
        # The last reports may still be on their way: the reply waits for the rows (not
        # finalised until then; the querier's own timeout bounds it).
        self._pending_fetch = (query, want, time.perf_counter() + self.timeout_s)
        self._answer_fetch()

    def _answer_fetch(self) -> None:
        pf = self._pending_fetch
        if pf is None:
            return
        query, want, deadline = pf
        if len(self.host.log) < want and time.perf_counter() <= deadline:
            return
        self._pending_fetch = None
        key = self.keys.signal_log("coordinator", COORDINATOR_ID)
        log_ = self.host.log
        width = len(log_.schema)
        held = log_.hold_to(want)
        if held:
            # the last coordinator ticks never ran (their poses lost): the units held the
            # last commands, and so do the rows
            log.warning("coordinator: signal log: last %d of %d rows held (ticks not run)",
                        held, want)
        with query:
            # rows are numbered from the start of the log
            for part in codec.log_frames(COORDINATOR_ID, 0, log_.take(), width):
                query.reply(key, part, encoding=codec.ENCODING_FRAME)

    # --- main loop ----------------------------------------------------------------------------
    def serve(self, stop: threading.Event) -> None:
        if self._token is None and not self.announce_when_matched(
                list(self._force_pubs.values()), stop):
            return
        handlers: dict[str, Callable[[Any, Any], None]] = {
            "move": lambda _u, item: self.handle_move(item),
            "log": lambda _u, item: self.handle_log(item), "peer": self.handle_peer}
        reject = self.reject
        inbox = self._inbox
        while not stop.is_set():
            now = time.perf_counter()
            if inbox.qsize():
                kind, unit, item = inbox.get_nowait()
                if kind in REQUESTS:
                    self._frames(None, now)     # the frames that came before it (module doc)
                guarded(reject, kind, functools.partial(handlers[kind], unit), item)
                self._frames(None, now)         # a flood of requests holds back no frame
            else:
                stream, deadline = self._awaited_stream(now)
                if not self._frames(stream, deadline):
                    guarded(reject, "deadline", lambda _: self._on_idle(), None)
                    continue
            if self._poses or self._pending_fetch is not None:
                guarded(reject, "deadline", lambda _: self._on_idle(), None)

    def _awaited_stream(self, now: float) -> tuple[str, float]:
        """The stream whose frame the next tick needs (the pose, else the first missing
        report of the oldest pose) and how long to wait for it (the pose's deadline, a pending
        fetch's, at most POLL_S)."""
        deadline = now + POLL_S
        if self._pending_fetch is not None:
            deadline = min(deadline, self._pending_fetch[2])
        if not self._poses:
            return self.keys.pose, deadline
        k = min(self._poses)
        deadline = min(deadline, self._waiting_since + self.timeout_s)
        for u in self._awaited():
            if k not in self._reports[u]:
                return self.keys.report(u), deadline
        return self.keys.pose, deadline

    def _on_idle(self) -> None:
        self.check_deadline()
        self._answer_fetch()

    def close(self) -> None:
        self._channels.close()
        undeclare_all((*self._force_pubs.values(), self._move_q, self._log_q))
        if self._pending_fetch is not None:
            refuse(self._pending_fetch[0], "coordinator stopping")
        if self._injector is not None:
            self._injector.close()
        super().close()


def _bound(pending: dict[int, Any]) -> None:
    """Keep at most MAX_PENDING entries, dropping the farthest ticks (module doc)."""
    while len(pending) > MAX_PENDING:
        del pending[max(pending)]
