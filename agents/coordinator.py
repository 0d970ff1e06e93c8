"""Platform coordinator: pose control of z, rx, ry and allocation to the N units.

Pure logic, no transport: one :meth:`Coordinator.tick` takes the platform pose (triple-beam
interferometer) and one :class:`UnitReport` per unit, and returns the force command of every
unit. It is built from the blocks the unit's agent uses (the setpoint profile, the LQR design)
on the nominal platform model of :mod:`lau_platform.platform_model`. Per tick, in this order:

1. Faults: a unit reporting an actuator fault (or configured out, or whose agent the runtime
   lost) leaves service *now*: its column is removed from B, its force is frozen at its last
   command (the agent holds its pressure; the coil is gone), and the QP redistributes in this
   same tick. With three units the DoFs that can still be held are chosen by priority z, rx,
   ry (:func:`~lau_platform.allocation.effectiveness.holdable_dofs`); the others get zero
   weight. A unit whose reports show no fault for :data:`FAULT_CLEAR_TICKS` ticks in a row
   returns (an agent whose coil failed reports the fault for good: only a fault flag its own
   agent does not repeat is undone); a DoF held again starts its profile from the pose.
2. Setpoint profile per DoF (4.1-4.4, :class:`~lau_platform.setpoint_profile.SetpointProfile`
   in m or rad): rate limit, then the first-order filter with pole e^(-w_c Ts); its output
   lags the rate limiter by one tick. The rate limits share the unit speed budget:
   ``v_z = s_z v``, ``v_rx = s_rx v / max|y_i|``, ``v_ry = s_ry v / max|x_i|`` with
   ``s_z + s_rx + s_ry <= 1``, so ``|z_i'| <= v_z + |y_i| v_rx + |x_i| v_ry <= v`` for every
   unit (the filter has a positive impulse response and cannot raise the rate).
3. LQR with integrator per DoF (4.69-4.75, :func:`~lau_platform.lqr.design_lqr`) on
   ``q'' = -a_k q' + v_k``, states scaled to nm / nrad, plus the profile's speed and
   acceleration as feedforward.
4. Feedback linearisation of the rigid body (4.64-4.68 for the platform):
   ``tau_c = -G_p + M_q v + (D - M_q diag(a)) q' - B F_d``: gravity of plate and payload
   (``G_p``; each agent compensates its own mover's weight and magnetic force); the inertia
   of the whole body, movers included; the damping coupling beyond the diagonal the LQR model
   keeps; and the units' reported disturbance estimates mapped through the geometry
   (docs/platform.md and docs/architecture.md, force bookkeeping).
5. Allocation of ``tau_c`` minus the frozen forces of units out of service, within per-unit
   limits from the actuator ranges at the current positions and a rate limit per tick.
6. Anti-windup: a DoF's integrator does not integrate while the last allocation left a part
   of its wrench unallocated (above ``antiwindup_tol``) or while the DoF is not held.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from lau_platform.allocation import AllocationResult, AllocationWeights, Allocator
from lau_platform.allocation.effectiveness import (
    DOF_NAMES,
    ActuatorRange,
    EffectivenessModel,
    force_limits,
)
from lau_platform.allocation.pseudo_inverse import PseudoInverseAllocator
from lau_platform.allocation.qp import QpAllocator
from lau_platform.errors import UsageError
from lau_platform.lqr import LQR_SCALE, design_lqr
from lau_platform.platform_model import platform_body
from lau_platform.platform_params import N_DOF, PlatformConfig
from lau_platform.setpoint_profile import ProfileDesign, SetpointProfile, profile_from_rate

#: Time constant (s) of the null-space hand-over after a bumpless start (N > 3): slow against
#: the 3 Hz frequency split, so the pressures, not the coils, take it.
NULL_HANDOVER_S = 1.0
#: Coordinator ticks in a row without a reported fault after which a unit that left service
#: for a reported fault returns (10 ms at 1 kHz: a fault flag that is not repeated).
FAULT_CLEAR_TICKS = 10
#: Why a unit can be out of service; it is in service when none applies.
OUT_REASONS = ("config", "fault", "lost", "operator")

#: A null-space reference offset whose largest force is at most this (N) is numerically zero:
#: dropped, so that the reference is the plain static share again.
_NEGLIGIBLE_N = 1e-12


class UnitReport(NamedTuple):  # a named tuple, fast to build per tick (see SensorFrame)
    """What a unit's agent reports each coordinator tick."""

    x_mm: float          # mover position (EKF estimate or interferometer), mm
    v_mm_s: float        # mover speed (EKF), mm/s
    f_dist_n: float      # EKF disturbance estimate F_d (4.19-4.35), N, upward positive
    fault: bool = False  # actuator fault (e.g. coil open): leave service


