"""``lau-platform demo``: the README's first command.

Runs ``platform-lift`` (rest on the O-rings -> z = 2.5 mm) and then ``platform-tilt`` (rx and
ry steps of 50 urad at 2.5 mm) in-process on ``config/npps100_6d.toml`` (or ``--config``),
writes each record (``.npz``; with ``--mat`` its MATLAB copy too) and its figures (pose,
per-unit force split, allocation residual) into ``out/demo/`` (or ``--out``) and prints the
metrics. The default durations (7 s + 2.5 s simulated) keep it within a couple of minutes on a
loaded 2-core machine.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from lau_platform.errors import UsageError

DEMO_STEPS: tuple[tuple[str, float], ...] = (("platform-lift", 7.0), ("platform-tilt", 2.5))


def add_parser(sub: Any) -> None:
    """Register ``lau-platform demo``."""
    from lau_platform.cli import examples

    p = sub.add_parser(
        "demo", help="platform-lift then platform-tilt in-process: records, plots and "
        "metrics in out/demo/",
        description="Run platform-lift (rest on the O-rings to z = 2.5 mm) and platform-tilt "
        "(rx and ry steps of 50 urad) in-process, write their records, figures and a summary.",
        epilog=examples("lau-platform demo", "lau-platform demo --scale 0.3 --out /tmp/demo"))
    p.add_argument("--config", metavar="FILE", default="config/npps100_6d.toml",
                   help="platform TOML (default: config/npps100_6d.toml)")
    p.add_argument("--out", default="out/demo", help="output directory (default: out/demo/)")
    p.add_argument("--seed", type=int, help="override meta.seed (default: the config's)")
    p.add_argument("--scale", type=float, default=1.0,
                   help="multiply the simulated durations (default: 1, i.e. 7 s lift and "
                   "2.5 s tilt)")
    p.add_argument("--no-plot", action="store_true", help="records and metrics only")
    p.add_argument("--mat", action="store_true", help="also write each record's MATLAB copy "
                   "(.mat)")
    p.set_defaults(func=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    """``lau-platform demo`` (module doc)."""
    from lau_platform.records import check_output_dir
    from lau_platform.scenarios import RunContext, check_duration, get, run_and_save, write_json
    from lau_platform.system import load_config, resolve_config_path

    if not args.scale > 0:
        raise UsageError(f"--scale: expected a positive number, got {args.scale}")
    config_path = resolve_config_path(args.config)
    conf = load_config(config_path, args.seed)
    durations = [check_duration(dur * args.scale, conf.simulation.ts_s) for _, dur in DEMO_STEPS]
    out = check_output_dir(args.out)
    summary: dict[str, Any] = {}
    for (name, _), duration in zip(DEMO_STEPS, durations, strict=True):
        ctx = RunContext(config=conf, config_path=config_path, seed=conf.meta.seed,
                         duration_s=duration, progress=sys.stderr.isatty())
        summary[name] = run_and_save(get(name), ctx, out, plot=not args.no_plot, mat=args.mat)
    write_json(out / "demo_summary.json", summary)
    print(f"summary: {out / 'demo_summary.json'}")
    return 0
