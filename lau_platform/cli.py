"""The lau-platform command line.

Sub-commands are contributed by the modules in ``COMMAND_MODULES``; each has
``add_parser(subparsers)`` and sets ``func`` on its parser. Building the parser imports
nothing heavy (no numpy, scipy or Zenoh), so ``--help`` and ``--version`` answer at once: a
command imports what it needs when it runs (:func:`lazy`).

Every error is one line on stderr, ``lau-platform: error: ...``, without a traceback. Exit
codes: 2 for bad input (arguments, configuration, input files), 1 for a failure while running
(no process answered, a record could not be written, ...), 130 when interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from lau_platform import __version__
from lau_platform.errors import ConfigError, LauError, RecordError, UsageError

PROG = "lau-platform"
#: Exit status after Ctrl-C: 128 + SIGINT, as a shell reports it.
EXIT_INTERRUPTED = 130

#: Modules that contribute further sub-commands (``add_parser(subparsers)``); each must be
#: cheap to import (heavy imports inside the command functions).
COMMAND_MODULES: tuple[str, ...] = ("lau_platform.programs", "lau_platform.demo",
                                    "lau_platform.sweep")

#: A value that argparse would take for an option: a minus sign followed by a digit or a
#: decimal point and a digit (``-10urad``, ``-.5mm``).
_NEGATIVE_VALUE_RE = re.compile(r"^-\.?\d")


class _Formatter(argparse.HelpFormatter):
    """Descriptions wrapped to the terminal, example lines (:func:`examples`) verbatim."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if text.startswith(_EXAMPLES_HEAD):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


