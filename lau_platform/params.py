"""Parameters of the LAU bench, as frozen dataclasses with units and ranges (defined once).

Each dataclass is one TOML table of ``config/thesis_bench.toml``; :mod:`lau_platform.config`
validates a file against these declarations. Units are SI unless the key says otherwise
(``_mm``, ``_bar``, ``_ma``, ``_nm``), following the thesis where it works in those units.
Table and equation numbers refer to the thesis (its parameter digest, ``PARAMETERS.md``, is
kept beside the repository, not in it).
"""

from __future__ import annotations

import itertools
import re
from dataclasses import field

from lau_platform.config import choice, config_dataclass, quantity
from lau_platform.errors import ConfigError

#: Pa per bar.
BAR_TO_PA = 1.0e5

#: Operating point of the thesis's nanometre experiments, Sec. 5.2 and Fig. 5.6-5.8 (mm).
NM_OPERATING_POINT_MM = 2.555


@config_dataclass
class MetaConfig:
    """Identity of a run: platform name (Zenoh key prefix) and the master random seed."""

    platform: str
    seed: int = quantity("", 0, 2**63 - 1, "master seed; every random source derives from it")
    description: str

    def validate(self, prefix: str, source: str | None) -> None:
        if not KEY_CHUNK_RE.match(self.platform):
            raise ConfigError(f"{prefix}.platform" if prefix else "platform", KEY_CHUNK_TEXT,
                              self.platform, source)


#: One chunk of a Zenoh key (platform name, unit or process id): ``lau/<platform>/...`` must
#: stay one level, and ``*``, ``$``, ``?``, ``#`` are wildcards or reserved in key expressions.
KEY_CHUNK_RE = re.compile(r"^[A-Za-z0-9_\-]{1,32}$")
KEY_CHUNK_TEXT = "1-32 characters of A-Z a-z 0-9 _ - (one Zenoh key chunk)"


@config_dataclass
class SimulationConfig:
    """Fixed-step simulation settings."""

    # Range: what is tested to work. The controllers are derived for the configured Ts (thesis
    # 1e-4 s); mm-step settles in 3.4-3.5 s from 1e-5 to 2e-3 s and never at 5e-3 s, and the
    # plant is checked at 5e-5, 1e-4 and 1e-3 s (the characteristic curve runs at 1 ms).
    ts_s: float = quantity("s", 1e-5, 1e-3, "controller/plant sample time, Ts (Table 2.1: 1e-4)")
    substeps: int = quantity("", 1, 64, "mechanical integration sub-steps per sample")
    actuation_delay_ticks: int = quantity(
        "ticks", 0, 1, "0: command k acts during [k, k+1); 1: command k acts from k+1"
    )


#: Actuation delays the runtime and the agent implement (ticks; lau_platform.actuation). Here,
#: with the schema, and not beside the delay's kernels: the programs that only read a config
#: (telemetry, move, launch) check it without importing numba.
DELAYS = (0, 1)


def check_delay(delay_ticks: int) -> int:
    """``delay_ticks`` if it is one of :data:`DELAYS`, else a ConfigError naming the key."""
    if delay_ticks not in DELAYS:
        raise ConfigError("simulation.actuation_delay_ticks", "0 or 1 ticks", delay_ticks)
    return delay_ticks


@config_dataclass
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


@config_dataclass
class PneumaticConfig:
    """Pressure controller + air line, G_pneumatic(s) = k / (s^2 + a1 s + a0), eq. (2.16)."""

    gain_k_1_s2: float = quantity("1/s^2", 1.0, 1e7, "numerator of (2.16): 9001.4")
    a1_1_s: float = quantity("1/s", 0.0, 1e5, "s-coefficient of the denominator: 116.64")
    a0_1_s2: float = quantity("1/s^2", 1.0, 1e7, "constant of the denominator: 9001.4")
    supply_bar: float = quantity("bar", 0.0, 10.0, "supply pressure (pressure never exceeds it)")


