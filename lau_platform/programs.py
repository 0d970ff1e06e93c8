"""Programs of the distributed runtime: ``sim``, ``agent``, ``coordinator``, ``launch``,
``telemetry``, ``move``.

Every program takes ``--config FILE`` (TOML, or the JSON a parent process wrote), the Zenoh
endpoint overrides ``--zenoh-listen`` / ``--zenoh-connect`` and its security (docs/security.md):
``--credentials DIR`` (made by ``credentials``; else the config's ``zenoh.credentials``) or
``--open`` (no authentication, loopback only, announced on stderr). ``launch`` and a spawning
``sim`` make a private credentials set for the run when given none; ``launch`` leaves the
operator's credential of that set where the clients of the same user find it
(:func:`~lau_platform.transport.security.register_operator`). SIGTERM and Ctrl-C end a program
cleanly (sessions closed, children stopped), also while its session is still connecting, and
within :data:`SHUTDOWN_GRACE_S` whatever its peers do (:func:`stop_on_signals`); a client gives
up after its ``--timeout``. ``launch`` supervises its children (:func:`_supervise`,
``[zenoh.supervision]``). Errors are one line; see :mod:`lau_platform.cli`.

The clients ``telemetry`` and ``move`` address one platform: the one ``--platform`` names, else
the one ``--config`` describes, else the one their credential names, else the one platform whose
processes answer on the endpoint (their liveliness tokens ``lau/<platform>/proc/**/alive``);
several answering is an error that lists them. Like :mod:`lau_platform.cli`, this module
imports nothing heavy at the top: the parser is built without numpy or the config loader.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import logging
import math
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, Protocol, TypeVar

from lau_platform.cli import examples
from lau_platform.errors import FrameError, TransportError, UsageError

log = logging.getLogger("lau_platform.transport")

#: After SIGTERM / SIGINT a program that has not ended within this long (s) exits at once:
#: every process ends within a second of the signal, whatever its peers are doing.
SHUTDOWN_GRACE_S = 0.8
#: ``launch``: its own grace, after its children's (it stops them first).
LAUNCH_GRACE_S = 0.95


class _Serving(Protocol):
    def serve(self, stop: threading.Event) -> None: ...
    def close(self) -> None: ...


_N = TypeVar("_N", bound=_Serving)

#: How often ``launch`` looks at its children and its stop flag (s).
_SUPERVISE_POLL_S = 0.05
#: Tick count of a simulator run without --duration: never reached (~1.5e10 years at 10 kHz).
_FOREVER_TICKS = 2**62


# --- shared helpers ---------------------------------------------------------------------------

def _setup_logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper()), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(message)s")


@contextlib.contextmanager
def stop_on_signals(grace_s: float = SHUTDOWN_GRACE_S) -> Iterator[threading.Event]:
    """An Event set by SIGTERM / SIGINT (restored on exit); ``grace_s`` after the signal the
    process exits whatever it is doing (a session close or a peer that never answers cannot
    keep it alive).

    The signal reaches a watcher thread through :func:`signal.set_wakeup_fd`, written by the
    interpreter's C-level handler at once, so the watchdog is armed even while the main thread
    is stuck inside a call that does not return to Python.
    """
    stop = threading.Event()

    def handler(signum: int, _frame: Any) -> None:
        log.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    r, w = os.pipe()
    os.set_blocking(w, False)
    done = threading.Event()
    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    watcher = threading.Thread(target=_watchdog, args=(r, stop, done, grace_s), daemon=True,
                               name="shutdown-watchdog")
    watcher.start()
    try:
        yield stop
    finally:
        done.set()
        signal.set_wakeup_fd(old_fd)
        for s, h in old.items():
            signal.signal(s, h)
        with contextlib.suppress(OSError):     # (the watcher is gone if a signal came)
            os.write(w, b"\0")                 # no signal: let the watcher go
        os.close(w)


def _watchdog(r: int, stop: threading.Event, done: threading.Event, grace_s: float) -> None:
    """Wait for a signal number on ``r``; then give the program ``grace_s`` to end before the
    process exits (:func:`exits_promptly` ends it sooner)."""
    try:
        got = os.read(r, 1)
    finally:
        os.close(r)
    if got in (b"", b"\0"):
        return
    _SIGNALLED.set()
    stop.set()
    time.sleep(grace_s)
    if not done.is_set():
        print(f"stopping: not ended {grace_s:g} s after the signal; exiting now",
              file=sys.stderr, flush=True)
    _exit_now(0)


#: Set once a SIGTERM / SIGINT reached :func:`stop_on_signals`.
_SIGNALLED = threading.Event()


def _exit_now(code: int) -> None:
    """Flush and end the process without interpreter finalisation."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def exits_promptly(fn: Callable[[argparse.Namespace], int]
                   ) -> Callable[[argparse.Namespace], int]:
    """A long-running program stopped by a signal ends as soon as its work is done: tearing
    down the interpreter with the Zenoh runtime and the numerical libraries loaded can take
    seconds on a loaded machine, and every process ends within a second of SIGTERM."""
    @functools.wraps(fn)
    def run(args: argparse.Namespace) -> int:
        code = fn(args)
        if _SIGNALLED.is_set():
            _exit_now(code)
        return code
    return run


