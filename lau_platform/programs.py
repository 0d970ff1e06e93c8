"""Programs of the distributed runtime: ``sim``, ``agent``, ``launch``, ``telemetry``, ``move``.

Every program takes ``--config FILE`` (TOML, or the JSON a parent process wrote), the Zenoh
endpoint overrides ``--zenoh-listen`` / ``--zenoh-connect`` and its security, ``--credentials
DIR`` (made by ``credentials``; else the config's ``zenoh.credentials``) or ``--open`` (no
authentication, loopback only, announced on stderr); ``launch`` and a spawning ``sim`` make a
private credentials set for the run when given none (docs/security.md). SIGTERM and Ctrl-C end
it cleanly (sessions closed, children stopped), also while a session is still connecting.
Errors are one line; see :mod:`lau_platform.cli`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from typing import Any

from lau_platform.errors import UsageError
from lau_platform.system import load_config, system_of
from lau_platform.transport import codec

log = logging.getLogger("lau_platform.transport")


# --- shared helpers ---------------------------------------------------------------------------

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
    from lau_platform.transport.session import add_endpoint_args, add_security_args

    p.add_argument("--config", required=config_required,
                   default=None if config_required else "config/thesis_bench.toml",
                   help="TOML config" + ("" if config_required else
                                         " (default: config/thesis_bench.toml)"))
    add_endpoint_args(p)
    add_security_args(p)
    p.add_argument("--log-level", default="warning",
                   choices=("debug", "info", "warning", "error"), help="stderr log level")


def _security(args: argparse.Namespace, conf: Any, role: str, ident: str, *,
              hub: bool = False, who: str | None = None) -> Any:
    """The :class:`~lau_platform.transport.security.Security` of a program
    (:func:`~lau_platform.transport.security.process_security`); the open mode is announced
    on stderr."""
    from lau_platform.transport.security import process_security

    security = process_security(conf, role, ident, credentials=args.credentials,
                                config_path=args.config, open_mode=args.open, hub=hub)
    if security.is_open:
        _announce_open(who or role)
    return security


def _announce_open(who: str) -> None:
    print(f"{who}: OPEN MODE: no authentication and no access control; any process that "
          "reaches the endpoint can command the platform (loopback only)", file=sys.stderr,
          flush=True)


def _client_session(args: argparse.Namespace, who: str) -> tuple[Any, Any, Any]:
    """(config, keys, session) of a one-shot client (telemetry, move): the operator's
    credential (or the open mode), a Zenoh client session to the simulator's endpoint that
    fails within ``--timeout`` when nothing accepts it
    (:func:`~lau_platform.transport.session.open_client_session`)."""
    from lau_platform.system import load_config
    from lau_platform.transport.keys import Keys
    from lau_platform.transport.security import OPERATOR_ID
    from lau_platform.transport.session import check_endpoint_args, open_client_session

    timeout = _timeout(args.timeout)
    check_endpoint_args(args.zenoh_listen, args.zenoh_connect)
    conf = load_config(args.config)
    security = _security(args, conf, "operator", OPERATOR_ID, who=who)
    listen = args.zenoh_listen if args.zenoh_listen != ["none"] else None
    session = open_client_session(conf, security, timeout_s=timeout, connect=args.zenoh_connect,
                                  listen=listen)
    return conf, Keys(conf.meta.platform), session


def _timeout(value: float) -> float:
    """``--timeout`` in s: a finite number > 0 (UsageError otherwise)."""
    if not (math.isfinite(value) and 0.0 < value <= MAX_TIMEOUT_S):
        raise UsageError(f"--timeout: expected seconds in (0, {MAX_TIMEOUT_S:g}], got {value!r}")
    return value


#: Longest client wait accepted (s): a day; anything longer is a typo.
MAX_TIMEOUT_S = 86400.0


@contextlib.contextmanager
def _stop_quietly() -> Iterator[None]:
    """A signal that ends the wait for the hub ends the program normally (exit 0)."""
    from lau_platform.transport.session import SessionStopped

    try:
        yield
    except SessionStopped:
        log.info("stopped before the session was open")


# --- agent ------------------------------------------------------------------------------------

def _cmd_agent(args: argparse.Namespace) -> int:
    from lau_platform.runtime.units import agent_host
    from lau_platform.transport.agent_node import AgentNode
    from lau_platform.transport.keys import Keys, check_chunk
    from lau_platform.transport.session import (
        ZenohSession,
        check_endpoint_args,
        endpoints_for,
    )

    _setup_logging(args.log_level)
    conf = load_config(args.config, args.seed)
    check_chunk("--unit", args.unit)
    system = system_of(conf)
    index = system.unit_index(args.unit)
    check_endpoint_args(args.zenoh_listen, args.zenoh_connect)
    security = _security(args, conf, "agent", args.unit, who=f"agent/{args.unit}")
    tuning = args.tuning or conf.control.default_tuning
    host = agent_host(system, index, tuning)
    ep = endpoints_for(conf.zenoh, hub=False, listen=args.zenoh_listen,
                       connect=args.zenoh_connect, security=security)
    node: AgentNode | None = None
    with stop_on_signals() as stop, _stop_quietly(), \
            ZenohSession(conf.zenoh, ep, security, stop=stop) as session:
        node = AgentNode(session, Keys(system.platform), host, zc=conf.zenoh, ts_s=system.ts_s)
        log.info("agent/%s: up (tuning %s), connecting to %s", args.unit, tuning,
                 ", ".join(ep.connect) or "-")
        try:
            node.serve(stop, args.max_ticks)
        finally:
            node.close()
    if node is None:   # stopped while waiting for the hub
        return 0
    c = node.counters
    print(f"agent/{args.unit}: {node.last_tick + 1} ticks, received {c.received}, rejected "
          f"{c.rejected}, setpoints {node.setpoints_accepted} accepted / "
          f"{node.setpoints_refused} refused", file=sys.stderr)
    return 0


# --- coordinator ------------------------------------------------------------------------------

def _cmd_coordinator(args: argparse.Namespace) -> int:
    from lau_platform.runtime.units import coordinator_host
    from lau_platform.transport.coordinator_node import CoordinatorNode
    from lau_platform.transport.keys import COORDINATOR_ID, Keys
    from lau_platform.transport.session import (
        ZenohSession,
        check_endpoint_args,
        endpoints_for,
    )

    _setup_logging(args.log_level)
    conf = load_config(args.config, args.seed)
    system = system_of(conf)
    check_endpoint_args(args.zenoh_listen, args.zenoh_connect)
    security = _security(args, conf, "coordinator", COORDINATOR_ID)
    host = coordinator_host(system)
    ep = endpoints_for(conf.zenoh, hub=False, listen=args.zenoh_listen,
                       connect=args.zenoh_connect, security=security)
    node: CoordinatorNode | None = None
    with stop_on_signals() as stop, _stop_quietly(), \
            ZenohSession(conf.zenoh, ep, security, stop=stop) as session:
        node = CoordinatorNode(session, Keys(system.platform), host, system.unit_ids,
                               zc=conf.zenoh, ts_s=system.ts_s)
        log.info("coordinator: up, %d units, every %d ticks", system.n, system.ratio)
        try:
            node.serve(stop)
        finally:
            node.close()
    if node is None:   # stopped while waiting for the hub
        return 0
    c = node.counters
    print(f"coordinator: {host.ticks} ticks, received {c.received}, rejected "
          f"{c.rejected}, misses {c.deadline_misses}, moves {node.moves_accepted} accepted / "
          f"{node.moves_refused} refused", file=sys.stderr)
    return 0


# --- sim --------------------------------------------------------------------------------------

def _cmd_sim(args: argparse.Namespace) -> int:
    _setup_logging(args.log_level)
    if args.open:
        _announce_open("sim")
    with stop_on_signals() as stop:
        if args.scenario:
            return _sim_scenario(args, stop)
        return _sim_free_run(args, stop)


def _sim_scenario(args: argparse.Namespace, stop: threading.Event) -> int:
    from pathlib import Path

    from lau_platform.scenarios import run_named

    options = {"tuning": args.tuning, "transport": "zenoh", "spawn_agents": args.spawn_agents,
               "zenoh_listen": args.zenoh_listen, "zenoh_connect": args.zenoh_connect,
               "realtime": args.realtime or None, "stop": stop,
               "credentials": _sim_credentials(args, load_config(args.config or
                                                                 "config/thesis_bench.toml")),
               "open": args.open or None}
    run_named(args.scenario, config=args.config, seed=args.seed, duration=args.duration,
              out=Path(args.out), quiet=args.quiet, summary_json=args.summary_json,
              options={k: v for k, v in options.items() if v is not None})
    return 0


def free_run_plant(system: Any) -> Any:
    """The simulator of a free run: the bench at rest on its O-ring, or the platform as its
    config starts it."""
    if system.coordinated:
        from sim.platform_plant import PlatformPlant

        return PlatformPlant(system.config)
    from sim.plant import BenchPlant, LauPlant

    return BenchPlant(LauPlant(system.config, unit=system.unit_ids[0],
                               seed=system.config.meta.seed))


def _sim_free_run(args: argparse.Namespace, stop: threading.Event) -> int:
    """The simulator as the clock of agents (and coordinator) started elsewhere or spawned,
    running until stopped (or --duration)."""
    from lau_platform.runtime import run
    from lau_platform.transport.zenoh_link import zenoh_link

    conf = load_config(args.config or "config/thesis_bench.toml", args.seed)
    system = system_of(conf)
    tuning = args.tuning or conf.control.default_tuning
    n = round(args.duration / system.ts_s) if args.duration else 2**62
    with zenoh_link(system, tuning=tuning, spawn=args.spawn_agents, listen=args.zenoh_listen,
                    connect=args.zenoh_connect, stop=stop,
                    credentials=_sim_credentials(args, conf), open_mode=args.open) as link:
        print(f"sim: platform {system.platform!r}, {system.n} unit(s), running on "
              f"{', '.join(sim_endpoints(conf, args))}", file=sys.stderr, flush=True)
        result = run(system, free_run_plant(system), link, n, realtime=args.realtime,
                     stop=stop)
    print(json.dumps({"sim": result.stats}))
    return 0


def _sim_credentials(args: argparse.Namespace, conf: Any) -> Any:
    """The simulator's credentials folder (``--credentials`` or the config's), None if none
    is given (then a spawning simulator makes a private set for the run)."""
    from lau_platform.transport.security import credentials_path

    if args.open:
        if args.credentials:
            raise UsageError("expected --credentials DIR or --open, got both")
        return None
    return credentials_path(conf, args.config, args.credentials)


def sim_endpoints(conf: Any, args: argparse.Namespace) -> tuple[str, ...]:
    from lau_platform.transport.session import endpoints_for

    return endpoints_for(conf.zenoh, hub=True, listen=args.zenoh_listen,
                         connect=args.zenoh_connect).listen


# --- launch -----------------------------------------------------------------------------------

def _launch_sim_argv(args: argparse.Namespace, hub: Any, tuning: str) -> list[str]:
    from lau_platform.transport.processes import cli_command

    argv = cli_command("sim", *_launch_common(args), "--tuning", tuning, "--no-spawn-agents")
    for ep in hub.listen:
        argv += ["--zenoh-listen", ep]
    for ep in hub.connect:
        argv += ["--zenoh-connect", ep]
    if args.scenario:
        argv += ["--scenario", args.scenario, "--out", args.out]
    if args.duration is not None:
        argv += ["--duration", str(args.duration)]
    if args.realtime:
        argv += ["--realtime"]
    return argv


def _launch_common(args: argparse.Namespace) -> list[str]:
    out = ["--config", args.config, "--log-level", args.log_level]
    return out + (["--seed", str(args.seed)] if args.seed is not None else [])


def _cmd_launch(args: argparse.Namespace) -> int:
    from lau_platform.transport import security as sec
    from lau_platform.transport.processes import Children
    from lau_platform.transport.session import endpoints_for

    _setup_logging(args.log_level)
    conf = load_config(args.config, args.seed)
    system = system_of(conf)
    tuning = args.tuning or conf.control.default_tuning
    hub = endpoints_for(conf.zenoh, hub=True, listen=args.zenoh_listen,
                        connect=args.zenoh_connect)
    extra = _launch_common(args)[2:]   # log level and seed; each child names its own config
    children = Children()
    t0 = time.monotonic()
    creds = _sim_credentials(args, conf)
    if args.open:
        _announce_open("launch")
    with stop_on_signals() as stop, tempfile.TemporaryDirectory(prefix="lau-launch-") as sock:
        # secured by default: a private credentials set for this run unless one is given
        run_sec = sec.run_security(system, sock, creds, open_mode=args.open)
        sec.check_endpoints(run_sec.hub, (*hub.listen, *hub.connect))
        try:
            children.start("sim", _launch_sim_argv(args, hub, tuning)
                           + run_sec.child_args("sim", sec.SIM_ID))
            children.start_controllers(system, args.config, tuning, hub, sock, extra,
                                       direct=args.open, own_args=run_sec.child_args)
            who = run_sec.child_args("operator", sec.OPERATOR_ID)
            print(f"launch: platform {system.platform!r}: simulator + {system.n} agent(s)"
                  f"{' + coordinator' if system.coordinated else ''}; Zenoh endpoint: "
                  f"{', '.join(hub.listen)} (clients: --zenoh-connect "
                  f"{hub.listen[0] if hub.listen else '?'} {' '.join(who)})", flush=True)
            reason = _supervise(children, stop)
        finally:
            codes = children.stop()
    wall = time.monotonic() - t0
    crashed = {n: c for n, c in codes.items() if c not in (0, None)}
    print(f"launch: {reason} after {wall:.1f} s; exit codes: "
          + ", ".join(f"{n}={c}" for n, c in codes.items()), flush=True)
    return 1 if crashed else 0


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

def _cmd_telemetry(args: argparse.Namespace) -> int:
    from lau_platform.transport.requests import query_telemetry
    from lau_platform.transport.session import interruptible

    _setup_logging(args.log_level)
    end = time.monotonic() + _timeout(args.timeout)
    _conf, keys, session = _client_session(args, "telemetry")
    try:
        selector = args.selector or keys.all_telemetry
        rows = interruptible(lambda: query_telemetry(session, selector, _left(end)))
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
    from lau_platform.transport.requests import parse_move_request, send_move, send_setpoint
    from lau_platform.transport.session import interruptible

    _setup_logging(args.log_level)
    pose = {k: v for k, v in (("z", args.z), ("rx", args.rx), ("ry", args.ry)) if v is not None}
    if pose and (args.unit or args.to):
        raise UsageError("move: expected either --unit ID --to LENGTH (one unit) or --z/--rx/"
                         "--ry (the platform), got both")
    if not pose and not (args.unit and args.to):
        raise UsageError("move: expected --unit ID --to LENGTH or one of --z/--rx/--ry")
    end = time.monotonic() + _timeout(args.timeout)
    if pose:
        # Checked here too, so a malformed value never leaves the client...
        parse_move_request(codec.encode_json(pose))
        _conf, keys, session = _client_session(args, "move")
        try:
            # ... and by the coordinator (travel, tilt limit, unit heights): its reply says
            # why it refused; a refused request moves nothing.
            reply = interruptible(lambda: send_move(session, keys, pose, _left(end)))
        finally:
            session.close()
        print(json.dumps(reply))
        return 0
    check_chunk("--unit", args.unit)
    conf = load_config(args.config)
    if system_of(conf).coordinated:
        raise UsageError(f"move --unit: unit {args.unit} is part of platform "
                         f"{conf.meta.platform!r}, whose agents take no setpoints; move the "
                         "platform with --z / --rx / --ry")
    _conf, keys, session = _client_session(args, "move")
    try:
        # The agent parses and checks the request (range, speed, form, its mode); the reply
        # says why it refused, and a refused request moves nothing.
        reply = interruptible(lambda: send_setpoint(session, keys, args.unit, {"to": args.to},
                                                    _left(end)))
    finally:
        session.close()
    print(json.dumps(reply))
    return 0


def _left(end: float) -> float:
    """Seconds left of a client's ``--timeout`` (at least a little, for the query itself)."""
    return max(MIN_QUERY_S, end - time.monotonic())


