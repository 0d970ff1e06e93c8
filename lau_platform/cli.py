"""``lau-platform`` command line.

Sub-commands are contributed by modules listed in :data:`COMMAND_MODULES`; each exposes
``add_parser(subparsers)`` and sets ``func`` on its parser. Errors raised on purpose
(:class:`~lau_platform.errors.LauError`) print one line; bad configuration or usage exits
with code 2, other failures with 1. No traceback is shown for them.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lau_platform import __version__
from lau_platform.errors import ConfigError, LauError, UsageError

#: Modules that contribute further sub-commands (``add_parser(subparsers)``).
COMMAND_MODULES: tuple[str, ...] = ("lau_platform.design", "lau_platform.transport.commands",
                                    "lau_platform.demo")


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors in one line with exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


#: The repository's config folder; default config paths fall back to it when they are not
#: found relative to the working directory (so commands work from any directory).
_REPO_CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"


def resolve_config_path(path: str) -> str:
    """``path`` if it exists; else, for a relative ``config/...`` path, the repository's copy."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return path
    candidate = _REPO_CONFIG_DIR / (p.relative_to("config") if p.parts[:1] == ("config",) else p)
    return str(candidate) if candidate.exists() else path


def override_seed(conf: Any, seed: int | None) -> Any:
    """Return ``conf`` with ``meta.seed`` replaced, validated against the field's own range."""
    if seed is None:
        return conf
    from lau_platform import config as cfg
    from lau_platform.params import MetaConfig

    meta = {f.name: f.metadata for f in dataclasses.fields(MetaConfig)}["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise UsageError(f"--seed: expected an integer, got {seed!r}")
    try:
        cfg.check_range("--seed", float(seed), meta, None)
    except ConfigError as exc:
        raise UsageError(f"--seed: expected an integer in [{meta['lo']:.0f}, "
                         f"{int(meta['hi'])}], got {seed}") from exc
    return cfg.replace_path(conf, "meta.seed", seed)


def load_bench_config(path: str, seed: int | None = None) -> Any:
    """Load and validate a config file (schema chosen by its tables), overriding the seed."""
    from lau_platform import config as cfg
    from lau_platform.params import BenchConfig

    path = resolve_config_path(path)
    data = cfg.read_toml(path)
    schema: Any = BenchConfig
    if "platform" in data or "units" in data:
        try:
            from lau_platform.platform_params import PlatformConfig  # type: ignore[import-not-found]
        except ImportError:  # platform support not installed in this build
            pass
        else:
            from lau_platform.platform_params import resolve_platform_data

            schema = PlatformConfig
            data = resolve_platform_data(data, path)
    return override_seed(cfg.build(schema, data, source=path), seed)


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from lau_platform.scenarios import all_scenarios

    specs = all_scenarios()
    width = max(len(s.name) for s in specs)
    for s in specs:
        print(f"{s.name:<{width}}  {s.summary}")
    return 0


#: Longest simulated duration accepted on the command line (a day).
MAX_DURATION_S = 86400.0


def check_duration(duration: float, ts_s: float) -> float:
    """A finite duration of at least 100 samples and at most a day, or a UsageError."""
    lo = 100 * ts_s
    if not (math.isfinite(duration) and lo <= duration <= MAX_DURATION_S):
        raise UsageError(f"--duration: expected a number of seconds in [{lo:g}, "
                         f"{MAX_DURATION_S:g}] (at least 100 samples), got {duration}")
    return duration


def run_and_save(spec: Any, ctx: Any, out: Path, *, plot: bool = False, quiet: bool = False,
                 indent: str = "") -> dict[str, Any]:
    """Run a scenario, write its record (+ figures), print its metrics; return the summary.

    The summary is ``{"scenario", "config", "seed", "duration_s", "metrics"}`` (+ ``notes``,
    ``timing``). Wall-clock figures (``record.timing``) go into the summary, never into the
    record, so the same scenario and seed always give the same record file.
    """
    t0 = time.perf_counter()
    result = spec.run(ctx)
    wall = time.perf_counter() - t0
    rec = result.record
    rec.meta.setdefault("duration_s", ctx.duration_s)
    rec.meta["metrics"] = {k: v for k, v in result.metrics.items() if k not in rec.timing}
    rec.meta["notes"] = result.notes
    paths = rec.save(out / spec.name)
    summary: dict[str, Any] = {
        "scenario": spec.name, "config": ctx.config_path, "seed": ctx.seed,
        "duration_s": ctx.duration_s, "metrics": result.metrics,
    }
    if result.notes:
        summary["notes"] = result.notes
    # Some scenarios (e.g. an adaptive staircase) simulate more or less than --duration.
    simulated = float(result.metrics.get("simulated_s", ctx.duration_s))
    summary["timing"] = {**rec.timing, "wall_s": wall, "simulated_s": simulated}
    if not quiet:
        print(f"{indent}scenario {spec.name}: {simulated:g} s simulated in {wall:.1f} s wall "
              f"({simulated / wall:.2f}x real time)")
        for k, v in result.metrics.items():
            print(f"{indent}  {k:<32} {_fmt(v)}")
        print(f"{indent}record: " + ", ".join(str(p) for p in paths))
    if plot:
        from lau_platform.plotting import plot_record

        for p in plot_record(paths[0], out):
            if not quiet:
                print(f"{indent}figure: {p}")
    return summary


def _cmd_run(args: argparse.Namespace) -> int:
    from lau_platform.scenarios import RunContext, get

    spec = get(args.scenario)
    config_path = resolve_config_path(args.config or spec.default_config)
    conf = load_bench_config(config_path, args.seed)
    duration = spec.default_duration_s if args.duration is None else args.duration
    check_duration(duration, conf.simulation.ts_s)
    options = {k: v for k, v in vars(args).items() if k.startswith("opt_") and v is not None}
    options = {k.removeprefix("opt_"): v for k, v in options.items()}
    ctx = RunContext(
        config=conf, config_path=config_path, seed=conf.meta.seed, duration_s=duration,
        progress=not args.quiet and sys.stderr.isatty(), options=options,
    )
    summary = run_and_save(spec, ctx, Path(args.out), plot=args.plot, quiet=args.quiet)
    if args.summary_json:
        Path(args.summary_json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    return 0


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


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
