"""``lau-platform sweep``: Monte Carlo runs of one scenario over seeds and parameter variations.

Every run is one scenario run in-process (:func:`lau_platform.scenarios.get`), in a pool of
worker processes (``--jobs``, a ``forkserver`` context: a worker inherits no threads or
sessions of the parent). The runs are the seeds ``seed0, seed0 + 1, ...`` (``--seeds N``,
``seed0`` = the config's ``meta.seed`` unless ``--seed0``) times every combination of the
override values:

* ``--set KEY=VALUE`` changes the config of the controller *and* the plant;
* ``--set-plant KEY=VALUE`` changes the *simulated plant* only: the agents are built from the
  config as given (plus ``--set``), the plant from the perturbed one (``RunContext.plant_config``)
  -- a bench that does not match the controller's model.

``VALUE`` is a TOML value (``3``, ``2.5e-3``, ``true``, ``[1, 2]``; a bare word is a string);
``KEY*=FACTOR`` multiplies the configured number. Giving the same key several times makes those
values variations. Every override is validated with the config schema: a bad key or value is a
one-line :class:`~lau_platform.errors.ConfigError` naming the key (exit code 2).

Outputs (``--out``, default ``out/sweep``): ``<scenario>.csv`` (one row per run: ``seed``, the
override values, every numeric metric; list metrics as ``name[i]``), ``<scenario>_summary.csv``
and the printed summary (per variation: mean, std and worst of each metric over the seeds) and
``<scenario>_hist.png`` (one histogram panel per metric, ``--hist``; the ``plot`` extra).
Wall-clock metrics (``RunContext`` timing, e.g. QP solve times) are left out: the same config
and seed give the same row.

"Worst" of a metric (:func:`worst_index`): the value farthest from its reference -- zero, or
the target in :data:`TARGETS` -- keeping its sign (max |x| for errors, offsets, currents,
peak-to-peak and std); for the metrics in :data:`HIGHER_IS_BETTER` the smallest value. A run
where a metric could not be computed (NaN, e.g. never settled) is its worst.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lau_platform import config as cfglib
from lau_platform.errors import ConfigError, UsageError

#: Metrics with a target other than zero (nm-steps: the commanded step sizes).
TARGETS: dict[str, float] = {"step100_measured_nm": 100.0, "step10_measured_nm": 10.0}
#: Metrics where more is better: their worst is the minimum.
HIGHER_IS_BETTER: frozenset[str] = frozenset({"min_gap_to_stop_mm", "fraction_inside_loop",
                                              "n_valid_points", "n_stationary_points"})
#: Most histogram panels drawn by default (all metrics that vary, in order, up to this).
MAX_DEFAULT_PANELS = 12
#: Process start method of the workers (no inherited threads, unlike fork).
START_METHOD = "forkserver"


@dataclass(frozen=True)
class Override:
    """One ``--set`` / ``--set-plant`` argument."""

    key: str             # dotted config key
    text: str            # VALUE (or FACTOR) as given
    plant_only: bool     # --set-plant
    relative: bool       # KEY*=FACTOR

    @property
    def column(self) -> str:
        """CSV column: the key, ``plant:``-prefixed for plant-only overrides."""
        return ("plant:" if self.plant_only else "") + self.key

    @property
    def label(self) -> str:
        return f"{self.column}{'*=' if self.relative else '='}{self.text}"


def parse_override(arg: str, plant_only: bool) -> Override:
    """``KEY=VALUE`` or ``KEY*=FACTOR`` -> :class:`Override` (UsageError if neither)."""
    flag = "--set-plant" if plant_only else "--set"
    key, sep, text = arg.partition("=")
    relative = key.endswith("*")
    key = key.removesuffix("*").strip()
    if not sep or not key or not text.strip():
        raise UsageError(f"{flag}: expected KEY=VALUE or KEY*=FACTOR, got {arg!r}")
    return Override(key, text.strip(), plant_only, relative)


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text       # a bare word: a string (e.g. a choice such as "thesis")


def _set_in(data: dict[str, Any], ov: Override, source: str) -> None:
    """Set ``ov`` in the plain-data config ``data`` (a relative override scales the value)."""
    *tables, leaf = ov.key.split(".")
    node: Any = data
    for i, name in enumerate(tables):
        node = node.get(name) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            raise ConfigError(".".join(tables[:i + 1]), "a table of the config", node, source)
    if ov.relative:
        cur = node.get(leaf)
        factor = _parse_value(ov.text)
        if isinstance(cur, bool) or not isinstance(cur, int | float):
            raise ConfigError(ov.key, "a numeric key for KEY*=FACTOR", cur, source)
        if isinstance(factor, bool) or not isinstance(factor, int | float):
            raise ConfigError(ov.key, "a numeric FACTOR", ov.text, source)
        value = cur * factor
        node[leaf] = int(value) if isinstance(cur, int) and float(value).is_integer() else value
    else:
        node[leaf] = _parse_value(ov.text)


def apply_overrides(cfg: Any, overrides: Sequence[Override], source: str) -> Any:
    """``cfg`` with ``overrides`` applied, rebuilt and validated by the config schema
    (errors name ``source``, the option, and the key)."""
    if not overrides:
        return cfg
    data = cfglib.to_dict(cfg)
    for ov in overrides:
        _set_in(data, ov, source)
    return cfglib.build(type(cfg), data, source=source)


def set_value(cfg: Any, key: str) -> Any:
    """The value of dotted ``key`` in ``cfg`` (what a CSV column shows)."""
    node = cfg
    for name in key.split("."):
        node = getattr(node, name)
    return list(node) if isinstance(node, tuple) else node


# ------------------------------------------------------------------------------- the runs
@dataclass(frozen=True)
class Job:
    """One run: a scenario on a config (controllers) and a plant config, with one seed."""

    index: int
    scenario: str
    config: Any
    plant_config: Any
    config_path: str
    seed: int
    duration_s: float
    options: tuple[tuple[str, Any], ...]
    values: tuple[tuple[str, Any], ...]      # (column, value) of the overrides


def plan(scenario: str, base: Any, config_path: str, seeds: Sequence[int], duration_s: float,
         overrides: Sequence[Override], options: dict[str, Any]) -> list[Job]:
    """Every run of a sweep: each combination of override values (same key given several
    times = variations; keys in first-seen order), each seed. Validates every config."""
    from lau_platform.system import override_seed

    by_key: dict[tuple[str, bool], list[Override]] = {}
    for ov in overrides:
        by_key.setdefault((ov.key, ov.plant_only), []).append(ov)
    jobs: list[Job] = []
    for combo in itertools.product(*by_key.values()):
        shared = [o for o in combo if not o.plant_only]
        cfg = apply_overrides(base, shared, "--set")
        plant = apply_overrides(cfg, [o for o in combo if o.plant_only], "--set-plant")
        values = tuple((o.column, set_value(cfg if not o.plant_only else plant, o.key))
                       for o in combo)
        for seed in seeds:
            jobs.append(Job(len(jobs), scenario, override_seed(cfg, seed),
                            override_seed(plant, seed), config_path, seed, duration_s,
                            tuple(sorted(options.items())), values))
    return jobs


def numeric_metrics(metrics: dict[str, Any], skip: Iterable[str] = ()) -> dict[str, float]:
    """The numeric metrics (bools as 0/1, lists as ``name[i]``), minus ``skip``."""
    out: dict[str, float] = {}
    skipped = set(skip)
    for name, v in metrics.items():
        if name in skipped:
            continue
        if isinstance(v, bool | int | float):
            out[name] = float(v)
        elif isinstance(v, list | tuple) and all(isinstance(x, bool | int | float) for x in v):
            out.update({f"{name}[{i}]": float(x) for i, x in enumerate(v)})
    return out


def run_job(job: Job) -> tuple[int, dict[str, float], float]:
    """Run one job in this process: ``(index, numeric metrics, wall seconds)``."""
    from lau_platform.scenarios import RunContext, get

    ctx = RunContext(config=job.config, config_path=job.config_path, seed=job.seed,
                     duration_s=job.duration_s, options=dict(job.options),
                     plant_config=job.plant_config)
    t0 = time.perf_counter()
    result = get(job.scenario).run(ctx)
    wall = time.perf_counter() - t0
    # Wall-clock figures live in the record's timing: never in the (deterministic) table.
    return job.index, numeric_metrics(result.metrics, result.record.timing), wall


def run_jobs(jobs: Sequence[Job], n_jobs: int, progress: bool = False
             ) -> list[tuple[dict[str, float], float]]:
    """Run ``jobs`` (``n_jobs`` worker processes; 1: in this process) with a progress bar;
    results in job order."""
    from tqdm import tqdm

    results: list[tuple[dict[str, float], float] | None] = [None] * len(jobs)
    with tqdm(total=len(jobs), desc="sweep", unit="run", disable=not progress,
              leave=False) as bar:
        if n_jobs == 1:
            for job in jobs:
                i, m, wall = run_job(job)
                results[i] = (m, wall)
                bar.update(1)
        else:
            # here, not at the top: every command's parser imports this module
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            ctx = multiprocessing.get_context(START_METHOD)
            with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx) as pool:
                for fut in as_completed([pool.submit(run_job, job) for job in jobs]):
                    i, m, wall = fut.result()
                    results[i] = (m, wall)
                    bar.update(1)
    return [r for r in results if r is not None]


def table(jobs: Sequence[Job], results: Sequence[tuple[dict[str, float], float]]
          ) -> tuple[list[str], list[dict[str, Any]]]:
    """(columns, rows) of the sweep table: seed, override values, metrics (union, in order)."""
    metric_cols: dict[str, None] = {}
    for m, _ in results:
        metric_cols.update(dict.fromkeys(m))
    set_cols = [c for c, _ in jobs[0].values] if jobs else []
    rows = []
    for job, (m, _) in zip(jobs, results, strict=True):
        row: dict[str, Any] = {"seed": job.seed, **dict(job.values)}
        row.update({k: m.get(k, math.nan) for k in metric_cols})
        rows.append(row)
    return ["seed", *set_cols, *metric_cols], rows


# --------------------------------------------------------------------------------- summary
def worst_index(name: str, values: Sequence[float]) -> int:
    """Index of the worst of ``values`` for metric ``name`` (module doc)."""
    for i, v in enumerate(values):
        if math.isnan(v):
            return i
    if name in HIGHER_IS_BETTER:
        return min(range(len(values)), key=lambda i: values[i])
    ref = TARGETS.get(name, 0.0)
    return max(range(len(values)), key=lambda i: abs(values[i] - ref))


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return math.nan, math.nan
    mean = math.fsum(finite) / len(finite)
    var = math.fsum((v - mean) ** 2 for v in finite) / len(finite)
    return mean, math.sqrt(var)


def summarise(columns: Sequence[str], rows: Sequence[dict[str, Any]], n_set: int
              ) -> list[dict[str, Any]]:
    """Per variation (rows with equal override values) and metric: mean, std (population,
    of the finite values), worst and the seed that gave it."""
    set_cols = list(columns[1:1 + n_set])
    metric_cols = list(columns[1 + n_set:])
    groups: dict[tuple[str, ...], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(str(row[c]) for c in set_cols), []).append(row)
    out = []
    for key, members in groups.items():
        for name in metric_cols:
            vals = [float(r[name]) for r in members]
            mean, std = _mean_std(vals)
            w = worst_index(name, vals)
            out.append({**dict(zip(set_cols, key, strict=True)), "metric": name, "n": len(vals),
                        "mean": mean, "std": std, "worst": vals[w],
                        "worst_seed": members[w]["seed"]})
    return out


def write_csv(path: Path, columns: Sequence[str], rows: Iterable[dict[str, Any]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), lineterminator="\n")
        w.writeheader()
        for row in rows:
            w.writerow({k: _cell(v) for k, v in row.items()})
    return path


def _cell(v: Any) -> Any:
    return repr(v) if isinstance(v, float) else v


def print_summary(summary: Sequence[dict[str, Any]], set_cols: Sequence[str],
                  out: Callable[[str], None] = print) -> None:
    """The summary as text: one block per variation."""
    current: tuple[str, ...] | None = None
    for s in summary:
        key = tuple(str(s[c]) for c in set_cols)
        if key != current:
            current = key
            head = ", ".join(f"{c}={v}" for c, v in zip(set_cols, key, strict=True))
            out(f"[{head or 'as configured'}] {s['n']} runs")
            out(f"  {'metric':<30} {'mean':>12} {'std':>12} {'worst':>12}  seed")
        out(f"  {s['metric']:<30} {s['mean']:>12.5g} {s['std']:>12.4g} {s['worst']:>12.5g}  "
            f"{s['worst_seed']}")


def plot_histograms(path: Path, rows: Sequence[dict[str, Any]], set_cols: Sequence[str],
                    metrics: Sequence[str]) -> Path:
    """One histogram panel per metric; one series per variation."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise UsageError("the histogram needs matplotlib: pip install 'lau_platform[plot]' "
                         "(or --no-plot)") from exc
    n = len(metrics)
    ncol = min(3, n)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), dpi=100,
                             squeeze=False)
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        label = ", ".join(f"{c}={row[c]}" for c in set_cols) or "as configured"
        groups.setdefault(label, []).append(row)
    try:
        for ax, name in zip(axes.flat, metrics, strict=False):
            series = {label: [float(r[name]) for r in members if math.isfinite(float(r[name]))]
                      for label, members in groups.items()}
            edges = _bin_edges([v for vals in series.values() for v in vals])
            for label, vals in series.items():
                ax.hist(vals, bins=edges, alpha=0.6, label=label)
            ax.set_title(name, fontsize=9)
            ax.locator_params(axis="x", nbins=4)
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        fig.tight_layout()
        if len(groups) > 1:
            handles, labels = axes.flat[0].get_legend_handles_labels()
            fig.legend(handles, labels, loc="lower center", fontsize=7,
                       bbox_to_anchor=(0.5, 1.0), ncol=min(2, len(groups)))
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def _bin_edges(values: Sequence[float]) -> list[float]:
    """Common bin edges of one panel: about sqrt(n) bins (5 to 30) over the values' range,
    one bin of width 1e-9 |x| (or 1) around them if they are all equal."""
    if not values:
        return [0.0, 1.0]
    lo, hi = min(values), max(values)
    if hi <= lo:
        half = 0.5 * (abs(lo) * 1e-9 or 1.0)
        return [lo - half, lo + half]
    n = max(5, min(30, round(math.sqrt(len(values)))))
    return [lo + (hi - lo) * i / n for i in range(n + 1)]


