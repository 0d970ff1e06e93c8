"""The simulator as the clock of a recorded distributed run, under foreign traffic
(transport.sim_node, zenoh_link): frames that no receiver may adopt, and signal-log requests
from a client that is not the run's simulator, leave the record bit for bit as in one process;
a run whose logs are incomplete fails in one line instead of writing NaN columns."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from lau_platform.errors import TransportError
from lau_platform.records import Record
from lau_platform.runtime import Controls, InProcessLink, run
from lau_platform.signals import ActuatorCommand, SensorFrame
from lau_platform.system import system_of
from lau_platform.transport import codec
from lau_platform.transport.keys import COORDINATOR_ID, Keys
from lau_platform.transport.requests import query_telemetry
from lau_platform.transport.session import endpoints_for, open_session
from lau_platform.transport.sim_node import SimNode
from lau_platform.transport.zenoh_link import zenoh_link
from sim.platform_plant import PlatformPlant
from tests.platform_harness import (
    WAIT_S,
    Z_OP_MM,
    foreign_client,
    platform_config,
    poll,
    publisher,
)
from tests.zenoh_cases import platform_on_hub

N_TICKS = 500
ATTACK_AT = 200
FAR = (10**15, 2**63 - 1)


def _target(c: Controls) -> None:
    c.coordinator.set_target(z_m=Z_OP_MM * 1e-3, rx_rad=0.0, ry_rad=0.0)


def _log_answers(session: zenoh.Session, key: str, payload: bytes) -> list[str]:
    """The error replies to one log request (each must be a refusal)."""
    out = []
    for reply in session.get(key, payload=payload, timeout=WAIT_S):
        assert reply.ok is None, f"{key}: {payload[:60]!r} was answered"
        out.append(json.loads(reply.err.payload.to_bytes())["error"])
    return out


class Attack:
    """What a foreign client sends at tick ATTACK_AT (module doc), from the loop's thread so
    that it is in the same place of every run."""

    def __init__(self, session: zenoh.Session, sim: Any, units: tuple[str, ...],
                 ratio: int) -> None:
        self.session, self.sim, self.units, self.ratio = session, sim, units, ratio
        keys = self.keys = sim.keys
        self.refusals: list[str] = []
        self.pubs = {}
        for u in units:
            for kind in ("actuator", "force", "report"):
                self.pubs[kind, u] = publisher(session, getattr(keys, kind)(u))
        self.pubs["pose", ""] = publisher(session, keys.pose)
        self.pubs["sensor", ""] = publisher(session, keys.sensor)

    def __call__(self, c: Controls) -> None:
        k = ATTACK_AT
        waiting = self.sim.frames_waiting
        before = waiting() + sim_seen(self.sim)
        for u in self.units:
            # the simulator: commands for ticks it is not waiting for (k + 1 with no delay)
            for t in (k + 1, k + 1000, *FAR):
                self.pubs["actuator", u].put(codec.encode_actuator(u, ActuatorCommand(
                    t, 1.9, 1300.0)))
            # the agents: force commands of far ticks
            for t in (k + 10**6 * self.ratio, *FAR):
                self.pubs["force", u].put(codec.encode_force(u, t, 50.0))
            # the coordinator: reports of far ticks, with the fault flag
            for t in (k + 10**6 * self.ratio, 10**15):
                self.pubs["report", u].put(codec.encode_report(u, t, 5.0, 0.0, 0.0, True))
        for t in (10**15, k + 10**6 * self.ratio):
            self.pubs["pose", ""].put(codec.encode_pose(t, (5e-3, 0.0, 0.0)))
        # the agents: sensor frames of far ticks, every unit's entry in each
        for t in (0, k + 5000, *FAR):
            self.pubs["sensor", ""].put(codec.encode_sensors({u: SensorFrame(
                t, 9e6, False, 9000.0, 1.9) for u in self.units}))
        # wait until the simulator has the commands (it books them while it waits for tick k):
        # their place in the run is then fixed
        poll(lambda: waiting() + sim_seen(self.sim) >= before + 4 * len(self.units),
             what="the foreign commands at the simulator")
        self._logs()

    def _logs(self) -> None:
        procs = [("agent", u) for u in self.units] + [("coordinator", COORDINATOR_ID)]
        for role, ident in procs:
            key = self.keys.signal_log(role, ident)
            for req in (b'{"op": "fetch"}', b'{"op": "start"}',
                        b'{"op": "fetch", "token": "someone-else-0123456789"}',
                        b'{"op": "start", "token": "someone-else-0123456789"}',
                        b'{"op": "fetch", "x": ' + b"9" * 400 + b"}",
                        b"[" * 3000 + b"]" * 3000, b'{"op": "' + b"a" * 10000 + b'"}'):
                self.refusals += _log_answers(self.session, key, req)


def _refused(tel: dict[str, Any], kind: str) -> int:
    return int(tel["counters"]["rejected_by_kind"].get(kind, 0))


def sim_seen(sim: Any) -> int:
    """Actuator frames the simulator has booked or refused."""
    return int(sim.counters.received + sim.counters.rejected)


def test_foreign_frames_and_log_requests_during_a_recorded_run_change_nothing(
        hub_dir: Path) -> None:
    cfg = platform_config(hub_dir, lockstep_timeout_ms=5000.0)
    system = system_of(cfg)
    ref = Record("t", cfg.meta.seed, {})
    run(system, PlatformPlant(cfg), InProcessLink(system, "improved"), N_TICKS, ref,
        setup=_target)
    rec = Record("t", cfg.meta.seed, {})
    # open mode: the foreign client stands for one that got in (tests/platform_harness.py)
    with zenoh_link(system, tuning="improved", open_mode=True) as link, \
            foreign_client(cfg) as client:
        attack = Attack(client, link.sim, system.unit_ids, system.ratio)
        stats = run(system, PlatformPlant(cfg), link, N_TICKS, rec, setup=_target,
                    schedule={ATTACK_AT: attack}).stats
        tel = {f"{t['role']}/{t['id']}": t for t in query_telemetry(
            link.sim.session, link.sim.keys.all_telemetry, 10.0)}
    differ = [k for k in ref.signals if not np.array_equal(ref[k], rec[k])]
    assert not differ, f"foreign traffic changed {differ}"
    assert stats["ticks"] == N_TICKS and stats["deadline_misses"] == 0
    n_units, n_procs = system.n, system.n + 1
    # every log request refused, each for its reason
    assert len(attack.refusals) == 7 * n_procs
    for why in ("run token", "the token of the run", "a run is recording", "bytes"):
        assert sum(why in r for r in attack.refusals) >= n_procs, (why, attack.refusals)
    # and every frame rejected and counted by its receiver (by its main loop, or on arrival
    # for a tick it cannot use)
    assert tel["sim/sim"]["counters"]["rejected_by_kind"]["actuator"] == 4 * n_units
    for u in system.unit_ids:
        t = tel[f"agent/{u}"]
        assert [_refused(t, kind) for kind in ("sensor", "force", "log")] == [4, 3, 7]
    t = tel["coordinator/coord"]
    assert [_refused(t, kind) for kind in ("report", "pose", "log")] == [2 * n_units, 2, 7]
    assert tel["coordinator/coord"]["coordinator"]["in_service"] == [True] * n_units


def test_a_run_that_loses_an_agent_fails_in_one_line_without_a_record(hub_dir: Path) -> None:
    cfg = platform_config(hub_dir, lockstep_timeout_ms=5000.0)
    system = system_of(cfg)
    rec = Record("t", cfg.meta.seed, {})
    with zenoh_link(system, tuning="improved") as link:
        victim = link.children.procs.pop("agent/unit1")    # its end is not a crash here

        def kill(_c: Controls) -> None:
            victim.kill()
            victim.wait(WAIT_S)

        t0 = time.monotonic()
        with pytest.raises(TransportError) as exc:
            run(system, PlatformPlant(cfg), link, 300, rec, setup=_target,
                schedule={100: kill})
        assert time.monotonic() - t0 < WAIT_S
    msg = str(exc.value)
    assert "\n" not in msg and "incomplete signal log of agent/unit1" in msg, msg
    assert not rec.signals                                # nothing half-written


def test_a_tick_no_unit_answered_marks_nobody_late(hub_dir: Path) -> None:
    """A lost SENSOR message reaches no agent: none answers that tick, and the simulator still
    waits for every unit at the next one (it does not run ahead of all agents); a unit that
    misses a tick other units answered is late and not waited for until heard from again."""
    cfg = platform_on_hub(hub_dir)
    cfg = dataclasses.replace(cfg, zenoh=dataclasses.replace(cfg.zenoh,
                                                             lockstep_timeout_ms=300.0))
    keys = Keys(cfg.meta.platform)
    system = system_of(cfg)
    units = system.unit_ids
    hub = open_session(cfg.zenoh, endpoints_for(cfg.zenoh, hub=True))
    peer = open_session(cfg.zenoh, endpoints_for(cfg.zenoh, hub=False))
    node = SimNode(hub, keys, units, zc=cfg.zenoh, ts_s=cfg.simulation.ts_s)
    node.peer_alive = lambda _role, _ident: True         # type: ignore[method-assign]
    hold = {u: ActuatorCommand(-1, 1.9, 1300.0) for u in units}
    try:
        pubs = {u: publisher(peer, keys.actuator(u)) for u in units}

        def answer(k: int, who: tuple[str, ...]) -> None:
            seen = node.frames_waiting()
            for u in who:
                pubs[u].put(codec.encode_actuator(u, ActuatorCommand(k, 1.9, 1300.0)))
            poll(lambda: node.frames_waiting() >= seen + len(who), what="the commands")

        def collect(k: int) -> float:
            t0 = time.perf_counter()
            node.collect_commands(k, hold)
            return time.perf_counter() - t0

        assert collect(0) >= node.timeout_s                 # lost for every unit
        assert node.extra_telemetry()["late_units"] == []
        answer(1, units[:1])
        assert collect(1) >= node.timeout_s                 # every unit waited for again
        assert node.extra_telemetry()["late_units"] == sorted(units[1:])
        answer(2, units[:1])
        assert collect(2) < node.timeout_s                  # the late ones not waited for
        answer(3, units[1:])            # heard from (booked first): waited for again
        answer(3, units[:1])
        assert collect(3) < node.timeout_s
        assert node.extra_telemetry()["late_units"] == []
        assert node.deadline_misses_by_unit == {u: 1 if u == units[0] else 3 for u in units}
    finally:
        node.close()
        peer.close()
        hub.close()