@config_dataclass
class CurrentConfig:
    """Current controller G_current(s) = b / (s + a), eq. (2.19)."""

    gain_b_1_s: float = quantity("1/s", 1.0, 1e7, "numerator of (2.19): 24159.045")
    pole_a_1_s: float = quantity("1/s", 1.0, 1e7, "pole of (2.19): 26465.29")

    @property
    def k_current(self) -> float:
        """DC gain K_current = b / a (2.19), 0.91286 on the bench."""
        return self.gain_b_1_s / self.pole_a_1_s


@config_dataclass
class DacChannel:
    """One 16-bit D/A channel: quantisation and clipping of a setpoint."""

    bits: int = quantity("bit", 1, 32, "resolution")
    min_value: float = quantity("(channel unit)", None, None, "lowest output (clipped below)")
    max_value: float = quantity("(channel unit)", None, None, "highest output (clipped above)")

    @property
    def lsb(self) -> float:
        """Quantisation step: full range / 2^bits.

        The DS1104 DACs are two's-complement converters (codes -2^(bits-1) .. 2^(bits-1)-1 over
        the symmetric range), so zero is a code and the top of the range is one LSB short of
        ``max_value``: 2.66 A / 65536 = 40.588 uA, 2 bar / 65536 = 30.518 ubar (section 2.1).
        """
        return (self.max_value - self.min_value) / 2**self.bits

    def validate(self, prefix: str, source: str | None) -> None:
        if self.max_value <= self.min_value:
            raise ConfigError(
                f"{prefix}.max_value", f"a number > min_value ({self.min_value:g})",
                self.max_value, source,
            )


@config_dataclass
class DacConfig:
    """The two setpoint DACs of the dSPACE DS1104 (section 2.1)."""

    pressure_bar: DacChannel
    current_a: DacChannel


@config_dataclass
class InterferometerConfig:
    """SIOS SP-2000 laser interferometer (sections 2.1-2.2)."""

    resolution_nm: float = quantity("nm", 1e-3, 100.0, "count size after interpolation: 0.3955")
    noise_std_nm: float = quantity("nm", 0.0, 100.0, "white read noise before quantisation")
    drift_nm_per_s: float = quantity("nm/s", -100.0, 100.0, "slow linear drift of the reading")
    max_speed_mm_s: float = quantity("mm/s", 0.01, 1000.0, "above it counts are lost: 1.977")
    count_loss_fraction: float = quantity(
        "", 0.0, 1.0, "fraction of the over-speed travel lost per sample while too fast"
    )


@config_dataclass
class EncoderConfig:
    """Numerik Jena LIK4 linear encoder (section 2.1)."""

    resolution_um: float = quantity("um", 1e-3, 1000.0, "count size: 1")


@config_dataclass
class PressureDisturbanceConfig:
    """Coloured output pressure disturbance d_p of eq. (2.18)."""

    enabled: bool
    model: str = choice("ou", doc="ou: first-order Gauss-Markov (Ornstein-Uhlenbeck)")
    std_bar: float = quantity("bar", 0.0, 0.1, "stationary standard deviation of d_p")
    corr_time_s: float = quantity("s", 1e-4, 1e4, "correlation time of d_p", lo_open=True)
    offset_bar: float = quantity("bar", -0.1, 0.1, "constant part of d_p")
    reference_bar: float = quantity(
        "bar", 0.01, 2.0, "setpoint at which std/offset hold; d_p scales with setpoint/ref"
    )