class _Parser(argparse.ArgumentParser):
    """argparse with the command line's one error format (exit code 2) and verbatim
    examples in the epilog."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        command = self.prog.removeprefix(PROG).strip()
        where = f"{command}: " if command else ""
        self.exit(2, f"{PROG}: error: {where}{message} (see '{self.prog} --help')\n")


def lazy(module: str, name: str) -> Callable[[argparse.Namespace], int]:
    """A command function that imports ``module`` only when the command runs."""

    def run(args: argparse.Namespace) -> int:
        return int(getattr(importlib.import_module(module), name)(args) or 0)

    return run


_EXAMPLES_HEAD = "example"


def examples(*lines: str) -> str:
    """An epilog of example command lines (printed as they are, one per line)."""
    return _EXAMPLES_HEAD + ("s" if len(lines) > 1 else "") + ":\n" + "\n".join(
        f"  {line}" for line in lines)


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--ry -10urad`` as ``--ry=-10urad``: argparse would read ``-10urad`` as an option.

    Only a ``--long`` option directly followed by a negative value is joined; no command of
    this program takes a positional argument that starts with a minus sign.
    """
    out: list[str] = []
    tokens = list(argv)
    i = 0
    while i < len(tokens):
        tok = tokens[i]
        if (tok.startswith("--") and "=" not in tok and i + 1 < len(tokens)
                and _NEGATIVE_VALUE_RE.match(tokens[i + 1])):
            out.append(f"{tok}={tokens[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


# ----------------------------------------------------------------------------- commands
def _cmd_scenarios(args: argparse.Namespace) -> int:
    from lau_platform.scenarios import all_scenarios

    specs = all_scenarios()
    width = max(len(s.name) for s in specs)
    for s in specs:
        print(f"{s.name:<{width}}  {s.summary}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from lau_platform.scenarios import run_named

    options = {k.removeprefix("opt_"): v for k, v in vars(args).items()
               if k.startswith("opt_") and v is not None}
    if options.get("transport") != "zenoh" and ("zenoh_listen" in options
                                                  or "zenoh_connect" in options):
        raise UsageError("--zenoh-listen / --zenoh-connect: expected with --transport zenoh")
    run_named(args.scenario, config=args.config, seed=args.seed, duration=args.duration,
              out=Path(args.out), plot=args.plot, quiet=args.quiet,
              summary_json=args.summary_json, options=options, mat=args.mat)
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from lau_platform.plotting import plot_record

    rec = Path(args.record)
    if rec.suffix != ".npz" or not rec.is_file():
        raise UsageError(f"record: expected an existing .npz record written by 'run', "
                         f"got {args.record!r}")
    out = Path(args.out) if args.out else rec.parent
    try:
        paths = plot_record(args.record, out)
    except RecordError as exc:   # an unreadable or foreign file given as input
        raise UsageError(str(exc)) from exc
    for p in paths:
        print(p)
    return 0


def _cmd_mat(args: argparse.Namespace) -> int:
    from lau_platform.records import check_output_dir, mat_copy, write_atomic

    rec = Path(args.record)
    if rec.suffix != ".npz" or not rec.is_file():
        raise UsageError(f"record: expected an existing .npz record written by 'run', "
                         f"got {args.record!r}")
    if args.out is not None and Path(args.out).suffix != ".mat":
        raise UsageError(f"--out: expected a file name ending in .mat, got {args.out!r}")
    target = rec.with_suffix(".mat") if args.out is None else Path(args.out)
    check_output_dir(target.parent, "--out")
    try:
        data = mat_copy(rec)
    except RecordError as exc:   # an unreadable or foreign file given as input
        raise UsageError(str(exc)) from exc
    write_atomic({target: data})
    print(target)
    return 0


def _add_run(sub: Any) -> None:
    p = sub.add_parser(
        "run", help="run a scenario in-process and write its record and metrics",
        description="Run a scenario and write its record (out/<scenario>.npz; with --mat its "
        "MATLAB copy too), print its metrics (docs/metrics.md).",
        epilog=examples("lau-platform run mm-step --tuning thesis --duration 6",
                        "lau-platform run platform-hold --duration 5 --out out/hold"))
    p.add_argument("scenario", help="scenario name; 'lau-platform scenarios' lists them")
    p.add_argument("--config", metavar="FILE", help="TOML config (default: the scenario's own, "
                   "config/thesis_bench.toml or config/npps100_6d.toml)")
    p.add_argument("--seed", type=int, help="override meta.seed (default: the config's)")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the "
                   "scenario's, see 'lau-platform scenarios')")
    p.add_argument("--out", default="out", help="output directory (default: out/)")
    p.add_argument("--summary-json", metavar="FILE", help="also write the summary as JSON")
    p.add_argument("--plot", action="store_true", help="also write the thesis figures (PNG)")
    p.add_argument("--mat", action="store_true", help="also write the record's MATLAB copy "
                   "(out/<scenario>.mat)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.add_argument("--tuning", dest="opt_tuning", choices=("thesis", "improved"),
                   help="closed-loop bench scenarios: thesis (the published parameters) or "
                   "improved (default: the config's control.default_tuning, improved in "
                   "config/thesis_bench.toml); platform scenarios run improved")
    p.add_argument("--transport", dest="opt_transport", choices=("inprocess", "zenoh"),
                   help="inprocess (default) or zenoh: every agent and the coordinator in "
                   "its own process, the same record bit for bit")
    p.add_argument("--zenoh-listen", dest="opt_zenoh_listen", action="append",
                   metavar="ENDPOINT", help="--transport zenoh: listen on ENDPOINT instead of "
                   "the config's zenoh.listen (repeatable)")
    p.add_argument("--zenoh-connect", dest="opt_zenoh_connect", action="append",
                   metavar="ENDPOINT", help="--transport zenoh: connect to ENDPOINT instead of "
                   "the config's zenoh.connect (repeatable)")
    p.set_defaults(func=_cmd_run)


def _add_design(sub: Any) -> None:
    p = sub.add_parser(
        "design", help="print the derived control design next to the thesis",
        description="Derive every gain and filter of one tuning from its design parameters "
        "and print it next to the numbers printed in the thesis (flag '!!': > 1 % apart).",
        epilog=examples("lau-platform design", "lau-platform design --tuning improved --json"))
    p.add_argument("--config", metavar="FILE", default="config/thesis_bench.toml",
                   help="bench TOML (default: config/thesis_bench.toml)")
    p.add_argument("--tuning", choices=("thesis", "improved"), default="thesis",
                   help="tuning to derive (default: thesis, the one the printed numbers "
                   "are for)")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.set_defaults(func=lazy("lau_platform.design", "cmd_design"))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG, description="Controller, simulator and distributed runtime for "
        "nanopositioning stages lifted by LAUs (docs/architecture.md).",
        epilog=examples("lau-platform scenarios", "lau-platform run mm-step",
                        "lau-platform demo",
                        "lau-platform launch --config config/npps100_6d.toml",
                        "lau-platform COMMAND --help"))
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser,
                                metavar="COMMAND")

    p = sub.add_parser("scenarios", help="list the scenarios, one line each",
                       description="List the scenarios 'run' knows, one line each.",
                       epilog=examples("lau-platform scenarios"))
    p.set_defaults(func=_cmd_scenarios)
    _add_run(sub)
    p = sub.add_parser("plot", help="write the thesis figures (PNG) of a record",
                       description="Write the figures of a record written by 'run' (needs "
                       "the plot extra: matplotlib).",
                       epilog=examples("lau-platform plot out/mm-step.npz"))
    p.add_argument("record", help="record .npz written by 'run'")
    p.add_argument("--out", help="output directory (default: beside the record)")
    p.set_defaults(func=_cmd_plot)
    p = sub.add_parser("mat", help="write the MATLAB copy (.mat) of a record",
                       description="Write the MATLAB v5 copy of a record written by 'run': "
                       "the same signals bit for bit, with units and metadata in 'units' and "
                       "'meta_json'.",
                       epilog=examples("lau-platform mat out/mm-step.npz"))
    p.add_argument("record", help="record .npz written by 'run'")
    p.add_argument("--out", metavar="FILE", help="output file (default: beside the record, "
                   ".mat)")
    p.set_defaults(func=_cmd_mat)
    _add_design(sub)
    for mod in COMMAND_MODULES:
        importlib.import_module(mod).add_parser(sub)
    return parser


def _os_message(exc: OSError) -> str:
    if exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    try:
        return int(args.func(args) or 0)
    except (ConfigError, UsageError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except LauError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"{PROG}: error: {_os_message(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
