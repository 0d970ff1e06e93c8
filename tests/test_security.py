"""Authentication and access control of the distributed runtime, with real foreign sessions.

The hub is a real secured Zenoh session built by the session builder from the simulator's
credential and the platform's rule table (what ``lau-platform sim`` runs). Receivers are client
sessions holding the credential of the process that owns the keys (agent of unit0, the
coordinator) or the hub itself; senders are foreign sessions of their own, each holding one
role's credential. ACL denials are silent on the sender's side, so each case is observed at
the receiver: the sender sends the forbidden message and then a *marker* it may send along the
same path (same session, same link, one lane: they arrive in order); the receiver reads up to
the marker. Every case runs in two worlds: the deployed rule table (the forbidden message never
arrives) and the same table with that one message granted (it arrives) - so each denial is the
rule's doing, not an artefact of the test.
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import socket
import stat
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from lau_platform.errors import TransportError, UsageError
from lau_platform.system import System, load_config, system_of
from lau_platform.transport import security as sec
from lau_platform.transport.keys import Keys
from lau_platform.transport.node import direct_callback
from lau_platform.transport.processes import child_env, cli_command
from lau_platform.transport.session import Endpoints, open_session
from tests.conftest import BENCH_TOML, ROOT
from tests.subprocesses import finish

PLATFORM_TOML = ROOT / "config" / "npps100_6d.toml"
KEYS = Keys("npps100")
#: How long one case waits for its marker (s): generous, the 2 cores are shared.
WAIT_S = 20.0


@pytest.fixture(scope="module")
def system() -> System:
    return system_of(load_config(str(PLATFORM_TOML)))


@pytest.fixture(scope="module")
def creds(system: System) -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="lzs", dir="/tmp") as d:
        sec.create_credentials(system, Path(d) / "creds")
        yield Path(d) / "creds"


def _identity(creds: Path, role: str, ident: str) -> sec.Identity:
    return sec.load_identity(creds, platform="npps100", role=role, ident=ident)


# --- the two worlds ---------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Case:
    """One forbidden message: who sends it (``sender``), as what (``field`` of its Grant) on
    which key, which receiver would see it, and the marker that follows it."""

    name: str
    sender: str          # session name in the world
    field: str           # "publish" (a put) or "query"
    key: str
    receiver: str        # queue name: "hub", "agent0", "coordinator"
    marker: tuple[str, str]   # ("put" | "query", key)
    grant_user: str      # whose grant the "granted" world extends
    extra: tuple[tuple[str, str, str], ...] = ()   # further (user, field, key) grants needed


CASES = [
    Case("operator-force", "operator", "publish", KEYS.force("unit0"), "agent0",
         ("query", KEYS.setpoint("unit0")), "operator"),
    Case("operator-sensor", "operator", "publish", KEYS.sensor, "agent0",
         ("query", KEYS.setpoint("unit0")), "operator"),
    Case("operator-pose", "operator", "publish", KEYS.pose, "coordinator",
         ("query", KEYS.move), "operator"),
    Case("operator-actuator", "operator", "publish", KEYS.actuator("unit0"), "hub",
         ("query", KEYS.telemetry("sim", "sim")), "operator"),
    Case("operator-reads-signal-log", "operator", "query", KEYS.signal_log("agent", "unit0"),
         "agent0", ("query", KEYS.setpoint("unit0")), "operator"),
    Case("agent0-actuator-of-unit1", "agent0", "publish", KEYS.actuator("unit1"), "hub",
         ("put", KEYS.actuator("unit0")), "agent-unit0"),
    Case("agent0-report-of-unit1", "agent0", "publish", KEYS.report("unit1"), "coordinator",
         ("put", KEYS.report("unit0")), "agent-unit0"),
    # agent0 answering unit1's setpoints (its queryable is declared on unit1's key)
    Case("agent0-answers-unit1-setpoints", "operator", "query", KEYS.setpoint("unit1"),
         "agent0", ("query", KEYS.setpoint("unit0")), "operator",
         extra=(("agent-unit0", "answer", KEYS.setpoint("unit1")),
                ("agent-unit0", "asked", KEYS.setpoint("unit1")))),
    Case("sim-force", "sim", "publish", KEYS.force("unit0"), "agent0",
         ("query", KEYS.setpoint("unit0")), "sim"),
    Case("coordinator-sensor", "coordinator", "publish", KEYS.sensor, "agent0",
         ("put", KEYS.force("unit0")), "coordinator"),
    # every agent reads the one sensor stream; none may write it (the hub's own subscriber
    # stands for the other agents)
    Case("agent0-sensor", "agent0", "publish", KEYS.sensor, "hub",
         ("put", KEYS.actuator("unit0")), "agent-unit0"),
]


def _granted(system: System) -> dict[str, sec.Grant]:
    """The deployed table with every case's forbidden message granted."""
    table = sec.grants(KEYS, system.unit_ids, system.coordinated)
    for c in CASES:
        for user, field, key in ((c.grant_user, c.field, c.key), *c.extra):
            g = table[user]
            table[user] = dataclasses.replace(g, **{field: (*getattr(g, field), key)})
    return table


