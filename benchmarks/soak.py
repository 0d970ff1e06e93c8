"""Soak of the distributed 3-unit platform under ``lau-platform launch``, for docs/faults.md and
docs/performance.md (one command).

    PYTHONPATH=$PWD python benchmarks/soak.py [--minutes 10] [--seed 20261215]
        [--fuzz-rate 50] [--telemetry-rate 2] [--save FILE.npz]

``lau-platform launch --config config/npps100_6d.toml`` in its default, secured mode (a private
credential set; the hub on a unix socket in a fresh temporary folder), free running. This
script, as the operator (the credential launch registered), moves the platform to z = 2.5 mm
and then, for ``--minutes`` of wall time:

* watches the POSE stream (what the operator may subscribe to: the measured pose);
* asks ``lau/<platform>/**/telemetry`` ``--telemetry-rate`` times a second;
* fuzzes at ``--fuzz-rate`` messages a second (the payloads of ``fuzz_platform.messages``,
  seeded): frames on every process's keys and malformed move, setpoint, log and telemetry
  queries, from the operator's session (the hub's access control must drop what it may not
  write) and, once a minute, a session without credentials (it must be refused);
* at 30 % of the time kills agent unit0 with SIGKILL, at 60 % the coordinator (launch
  restarts both); after the coordinator's restart the platform is moved to 2.5 mm again;
* samples the resident memory of launch and every process it started every 10 s.

At the end launch must still run and exit 0 on SIGTERM. Printed: the RSS series (first, max,
last per process), the pose band outside the kill/retake episodes (``EPISODE_S`` after each
kill) and inside them (the lift from the O-ring at the start excluded: the band counts
from the first pose inside it), telemetry answers and latencies, the rejection counters, what launch
reported. Exit code 1 if a check fails. Every process it started is ended at the end, on
errors too.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from fuzz_platform import messages  # noqa: E402

from lau_platform.errors import LauError  # noqa: E402
from lau_platform.system import load_config, system_of  # noqa: E402
from lau_platform.transport import codec  # noqa: E402
from lau_platform.transport import security as sec  # noqa: E402
from lau_platform.transport.keys import Keys  # noqa: E402
from lau_platform.transport.requests import query_telemetry, send_move  # noqa: E402
from lau_platform.transport.session import open_client_session  # noqa: E402
from tests.subprocesses import descendants, finish  # noqa: E402

CONFIG = "config/npps100_6d.toml"
Z_OP_MM = 2.5
#: After a kill, the pose may leave its band for this long (wall s): the unit out of service
#: or the coordinator's hold, the restart, the retake.
EPISODE_S = 60.0
#: Band of the measured pose outside the episodes (interferometer noise included).
Z_BAND_NM = 100.0
TILT_BAND_NRAD = 1000.0
RSS_EVERY_S = 10.0
START_TIMEOUT_S = 180.0
MOVE_TIMEOUT_S = 10.0


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except OSError:
        return []


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def processes(launch_pid: int) -> dict[str, int]:
    """name -> pid of launch and the programs it runs (sim, agent/unitN, coordinator)."""
    out = {"launch": launch_pid}
    for pid in descendants(launch_pid):
        argv = _cmdline(pid)
        if "lau_platform.cli" not in argv and not any(a.endswith("lau-platform") for a in argv):
            continue
        if "sim" in argv:
            out["sim"] = pid
        elif "coordinator" in argv:
            out["coordinator"] = pid
        elif "agent" in argv and "--unit" in argv:
            out[f"agent/{argv[argv.index('--unit') + 1]}"] = pid
    return out


class Soak:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.conf = load_config(CONFIG)
        self.system = system_of(self.conf)
        self.keys = Keys(self.conf.meta.platform)
        self.poses: list[tuple[float, int, float, float, float]] = []   # wall, tick, z, rx, ry
        self.rss: dict[str, list[tuple[float, int]]] = {}
        self.tel_lat: list[float] = []
        self.tel_missing = 0
        self.tel_last: dict[str, dict[str, Any]] = {}
        self.events: list[tuple[float, str]] = []
        self.fuzz = {"put": 0, "get": 0, "accepted": 0, "refused_replies": 0}
        self.unauth = {"tried": 0, "refused": 0}
        self.failures: list[str] = []
        self.stop = threading.Event()
        self.t0 = 0.0

    # --- threads ------------------------------------------------------------------------------
    def on_pose(self, sample: zenoh.Sample) -> None:
        with contextlib.suppress(LauError):
            tick, (z, rx, ry) = codec.decode_pose(sample.payload.to_bytes())
            self.poses.append((time.monotonic() - self.t0, tick, z * 1e9, rx * 1e9, ry * 1e9))

    def telemetry_loop(self, session: zenoh.Session) -> None:
        period = 1.0 / self.args.telemetry_rate
        while not self.stop.wait(period):
            t = time.monotonic()
            try:
                rows = query_telemetry(session, self.keys.all_telemetry, 5.0)
            except Exception as exc:     # counted, the soak goes on
                self.failures.append(f"telemetry query failed: {exc!r}")
                continue
            self.tel_lat.append(time.monotonic() - t)
            got = {f"{r['role']}/{r['id']}": r for r in rows}
            if len(got) < self.system.n + 2:
                self.tel_missing += 1
            self.tel_last.update(got)

    def fuzz_loop(self, session: zenoh.Session, endpoint: str) -> None:
        rng = np.random.default_rng(self.args.seed)
        pubs: dict[str, Any] = {}
        period = 1.0 / self.args.fuzz_rate
        kinds = ("sim", "agent", "coordinator")
        due = time.monotonic()
        last_unauth = time.monotonic()
        i = 0
        while not self.stop.is_set():
            kind = kinds[i % 3]
            i += 1
            tick = self.poses[-1][1] if self.poses else 0
            for op, key, payload in messages(kind, 10, 5, rng, self.keys,
                                             list(self.system.unit_ids), tick,
                                             self.system.ratio):
                if op == "put":
                    if key not in pubs:
                        pubs[key] = session.declare_publisher(key)
                    pubs[key].put(payload)
                else:
                    session.get(key, payload=payload, timeout=2.0,
                                handler=zenoh.handlers.Callback(self._on_fuzz_reply(key)))
                self.fuzz[op] += 1
                due += period
                wait = due - time.monotonic()
                if wait > 0 and self.stop.wait(wait):
                    break
            if time.monotonic() - last_unauth > 60.0:
                last_unauth = time.monotonic()
                self.try_unauthenticated(endpoint)
        for pub in pubs.values():
            pub.undeclare()

    def _on_fuzz_reply(self, key: str) -> Any:
        def cb(reply: Any) -> None:
            if reply.ok is None:
                self.fuzz["refused_replies"] += 1
            elif "telemetry" not in key:
                self.fuzz["accepted"] += 1
        return cb

    def try_unauthenticated(self, endpoint: str) -> None:
        self.unauth["tried"] += 1
        try:
            s = open_client_session(self.conf.zenoh, sec.OPEN, timeout_s=2.0,
                                    connect=[endpoint])
        except Exception:   # refused, as it must be
            self.unauth["refused"] += 1
            return
        s.close()

    # --- the run ------------------------------------------------------------------------------
    def sample_rss(self, procs: dict[str, int]) -> None:
        now = time.monotonic() - self.t0
        for name, pid in procs.items():
            kb = _rss_kb(pid)
            if kb is not None:
                self.rss.setdefault(name, []).append((now, kb))

    def move_to_op(self, session: zenoh.Session, deadline_s: float) -> None:
        end = time.monotonic() + deadline_s
        while True:
            try:
                send_move(session, self.keys, {"z": f"{Z_OP_MM}mm", "rx": "0urad",
                                               "ry": "0urad"}, MOVE_TIMEOUT_S)
                return
            except LauError as exc:
                if time.monotonic() > end:
                    raise RuntimeError(f"no move accepted: {exc}") from exc
                time.sleep(1.0)

    def kill(self, procs_of: Any, name: str) -> int:
        pid = procs_of().get(name)
        if pid is None:
            raise RuntimeError(f"no process {name} to kill")
        os.kill(pid, signal.SIGKILL)
        self.events.append((time.monotonic() - self.t0, f"kill -9 {name} (pid {pid})"))
        return pid

    def wait_restarted(self, procs_of: Any, name: str, old: int, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            pid = procs_of().get(name)
            if pid is not None and pid != old:
                self.events.append((time.monotonic() - self.t0, f"{name} restarted (pid {pid})"))
                return
            time.sleep(0.2)
        self.failures.append(f"{name} not restarted within {timeout_s:g} s")

    def run(self) -> int:
        with tempfile.TemporaryDirectory(prefix="lsk", dir="/tmp") as d:
            endpoint = f"unixsock-stream/{d}/hub.sock"
            err_path = Path(d) / "launch.err"
            with open(err_path, "w") as err:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "lau_platform.cli", "launch", "--config", CONFIG,
                     "--zenoh-listen", endpoint, "--seed", str(self.conf.meta.seed)],
                    cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True,
                    env={**os.environ, "PYTHONPATH": str(ROOT)})
            try:
                code = self._drive(proc, endpoint)
            finally:
                if proc.poll() is None:
                    finish(proc, 60.0)
                for pid in descendants(proc.pid):
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGKILL)
                launch_err = err_path.read_text()
        print("launch stderr (supervision lines):")
        for line in launch_err.splitlines():
            if line.startswith("launch:"):
                print("  " + line)
        return code

    def _drive(self, proc: subprocess.Popen[str], endpoint: str) -> int:
        args = self.args
        assert proc.stdout is not None
        first = _readline(proc, START_TIMEOUT_S)
        m = re.search(r"--credentials (\S+?)\)?$", first.strip())
        if m is None:
            raise RuntimeError(f"launch's first line names no credentials: {first!r}")
        creds = m.group(1)
        security = sec.client_security(self.conf, creds)
        session = open_client_session(self.conf.zenoh, security, timeout_s=30.0,
                                      connect=[endpoint])
        # the fuzzer's own session: a session's subscriber also gets its own puts, and the
        # pose watched must be the simulator's
        fuzzer = open_client_session(self.conf.zenoh, security, timeout_s=30.0,
                                     connect=[endpoint])
        try:
            self.t0 = time.monotonic()
            sub = session.declare_subscriber(self.keys.pose, zenoh.handlers.Callback(
                self.on_pose))
            self.move_to_op(session, START_TIMEOUT_S)
            self.events.append((time.monotonic() - self.t0, "moved to 2.5 mm"))

            def procs_of() -> dict[str, int]:
                return processes(proc.pid)

            threads = [threading.Thread(target=self.telemetry_loop, args=(session,),
                                        daemon=True),
                       threading.Thread(target=self.fuzz_loop, args=(fuzzer, endpoint),
                                        daemon=True)]
            for th in threads:
                th.start()
            total = args.minutes * 60.0
            start = time.monotonic()
            plan = [(0.3 * total, "agent/unit0"), (0.6 * total, "coordinator")]
            next_rss = 0.0
            while True:
                el = time.monotonic() - start
                if el >= total:
                    break
                if proc.poll() is not None:
                    self.failures.append(f"launch ended early with code {proc.returncode}")
                    break
                if el >= next_rss:
                    self.sample_rss(procs_of())
                    next_rss += RSS_EVERY_S
                if plan and el >= plan[0][0]:
                    _, name = plan.pop(0)
                    old = self.kill(procs_of, name)
                    self.wait_restarted(procs_of, name, old, 120.0)
                    if name == "coordinator":
                        self.move_to_op(session, 120.0)
                        self.events.append((time.monotonic() - self.t0,
                                            "moved to 2.5 mm again"))
                time.sleep(0.5)
            self.sample_rss(procs_of())
            self.stop.set()
            for th in threads:
                th.join(30.0)
            sub.undeclare()
        finally:
            self.stop.set()
            fuzzer.close()
            session.close()
        running = proc.poll() is None
        if not running:
            self.failures.append(f"launch not running at the end (code {proc.returncode})")
        out, _ = finish(proc, 120.0)
        if proc.returncode != 0:
            self.failures.append(f"launch exited {proc.returncode} on SIGTERM")
        self.report(out, running, proc.returncode)
        return 1 if self.failures else 0

    def report(self, launch_out: str, running: bool, code: int | None) -> None:
        args = self.args
        print(f"soak {args.minutes:g} min, seed {args.seed}: launch running at the end "
              f"{running}, exit code on SIGTERM {code}")
        for t, what in self.events:
            print(f"  {t:7.1f} s  {what}")
        print("| process | RSS first MB | RSS max MB | RSS last MB | samples |")
        print("|---|---|---|---|---|")
        for name, series in sorted(self.rss.items()):
            kb = [v for _, v in series]
            print(f"| {name} | {kb[0] / 1024:.1f} | {max(kb) / 1024:.1f} | "
                  f"{kb[-1] / 1024:.1f} | {len(kb)} |")
        p = np.array(self.poses, dtype=float).reshape(-1, 5)
        kills = [t for t, what in self.events if what.startswith("kill")]
        # the lift from the O-ring to 2.5 mm ends when z is first inside its band
        inside = np.flatnonzero(np.abs(p[:, 2] - Z_OP_MM * 1e6) < Z_BAND_NM)
        lifted = p[inside[0], 0] if inside.size else np.inf
        if inside.size:
            print(f"lift to 2.5 mm: z inside +-{Z_BAND_NM:g} nm after {lifted:.1f} s wall "
                  f"({(p[inside[0], 1] - p[0, 1]) * self.system.ts_s:.2f} s simulated)")
        settled = p[:, 0] >= lifted
        episode = np.zeros(len(p), dtype=bool)
        for t in kills:
            episode |= (p[:, 0] >= t) & (p[:, 0] < t + EPISODE_S)
        for label, sel in (("outside the episodes", settled & ~episode),
                           ("inside the episodes", settled & episode)):
            if not sel.any():
                continue
            z = p[sel, 2] - Z_OP_MM * 1e6
            tilt = np.abs(p[sel, 3:]).max()
            print(f"pose {label}: {int(sel.sum())} poses, z {z.min():+.1f} .. {z.max():+.1f} "
                  f"nm, std {z.std():.1f} nm, max |rx|, |ry| {tilt:.0f} nrad")
            if label.startswith("outside") and (np.abs(z).max() >= Z_BAND_NM
                                                or tilt >= TILT_BAND_NRAD):
                self.failures.append(f"pose left its band {label}")
        if len(p):
            print(f"poses seen {len(p)}, simulated {p[-1, 1] * self.system.ts_s:.1f} s in "
                  f"{p[-1, 0] - p[0, 0]:.0f} s wall (RTF "
                  f"{(p[-1, 1] - p[0, 1]) * self.system.ts_s / (p[-1, 0] - p[0, 0]):.3f})")
        lat = np.array(self.tel_lat) * 1e3
        if lat.size:
            print(f"telemetry: {lat.size} queries, p50 {np.percentile(lat, 50):.1f} ms, p99 "
                  f"{np.percentile(lat, 99):.1f} ms, max {lat.max():.0f} ms, "
                  f"{self.tel_missing} with a process missing")
        print(f"fuzz: {self.fuzz['put']} frames, {self.fuzz['get']} queries, "
              f"{self.fuzz['refused_replies']} error replies, {self.fuzz['accepted']} accepted; "
              f"sessions without credentials {self.unauth['refused']} of "
              f"{self.unauth['tried']} refused")
        if self.fuzz["accepted"]:
            self.failures.append("a fuzz query was accepted")
        if self.unauth["refused"] != self.unauth["tried"]:
            self.failures.append("a session without credentials was accepted")
        for name, t in sorted(self.tel_last.items()):
            c = t.get("counters", {})
            print(f"  {name}: state {t.get('state')}, rejected {c.get('rejected')} "
                  f"{c.get('rejected_by_kind')}, misses {c.get('deadline_misses')}")
        for line in launch_out.splitlines():
            print("launch stdout: " + line)
        if self.args.save:
            np.savez(self.args.save, poses=p, telemetry_latency_s=np.array(self.tel_lat),
                     **{f"rss_{n.replace('/', '_')}": np.array(v, dtype=float)
                        for n, v in self.rss.items()})
        print("FAILED: " + "; ".join(self.failures) if self.failures else "OK")


def _readline(proc: subprocess.Popen[str], timeout_s: float) -> str:
    """launch's first stdout line, or RuntimeError after ``timeout_s``."""
    got: list[str] = []
    assert proc.stdout is not None
    th = threading.Thread(target=lambda: got.append(proc.stdout.readline()  # type: ignore
                                                    ), daemon=True)
    th.start()
    th.join(timeout_s)
    if not got or not got[0]:
        raise RuntimeError(f"launch said nothing within {timeout_s:g} s (code {proc.poll()})")
    return got[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="wall minutes of the soak")
    ap.add_argument("--seed", type=int, default=20261215, help="seed of the fuzz payloads")
    ap.add_argument("--fuzz-rate", type=float, default=50.0, help="fuzz messages per s")
    ap.add_argument("--telemetry-rate", type=float, default=2.0, help="telemetry queries per s")
    ap.add_argument("--save", metavar="FILE", help="also write the pose and RSS series (.npz)")
    args = ap.parse_args(argv)
    return Soak(args).run()


if __name__ == "__main__":
    sys.exit(main())