def _common(p: argparse.ArgumentParser, config_required: bool = True) -> None:
    p.add_argument("--config", metavar="FILE", required=config_required,
                   default=None if config_required else "config/thesis_bench.toml",
                   help="TOML config" + ("" if config_required else
                                         " (default: config/thesis_bench.toml)"))
    _add_endpoint_args(p)
    _add_security_args(p)
    p.add_argument("--log-level", default="warning",
                   choices=("debug", "info", "warning", "error"),
                   help="stderr log level (default: warning)")


def _client_session(args: argparse.Namespace, who: str) -> tuple[Any, Any, Any]:
    """(keys, session, config or None) of a one-shot client (telemetry, move): the platform
    chosen as the module doc says, the operator's credential as
    :func:`~lau_platform.transport.security.client_security` finds it.

    Clients open a Zenoh *client* session to the simulator's endpoint that fails within
    ``--timeout`` when nothing accepts it: a peer forwards for its clients, so the first query
    already reaches every process (a peer would first have to gossip its way into the mesh).
    """
    from lau_platform.params import ZenohConfig
    from lau_platform.system import load_config
    from lau_platform.transport.keys import Keys, check_chunk
    from lau_platform.transport.security import client_security
    from lau_platform.transport.session import check_endpoint_args, open_client_session

    check_endpoint_args(args.zenoh_listen, args.zenoh_connect)
    platform = check_chunk("--platform", args.platform) if args.platform else None
    conf = load_config(args.config) if args.config else None
    zc = ZenohConfig() if conf is None else conf.zenoh
    platform = platform or (conf.meta.platform if conf is not None else None)
    listen = args.zenoh_listen if args.zenoh_listen != ["none"] else None
    targets = list(args.zenoh_connect or (*zc.listen, *zc.connect))
    security = client_security(conf, args.credentials, config_path=args.config,
                               open_mode=args.open, endpoints=targets)
    if args.open:
        _announce_open(who)
    if security.identity is not None:
        if platform not in (None, security.identity.platform):
            raise UsageError(f"--platform: the credential is for platform "
                             f"{security.identity.platform!r}, got {platform!r}")
        platform = security.identity.platform
    session = open_client_session(zc, security, timeout_s=args.timeout,
                                  connect=args.zenoh_connect, listen=listen)
    if platform is None:
        try:
            platform = discover_platform(session, ", ".join(targets), args.timeout)
        except BaseException:
            session.close()
            raise
    return Keys(platform), session, conf


def _security(args: argparse.Namespace, conf: Any, role: str, ident: str, *,
              hub: bool = False, who: str | None = None) -> Any:
    """The :class:`~lau_platform.transport.security.Security` of a process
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


@contextlib.contextmanager
def _stop_quietly() -> Iterator[None]:
    """A signal that ends the wait for the hub ends the program normally (exit 0)."""
    from lau_platform.transport.session import SessionStopped

    try:
        yield
    except SessionStopped:
        log.info("stopped before the session was open")


def _left(end: float) -> float:
    """Seconds left of a client's ``--timeout`` (at least a little, for the query itself)."""
    return max(MIN_QUERY_S, end - time.monotonic())


#: Shortest query timeout a client sends once its session is open (s).
MIN_QUERY_S = 0.1


