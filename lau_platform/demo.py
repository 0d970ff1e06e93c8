"""``lau-platform demo``: the README's first command (issue 5).

Runs ``platform-lift`` (rest on the O-rings -> z = 2.5 mm) and then ``platform-tilt`` (rx and
ry steps of 50 urad at 2.5 mm) in-process on ``config/npps100_6d.toml`` (or ``--config``),
writes each record (``.npz`` + ``.mat``) and its figures (pose, per-unit force split,
allocation residual) into ``out/demo/`` (or ``--out``) and prints the metrics. The default
durations (7 s + 2.5 s simulated) keep it within a couple of minutes on a loaded 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from lau_platform.errors import UsageError

DEMO_STEPS: tuple[tuple[str, float], ...] = (("platform-lift", 7.0), ("platform-tilt", 2.5))


def add_parser(sub: Any) -> None:
    p = sub.add_parser("demo", help="platform-lift then platform-tilt in-process: records, "
                       "plots and metrics in out/demo/")
    p.add_argument("--config", default="config/npps100_6d.toml", help="platform TOML")
    p.add_argument("--out", default="out/demo", help="output directory (default: out/demo/)")
    p.add_argument("--seed", type=int, help="override meta.seed")
    p.add_argument("--scale", type=float, default=1.0,
                   help="multiply the simulated durations (default 1: 7 s lift, 2.5 s tilt)")
    p.add_argument("--no-plot", action="store_true", help="records and metrics only")
    p.set_defaults(func=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from lau_platform.cli import _fmt, load_bench_config
    from lau_platform.scenarios import RunContext, get

    if not args.scale > 0:
        raise UsageError(f"--scale: expected a positive number, got {args.scale}")
    conf = load_bench_config(args.config, args.seed)
    out = Path(args.out)
    summary: dict[str, Any] = {}
    for name, dur in DEMO_STEPS:
        spec = get(name)
        duration = dur * args.scale
        ctx = RunContext(config=conf, config_path=args.config, seed=conf.meta.seed,
                         duration_s=duration)
        t0 = time.perf_counter()
        result = spec.run(ctx)
        wall = time.perf_counter() - t0
        result.record.meta["duration_s"] = duration
        result.record.meta["metrics"] = result.metrics
        result.record.meta["notes"] = result.notes
        paths = result.record.save(out / name)
        print(f"{name}: {duration:g} s simulated in {wall:.1f} s wall "
              f"({duration / wall:.2f}x real time)")
        for k, v in result.metrics.items():
            print(f"  {k:<32} {_fmt(v)}")
        print("  record: " + ", ".join(str(p) for p in paths))
        if not args.no_plot:
            from lau_platform.plotting import plot_record

            for p in plot_record(paths[0], out):
                print(f"  figure: {p}")
        summary[name] = {"duration_s": duration, "metrics": result.metrics}
    (out / "demo_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"summary: {out / 'demo_summary.json'}")
    return 0
