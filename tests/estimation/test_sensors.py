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