def discover_platform(session: Any, where: str, timeout_s: float) -> str:
    """The one platform whose processes hold liveliness tokens on ``session``'s endpoint;
    TransportError if none answers within ``timeout_s``, UsageError listing them if several
    do."""
    from lau_platform.transport.keys import ALL_PLATFORMS_ALIVE, platform_of

    names: set[str] = set()
    for reply in session.liveliness().get(ALL_PLATFORMS_ALIVE, timeout=timeout_s):
        name = None if reply.ok is None else platform_of(str(reply.ok.key_expr))
        if name is not None:
            names.add(name)
    if not names:
        raise TransportError(f"no platform answered on {where or 'the endpoint'} within "
                             f"{timeout_s:g} s (is 'lau-platform launch' running? name its "
                             "endpoint with --zenoh-connect)")
    if len(names) > 1:
        raise UsageError(f"several platforms answer on {where}: {', '.join(sorted(names))}; "
                         "choose one with --platform NAME or --config FILE")
    return names.pop()


# --- agent ------------------------------------------------------------------------------------

def _serve_node(zc: Any, args: argparse.Namespace, security: Any,
                make_node: Callable[[Any], _N], up: Callable[[Any], str],
                **serve_kwargs: Any) -> _N | None:
    """Open the session of a process with ``security`` on the configured endpoints (and the
    overrides in ``args``), build the node on it, log ``up(endpoints)``, serve until stopped,
    close; returns the node (None if stopped while waiting for the hub)."""
    from lau_platform.transport.session import ZenohSession, endpoints_for

    ep = endpoints_for(zc, hub=False, listen=args.zenoh_listen, connect=args.zenoh_connect,
                       security=security)
    node: _N | None = None
    with stop_on_signals() as stop, _stop_quietly(), \
            ZenohSession(zc, ep, security, stop=stop) as session:
        node = make_node(session)
        log.info("%s", up(ep))
        try:
            node.serve(stop, **serve_kwargs)
        finally:
            node.close()
    return node


@exits_promptly
def _cmd_agent(args: argparse.Namespace) -> int:
    from lau_platform.runtime.units import agent_host
    from lau_platform.system import load_config, system_of
    from lau_platform.transport.agent_node import AgentNode
    from lau_platform.transport.faults import FrameFaults
    from lau_platform.transport.keys import Keys, check_chunk
    from lau_platform.transport.session import check_endpoint_args

    _setup_logging(args.log_level)
    conf = load_config(args.config, args.seed)
    check_chunk("--unit", args.unit)
    system = system_of(conf)
    index = system.unit_index(args.unit)
    check_endpoint_args(args.zenoh_listen, args.zenoh_connect)
    security = _security(args, conf, "agent", args.unit, who=f"agent/{args.unit}")
    tuning = args.tuning or conf.control.default_tuning
    host = agent_host(system, index, tuning)
    node = _serve_node(
        conf.zenoh, args, security,
        lambda session: AgentNode(session, Keys(system.platform), host, zc=conf.zenoh,
                                  ts_s=system.ts_s, injector=FrameFaults.of(
                                      conf.zenoh, conf.meta.seed, f"agent/{args.unit}")),
        lambda ep: f"agent/{args.unit}: up (tuning {tuning}), connecting to "
                   f"{', '.join(ep.connect) or '-'}",
        max_ticks=args.max_ticks)
    if node is None:
        return 0
    c = node.counters
    print(f"agent/{args.unit}: {node.last_tick + 1} ticks, received {c.received}, rejected "
          f"{c.rejected}, setpoints {node.setpoints_accepted} accepted / "
          f"{node.setpoints_refused} refused", file=sys.stderr)
    return 0


# --- coordinator ------------------------------------------------------------------------------

@exits_promptly
def _cmd_coordinator(args: argparse.Namespace) -> int:
    from lau_platform.runtime.units import coordinator_host
    from lau_platform.system import load_config, system_of
    from lau_platform.transport.coordinator_node import CoordinatorNode
    from lau_platform.transport.faults import FrameFaults
    from lau_platform.transport.keys import COORDINATOR_ID, Keys
    from lau_platform.transport.session import check_endpoint_args

    _setup_logging(args.log_level)
    conf = load_config(args.config, args.seed)
    system = system_of(conf)
    check_endpoint_args(args.zenoh_listen, args.zenoh_connect)
    security = _security(args, conf, "coordinator", COORDINATOR_ID)
    host = coordinator_host(system)
    node = _serve_node(
        conf.zenoh, args, security,
        lambda session: CoordinatorNode(session, Keys(system.platform), host, system.unit_ids,
                                        zc=conf.zenoh, ts_s=system.ts_s,
                                        injector=FrameFaults.of(conf.zenoh, conf.meta.seed,
                                                                "coordinator/coord")),
        lambda _ep: f"coordinator: up, {system.n} units, every {system.ratio} ticks")
    if node is None:
        return 0
    c = node.counters
    print(f"coordinator: {host.ticks} ticks, received {c.received}, rejected "
          f"{c.rejected}, misses {c.deadline_misses}, moves {node.moves_accepted} accepted / "
          f"{node.moves_refused} refused", file=sys.stderr)
    return 0


