"""Authentication and access control of a platform's Zenoh sessions (docs/security.md).

Topology of a secured run: the simulator (or the hardware I/O process) is the *hub*; every
other process (agents, coordinator, the ``telemetry`` / ``move`` tools) opens a Zenoh *client*
session to it, authenticated by Zenoh's user/password extension. The hub holds the dictionary
of every credential and enforces Zenoh's ``access_control`` with ``default_permission: deny``:
since every message between two processes crosses the hub, both its sender and its receiver
are known by name there, and a message is routed only if the sender's grant allows it in and
the receiver's grant allows it out. Nothing here filters messages itself; Zenoh does.

:func:`grants` is the one rule table, generated from the key plan
(:class:`~lau_platform.transport.keys.Keys`): who may publish, subscribe, query and answer on
which keys. :func:`acl_config` turns it into the Zenoh configuration, :func:`grant_table` into
the table of docs/security.md.

Credentials (:func:`create_credentials`): one directory per credential (``sim``,
``agent-<unit>``, ``coordinator``, ``operator``) with its ``identity.json`` (platform, role,
user name, a random 256-bit password), and for the hub the user dictionary ``users``; with TLS
also the certificate authority ``ca.pem`` everywhere and the hub's ``hub.pem`` / ``hub.key``.
Every file is created 0600 in a 0700 directory and written atomically; no secret is printed or
logged. A process is given its own directory (or the whole set, from which it picks its own).

User/password authentication in Zenoh is a challenge-response: the listener sends a random
64-bit nonce, the connecting side answers with ``HMAC(nonce, password)`` and its user name;
the password itself never crosses the link. It authenticates the connecting side only, and the
link itself is not encrypted: off loopback, use ``tls/`` endpoints (the hub's certificate is
checked against ``ca.pem``; :func:`check_endpoints` refuses plain ``tcp/`` there).
"""

from __future__ import annotations

import contextlib
import hashlib
import ipaddress
import json
import os
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from lau_platform.errors import UsageError
from lau_platform.system import System, system_of
from lau_platform.transport.keys import COORDINATOR_ID, Keys

#: Credential roles: the simulator or hardware I/O (the hub), one agent per unit, the
#: coordinator, and the operator (moves, setpoints, telemetry).
CREDENTIAL_ROLES = ("sim", "agent", "coordinator", "operator")
OPERATOR_ID = "operator"
SIM_ID = "sim"
IDENTITY_FILE = "identity.json"
DICTIONARY_FILE = "users"
CA_FILE = "ca.pem"
HUB_CERT_FILE = "hub.pem"
HUB_KEY_FILE = "hub.key"
#: Version of the identity file layout.
IDENTITY_FORMAT = 1
#: Random bytes per password: 256 bits, beyond any offline search of a captured HMAC.
PASSWORD_BYTES = 32
#: Validity of the generated hub certificate (days): the CA's key is discarded after signing,
#: so renewing means creating new credentials.
CERT_DAYS = 825
#: Hex digits of an endpoint's hash that name its folder in :func:`runtime_dir`.
REGISTRY_NAME_CHARS = 16
_PRIVATE_FILE = 0o600
_PRIVATE_DIR = 0o700


def user_of(role: str, ident: str) -> str:
    """User name (and credential directory name) of a credential: ``sim``, ``agent-unit0``,
    ``coordinator``, ``operator``."""
    if role not in CREDENTIAL_ROLES:
        raise UsageError(f"credential role: expected one of {', '.join(CREDENTIAL_ROLES)}, "
                         f"got {role!r}")
    return f"agent-{ident}" if role == "agent" else role


def holders(system: System) -> list[tuple[str, str]]:
    """``(role, id)`` of every credential a platform needs."""
    out = [("sim", SIM_ID)] + [("agent", u) for u in system.unit_ids]
    if system.coordinated:
        out.append(("coordinator", COORDINATOR_ID))
    return [*out, ("operator", OPERATOR_ID)]


