"""Figures named after the thesis figures they correspond to (``fig2_4_...png``).

Plot functions register per scenario with :func:`figure`; ``lau-platform plot RECORD`` runs
every function registered for the record's scenario. matplotlib is imported lazily (the
``plot`` extra) and always with the non-interactive Agg backend.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from lau_platform.errors import UsageError
from lau_platform.records import Record, load_record

#: Modules that register figures; imported on first use.
PLOT_MODULES: tuple[str, ...] = ("lau_platform.scenarios.open_loop",
                                 "lau_platform.scenarios.closed_loop",
                                 "lau_platform.scenarios.platform")

#: Size (inches) and resolution of every figure: 880 x 605 px, one page width.
FIG_SIZE_IN = (8, 5.5)
FIG_DPI = 110

PlotFn = Callable[[Record, Any], None]
_FIGS: dict[str, list[tuple[str, PlotFn]]] = {}


def figure(scenario: str, filename: str) -> Callable[[PlotFn], PlotFn]:
    """Register ``fn(record, fig)`` drawing ``filename`` (PNG) for records of ``scenario``."""

    def deco(fn: PlotFn) -> PlotFn:
        _FIGS.setdefault(scenario, []).append((filename, fn))
        return fn

    return deco


def plot_record(path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write every registered figure for the record at ``path``; returns the PNG paths."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise UsageError("plotting needs matplotlib: pip install 'lau_platform[plot]'") from exc
    for mod in PLOT_MODULES:
        importlib.import_module(mod)
    rec = load_record(path)
    figs = _FIGS.get(rec.scenario, [])
    if not figs:
        raise UsageError(f"no figures are defined for scenario {rec.scenario!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for filename, fn in figs:
        fig = plt.figure(figsize=FIG_SIZE_IN, dpi=FIG_DPI)
        try:
            fn(rec, fig)
            target = out / filename
            fig.savefig(target, bbox_inches="tight")
            written.append(target)
        finally:
            plt.close(fig)
    return written
