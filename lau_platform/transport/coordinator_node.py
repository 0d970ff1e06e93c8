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
force at coordinator tick c (one queue for frames and requests, as in the agent).

A report or pose that does not come within ``zenoh.lockstep_timeout_ms`` is a deadline miss:
the coordinator ticks with the last report of that unit (its agents, meanwhile, keep their last
force command), and a lost unit is visible in telemetry.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import zenoh

from agents.coordinator import UnitReport
from lau_platform.errors import FrameError, LauError, UsageError
from lau_platform.runtime.hosts import CoordinatorHost, Report
from lau_platform.transport import codec
from lau_platform.transport.keys import COORDINATOR_ID, Keys
from lau_platform.transport.node import (
    POLL_S,
    Node,
    direct_callback,
    log,
    undeclare_all,
    worth_logging,
)
from lau_platform.transport.requests import parse_move_request
from lau_platform.transport.session import congestion_of, priority_of

#: Coordinator ticks over which telemetry reports tick and QP solve-time percentiles.
TIMING_WINDOW = 1000


class CoordinatorNode(Node):
    """Zenoh front end of the coordinator (see module doc)."""

    def __init__(self, session: zenoh.Session, keys: Keys, host: CoordinatorHost,
                 units: Sequence[str], *, zc: Any, ts_s: float) -> None:
        super().__init__(session, keys, "coordinator", COORDINATOR_ID, ts_s=ts_s, zc=zc)
        self.host = host
        self.coord = host.coord
        self.units = tuple(units)
        if len(self.units) != self.coord.n:
            raise UsageError(f"coordinator: expected {self.coord.n} units, got "
                             f"{list(self.units)}")
        self.ratio = host.ratio
        self.timeout_s = zc.lockstep_timeout_ms * 1e-3
        self._inbox: queue.SimpleQueue[tuple[str, Any, Any]] = queue.SimpleQueue()
        self._poses: dict[int, tuple[float, float, float]] = {}
        self._reports: dict[str, dict[int, Report]] = {u: {} for u in self.units}
        self._last_report: dict[str, Report | None] = {u: None for u in self.units}
        self._waiting_since = 0.0
        self.last_coord_tick = -1
        self.moves_accepted = 0
        self.moves_refused = 0
        self.qp_solve_us: deque[float] = deque(maxlen=TIMING_WINDOW)
        self.tick_us: deque[float] = deque(maxlen=TIMING_WINDOW)
        self._pending_fetch: tuple[zenoh.Query, int, float] | None = None
        qos = {"priority": priority_of(zc.priority), "express": zc.express,
               "congestion_control": congestion_of(zc.congestion_control)}
        self._force_pubs = {u: session.declare_publisher(
            keys.force(u), encoding=codec.ENCODING_FRAME, **qos) for u in self.units}
        self._subs = [session.declare_subscriber(keys.pose, direct_callback(self._on_pose))]
        for u in self.units:
            self._subs.append(session.declare_subscriber(
                keys.report(u), direct_callback(self._on_report(u))))
        self._move_q = session.declare_queryable(
            keys.move, zenoh.handlers.Callback(self._on_query("move")))
        self._log_q = session.declare_queryable(
            keys.signal_log("coordinator", COORDINATOR_ID),
            zenoh.handlers.Callback(self._on_query("log")))
        self.state = "waiting"
        # announced by serve() once every agent's force subscriber is linked

    # --- callbacks: enqueue only ------------------------------------------------------------
    def _on_pose(self, sample: zenoh.Sample) -> None:
        self._inbox.put(("pose", None, sample.payload.to_bytes()))

    def _on_report(self, unit: str) -> Any:
        put = self._inbox.put

        def cb(sample: zenoh.Sample) -> None:
            put(("report", unit, sample.payload.to_bytes()))
        return cb

    def _on_query(self, kind: str) -> Any:
        put = self._inbox.put

        def cb(query: zenoh.Query) -> None:
            put((kind, None, query))
        return cb

    # --- telemetry ----------------------------------------------------------------------------
    def extra_telemetry(self) -> dict[str, Any]:
        qp = np.array(self.qp_solve_us)
        tk = np.array(self.tick_us)
        out: dict[str, Any] = {
            "units": list(self.units), "coordinator_every_ticks": self.ratio,
            "coordinator_ticks": self.host.ticks, "last_coordinator_tick": self.last_coord_tick,
            "moves": {"accepted": self.moves_accepted, "refused": self.moves_refused},
            "target": self.coord.target.tolist(),   # [z m, rx rad, ry rad] the profiles run to
            "qp_solve_us": {"p50": float(np.percentile(qp, 50)) if qp.size else None,
                            "p99": float(np.percentile(qp, 99)) if qp.size else None},
            "tick_us": {"p50": float(np.percentile(tk, 50)) if tk.size else None,
                        "p99": float(np.percentile(tk, 99)) if tk.size else None},
        }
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
        if tick % self.ratio or tick <= self.last_coord_tick or tick in self._poses:
            self.reject("pose", f"pose frame: expected a new coordinator tick (multiple of "
                                f"{self.ratio}, > {self.last_coord_tick}), got {tick}")
            return
        # A newer pose while an older one still waits: the older tick runs now (a miss).
        for old in sorted(t for t in self._poses if t < tick):
            self._run(old, late=True)
        self._poses[tick] = pose
        if not self._waiting_since:
            self._waiting_since = time.perf_counter()
        self._try_run()

    def handle_report(self, unit: str, data: bytes) -> None:
        self.counters.received += 1
        try:
            tick, (x, v, f, fault, f0) = codec.decode_report(data, unit)
        except FrameError as exc:
            self.reject("report", exc)
            return
        if tick % self.ratio or tick <= self.last_coord_tick:
            self.reject("report", f"report frame of {unit}: expected a new coordinator tick "
                                  f"(multiple of {self.ratio}, > {self.last_coord_tick}), "
                                  f"got {tick}")
            return
        self._reports[unit][tick] = Report(tick, UnitReport(x, v, f, fault), f0)
        self._try_run()

    def _try_run(self) -> None:
        while self._poses:
            k = min(self._poses)
            if not all(k in self._reports[u] for u in self.units):
                return
            self._run(k)

    def check_deadline(self) -> None:
        """Called by the main loop: a pose that waited longer than the timeout runs now."""
        if self._poses and time.perf_counter() - self._waiting_since > self.timeout_s:
            self._run(min(self._poses), late=True)

    def _run(self, k: int, late: bool = False) -> None:
        pose = self._poses.pop(k)
        reports = [self._report_of(u, k, late) for u in self.units]
        t0 = time.perf_counter()
        forces = self.host.tick(k, pose, reports)
        self.tick_us.append((time.perf_counter() - t0) * 1e6)
        self.qp_solve_us.append(self.host.last_solve_time_s * 1e6)
        # State first, then the forces: whoever has received tick k's forces and then queries
        # telemetry must see tick k counted.
        self.last_coord_tick = k
        self.tick = k
        self.state = "running"
        for u, f in zip(self.units, forces, strict=True):
            self._force_pubs[u].put(codec.encode_force(u, k, float(f)))
        self.counters.published += len(self.units)
        self._answer_fetch()
        self._waiting_since = time.perf_counter() if self._poses else 0.0

    def _report_of(self, unit: str, k: int, late: bool) -> Report:
        """Unit ``unit``'s report of tick ``k``, or its last one (a deadline miss)."""
        rep = self._reports[unit].pop(k, None)
        if rep is None:
            rep = self._last_report[unit]
            if rep is None:   # nothing ever heard: the unit sits where it started
                rep = Report(k, UnitReport(0.0, 0.0, 0.0, False))
            self.counters.deadline_misses += 1
            if worth_logging(self.counters.deadline_misses):
                log.warning("coordinator: tick %d: no report from %s (%s); using the last",
                            k, unit, "late" if late else "timeout")
        self._last_report[unit] = rep
        # reports older than k are of no use any more
        for t in [t for t in self._reports[unit] if t < k]:
            del self._reports[unit][t]
        return rep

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
        """Signal log of the coordinator rows (the agents' protocol; ``{"op": "fetch", "rows":
        n}`` waits until n rows are logged, at most the lockstep timeout)."""
        key = self.keys.signal_log("coordinator", COORDINATOR_ID)
        try:
            req = codec.decode_json_object(query.payload.to_bytes() if query.payload
                                           else None, "signal-log request")
            op = req.get("op")
            if op not in ("start", "fetch", "qp_times"):
                raise FrameError(f"signal-log request: expected op 'start', 'fetch' or "
                                 f"'qp_times', got {op!r}")
            if op == "fetch" and not self.host.log.active:
                raise FrameError("signal-log fetch: expected a started log, got none")
        except FrameError as exc:
            self.reject("log", exc)
            with query:
                query.reply_err(codec.encode_json({"ok": False, "error": str(exc)}),
                                encoding=codec.ENCODING_JSON)
            return
        if op == "qp_times":
            # wall-clock solve times of the logged run: for metrics, never for the record
            with query:
                query.reply(key, codec.encode_json({"ok": True, "qp_solve_s": list(
                    self.host.qp_solve_s)}), encoding=codec.ENCODING_JSON)
            return
        if op == "start":
            self.host.start_log()
            with query:
                query.reply(key, codec.encode_json({"ok": True}), encoding=codec.ENCODING_JSON)
            return
        want = req.get("rows")
        want = want if isinstance(want, int) and not isinstance(want, bool) else 0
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
        with query:
            # rows are numbered from the start of the log
            for part in codec.log_frames(COORDINATOR_ID, 0, log_.take(), width):
                query.reply(key, part, encoding=codec.ENCODING_FRAME)

    # --- main loop ----------------------------------------------------------------------------
    def serve(self, stop: threading.Event) -> None:
        if self._token is None and not self.announce_when_matched(
                list(self._force_pubs.values()), stop):
            return
        while not stop.is_set():
            try:
                kind, unit, item = self._inbox.get(
                    timeout=min(POLL_S, self.timeout_s) if self._poses else POLL_S)
            except queue.Empty:
                self.check_deadline()
                self._answer_fetch()
                continue
            if kind == "pose":
                self.handle_pose(item)
            elif kind == "report":
                self.handle_report(unit, item)
            elif kind == "move":
                self.handle_move(item)
            else:
                self.handle_log(item)
            if self._poses:
                self.check_deadline()
            if self._pending_fetch is not None:
                self._answer_fetch()

    def close(self) -> None:
        undeclare_all((*self._subs, *self._force_pubs.values(), self._move_q, self._log_q))
        super().close()
