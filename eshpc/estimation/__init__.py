"""State estimation (paper Section V): simulated sensors and the filters.

* :mod:`~eshpc.estimation.sensors` - IMU, VIO and camera detections, with fault injection.
* :mod:`~eshpc.estimation.filters` - the payload EKF, the quadrotor UKF, the mode detector and
  the :class:`StateEstimator` that combines them.
"""

from eshpc.estimation.filters import ModeDetector, PayloadEKF, QuadrotorUKF, StateEstimator
from eshpc.estimation.sensors import SensorConfig, Sensors

__all__ = ["StateEstimator", "PayloadEKF", "QuadrotorUKF", "ModeDetector", "Sensors", "SensorConfig"]
