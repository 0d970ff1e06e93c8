"""Rigid-body dynamics of the platform in z, rx (tip) and ry (tilt), as pure functions.

Frame, signs and the mass model (:class:`~lau_platform.platform_model.RigidBody`: plate,
payload and the N unit movers, rigidly attached at ``(x_i, y_i)``, as one rigid body) are
:mod:`lau_platform.platform_model`'s; the pose is ``q = [z (m), rx (rad), ry (rad)]``.

Kinematics. ``exact``: the body is rotated by R = Rx(rx) Ry(ry) about the reference point, so
a point (x, y, 0) of the body is at height ``z + y sin(rx) - x sin(ry) cos(rx)``;
``small_angle``: ``z + y rx - x ry`` (= B^T q). At 50 urad on a 0.12 m radius the two differ by
~0.15 pm; at 1 mrad by 60 nm, which is why ``exact`` is the default in the simulator.

Dynamics (Lagrange, vertical motion only; the planar x/y/rz drive is not modelled):
``M_q q'' = J(q)^T f_units - m_tot g a_c`` with the body's ``M_q`` and gravity, ``J`` the
Jacobian of the unit heights. ``M_q`` is kept at its q = 0 value: its change is of order
rx^2 ~ 1e-6 relative at 1 mrad. Unit forces ``f_units`` (upward, N) are everything the units
apply at their attachment points except the movers' weight, which is part of the body:
pressure, coil, magnetic, damping, contact.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numba
import numpy as np

from lau_platform.platform_model import RigidBody
from lau_platform.platform_params import N_DOF, PlatformConfig
from lau_platform.rng import child_rng
from sim.draws import BLOCK, SeededDraws

#: Chord steps of the exact pose inversion from the beams (see ``measure``).
_CHORD_STEPS = 4
#: A beam's row of draws: the index of its next draw, then the block.
BEAM_INDEX, BEAM_DRAWS = range(2)


def point_heights(q: Sequence[float] | np.ndarray, x: np.ndarray, y: np.ndarray, exact: bool
                  ) -> np.ndarray:
    """Heights (m) of body points (x, y, 0) at pose ``q`` (module doc)."""
    z, rx, ry = float(q[0]), float(q[1]), float(q[2])
    if exact:
        return z + y * math.sin(rx) - x * math.sin(ry) * math.cos(rx)
    return z + y * rx - x * ry


def point_jacobian(q: Sequence[float] | np.ndarray, x: np.ndarray, y: np.ndarray, exact: bool
                   ) -> np.ndarray:
    """d(heights)/dq, shape (N, 3); equals B^T for small angles."""
    rx, ry = float(q[1]), float(q[2])
    if exact:
        srx, crx, sry, cry = math.sin(rx), math.cos(rx), math.sin(ry), math.cos(ry)
        return np.column_stack([np.ones_like(x), y * crx + x * sry * srx, -x * cry * crx])
    return np.column_stack([np.ones_like(x), y, -x])


def accel(q: np.ndarray, f_units: np.ndarray, body: RigidBody, x: np.ndarray, y: np.ndarray,
          exact: bool) -> np.ndarray:
    """q'' = M_q^-1 (J^T f_units - m g a_c) (module doc)."""
    jac = point_jacobian(q, x, y, exact)
    return body.m_q_inv @ (jac.T @ f_units + body.gravity_wrench)


UnitForceFn = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


def rk4_step(t: float, q: np.ndarray, qd: np.ndarray, h: float, force: UnitForceFn,
             body: RigidBody, x: np.ndarray, y: np.ndarray, exact: bool
             ) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step of the rigid body; ``force(t, z_units, zd_units)`` gives the unit forces."""

    def deriv(tt: float, qq: np.ndarray, vv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        jac = point_jacobian(qq, x, y, exact)
        zi = point_heights(qq, x, y, exact)
        f = force(tt, zi, jac @ vv)
        return vv, body.m_q_inv @ (jac.T @ f + body.gravity_wrench)

    k1q, k1v = deriv(t, q, qd)
    k2q, k2v = deriv(t + h / 2, q + h / 2 * k1q, qd + h / 2 * k1v)
    k3q, k3v = deriv(t + h / 2, q + h / 2 * k2q, qd + h / 2 * k2v)
    k4q, k4v = deriv(t + h, q + h * k3q, qd + h * k3v)
    return (q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q),  # RK4 weights h/6 (1, 2, 2, 1)
            qd + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v))


def pose_from_heights(h: Sequence[float], x: np.ndarray, y: np.ndarray, exact: bool,
                      iterations: int = 3) -> np.ndarray:
    """Invert three point heights to the pose (beams of the triple-beam interferometer).

    Small angles: one linear solve of ``h = B^T q``. Exact: Newton iterations from it (the
    small-angle answer is already within ~R theta^2 of the truth).
    """
    b_t = np.column_stack([np.ones_like(x), y, -x])
    hh = np.asarray(h, dtype=float)
    q = np.linalg.solve(b_t, hh)
    if exact:
        for _ in range(iterations):
            q = q - np.linalg.solve(point_jacobian(q, x, y, True),
                                    point_heights(q, x, y, True) - hh)
    return q


@numba.njit(cache=True)
def _beam_height(z: float, rx: float, ry: float, bx: float, by: float, exact: bool) -> float:
    """Height of the body point under beam ``(bx, by)`` (module doc: exact or small-angle)."""
    if exact:
        return z + by * math.sin(rx) - bx * math.sin(ry) * math.cos(rx)
    return z + by * rx - bx * ry