#: Shortest query timeout a client sends once its session is open (s).
MIN_QUERY_S = 0.1


# --- credentials ------------------------------------------------------------------------------

def _cmd_credentials(args: argparse.Namespace) -> int:
    """Write a platform's credentials; print only where they are, never what they are."""
    from lau_platform.transport.security import create_credentials

    system = system_of(load_config(args.config))
    dirs = create_credentials(system, args.out, tuple(args.tls_host or ()))
    print(f"credentials: platform {system.platform!r}: {len(dirs)} credential folders in "
          f"{args.out} (files 0600); give each process only its own folder:")
    for d in dirs:
        print(f"  {d}")
    print(f"  launch on one machine: lau-platform launch --config {args.config} "
          f"--credentials {args.out}")
    return 0


def add_parser(sub: Any) -> None:
    """Register the runtime programs on the ``lau-platform`` parser."""
    p = sub.add_parser("credentials", help="create a platform's credentials: one folder per "
                       "process (docs/security.md)")
    p.add_argument("--config", required=True, help="TOML config of the platform")
    p.add_argument("--out", required=True, metavar="DIR", help="new (or empty) folder to "
                   "write them to")
    p.add_argument("--tls-host", action="append", metavar="HOST",
                   help="name or address clients reach the simulator at over tls/ "
                        "(repeatable): also writes a CA and the simulator's TLS certificate")
    p.set_defaults(func=_cmd_credentials)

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


__all__ = ["add_parser"]
