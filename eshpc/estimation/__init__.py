"""State estimation (paper Section V): simulated sensors and the filters.

* :mod:`~eshpc.estimation.sensors` - IMU, VIO and camera detections, with fault injection.
* :mod:`~eshpc.estimation.ekf` - the payload EKF (eqs. (32)-(34)).
* :mod:`~eshpc.estimation.ukf` - the quadrotor UKF (IMU and VIO).
* :mod:`~eshpc.estimation.detector` - the mode detector (eq. (35)).
* :mod:`~eshpc.estimation.estimator` - the :class:`StateEstimator` that combines them.
* :mod:`~eshpc.estimation.compiled` - how the filters' compiled kernels are built and called.
"""

from eshpc.estimation.detector import ModeDetector
from eshpc.estimation.ekf import PayloadEKF
from eshpc.estimation.estimator import StateEstimator
from eshpc.estimation.sensors import SensorConfig, Sensors
from eshpc.estimation.ukf import QuadrotorUKF

__all__ = ["StateEstimator", "PayloadEKF", "QuadrotorUKF", "ModeDetector", "Sensors", "SensorConfig"]