# --- the rule table ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Grant:
    """What one credential may do, as Zenoh key expressions per kind of traffic."""

    publish: tuple[str, ...] = ()    # put frames on these keys
    subscribe: tuple[str, ...] = ()  # receive the frames put on these keys
    query: tuple[str, ...] = ()      # send queries (and receive their replies)
    answer: tuple[str, ...] = ()     # declare queryables and reply on these keys
    asked: tuple[str, ...] = ()      # selectors under which queries reach its queryables
    token: tuple[str, ...] = ()      # hold a liveliness token
    watch: tuple[str, ...] = ()      # see the liveliness tokens of others


def grants(keys: Keys, units: Sequence[str], coordinated: bool) -> dict[str, Grant]:
    """The rule table: user name -> :class:`Grant` (module doc; docs/security.md)."""
    def each(fn: Any) -> tuple[str, ...]:
        return tuple(fn(u) for u in units)

    alive, telemetry = keys.all_alive, keys.all_telemetry
    out = {"sim": Grant(
        publish=(keys.sensor,) + ((keys.pose,) if coordinated else ()),
        subscribe=each(keys.actuator),
        # the simulator also runs the experiment: its schedule's setpoints / moves, and the
        # agents' and coordinator's signal logs for the record
        query=(*each(keys.setpoint), keys.move, telemetry,
               *(keys.signal_log("agent", u) for u in units),
               keys.signal_log("coordinator", COORDINATOR_ID)),
        answer=(keys.telemetry("sim", SIM_ID),), asked=(telemetry,),
        token=(keys.alive("sim", SIM_ID),), watch=(alive,))}
    for u in units:
        out[user_of("agent", u)] = Grant(
            publish=(keys.actuator(u), keys.estimate(u)) + ((keys.report(u),) if coordinated
                                                            else ()),
            # the one sensor stream carries every unit's readings; the agent takes its own
            subscribe=(keys.sensor,) + ((keys.force(u),) if coordinated else ()),
            answer=(keys.setpoint(u), keys.signal_log("agent", u), keys.telemetry("agent", u)),
            asked=(keys.setpoint(u), keys.signal_log("agent", u), telemetry),
            token=(keys.alive("agent", u),), watch=(alive,))
    if coordinated:
        own = ("coordinator", COORDINATOR_ID)
        out["coordinator"] = Grant(
            publish=each(keys.force), subscribe=(keys.pose, *each(keys.report)),
            answer=(keys.move, keys.signal_log(*own), keys.telemetry(*own)),
            asked=(keys.move, keys.signal_log(*own), telemetry),
            token=(keys.alive(*own),), watch=(alive,))
    # the operator reads, besides telemetry, the monitoring streams (a client's live view);
    # it writes no frame
    out["operator"] = Grant(subscribe=(*each(keys.estimate), *((keys.pose,) if coordinated
                                                               else ())),
                            query=(keys.move, *each(keys.setpoint), telemetry), watch=(alive,))
    return out


#: Zenoh ACL (flow, messages) per field of :class:`Grant`. A sender must also see the
#: receivers' declarations (publisher matching, write-side filtering), hence the egress
#: ``declare_subscriber`` / ``declare_queryable`` of publish and query.
_ACL_OF: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = {
    "publish": (("ingress", ("put",)), ("egress", ("declare_subscriber",))),
    "subscribe": (("ingress", ("declare_subscriber",)), ("egress", ("put",))),
    "query": (("ingress", ("query",)), ("egress", ("reply", "declare_queryable"))),
    "answer": (("ingress", ("declare_queryable", "reply")),),
    "asked": (("egress", ("query",)),),
    "token": (("ingress", ("liveliness_token",)),),
    "watch": (("ingress", ("declare_liveliness_subscriber", "liveliness_query")),
              ("egress", ("liveliness_token",))),
}


def acl_config(table: Mapping[str, Grant]) -> dict[str, Any]:
    """Zenoh ``access_control`` configuration of a rule table: deny by default, one subject
    (user name) and one policy per credential, allow rules only."""
    rules: list[dict[str, Any]] = []
    policies = []
    for user, grant in table.items():
        ids = []
        for f in fields(Grant):
            key_exprs = list(getattr(grant, f.name))
            for flow, messages in _ACL_OF[f.name] if key_exprs else ():
                ids.append(f"{user}/{f.name}/{flow}")
                rules.append({"id": ids[-1], "permission": "allow", "flows": [flow],
                              "messages": list(messages), "key_exprs": key_exprs})
        if ids:
            policies.append({"id": user, "rules": ids, "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": user, "usernames": [user]} for user in table],
            "policies": policies}