@config_dataclass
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
        lo, hi = self.poly_lo_mm, self.poly_hi_mm
        for xs in ANCHOR_LISTS:
            x = getattr(self, xs)
            if not x or x[0] > lo or x[-1] < hi:
                raise ConfigError(f"{prefix}.{xs}", f"anchors on both sides of the polynomial "
                                  f"band [{lo:g}, {hi:g}] mm", list(x), source)
            inside = [v for v in x if lo < v < hi]
            if inside:
                raise ConfigError(f"{prefix}.{xs}", f"positions outside the polynomial band "
                                  f"({lo:g}, {hi:g}) mm (inside: {inside})", list(x), source)
            if x[0] != TRAVEL_START_MM:
                raise ConfigError(f"{prefix}.{xs}", f"a first anchor at the travel start "
                                  f"{TRAVEL_START_MM:g} mm (rest on the O-ring)", list(x), source)


#: The three anchor lists of ``MagneticConfig`` (positions, mm).
ANCHOR_LISTS = ("up_anchor_x_mm", "down_anchor_x_mm", "kmotor_anchor_x_mm")
#: Lower travel end: the mover rests on the base O-ring at 0 mm (Table 2.1, section 2.3.1).
TRAVEL_START_MM = 0.0


def check_travel_ends(mag: MagneticConfig, contact: ContactConfig, prefix: str,
                      source: str | None) -> None:
    """Cross-check of the ``magnetic`` and ``contact`` tables: every anchor list ends at the
    upper travel end, the limiter ``contact.limiter_mm`` (the branches merge there)."""
    pre = f"{prefix}." if prefix else ""
    for xs in ANCHOR_LISTS:
        x = getattr(mag, xs)
        if x[-1] != contact.limiter_mm:
            raise ConfigError(f"{pre}magnetic.{xs}", f"a last anchor at the travel end "
                              f"{pre}contact.limiter_mm = {contact.limiter_mm:g} mm", list(x),
                              source)


@config_dataclass
class ContactConfig:
    """End stops: the base O-ring at 0 mm and the test-frame limiter cushion at 10.5 mm."""

    oring_free_mm: float = quantity("mm", 0.0, 1.0, "O-ring surface when unloaded (36.48 um)")
    oring_stiffness_n_m: float = quantity("N/m", 1e2, 1e9, "O-ring stiffness", lo_open=True)
    oring_damping_n_s_m: float = quantity("N*s/m", 0.0, 1e6, "O-ring damping")
    limiter_mm: float = quantity("mm", 1.0, 20.0, "limiter cushion surface")
    limiter_stiffness_n_m: float = quantity("N/m", 1e2, 1e9, "cushion stiffness", lo_open=True)
    limiter_damping_n_s_m: float = quantity("N*s/m", 0.0, 1e6, "cushion damping")


@config_dataclass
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
    control: ControlConfig
    zenoh: ZenohConfig = field(default_factory=lambda: ZenohConfig())

    def validate(self, prefix: str, source: str | None) -> None:
        check_travel_ends(self.magnetic, self.contact, prefix, source)


# --------------------------------------------------------------------------------------------
# Control stack of Fig. 4.1. Two tunings live side by side: ``thesis`` (the published
# design parameters, chapters 3-5) and ``improved`` (ours). Gains and filters are *derived* from
# these design parameters at start-up (lau_platform.lqr, .pi_lead, ...), never pasted.


@config_dataclass
class ProfileConfig:
    """Setpoint profile (4.1)-(4.4): speed saturation, then a first-order low-pass."""

    rate_max_mm_s: float = quantity("mm/s", 1e-3, 1.977, "speed saturation r_dot_max (4.1)-(4.3)",
                                    lo_open=True)
    omega_c_rad_s: float = quantity("rad/s", 1.0, 3000.0, "filter cut-off w_c; pole e^(-w_c Ts)")


@config_dataclass
class EkfConfig:
    """EKF disturbance observer (4.19)-(4.35), states [x nm, v nm/s, F_d N, dF_d/dt N/s]."""

    q_pos_nm2: float = quantity("nm^2", 0.0, 1e15, "Q[0,0] (4.34): 1e9")
    q_vel_nm2_s2: float = quantity("nm^2/s^2", 0.0, 1e18, "Q[1,1] (4.34): 1e11")
    q_force_n2: float = quantity("N^2", 0.0, 1e9, "Q[2,2] (4.34): 1e3")
    q_dforce_n2_s2: float = quantity("N^2/s^2", 0.0, 1e9, "Q[3,3] (4.34): 1e2")
    r_nm2: float = quantity("nm^2", 0.0, 1e9, "measurement variance R (4.35): 1e-3", lo_open=True)


