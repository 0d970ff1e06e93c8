"""Parameters of the LAU platform: rigid z / tip / tilt stage on N LAUs.

``PlatformConfig`` is the schema of ``config/npps100_6d.toml`` (three units at 120 deg) and
``config/npps100_4unit.toml``; :func:`lau_platform.system.load_config` picks it for a TOML
that has a ``[platform]`` or ``[units]`` table, resolving it with :func:`resolve_platform_data`.

One unit of the platform is described exactly like the thesis bench, and not by a copy: the
platform TOML names the bench file (``[units] bench_config = "thesis_bench.toml"``, relative to
the platform TOML) and lists only what differs on the platform in ``[units.overrides.<table>]``
(e.g. ``plant.mass_kg = 0.401``: the mover alone; the bench's 1.3174 kg includes a 0.9164 kg
test load that the platform replaces). The per-unit tables (:data:`UNIT_TABLES`: ``plant``,
``pneumatic``, ``current``, ``magnetic``, ``contact``, ``dac``, ``interferometer``,
``encoder``, ``pressure_disturbance``, ``control``) are BenchConfig's own dataclasses, filled
from the bench file merged with the overrides, and every override key is validated against
the same schema (errors name ``units.overrides.<table>.<key>``). ``meta``, ``simulation`` and
``zenoh`` are the platform's own. :meth:`PlatformConfig.unit_bench_config` returns one unit as
a :class:`~lau_platform.params.BenchConfig`.

The real NPS6D100 geometry and masses are not published in the thesis; the chosen values
and why are in docs/platform.md.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from lau_platform.config import build, choice, config_dataclass, quantity, read_toml
from lau_platform.errors import ConfigError
from lau_platform.params import (
    BenchConfig,
    ContactConfig,
    ControlConfig,
    CurrentConfig,
    DacConfig,
    EncoderConfig,
    InterferometerConfig,
    MagneticConfig,
    MetaConfig,
    PlantConfig,
    PneumaticConfig,
    PressureDisturbanceConfig,
    SimulationConfig,
    ZenohConfig,
    check_travel_ends,
)
from lau_platform.rng import child_rng

#: Relative singular-value threshold below which a direction of the geometry matrix
#: B = [1; y; -x] counts as not producible: used by the checks here and by
#: :func:`lau_platform.platform_model.numerical_rank`, so that a geometry the config accepts is
#: one the allocation accepts.
RANK_TOL = 1e-9

#: Vertical degrees of freedom of the rigid body, pose [z, rx, ry] and wrench [Fz, Mx, My]
#: (thesis 3.9): also the least number of units and of interferometer beams that fix them.
N_DOF = 3

#: Spread draws are clipped at this many standard deviations (no implausible outlier unit).
SPREAD_CLIP_SIGMA = 3.0


def on_one_line(x_m: tuple[float, ...], y_m: tuple[float, ...]) -> bool:
    """Whether the points ``(x_i, y_i)`` lie on one line: B = [1; y; -x] has rank < 3.

    Such points cannot make a moment about that line (thesis 3.9).
    """
    b = np.vstack([np.ones(len(x_m)), np.asarray(y_m, dtype=float), -np.asarray(x_m, dtype=float)])
    s = np.linalg.svd(b, compute_uv=False)
    return len(s) < N_DOF or bool(s[N_DOF - 1] <= RANK_TOL * max(1.0, float(s[0])))


@config_dataclass
class PlatformBodyConfig:
    """The rigid platform plate (without payload and unit movers), about its own centroid."""

    mass_kg: float = quantity("kg", 0.01, 1000.0, "platform plate + mirrors", lo_open=True)
    ixx_kg_m2: float = quantity("kg*m^2", 0.0, 100.0, "inertia about x through its centroid")
    iyy_kg_m2: float = quantity("kg*m^2", 0.0, 100.0, "inertia about y through its centroid")
    com_x_m: float = quantity("m", -1.0, 1.0, "centroid x relative to the reference point")
    com_y_m: float = quantity("m", -1.0, 1.0, "centroid y relative to the reference point")
    kinematics: str = choice("small_angle", "exact",
                             doc="unit heights from the pose: linear or exact rotation")
    tilt_limit_urad: float = quantity("urad", 1.0, 1e5, "largest tip/tilt setpoint accepted")


@config_dataclass
class PayloadConfig:
    """Payload on the platform: a rigid body at an offset from the reference point."""

    mass_kg: float = quantity("kg", 0.0, 100.0, "payload mass")
    x_m: float = quantity("m", -1.0, 1.0, "payload centroid x")
    y_m: float = quantity("m", -1.0, 1.0, "payload centroid y")
    ixx_kg_m2: float = quantity("kg*m^2", 0.0, 100.0, "payload inertia about its centroid, x")
    iyy_kg_m2: float = quantity("kg*m^2", 0.0, 100.0, "payload inertia about its centroid, y")


@config_dataclass
class UnitSpreadConfig:
    """Seeded unit-to-unit spread of the simulated units (relative standard deviations)."""

    mass_rel: float = quantity("", 0.0, 0.2, "mover mass")
    area_rel: float = quantity("", 0.0, 0.2, "chamber area A")
    c_damp_rel: float = quantity("", 0.0, 0.5, "damping C_damp")
    k_motor_rel: float = quantity("", 0.0, 0.2, "motor factor K_motor")
    f_mag_offset_n: float = quantity("N", 0.0, 1.0, "std of a constant offset of F_magnetic")


#: Most units a platform config may have. The coordinator solves one allocation QP over all
#: units every coordinator tick, and the distributed runtime runs one agent process per unit:
#: 24 is the largest N whose coordinator tick is measured (docs/performance.md, p99 ~0.3 ms of
#: the 1 ms budget at 1 kHz). More units validate only once they are measured to fit.
MAX_UNITS = 24


@config_dataclass
class UnitsConfig:
    """The N LAUs: attachment points (platform frame, z up), service flags, and the bench
    file that describes one unit (module doc; ``[units.overrides]`` is consumed by
    :func:`resolve_platform_data` before this table is built)."""

    bench_config: str = dataclasses.field(
        metadata={"doc": "per-unit parameters: a bench TOML, relative to this file"})
    x_m: tuple[float, ...] = quantity("m", -1.0, 1.0, "attachment x per unit")
    y_m: tuple[float, ...] = quantity("m", -1.0, 1.0, "attachment y per unit")
    in_service: tuple[bool, ...] = dataclasses.field(
        metadata={"doc": "false: unit out of service (its column is removed)"})
    x0_mm: float = quantity("mm", 0.0, 10.0, "start height of every mover (0: on the O-ring)")
    spread: UnitSpreadConfig

    @property
    def n(self) -> int:
        return len(self.x_m)

    def validate(self, prefix: str, source: str | None) -> None:
        n = len(self.x_m)
        if n < N_DOF:
            raise ConfigError(f"{prefix}.x_m", f"at least {N_DOF} attachment points",
                              list(self.x_m), source)
        if n > MAX_UNITS:
            raise ConfigError(f"{prefix}.x_m", f"at most {MAX_UNITS} attachment points (the "
                              "largest platform whose coordinator tick is measured within its "
                              "budget, docs/performance.md)", f"{n} points", source)
        for key in ("y_m", "in_service"):
            if len(getattr(self, key)) != n:
                raise ConfigError(f"{prefix}.{key}", f"a list of {n} values (as x_m)",
                                  list(getattr(self, key)), source)
        if on_one_line(self.x_m, self.y_m):
            raise ConfigError(f"{prefix}.x_m", "attachment points not all on one line",
                              list(zip(self.x_m, self.y_m, strict=True)), source)
        up = [i for i in range(n) if self.in_service[i]]
        if len(up) < N_DOF or on_one_line(tuple(self.x_m[i] for i in up),
                                          tuple(self.y_m[i] for i in up)):
            raise ConfigError(f"{prefix}.in_service", "units in service that can hold z, rx "
                              f"and ry (at least {N_DOF}, not all on one line)",
                              list(self.in_service), source)


@config_dataclass
class PlatformInterferometerConfig:
    """Triple-beam interferometer under the platform (z, rx, ry from three heights)."""

    beam_x_m: tuple[float, ...] = quantity("m", -1.0, 1.0, "beam x positions (3)")
    beam_y_m: tuple[float, ...] = quantity("m", -1.0, 1.0, "beam y positions (3)")
    resolution_nm: float = quantity("nm", 1e-3, 100.0, "count size per beam")
    noise_std_nm: float = quantity("nm", 0.0, 100.0, "white read noise per beam")

    def validate(self, prefix: str, source: str | None) -> None:
        if len(self.beam_x_m) != N_DOF or len(self.beam_y_m) != N_DOF:
            raise ConfigError(f"{prefix}.beam_x_m", f"{N_DOF} beam positions in x and in y",
                              [list(self.beam_x_m), list(self.beam_y_m)], source)
        if on_one_line(self.beam_x_m, self.beam_y_m):
            raise ConfigError(f"{prefix}.beam_x_m", "beams not on one line",
                              list(zip(self.beam_x_m, self.beam_y_m, strict=True)), source)


@config_dataclass
class DofLqrConfig:
    """LQR-with-integrator weights of one DoF (4.69-4.75): states scaled to nm or nrad."""

    q_pos: float = quantity("", 0.0, 1e12, "weight on position (nm or nrad)^2")
    q_vel: float = quantity("", 0.0, 1e12, "weight on speed")
    q_int: float = quantity("", 0.0, 1e12, "weight on the integral of the error", lo_open=True)
    r: float = quantity("", 1e-6, 1e30, "weight on the input v (m/s^2 or rad/s^2)",
                        lo_open=True)


@config_dataclass
class AllocationConfig:
    """Allocation method and weights (see lau_platform.allocation)."""

    method: str = choice("qp", "pseudo_inverse", doc="primary method")
    backend: str = choice("daqp", "osqp", "qpsolvers:daqp", "qpsolvers:osqp",
                          doc="QP backend (chosen by benchmarks/bench_allocation.py)")
    w_fz_1_n: float = quantity("1/N", 0.0, 1e8, "weight W on the Fz error", lo_open=True)
    w_mx_1_nm: float = quantity("1/(N*m)", 0.0, 1e8, "weight W on the Mx error", lo_open=True)
    w_my_1_nm: float = quantity("1/(N*m)", 0.0, 1e8, "weight W on the My error", lo_open=True)
    r_1_n: float = quantity("1/N", 0.0, 1e8, "weight R^(1/2) on f - f_ref")
    rate_n_per_tick: float = quantity("N", 1e-6, 1e4, "largest force change per tick",
                                      lo_open=True)
    p_max_bar: float = quantity("bar", 0.0, 10.0, "highest pressure the allocation may use")
    coil_share: float = quantity("", 0.0, 1.0, "fraction of the coil range the limits count")


@config_dataclass
class CoordinatorConfig:
    """Platform coordinator: rate, setpoint profile, LQR per DoF, anti-windup, allocation."""

    rate_hz: float = quantity("Hz", 1.0, 1e5, "coordinator tick rate (1 kHz default)")
    max_unit_speed_mm_s: float = quantity("mm/s", 0.01, 10.0, "no unit faster than this")
    speed_share_z: float = quantity("", 0.0, 1.0, "share of the unit speed budget for z",
                                    lo_open=True)
    speed_share_rx: float = quantity("", 0.0, 1.0, "share for rx", lo_open=True)
    speed_share_ry: float = quantity("", 0.0, 1.0, "share for ry", lo_open=True)
    profile_omega_c_rad_s: float = quantity("rad/s", 0.1, 1e4, "setpoint filter corner (4.4)")
    speed_source: str = choice("pose", "units", doc="pose speed for the LQR and the damping "
                               "terms: backward difference of the triple-beam pose, or least "
                               "squares over the units' reported EKF speeds")
    z: DofLqrConfig
    rx: DofLqrConfig
    ry: DofLqrConfig
    antiwindup_tol: float = quantity("N or N*m", 0.0, 1.0,
                                     "unallocated wrench above which integrators freeze")
    allocation: AllocationConfig

    def validate(self, prefix: str, source: str | None) -> None:
        total = self.speed_share_z + self.speed_share_rx + self.speed_share_ry
        if total > 1.0:
            raise ConfigError(f"{prefix}.speed_share_z",
                              "speed shares z + rx + ry <= 1 (so no unit exceeds the limit)",
                              total, source)


@config_dataclass
class PlatformConfig:
    """Complete configuration of the LAU platform (module doc)."""

    meta: MetaConfig
    simulation: SimulationConfig
    platform: PlatformBodyConfig
    payload: PayloadConfig
    units: UnitsConfig
    platform_interferometer: PlatformInterferometerConfig
    coordinator: CoordinatorConfig
    # per-unit tables, BenchConfig's own dataclasses
    plant: PlantConfig
    pneumatic: PneumaticConfig
    current: CurrentConfig
    magnetic: MagneticConfig
    contact: ContactConfig
    dac: DacConfig
    interferometer: InterferometerConfig
    encoder: EncoderConfig
    pressure_disturbance: PressureDisturbanceConfig
    control: ControlConfig
    zenoh: ZenohConfig = dataclasses.field(default_factory=lambda: ZenohConfig())

    def validate(self, prefix: str, source: str | None) -> None:
        check_travel_ends(self.magnetic, self.contact, prefix, source)

    @property
    def n_units(self) -> int:
        return self.units.n

    def unit_bench_config(self, i: int, *, with_spread: bool = False) -> BenchConfig:
        """The single-LAU configuration of unit ``i`` (nominal, or with its seeded spread).

        Every BenchConfig table is taken from this config by name, so tables added to both
        (e.g. a control table) flow through without change here.
        """
        if not 0 <= i < self.n_units:
            raise ConfigError("units", f"a unit index in [0, {self.n_units - 1}]", i)
        kw = {f.name: getattr(self, f.name) for f in fields(BenchConfig)}
        if with_spread:
            s = unit_spread(self, i)
            kw["plant"] = dataclasses.replace(
                self.plant, mass_kg=self.plant.mass_kg * s["mass"],
                area_m2=self.plant.area_m2 * s["area"],
                c_damp_n_s_m=self.plant.c_damp_n_s_m * s["c_damp"])
        kw["meta"] = dataclasses.replace(self.meta, platform=f"{self.meta.platform}/unit{i}")
        return BenchConfig(**kw)


#: Standard normal draws per unit: mass, area, damping, motor factor, F_mag offset (in order).
_SPREAD_DRAWS = 5


def unit_spread(cfg: PlatformConfig, i: int) -> dict[str, float]:
    """Seeded multiplicative factors (and the F_mag offset, N) of unit ``i``'s parameters.

    Drawn from ``child_rng(seed, "unit<i>", "spread")`` (normal, clipped at
    :data:`SPREAD_CLIP_SIGMA`) so each unit's spread is fixed by the master seed and independent
    of the other units.
    """
    sp = cfg.units.spread
    rng = child_rng(cfg.meta.seed, f"unit{i}", "spread")
    z = np.clip(rng.standard_normal(_SPREAD_DRAWS), -SPREAD_CLIP_SIGMA, SPREAD_CLIP_SIGMA)
    return {
        "mass": 1.0 + sp.mass_rel * float(z[0]),
        "area": 1.0 + sp.area_rel * float(z[1]),
        "c_damp": 1.0 + sp.c_damp_rel * float(z[2]),
        "k_motor": 1.0 + sp.k_motor_rel * float(z[3]),
        "f_mag_offset_n": sp.f_mag_offset_n * float(z[4]),
    }


#: BenchConfig tables that describe one unit and come from ``units.bench_config``.
UNIT_TABLES: tuple[str, ...] = tuple(
    f.name for f in fields(BenchConfig) if f.name not in ("meta", "simulation", "zenoh"))


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge of TOML tables: ``over`` wins, sub-tables are merged key by key."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def resolve_platform_data(data: Mapping[str, Any], source: str) -> dict[str, Any]:
    """Raw platform TOML -> raw data with the per-unit tables filled from the bench file.

    The bench file is validated on its own first (errors name the bench file), then every
    overridden table is validated merged, with the key named ``units.overrides.<table>...``
    and the platform file as the source.
    """
    out = dict(data)
    for t in UNIT_TABLES:
        if t in out:
            raise ConfigError(t, "no such table in a platform config: per-unit parameters come "
                              "from units.bench_config, differences go in "
                              f"[units.overrides.{t}]", "<table>", source)
    units = out.get("units")
    if not isinstance(units, Mapping):
        raise ConfigError("units", "a table [units]", units, source)
    units = dict(units)
    ref = units.get("bench_config")
    if not isinstance(ref, str) or not ref:
        raise ConfigError("units.bench_config", "a bench TOML path (relative to this file)",
                          "<missing>" if ref is None else ref, source)
    bench_path = Path(source).parent / ref
    if not bench_path.is_file():
        raise ConfigError("units.bench_config", "a bench TOML file (relative to this file)",
                          f"{ref} ({'a directory' if bench_path.is_dir() else 'not found'})",
                          source)
    bench_raw = read_toml(bench_path)
    build(BenchConfig, bench_raw, source=str(bench_path))
    overrides = units.pop("overrides", {})
    if not isinstance(overrides, Mapping):
        raise ConfigError("units.overrides", "tables [units.overrides.<table>]", overrides,
                          source)
    types = typing.get_type_hints(BenchConfig)
    for t, ov in overrides.items():
        if t not in UNIT_TABLES:
            raise ConfigError(f"units.overrides.{t}", "one of the per-unit tables "
                              + ", ".join(UNIT_TABLES), "<table>", source)
        if not isinstance(ov, Mapping):
            raise ConfigError(f"units.overrides.{t}", f"a table [units.overrides.{t}]", ov,
                              source)
        merged = _merge(bench_raw.get(t, {}), ov)
        build(types[t], merged, prefix=f"units.overrides.{t}", source=source)
        out[t] = merged
    for t in UNIT_TABLES:
        if t not in out and t in bench_raw:
            out[t] = bench_raw[t]
    out["units"] = units
    return out