def grant_table(table: Mapping[str, Grant], prefix: str = "") -> str:
    """The rule table as Markdown, keys shown without ``prefix`` (docs/security.md shows it;
    a test keeps them equal)."""
    lines = ["| credential | " + " | ".join(f.name for f in fields(Grant)) + " |",
             "|---" * (1 + len(fields(Grant))) + "|"]
    for user, grant in table.items():
        cells = ["<br>".join(f"`{k.removeprefix(prefix)}`" for k in getattr(grant, f.name))
                 or "—" for f in fields(Grant)]
        lines.append(f"| {user} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# --- credentials on disk ----------------------------------------------------------------------

@dataclass(frozen=True)
class Identity:
    """One credential, loaded: who a process is and the files its session needs."""

    platform: str
    role: str
    ident: str
    user: str
    password: str = field(repr=False)
    directory: Path

    def file(self, name: str) -> Path | None:
        """Path of one of the credential's files if it has it (users, ca.pem, hub.pem, ...)."""
        p = self.directory / name
        return p if p.is_file() else None


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, created 0600 (never readable by others)."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, _PRIVATE_FILE)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def create_credentials(system: System, out: str | Path,
                       tls_hosts: Sequence[str] = ()) -> list[Path]:
    """Write every credential of ``system`` under ``out`` (module doc); returns the credential
    directories. ``out`` must not exist or be empty. With ``tls_hosts`` (names or addresses the
    hub is reached at) also a CA and the hub's TLS certificate."""
    dest = Path(out)
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
        raise UsageError(f"--out: expected a new or empty directory, got {str(dest)!r} (new "
                         "credentials replace old ones on every machine: use a new directory)")
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        _write_set(system, staging, tls_hosts)
        if dest.exists():
            dest.rmdir()   # empty: checked above
        os.replace(staging, dest)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return [dest / user_of(r, i) for r, i in holders(system)]


def _write_set(system: System, root: Path, tls_hosts: Sequence[str]) -> None:
    os.chmod(root, _PRIVATE_DIR)
    people = holders(system)
    passwords = {user_of(r, i): secrets.token_urlsafe(PASSWORD_BYTES) for r, i in people}
    tls = _tls_files(system.platform, tls_hosts) if tls_hosts else {}
    for role, ident in people:
        user = user_of(role, ident)
        d = root / user
        d.mkdir(mode=_PRIVATE_DIR)
        doc = {"format": IDENTITY_FORMAT, "platform": system.platform, "role": role,
               "id": ident, "user": user, "password": passwords[user]}
        _write_private(d / IDENTITY_FILE, json.dumps(doc, indent=1).encode())
        if tls:
            _write_private(d / CA_FILE, tls[CA_FILE])
        if role == "sim":
            _write_private(d / DICTIONARY_FILE, "".join(
                f"{u}:{p}\n" for u, p in passwords.items()).encode())
            for name in (HUB_CERT_FILE, HUB_KEY_FILE) if tls else ():
                _write_private(d / name, tls[name])


def _tls_files(platform: str, hosts: Sequence[str]) -> dict[str, bytes]:
    """A CA certificate and the hub's key and certificate for ``hosts`` (openssl; the CA's
    key is discarded)."""
    if shutil.which("openssl") is None:
        raise UsageError("--tls-host: expected the openssl command on PATH, found none")
    san = ",".join(_san(h) for h in hosts)
    with tempfile.TemporaryDirectory(prefix="lau-tls-") as tmp:
        t = Path(tmp)
        (t / "ext.cnf").write_text(f"subjectAltName={san}\nbasicConstraints=CA:FALSE\n"
                                   "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n")
        ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
        steps = [
            ["req", "-x509", *ec, "-keyout", "ca.key", "-out", CA_FILE, "-days",
             str(CERT_DAYS), "-subj", f"/CN=lau-{platform}-ca"],
            ["req", *ec, "-keyout", HUB_KEY_FILE, "-out", "hub.csr", "-subj",
             f"/CN=lau-{platform}-hub"],
            ["x509", "-req", "-in", "hub.csr", "-CA", CA_FILE, "-CAkey", "ca.key",
             "-CAcreateserial", "-out", HUB_CERT_FILE, "-days", str(CERT_DAYS), "-extfile",
             "ext.cnf"]]
        for step in steps:
            done = subprocess.run(["openssl", *step], cwd=t, capture_output=True, check=False)
            if done.returncode:
                last = done.stderr.decode(errors="replace").strip().splitlines()[-1:]
                raise UsageError(f"--tls-host: openssl {step[0]} failed: {' '.join(last)}")
        return {n: (t / n).read_bytes() for n in (CA_FILE, HUB_CERT_FILE, HUB_KEY_FILE)}