@dataclass(frozen=True)
class CoordinatorOutput:
    """One tick's result: unit force commands (N) and what produced them."""

    tick: int
    f_cmd: np.ndarray
    tau_c: np.ndarray
    reference: np.ndarray
    allocation: AllocationResult
    integrating: tuple[bool, bool, bool]


class PoseProfile:
    """The setpoint profiles of z, rx and ry (4.1)-(4.4) and the pose target they run to."""

    def __init__(self, designs: Sequence[ProfileDesign], ts_s: float) -> None:
        self.dofs = tuple(SetpointProfile(d, 0.0) for d in designs)
        self.ts = ts_s
        self.target = np.zeros(len(self.dofs))

    def reset(self, q: np.ndarray) -> None:
        """Rest at the pose ``q`` (rate limiters and filters settled there; target kept)."""
        for prof, v in zip(self.dofs, q, strict=True):
            prof.reset(float(v))

    def reset_moving(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """At the pose ``q`` moving at ``qd`` (per s), coming to rest at the returned pose
        (:meth:`SetpointProfile.reset_moving`; target kept)."""
        return np.array([prof.reset_moving(float(v), float(w), self.ts)
                         for prof, v, w in zip(self.dofs, q, qd, strict=True)])

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance one tick towards the target; returns (r, r', r'') of the filter outputs
        (m or rad, per s, per s^2)."""
        r = np.array([prof.step(float(t), self.ts)
                      for prof, t in zip(self.dofs, self.target, strict=True)])
        return (r, np.array([prof.speed for prof in self.dofs]),
                np.array([prof.accel for prof in self.dofs]))


class Coordinator:
    """The platform coordinator (module doc). ``cfg`` is a validated PlatformConfig."""

    def __init__(self, cfg: PlatformConfig) -> None:
        self.cfg = cfg
        c = cfg.coordinator
        self.ts = 1.0 / c.rate_hz
        n = cfg.n_units
        self.n = n
        self.x = np.asarray(cfg.units.x_m, dtype=float)
        self.y = np.asarray(cfg.units.y_m, dtype=float)
        self.body = platform_body(cfg)
        # gravity the coordinator compensates: plate + payload (the agents carry their movers)
        self.g_comp = platform_body(cfg, [0.0] * n).gravity_wrench
        self.model_full = EffectivenessModel(tuple(self.x), tuple(self.y), (True,) * n)
        self.b_all = self.model_full.b_full
        self._qd_pinv = np.linalg.pinv(self.b_all.T)  # pose speed from unit speeds (LS)
        self._speed_from_pose = c.speed_source == "pose"
        self._ref_offset: np.ndarray | None = None   # null-space hand-over (bumpless_start)
        self._handover_decay = math.exp(-self.ts / NULL_HANDOVER_S)
        self._q_prev: np.ndarray | None = None
        self._taking_over = False   # take_over on this tick (its speed counts as zero)
        # damping in generalised coordinates, D = B C B^T, and the diagonal the LQR keeps
        self.d_gen = (self.b_all * cfg.plant.c_damp_n_s_m) @ self.b_all.T
        self.a_damp = np.diag(self.body.m_q_inv @ self.d_gen).copy()
        self.d_coupling = self.d_gen - self.body.m_q @ np.diag(self.a_damp)
        self._design_lqr()
        self.profile = PoseProfile(self._profile_designs(), self.ts)
        self.in_service = np.array(cfg.units.in_service, dtype=bool)
        self.out_reasons: list[set[str]] = [set() if ok else {"config"}
                                            for ok in self.in_service]
        self._fault_clear = [0] * n          # fault-free reports in a row, per unit
        self._reheld: set[int] = set()       # DoFs held again: profile restarts at the pose
        self._oring_mm = cfg.control.oring_contact_mm
        self.coil_ok = np.ones(n, dtype=bool)
        self._make_allocator()
        self.f_held = np.zeros(n)
        self.f_prev = np.zeros(n)
        self.xi = np.zeros(N_DOF)  # integral of (r - q), m and rad
        self.integrating = (True, True, True)
        self.tick_count = 0
        self._started = False
        self._target_given = False  # set_target before the first tick
        self._last: CoordinatorOutput | None = None

    # -- design -----------------------------------------------------------------------------
    def _design_lqr(self) -> None:
        """K (one row per DoF) and the continuous closed-loop eigenvalues, (4.69)-(4.75)."""
        c = self.cfg.coordinator
        self.k = np.zeros((N_DOF, N_DOF))
        self.eig_s: list[np.ndarray] = []
        for i, w in enumerate((c.z, c.rx, c.ry)):
            d = design_lqr(w, float(self.a_damp[i]), self.ts, LQR_SCALE)
            self.k[i] = d.k
            self.eig_s.append(np.array(d.eig_s))

    def _profile_designs(self) -> list[ProfileDesign]:
        """Profiles of z (m), rx and ry (rad) within the shared unit speed budget (module doc)."""
        c = self.cfg.coordinator
        v = c.max_unit_speed_mm_s * 1e-3
        rates = (c.speed_share_z * v, c.speed_share_rx * v / float(np.max(np.abs(self.y))),
                 c.speed_share_ry * v / float(np.max(np.abs(self.x))))
        return [profile_from_rate(rate, c.profile_omega_c_rad_s, self.ts) for rate in rates]

    def _make_allocator(self) -> None:
        """Weights, per-unit rate limit and actuator ranges, and the allocation method."""
        cfg = self.cfg
        a = cfg.coordinator.allocation
        self.weights = AllocationWeights((a.w_fz_1_n, a.w_mx_1_nm, a.w_my_1_nm), a.r_1_n)
        self.df = np.full(self.n, a.rate_n_per_tick)
        i_max = a.coil_share * cfg.dac.current_a.max_value * cfg.current.k_current
        self.ranges = [ActuatorRange(cfg.plant.area_m2, max(cfg.dac.pressure_bar.min_value, 0.0),
                                     min(a.p_max_bar, cfg.dac.pressure_bar.max_value,
                                         cfg.pneumatic.supply_bar), i_max,
                                     cfg.plant.weight_n)] * self.n
        model = self.model_full.with_mask(self.in_service, allow_deficient=True)
        self.allocator: Allocator
        if a.method == "qp":
            self.allocator = QpAllocator(model, self.weights, self.df, a.backend)
        else:
            self.allocator = PseudoInverseAllocator(model, self.weights, self.df)
        self._apply_model(model)

    # -- configuration changes --------------------------------------------------------------
    def _apply_model(self, model: EffectivenessModel) -> None:
        """Install an in-service mask; DoFs that cannot be held get zero weight in W, so they
        do not trade against the held ones (R keeps the QP strictly convex)."""
        self.model = model
        # f_ref = static load share of a wrench: linear, so one matrix per in-service set
        self._share = np.column_stack([model.static_load_share(e) for e in np.eye(N_DOF)])
        w_z, w_rx, w_ry = (wk if k in model.held_dofs else 0.0
                           for k, wk in enumerate(self.weights.w))
        self.allocator.set_model(model, AllocationWeights((w_z, w_rx, w_ry), self.weights.r))

    @property
    def target(self) -> np.ndarray:
        """The pose target [z m, rx rad, ry rad] the profiles run to (a copy)."""
        return self.profile.target.copy()

    def set_unit_out(self, i: int, out: bool = True, reason: str = "operator") -> None:
        """Take unit ``i`` out of service for ``reason`` (its force frozen at its last
        command), or clear that reason; the unit is back in service when no reason is left
        (:data:`OUT_REASONS`), and the DoFs it makes holdable again restart their profiles
        from the pose at the next tick (no step back to an old reference)."""
        if not 0 <= i < self.n:
            raise UsageError(f"unit: expected an index in [0, {self.n - 1}], got {i}")
        if reason not in OUT_REASONS:
            raise UsageError(f"reason: expected one of {', '.join(OUT_REASONS)}, got {reason!r}")
        reasons = self.out_reasons[i]
        if out:
            reasons.add(reason)
        else:
            reasons.discard(reason)
        mask = self.in_service.copy()
        mask[i] = not reasons
        if mask[i] == self.in_service[i]:
            return
        self.f_held[i] = 0.0 if mask[i] else self.f_prev[i]
        held = set(self.model.held_dofs)
        self.in_service = mask
        self._apply_model(self.model_full.with_mask(mask, allow_deficient=True))
        self._reheld |= set(self.model.held_dofs) - held

    def _book_fault(self, i: int, fault: bool) -> None:
        """A unit's reported fault flag (module doc, 1.)."""
        if fault:
            self._fault_clear[i] = 0
            if "fault" not in self.out_reasons[i]:
                self.coil_ok[i] = False
                self.set_unit_out(i, True, "fault")
        elif "fault" in self.out_reasons[i]:
            self._fault_clear[i] += 1
            if self._fault_clear[i] >= FAULT_CLEAR_TICKS:
                self.coil_ok[i] = True
                self.set_unit_out(i, False, "fault")

    def unit_heights_mm(self, pose: Sequence[float] | np.ndarray) -> np.ndarray:
        """Every unit's height (mm) at the pose [z m, rx rad, ry rad] (small angles, B^T q)."""
        return (self.b_all.T @ np.asarray(pose, dtype=float)) * 1e3

    def floating(self, reports: Sequence[UnitReport]) -> bool:
        """Whether every unit is above the O-ring contact (``control.oring_contact_mm``): a
        first tick then takes over from the forces the units deliver (bumpless_start)."""
        return all(rep.x_mm >= self._oring_mm for rep in reports)

    def set_initial_forces(self, f_n: Sequence[float] | None = None) -> None:
        """Start from these unit forces (default: the static load share), e.g. when taking
        over a platform that already floats; the rate limit counts from them."""
        f = (self.model.static_load_share(-self.g_comp) if f_n is None
             else np.asarray(f_n, dtype=float))
        if f.shape != (self.n,) or not np.all(np.isfinite(f)):
            raise UsageError(f"initial forces: expected {self.n} finite values (N), got {f_n}")
        self.f_prev = f.copy()

    def bumpless_start(self, f_n: Sequence[float]) -> None:
        """Take over a floating platform whose units already deliver ``f_n`` (N, e.g. from
        their measured pressures): the rate limit counts from them and the integrators start
        where the first tick's wrench equals ``B f`` (with the pose at its reference), so the
        hand-over does not kick the platform."""
        f = np.asarray(f_n, dtype=float)
        if f.shape != (self.n,) or not np.all(np.isfinite(f)):
            raise UsageError(f"initial forces: expected {self.n} finite values (N), got {f_n}")
        self.f_prev = f.copy()
        v = np.linalg.lstsq(self.body.m_q, self.b_all @ f + self.g_comp, rcond=None)[0]
        self.xi = -v / (self.k[:, 2] * LQR_SCALE)
        # N > 3: the measured split may differ from the preferred one in B's null space; hand
        # that part over slowly (time constant NULL_HANDOVER_S) so that the coils, which take
        # every fast force change, do not carry a step in it
        b = self.model.b
        a = self.model.active
        null = np.eye(a.size) - np.linalg.pinv(b) @ b
        off = np.zeros(self.n)
        off[a] = null @ (f[a] - (self._share @ (-self.g_comp))[a])
        # N = 3: no null space, no offset
        self._ref_offset = off if np.any(np.abs(off) > _NEGLIGIBLE_N) else None

    def take_over(self, pose: Sequence[float], f_n: Sequence[float]) -> None:
        """Take over a floating platform at ``pose`` [z m, rx rad, ry rad] whose units deliver
        ``f_n`` (N): :meth:`bumpless_start` from the forces, :meth:`hold_here` at the pose,
        and the pose speed taken as zero for this tick (the platform may still move, its units
        landing on their own), so the output is the wrench the units already deliver; once
        they all follow, :meth:`track` takes a motion left over."""
        self.bumpless_start(f_n)
        self.hold_here(pose)
        self._taking_over = True

    def hold_here(self, pose: Sequence[float]) -> None:
        """Let the profiles rest at ``pose`` and make it the target (unless :meth:`set_target`
        gave one)."""
        q = np.asarray(pose, dtype=float)
        if not self._target_given:
            self.profile.target = q.copy()
        self._started = True
        self.profile.reset(q)

    def track(self, pose: Sequence[float], speed: Sequence[float]) -> None:
        """The profiles at ``pose`` moving at ``speed`` (m/s, rad/s), coming to rest with their
        filter's time constant where the target is put (unless :meth:`set_target` gave one): a
        platform taken over while it still moves (units that were landing) is stopped along
        the profile, not pulled back to where the take-over began."""
        stop = self.profile.reset_moving(np.asarray(pose, dtype=float),
                                         np.asarray(speed, dtype=float))
        if not self._target_given:
            self.profile.target = stop

    def set_target(self, z_m: float | None = None, rx_rad: float | None = None,
                   ry_rad: float | None = None) -> None:
        """Set the pose target; refuses values outside the travel or the tilt limit."""
        c = self.cfg
        lim = c.platform.tilt_limit_urad * 1e-6
        travel_mm = (0.0, c.contact.limiter_mm)
        new = self.profile.target.copy()
        for k, (val, name) in enumerate(((z_m, "z"), (rx_rad, "rx"), (ry_rad, "ry"))):
            if val is None:
                continue
            if not math.isfinite(val):
                raise UsageError(f"{name}: expected a finite number, got {val}")
            if k == 0 and not (travel_mm[0] < val * 1e3 < travel_mm[1]):
                raise UsageError(f"z: expected a height inside the travel ({travel_mm[0]:g}, "
                                 f"{travel_mm[1]:g}) mm, got {val * 1e3:g} mm")
            if k > 0 and abs(val) > lim:
                raise UsageError(f"{name}: expected |{name}| <= {lim * 1e6:g} urad "
                                 f"(platform.tilt_limit_urad), got {val * 1e6:g} urad")
            new[k] = val
        heights_mm = self.unit_heights_mm(new)
        if np.any(heights_mm <= travel_mm[0]) or np.any(heights_mm >= travel_mm[1]):
            raise UsageError("pose: expected every unit inside its travel, got unit heights "
                             + ", ".join(f"{h:.4g}" for h in heights_mm) + " mm")
        self._target_given = True
        self.profile.target = new

    # -- one tick ---------------------------------------------------------------------------
    def tick(self, pose: Sequence[float], reports: Sequence[UnitReport]) -> CoordinatorOutput:
        """One coordinator tick (module doc). ``pose`` = [z m, rx rad, ry rad]."""
        q = self._checked_pose(pose, reports)
        for i, rep in enumerate(reports):
            self._book_fault(i, rep.fault)
        for k in self._reheld:
            self.profile.dofs[k].reset(float(q[k]))
        self._reheld.clear()
        x_mm = np.array([rep.x_mm for rep in reports])
        # Resting on the O-rings (any unit in service below the contact threshold): the
        # agents ramp their force up (lift-off ramp); the reference waits at the pose and the
        # integrators do not wind up, as for one unit (lau_agent, lift-off).
        resting = bool(np.any(x_mm[self.in_service] < self._oring_mm))
        if not self._started or resting:
            self._start_profile(q)
        r, rd, rdd = self.profile.step()
        qd = self._pose_speed(q, reports)
        if self._taking_over:
            qd = np.zeros(N_DOF)
            self._taking_over = False
        # integrators (anti-windup from the previous tick's allocation, and while resting)
        integ = (False, False, False) if resting else self.integrating
        self.xi = self.xi + self.ts * (r - q) * np.asarray(integ, dtype=float)
        s = LQR_SCALE
        v = rdd + self.a_damp * rd - (self.k[:, 0] * (q - r) * s + self.k[:, 1] * (qd - rd) * s
                                      + self.k[:, 2] * self.xi * s)
        f_dist = np.array([rep.f_dist_n for rep in reports])
        tau_c = (-self.g_comp + self.body.m_q @ v + self.d_coupling @ qd
                 - self.b_all @ f_dist)
        res = self._allocate(tau_c, x_mm)
        out = ~self.in_service
        f_cmd = res.f.copy()
        f_cmd[out] = self.f_held[out]
        held = self.model.held_dofs
        tol = self.cfg.coordinator.antiwindup_tol
        i_z, i_rx, i_ry = (bool(k in held and abs(res.unallocated[k]) <= tol) for k in range(N_DOF))
        self.integrating = (i_z, i_rx, i_ry)
        self.f_prev = f_cmd
        self.tick_count += 1
        self._last = CoordinatorOutput(self.tick_count - 1, f_cmd, tau_c, r, res, integ)
        return self._last

    def _checked_pose(self, pose: Sequence[float], reports: Sequence[UnitReport]
                      ) -> np.ndarray:
        q = np.asarray(pose, dtype=float)
        if q.shape != (N_DOF,) or not np.all(np.isfinite(q)):
            raise UsageError(f"pose: expected {N_DOF} finite values [z m, rx rad, ry rad], got "
                             f"{pose}")
        if len(reports) != self.n:
            raise UsageError(f"reports: expected {self.n} unit reports, got {len(reports)}")
        return q

    def _start_profile(self, q: np.ndarray) -> None:
        """Let the profiles rest at the pose ``q``; on the first tick the target is ``q``
        unless :meth:`set_target` gave one."""
        if not self._started:
            if not self._target_given:
                self.profile.target = q.copy()
            self._started = True
        self.profile.reset(q)

    def _pose_speed(self, q: np.ndarray, reports: Sequence[UnitReport]) -> np.ndarray:
        """Speed of the pose: from the pose itself, or from every unit's speed (LS)."""
        if not self._speed_from_pose:
            return self._qd_pinv @ (np.array([rep.v_mm_s for rep in reports]) * 1e-3)
        # backward difference of the triple-beam pose: 0.45 um/s noise at 1 kHz, half a tick
        # of delay; the units' EKF speeds are worse on the platform (docs/platform.md)
        qd = np.zeros(N_DOF) if self._q_prev is None else (q - self._q_prev) / self.ts
        self._q_prev = q.copy()
        return qd

    def _allocate(self, tau_c: np.ndarray, x_mm: np.ndarray) -> AllocationResult:
        """Allocate ``tau_c`` less the frozen forces of the units out of service (module doc)."""
        out = ~self.in_service
        frozen = self.b_all[:, out] @ self.f_held[out]
        f_min, f_max = force_limits(x_mm, self.ranges, self.coil_ok)
        f_ref = self._share @ (-self.g_comp - frozen)
        if self._ref_offset is not None:
            f_ref = f_ref + self._ref_offset
            self._ref_offset = self._ref_offset * self._handover_decay
            if not np.any(np.abs(self._ref_offset) > _NEGLIGIBLE_N):
                self._ref_offset = None
        return self.allocator.allocate(tau_c - frozen, self.f_prev, f_min, f_max, f_ref)

    def held_dof_names(self) -> tuple[str, ...]:
        return tuple(DOF_NAMES[k] for k in self.model.held_dofs)

    def telemetry(self) -> dict[str, Any]:
        """JSON-able state: wrench, allocation, residual, saturation (for queries/records)."""
        o = self._last
        if o is None:
            return {"tick": 0, "started": False}
        a = o.allocation
        return {
            "tick": o.tick, "tau_c": o.tau_c.tolist(), "f_cmd": o.f_cmd.tolist(),
            "unallocated": a.unallocated.tolist(), "saturated": a.saturated.tolist(),
            "rate_limited": a.rate_limited.tolist(), "status": a.status,
            "in_service": self.in_service.tolist(), "held_dofs": list(self.held_dof_names()),
            "out_of_service": {str(i): sorted(r) for i, r in enumerate(self.out_reasons) if r},
            "integrating": list(o.integrating), "reference": o.reference.tolist(),
        }
