"""The coordinator process: pose control and allocation of the platform behind its Zenoh keys.

Every ``ratio`` agent ticks (``coordinator.rate_hz``; 10 at 1 kHz over 10 kHz agents) the
simulator (or a hardware bridge) publishes the POSE frame of tick c (triple-beam
interferometer) and every agent the REPORT frame of its tick c (x_hat, v_hat, F_d_hat, fault,
after its tick c). When the pose and all N reports of tick c are here, the coordinator runs
:meth:`agents.coordinator.Coordinator.tick` and publishes one FORCE frame of tick c per unit;
the agents apply it from their tick c + 1 on. This is the order of
``lau_platform/platform_runner.py``, so distributed and in-process runs agree bit for bit.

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

import contextlib
import math
import queue
import re
import sys
import threading
import time
from array import array
from collections.abc import Sequence
from typing import Any

import numpy as np
import zenoh

from agents.coordinator import Coordinator, UnitReport
from lau_platform.errors import FrameError, LauError, UsageError
from lau_platform.transport import codec
from lau_platform.transport.agent_node import parse_length_mm
from lau_platform.transport.keys import Keys
from lau_platform.transport.node import Node, direct_callback, log
from lau_platform.transport.session import congestion_of, priority_of

COORDINATOR_ID = "coord"
_ANGLE_RE = re.compile(
    r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(rad|mrad|urad|µrad|nrad)?\s*$")
_TO_RAD = {"rad": 1.0, None: 1.0, "mrad": 1e-3, "urad": 1e-6, "µrad": 1e-6, "nrad": 1e-9}
#: Keys of a move request: with units (``z``: number in mm or "2.5mm"; ``rx``/``ry``: number
#: in rad or "20urad"), or exact SI numbers (``z_m``, ``rx_rad``, ``ry_rad``, for programs).
MOVE_KEYS = ("z", "rx", "ry", "z_m", "rx_rad", "ry_rad")


def parse_angle_rad(value: Any, what: str) -> float:
    """Angle in rad from ``2e-5``, ``"20urad"``, ``"0.02 mrad"``; FrameError otherwise."""
    if isinstance(value, bool):
        raise FrameError(f"{what}: expected an angle like 20e-6 or '20urad', got {value!r}")
    if isinstance(value, int | float):
        out = float(value)
    elif isinstance(value, str) and (m := _ANGLE_RE.match(value)):
        out = float(m.group(1)) * _TO_RAD[m.group(2)]
    else:
        raise FrameError(f"{what}: expected an angle like 20e-6 or '20urad', got {value!r}")
    if not math.isfinite(out):
        raise FrameError(f"{what}: expected a finite angle, got {value!r}")
    return out


def parse_move_request(payload: bytes | None) -> dict[str, float]:
    """``{"z": m, "rx": rad, "ry": rad}`` (only the given DoFs) from a JSON move request
    ``{"z": "2.5mm", "rx": "20urad"}`` (numbers: z in mm, angles in rad)."""
    obj = codec.decode_json_object(payload, "move request")
    unknown = sorted(set(obj) - set(MOVE_KEYS))
    if unknown or not obj:
        raise FrameError(f"move request: expected one or more of {list(MOVE_KEYS)}, got keys "
                         f"{sorted(obj)}")
    out: dict[str, float] = {}
    for k, v in obj.items():
        dof = k.split("_")[0]
        if dof in out:
            raise FrameError(f"move request: {dof} given twice (as {dof!r} and with its unit)")
        if k in ("z_m", "rx_rad", "ry_rad"):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise FrameError(f"{k}: expected a finite number, got {v!r}")
            out[dof] = float(v)
        elif k == "z":
            z_mm = parse_length_mm(v)
            if not math.isfinite(z_mm):
                raise FrameError(f"z: expected a finite length, got {v!r}")
            out["z"] = z_mm * 1e-3
        else:
            out[k] = parse_angle_rad(v, k)
    return out


def row_floats(n_units: int) -> int:
    """Length of ``platform_runner.coordinator_row`` for ``n_units`` units."""
    return 16 + 3 * n_units


class CoordinatorNode(Node):
    """Zenoh front end of the coordinator (see module doc)."""

    def __init__(self, session: zenoh.Session, keys: Keys, coordinator: Coordinator,
                 units: Sequence[str], *, ratio: int, zc: Any, ts_s: float,
                 floating_start: bool = False) -> None:
        super().__init__(session, keys, "coordinator", COORDINATOR_ID, ts_s=ts_s)
        self.coord = coordinator
        self.units = tuple(units)
        if len(self.units) != coordinator.n:
            raise UsageError(f"coordinator: expected {coordinator.n} units, got "
                             f"{list(self.units)}")
        self.ratio = ratio
        # Floating start: before its first tick the coordinator takes over bumplessly from
        # the forces the units report they deliver at tick 0 (platform_runner.build_system).
        self._floating = floating_start
        self._f_start: dict[str, float] = {}
        self.timeout_s = zc.lockstep_timeout_ms * 1e-3
        self._inbox: queue.SimpleQueue[tuple[str, Any, Any]] = queue.SimpleQueue()
        self._poses: dict[int, tuple[float, float, float]] = {}
        self._reports: dict[str, dict[int, UnitReport]] = {u: {} for u in self.units}
        self._last_report: dict[str, UnitReport | None] = {u: None for u in self.units}
        self._waiting_since = 0.0
        self.last_coord_tick = -1
        self.coord_ticks = 0
        self.moves_accepted = 0
        self.moves_refused = 0
        self.qp_solve_us: list[float] = []
        self.tick_us: list[float] = []
        self._log: array | None = None
        self._log_first = 0
        self._pending_fetch: tuple[zenoh.Query, int, float] | None = None
        self._qp_log: array | None = None     # QP solve times (s) of the logged ticks
        self._nrow = row_floats(coordinator.n)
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
        qp = np.array(self.qp_solve_us[-1000:])
        tk = np.array(self.tick_us[-1000:])
        out: dict[str, Any] = {
            "units": list(self.units), "coordinator_every_ticks": self.ratio,
            "coordinator_ticks": self.coord_ticks, "last_coordinator_tick": self.last_coord_tick,
            "moves": {"accepted": self.moves_accepted, "refused": self.moves_refused},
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
                out["residual_norm"] = float(np.linalg.norm(c["unallocated"]))  # type: ignore[arg-type]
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
        self._reports[unit][tick] = UnitReport(x, v, f, fault)
        if tick == 0:
            self._f_start[unit] = f0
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
        reports = []
        for u in self.units:
            rep = self._reports[u].pop(k, None)
            if rep is None:
                rep = self._last_report[u]
                if rep is None:   # nothing ever heard: the unit sits where it started
                    rep = UnitReport(0.0, 0.0, 0.0, False)
                self.counters.deadline_misses += 1
                if self.counters.deadline_misses <= 10:
                    log.warning("coordinator: tick %d: no report from %s (%s); using the last",
                                k, u, "late" if late else "timeout")
            self._last_report[u] = rep
            # reports older than k are of no use any more
            for t in [t for t in self._reports[u] if t < k]:
                del self._reports[u][t]
            reports.append(rep)
        if self._floating and self.coord_ticks == 0:
            self.coord.bumpless_start([self._f_start.get(u, 0.0) for u in self.units])
        t0 = time.perf_counter()
        out = self.coord.tick(pose, reports)
        self.tick_us.append((time.perf_counter() - t0) * 1e6)
        self.qp_solve_us.append(out.allocation.solve_time_s * 1e6)
        if len(self.tick_us) > 20000:
            del self.tick_us[:10000], self.qp_solve_us[:10000]
        # State first, then the forces: whoever has received tick k's forces and then queries
        # telemetry must see tick k counted.
        self.last_coord_tick = k
        self.tick = k
        self.coord_ticks += 1
        self.state = "running"
        for u, f in zip(self.units, out.f_cmd, strict=True):
            self._force_pubs[u].put(codec.encode_force(u, k, float(f)))
        self.counters.published += len(self.units)
        if self._log is not None:
            from lau_platform.platform_runner import coordinator_row

            self._log.extend(coordinator_row(k, self.ts_s, pose, out, self.coord))
            if self._qp_log is not None:
                self._qp_log.append(out.allocation.solve_time_s)
            self._answer_fetch()
        self._waiting_since = time.perf_counter() if self._poses else 0.0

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
            target = self.coord.profile.target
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
            if op == "fetch" and self._log is None:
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
                    self._qp_log or ())}), encoding=codec.ENCODING_JSON)
            return
        if op == "start":
            self._log = array("d")
            self._qp_log = array("d")
            self._log_first = self.coord_ticks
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
        if len(self._log or ()) < want * self._nrow and time.perf_counter() <= deadline:
            return
        self._pending_fetch = None
        key = self.keys.signal_log("coordinator", COORDINATOR_ID)
        rows = self._log or array("d")
        self._log = None
        if sys.byteorder != "little":
            rows.byteswap()
        nr = self._nrow
        n = len(rows) // nr
        # rows of 16 + 3N floats; keep each reply within one low-latency batch (64 kB)
        step = max(1, 40000 // (8 * nr))
        with query:
            for a in range(0, max(n, 1), step):
                b = min(n, a + step)
                query.reply(key, codec.encode_log(COORDINATOR_ID, a,
                                                  rows[a * nr:b * nr].tobytes(), 8 * nr),
                            encoding=codec.ENCODING_FRAME)

    # --- main loop ----------------------------------------------------------------------------
    def serve(self, stop: threading.Event) -> None:
        if self._token is None and not self.announce_when_matched(
                list(self._force_pubs.values()), stop):
            return
        while not stop.is_set():
            try:
                kind, unit, item = self._inbox.get(
                    timeout=min(0.1, self.timeout_s) if self._poses else 0.1)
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
        for ent in (*self._subs, *self._force_pubs.values(), self._move_q, self._log_q):
            with contextlib.suppress(zenoh.ZError):
                ent.undeclare()
        super().close()


def send_move(session: zenoh.Session, keys: Keys, request: dict[str, Any] | bytes,
              timeout_s: float) -> dict[str, Any]:
    """Query the coordinator's move key; the JSON reply, UsageError with the coordinator's
    reason if refused, TransportError if no coordinator answered."""
    from lau_platform.errors import TransportError

    payload = request if isinstance(request, bytes) else codec.encode_json(request)
    for reply in session.get(keys.move, payload=payload, encoding=codec.ENCODING_JSON,
                             timeout=timeout_s, target=zenoh.QueryTarget.ALL):
        if reply.ok is not None:
            return codec.decode_json_object(reply.ok.payload.to_bytes(), "move reply")
        try:
            msg = codec.decode_json_object(reply.err.payload.to_bytes(), "move error").get(
                "error")
        except FrameError:
            msg = reply.err.payload.to_bytes().decode(errors="replace")
        raise UsageError(f"move refused: {msg}")
    raise TransportError(f"no coordinator answered on {keys.move} within {timeout_s:g} s")
