"""Parameters of the LAU bench, as frozen dataclasses with units and ranges (defined once).

Each dataclass is one TOML table of ``config/thesis_bench.toml``; :mod:`lau_platform.config`
validates a file against these declarations. Units are SI unless the key says otherwise
(``_mm``, ``_bar``, ``_ma``, ``_nm``), following the thesis where it works in those units.
Table and equation numbers refer to the thesis (see ``../shared/PARAMETERS.md``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

from lau_platform.config import choice, quantity
from lau_platform.errors import ConfigError

BAR_TO_PA = 1.0e5


@dataclass(frozen=True)
class MetaConfig:
    """Identity of a run: platform name (Zenoh key prefix) and the master random seed."""

    platform: str
    seed: int = quantity("", 0, 2**63 - 1, "master seed; every random source derives from it")
    description: str


@dataclass(frozen=True)
class SimulationConfig:
    """Fixed-step simulation settings."""

    ts_s: float = quantity("s", 1e-6, 1e-2, "controller/plant sample time, Ts (Table 2.1: 1e-4)")
    substeps: int = quantity("", 1, 64, "mechanical integration sub-steps per sample")
    actuation_delay_ticks: int = quantity(
        "ticks", 0, 1, "0: command k acts during [k, k+1); 1: command k acts from k+1"
    )


@dataclass(frozen=True)
class PlantConfig:
    """Rigid mover of one LAU, Table 2.1 and eq. (2.28)."""

    g_m_s2: float = quantity("m/s^2", 9.0, 10.0, "gravitational acceleration")
    mass_kg: float = quantity("kg", 0.01, 100.0, "moving mass incl. test load", lo_open=True)
    area_m2: float = quantity("m^2", 1e-6, 1e-1, "chamber cross-section A, eq. (2.8)")
    c_damp_n_s_m: float = quantity("N*s/m", 0.0, 1e4, "viscous damping C_damp")
    coil_resistance_ohm: float = quantity("ohm", 0.01, 100.0, "voice-coil resistance (power)")

    @property
    def weight_n(self) -> float:
        """F_weight = m g (Table 2.1)."""
        return self.mass_kg * self.g_m_s2


@dataclass(frozen=True)
class PneumaticConfig:
    """Pressure controller + air line, G_pneumatic(s) = k / (s^2 + a1 s + a0), eq. (2.16)."""

    gain_k_1_s2: float = quantity("1/s^2", 1.0, 1e7, "numerator of (2.16): 9001.4")
    a1_1_s: float = quantity("1/s", 0.0, 1e5, "s-coefficient of the denominator: 116.64")
    a0_1_s2: float = quantity("1/s^2", 1.0, 1e7, "constant of the denominator: 9001.4")
    supply_bar: float = quantity("bar", 0.0, 10.0, "supply pressure (pressure never exceeds it)")


@dataclass(frozen=True)
class CurrentConfig:
    """Current controller G_current(s) = b / (s + a), eq. (2.19)."""

    gain_b_1_s: float = quantity("1/s", 1.0, 1e7, "numerator of (2.19): 24159.045")
    pole_a_1_s: float = quantity("1/s", 1.0, 1e7, "pole of (2.19): 26465.29")

    @property
    def k_current(self) -> float:
        """DC gain K_current = b / a (2.19), 0.91286 on the bench."""
        return self.gain_b_1_s / self.pole_a_1_s


@dataclass(frozen=True)
class DacChannel:
    """One 16-bit D/A channel: quantisation and clipping of a setpoint."""

    bits: int = quantity("bit", 1, 32, "resolution")
    min_value: float = quantity("(channel unit)", None, None, "lowest output (clipped below)")
    max_value: float = quantity("(channel unit)", None, None, "highest output (clipped above)")

    @property
    def lsb(self) -> float:
        """Quantisation step: full range / (2^bits - 1)."""
        return (self.max_value - self.min_value) / (2**self.bits - 1)

    def validate(self, prefix: str, source: str | None) -> None:
        if self.max_value <= self.min_value:
            raise ConfigError(
                f"{prefix}.max_value", f"a number > min_value ({self.min_value:g})",
                self.max_value, source,
            )


@dataclass(frozen=True)
class DacConfig:
    """The two setpoint DACs of the dSPACE DS1104 (section 2.1)."""

    pressure_bar: DacChannel
    current_a: DacChannel


@dataclass(frozen=True)
class InterferometerConfig:
    """SIOS SP-2000 laser interferometer (sections 2.1-2.2)."""

    resolution_nm: float = quantity("nm", 1e-3, 100.0, "count size after interpolation: 0.3955")
    noise_std_nm: float = quantity("nm", 0.0, 100.0, "white read noise before quantisation")
    drift_nm_per_s: float = quantity("nm/s", -100.0, 100.0, "slow linear drift of the reading")
    max_speed_mm_s: float = quantity("mm/s", 0.01, 1000.0, "above it counts are lost: 1.977")
    count_loss_fraction: float = quantity(
        "", 0.0, 1.0, "fraction of the over-speed travel lost per sample while too fast"
    )


@dataclass(frozen=True)
class EncoderConfig:
    """Numerik Jena LIK4 linear encoder (section 2.1)."""

    resolution_um: float = quantity("um", 1e-3, 1000.0, "count size: 1")


@dataclass(frozen=True)
class PressureDisturbanceConfig:
    """Coloured output pressure disturbance d_p of eq. (2.18)."""

    enabled: bool
    model: str = choice("ou", doc="ou: first-order Gauss-Markov (Ornstein-Uhlenbeck)")
    std_bar: float = quantity("bar", 0.0, 0.1, "stationary standard deviation of d_p")
    corr_time_s: float = quantity("s", 1e-4, 1e4, "correlation time of d_p", lo_open=True)
    offset_bar: float = quantity("bar", -0.1, 0.1, "constant part of d_p")


@dataclass(frozen=True)
class MagneticConfig:
    """Hysteretic magnetic force of the plant (sections 2.3.2-2.3.3) and the motor factor.

    Between ``poly_lo_mm`` and ``poly_hi_mm`` the branches follow the thesis polynomials
    (2.5)/(2.6) and K_motor follows (2.15); outside, monotone splines through the anchor points
    below take over (see ``docs/plant.md``), because the printed polynomials are truncated.
    """

    model: str = choice("preisach", doc="Preisach model with a curve-supported density")
    poly_lo_mm: float = quantity("mm", 0.0, 10.5, "lower end of the polynomial band")
    poly_hi_mm: float = quantity("mm", 0.0, 10.5, "upper end of the polynomial band")
    up_anchor_x_mm: tuple[float, ...] = quantity("mm", 0.0, 11.0, "up-branch anchors outside band")
    up_anchor_f_n: tuple[float, ...] = quantity("N", -50.0, 50.0, "up-branch force at anchors")
    down_anchor_x_mm: tuple[float, ...] = quantity("mm", 0.0, 11.0, "down-branch anchors")
    down_anchor_f_n: tuple[float, ...] = quantity("N", -50.0, 50.0, "down-branch force at anchors")
    kmotor_anchor_x_mm: tuple[float, ...] = quantity("mm", 0.0, 11.0, "K_motor anchors")
    kmotor_anchor_n_a: tuple[float, ...] = quantity("N/A", 0.0, 100.0, "K_motor at anchors",
                                                    lo_open=True)
    hysteron_stiffness_n_per_mm: float = quantity(
        "N/mm", 0.01, 1000.0, "extra reversible slope; sets the Preisach hysteron widths",
        lo_open=True,
    )
    memory_epsilon_nm: float = quantity("nm", 0.0, 1000.0, "smallest registered input reversal")
    initial_branch: str = choice("up", "down", doc="branch the magnetic state starts on")

    def validate(self, prefix: str, source: str | None) -> None:
        if self.poly_hi_mm <= self.poly_lo_mm:
            raise ConfigError(f"{prefix}.poly_hi_mm", f"a number > poly_lo_mm "
                              f"({self.poly_lo_mm:g}) mm", self.poly_hi_mm, source)
        for xs, fs in (("up_anchor_x_mm", "up_anchor_f_n"), ("down_anchor_x_mm", "down_anchor_f_n"),
                       ("kmotor_anchor_x_mm", "kmotor_anchor_n_a")):
            x, f = getattr(self, xs), getattr(self, fs)
            if len(x) != len(f):
                raise ConfigError(f"{prefix}.{fs}", f"a list of {len(x)} values (as {xs})",
                                  list(f), source)
            if any(b <= a for a, b in itertools.pairwise(x)):
                raise ConfigError(f"{prefix}.{xs}", "strictly increasing positions", list(x),
                                  source)


@dataclass(frozen=True)
class ContactConfig:
    """End stops: the base O-ring at 0 mm and the test-frame limiter cushion at 10.5 mm."""

    oring_free_mm: float = quantity("mm", 0.0, 1.0, "O-ring surface when unloaded (36.48 um)")
    oring_stiffness_n_m: float = quantity("N/m", 1e2, 1e9, "O-ring stiffness", lo_open=True)
    oring_damping_n_s_m: float = quantity("N*s/m", 0.0, 1e6, "O-ring damping")
    limiter_mm: float = quantity("mm", 1.0, 20.0, "limiter cushion surface")
    limiter_stiffness_n_m: float = quantity("N/m", 1e2, 1e9, "cushion stiffness", lo_open=True)
    limiter_damping_n_s_m: float = quantity("N*s/m", 0.0, 1e6, "cushion damping")


@dataclass(frozen=True)
class BenchConfig:
    """Complete configuration of one LAU on the thesis test bench."""

    meta: MetaConfig
    simulation: SimulationConfig
    plant: PlantConfig
    pneumatic: PneumaticConfig
    current: CurrentConfig
    magnetic: MagneticConfig
    contact: ContactConfig
    dac: DacConfig
    interferometer: InterferometerConfig
    encoder: EncoderConfig
    pressure_disturbance: PressureDisturbanceConfig
    zenoh: ZenohConfig = field(default_factory=lambda: ZenohConfig())


@dataclass(frozen=True)
class ZenohConfig:
    """Zenoh session and distributed-runtime settings (docs/protocol.md).

    Peer mode, multicast scouting off, explicit endpoints: the simulator listens on ``listen``;
    every other process listens on ``peer_listen`` (port 0: any free port) and connects to
    ``listen`` (+ ``connect``). With ``gossip`` the peers learn each other's listen locators
    through the simulator and link up directly (Zenoh peers do not forward for one another).
    Moving a process to another machine is a change of these endpoints only.
    """

    mode: str = choice("peer", doc="Zenoh session mode (peer-to-peer, no router needed)",
                       default="peer")
    listen: tuple[str, ...] = field(default=("tcp/127.0.0.1:7447",))
    connect: tuple[str, ...] = field(default=())
    peer_listen: tuple[str, ...] = field(default=("tcp/127.0.0.1:0",))
    gossip: bool = True
    multicast_scouting: bool = False
    lease_ms: int = quantity("ms", 100, 60000, "transport lease: a frozen peer is dropped after it",
                             default=1000)
    keep_alive: int = quantity("", 1, 32, "keep-alive messages sent per lease", default=4)
    lockstep_timeout_ms: float = quantity(
        "ms", 0.1, 60000.0, "per-tick deadline for an expected actuator frame", default=250.0)
    startup_timeout_s: float = quantity(
        "s", 0.1, 600.0, "how long to wait for the peers of a run to appear", default=30.0)
    priority: str = choice("real_time", "interactive_high", "interactive_low", "data_high",
                           "data", doc="Zenoh priority of the 10 kHz streams",
                           default="real_time")
    express: bool = True
    congestion_control: str = choice("block", "drop", doc="what a full queue does to a frame",
                                     default="block")

    def validate(self, prefix: str, source: str | None) -> None:
        from lau_platform.transport.session import check_endpoint

        for name in ("listen", "connect", "peer_listen"):
            for i, ep in enumerate(getattr(self, name)):
                reason = check_endpoint(ep)
                if reason:
                    raise ConfigError(f"{prefix}.{name}[{i}]", reason, ep, source)
        if not self.listen and not self.connect:
            raise ConfigError(f"{prefix}.listen", "at least one listen or connect endpoint",
                              [], source)
