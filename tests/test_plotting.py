"""Figures: every registered figure renders for a short record of its scenario, and the
reading aids hold (units on every axis, thesis figure named in the title, legends off the
data, the coil on its own scale, the lift-off excursion against the target).

Records come from the scenarios themselves (short runs); expectations are computed here from
the record's signals, never from the plotting code.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lau_platform import plotting
from lau_platform.config import replace_path
from lau_platform.records import Record, load_record
from lau_platform.scenarios import RunContext, all_scenarios, get, run_and_save
from lau_platform.system import load_config

pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parent.parent
BENCH = str(ROOT / "config" / "thesis_bench.toml")
PLATFORM = str(ROOT / "config" / "npps100_6d.toml")
#: Open-loop scenarios run at 1 ms (the characteristic curve's own rate) to stay short: the
#: actuators are discretised exactly, so the figures see the same kind of signals.
OPEN_LOOP_TS_S = 1e-3
#: Simulated seconds per scenario: enough for every figure to have data. platform-lift runs
#: past its lift-off (about 0.9 s on the default config).
DURATIONS_S: dict[str, float] = {
    "characteristic-curve": 14.01, "constant-pressure": 0.5, "pressure-step": 0.3,
    "current-step": 0.2, "random-square": 3.0, "input-history": 2.7,
    "dca-open-loop": 0.2, "mm-step": 0.3, "nm-steps": 0.4, "hold": 0.3,
    "platform-lift": 1.05, "platform-tilt": 0.3, "platform-hold": 0.2,
    "platform-offset-payload": 0.2, "platform-unit-out": 0.3,
}
#: F_magnetic,avg(x) of (2.7) as printed in the thesis (N, x in mm), valid on [0.4, 4.5] mm.
F_AVG_THESIS = (-0.0002, 0.0053, -0.0614, 0.2793, -0.4125, 1.2795, -1.6558)
OPEN_LOOP = ("characteristic-curve", "constant-pressure", "pressure-step", "current-step",
             "random-square", "input-history")


def _run(name: str, out: Path) -> Path:
    spec = get(name)
    path = PLATFORM if name.startswith("platform-") else BENCH
    cfg = load_config(path)
    if name in OPEN_LOOP:
        cfg = replace_path(replace_path(cfg, "simulation.ts_s", OPEN_LOOP_TS_S),
                           "simulation.substeps", 2)
    ctx = RunContext(config=cfg, config_path=path, seed=cfg.meta.seed,
                     duration_s=DURATIONS_S[name])
    run_and_save(spec, ctx, out, quiet=True)
    return out / f"{name}.npz"


class Records:
    """The short record of each scenario, run on first use and kept for the module."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.paths: dict[str, Path] = {}

    def __getitem__(self, name: str) -> Path:
        if name not in self.paths:
            self.paths[name] = _run(name, self.out)
        return self.paths[name]


@pytest.fixture(scope="module")
def records(tmp_path_factory: pytest.TempPathFactory) -> Records:
    return Records(tmp_path_factory.mktemp("records"))


@pytest.fixture
def draw(records: Records) -> Any:
    """``draw(name, filename)``: the record of scenario ``name`` and that figure of it, drawn
    (not rendered: labels, limits and lines are set); closed after the test."""
    import matplotlib.pyplot as plt

    opened: list[Any] = []

    def draw_one(name: str, filename: str) -> tuple[Record, Any]:
        rec = load_record(records[name])
        (spec,) = [s for s in plotting.figures_for(name) if s.filename == filename]
        opened.append(plotting.draw(spec, rec))
        return rec, opened[-1]

    yield draw_one
    for fig in opened:
        plt.close(fig)


def test_every_scenario_with_figures_is_covered() -> None:
    with_figures = {s.name for s in all_scenarios() if plotting.figures_for(s.name)}
    assert with_figures == set(DURATIONS_S)


UNIT = re.compile(r"\[[^\]]+\]")


def _titles(fig: Any) -> list[str]:
    return [fig.get_suptitle()] + [ax.get_title(loc=loc) for ax in fig.axes
                                   for loc in ("left", "center")]


def _check_units_and_title(filename: str, fig: Any) -> None:
    for ax in fig.axes:
        if not ax.has_data():
            continue
        assert UNIT.search(ax.get_ylabel()), (filename, ax.get_ylabel())
        siblings = ax.get_shared_x_axes().get_siblings(ax)
        assert any(UNIT.search(s.get_xlabel()) for s in siblings), filename
    m = re.match(r"fig(\d+)_(\d+)_", filename)
    if m:
        assert any(f"Fig. {m[1]}.{m[2]}" in t for t in _titles(fig)), filename


def _check_legends_outside(filename: str, fig: Any) -> None:
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_window_extent(renderer) for ax in fig.axes]
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    for leg in legends:
        lb = leg.get_window_extent(renderer)
        assert not any(lb.overlaps(box) for box in boxes), filename