# --- sim --------------------------------------------------------------------------------------

@exits_promptly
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
    from lau_platform.system import load_config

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
    from lau_platform.system import load_config, system_of
    from lau_platform.transport.zenoh_link import zenoh_link

    conf = load_config(args.config or "config/thesis_bench.toml", args.seed)
    system = system_of(conf)
    tuning = args.tuning or conf.control.default_tuning
    n = round(args.duration / system.ts_s) if args.duration else _FOREVER_TICKS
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


@exits_promptly
def _cmd_launch(args: argparse.Namespace) -> int:
    from lau_platform.system import load_config, system_of
    from lau_platform.transport import security as sec
    from lau_platform.transport.processes import Children
    from lau_platform.transport.security import connectable
    from lau_platform.transport.session import endpoints_for

    _setup_logging(args.log_level)
    conf = load_config(args.config, args.seed)
    system = system_of(conf)
    tuning = args.tuning or conf.control.default_tuning
    hub = endpoints_for(conf.zenoh, hub=True, listen=args.zenoh_listen,
                        connect=args.zenoh_connect)
    extra = _launch_common(args)[2:]   # log level and seed; each child names its own config
    creds = _sim_credentials(args, conf)
    if args.open:
        _announce_open("launch")
    children = Children()
    t0 = time.monotonic()
    with stop_on_signals(LAUNCH_GRACE_S) as stop, \
            tempfile.TemporaryDirectory(prefix="lau-launch-") as sock:
        # secured by default: a private credentials set for this run unless one is given
        run_sec = sec.run_security(system, sock, creds, open_mode=args.open)
        sec.check_endpoints(run_sec.hub, (*hub.listen, *hub.connect))
        left = (sec.register_operator(run_sec.root, hub.listen)
                if run_sec.root is not None and creds is None else [])
        try:
            children.start("sim", _launch_sim_argv(args, hub, tuning)
                           + run_sec.child_args("sim", sec.SIM_ID))
            children.start_controllers(system, args.config, tuning, hub, sock, extra,
                                       direct=args.open, own_args=run_sec.child_args)
            who = " ".join(run_sec.child_args("operator", sec.OPERATOR_ID))
            print(f"launch: platform {system.platform!r}: simulator + {system.n} agent(s)"
                  f"{' + coordinator' if system.coordinated else ''}; Zenoh endpoint: "
                  f"{', '.join(hub.listen)} (clients: --zenoh-connect "
                  f"{connectable(hub.listen[0]) if hub.listen else '?'} {who})", flush=True)
            reason, code = _supervise(children, stop, conf.zenoh.supervision)
        finally:
            codes = children.stop()
            if left and run_sec.root is not None:
                sec.unregister(left, run_sec.root)
    wall = time.monotonic() - t0
    print(f"launch: {reason} after {wall:.1f} s; exit codes: "
          + ", ".join(f"{n}={c}" for n, c in codes.items()), flush=True)
    return code


def _supervise(children: Any, stop: threading.Event, policy: Any) -> tuple[str, int]:
    """Watch the children until a signal or the simulator's end; returns why it ended and
    launch's exit code.

    A child that exits on its own is reported with its exit code and, by ``policy``
    (``[zenoh.supervision]``: ``restart = "on_failure"`` for a non-zero code or a signal, at
    most ``max_restarts`` times, ``restart_delay_s`` apart), started again; the platform
    runs on meanwhile (the coordinator takes a lost unit out of service, the agents hold
    locally while the coordinator is away). launch ends non-zero only when the platform can no
    longer be held: the simulator (the I/O side) failed, the coordinator is gone for good, or
    no agent is left.
    """
    restarts: dict[str, int] = {}
    gone: set[str] = set()
    sim = children.procs["sim"]
    while not stop.wait(_SUPERVISE_POLL_S):
        if sim.poll() is not None:
            if sim.returncode == 0:
                return "simulator finished", 0
            return (f"simulator exited with code {sim.returncode}: the platform can no longer "
                    "be held", 1)
        for name, code in children.exited().items():
            if name == "sim" or name in gone:
                continue
            print(f"launch: {name} exited with code {code}", file=sys.stderr, flush=True)
            n = restarts.get(name, 0)
            if policy.restart == "never" or code == 0 or n >= policy.max_restarts:
                gone.add(name)
                lost = _platform_lost(children, gone)
                print(f"launch: {name} not restarted ({n} restarts so far)"
                      + (f"; {lost}" if lost else "; the platform runs on without it"),
                      file=sys.stderr, flush=True)
                if lost:
                    return lost, 1
                continue
            if stop.wait(policy.restart_delay_s):
                break
            restarts[name] = n + 1
            children.restart(name)
            print(f"launch: restarted {name} (restart {n + 1} of {policy.max_restarts})",
                  file=sys.stderr, flush=True)
    return "stopped by signal", 0