class World:
    """A hub with one rule table, receivers that log what reaches them, foreign senders."""

    def __init__(self, system: System, creds: Path, table: dict[str, sec.Grant],
                 hub_dir: Path) -> None:
        conf = load_config(str(PLATFORM_TOML))
        self.zc = dataclasses.replace(conf.zenoh, listen=(f"unixsock-stream/{hub_dir}/h.sock",))
        hub_id = _identity(creds, "sim", "sim")
        self.hub = open_session(self.zc, Endpoints(self.zc.listen, ()),
                                security=sec.Security(hub_id, sec.acl_config(table)))
        self.sessions: dict[str, zenoh.Session] = {"hub": self.hub}
        self.queues: dict[str, queue.SimpleQueue[tuple[str, bytes]]] = {}
        self.ents: list[Any] = []
        for name, role, ident in (("operator", "operator", "operator"), ("sim", "sim", "sim"),
                                  ("agent0", "agent", "unit0"),
                                  ("coordinator", "coordinator", "coord")):
            self.sessions[name] = self._client(_identity(creds, role, ident))
        self._listen("hub", [*(KEYS.actuator(u) for u in system.unit_ids), KEYS.sensor],
                     [KEYS.telemetry("sim", "sim")])
        self._listen("agent0", [KEYS.sensor, KEYS.force("unit0")],
                     [KEYS.setpoint("unit0"), KEYS.signal_log("agent", "unit0"),
                      KEYS.setpoint("unit1")])
        self._listen("coordinator", [KEYS.pose, *(KEYS.report(u) for u in system.unit_ids)],
                     [KEYS.move])

    def _client(self, identity: sec.Identity) -> zenoh.Session:
        return open_session(self.zc, Endpoints((), self.zc.listen),
                            security=sec.Security(identity), connect_timeout_s=WAIT_S)

    def _listen(self, name: str, subs: list[str], queryables: list[str]) -> None:
        """Subscribers and queryables of receiver ``name``, all logging to one queue in
        arrival order (direct callbacks: Zenoh's receiving thread, no reordering)."""
        q: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self.queues[name] = q
        s = self.sessions[name]
        for key in subs:
            self.ents.append(s.declare_subscriber(key, direct_callback(
                lambda sample, q=q: q.put((str(sample.key_expr), sample.payload.to_bytes())))))

        def answerer(key: str) -> Callable[[zenoh.Query], None]:
            def answer(query: zenoh.Query) -> None:
                with query:
                    q.put((key, query.payload.to_bytes() if query.payload else b""))
                    query.reply(key, b"{}")
            return answer
        for key in queryables:
            self.ents.append(s.declare_queryable(key, direct_callback(answerer(key))))

    def send(self, sender: str, how: str, key: str, payload: bytes) -> None:
        s = self.sessions[sender]
        if how in ("put", "publish"):
            s.put(key, payload)
        else:   # the query is sent at once; its replies are not needed
            s.get(key, payload=payload, timeout=WAIT_S, handler=zenoh.handlers.Callback(
                lambda _reply: None))

    def arrived(self, case: Case, tag: str) -> bool:
        """Send the case's forbidden message and its marker; True if the receiver saw the
        forbidden one before the marker (a warm-up marker first makes sure the path is up)."""
        q = self.queues[case.receiver]
        how, mkey = case.marker
        self._await(q, lambda: self.send(case.sender, how, mkey, f"{tag}:warm".encode()),
                    f"{tag}:warm".encode())
        forbidden = f"{tag}:forbidden".encode()
        self.send(case.sender, case.field, case.key, forbidden)
        seen = self._await(q, lambda: self.send(case.sender, how, mkey,
                                                f"{tag}:marker".encode()),
                           f"{tag}:marker".encode(), once=True)
        return forbidden in seen

    @staticmethod
    def _await(q: queue.SimpleQueue[tuple[str, bytes]], send: Callable[[], None],
               marker: bytes, once: bool = False) -> list[bytes]:
        """Payloads received up to ``marker`` (sent by ``send``, repeated until it arrives
        unless ``once``)."""
        seen: list[bytes] = []
        end = time.monotonic() + WAIT_S
        send()
        while time.monotonic() < end:
            try:
                _key, payload = q.get(timeout=0.5)
            except queue.Empty:
                if not once:
                    send()
                continue
            seen.append(payload)
            if payload == marker:
                return seen
        raise AssertionError(f"marker {marker!r} never arrived")

    def close(self) -> None:
        for e in self.ents:
            e.undeclare()
        for name, s in self.sessions.items():
            if name != "hub":
                s.close()
        self.hub.close()