@config_dataclass
class LqrConfig:
    """LQR with integrator (4.69)-(4.75) on the nm-scaled model; weights of (4.71)-(4.72)."""

    q_pos: float = quantity("1/nm^2", 0.0, 1e12, "Q[0,0] on the position (4.71): 0.5")
    q_vel: float = quantity("s^2/nm^2", 0.0, 1e12, "Q[1,1] on the speed (4.71): 5")
    q_int: float = quantity("1/(nm^2 s^2)", 0.0, 1e12, "Q[2,2] on the integral (4.71): 500",
                            lo_open=True)
    r: float = quantity("s^4/m^2", 1e-6, 1e30, "R on v (4.72): 1e15", lo_open=True)


@config_dataclass
class PiLeadConfig:
    """PI with lead compensation (4.78)-(4.87); K_p = w_s^2, K_i = (C/m) K_p (4.81)-(4.82)."""

    omega_s_rad_s: float = quantity("rad/s", 0.1, 2000.0, "double-integrator crossover w_s: 10",
                                    lo_open=True)
    omega_p_rad_s: float = quantity("rad/s", 0.1, 20000.0, "lead pole 1/T (4.86): 55",
                                    lo_open=True)
    lead_ratio_a: float = quantity("", 1.0, 1000.0, "lead ratio a > 1 (4.87): 12", lo_open=True)


@config_dataclass
class AllocationConfig:
    """Dynamic control allocation, chapter 3: frequency split and KF compensation."""

    lpf_order: int = quantity("", 1, 8, "Butterworth order (3.39): 3")
    lpf_cutoff_hz: float = quantity("Hz", 0.01, 1000.0, "Butterworth cut-off (3.39): 3",
                                    lo_open=True)
    kf_q_u: float = quantity("bar^2", 0.0, 1e6, "Q_u of the virtual input (3.56): 1", lo_open=True)
    kf_q_act_p: float = quantity("bar^2", 0.0, 1e6, "Q_act[0,0] (3.55): 1e-5")
    kf_q_act_dp: float = quantity("bar^2/s^2", 0.0, 1e6, "Q_act[1,1] (3.55): 1")
    kf_r: float = quantity("bar^2", 0.0, 1e6, "R of the command 'measurement' (3.57): 1e-3",
                           lo_open=True)
    coil_desaturation_rad_s: float = quantity(
        "rad/s", 0.0, 100.0, "integrator moving the coil's slow share to the pressure "
        "(lau_platform/frequency_split.py); 0 = the thesis split (3.37)-(3.38)", default=0.0)


@config_dataclass
class OutputConfig:
    """What the agent does between its commands and the DACs (improvements, docs/validation.md).

    ``dac_shaping``: ``none`` sends the raw commands (the DAC rounds them, as in the thesis);
    ``error_feedback`` rounds them to the DAC grid itself with first-order error feedback
    (sigma-delta), pushing the rounding error to high frequencies where the pneumatic line and
    the mover filter it out. ``coil_quantisation_compensation`` lets the coil cancel the force of
    the pressure rounding error as the nominal pneumatic model (4.23) predicts it.
    ``reference_feedforward`` adds the profile's acceleration and damping force to v.
    """

    dac_shaping: str = choice("none", "error_feedback", doc="DAC rounding strategy")
    coil_quantisation_compensation: bool
    reference_feedforward: bool


@config_dataclass
class TuningConfig:
    """One complete set of design parameters of the control stack of Fig. 4.1."""

    controller: str = choice("pi_lead", "lqr", doc="high-level linear controller (4.4.2)")
    profile: ProfileConfig
    ekf: EkfConfig
    lqr: LqrConfig
    pi_lead: PiLeadConfig
    allocation: AllocationConfig
    output: OutputConfig