def _platform_lost(children: Any, gone: set[str]) -> str:
    """Why the platform can no longer be held without the children in ``gone`` ("" if it
    can)."""
    if "coordinator" in gone:
        return "the coordinator is gone for good: the units land"
    agents = [n for n in children.procs if n.startswith("agent/")]
    if all(a in gone for a in agents):
        return "no agent is left"
    return ""


# --- telemetry --------------------------------------------------------------------------------

#: Columns of the telemetry table: header and how each is read from one process's reply.
_TABLE: tuple[tuple[str, Callable[[dict[str, Any]], str]], ...] = (
    ("role", lambda t: str(t.get("role"))),
    ("id", lambda t: str(t.get("id"))),
    ("state", lambda t: str(t.get("state"))),
    ("tick", lambda t: str(t.get("tick"))),
    ("sim_time_s", lambda t: f"{float(t.get('sim_time_s') or 0.0):.4f}"),
    ("received", lambda t: str(t.get("counters", {}).get("received"))),
    ("rejected", lambda t: str(t.get("counters", {}).get("rejected"))),
    ("misses", lambda t: str(t.get("counters", {}).get("deadline_misses"))),
    ("faults", lambda t: ",".join(telemetry_faults(t)) or "-"),
    ("lost peers", lambda t: ",".join(t.get("lost_peers", [])) or "-"),
)


def telemetry_faults(t: dict[str, Any]) -> list[str]:
    """The faults one process's telemetry reports: the agent's interferometer or coil fault,
    units the coordinator took out of service, and an error reading the controller state."""
    out: list[str] = [str(f) for f in t.get("faults", [])]
    agent = t.get("agent")
    if isinstance(agent, dict):
        out += [name for name, key in (("ifm", "ifm_fault"), ("coil", "coil_fault"))
                if agent.get(key)]
        if "error" in agent:
            out.append("state error")
    coord = t.get("coordinator")
    if isinstance(coord, dict):
        units = t.get("units", [])
        for i, ok in enumerate(coord.get("in_service", [])):
            if not ok:
                out.append(f"{units[i] if i < len(units) else i} out")
        if "error" in coord:
            out.append("state error")
    return out


def telemetry_table(rows: list[dict[str, Any]]) -> list[str]:
    """The lines of the telemetry table (header first), columns aligned."""
    table = [tuple(head for head, _ in _TABLE)]
    table += [tuple(cell(t) for _, cell in _TABLE) for t in rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(_TABLE))]
    return ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip()
            for r in table]


def _cmd_telemetry(args: argparse.Namespace) -> int:
    from lau_platform.transport.requests import query_telemetry
    from lau_platform.transport.session import interruptible

    _setup_logging(args.log_level)
    end = time.monotonic() + args.timeout
    keys, session, _conf = _client_session(args, "telemetry")
    try:
        selector = args.selector or keys.all_telemetry
        rows = interruptible(lambda: query_telemetry(session, selector, _left(end)))
    finally:
        session.close()
    if not rows:
        raise TransportError(f"telemetry: no process answered {selector} within "
                             f"{args.timeout:g} s")
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for line in telemetry_table(rows):
        print(line)
    return 0


# --- move -------------------------------------------------------------------------------------

