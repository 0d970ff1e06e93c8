"""The simulator side of the lockstep protocol: the clock of a distributed run.

Per tick k the simulator publishes SENSOR frame k (one message, every unit's readings), then
(lockstep) waits for each unit's ACTUATOR frame k until ``zenoh.lockstep_timeout_ms``; a unit
that misses it gets its last command again (or the hold command before the first one) and a
deadline miss is counted. An agent whose liveliness token is gone is not waited for at all,
nor is one that missed its deadline while another unit's command of that tick came, until a
frame from it arrives again, for any tick (a hung agent costs one deadline, not one per tick;
a restarted one answering past ticks is waited for from the next tick on). A tick that no
unit answered (a lost SENSOR message) marks nobody late: the next tick waits for every live
agent again, so the simulator never runs ahead of all of them.
Frames that do not decode, are for another unit, or carry another tick are rejected and
counted: they never reach the plant. The ACTUATOR frames come straight from Zenoh's channels,
one per unit (:mod:`lau_platform.transport.channels`: one wake-up per frame, bounded, every
wait with its deadline); the simulator waits on the units one after the other, which waits for
all of them (the others' frames queue meanwhile), and a lost agent's liveliness wakes the wait.

A recording run names a fresh token in its signal-log requests (``{"op": "start", "token":
T}``; docs/protocol.md): while it records, nobody without T can restart or fetch the logs.
"""

from __future__ import annotations

import secrets
import threading
import time
from typing import Any

import numpy as np
import zenoh

from lau_platform.errors import FrameError, TransportError, UsageError
from lau_platform.signals import ActuatorCommand, SensorFrame
from lau_platform.transport import codec
from lau_platform.transport.channels import Channels
from lau_platform.transport.guards import frame_tick
from lau_platform.transport.keys import COORDINATOR_ID, Keys
from lau_platform.transport.node import (
    MATCH_POLL_S,
    Node,
    log,
    matched,
    undeclare_all,
    worth_logging,
)
from lau_platform.transport.requests import refusal
from lau_platform.transport.session import congestion_of, priority_of

#: Actuator frames are let into the inbox for the tick waited for and the next ones (an agent
#: may answer frame k before the simulator starts waiting for it).
EARLIEST_TICKS = 2