@pytest.fixture(scope="module", params=["deployed", "granted"])
def world(request: pytest.FixtureRequest, system: System, creds: Path) -> Iterator[World]:
    table = (sec.grants(KEYS, system.unit_ids, True) if request.param == "deployed"
             else _granted(system))
    with tempfile.TemporaryDirectory(prefix="lzs", dir="/tmp") as d:
        w = World(system, creds, table, Path(d))
        w.variant = request.param  # type: ignore[attr-defined]
        try:
            yield w
        finally:
            w.close()


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_forbidden_message_never_reaches_its_receiver(world: World, case: Case) -> None:
    arrived = world.arrived(case, case.name)
    assert arrived == (world.variant == "granted"), (  # type: ignore[attr-defined]
        f"{case.name}: arrived={arrived} under the {world.variant} table")  # type: ignore[attr-defined]


def test_operator_moves_and_reads_telemetry(world: World) -> None:
    """What the operator may do gets through (the coordinator-credential queryable answers)."""
    replies = list(world.sessions["operator"].get(KEYS.move, payload=b'{"z": "1mm"}',
                                                  timeout=WAIT_S))
    assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == [b"{}"]
    tel = list(world.sessions["operator"].get(KEYS.all_telemetry, timeout=WAIT_S))
    assert [str(r.ok.key_expr) for r in tel if r.ok is not None] == \
        [KEYS.telemetry("sim", "sim")]


# --- authentication ---------------------------------------------------------------------------

def _hub_of(creds: Path, system: System, hub_dir: Path,
            open_mode: bool = False) -> tuple[Any, zenoh.Session]:
    conf = load_config(str(PLATFORM_TOML))
    zc = dataclasses.replace(conf.zenoh, listen=(f"unixsock-stream/{hub_dir}/h.sock",))
    security = sec.OPEN if open_mode else sec.hub_security(_identity(creds, "sim", "sim"),
                                                           system)
    return zc, open_session(zc, Endpoints(zc.listen, ()), security=security)


@pytest.mark.parametrize("who", ["no credentials", "wrong password", "unknown user"])
def test_unauthenticated_client_cannot_connect(system: System, creds: Path, who: str) -> None:
    """Refused within the connect timeout, never a hang."""
    op = _identity(creds, "operator", "operator")
    security = {"no credentials": sec.OPEN,
                "wrong password": sec.Security(dataclasses.replace(op, password="guess")),
                "unknown user": sec.Security(dataclasses.replace(op, user="root"))}[who]
    timeout = 1.5
    with tempfile.TemporaryDirectory(prefix="lzs", dir="/tmp") as d:
        zc, hub = _hub_of(creds, system, Path(d))
        try:
            t0 = time.monotonic()
            with pytest.raises(TransportError, match=r"no Zenoh session to .*hub"):
                open_session(zc, Endpoints((), zc.listen), security=security,
                             connect_timeout_s=timeout)
            assert time.monotonic() - t0 < timeout + 5.0
        finally:
            hub.close()


def test_the_same_anonymous_client_reaches_an_open_hub(system: System, creds: Path) -> None:
    """The counterpart of the refusal above: what refuses it is the authentication."""
    with tempfile.TemporaryDirectory(prefix="lzs", dir="/tmp") as d:
        zc, hub = _hub_of(creds, system, Path(d), open_mode=True)
        try:
            open_session(zc, Endpoints((), zc.listen), security=sec.OPEN,
                         connect_timeout_s=WAIT_S).close()
        finally:
            hub.close()


