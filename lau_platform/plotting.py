"""Figures named after the thesis figures they correspond to (``fig2_4_...png``).

Plot functions register per scenario with :func:`figure`; ``lau-platform plot RECORD`` runs
every function registered for the record's scenario. matplotlib is imported lazily (the
``plot`` extra) and always with the non-interactive Agg backend.

The helpers below give every figure the same reading aids: legends outside the axes (they
never cover data), event markers (lift-off, steps, faults) as vertical lines listed in the
legend, shaded spans, and values shown in a unit whose numbers are readable (nm, µm or mm
chosen from the data).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lau_platform.errors import UsageError
from lau_platform.records import Record, load_record

#: Modules that register figures; imported on first use.
PLOT_MODULES: tuple[str, ...] = ("lau_platform.scenarios.open_loop",
                                 "lau_platform.scenarios.closed_loop",
                                 "lau_platform.scenarios.platform")

PlotFn = Callable[[Record, Any], None]
#: Default size (inches) and resolution of a figure: 880 x 605 px, one page width.
FIG_SIZE_IN: tuple[float, float] = (8.0, 5.5)
FIG_DPI = 110
LEGEND_FONTSIZE = 7


@dataclass(frozen=True)
class FigureSpec:
    """One registered figure: the PNG name, the drawing function and the figure size."""

    filename: str
    draw: PlotFn
    size_in: tuple[float, float] = FIG_SIZE_IN


_FIGS: dict[str, list[FigureSpec]] = {}


def figure(scenario: str, filename: str, size_in: tuple[float, float] = FIG_SIZE_IN
           ) -> Callable[[PlotFn], PlotFn]:
    """Register ``fn(record, fig)`` drawing ``filename`` (PNG) for records of ``scenario``."""

    def deco(fn: PlotFn) -> PlotFn:
        _FIGS.setdefault(scenario, []).append(FigureSpec(filename, fn, size_in))
        return fn

    return deco


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise UsageError("plotting needs matplotlib: pip install 'lau_platform[plot]'") from exc
    return plt


def figures_for(scenario: str) -> list[FigureSpec]:
    """The figures registered for ``scenario`` (empty if none)."""
    for mod in PLOT_MODULES:
        importlib.import_module(mod)
    return list(_FIGS.get(scenario, []))


def draw(spec: FigureSpec, rec: Record) -> Any:
    """A new matplotlib figure with ``spec`` drawn for ``rec`` (the caller closes it)."""
    plt = _pyplot()
    fig = plt.figure(figsize=spec.size_in, dpi=FIG_DPI, layout="constrained")
    try:
        spec.draw(rec, fig)
    except BaseException:
        plt.close(fig)
        raise
    return fig


def render(rec: Record) -> Iterator[tuple[str, Any]]:
    """``(filename, figure)`` for every figure of ``rec``'s scenario, each closed after use."""
    plt = _pyplot()
    specs = figures_for(rec.scenario)
    if not specs:
        raise UsageError(f"no figures are defined for scenario {rec.scenario!r}")
    for spec in specs:
        fig = draw(spec, rec)
        try:
            yield spec.filename, fig
        finally:
            plt.close(fig)


def plot_record(path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write every registered figure for the record at ``path``; returns the PNG paths."""
    rec = load_record(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [save(fig, out / filename) for filename, fig in render(rec)]


def save(fig: Any, target: Path) -> Path:
    """Write ``fig`` as the PNG ``target``; returns ``target``."""
    fig.savefig(target, bbox_inches="tight")
    return target


# ----------------------------------------------------------------------------- reading aids
def legend(ax: Any, **kw: Any) -> Any:
    """The axes' legend, right of the axes (the constrained layout makes room)."""
    return _readable(ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                               fontsize=LEGEND_FONTSIZE, **kw))


#: Thinnest line drawn in a legend (pt): hairline traces still show their colour there.
LEGEND_MIN_LW = 1.5


def _readable(leg: Any) -> Any:
    from matplotlib.lines import Line2D

    for h in leg.legend_handles:
        if isinstance(h, Line2D) and h.get_linewidth() < LEGEND_MIN_LW:
            h.set_linewidth(LEGEND_MIN_LW)
            h.set_alpha(None)
    return leg


def figure_legend(fig: Any, axes: Sequence[Any], ncols: int = 3) -> Any:
    """One legend below all axes for the labelled artists of ``axes`` (each label once), for
    figures whose columns share their curve styles."""
    handles: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    return _readable(fig.legend(list(handles.values()), list(handles),
                                loc="outside lower center", ncols=ncols,
                                fontsize=LEGEND_FONTSIZE + 1))