def default_panels(columns: Sequence[str], rows: Sequence[dict[str, Any]], n_set: int
                   ) -> list[str]:
    """The metrics that vary over the runs, in table order, at most MAX_DEFAULT_PANELS."""
    varying = [c for c in columns[1 + n_set:]
               if len({repr(r[c]) for r in rows}) > 1]
    return varying[:MAX_DEFAULT_PANELS]


# ------------------------------------------------------------------------------- command
def add_parser(sub: Any) -> None:
    from lau_platform.cli import examples

    p = sub.add_parser(
        "sweep", help="run a scenario over seeds and parameter variations in "
        "parallel processes: table, summary, histograms",
        description="Run one scenario for every seed and every combination of the override "
        "values; write one CSV row per run, a summary (mean, std and worst per variation) and "
        "histograms to the output directory.",
        epilog=examples("lau-platform sweep hold --seeds 4 --duration 2",
                        "lau-platform sweep hold --seeds 3 --duration 6 --set-plant "
                        "'pneumatic.gain_k_1_s2*=0.9' --set-plant 'pneumatic.gain_k_1_s2*=1.1'"))
    p.add_argument("scenario")
    p.add_argument("--seeds", type=int, required=True, help="number of seeds per variation")
    p.add_argument("--seed0", type=int, help="first seed (default: the config's meta.seed)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1: this "
                   "process)")
    p.add_argument("--config", help="TOML config (default: the scenario's own)")
    p.add_argument("--duration", type=float, help="simulated seconds (default: scenario's)")
    p.add_argument("--tuning", choices=("thesis", "improved"),
                   help="closed-loop bench scenarios: thesis or improved (default: the "
                   "config's control.default_tuning)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="change the config of controller and plant (KEY*=FACTOR scales; "
                   "repeat a key for variations; default: none)")
    p.add_argument("--set-plant", dest="plant_sets", action="append", default=[],
                   metavar="KEY=VALUE", help="change the simulated plant only (same forms; "
                   "default: none)")
    p.add_argument("--hist", action="append", metavar="METRIC",
                   help="histogram panel for this metric (repeatable; default: the metrics "
                   f"that vary, up to {MAX_DEFAULT_PANELS})")
    p.add_argument("--no-plot", action="store_true", help="table and summary only")
    p.add_argument("--out", default="out/sweep", help="output directory (default: out/sweep/)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=cmd_sweep)


#: Most seeds of one sweep (a day of 10 s runs on one core is ~10^4).
MAX_SEEDS = 100_000
#: Most worker processes.
MAX_JOBS = 256


def _check_counts(args: argparse.Namespace) -> None:
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise UsageError(f"--seeds: expected a count in [1, {MAX_SEEDS}], got {args.seeds}")
    if not 1 <= args.jobs <= MAX_JOBS:
        raise UsageError(f"--jobs: expected a count in [1, {MAX_JOBS}], got {args.jobs}")


def cmd_sweep(args: argparse.Namespace) -> int:
    from lau_platform.scenarios import check_duration, get
    from lau_platform.system import load_config, override_seed, resolve_config_path

    _check_counts(args)
    spec = get(args.scenario)
    config_path = resolve_config_path(args.config or spec.default_config)
    base = override_seed(load_config(config_path), args.seed0)
    seed0 = base.meta.seed
    seeds = [seed0 + i for i in range(args.seeds)]
    override_seed(base, seeds[-1])      # the last seed must be in range too
    duration = spec.default_duration_s if args.duration is None else args.duration
    check_duration(duration, base.simulation.ts_s)
    overrides = ([parse_override(a, False) for a in args.sets]
                 + [parse_override(a, True) for a in args.plant_sets])
    options = {"tuning": args.tuning} if args.tuning else {}
    jobs = plan(spec.name, base, config_path, seeds, duration, overrides, options)
    t0 = time.perf_counter()
    results = run_jobs(jobs, min(args.jobs, len(jobs)),
                       progress=not args.quiet and sys.stderr.isatty())
    wall = time.perf_counter() - t0
    columns, rows = table(jobs, results)
    n_set = len(jobs[0].values)
    out = Path(args.out)
    paths = [write_csv(out / f"{spec.name}.csv", columns, rows)]
    summary = summarise(columns, rows, n_set)
    set_cols = columns[1:1 + n_set]
    paths.append(write_csv(out / f"{spec.name}_summary.csv",
                           [*set_cols, "metric", "n", "mean", "std", "worst", "worst_seed"],
                           summary))
    if not args.no_plot:
        panels = args.hist or default_panels(columns, rows, n_set)
        unknown = [m for m in panels if m not in columns[1 + n_set:]]
        if unknown:
            raise UsageError(f"--hist: no metric {unknown[0]!r} in this sweep; expected one "
                             f"of: {', '.join(columns[1 + n_set:])}")
        if panels:
            paths.append(plot_histograms(out / f"{spec.name}_hist.png", rows, set_cols, panels))
    if not args.quiet:
        cpu = sum(w for _, w in results)
        print(f"sweep {spec.name}: {len(jobs)} runs of {duration:g} s ({len(seeds)} seeds x "
              f"{len(jobs) // len(seeds)} variations) in {wall:.1f} s wall, {cpu:.1f} s in "
              f"the runs ({min(args.jobs, len(jobs))} jobs)")
        print_summary(summary, set_cols)
        for p in paths:
            print(f"written: {p}")
    return 0
