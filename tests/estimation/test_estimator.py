"""The state estimator (:mod:`eshpc.estimation.estimator`): flights through a camera blackout,
determinism, the ideal switch, and the averaging of the plant-rate IMU samples."""

import numpy as np
import pytest

import eshpc
from eshpc import X
from eshpc.control.payload_geometric import GeometricPayloadController
from eshpc.estimation.estimator import StateEstimator
from eshpc.estimation.sensors import SensorConfig, Sensors
from eshpc.reference.flatness import flat_reference


@pytest.mark.slow
def test_camera_blackout_grows_the_covariance_and_recovers(params):
    ref = flat_reference(params, eshpc.Lissajous(peak_speed=2.0, duration=5.0))
    est = StateEstimator(params, Sensors(params, SensorConfig(blackouts=((2.0, 3.0),)), seed=3))
    rec = eshpc.simulate(GeometricPayloadController(params, ref), ref.state(0.0), 5.0, estimator=est)
    c = rec.controller
    tr = c["est_P_xi_trace"]
    t = c["t"]
    before, during_end, after = tr[np.searchsorted(t, 1.9)], tr[np.searchsorted(t, 2.99)], tr[np.searchsorted(t, 4.5)]
    assert during_end > 20 * before and after < 0.1 * during_end
    assert np.all(c["est_visible"][(t > 2.0) & (t < 3.0)] == 0)
    err = np.linalg.norm(c["x_hat"][:, X.xL] - rec.x[np.searchsorted(rec.t, t), X.xL], axis=1)
    assert err[(t > 4.0)].max() < 0.03


def test_estimates_are_deterministic(params):
    ref = flat_reference(params, eshpc.Hover(duration=1.0))
    outs = []
    for _ in range(2):
        est = StateEstimator(params, Sensors(params, seed=11))
        rec = eshpc.simulate(GeometricPayloadController(params, ref), ref.state(0.0), 1.0, estimator=est)
        outs.append(rec.controller["x_hat"])
    np.testing.assert_array_equal(outs[0], outs[1])


def test_ideal_switch_passes_the_truth(params):
    ref = flat_reference(params, eshpc.Hover(duration=0.5))
    rec = eshpc.simulate(GeometricPayloadController(params, ref), ref.state(0.0), 0.5,
                         estimator=StateEstimator(params, ideal=True))
    np.testing.assert_array_equal(rec.controller["x_hat"][0], rec.x[0])


def test_imu_average_is_np_mean_of_the_samples(params):
    """The estimator sums the plant-rate IMU samples and divides by their count at the step: the
    bits of np.mean over the list of samples (3 or 4 per control period)."""
    est = StateEstimator(params, Sensors(params, seed=2))
    x = eshpc.make_state(params, x_Q=[0, 0, 1], x_L=[0, 0, 1 - params.l], q=[0.9, 0.1, -0.2, 0.3])
    xd = np.random.default_rng(4).normal(size=22)
    est.reset(x, 1)
    ref = Sensors(params, seed=2)
    for k in (3, 4, 3):
        samples = [ref.imu(0.0, x, xd) for _ in range(k)]
        for _ in range(k):
            est.on_plant_step(0.0, x, xd)
        m = est._imu_sum / est._imu_n
        est._imu_sum, est._imu_n = None, 0
        assert np.array_equal(m[0:3], np.mean([s.gyro for s in samples], axis=0))
        assert np.array_equal(m[3:6], np.mean([s.accel for s in samples], axis=0))
