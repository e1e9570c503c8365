"""The simulated sensors: their configuration is validated, and a fault-free configuration
draws the same noise as the default one."""

import numpy as np
import pytest

from eshpc.params import SystemParams
from eshpc.estimation.sensors import SensorConfig, Sensors
from eshpc.state import X


def test_bad_sensor_config():
    with pytest.raises(ValueError, match="vio_rate"):
        SensorConfig(vio_rate=0)
    with pytest.raises(ValueError, match="blackouts"):
        SensorConfig(blackouts=((3.0, 2.0),))
    with pytest.raises(ValueError, match="camera_dropout"):
        SensorConfig(camera_dropout=1.0)


def test_fault_free_config_draws_the_same_numbers():
    a = Sensors(SystemParams(), SensorConfig(), seed=5)
    b = Sensors(SystemParams(), SensorConfig(vio_dropouts=(), camera_outlier_rate=0.0, imu_bias_steps=()), seed=5)
    x = np.zeros(22)
    x[X.q] = [1, 0, 0, 0]
    x[X.xL] = [0, 0, -0.481]
    x[X.xLC] = [0, 0, 0.406]
    for t in np.arange(0, 0.2, 0.002):
        assert np.array_equal(a.imu(t, x, np.zeros(22)).gyro, b.imu(t, x, np.zeros(22)).gyro)


def test_bad_fault_configuration_is_rejected():
    with pytest.raises(ValueError, match="vio_dropouts"):
        SensorConfig(vio_dropouts=((3.0, 2.0),))
    with pytest.raises(ValueError, match="camera_outlier_rate"):
        SensorConfig(camera_outlier_rate=1.5)
    with pytest.raises(ValueError, match="imu_bias_steps"):
        SensorConfig(imu_bias_steps=((1.0, (0.1, 0.0), (0, 0, 0)),))


def test_imu_is_the_rotation_formula_bit_for_bit():
    """Sensors.imu's readings (computed on Python floats) against the formula on numpy arrays:
    R(q)^T (a_Q + g e3) plus bias and noise, the same bits, the same random numbers drawn."""
    from eshpc.model.so3 import quat_to_rot_np

    p = SystemParams()
    s = Sensors(p, seed=3)
    rng = np.random.default_rng(1)
    c = s.config
    for _ in range(500):
        x, xd = rng.normal(size=22), rng.normal(size=22) * 5
        state = s.rng.bit_generator.state
        b = np.concatenate([s.b_g, s.b_a])
        imu = s.imu(0.0, x, xd)
        after = s.rng.bit_generator.state
        s.rng.bit_generator.state = state
        n = s.rng.standard_normal(12)
        assert s.rng.bit_generator.state == after  # twelve normals drawn, no more
        b[0:3] += 0.0 + c.bias_walk * n[0:3]
        b[3:6] += 0.0 + c.bias_walk * n[3:6]
        # R^T a as three products summed left to right in elementwise numpy: the formula's own
        # order of operations (a BLAS matrix-vector product may fuse or reorder them, by CPU)
        Rt, a = quat_to_rot_np(x[X.q]).T, xd[X.vQ] + np.array([0.0, 0.0, p.g])
        f = Rt[:, 0] * a[0] + Rt[:, 1] * a[1] + Rt[:, 2] * a[2]
        assert np.array_equal(imu.gyro, x[X.omega] + b[0:3] + (0.0 + c.gyro_noise * n[6:9]))
        assert np.array_equal(imu.accel, f + b[3:6] + (0.0 + c.accel_noise * n[9:12]))
        assert np.array_equal(np.concatenate([s.b_g, s.b_a]), b)