def _cmd_move(args: argparse.Namespace) -> int:
    from lau_platform.system import load_config, system_of
    from lau_platform.transport.keys import check_chunk
    from lau_platform.transport.requests import send_move, send_setpoint
    from lau_platform.transport.session import interruptible

    _setup_logging(args.log_level)
    pose = {k: v for k, v in (("z", args.z), ("rx", args.rx), ("ry", args.ry)) if v is not None}
    if pose and (args.unit or args.to):
        raise UsageError("move: expected either --unit ID --to LENGTH (one unit) or --z/--rx/"
                         "--ry (the platform), got both")
    if not pose and not (args.unit and args.to):
        raise UsageError("move: expected --unit ID --to LENGTH or one of --z/--rx/--ry")
    if args.unit:
        check_chunk("--unit", args.unit)
        if args.config and system_of(load_config(args.config)).coordinated:
            raise UsageError(f"move --unit: unit {args.unit} is part of the platform of "
                             f"{args.config}, whose agents take no setpoints; move the "
                             "platform with --z / --rx / --ry")
    end = time.monotonic() + args.timeout
    keys, session, _conf = _client_session(args, "move")
    try:
        # The receiver checks the request again (travel, tilt limit, unit heights, speed, a
        # platform agent's mode): its reply says why it refused; a refused request moves
        # nothing.
        if pose:
            reply = interruptible(lambda: send_move(session, keys, pose, _left(end)))
        else:
            reply = interruptible(lambda: send_setpoint(session, keys, args.unit,
                                                        {"to": args.to}, _left(end)))
    finally:
        session.close()
    print(json.dumps(reply))
    return 0


# --- arguments --------------------------------------------------------------------------------

def seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a number of seconds > 0, got {text!r}")
    return value


#: Longest client ``--timeout`` (s): a day; more is a typo, and Zenoh's timers take
#: milliseconds in 64 bits but a wait that long is no timeout.
MAX_TIMEOUT_S = 86400.0


def timeout_seconds(text: str) -> float:
    """argparse type of a client's ``--timeout``: seconds in (0, :data:`MAX_TIMEOUT_S`]."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 < value <= MAX_TIMEOUT_S):
        raise argparse.ArgumentTypeError(f"expected seconds in (0, {MAX_TIMEOUT_S:g}], "
                                         f"got {text!r}")
    return value


def _add_endpoint_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--zenoh-listen`` / ``--zenoh-connect`` (repeatable) to a program's parser."""
    parser.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                        help="listen on ENDPOINT instead of the config's zenoh.listen "
                             "(repeatable; 'none' for no listener)")
    parser.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                        help="connect to ENDPOINT instead of the config's zenoh.connect "
                             "(repeatable)")


def _add_security_args(parser: argparse.ArgumentParser, client: bool = False) -> None:
    """Add ``--credentials DIR`` and ``--open`` to a program's parser (docs/security.md);
    ``client``: the operator tools' wording."""
    if client:
        parser.add_argument("--credentials", metavar="DIR",
                            help="the operator's credential (a set made by 'lau-platform "
                                 "credentials', or its operator folder); default: the "
                                 "config's zenoh.credentials, else the one a 'launch' of "
                                 "this user left for the endpoint, else none")
        parser.add_argument("--open", action="store_true",
                            help="connect without a credential, to an open platform "
                                 "(loopback endpoints only)")
        return
    parser.add_argument("--credentials", metavar="DIR",
                        help="credentials folder made by 'lau-platform credentials' (the whole "
                             "set or this process's own folder; default: the config's "
                             "zenoh.credentials)")
    parser.add_argument("--open", action="store_true",
                        help="open mode: no authentication, no access control (loopback "
                             "endpoints only; any local process can then move the platform)")


def _pose_value(dof: str, what: str) -> Callable[[str], str]:
    """argparse type of a move value: checked as the receiver parses it, passed on as typed
    (the receiver converts the unit)."""

    def check(text: str) -> str:
        from lau_platform.transport import codec
        from lau_platform.transport.requests import parse_move_request

        try:
            parse_move_request(codec.encode_json({dof: text}))
        except FrameError as exc:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from exc
        return text

    check.__name__ = dof   # argparse names the type in some messages
    return check


def _length(text: str) -> str:
    """argparse type of ``--to``: a length as the agent parses it."""
    from lau_platform.transport.requests import parse_length_mm

    try:
        ok = math.isfinite(parse_length_mm(text))
    except FrameError:
        ok = False
    if not ok:
        raise argparse.ArgumentTypeError(f"expected a length like 2.555mm (mm, um, nm or m; "
                                         f"a bare number is mm), got {text!r}")
    return text


_LENGTH = "a length like 2.5mm (mm, um, nm or m; a bare number is mm)"
_ANGLE = "an angle like 20urad (rad, mrad, urad or nrad; a bare number is rad)"
_CHOSEN = ("The platform: --platform NAME, else the one --config FILE describes, else the one "
           "the credential names, else the one platform whose processes answer on the "
           "endpoint (default tcp/127.0.0.1:7447, --zenoh-connect to change it); several "
           "answering is an error that lists them. The credential: --credentials DIR, else the "
           "config's zenoh.credentials, else the one a 'launch' of this user left for the "
           "endpoint, else none (an open platform).")