@pytest.mark.parametrize("name", sorted(DURATIONS_S))
def test_figures_render_with_units_titles_and_legends_off_the_data(
        records: Records, tmp_path: Path, name: str) -> None:
    """Each figure drawn and written as the product does (``plotting.save``); every axes with
    data has a unit on both axes, ``figX_Y_*`` names thesis Fig. X.Y, legends lie outside
    every axes."""
    import matplotlib.pyplot as plt

    rec = load_record(records[name])
    specs = plotting.figures_for(name)
    assert specs
    for spec in specs:
        fig = plotting.draw(spec, rec)
        try:
            path = plotting.save(fig, tmp_path / spec.filename)
            assert path.stat().st_size > 20_000, path   # a drawn figure, not an empty canvas
            _check_units_and_title(spec.filename, fig)
            _check_legends_outside(spec.filename, fig)
        finally:
            plt.close(fig)


def test_plot_record_writes_every_figure_of_the_record(records: Records,
                                                       tmp_path: Path) -> None:
    written = plotting.plot_record(records["hold"], tmp_path)
    assert [p.name for p in written] == [s.filename for s in plotting.figures_for("hold")]
    assert all(p.stat().st_size > 20_000 for p in written)


def _lines(ax: Any, label: str) -> list[Any]:
    return [ln for ln in ax.get_lines() if ln.get_label() == label]


def _axes_by_ylabel(fig: Any, ylabel: str) -> Any:
    found = [ax for ax in fig.axes if ax.get_ylabel() == ylabel]
    assert len(found) == 1, (ylabel, [ax.get_ylabel() for ax in fig.axes])
    return found[0]


def test_platform_coil_current_has_its_own_mA_axes(draw: Any) -> None:
    rec, fig = draw("platform-lift", "platform-lift_force_split.png")
    for i in range(3):
        coil = _axes_by_ylabel(fig, f"unit {i} coil [mA]")
        i_ma = rec[f"u{i}_i_true_ma"]
        (line,) = _lines(coil, "coil current (true)")
        np.testing.assert_array_equal(line.get_ydata(), i_ma)
        lo, hi = coil.get_ylim()
        # scaled to the coil's own excursion (mA), not to the pneumatic newtons
        assert np.ptp(i_ma) > 1.0 and (hi - lo) < 1.5 * np.ptp(i_ma)
        force = _axes_by_ylabel(fig, f"unit {i} force [N]")
        assert force.get_ylim()[1] > 0.5 * np.max(rec[f"u{i}_f_pneu_n"])
        assert not any(ln.get_label() == "coil current (true)" for ln in force.get_lines())


def test_platform_force_split_shows_the_bookkeeping(draw: Any) -> None:
    rec, fig = draw("platform-lift", "platform-lift_force_split.png")
    ax = _axes_by_ylabel(fig, "unit 0 force [N]")
    labels = [ln.get_label() for ln in ax.get_lines()]
    for part in ("tau_c", "f_{cmd}", "mg + F_{mag,avg}", "pA"):
        assert any(part in lab for lab in labels), (part, labels)
    # the title's sum: m g + F_mag,avg(x_hat) (2.7) + f_cmd at the end of the run
    plant = rec.config["plant"]
    x_mm = float(np.clip(rec["u0_x_hat_nm"][-1] * 1e-6, 0.4, 4.5))
    f_avg = np.polyval(F_AVG_THESIS, x_mm)
    total = plant["mass_kg"] * plant["g_m_s2"] + f_avg + rec["coord_u0_f_cmd_n"][-1]
    assert f"= {total:.2f} N" in ax.get_title(loc="left")


def test_single_unit_coil_share_in_mN_on_its_own_axes(draw: Any) -> None:
    rec, fig = draw("mm-step", "fig5_5_force_distribution.png")
    coil = _axes_by_ylabel(fig, "coil force [mN]")
    (line,) = _lines(coil, "$f_{c,h}$: coil share (3.38)")
    np.testing.assert_allclose(line.get_ydata(), rec["f_high_n"] * 1e3)
    lo, hi = coil.get_ylim()
    assert (hi - lo) < 1.5 * np.ptp(rec["f_high_n"] * 1e3)
    assert _axes_by_ylabel(fig, "coil current [mA]") is not coil