# --- TLS ---------------------------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_tls_endpoint_checks_the_hub_certificate(system: System, tmp_path: Path) -> None:
    """``credentials --tls-host 127.0.0.1``: the operator reaches the hub over tls/ with the
    CA; without the CA file it cannot (the hub is authenticated)."""
    creds = tmp_path / "creds"
    sec.create_credentials(system, creds, tls_hosts=("127.0.0.1",))
    for f in ("ca.pem", "hub.pem", "hub.key"):
        assert (creds / "sim" / f).is_file()
    assert not (creds / "operator" / "hub.key").exists()
    conf = load_config(str(PLATFORM_TOML))
    ep = f"tls/127.0.0.1:{_free_port()}"
    zc = dataclasses.replace(conf.zenoh, listen=(ep,))
    hub = open_session(zc, Endpoints((ep,), ()),
                       security=sec.hub_security(_identity(creds, "sim", "sim"), system))
    try:
        got = queue.SimpleQueue()  # type: ignore[var-annotated]
        qa = hub.declare_queryable(KEYS.telemetry("sim", "sim"), direct_callback(
            lambda q: (got.put(1), q.reply(q.key_expr, b"{}"), q.drop())))
        op = _identity(creds, "operator", "operator")
        client = open_session(zc, Endpoints((), (ep,)), security=sec.Security(op),
                              connect_timeout_s=WAIT_S)
        replies = list(client.get(KEYS.all_telemetry, timeout=WAIT_S))
        client.close()
        assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == [b"{}"]
        no_ca = tmp_path / "no-ca"
        no_ca.mkdir(mode=0o700)
        (no_ca / "identity.json").write_bytes((creds / "operator" / "identity.json").read_bytes())
        os.chmod(no_ca / "identity.json", 0o600)
        with pytest.raises(UsageError, match=r"needs ca\.pem"):
            open_session(zc, Endpoints((), (ep,)), security=sec.Security(dataclasses.replace(
                op, directory=no_ca)), connect_timeout_s=1.0)
        qa.undeclare()
    finally:
        hub.close()


def test_endpoint_rules_of_each_mode() -> None:
    """Open: loopback only. Secured: plain tcp only on loopback (tls/ elsewhere)."""
    me = sec.Security(sec.Identity("p", "operator", "operator", "operator", "x", Path("/")))
    for ep in ("tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:1",
               "unixsock-stream//tmp/a.sock"):
        sec.check_endpoints(sec.OPEN, [ep])
        sec.check_endpoints(me, [ep])
    for ep in ("tcp/192.0.2.10:7447", "tcp/0.0.0.0:7447", "tls/192.0.2.10:7447"):
        with pytest.raises(UsageError, match="--open: expected loopback"):
            sec.check_endpoints(sec.OPEN, [ep])
    with pytest.raises(UsageError, match="expected a tls/ endpoint"):
        sec.check_endpoints(me, ["tcp/192.0.2.10:7447"])
    sec.check_endpoints(me, ["tls/192.0.2.10:7447", "quic/192.0.2.10:7447"])


# --- the rule table ----------------------------------------------------------------------------

def test_rule_table_gives_each_key_one_writer(system: System) -> None:
    """Each frame key is published by exactly one credential, and each query key is answered
    by exactly one; the operator publishes nothing (references: the key plan in keys.py)."""
    table = sec.grants(KEYS, system.unit_ids, True)
    writers: dict[str, list[str]] = {}
    answerers: dict[str, list[str]] = {}
    for user, g in table.items():
        for k in g.publish:
            writers.setdefault(k, []).append(user)
        for k in g.answer:
            answerers.setdefault(k, []).append(user)
    assert all(len(v) == 1 for v in writers.values()), writers
    assert all(len(v) == 1 for v in answerers.values()), answerers
    assert writers[KEYS.force("unit1")] == ["coordinator"]
    assert writers[KEYS.sensor] == writers[KEYS.pose] == ["sim"]
    readers = sorted(user for user, g in table.items() if KEYS.sensor in g.subscribe)
    assert readers == [sec.user_of("agent", u) for u in system.unit_ids]
    assert writers[KEYS.actuator("unit1")] == ["agent-unit1"]
    assert answerers[KEYS.move] == ["coordinator"]
    assert table["operator"].publish == () and table["operator"].answer == ()
    assert set(table) == {sec.user_of(r, i) for r, i in sec.holders(system)}


def test_security_doc_shows_the_generated_table(system: System) -> None:
    doc = (ROOT / "docs" / "security.md").read_text()
    assert sec.grant_table(sec.grants(KEYS, system.unit_ids, True), KEYS.prefix + "/") in doc


# --- credentials on disk ------------------------------------------------------------------------