def _client_args(p: argparse.ArgumentParser, timeout_s: float, what: str) -> None:
    p.add_argument("--platform", metavar="NAME", help="platform name (the Zenoh key prefix "
                   "lau/NAME/); default: see above")
    p.add_argument("--config", metavar="FILE", help="TOML config: its platform name and "
                   "[zenoh] endpoints (default: none, discover the platform)")
    _add_endpoint_args(p)
    _add_security_args(p, client=True)
    p.add_argument("--timeout", type=timeout_seconds, default=timeout_s, metavar="SECONDS",
                   help=f"seconds to wait for {what} (default: {timeout_s:g})")
    p.add_argument("--log-level", default="warning",
                   choices=("debug", "info", "warning", "error"),
                   help="stderr log level (default: warning)")


def _add_clients(sub: Any) -> None:
    p = sub.add_parser(
        "telemetry", help="query the state and counters of every process of a platform",
        description="Query the telemetry of every process of a running platform and print "
        "a table (or the JSON replies). " + _CHOSEN,
        epilog=examples("lau-platform telemetry",
                        "lau-platform telemetry --json 'lau/npps100/proc/agent/*/telemetry'"))
    p.add_argument("selector", nargs="?", help="Zenoh key selector (default: "
                   "lau/<platform>/**/telemetry, every process)")
    p.add_argument("--json", action="store_true", help="print the JSON replies instead of "
                   "a table")
    _client_args(p, 2.0, "replies")
    p.set_defaults(func=_cmd_telemetry)

    p = sub.add_parser(
        "move", help="send a pose to the platform's coordinator or a setpoint to one unit",
        description="Send a pose (--z/--rx/--ry, the DoFs not given keep their target) to the "
        "coordinator of a platform, or a position setpoint (--unit/--to) to the agent of a "
        "single unit; print the reply. A refused request moves nothing and exits 2. "
        + _CHOSEN,
        epilog=examples("lau-platform move --z 2.5mm --rx 20urad",
                        "lau-platform move --ry -10urad",
                        "lau-platform move --unit unit0 --to 2.555mm"))
    p.add_argument("--unit", help="unit id, e.g. unit0 (single unit)")
    p.add_argument("--to", type=_length, help=f"target position of --unit: {_LENGTH}")
    p.add_argument("--z", type=_pose_value("z", _LENGTH), help=f"platform height: {_LENGTH}")
    p.add_argument("--rx", type=_pose_value("rx", _ANGLE), help=f"platform tip: {_ANGLE}")
    p.add_argument("--ry", type=_pose_value("ry", _ANGLE), help=f"platform tilt: {_ANGLE}, "
                   "e.g. -10urad")
    _client_args(p, 5.0, "the reply")
    p.set_defaults(func=_cmd_move)


def _ticks(text: str) -> int:
    """argparse type: a whole number of ticks >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return value


_TUNING = "thesis or improved (default: the config's control.default_tuning)"
_SEED = "override meta.seed (default: the config's)"


# --- credentials ------------------------------------------------------------------------------

def _cmd_credentials(args: argparse.Namespace) -> int:
    """Write a platform's credentials; print only where they are, never what they are."""
    from lau_platform.system import load_config, system_of
    from lau_platform.transport.security import create_credentials

    system = system_of(load_config(args.config))
    dirs = create_credentials(system, args.out, tuple(args.tls_host or ()))
    print(f"credentials: platform {system.platform!r}: {len(dirs)} credential folders in "
          f"{args.out} (files 0600); give each process only its own folder:")
    for d in dirs:
        print(f"  {d}")
    return 0


def _add_credentials(sub: Any) -> None:
    p = sub.add_parser(
        "credentials", help="create a platform's credentials: one folder per process",
        description="Write the credentials of every process of a platform (simulator, one "
        "agent per unit, coordinator, operator) to a new folder, one subfolder each, files "
        "0600; the access rules come from the key plan (docs/security.md).",
        epilog=examples("lau-platform credentials --config config/npps100_6d.toml --out creds",
                        "lau-platform credentials --config platform.toml --out creds "
                        "--tls-host 192.0.2.10"))
    p.add_argument("--config", metavar="FILE", required=True, help="TOML config of the system")
    p.add_argument("--out", metavar="DIR", required=True, help="new (or empty) folder")
    p.add_argument("--tls-host", action="append", metavar="HOST",
                   help="name or address clients reach the simulator at over tls/ "
                        "(repeatable): also writes a CA and the simulator's TLS certificate")
    p.set_defaults(func=_cmd_credentials)


