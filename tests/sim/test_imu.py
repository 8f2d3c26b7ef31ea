"""The simulated IMU node: conventions, noise statistics, bias, saturation, loss, config errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.codec import ImuStatusBits
from hal.sim.imu import ImuConfigError, ImuModel, ImuNoiseConfig

G = np.array([0.0, 0.0, 9.81])


def test_noiseless_passes_readings_with_xyzw_convention() -> None:
    imu = ImuModel(ImuNoiseConfig(), np.random.default_rng(0))
    half = math.sqrt(0.5)
    r = imu.sample([half, 0.0, 0.0, half], [0.1, -0.2, 0.3], G, 0.01)
    assert r is not None
    np.testing.assert_allclose(r.quat_xyzw, [0.0, 0.0, half, half])
    np.testing.assert_array_equal(r.gyro_rad_s, [0.1, -0.2, 0.3])
    np.testing.assert_array_equal(r.accel_m_s2, G)
    assert r.counter == 0 and r.status == 0 and r.t_s == 0.01
    s = r.as_sample()
    assert s.stamp_s == 0.01 and s.counter == 0
    np.testing.assert_allclose(s.quat_xyzw, r.quat_xyzw)


def test_white_noise_statistics_seeded() -> None:
    cfg = ImuNoiseConfig.from_mapping({"gyro_noise_std_rad_s": [0.01, 0.02, 0.03],
                                       "accel_noise_std_m_s2": 0.05})
    n = 20000

    def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        imu = ImuModel(cfg, np.random.default_rng(seed))
        g = np.empty((n, 3))
        a = np.empty((n, 3))
        for k in range(n):
            r = imu.sample([1.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0], G, k * 0.0025)
            assert r is not None
            g[k] = r.gyro_rad_s
            a[k] = r.accel_m_s2
        return g, a

    g, a = run(42)
    np.testing.assert_allclose(g.std(axis=0), [0.01, 0.02, 0.03], rtol=0.03)
    np.testing.assert_allclose(a.std(axis=0), [0.05] * 3, rtol=0.03)
    # unbiased: mean within 4 standard errors
    assert np.all(np.abs(g.mean(axis=0) - [0.5, 0.0, 0.0]) < 4 * np.array([0.01, 0.02, 0.03])
                  / math.sqrt(n))
    assert np.all(np.abs(a.mean(axis=0) - G) < 4 * 0.05 / math.sqrt(n))
    # independent axes
    assert abs(np.corrcoef(g.T)[0, 1]) < 0.03
    # seeded: the same seed gives the same stream, another seed another one
    g2, _ = run(42)
    np.testing.assert_array_equal(g, g2)
    g3, _ = run(43)
    assert not np.array_equal(g, g3)


def test_constant_bias() -> None:
    cfg = ImuNoiseConfig.from_mapping({"gyro_bias_rad_s": [0.01, -0.02, 0.0],
                                       "accel_bias_m_s2": [0.1, 0.0, -0.1]})
    imu = ImuModel(cfg, np.random.default_rng(1))
    for k in range(5):
        r = imu.sample([1.0, 0, 0, 0], np.zeros(3), G, k * 0.01)
        assert r is not None
        np.testing.assert_allclose(r.gyro_rad_s, [0.01, -0.02, 0.0])
        np.testing.assert_allclose(r.accel_m_s2, G + np.array([0.1, 0.0, -0.1]))


def test_bias_random_walk_increments() -> None:
    sigma = 0.004  # rad/s/√s
    dt = 0.0025
    cfg = ImuNoiseConfig.from_mapping({"gyro_bias_walk_std_rad_s_sqrt_s": sigma})
    imu = ImuModel(cfg, np.random.default_rng(7))
    n = 8000
    out = np.empty((n, 3))
    for k in range(n):
        r = imu.sample([1.0, 0, 0, 0], np.zeros(3), G, k * dt)
        assert r is not None
        out[k] = r.gyro_rad_s
        np.testing.assert_allclose(r.accel_m_s2, G)
    np.testing.assert_array_equal(out[0], 0.0)  # no walk before the first interval
    inc = np.diff(out, axis=0)
    np.testing.assert_allclose(inc.std(axis=0), sigma * math.sqrt(dt), rtol=0.04)
    np.testing.assert_allclose(imu.gyro_bias_rad_s, out[-1])


def test_orientation_noise_angle() -> None:
    std = 0.01
    cfg = ImuNoiseConfig.from_mapping({"orientation_noise_std_rad": std})
    imu = ImuModel(cfg, np.random.default_rng(3))
    half = math.sqrt(0.5)
    q_true_xyzw = np.array([half, 0.0, 0.0, half])
    angles = []
    for k in range(4000):
        r = imu.sample([half, half, 0.0, 0.0], np.zeros(3), G, k * 0.001)
        assert r is not None
        assert np.linalg.norm(r.quat_xyzw) == pytest.approx(1.0)
        dot = abs(float(np.dot(r.quat_xyzw, q_true_xyzw)))
        angles.append(2 * math.acos(min(1.0, dot)))
    # angle of a 3-D isotropic Gaussian rotation vector: E[angle²] = 3 std²
    assert float(np.mean(np.square(angles))) == pytest.approx(3 * std ** 2, rel=0.06)


def test_saturation_flag_and_clip() -> None:
    cfg = ImuNoiseConfig.from_mapping({"gyro_range_rad_s": 10.0, "accel_range_m_s2": 20.0})
    imu = ImuModel(cfg, np.random.default_rng(0))
    r = imu.sample([1.0, 0, 0, 0], [12.0, 0.0, -1.0], [0.0, 0.0, -30.0], 0.0)
    assert r is not None
    assert r.status == ImuStatusBits.SATURATED
    np.testing.assert_array_equal(r.gyro_rad_s, [10.0, 0.0, -1.0])
    np.testing.assert_array_equal(r.accel_m_s2, [0.0, 0.0, -20.0])
    r = imu.sample([1.0, 0, 0, 0], [1.0, 0.0, 0.0], G, 0.001)
    assert r is not None and r.status == 0


def test_imu_loss_and_counter_rollover() -> None:
    imu = ImuModel(ImuNoiseConfig(), np.random.default_rng(0))
    counters = []
    for k in range(300):
        if k == 100:
            imu.set_lost(True)
        if k == 150:
            imu.set_lost(False)
        r = imu.sample([1.0, 0, 0, 0], np.zeros(3), G, k * 0.0025)
        if 100 <= k < 150:
            assert r is None and imu.lost
        else:
            assert r is not None
            counters.append(r.counter)
    assert imu.samples == 250 and imu.suppressed == 50
    assert counters == [k % 256 for k in range(250)]


def test_config_errors_name_the_key() -> None:
    with pytest.raises(ImuConfigError, match=r"imu\.gyro_noise_sdt_rad_s: unknown key"):
        ImuNoiseConfig.from_mapping({"gyro_noise_sdt_rad_s": 0.1})
    with pytest.raises(ImuConfigError, match=r"sim\.imu\.accel_noise_std_m_s2"):
        ImuNoiseConfig.from_mapping({"accel_noise_std_m_s2": -0.1}, where="sim.imu")
    with pytest.raises(ImuConfigError, match=r"imu\.gyro_bias_rad_s: expected a number or 3"):
        ImuNoiseConfig.from_mapping({"gyro_bias_rad_s": [0.1, 0.2]})
    with pytest.raises(ImuConfigError, match=r"imu\.gyro_range_rad_s: must be > 0"):
        ImuNoiseConfig.from_mapping({"gyro_range_rad_s": 0.0})
    with pytest.raises(ImuConfigError, match=r"imu\.accel_bias_m_s2: must be finite"):
        ImuNoiseConfig.from_mapping({"accel_bias_m_s2": math.nan})
    with pytest.raises(ImuConfigError, match=r"imu\.gyro_bias_rad_s"):
        ImuNoiseConfig.from_mapping({"gyro_bias_rad_s": True})