def _san(host: str) -> str:
    try:
        return f"IP:{ipaddress.ip_address(host)}"
    except ValueError:
        pass
    if not host or not all(c.isalnum() or c in ".-" for c in host):
        raise UsageError(f"--tls-host: expected a host name or address, got {host!r}")
    return f"DNS:{host}"


def load_identity(path: str | Path, *, platform: str | None, role: str,
                  ident: str) -> Identity:
    """The credential of ``role``/``ident`` from its directory or from a whole set (then its
    own subdirectory); UsageError saying what is wrong (missing, readable by others, for
    another platform or role). ``platform`` None: any (the credential names its own)."""
    user = user_of(role, ident)
    base = Path(path)
    d = base if (base / IDENTITY_FILE).is_file() else base / user
    f = d / IDENTITY_FILE
    if not f.is_file():
        raise UsageError(f"--credentials: expected {base / IDENTITY_FILE} or "
                         f"{base / user / IDENTITY_FILE} (lau-platform credentials), found none")
    _check_private(f)
    try:
        doc = json.loads(f.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise UsageError(f"--credentials: {f} is not a readable identity file") from exc
    got = {k: doc.get(k) for k in ("format", "platform", "role", "id", "user")} \
        if isinstance(doc, dict) else {}
    want = {"format": IDENTITY_FORMAT, "platform": platform or got.get("platform"),
            "role": role, "id": ident, "user": user}
    if (got != want or not isinstance(got["platform"], str)
            or not isinstance(doc.get("password"), str) or not doc["password"]):
        shown = {k: got.get(k) for k in ("platform", "role", "id")}
        raise UsageError(f"--credentials: expected the identity of {role} {ident!r} of platform "
                         f"{platform or 'any'!r} in {f}, got {shown}")
    identity = Identity(got["platform"], role, ident, user, doc["password"], d)
    for name in (DICTIONARY_FILE, HUB_KEY_FILE):
        p = identity.file(name)
        if p is not None:
            _check_private(p)
    if role == "sim" and identity.file(DICTIONARY_FILE) is None:
        raise UsageError(f"--credentials: expected the user dictionary {d / DICTIONARY_FILE} "
                         "next to the simulator's identity, found none")
    return identity


def _check_private(path: Path) -> None:
    mode = path.stat().st_mode & 0o777
    if mode & 0o077:
        raise UsageError(f"--credentials: {path} is readable by others (mode {mode:04o}): "
                         f"expected 0600 (chmod 600 {path})")


# --- what a session applies -------------------------------------------------------------------

@dataclass(frozen=True)
class Security:
    """How a process's session is secured: its identity (None: open mode) and, for the hub,
    the access-control configuration it enforces."""

    identity: Identity | None
    acl: Mapping[str, Any] | None = None

    @property
    def is_open(self) -> bool:
        return self.identity is None


#: The open mode: no authentication, no access control (a loopback bench only).
OPEN = Security(None)


def hub_security(identity: Identity, system: System) -> Security:
    """The hub's security: its identity and the ACL of ``system``'s rule table."""
    if identity.role != "sim":
        raise UsageError(f"--credentials: the hub needs the simulator's credential, got "
                         f"{identity.role}'s")
    table = grants(Keys(system.platform), system.unit_ids, system.coordinated)
    return Security(identity, acl_config(table))


def credentials_path(conf: Any, config_path: str | None,
                     explicit: str | Path | None) -> Path | None:
    """Where a program finds its credentials: ``--credentials`` (relative to the working
    directory), else the config's ``zenoh.credentials`` (relative to the config file), else
    None."""
    if explicit:
        return Path(explicit)
    key = conf.zenoh.credentials
    if not key:
        return None
    p = Path(key)
    if not p.is_absolute() and config_path and not config_path.endswith(".json"):
        p = Path(config_path).resolve().parent / p
    return p


def process_security(conf: Any, role: str, ident: str, *,
                     credentials: str | Path | None = None, config_path: str | None = None,
                     open_mode: bool = False, hub: bool = False) -> Security:
    """The security of one process of role ``role``/``ident``, as every program chooses it:
    :data:`OPEN` with ``open_mode`` (loopback only, checked when the session opens), else its
    credential from ``credentials`` or the config's ``zenoh.credentials``
    (:func:`credentials_path`); the hub also gets the platform's ACL. UsageError if neither
    or both are given."""
    if open_mode:
        if credentials:
            raise UsageError("expected --credentials DIR or --open, got both")
        return OPEN
    path = credentials_path(conf, config_path, credentials)
    if path is None:
        raise UsageError(no_credentials_message())
    identity = load_identity(path, platform=conf.meta.platform, role=role, ident=ident)
    return hub_security(identity, system_of(conf)) if hub else Security(identity)


def client_security(conf: Any | None = None, credentials_dir: str | Path | None = None, *,
                    config_path: str | None = None, open_mode: bool = False,
                    endpoints: Sequence[str] = ()) -> Security:
    """The security of an operator client, found as the ``telemetry`` / ``move`` programs
    find it (and :mod:`lau_platform.client`): :data:`OPEN` with ``open_mode``; else the
    operator's folder in ``credentials_dir`` (a whole set or the ``operator`` folder), else in
    the config's ``zenoh.credentials`` (relative to ``config_path``'s folder), else the one a
    ``launch`` of this user left for one of ``endpoints`` (:func:`find_registered`); else no
    credential (:data:`OPEN`: only an open hub accepts the session). The credential must be
    ``conf``'s platform's, if ``conf`` is given. For
    :func:`lau_platform.transport.session.open_client_session`::

        sec = client_security(conf, "creds")
        session = open_client_session(conf.zenoh, sec, timeout_s=2.0)
    """
    if open_mode:
        if credentials_dir:
            raise UsageError("expected --credentials DIR or --open, got both")
        return OPEN
    path = (credentials_path(conf, config_path, credentials_dir) if conf is not None
            else Path(credentials_dir) if credentials_dir else None)
    if path is None:
        path = find_registered(endpoints)
    if path is None:
        return OPEN
    return Security(load_identity(path, platform=conf.meta.platform if conf is not None
                                  else None, role="operator", ident=OPERATOR_ID))


def no_credentials_message() -> str:
    return ("expected --credentials DIR (made by 'lau-platform credentials', or the config's "
            "zenoh.credentials) or --open (loopback bench only), got neither")


# --- the credential of a running launch --------------------------------------------------------

def runtime_dir() -> Path:
    """The user's private folder where a ``launch`` leaves its operator credential for the
    clients of the same user: ``$XDG_RUNTIME_DIR/lau-platform``, else
    ``~/.local/state/lau-platform/run``."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    return (Path(base) / "lau-platform" if base
            else Path.home() / ".local" / "state" / "lau-platform" / "run")


def connectable(ep: str) -> str:
    """An endpoint a client can connect to for a listen endpoint (0.0.0.0 -> loopback)."""
    return ep.replace("tcp/0.0.0.0:", "tcp/127.0.0.1:").replace("tcp/[::]:", "tcp/[::1]:")


def registered_path(endpoint: str) -> Path:
    """Where the operator credential of the launch listening on ``endpoint`` is left (one
    folder per endpoint, as a client names it: 0.0.0.0 is reached at 127.0.0.1)."""
    digest = hashlib.sha256(connectable(endpoint).encode()).hexdigest()[:REGISTRY_NAME_CHARS]
    return runtime_dir() / digest


def register_operator(root: Path, endpoints: Iterable[str]) -> list[Path]:
    """Copy the operator's folder of the set ``root`` to :func:`registered_path` of each
    endpoint (files 0600, folders 0700, written atomically); the folders, for
    :func:`unregister`. Nothing is left where the folder is not the user's own."""
    base = runtime_dir()
    base.mkdir(mode=_PRIVATE_DIR, parents=True, exist_ok=True)
    if not _owned_private(base):
        return []
    out = []
    src = root / user_of("operator", OPERATOR_ID)
    for ep in endpoints:
        dest = registered_path(ep)
        shutil.rmtree(dest, ignore_errors=True)   # a launch that died left it
        dest.mkdir(mode=_PRIVATE_DIR)
        for f in sorted(src.iterdir()):
            _write_private(dest / f.name, f.read_bytes())
        out.append(dest)
    return out


def unregister(paths: Iterable[Path], root: Path) -> None:
    """Remove what :func:`register_operator` left from the set ``root``, unless another
    launch has replaced it since."""
    mine = (root / user_of("operator", OPERATOR_ID) / IDENTITY_FILE).read_bytes()
    for p in paths:
        with contextlib.suppress(OSError):
            if (p / IDENTITY_FILE).read_bytes() == mine:
                shutil.rmtree(p, ignore_errors=True)


def find_registered(endpoints: Iterable[str]) -> Path | None:
    """The operator credential a launch of this user left for one of ``endpoints``, if any
    (only from the user's own private folder)."""
    base = runtime_dir()
    if not base.is_dir() or not _owned_private(base):
        return None
    for ep in endpoints:
        p = registered_path(ep)
        if (p / IDENTITY_FILE).is_file():
            return p
    return None


def _owned_private(path: Path) -> bool:
    st = path.stat()
    return st.st_uid == os.getuid() and not st.st_mode & 0o077


# --- endpoints --------------------------------------------------------------------------------

def is_loopback(endpoint: str) -> bool:
    """True for a unix socket or an endpoint on a loopback address (127/8, ::1, localhost)."""
    if endpoint.startswith("unixsock-stream/"):
        return True
    host = endpoint.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_endpoints(security: Security, endpoints: Iterable[str]) -> None:
    """Refuse what a mode cannot protect: any non-loopback endpoint in the open mode, and a
    plain ``tcp/`` one off loopback when secured (credentials and frames would cross in the
    clear and the hub would not be authenticated: use ``tls/``)."""
    for ep in endpoints:
        if is_loopback(ep):
            continue
        if security.is_open:
            raise UsageError(f"--open: expected loopback endpoints only (127.0.0.1, ::1, "
                             f"unixsock-stream), got {ep!r}")
        if ep.startswith("tcp/"):
            raise UsageError(f"endpoint {ep!r} is not loopback: expected a tls/ endpoint there "
                             "(credentials made with --tls-host) so that the link is "
                             "encrypted and the hub authenticated")


# --- runs that start their own processes ------------------------------------------------------

@dataclass(frozen=True)
class RunSecurity:
    """Security of a run that starts its processes itself (``launch``, a spawning simulator):
    the hub's, and what each child is told (its own credential folder, or ``--open``)."""

    hub: Security
    root: Path | None   # the credentials set given to children; None in the open mode

    def child_args(self, role: str, ident: str) -> list[str]:
        """Command-line arguments that give child ``role``/``ident`` its security."""
        if self.root is None:
            return ["--open"]
        return ["--credentials", str(self.root / user_of(role, ident))]


def run_security(system: System, workdir: str | Path, credentials: str | Path | None = None,
                 *, open_mode: bool = False, children: bool = True) -> RunSecurity:
    """The security of a run (:class:`RunSecurity`): open, or the credentials set
    ``credentials``, or (none given) a fresh set in ``workdir`` (a private temporary folder
    that ends with the run). With ``children`` every credential of the set is checked before
    anything starts; without, only the simulator's is needed."""
    if open_mode:
        return RunSecurity(OPEN, None)
    if credentials is None:
        if not children:
            raise UsageError(no_credentials_message())
        root = create_credentials(system, Path(workdir) / "credentials")[0].parent
    else:
        root = Path(credentials)
    hub = load_identity(root, platform=system.platform, role="sim", ident=SIM_ID)
    if not children:
        return RunSecurity(hub_security(hub, system), None)
    for role, ident in holders(system):
        load_identity(root / user_of(role, ident), platform=system.platform, role=role,
                      ident=ident)
    return RunSecurity(hub_security(hub, system), root)