@numba.njit(cache=True)
def beam_pose(z: float, rx: float, ry: float, noise_m: np.ndarray, beams: np.ndarray,
              inv: np.ndarray, res_m: float, exact: bool, read: np.ndarray
              ) -> tuple[float, float, float]:
    """The three beams' readings (``read``, m: height plus ``noise_m``, in counts of
    ``res_m``) at pose ``(z, rx, ry)`` and the pose reconstructed from them (compiled):
    the small-angle inverse ``inv`` (row by row) of h = B^T q, then with ``exact`` chord
    iterations with it (converging by a factor ~|angle| per step: four steps reach round-off
    below 1 mrad), instead of :func:`pose_from_heights`' Newton steps."""
    for j in range(3):
        h = _beam_height(z, rx, ry, beams[j, 0], beams[j, 1], exact) + noise_m[j]
        read[j] = np.rint(h / res_m) * res_m      # rint: half to even, as Python's round()
    h0, h1, h2 = read[0], read[1], read[2]
    qz = inv[0] * h0 + inv[1] * h1 + inv[2] * h2
    qx = inv[3] * h0 + inv[4] * h1 + inv[5] * h2
    qy = inv[6] * h0 + inv[7] * h1 + inv[8] * h2
    if exact:
        for _ in range(_CHORD_STEPS):
            e0 = _beam_height(qz, qx, qy, beams[0, 0], beams[0, 1], exact) - h0
            e1 = _beam_height(qz, qx, qy, beams[1, 0], beams[1, 1], exact) - h1
            e2 = _beam_height(qz, qx, qy, beams[2, 0], beams[2, 1], exact) - h2
            qz -= inv[0] * e0 + inv[1] * e1 + inv[2] * e2
            qx -= inv[3] * e0 + inv[4] * e1 + inv[5] * e2
            qy -= inv[6] * e0 + inv[7] * e1 + inv[8] * e2
    return qz, qx, qy


@numba.njit(cache=True)
def beams_used_up(draws: np.ndarray) -> bool:
    """Whether a beam's block of draws (``draws[j]``: :class:`BeamNoise`) is used up."""
    return bool((draws[:, BEAM_INDEX] >= BLOCK).any())


@numba.njit(cache=True)
def beam_measure(z: float, rx: float, ry: float, draws: np.ndarray, beams: np.ndarray,
                 inv: np.ndarray, res_m: float, exact: bool, read: np.ndarray
                 ) -> tuple[float, float, float]:
    """:func:`beam_pose` with each beam's next draw of noise (m) taken from its block in
    ``draws`` (none may be used up: :func:`beams_used_up`)."""
    noise = np.empty(draws.shape[0])
    for j in range(draws.shape[0]):
        i = int(draws[j, BEAM_INDEX])
        noise[j] = draws[j, BEAM_DRAWS + i]
        draws[j, BEAM_INDEX] = i + 1
    return beam_pose(z, rx, ry, noise, beams, inv, res_m, exact, read)


class BeamNoise(SeededDraws):
    """One beam's white noise (m): a block of seeded draws (:mod:`sim.draws`)."""

    __slots__ = ()
    INDEX, DRAWS = BEAM_INDEX, BEAM_DRAWS


class TripleBeamInterferometer:
    """Three interferometer beams under the platform: quantised noisy heights -> pose.

    Each beam reads its height with white noise (``child_rng(seed, "platform_ifm", j)``, one
    block of draws per beam in the rows of :attr:`draws`) and counts of ``resolution_nm``;
    :meth:`measure` returns the pose as the coordinator sees it and the three raw readings
    (:func:`beam_measure`). :attr:`kernel_args` are its arrays for compiled callers.
    """

    def __init__(self, cfg: PlatformConfig, seed: int | None = None) -> None:
        c = cfg.platform_interferometer
        self.x = np.asarray(c.beam_x_m, dtype=float)
        self.y = np.asarray(c.beam_y_m, dtype=float)
        self.res_m = c.resolution_nm * 1e-9
        self.noise_m = c.noise_std_nm * 1e-9
        self.exact = cfg.platform.kinematics == "exact"
        s = cfg.meta.seed if seed is None else seed
        self.draws = np.zeros((N_DOF, BEAM_DRAWS + BLOCK))
        self._noise = []
        for j in range(N_DOF):
            beam = BeamNoise(child_rng(s, "platform_ifm", j), self.noise_m, BEAM_DRAWS + BLOCK)
            beam.bind(self.draws[j])
            self._noise.append(beam)
        self.draws[:, BEAM_INDEX] = BLOCK    # the first measure fills the blocks
        self._beams = np.column_stack([self.x, self.y])
        self._inv = np.linalg.inv(np.column_stack([np.ones(N_DOF), self.y, -self.x])).ravel()
        self.kernel_args = (self.draws, self._beams, self._inv, self.res_m, self.exact)

    def refill(self) -> None:
        """A fresh block of draws for every beam that has used up its block."""
        for beam in self._noise:
            beam.refill_if_used()

    def measure(self, q: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pose [z m, rx rad, ry rad] reconstructed from the beams, beam readings m)."""
        self.refill()
        read = np.empty(N_DOF)
        qz, qx, qy = beam_measure(float(q[0]), float(q[1]), float(q[2]), *self.kernel_args,
                                  read)
        return np.array([qz, qx, qy]), read
