"""Ending the programs a test started, with every process they started, never waiting forever.

``launch`` and a spawning ``sim`` start their children in sessions of their own (a Ctrl-C in
the terminal reaches the parent, which forwards it in order), so killing the parent's process
group does not reach them, and a child that outlives its parent keeps the parent's stdout pipe
open: ``communicate()`` would then wait for ever. :func:`finish` asks politely (SIGTERM, which
``launch`` forwards), and after ``timeout_s`` kills the whole tree it read from ``/proc``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
from pathlib import Path
from typing import Any

#: How long a program may take to end after SIGTERM before its tree is killed, s (generous:
#: two shared cores, several test sessions at once).
END_TIMEOUT_S = 60.0


def _parents() -> dict[int, int]:
    """pid -> parent pid of every process now (from ``/proc/<pid>/stat``)."""
    out: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:            # ended while we looked
            continue
        # the command name (2nd field) may hold spaces and parentheses: split after its ")"
        out[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    return out


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` now, children before grandchildren."""
    parents = _parents()
    found: list[int] = []
    todo = [pid]
    while todo:
        kids = [c for c, p in parents.items() if p == todo[0]]
        found += kids
        todo = todo[1:] + kids
    return found


def _kill(pids: list[int]) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)


def finish(proc: subprocess.Popen[Any], timeout_s: float = END_TIMEOUT_S,
           sig: int | None = signal.SIGTERM) -> tuple[Any, Any]:
    """End ``proc`` (send ``sig`` unless it has ended already; ``None``: wait for it to end on
    its own) and return its remaining output; after ``timeout_s`` kill it and everything it
    started. Never blocks without a timeout."""
    tree = descendants(proc.pid)
    if sig is not None and proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        _kill([*descendants(proc.pid), *tree, proc.pid])
        return proc.communicate(timeout=timeout_s)


def reap(proc: subprocess.Popen[Any], timeout_s: float = END_TIMEOUT_S) -> None:
    """Cleanup after a test body, whatever happened: a process still running is ended with
    :func:`finish`; the processes a finished one left behind are killed."""
    if proc.poll() is None:
        finish(proc, timeout_s)
    else:
        _kill(descendants(proc.pid))
        with contextlib.suppress(subprocess.TimeoutExpired, ValueError):
            proc.communicate(timeout=timeout_s)
