"""``lau-platform`` command line.

Sub-commands are contributed by modules listed in :data:`COMMAND_MODULES`; each exposes
``add_parser(subparsers)`` and sets ``func`` on its parser. Errors raised on purpose
(:class:`~lau_platform.errors.LauError`) print one line; bad configuration or usage exits
with code 2, other failures with 1. No traceback is shown for them.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from pathlib import Path

from lau_platform import __version__
from lau_platform.errors import ConfigError, LauError, UsageError

#: Modules that contribute further sub-commands (``add_parser(subparsers)``).
COMMAND_MODULES: tuple[str, ...] = ("lau_platform.design", "lau_platform.programs",
                                    "lau_platform.demo", "lau_platform.sweep")


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors in one line with exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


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
    run_named(args.scenario, config=args.config, seed=args.seed, duration=args.duration,
              out=Path(args.out), plot=args.plot, quiet=args.quiet,
              summary_json=args.summary_json, options=options)
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from lau_platform.plotting import plot_record

    rec = Path(args.record)
    if rec.suffix != ".npz" or not rec.is_file():
        raise UsageError(f"record: expected an existing .npz record written by 'run', "
                         f"got {args.record!r}")
    out = Path(args.out) if args.out else Path(args.record).parent
    for p in plot_record(args.record, out):
        print(p)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="lau-platform", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"lau-platform {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("scenarios", help="list the scenarios, one line each")
    p.set_defaults(func=_cmd_scenarios)

    p = sub.add_parser("run", help="run a scenario in-process and write record + summary")
    p.add_argument("scenario")
    p.add_argument("--config", help="TOML config (default: the scenario's own)")
    p.add_argument("--seed", type=int, help="override meta.seed")
    p.add_argument("--duration", type=float, help="simulated seconds (default: scenario's)")
    p.add_argument("--out", default="out", help="output directory (default: out/)")
    p.add_argument("--summary-json", help="write the summary JSON here")
    p.add_argument("--plot", action="store_true", help="also write the thesis figures as PNG")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.add_argument("--tuning", dest="opt_tuning", choices=("thesis", "improved"),
                   help="closed-loop tuning (closed-loop scenarios)")
    p.add_argument("--transport", dest="opt_transport", choices=("inprocess", "zenoh"),
                   help="run in-process (default) or distributed over Zenoh")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("plot", help="write the thesis figures (PNG) of a record")
    p.add_argument("record", help="record .npz written by 'run'")
    p.add_argument("--out", help="output directory (default: beside the record)")
    p.set_defaults(func=_cmd_plot)

    for mod in COMMAND_MODULES:
        importlib.import_module(mod).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ConfigError, UsageError) as exc:
        print(f"lau-platform: error: {exc}", file=sys.stderr)
        return 2
    except LauError as exc:
        print(f"lau-platform: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("lau-platform: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