def add_parser(sub: Any) -> None:
    """Register the runtime programs on the ``lau-platform`` parser."""
    _add_controllers(sub)
    _add_sim(sub)
    _add_launch(sub)
    _add_clients(sub)
    _add_credentials(sub)


def _add_controllers(sub: Any) -> None:
    p = sub.add_parser(
        "agent", help="run one unit's agent as a Zenoh process",
        description="Run the agent of one unit: it answers the simulator's (or hardware "
        "bridge's) sensor frames with actuator commands, until SIGTERM or Ctrl-C.",
        epilog=examples("lau-platform agent --config config/npps100_6d.toml --unit unit0"))
    _common(p)
    p.add_argument("--unit", required=True, help="unit id, e.g. unit0")
    p.add_argument("--tuning", choices=("thesis", "improved"), help=_TUNING)
    p.add_argument("--seed", type=int, help=_SEED)
    p.add_argument("--max-ticks", type=_ticks, help="exit after this many sensor frames "
                   "(default: run until stopped)")
    p.set_defaults(func=_cmd_agent)

    p = sub.add_parser(
        "coordinator", help="run the platform coordinator as a Zenoh process",
        description="Run the coordinator of a platform: pose control and force allocation "
        "over the units, until SIGTERM or Ctrl-C.",
        epilog=examples("lau-platform coordinator --config config/npps100_6d.toml"))
    _common(p)
    p.add_argument("--seed", type=int, help=_SEED)
    p.set_defaults(func=_cmd_coordinator)


def _add_sim(sub: Any) -> None:
    p = sub.add_parser(
        "sim", help="run the simulator (the lockstep clock) as a Zenoh process",
        description="Run the simulator: the clock of the lockstep loop. Free run until "
        "stopped (or --duration), or one scenario whose record it writes (--scenario).",
        epilog=examples("lau-platform sim --config config/npps100_6d.toml --no-spawn-agents",
                        "lau-platform sim --scenario mm-step --duration 2"))
    _common(p, config_required=False)
    p.add_argument("--scenario", help="run this scenario and write its record (default: free "
                   "run); 'lau-platform scenarios' lists them")
    p.add_argument("--duration", type=seconds, help="simulated seconds (default: the "
                   "scenario's, or until stopped)")
    p.add_argument("--seed", type=int, help=_SEED)
    p.add_argument("--tuning", choices=("thesis", "improved"), help=_TUNING)
    p.add_argument("--realtime", action="store_true",
                   help="pace ticks to the wall clock instead of waiting; reports misses")
    p.add_argument("--spawn-agents", dest="spawn_agents", action="store_true", default=True,
                   help="start the agents (and coordinator) as child processes (default)")
    p.add_argument("--no-spawn-agents", dest="spawn_agents", action="store_false",
                   help="agents are started elsewhere (e.g. by launch or on other machines)")
    p.add_argument("--out", default="out", help="output directory for --scenario "
                   "(default: out/)")
    p.add_argument("--summary-json", metavar="FILE", help="also write the scenario summary "
                   "as JSON")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=_cmd_sim)


def _add_launch(sub: Any) -> None:
    p = sub.add_parser(
        "launch", help="start the simulator, agents and coordinator as child processes",
        description="Start every process of a system on this machine (simulator, one agent "
        "per unit, and a platform's coordinator) and supervise them until SIGTERM, Ctrl-C, "
        "the end of --scenario, or a crash.",
        epilog=examples("lau-platform launch --config config/npps100_6d.toml",
                        "lau-platform launch --config config/thesis_bench.toml --scenario "
                        "mm-step --duration 2"))
    _common(p)
    p.add_argument("--scenario", help="scenario the simulator runs (default: free run); "
                   "'lau-platform scenarios' lists them")
    p.add_argument("--duration", type=seconds, help="simulated seconds (default: the "
                   "scenario's, or until stopped)")
    p.add_argument("--seed", type=int, help=_SEED)
    p.add_argument("--tuning", choices=("thesis", "improved"), help=_TUNING)
    p.add_argument("--realtime", action="store_true", help="simulator paced to the wall clock")
    p.add_argument("--out", default="out", help="output directory for --scenario "
                   "(default: out/)")
    p.set_defaults(func=_cmd_launch)


__all__ = ["add_parser", "discover_platform", "telemetry_faults", "telemetry_table"]
