"""Scenario registry: named experiments that produce a record and a dict of metrics.

Each scenario module registers itself with :func:`scenario`; ``lau-platform scenarios`` lists
them and ``lau-platform run NAME`` runs one. Metrics are documented in ``docs/metrics.md``.

A metric whose window the run did not reach (a ``--duration`` too short for the motion to
settle before its steady-state window) is not computed: the scenario lists it in
:attr:`ScenarioResult.not_computed` with the reason (:func:`withhold`), and the summary and
the printout say so instead of printing a number that means nothing.
"""

from __future__ import annotations

import importlib
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lau_platform.errors import UsageError
from lau_platform.records import Record, check_output_dir, write_atomic

#: Modules that define scenarios; imported on first use of the registry.
SCENARIO_MODULES = ("lau_platform.scenarios.open_loop", "lau_platform.scenarios.closed_loop",
                    "lau_platform.scenarios.platform")


@dataclass(frozen=True)
class RunContext:
    """What a scenario needs to run: validated config, seed, duration and options.

    ``plant_config``, if given, is the config the *simulated plant* is built from, while the
    controllers are built from ``config``: a plant that does not match the controller's model
    (``lau-platform sweep --set-plant``). Scenarios build their plant from :attr:`plant_cfg`.
    """

    config: Any
    config_path: str
    seed: int
    duration_s: float
    progress: bool = False
    options: dict[str, Any] = field(default_factory=dict)
    plant_config: Any = None

    @property
    def plant_cfg(self) -> Any:
        """The config of the simulated plant: ``plant_config``, else ``config``."""
        return self.config if self.plant_config is None else self.plant_config


@dataclass
class ScenarioResult:
    """Outcome of a scenario: its record, its metrics (name -> number, unit in docs) and the
    metrics it could not compute (name -> why)."""

    record: Record
    metrics: dict[str, Any]
    notes: dict[str, Any] = field(default_factory=dict)
    not_computed: dict[str, str] = field(default_factory=dict)


def withhold(metrics: dict[str, Any], names: Any, reason: str) -> dict[str, str]:
    """Remove ``names`` from ``metrics``; returns ``{name: reason}`` for
    :attr:`ScenarioResult.not_computed`."""
    out = {}
    for k in names:
        metrics.pop(k, None)
        out[k] = reason
    return out


@dataclass(frozen=True)
class ScenarioSpec:
    name: str
    summary: str
    default_duration_s: float
    run: Callable[[RunContext], ScenarioResult]
    default_config: str = "config/thesis_bench.toml"


_REGISTRY: dict[str, ScenarioSpec] = {}
_loaded = False


def scenario(
    name: str, summary: str, default_duration_s: float,
    default_config: str = "config/thesis_bench.toml",
) -> Callable[[Callable[[RunContext], ScenarioResult]], Callable[[RunContext], ScenarioResult]]:
    """Decorator registering a scenario function under ``name``."""

    def deco(fn: Callable[[RunContext], ScenarioResult]) -> Callable[[RunContext], ScenarioResult]:
        _REGISTRY[name] = ScenarioSpec(name, summary, default_duration_s, fn, default_config)
        return fn

    return deco


class _NoBar:
    """What :func:`progress_bar` gives when nothing is shown: tqdm's counter without tqdm."""

    def __init__(self) -> None:
        self.n = 0

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def update(self, n: int = 1) -> None:
        self.n += n


def progress_bar(ctx: RunContext, total: int, desc: str) -> Any:
    """A tqdm bar over ``total`` ticks, shown only when ``ctx.progress`` (a terminal); tqdm is
    imported only then."""
    if not ctx.progress:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="tick", leave=False,
                mininterval=0.5)


def run_system(ctx: RunContext, name: str, system: Any, plant: Any, n_ticks: int,
               record: Record, *, tuning: str, setup: Any = None,
               schedule: dict[int, Any] | None = None) -> Any:
    """Run a scenario's system in the lockstep loop (:mod:`lau_platform.runtime`), in this
    process or, with the ``transport`` option ``zenoh``, with every agent and the coordinator
    in its own process (options ``spawn_agents``, ``zenoh_listen`` / ``zenoh_connect``,
    ``credentials`` / ``open`` (docs/security.md), ``realtime``, ``stop``). Returns the
    :class:`~lau_platform.runtime.RunResult`."""
    from lau_platform.runtime import InProcessLink, run

    opts = ctx.options
    if opts.get("transport") == "zenoh":
        from lau_platform.transport.zenoh_link import zenoh_link

        stop = opts.get("stop")
        with zenoh_link(system, tuning=tuning, spawn=opts.get("spawn_agents", True),
                        listen=opts.get("zenoh_listen"), connect=opts.get("zenoh_connect"),
                        stop=stop, credentials=opts.get("credentials"),
                        open_mode=bool(opts.get("open"))) as link:
            return run(system, plant, link, n_ticks, record, setup=setup, schedule=schedule,
                       realtime=bool(opts.get("realtime")), stop=stop)
    with progress_bar(ctx, n_ticks, name) as bar:
        return run(system, plant, InProcessLink(system, tuning), n_ticks, record, setup=setup,
                   schedule=schedule, progress=lambda k: bar.update(k - bar.n))


