"""Programs of the distributed runtime: ``sim``, ``agent``, ``launch``, ``telemetry``, ``move``.

Every program takes ``--config FILE`` (TOML, or the JSON a parent process wrote) and the Zenoh
endpoint overrides ``--zenoh-listen`` / ``--zenoh-connect``; SIGTERM and Ctrl-C end it cleanly
(sessions closed, children stopped). Errors are one line; see :mod:`lau_platform.cli`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import zenoh

from lau_platform.errors import FrameError, TransportError, UsageError

log = logging.getLogger("lau_platform.transport")


# --- shared helpers ---------------------------------------------------------------------------

def load_config(path: str, seed: int | None = None) -> Any:
    """Bench config from TOML (validated) or from the JSON written by a parent process."""
    from lau_platform import cli
    from lau_platform.config import build
    from lau_platform.errors import ConfigError
    from lau_platform.params import BenchConfig

    if path.endswith(".json"):
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError("<file>", "a readable JSON config", f"{path}: {exc}") from exc
        schema: Any = BenchConfig
        if isinstance(data, dict) and "units" in data and "coordinator" in data:
            from lau_platform.platform_params import PlatformConfig

            schema = PlatformConfig
        return cli.override_seed(build(schema, data, source=path), seed)
    return cli.load_bench_config(path, seed)


def _setup_logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper()), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(message)s")


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An Event set by SIGTERM / SIGINT (restored on exit)."""
    stop = threading.Event()

    def handler(signum: int, _frame: Any) -> None:
        log.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _common(p: argparse.ArgumentParser, config_required: bool = True) -> None:
    from lau_platform.transport.session import add_endpoint_args

    p.add_argument("--config", required=config_required,
                   default=None if config_required else "config/thesis_bench.toml",
                   help="TOML config" + ("" if config_required else
                                         " (default: config/thesis_bench.toml)"))
    add_endpoint_args(p)
    p.add_argument("--log-level", default="warning",
                   choices=("debug", "info", "warning", "error"), help="stderr log level")


