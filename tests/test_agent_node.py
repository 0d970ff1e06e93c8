"""The agent's Zenoh node (lau_platform.transport.agent_node) over real sessions on loopback."""

from __future__ import annotations

import queue
import subprocess
from pathlib import Path

import pytest
import zenoh

from lau_platform.errors import UsageError
from lau_platform.params import BenchConfig
from lau_platform.signals import SensorFrame
from lau_platform.system import coordinator_ratio, system_of, write_config_json
from lau_platform.transport import codec
from lau_platform.transport.keys import Keys
from lau_platform.transport.processes import agent_argv, child_env
from lau_platform.transport.requests import query_telemetry
from lau_platform.transport.session import Endpoints, endpoints_for, open_session
from lau_platform.transport.zenoh_link import zenoh_link
from tests.conftest import ROOT
from tests.zenoh_cases import TUNING, bench_on_hub, platform_on_hub, wait_matching


def test_platform_agent_waits_for_its_force_and_equals_the_in_process_agent(
        hub_dir: Path) -> None:
    """A real agent process (``lau-platform agent`` on the platform config) driven by the test
    as simulator and coordinator: its commands and reports equal LauAgent's in-process with
    the force bookkeeping of the lockstep runtime (force of tick c in force from c + 1)."""

    from agents.lau_agent import LauAgent

    cfg = platform_on_hub(hub_dir)
    keys = Keys(cfg.meta.platform)
    ratio = coordinator_ratio(cfg)
    unit = "unit1"
    hub_ep = endpoints_for(cfg.zenoh, hub=True)
    hub = open_session(cfg.zenoh, hub_ep)
    proc = None
    try:
        acts: queue.SimpleQueue = queue.SimpleQueue()
        reps: queue.SimpleQueue = queue.SimpleQueue()
        s1 = hub.declare_subscriber(keys.actuator(unit), zenoh.handlers.Callback(
            lambda s: acts.put(s.payload.to_bytes())))
        s2 = hub.declare_subscriber(keys.report(unit), zenoh.handlers.Callback(
            lambda s: reps.put(s.payload.to_bytes())))
        sensor = hub.declare_publisher(keys.sensor(unit))
        force = hub.declare_publisher(keys.force(unit))
        path = write_config_json(cfg, hub_dir)
        proc = subprocess.Popen(agent_argv(str(path), unit, "improved",
                                           Endpoints(hub_ep.listen, ()), ["--open"]),
                                env=child_env(), cwd=ROOT, stderr=subprocess.PIPE, text=True)
        wait_matching(sensor)
        wait_matching(force)
        ref = LauAgent(cfg.unit_bench_config(1), tuning="improved", unit=unit)
        ref.set_platform_command_n(0.0)
        n = 3 * ratio + 1
        f_cmd = 0.0
        for k in range(n):
            fr = SensorFrame(k, 30.0 + 0.5 * k, False, 0.0, 0.002 * k)
            sensor.put(codec.encode_sensor(unit, fr))
            if k == ratio + 1:
                # tick ratio+1 needs the force of coordinator tick `ratio`, not sent yet:
                # the agent must wait for it (nothing arrives within 0.3 s)
                with pytest.raises(queue.Empty):
                    acts.get(timeout=0.3)
            if k % ratio == 1 and k > 1:
                force.put(codec.encode_force(unit, k - 1, f_cmd))
            want = ref.tick(fr)
            _, got = codec.decode_actuator(acts.get(timeout=30), unit)
            assert (got.tick, got.pressure_bar, got.current_ma) == \
                (k, want.pressure_bar, want.current_ma)
            if k % ratio == 0:
                tick, rep = codec.decode_report(reps.get(timeout=30), unit)
                assert tick == k and rep[:4] == ref.report() and rep[4] == 0.0
                f_cmd = 0.5 + 0.1 * k            # the "coordinator" answers for tick k
                ref.set_platform_command_n(f_cmd)
                if k == 0:
                    force.put(codec.encode_force(unit, 0, f_cmd))
        tel = {t["role"]: t for t in query_telemetry(hub, keys.all_telemetry, 5.0)}
        plat = tel["agent"]["platform"]
        assert plat["coordinator_every_ticks"] == ratio and plat["force_misses"] == 0
        assert plat["force_tick"] == 2 * ratio
        s1.undeclare()
        s2.undeclare()
    finally:
        if proc is not None:
            proc.terminate()
            _, err = proc.communicate(timeout=30)
            assert proc.returncode == 0, err
        hub.close()


def test_signal_log_requests_are_checked(bench: BenchConfig, hub_dir: Path) -> None:
    """A fetch before start or an unknown op is refused with a reason (and counted)."""
    from lau_platform.transport.sim_node import _log_request

    cfg = bench_on_hub(bench, hub_dir)
    keys = Keys(cfg.meta.platform)
    with zenoh_link(system_of(cfg), tuning=TUNING) as link:
        sim = link.sim
        with pytest.raises(UsageError, match="expected a started log"):
            _log_request(sim.session, keys, "unit0", {"op": "fetch"}, 5.0)
        with pytest.raises(UsageError, match="expected op 'start' or 'fetch'"):
            _log_request(sim.session, keys, "unit0", {"op": "erase"}, 5.0)
        tel = {t["role"]: t for t in query_telemetry(sim.session, keys.all_telemetry, 5.0)}
    assert tel["agent"]["counters"]["rejected_by_kind"] == {"log": 2}