@config_dataclass
class ControlConfig:
    """The control stack: shared limits plus the two tunings."""

    default_tuning: str = choice("thesis", "improved", doc="tuning used when none is given")
    oring_contact_mm: float = quantity(
        "mm", 0.0, 1.0, "below this estimated position the mover rests on the O-ring: the "
        "integrators are frozen (anti-windup)")
    liftoff_force_rate_n_s: float = quantity(
        "N/s", 0.01, 1000.0, "rate of the commanded force ramp while lifting off the O-ring",
        lo_open=True)
    thesis: TuningConfig
    improved: TuningConfig
    platform_disturbance: str = choice(
        "pressure", "ekf", doc="platform mode: the F_d the agent reports; 'pressure': "
        "A (p_sensor - p_model), the unit's own pressure disturbance; 'ekf': the EKF's F_d "
        "with the commanded force as known load (docs/platform.md)", default="pressure")
    fault_hold_omega_rad_s: float = quantity(
        "rad/s", 0.1, 100.0, "platform mode, coil failed: bandwidth of the pneumatic-only hold "
        "of the unit's own height (docs/platform.md)", lo_open=True, default=5.0)
    local_hold_omega_rad_s: float = quantity(
        "rad/s", 1.0, 200.0, "platform mode, coordinator lost: crossover of the unit's local "
        "height hold (docs/platform.md)", default=50.0)
    coordinator_lost_hold_s: float = quantity(
        "s", 0.0, 3600.0, "platform mode, coordinator lost: how long the unit holds its own "
        "height before it lands (docs/platform.md)", default=5.0)
    landing_speed_mm_s: float = quantity(
        "mm/s", 0.0, 0.75, "platform mode, coordinator lost: speed at which the held height "
        "descends to the O-ring once coordinator_lost_hold_s has passed; the units follow it up "
        "to 30 % faster (docs/platform.md), so at most 0.75 keeps the landing below 1 mm/s",
        lo_open=True, default=0.5)


#: Transports accepted in endpoints. Anything else (udp multicast, serial, ...) is refused so
#: that a typo cannot silently open an unexpected socket.
_ENDPOINT_RE = re.compile(
    r"^(?:(?P<tcp>tcp|tls|quic)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(?P<port>\d{1,5})"
    r"|unixsock-stream/(?P<path>/\S+))(?:[?#].*)?$"
)


def check_endpoint(endpoint: str) -> str:
    """Return ``""`` if ``endpoint`` is a usable Zenoh locator, else what was expected."""
    m = _ENDPOINT_RE.match(endpoint)
    if not m:
        return ("an endpoint like 'tcp/127.0.0.1:7447' or 'unixsock-stream/<absolute path>'")
    if m.group("port") is not None and not 0 <= int(m.group("port")) <= 65535:  # TCP/UDP
        return "a port in [0, 65535]"
    return ""


#: Frame kinds the fault injection can act on (lau_platform.transport.faults).
FRAME_KINDS = ("sensor", "actuator", "pose", "report", "force")