def _client_session(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """(config, keys, session) of a one-shot client (telemetry, move).

    Clients open a Zenoh *client* session to the simulator's endpoint: a peer forwards for its
    clients, so the first query already reaches every process (a peer would first have to
    gossip its way into the mesh).
    """
    from lau_platform.transport.keys import Keys
    from lau_platform.transport.session import endpoints_for, open_session

    conf = load_config(args.config)
    ep = endpoints_for(conf.zenoh, hub=False, listen=["none"], connect=args.zenoh_connect)
    if args.zenoh_listen and args.zenoh_listen != ["none"]:
        ep = endpoints_for(conf.zenoh, hub=False, listen=args.zenoh_listen,
                           connect=args.zenoh_connect)
    session = open_session(conf.zenoh, ep, mode="client" if not ep.listen else None)
    return conf, Keys(conf.meta.platform), session


# --- agent ------------------------------------------------------------------------------------

def _cmd_agent(args: argparse.Namespace) -> int:
    from agents.lau_agent import LauAgent
    from lau_platform.transport.agent_node import AgentNode
    from lau_platform.transport.keys import Keys, check_chunk
    from lau_platform.transport.platform_distributed import (
        coordinator_ratio,
        is_platform,
        unit_ids,
    )
    from lau_platform.transport.session import ZenohSession, endpoints_for

    _setup_logging(args.log_level)
    conf = load_config(args.config, args.seed)
    check_chunk("--unit", args.unit)
    tuning = args.tuning or conf.control.default_tuning
    platform_kw: dict[str, Any] = {}
    if is_platform(conf):
        # Platform mode: unit<i> of the platform, force commands from the coordinator.
        units = unit_ids(conf)
        if args.unit not in units:
            raise UsageError(f"--unit: expected one of {', '.join(units)}, got {args.unit!r}")
        i = units.index(args.unit)
        agent = LauAgent(conf.unit_bench_config(i), tuning=tuning, unit=args.unit)
        platform_kw = {"platform_ratio": coordinator_ratio(conf),
                       "floating_start": conf.units.x0_mm > 0}
    else:
        agent = LauAgent(conf, tuning=tuning, unit=args.unit)
    ep = endpoints_for(conf.zenoh, hub=False, listen=args.zenoh_listen,
                       connect=args.zenoh_connect)
    with stop_on_signals() as stop, ZenohSession(conf.zenoh, ep) as session:
        node = AgentNode(session, Keys(conf.meta.platform), args.unit, agent, zc=conf.zenoh,
                         ts_s=conf.simulation.ts_s, **platform_kw)
        log.info("agent/%s: up (tuning %s), connecting to %s", args.unit, tuning,
                 ", ".join(ep.connect) or "-")
        try:
            node.serve(stop, args.max_ticks)
        finally:
            node.close()
    c = node.counters
    print(f"agent/{args.unit}: {node.last_tick + 1} ticks, received {c.received}, rejected "
          f"{c.rejected}, setpoints {node.setpoints_accepted} accepted / "
          f"{node.setpoints_refused} refused", file=sys.stderr)
    return 0


# --- coordinator ------------------------------------------------------------------------------

def _cmd_coordinator(args: argparse.Namespace) -> int:
    from agents.coordinator import Coordinator
    from lau_platform.transport.coordinator_node import CoordinatorNode
    from lau_platform.transport.keys import Keys
    from lau_platform.transport.platform_distributed import (
        coordinator_ratio,
        is_platform,
        unit_ids,
    )
    from lau_platform.transport.session import ZenohSession, endpoints_for

    _setup_logging(args.log_level)
    conf = load_config(args.config, args.seed)
    if not is_platform(conf):
        raise UsageError(f"coordinator: expected a platform config (with [units] and "
                         f"[coordinator]), got a single-unit config: {args.config}")
    coord = Coordinator(conf)
    ep = endpoints_for(conf.zenoh, hub=False, listen=args.zenoh_listen,
                       connect=args.zenoh_connect)
    with stop_on_signals() as stop, ZenohSession(conf.zenoh, ep) as session:
        node = CoordinatorNode(session, Keys(conf.meta.platform), coord, unit_ids(conf),
                               ratio=coordinator_ratio(conf), zc=conf.zenoh,
                               ts_s=conf.simulation.ts_s, floating_start=conf.units.x0_mm > 0)
        log.info("coordinator: up, %d units, every %d ticks", conf.n_units, node.ratio)
        try:
            node.serve(stop)
        finally:
            node.close()
    c = node.counters
    print(f"coordinator: {node.coord_ticks} ticks, received {c.received}, rejected "
          f"{c.rejected}, misses {c.deadline_misses}, moves {node.moves_accepted} accepted / "
          f"{node.moves_refused} refused", file=sys.stderr)
    return 0


# --- sim --------------------------------------------------------------------------------------

def _cmd_sim(args: argparse.Namespace) -> int:
    _setup_logging(args.log_level)
    with stop_on_signals() as stop:
        if args.scenario:
            return _sim_scenario(args, stop)
        return _sim_free_run(args, stop)


def _sim_scenario(args: argparse.Namespace, stop: threading.Event) -> int:
    from lau_platform import cli

    ns = argparse.Namespace(
        scenario=args.scenario, config=args.config, seed=args.seed, duration=args.duration,
        out=args.out, summary_json=args.summary_json, plot=False, quiet=args.quiet,
        opt_tuning=args.tuning, opt_transport="zenoh", opt_spawn_agents=args.spawn_agents,
        opt_zenoh_listen=args.zenoh_listen, opt_zenoh_connect=args.zenoh_connect,
        opt_realtime=args.realtime or None, opt_stop=stop,
    )
    if args.config is None:
        ns.config = None
    return cli._cmd_run(ns)


def _sim_platform_free_run(conf: Any, args: argparse.Namespace, stop: threading.Event) -> int:
    """The platform simulator as the clock of agents + coordinator started elsewhere (or
    spawned), running until stopped (or --duration)."""
    from lau_platform.transport.platform_distributed import (
        DistributedPlatformSystem,
        RemoteCoordinator,
        coordinator_ratio,
        distributed_platform,
        run_platform_distributed,
    )
    from sim.platform_plant import PlatformPlant

    tuning = args.tuning or conf.control.default_tuning
    n = round(args.duration / conf.simulation.ts_s) if args.duration else 2**62
    with distributed_platform(conf, tuning=tuning, spawn=args.spawn_agents,
                              listen=args.zenoh_listen, connect=args.zenoh_connect,
                              stop=stop) as sim:
        print(f"sim: platform {conf.meta.platform!r}, {conf.n_units} units, running on "
              f"{', '.join(sim_endpoints(conf, args))}", file=sys.stderr, flush=True)
        system = DistributedPlatformSystem(conf, PlatformPlant(conf), RemoteCoordinator(sim),
                                           coordinator_ratio(conf))
        stats = run_platform_distributed(system, sim, n, None, realtime=args.realtime,
                                         stop=stop)
    print(json.dumps({"sim": stats}))
    return 0


def _sim_free_run(args: argparse.Namespace, stop: threading.Event) -> int:
    from lau_platform.transport.distributed import (
        RemoteAgent,
        distributed_sim,
        run_lockstep_distributed,
    )
    from lau_platform.transport.platform_distributed import is_platform
    from sim.plant import LauPlant

    conf = load_config(args.config or "config/thesis_bench.toml", args.seed)
    if is_platform(conf):
        return _sim_platform_free_run(conf, args, stop)
    tuning = args.tuning or conf.control.default_tuning
    unit = "unit0"
    plant = LauPlant(conf, unit=unit, seed=conf.meta.seed)
    n = round(args.duration / conf.simulation.ts_s) if args.duration else 2**62
    with distributed_sim(conf, [unit], tuning=tuning, spawn_agents=args.spawn_agents,
                         listen=args.zenoh_listen, connect=args.zenoh_connect,
                         stop=stop) as sim:
        print(f"sim: running on {', '.join(sim_endpoints(conf, args))}", file=sys.stderr,
              flush=True)
        stats = run_lockstep_distributed(
            plant, sim, RemoteAgent(sim, unit), n, None,
            delay_ticks=conf.simulation.actuation_delay_ticks, realtime=args.realtime,
            stop=stop)
    print(json.dumps({"sim": stats}))
    return 0


def sim_endpoints(conf: Any, args: argparse.Namespace) -> tuple[str, ...]:
    from lau_platform.transport.session import endpoints_for

    return endpoints_for(conf.zenoh, hub=True, listen=args.zenoh_listen,
                         connect=args.zenoh_connect).listen


# --- launch -----------------------------------------------------------------------------------

def _cmd_launch(args: argparse.Namespace) -> int:
    from lau_platform.transport.distributed import Children, agent_argv, cli_command
    from lau_platform.transport.platform_distributed import (
        coordinator_argv,
        direct_links,
        is_platform,
        unit_ids,
    )
    from lau_platform.transport.session import endpoints_for

    _setup_logging(args.log_level)
    conf = load_config(args.config, args.seed)
    tuning = args.tuning or conf.control.default_tuning
    hub = endpoints_for(conf.zenoh, hub=True, listen=args.zenoh_listen,
                        connect=args.zenoh_connect)
    common = ["--config", args.config, "--log-level", args.log_level]
    if args.seed is not None:
        common += ["--seed", str(args.seed)]
    sim_argv = cli_command("sim", *common, "--tuning", tuning, "--no-spawn-agents")
    for ep in hub.listen:
        sim_argv += ["--zenoh-listen", ep]
    for ep in hub.connect:
        sim_argv += ["--zenoh-connect", ep]
    if args.scenario:
        sim_argv += ["--scenario", args.scenario, "--out", args.out]
    if args.duration is not None:
        sim_argv += ["--duration", str(args.duration)]
    if args.realtime:
        sim_argv += ["--realtime"]
    children = Children()
    t0 = time.monotonic()
    platform = is_platform(conf)
    with stop_on_signals() as stop, tempfile.TemporaryDirectory(prefix="lau-launch-") as socket_dir:
        try:
            children.start("sim", sim_argv)
            units = unit_ids(conf) if platform else ["unit0"]
            extra = ["--log-level", args.log_level]
            if args.seed is not None:
                extra += ["--seed", str(args.seed)]
            agent_extra, coord_extra = (direct_links(socket_dir, units) if platform
                                        else ({u: [] for u in units}, []))
            for u in units:
                children.start(f"agent/{u}",
                               agent_argv(args.config, u, tuning, hub, extra + agent_extra[u]))
            if platform:
                children.start("coordinator",
                               coordinator_argv(args.config, hub, extra + coord_extra))
            print(f"launch: platform {conf.meta.platform!r}: simulator + "
                  f"{len(units)} agent(s){' + coordinator' if platform else ''}; Zenoh "
                  f"endpoint: {', '.join(hub.listen)} "
                  f"(clients: --zenoh-connect {hub.listen[0] if hub.listen else '?'})",
                  flush=True)
            reason = _supervise(children, stop)
        finally:
            codes = children.stop()
    wall = time.monotonic() - t0
    crashed = {n: c for n, c in codes.items() if c not in (0, None)}
    print(f"launch: {reason} after {wall:.1f} s; exit codes: "
          + ", ".join(f"{n}={c}" for n, c in codes.items()), flush=True)
    if crashed and reason.startswith("crash"):
        return 1
    return 0 if not crashed else 1


def _supervise(children: Any, stop: threading.Event) -> str:
    """Wait until a signal, the simulator finishing, or a crash; returns why it ended."""
    while not stop.wait(0.05):
        crashed = children.crashed()
        if crashed:
            for n, c in crashed.items():
                print(f"launch: {n} crashed with exit code {c}", file=sys.stderr, flush=True)
            return "crash of " + ", ".join(crashed)
        sim = children.procs["sim"]
        if sim.poll() is not None:
            return "simulator finished"
    return "stopped by signal"


# --- telemetry --------------------------------------------------------------------------------

def query_telemetry(session: Any, selector: str, timeout_s: float) -> list[dict[str, Any]]:
    """All telemetry replies to ``selector`` (JSON objects; malformed replies are skipped)."""
    from lau_platform.transport import codec

    out = []
    for reply in session.get(selector, timeout=timeout_s, target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is None:
            continue
        try:
            out.append(codec.decode_json_object(reply.ok.payload.to_bytes(), "telemetry"))
        except FrameError as exc:
            log.warning("telemetry: skipped a reply: %s", exc)
    return sorted(out, key=lambda t: (str(t.get("role")), str(t.get("id"))))


def _cmd_telemetry(args: argparse.Namespace) -> int:
    _setup_logging(args.log_level)
    _conf, keys, session = _client_session(args)
    try:
        selector = args.selector or keys.all_telemetry
        rows = query_telemetry(session, selector, args.timeout)
    finally:
        session.close()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0 if rows else 1
    if not rows:
        print(f"telemetry: no process answered {selector} within {args.timeout:g} s",
              file=sys.stderr)
        return 1
    head = ("role", "id", "state", "tick", "sim_time_s", "received", "rejected", "misses",
            "lost peers")
    table = [head]
    for t in rows:
        c = t.get("counters", {})
        table.append((str(t.get("role")), str(t.get("id")), str(t.get("state")),
                      str(t.get("tick")), f"{float(t.get('sim_time_s', 0.0)):.4f}",
                      str(c.get("received")), str(c.get("rejected")),
                      str(c.get("deadline_misses")), ",".join(t.get("lost_peers", [])) or "-"))
    widths = [max(len(r[i]) for r in table) for i in range(len(head))]
    for r in table:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip())
    return 0


# --- move -------------------------------------------------------------------------------------

def _cmd_move(args: argparse.Namespace) -> int:
    from lau_platform.transport.keys import check_chunk
    from lau_platform.transport.sim_node import send_setpoint

    _setup_logging(args.log_level)
    pose = {k: v for k, v in (("z", args.z), ("rx", args.rx), ("ry", args.ry)) if v is not None}
    if pose and (args.unit or args.to):
        raise UsageError("move: expected either --unit ID --to LENGTH (one unit) or --z/--rx/"
                         "--ry (the platform), got both")
    if not pose and not (args.unit and args.to):
        raise UsageError("move: expected --unit ID --to LENGTH or one of --z/--rx/--ry")
    if pose:
        from lau_platform.transport.coordinator_node import parse_move_request, send_move

        # Checked here too, so a malformed value never leaves the client...
        parse_move_request(codec_json(pose))
        _conf, keys, session = _client_session(args)
        try:
            # ... and by the coordinator (travel, tilt limit, unit heights): its reply says
            # why it refused; a refused request moves nothing.
            reply = send_move(session, keys, pose, args.timeout)
        finally:
            session.close()
        print(json.dumps(reply))
        return 0
    check_chunk("--unit", args.unit)
    _conf, keys, session = _client_session(args)
    try:
        # The agent parses and checks the request (range, speed, form); the reply says why
        # it refused, and a refused request moves nothing.
        reply = send_setpoint(session, keys, args.unit, {"to": args.to}, args.timeout)
    finally:
        session.close()
    print(json.dumps(reply))
    return 0


def codec_json(obj: dict[str, Any]) -> bytes:
    from lau_platform.transport import codec

    return codec.encode_json(obj)


def add_parser(sub: Any) -> None:
    """Register the runtime programs on the ``lau-platform`` parser."""
    p = sub.add_parser("agent", help="run one unit's agent as a Zenoh process")
    _common(p)
    p.add_argument("--unit", required=True, help="unit id, e.g. unit0")
    p.add_argument("--tuning", choices=("thesis", "improved"), help="default: config's")
    p.add_argument("--seed", type=int, help="override meta.seed")
    p.add_argument("--max-ticks", type=int, help="exit after this many sensor frames")
    p.set_defaults(func=_cmd_agent)

    p = sub.add_parser("coordinator", help="run the platform coordinator as a Zenoh process")
    _common(p)
    p.add_argument("--seed", type=int, help="override meta.seed")
    p.set_defaults(func=_cmd_coordinator)

    p = sub.add_parser("sim", help="run the simulator (the lockstep clock) as a Zenoh process")
    _common(p, config_required=False)
    p.add_argument("--scenario", help="run this scenario and write its record (else free run)")
    p.add_argument("--duration", type=float, help="simulated seconds (default: scenario's / "
                   "until stopped)")
    p.add_argument("--seed", type=int, help="override meta.seed")
    p.add_argument("--tuning", choices=("thesis", "improved"), help="default: config's")
    p.add_argument("--realtime", action="store_true",
                   help="pace ticks to the wall clock instead of waiting; reports misses")
    p.add_argument("--spawn-agents", dest="spawn_agents", action="store_true", default=True,
                   help="start the agents as child processes (default)")
    p.add_argument("--no-spawn-agents", dest="spawn_agents", action="store_false",
                   help="agents are started elsewhere (e.g. by launch or on other machines)")
    p.add_argument("--out", default="out", help="output directory for --scenario")
    p.add_argument("--summary-json", help="write the scenario summary JSON here")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_sim)

    p = sub.add_parser("launch", help="start simulator + agents as child processes")
    _common(p)
    p.add_argument("--scenario", help="scenario the simulator runs (else free run)")
    p.add_argument("--duration", type=float, help="simulated seconds")
    p.add_argument("--seed", type=int, help="override meta.seed")
    p.add_argument("--tuning", choices=("thesis", "improved"), help="default: config's")
    p.add_argument("--realtime", action="store_true", help="simulator paced to the wall clock")
    p.add_argument("--out", default="out", help="output directory for --scenario")
    p.set_defaults(func=_cmd_launch)

    p = sub.add_parser("telemetry", help="query the telemetry of every process")
    _common(p, config_required=False)
    p.add_argument("selector", nargs="?", help="key selector (default lau/<platform>/**/"
                   "telemetry)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for replies")
    p.set_defaults(func=_cmd_telemetry)

    p = sub.add_parser("move", help="send a setpoint to a unit's agent or a pose to the "
                       "platform's coordinator")
    _common(p, config_required=False)
    p.add_argument("--unit", help="unit id, e.g. unit0 (single unit)")
    p.add_argument("--to", help="target position, e.g. 2.555mm (single unit)")
    p.add_argument("--z", help="platform height, e.g. 2.5mm")
    p.add_argument("--rx", help="platform tip, e.g. 20urad")
    p.add_argument("--ry", help="platform tilt, e.g. -10urad")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the reply")
    p.set_defaults(func=_cmd_move)


__all__ = ["TransportError", "UsageError", "add_parser", "load_config", "query_telemetry"]
