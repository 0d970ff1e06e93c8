"""Rigid-body kinematics and the triple-beam interferometer (sim.platform_dynamics)."""

from __future__ import annotations

import numpy as np

from lau_platform.platform_params import PlatformConfig
from lau_platform.rng import child_rng
from sim.draws import BLOCK
from sim.platform_dynamics import TripleBeamInterferometer, point_heights, pose_from_heights


def test_exact_kinematics_and_beam_inversion() -> None:
    x = np.array([0.05, -0.05, 0.0])
    y = np.array([0.03, 0.03, -0.06])
    q = np.array([2.5e-3, 50e-6, -40e-6])
    # independent: rotate the points with explicit matrices R = Rx(rx) Ry(ry)
    rx, ry = q[1], q[2]
    rot_x = np.array([[1, 0, 0], [0, np.cos(rx), -np.sin(rx)], [0, np.sin(rx), np.cos(rx)]])
    rot_y = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    pts = (rot_x @ rot_y @ np.vstack([x, y, np.zeros(3)]))[2] + q[0]
    np.testing.assert_allclose(point_heights(q, x, y, True), pts, atol=1e-16)
    small = point_heights(q, x, y, False)
    assert np.max(np.abs(small - pts)) < 1e-12  # ~0.15 pm at 50 urad
    np.testing.assert_allclose(pose_from_heights(pts, x, y, True), q, atol=1e-15)


def test_triple_beam_noise_and_quantisation(cfg3: PlatformConfig) -> None:
    ifm = TripleBeamInterferometer(cfg3)
    q = np.array([2.5e-3, 10e-6, -5e-6])
    reads = np.array([ifm.measure(q)[1] for _ in range(4000)])
    counts = reads / (cfg3.platform_interferometer.resolution_nm * 1e-9)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    std_nm = reads.std(axis=0) * 1e9
    # white 0.30 nm plus quantisation (0.3955^2/12) -> ~0.32 nm
    expect = np.hypot(0.30, 0.3955 / np.sqrt(12))
    np.testing.assert_allclose(std_nm, expect, rtol=0.1)


def test_triple_beam_noise_is_each_beams_seeded_stream_across_blocks(
        cfg3: PlatformConfig) -> None:
    # independent: the heights from point_heights, the noise as single draws from each beam's
    # own seeded generator, the counts rounded half to even; over two blocks of draws
    c = cfg3.platform_interferometer
    ifm = TripleBeamInterferometer(cfg3)
    q = np.array([2.5e-3, 10e-6, -5e-6])
    n = 2 * BLOCK + 7
    reads = np.array([ifm.measure(q)[1] for _ in range(n)])
    rngs = [child_rng(cfg3.meta.seed, "platform_ifm", j) for j in range(3)]
    noise = np.array([[c.noise_std_nm * 1e-9 * float(r.standard_normal()) for r in rngs]
                      for _ in range(n)])
    h = point_heights(q, np.asarray(c.beam_x_m), np.asarray(c.beam_y_m), True)
    res_m = c.resolution_nm * 1e-9
    np.testing.assert_array_equal(np.rint(reads / res_m), np.rint((h + noise) / res_m))