def test_lift_off_marked_and_excursion_against_the_target(draw: Any) -> None:
    rec, fig = draw("platform-lift", "platform-lift_pose.png")
    t = rec["t_s"]
    limit_nm = rec.config["control"]["oring_contact_mm"] * 1e6
    below = np.zeros(t.shape, dtype=bool)
    for i in range(3):
        below |= rec[f"u{i}_x_hat_nm"] < limit_nm
    k_lift = int(np.nonzero(below)[0][-1]) + 1
    assert k_lift < t.size                          # the record does lift off
    ry_axes = _axes_by_ylabel(fig, "ry [µrad]")
    vertical = [ln.get_xdata() for ln in ry_axes.get_lines()
                if len(ln.get_xdata()) == 2 and ln.get_xdata()[0] == ln.get_xdata()[1]]
    assert any(x[0] == pytest.approx(t[k_lift]) for x in vertical)
    (legend,) = fig.legends
    assert f"lift-off at {t[k_lift]:.3g} s" in " ".join(x.get_text() for x in legend.texts)
    (target,) = _lines(ry_axes, "target")
    assert np.all(np.asarray(target.get_ydata()) == 0.0)       # level platform
    # the error axes carry the true excursion while resting, where the reference follows
    err = _axes_by_ylabel(fig, "|ry error| [nrad]")
    (dev,) = [ln for ln in err.get_lines() if ln.get_label().startswith("|pose - target|")]
    excursion = np.max(np.abs(rec["ry_true_nrad"]))
    assert excursion > 1e4                                      # tens of µrad at lift-off
    assert np.max(dev.get_ydata()) == pytest.approx(excursion)
    ref = np.interp(t, rec["coord_t_s"], rec["coord_ref_ry_nrad"])
    assert np.max(np.abs(rec["ry_true_nrad"] - ref)[below]) < 0.01 * excursion


def test_wrench_residual_force_and_moments_on_separate_axes(draw: Any) -> None:
    _, fig = draw("platform-tilt", "platform-tilt_allocation_residual.png")
    force = _axes_by_ylabel(fig, "|Fz| [N]")
    moments = _axes_by_ylabel(fig, "|Mx|, |My| [N m]")
    assert {ln.get_label() for ln in force.get_lines() if "Fz" in ln.get_label()} == {
        "|commanded Fz|", "|unallocated Fz|"}
    assert not any("M" in ln.get_label() for ln in force.get_lines())
    assert not any("Fz" in ln.get_label() for ln in moments.get_lines())
    assert force.get_yscale() == moments.get_yscale() == "log"


def test_hold_true_position_and_interferometer_are_told_apart(draw: Any) -> None:
    rec, fig = draw("hold", "hold_position.png")
    for ax in fig.axes:
        true = [ln for ln in ax.get_lines() if ln.get_label().startswith("true position")]
        ifm = [ln for ln in ax.get_lines() if ln.get_label().startswith("interferometer")]
        assert true and ifm
        assert true[0].get_color() != ifm[0].get_color()
    zoom = [ax for ax in fig.axes if "[ms]" in ax.get_xlabel()]
    assert len(zoom) == 1                       # raw samples over milliseconds
    (counts,) = [ln for ln in zoom[0].get_lines() if "counts" in ln.get_label()]
    step_nm = rec.config["interferometer"]["resolution_nm"]
    levels = np.asarray(counts.get_ydata()) + rec["r_nm"][0]
    np.testing.assert_allclose(levels / step_nm, np.round(levels / step_nm), atol=1e-6)


def test_readable_unit_picks_the_prefix() -> None:
    assert plotting.readable_unit(np.array([4.79e-4]), "rad") == (pytest.approx(1e6), "µrad")
    assert plotting.readable_unit(np.array([-2.5e-3, 1e-3]), "m") == (pytest.approx(1e3), "mm")
    assert plotting.readable_unit(np.array([3e-10]), "m") == (pytest.approx(1e9), "nm")
    assert plotting.readable_unit(np.array([14.0]), "N") == (1.0, "N")
    assert plotting.si_text(-1.51e-3, "A") == "-1.51 mA"


def test_moving_average_and_block_max_against_direct_sums() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(1000) * 1e-3
    x = rng.standard_normal(1000)
    tc, ma = plotting.moving_average(t, x, 0.01)
    assert ma.size == 1000 - 10 + 1
    np.testing.assert_allclose(ma[7], np.mean(x[7:17]))
    assert tc[7] == t[7 + 5]
    tb, mx = plotting.block_max(t, x, 0.03)
    assert tb.size == 34 and mx[-1] == np.max(x[990:])
    assert mx[3] == np.max(x[90:120]) and tb[3] == t[90]


def test_spans_and_lift_off_time() -> None:
    t = np.arange(8) * 0.5
    mask = np.array([1, 1, 0, 0, 1, 0, 0, 0], dtype=bool)
    assert plotting.true_spans(t, mask) == [(0.0, 1.0), (2.0, 2.5)]
    assert plotting.liftoff_time(t, mask) == 2.5
    assert plotting.liftoff_time(t, np.zeros(8, dtype=bool)) is None
    assert plotting.liftoff_time(t, np.ones(8, dtype=bool)) is None     # never lifts off