def mark_events(axes: Sequence[Any], events: Sequence[tuple[float, str]]) -> None:
    """Vertical lines at the event times on every axes; labelled (for the legend) on the
    first, each event in its own colour and style."""
    styles = (("k", "--"), ("tab:red", "-."), ("tab:purple", ":"))
    for j, (t, label) in enumerate(events):
        color, ls = styles[j % len(styles)]
        for i, ax in enumerate(axes):
            ax.axvline(t, color=color, ls=ls, lw=1.0, label=label if i == 0 else None)


def shade_spans(axes: Sequence[Any], t: np.ndarray, mask: np.ndarray, label: str) -> None:
    """Grey spans on every axes where ``mask`` holds; labelled once on the first axes."""
    spans = true_spans(t, mask)
    for i, ax in enumerate(axes):
        for j, (t0, t1) in enumerate(spans):
            ax.axvspan(t0, t1, color="0.85", lw=0,
                       label=label if i == 0 and j == 0 else None)


def true_spans(t: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """``[(t_start, t_end), ...]`` of the runs of ``mask``; a run ends at the next sample."""
    m = np.asarray(mask, dtype=bool)
    if not m.any():
        return []
    edges = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    t_end = np.append(t, t[-1] + (t[-1] - t[-2] if t.size > 1 else 0.0))
    return [(float(t_end[a]), float(t_end[b])) for a, b in zip(starts, ends, strict=True)]


def moving_average(t: np.ndarray, x: np.ndarray, window_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Centred moving average over ``window_s`` of full windows only (no padded edges):
    ``(t_centre, mean)``; the input itself when the record is shorter than one window."""
    dt = float(t[1] - t[0]) if t.size > 1 else window_s
    w = max(1, round(window_s / dt))
    if t.size <= w:
        return t, x
    c = np.cumsum(np.concatenate([[0.0], np.asarray(x, dtype=float)]))
    mean = (c[w:] - c[:-w]) / w
    return t[w // 2: w // 2 + mean.size], mean


def block_max(t: np.ndarray, x: np.ndarray, window_s: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """Largest value of ``x`` in each consecutive ``window_s`` block: ``(t_block_start,
    max)``, an envelope that keeps every peak of a noisy trace (the last, partial block
    included)."""
    dt = float(t[1] - t[0]) if t.size > 1 else window_s
    w = max(1, round(window_s / dt))
    starts = np.arange(0, x.size, w)
    return t[starts], np.maximum.reduceat(np.asarray(x, dtype=float), starts)


#: SI prefixes for :func:`readable_unit`, smallest first.
_PREFIXES = ((1e-9, "n"), (1e-6, "µ"), (1e-3, "m"), (1.0, ""))


def readable_unit(values_si: np.ndarray, unit: str) -> tuple[float, str]:
    """``(factor, label)``: ``values_si * factor`` in ``label`` (e.g. ``"µrad"``), the
    largest prefix (n, µ, m, none) under which the largest magnitude is at least 1."""
    peak = float(np.nanmax(np.abs(values_si))) if np.size(values_si) else 0.0
    scale, prefix = _PREFIXES[0]
    for s, p in _PREFIXES:
        if peak >= s:
            scale, prefix = s, p
    return 1.0 / scale, prefix + unit


def si_text(value_si: float, unit: str, digits: int = 3) -> str:
    """``value_si`` with a readable prefix: ``si_text(4.79e-4, "rad")`` -> ``"479 µrad"``."""
    factor, label = readable_unit(np.asarray([value_si]), unit)
    return f"{value_si * factor:.{digits}g} {label}"


def on_orings(rec: Record, x_hat_keys: Sequence[str]) -> np.ndarray:
    """Per sample: any EKF position estimate ``x_hat_keys`` (nm) below the configured contact
    height ``control.oring_contact_mm``, the test the agents and the coordinator use for
    "resting on the O-ring" (lift-off ramp, profile waiting at the estimate)."""
    threshold_nm = float(rec.config["control"]["oring_contact_mm"]) * 1e6
    x = np.column_stack([rec[k] for k in x_hat_keys])
    return np.any(x < threshold_nm, axis=1)


def liftoff_time(t: np.ndarray, resting: np.ndarray) -> float | None:
    """End of the last resting span, or None if the record never rests or ends resting."""
    spans = true_spans(t, resting)
    if not spans or spans[-1][1] > t[-1]:
        return None
    return spans[-1][1]


def grid(*axes: Any) -> None:
    for ax in axes:
        ax.grid(True, alpha=0.3)