@config_dataclass
class FrameFaultsConfig:
    """Frame faults injected where frames are published (:mod:`lau_platform.transport.faults`,
    docs/faults.md): each key of the listed kinds has its own random stream, seeded from
    ``meta.seed``, the process and the key; one frame has at most one fault."""

    kinds: tuple[str, ...] = field(default=(), metadata={
        "choices": FRAME_KINDS, "doc": "frame kinds affected (none: injection off)"})
    drop_fraction: float = quantity("", 0.0, 1.0, "fraction of frames never sent", default=0.0)
    duplicate_fraction: float = quantity("", 0.0, 1.0, "fraction of frames sent twice",
                                         default=0.0)
    reorder_fraction: float = quantity(
        "", 0.0, 1.0, "fraction of frames held back and sent after the next frame on the same "
        "key", default=0.0)
    delay_fraction: float = quantity("", 0.0, 1.0, "fraction of frames sent delay_ms late",
                                     default=0.0)
    delay_ms: float = quantity("ms", 0.0, 1000.0, "how late a delayed frame is sent",
                               default=2.0)

    def validate(self, prefix: str, source: str | None) -> None:
        total = (self.drop_fraction + self.duplicate_fraction + self.reorder_fraction
                 + self.delay_fraction)
        if total > 1.0:
            raise ConfigError(f"{prefix}.drop_fraction", "fractions drop + duplicate + reorder "
                              "+ delay <= 1 (one fault per frame)", total, source)


@config_dataclass
class SupervisionConfig:
    """What ``lau-platform launch`` does when one of its children exits on its own
    (docs/platform.md, supervision)."""

    restart: str = choice("on_failure", "never", doc="on_failure: restart an agent or the "
                          "coordinator that exited with a non-zero code or a signal",
                          default="on_failure")
    max_restarts: int = quantity("", 0, 1000, "restarts of one child before launch gives it up",
                                 default=3)
    restart_delay_s: float = quantity("s", 0.0, 60.0, "wait before a child is restarted",
                                      default=0.5)


@config_dataclass
class ZenohConfig:
    """Zenoh session and distributed-runtime settings (docs/protocol.md).

    Peer mode, multicast scouting off, explicit endpoints: the simulator listens on ``listen``;
    every other process listens on ``peer_listen`` (port 0: any free port) and connects to
    ``listen`` (+ ``connect``). With ``gossip`` the peers learn each other's listen locators
    through the simulator and link up directly (Zenoh peers do not forward for one another).
    That mesh is the open mode (``--open``, loopback only). Secured (the default of
    ``launch``; docs/security.md) every process but the simulator opens a Zenoh *client*
    session to ``listen`` with its credential (``--credentials`` or ``credentials``, a folder
    made by ``lau-platform credentials``; relative to this config file), and the simulator,
    the hub, checks each message against the access-control table. Moving a process to another
    machine is a change of these endpoints (and a copy of its credential) only.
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
    lowlatency: bool = True   # Zenoh low-latency unicast transport (disables QoS/priorities)
    estimate_every_ticks: int = quantity(
        "ticks", 1, 100000, "an agent publishes an ESTIMATE frame on ticks k with k % this == 0 "
        "(10 = 1 kHz at Ts = 0.1 ms, the coordinator rate); records use the agent's signal log",
        default=10)
    signal_log_max_mb: float = quantity(
        "MB", 1.0, 65536.0, "largest signal log one process keeps for a recorded run (a longer "
        "distributed run fails with an incomplete log instead of growing without bound)",
        default=1024.0)
    faults: FrameFaultsConfig = field(default_factory=lambda: FrameFaultsConfig())
    supervision: SupervisionConfig = field(default_factory=lambda: SupervisionConfig())
    credentials: str = ""   # credentials folder (docs/security.md), relative to this file
    telemetry_cache_ms: float = quantity(
        "ms", 0.0, 10000.0, "a process answers telemetry queries from a copy at most this old",
        default=100.0)
    telemetry_client_rate_hz: float = quantity(
        "1/s", 0.1, 100000.0, "telemetry queries per second the simulator (the hub) passes on "
        "from one client session; the others end at once without an answer", default=50.0)

    def validate(self, prefix: str, source: str | None) -> None:
        for name in ("listen", "connect", "peer_listen"):
            for i, ep in enumerate(getattr(self, name)):
                reason = check_endpoint(ep)
                if reason:
                    raise ConfigError(f"{prefix}.{name}[{i}]", reason, ep, source)
        if not self.listen and not self.connect:
            raise ConfigError(f"{prefix}.listen", "at least one listen or connect endpoint",
                              [], source)