def require_bench(ctx: RunContext, what: str) -> Any:
    """The context's config if it is a single-LAU bench config, else a one-line UsageError."""
    from lau_platform.params import BenchConfig

    if not isinstance(ctx.config, BenchConfig):
        raise UsageError(f"{what} need a single-LAU bench config (e.g. config/thesis_bench.toml),"
                         f" got a {type(ctx.config).__name__} from {ctx.config_path}")
    return ctx.config


def _load() -> None:
    global _loaded
    if not _loaded:
        for mod in SCENARIO_MODULES:
            importlib.import_module(mod)
        _loaded = True


def all_scenarios() -> list[ScenarioSpec]:
    _load()
    return [_REGISTRY[k] for k in sorted(_REGISTRY)]


def get(name: str) -> ScenarioSpec:
    _load()
    try:
        return _REGISTRY[name]
    except KeyError as exc:
        raise UsageError(
            f"unknown scenario {name!r}; expected one of: " + ", ".join(sorted(_REGISTRY))
        ) from exc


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
                 indent: str = "", mat: bool = False) -> dict[str, Any]:
    """Run a scenario, write its record (+ MATLAB copy, figures), print its metrics; return
    the summary.

    The summary is ``{"scenario", "config", "seed", "duration_s", "metrics"}`` (+ ``notes``,
    ``not_computed``, ``timing``). Wall-clock figures (``record.timing``) go into the summary,
    never into the record, so the same scenario and seed always give the same record file.
    The output directory is checked before the run (:func:`~lau_platform.records.
    check_output_dir`).
    """
    check_output_dir(out)
    t0 = time.perf_counter()
    result = spec.run(ctx)
    wall = time.perf_counter() - t0
    rec = result.record
    rec.meta.setdefault("duration_s", ctx.duration_s)
    rec.meta["metrics"] = {k: v for k, v in result.metrics.items() if k not in rec.timing}
    rec.meta["notes"] = result.notes
    if result.not_computed:
        rec.meta["not_computed"] = result.not_computed
    paths = rec.save(out / spec.name, mat=mat)
    summary: dict[str, Any] = {
        "scenario": spec.name, "config": ctx.config_path, "seed": ctx.seed,
        "duration_s": ctx.duration_s, "metrics": result.metrics,
    }
    if result.notes:
        summary["notes"] = result.notes
    if result.not_computed:
        summary["not_computed"] = result.not_computed
    # Some scenarios (e.g. an adaptive staircase) simulate more or less than --duration.
    simulated = float(result.metrics.get("simulated_s", ctx.duration_s))
    summary["timing"] = {**rec.timing, "wall_s": wall, "simulated_s": simulated}
    if not quiet:
        print(f"{indent}scenario {spec.name}: {simulated:g} s simulated in {wall:.1f} s wall "
              f"({simulated / wall:.2f}x real time)")
        for k, v in result.metrics.items():
            print(f"{indent}  {k:<32} {_fmt(v)}")
        for reason, names in _by_reason(result.not_computed).items():
            print(f"{indent}  not computed ({reason}): {', '.join(names)}")
        print(f"{indent}record: " + ", ".join(str(p) for p in paths))
    if plot:
        from lau_platform.plotting import plot_record

        for p in plot_record(paths[0], out):
            if not quiet:
                print(f"{indent}figure: {p}")
    return summary


def _by_reason(not_computed: dict[str, str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for name, reason in not_computed.items():
        out.setdefault(reason, []).append(name)
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def run_named(name: str, *, config: str | None, seed: int | None, duration: float | None,
              out: Path, plot: bool = False, quiet: bool = False,
              summary_json: str | None = None, options: dict[str, Any] | None = None,
              mat: bool = False) -> dict[str, Any]:
    """``lau-platform run NAME``: load the config (the scenario's own by default), check the
    duration, run, write record, figures and summary; returns the summary."""
    from lau_platform.system import load_config, resolve_config_path

    spec = get(name)
    config_path = resolve_config_path(config or spec.default_config)
    conf = load_config(config_path, seed)
    dur = spec.default_duration_s if duration is None else duration
    check_duration(dur, conf.simulation.ts_s)
    check_output_dir(out)
    if summary_json:
        check_output_dir(Path(summary_json).parent, "--summary-json")
    ctx = RunContext(config=conf, config_path=config_path, seed=conf.meta.seed, duration_s=dur,
                     progress=not quiet and sys.stderr.isatty(), options=dict(options or {}))
    summary = run_and_save(spec, ctx, out, plot=plot, quiet=quiet, mat=mat)
    if summary_json:
        write_json(Path(summary_json), summary)
    return summary


def write_json(path: Path, data: Any) -> None:
    """``data`` as indented JSON, written atomically (a summary next to its records)."""
    write_atomic({path: (json.dumps(data, indent=2) + "\n").encode()})