def test_credentials_program_writes_private_files_and_prints_no_secret(tmp_path: Path) -> None:
    out = tmp_path / "c"
    proc = subprocess.run(cli_command("credentials", "--config", str(PLATFORM_TOML), "--out",
                                      str(out)), env=child_env(), cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    dirs = sorted(p.name for p in out.iterdir())
    assert dirs == ["agent-unit0", "agent-unit1", "agent-unit2", "coordinator", "operator",
                    "sim"]
    passwords = []
    for d in out.iterdir():
        assert stat.S_IMODE(d.stat().st_mode) == 0o700
        for f in d.iterdir():
            assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
            assert not f.name.startswith(".")       # no temporary file left behind
        passwords.append(json.loads((d / "identity.json").read_text())["password"])
    assert len(set(passwords)) == 6 and all(len(p) >= 43 for p in passwords)  # 256 bits
    assert not any(p in proc.stdout + proc.stderr for p in passwords)
    users = (out / "sim" / "users").read_text().splitlines()
    assert sorted(u.split(":")[0] for u in users) == sorted(dirs)
    assert not (out / "operator" / "users").exists()   # only the hub knows the others
    again = subprocess.run(cli_command("credentials", "--config", str(PLATFORM_TOML), "--out",
                                       str(out)), env=child_env(), cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and again.stderr.count("\n") == 1
    assert "expected a new or empty directory" in again.stderr


def test_identity_is_checked_when_loaded(creds: Path, tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="of platform 'bench'"):
        sec.load_identity(creds, platform="bench", role="operator", ident="operator")
    with pytest.raises(UsageError, match=r"expected .*agent-unit7"):
        sec.load_identity(creds, platform="npps100", role="agent", ident="unit7")
    with pytest.raises(UsageError, match="identity of agent 'unit1'"):
        sec.load_identity(creds / "agent-unit0", platform="npps100", role="agent",
                          ident="unit1")
    loose = tmp_path / "loose"
    loose.mkdir()
    (loose / "identity.json").write_bytes((creds / "operator" / "identity.json").read_bytes())
    os.chmod(loose / "identity.json", 0o644)
    with pytest.raises(UsageError, match="readable by others"):
        sec.load_identity(loose, platform="npps100", role="operator", ident="operator")
    ok = sec.load_identity(creds, platform="npps100", role="operator", ident="operator")
    assert ok.password not in repr(ok)


# --- programs ----------------------------------------------------------------------------------

def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cli_command(*args), env=child_env(), cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def test_programs_need_credentials_or_an_explicit_open_mode() -> None:
    none = _cli("agent", "--config", str(BENCH_TOML), "--unit", "unit0")
    assert none.returncode == 2 and none.stderr.count("\n") == 1
    assert "expected --credentials DIR" in none.stderr and "--open" in none.stderr
    far = _cli("telemetry", "--config", str(BENCH_TOML), "--open", "--zenoh-connect",
               "tcp/192.0.2.10:7447", "--timeout", "1")
    assert far.returncode == 2 and "--open: expected loopback endpoints only" in far.stderr
    assert "OPEN MODE" in far.stderr   # the mode is announced before anything else


def test_secured_launch_by_default(tmp_path: Path) -> None:
    """``launch`` with no credentials makes a private set: an unauthenticated client cannot
    reach it, the operator credential it names is needed (and works as long as it runs)."""
    hub = f"unixsock-stream/{tmp_path}/hub.sock"
    proc = subprocess.Popen(cli_command("launch", "--config", str(BENCH_TOML), "--zenoh-listen",
                                        hub), env=child_env(), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()   # type: ignore[union-attr]
        assert "--credentials " in first, first
        operator = first.rsplit("--credentials ", 1)[1].split(")")[0].strip()
        assert Path(operator).name == "operator" and "lau-launch-" in operator
        assert stat.S_IMODE(Path(operator).parent.parent.stat().st_mode) == 0o700
        for _ in range(60):
            ok = _cli("telemetry", "--config", str(BENCH_TOML), "--zenoh-connect", hub,
                      "--credentials", operator, "--json", "--timeout", "2")
            if ok.returncode == 0 and "sim" in ok.stdout:
                break
        assert ok.returncode == 0, ok.stderr
        t0 = time.monotonic()
        anon = _cli("telemetry", "--config", str(BENCH_TOML), "--zenoh-connect", hub,
                    "--open", "--timeout", "1")
        assert anon.returncode == 1 and anon.stdout == ""
        assert "no Zenoh session" in anon.stderr.splitlines()[-1]
        assert time.monotonic() - t0 < 30.0
    finally:
        _out, err = finish(proc)
    assert proc.returncode == 0, err
    assert not Path(operator).exists()   # the private set ends with the run