class SimNode(Node):
    """Zenoh front end of the simulator (see module doc)."""

    def __init__(self, session: zenoh.Session, keys: Keys, units: list[str] | tuple[str, ...],
                 *, zc: Any, ts_s: float, coordinated: bool = False,
                 early_commands: bool = False, injector: Any = None) -> None:
        self._channels: Channels | None = None   # before Node's liveliness callbacks wake it
        super().__init__(session, keys, "sim", "sim", ts_s=ts_s, zc=zc)
        self.units = tuple(units)
        self.zc = zc
        self.timeout_s = zc.lockstep_timeout_ms * 1e-3
        self._reject_lock = threading.Lock()     # rejects come from Zenoh's threads too
        self._injector = injector
        self._late: set[str] = set()     # missed a deadline, not heard from since
        self.log_token = secrets.token_urlsafe(24)   # this run's signal-log token
        qos = {"priority": priority_of(zc.priority), "express": zc.express,
               "congestion_control": congestion_of(zc.congestion_control)}
        self._match = threading.Condition()
        self._sensor_pub = session.declare_publisher(keys.sensor, encoding=codec.ENCODING_FRAME,
                                                     **qos)
        self._put_sensor = self._sensor_pub.put if injector is None else injector.wrap(
            "sensor", keys.sensor, self._sensor_pub.put)
        self._matching = [self._sensor_pub.declare_matching_listener(
            zenoh.handlers.Callback(self._on_matching))]
        self._channels = Channels(session, {u: keys.actuator(u) for u in self.units},
                                  name="sim-sim")
        self.last_cmd: dict[str, ActuatorCommand | None] = {u: None for u in self.units}
        self._cmd_at: dict[str, ActuatorCommand] = {}
        # With several units and the one-tick delay, a fast agent's command k+1 can arrive
        # while the simulator still waits for another unit's command k: kept for tick k+1.
        # Without the delay no agent can have sent it (frame k+1 is not out yet): refused.
        self._early_ok = early_commands
        self._cmd_next: dict[str, ActuatorCommand] = {}
        self._waiting_tick = -1
        self._last_in = self.units[0]    # the unit whose frame came last (_wait)
        self.deadline_misses_by_unit = {u: 0 for u in self.units}
        self.realtime = False
        self.overruns = 0
        self._setpoint_queriers = {
            u: session.declare_querier(keys.setpoint(u), target=zenoh.QueryTarget.ALL)
            for u in self.units}
        # Platform: the coordinator reads the POSE stream and answers move requests.
        self.coordinated = coordinated
        self._pose_pub: Any = None
        self._put_pose: Any = None
        self._move_querier: Any = None
        if coordinated:
            self._pose_pub = session.declare_publisher(keys.pose, encoding=codec.ENCODING_FRAME,
                                                       **qos)
            self._put_pose = self._pose_pub.put if injector is None else injector.wrap(
                "pose", keys.pose, self._pose_pub.put)
            self._matching.append(self._pose_pub.declare_matching_listener(
                zenoh.handlers.Callback(self._on_matching)))
            self._move_querier = session.declare_querier(keys.move,
                                                         target=zenoh.QueryTarget.ALL)
        self.state = "waiting"
        self.announce()

    # --- frames ------------------------------------------------------------------------------
    def _receive(self, unit: str, data: bytes, k: int) -> None:
        """An ACTUATOR frame of ``unit`` while tick ``k`` is waited for: booked if it is of
        that tick (or, :data:`EARLIEST_TICKS`, of the next ones), else refused."""
        tick = frame_tick(data)
        if 0 <= tick - k <= EARLIEST_TICKS:
            self._book(codec.KIND_ACTUATOR, unit, data, k)
            return
        if tick < k:
            # a late agent answering past ticks is catching up (a restarted one skips to the
            # newest sensor frame): wait for it again from the next tick
            self._late.discard(unit)
        self.reject("actuator", f"actuator frame of {unit} ({len(data)} B, tick {tick}): "
                                "refused, not a tick waited for")

    def frames_waiting(self) -> int:
        """ACTUATOR frames that arrived and were not booked or refused yet (the loop's thread;
        :meth:`Channels.waiting`)."""
        return self._channels.waiting() if self._channels is not None else 0

    def reject(self, kind: str, exc: FrameError | str) -> None:
        with self._reject_lock:
            super().reject(kind, exc)

    def _book_alive(self, key: str, kind: zenoh.SampleKind) -> None:
        # (service thread) a wait for an agent that is gone ends at once, not at its deadline
        super()._book_alive(key, kind)
        if kind == zenoh.SampleKind.DELETE and self._channels is not None:
            self._channels.wake()

    def _on_matching(self, _status: zenoh.MatchingStatus) -> None:
        with self._match:
            self._match.notify_all()

    def extra_telemetry(self) -> dict[str, Any]:
        return {"units": list(self.units), "lockstep_timeout_ms": self.zc.lockstep_timeout_ms,
                "deadline_misses_by_unit": dict(self.deadline_misses_by_unit),
                "late_units": sorted(self._late),
                "inbox_dropped": self._channels.dropped if self._channels is not None else 0,
                "realtime": self.realtime, "overruns": self.overruns,
                **({"faults_injected": dict(self._injector.counts)} if self._injector else {})}

    # --- start-up ---------------------------------------------------------------------------
    def wait_ready(self, timeout_s: float, stop: threading.Event | None = None) -> None:
        """Wait until every unit's agent is alive and subscribed to the sensor stream.

        A frame put before the agent's subscriber is known here would be lost (pitfall 2 in
        docs/protocol.md), so the clock does not start before it is. The one sensor publisher
        matches as soon as any agent subscribes; that each one has is known from its
        liveliness token, which it declares after its sensor subscriber over the same link
        (so the token arrives after the subscriber).
        """
        deadline = time.monotonic() + timeout_s
        peers = [f"agent/{u}" for u in self.units]
        if self.coordinated:
            peers.append("coordinator/coord")
        missing = self.wait_peers(peers, timeout_s, stop)
        with self._match:
            while True:
                unmatched = [u for u, q in self._setpoint_queriers.items() if not matched(q)]
                if not matched(self._sensor_pub):
                    unmatched.append("sensor")
                if self.coordinated and not (matched(self._pose_pub)
                                             and matched(self._move_querier)):
                    unmatched.append("coordinator")
                left = deadline - time.monotonic()
                if not unmatched or left <= 0 or (stop is not None and stop.is_set()):
                    break
                self._match.wait(min(left, MATCH_POLL_S))
        if missing or unmatched:
            raise TransportError(
                f"simulator: expected agents for units {list(self.units)} within "
                f"{timeout_s:g} s; not alive: {missing or 'none'}, not subscribed: "
                f"{unmatched or 'none'}")
        self.state = "ready"

    # --- per tick ---------------------------------------------------------------------------
    def publish(self, frames: dict[str, SensorFrame]) -> None:
        """SENSOR frame of one tick: every unit's readings in one message."""
        if not frames:
            return
        self._put_sensor(codec.encode_sensors(frames))
        self.counters.published += 1
        self.tick = next(iter(frames.values())).tick

    def publish_pose(self, tick: int, pose: tuple[float, float, float]) -> None:
        """POSE frame of coordinator tick ``tick`` (platform runs)."""
        self._put_pose(codec.encode_pose(tick, pose))
        self.counters.published += 1

    def _book(self, kind: int, unit: str, data: bytes, k: int) -> None:
        self.counters.received += 1
        try:
            _, cmd = codec.decode_actuator(data, unit)
        except FrameError as exc:
            self.reject(codec.KIND_NAMES.get(kind, "frame"), exc)
            return
        self._late.discard(unit)       # heard from: waited for again
        if self._early_ok and cmd.tick == k + 1 and unit not in self._cmd_next:
            self._cmd_next[unit] = cmd
            return
        if cmd.tick != k:
            self.reject("actuator", f"actuator frame of {unit}: expected tick {k}, got "
                                    f"{cmd.tick}")
            return
        self._cmd_at[unit] = cmd

    def _wait(self, k: int, have: dict[str, Any], deadline: float) -> list[str]:
        """Take the units' frames until every live unit is in ``have`` or ``deadline``;
        returns the units still missing. Waiting for the units one after the other waits for
        all of them (the frames of the others queue in their channels meanwhile); the unit
        that came last at the tick before is waited for first, so that the others are mostly
        there by then: one wake-up per tick rather than one per unit."""
        channels = self._channels
        assert channels is not None

        def sweep() -> None:
            # what is there, of every unit (late and lost ones too), without waiting
            for u in self.units:
                while u not in have and (data := channels.take(u)) is not None:
                    self._receive(u, data, k)

        sweep()
        while True:
            # An agent known to be gone, or late, is not waited for (module doc).
            waited = [u for u in self.units if u not in have and u not in self._late
                      and self.peer_alive("agent", u)]
            if not waited or time.perf_counter() >= deadline:
                break
            u = self._last_in if self._last_in in waited else waited[0]
            data = channels.wait(u, deadline)
            if data is not None:      # (None: woken; look at the liveliness again)
                self._last_in = u
                self._receive(u, data, k)
            sweep()
        return [u for u in self.units if u not in have]

    def collect_commands(self, k: int, hold: dict[str, ActuatorCommand],
                         deadline: float | None = None) -> dict[str, ActuatorCommand]:
        """The ACTUATOR commands of tick k (see module doc for the timeout rule)."""
        t0 = time.perf_counter()
        end = t0 + self.timeout_s if deadline is None else deadline
        if k != self._waiting_tick:
            # commands of tick k that came early (while waiting for k - 1) count now
            early = self._cmd_next if k == self._waiting_tick + 1 else {}
            self._cmd_at = {u: c for u, c in early.items() if c.tick == k}
            self._cmd_next = {}
            self._waiting_tick = k
        missing = self._wait(k, self._cmd_at, end)
        if deadline is None and len(missing) < len(self.units):
            # Not a realtime tick end, and another unit's command of this tick came: the
            # missing ones are late (a hung agent costs one timeout, not one per tick). When
            # none came, the tick was lost for every unit (a lost SENSOR message reaches no
            # agent; a lost POSE or REPORT frame holds every agent's force command) and
            # nobody is marked late: were all late, the next ticks would wait for none and
            # the simulator would run ahead of every agent on their last commands. So a
            # unit that answered is never late and is waited for; only when every live agent
            # is stalled does each tick cost one timeout.
            self._late.update(missing)
        out: dict[str, ActuatorCommand] = {}
        for u in self.units:
            cmd = self._cmd_at.pop(u, None)
            if cmd is None:
                self.counters.deadline_misses += 1
                self.deadline_misses_by_unit[u] += 1
                last = self.last_cmd[u]
                cmd = last if last is not None else hold[u]
                if worth_logging(self.counters.deadline_misses):
                    log.warning("sim: tick %d: no actuator frame from %s (%s); applying the last "
                                "command (deadline miss #%d)", k, u,
                                "agent alive" if self.peer_alive("agent", u) else "agent lost",
                                self.counters.deadline_misses)
            self.last_cmd[u] = cmd
            out[u] = cmd
        # the present, not the history (the counters keep that): degraded while a unit is
        # driven by its last command
        self.state = "degraded" if missing else "running"
        return out

    # --- signal logs (records) ---------------------------------------------------------------
    def start_signal_logs(self, timeout_s: float = 5.0) -> None:
        """Ask every agent to log its signals from its next tick on (before the clock starts)."""
        for u in self.units:
            _log_request(self.session, self.keys, u, {"op": "start", "token": self.log_token},
                         timeout_s)

    def start_coordinator_log(self, timeout_s: float = 5.0) -> None:
        """Ask the coordinator to log its rows from its next tick on."""
        _log_request(self.session, self.keys, COORDINATOR_ID,
                     {"op": "start", "token": self.log_token}, timeout_s, role="coordinator")

    def fetch_signal_log(self, ident: str, n_rows: int, width: int, timeout_s: float = 30.0,
                         *, role: str = "agent") -> np.ndarray | None:
        """Rows 0..n_rows-1 of process ``role/ident``'s signal log (``width`` floats each) as
        an array, or None (logged) if it did not deliver them all. Agents number their rows
        by tick; the coordinator from the start of its log, and its reply waits for
        ``n_rows`` rows."""
        try:
            if not self.peer_alive(role, ident):
                raise TransportError(f"{role}/{ident} is gone (liveliness token lost)")
            req: dict[str, Any] = {"op": "fetch", "token": self.log_token}
            if role == "coordinator":
                req["rows"] = n_rows
            replies = _log_request(self.session, self.keys, ident, req, timeout_s, role=role)
            out = np.full((n_rows, width), np.nan)
            covered = np.zeros(n_rows, dtype=bool)
            for data in replies:
                first, rows = codec.decode_log(data, ident, codec.VALUE_BYTES * width)
                arr = np.frombuffer(rows, dtype="<f8").reshape(-1, width)
                lo, hi = max(first, 0), min(first + len(arr), n_rows)
                if hi > lo:
                    out[lo:hi] = arr[lo - first:hi - first]
                    covered[lo:hi] = True
            if not covered.all():
                raise TransportError(f"{role}/{ident}: signal log covers "
                                     f"{int(covered.sum())} of {n_rows} rows")
            return out
        except (TransportError, UsageError, FrameError) as exc:
            log.warning("sim: no complete signal log from %s/%s: %s", role, ident, exc)
            return None

    def close(self) -> None:
        if self._channels is not None:
            self._channels.close()
        undeclare_all((*self._matching, self._sensor_pub,
                       *self._setpoint_queriers.values(), self._pose_pub, self._move_querier))
        if self._injector is not None:
            self._injector.close()
        super().close()


def _log_request(session: zenoh.Session, keys: Keys, unit: str, request: dict[str, Any],
                 timeout_s: float, role: str = "agent") -> list[bytes]:
    """Query the signal log of process ``role/unit``; the binary replies (JSON ok replies are
    not returned)."""
    out: list[bytes] = []
    answered = False
    for reply in session.get(keys.signal_log(role, unit), payload=codec.encode_json(request),
                             encoding=codec.ENCODING_JSON, timeout=timeout_s,
                             target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE):
        answered = True
        if reply.ok is None:
            raise UsageError(f"unit {unit}: signal-log request refused: {refusal(reply)}")
        if reply.ok.encoding != codec.ENCODING_JSON:
            out.append(reply.ok.payload.to_bytes())
    if not answered:
        raise TransportError(f"{role}/{unit}: no answer on "
                             f"{keys.signal_log(role, unit)} within {timeout_s:g} s")
    return out
