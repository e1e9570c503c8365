"""Fault injection on the sensors and the solver: the flight goes on, the estimator's
uncertainty says what it knows, and every fault is counted, never a crash or a NaN."""

import numpy as np
import pytest

from eshpc.estimation import StateEstimator
from eshpc.study.flights import fly
from eshpc.params import SystemParams
from eshpc.estimation.sensors import SensorConfig, Sensors
from eshpc.state import X


def _hover_flight(config, duration=6.0, controller="geometric"):
    return fly(controller, "hover", duration=duration, state="estimated", sensor_config=config, seed=3)


def test_fault_free_config_draws_the_same_numbers():
    a = Sensors(SystemParams(), SensorConfig(), seed=5)
    b = Sensors(SystemParams(), SensorConfig(vio_dropouts=(), camera_outlier_rate=0.0, imu_bias_steps=()), seed=5)
    x = np.zeros(22)
    x[X.q] = [1, 0, 0, 0]
    x[X.xL] = [0, 0, -0.481]
    x[X.xLC] = [0, 0, 0.406]
    for t in np.arange(0, 0.2, 0.002):
        assert np.array_equal(a.imu(t, x, np.zeros(22)).gyro, b.imu(t, x, np.zeros(22)).gyro)


def test_vio_dropout_lets_the_quadrotor_estimate_drift_then_recover():
    rec, _ = _hover_flight(SensorConfig(vio_dropouts=((2.0, 3.5),)))
    tc = rec.controller["t"]
    err = np.linalg.norm(rec.controller["x_hat"][:, X.xQ] - rec.x[np.searchsorted(rec.t, tc)][:, X.xQ], axis=1)
    before, during, after = err[tc < 2.0].max(), err[(tc > 3.0) & (tc < 3.5)].max(), err[tc > 5.0].max()
    assert during > 2 * before  # IMU-only dead reckoning drifts
    assert after < 0.5 * during  # VIO back: the estimate returns
    assert np.isfinite(rec.x).all() and not rec.metadata["diverged"]


def test_gyro_bias_step_is_learnt_by_the_ukf():
    from eshpc.reference.flatness import flat_reference
    from eshpc.control.payload_geometric import GeometricPayloadController
    from eshpc.sim.runner import simulate
    from eshpc.reference.trajectories import Hover

    p = SystemParams()
    cfg = SensorConfig(imu_bias_steps=((1.0, (0.05, 0.0, 0.0), (0.0, 0.0, 0.0)),))
    sens = Sensors(p, cfg, seed=1)
    est = StateEstimator(p, sens)
    ref = flat_reference(p, Hover(duration=8.0))
    rec = simulate(GeometricPayloadController(p, ref), ref.state(0.0), 8.0, estimator=est)
    assert np.isfinite(rec.x).all()
    b_hat = est.ukf.ukf.x[9:12]
    assert sens.b_g[0] > 0.04  # the step happened
    assert abs(b_hat[0] - sens.b_g[0]) < 0.015, (b_hat, sens.b_g)


def test_camera_outliers_are_survived_and_counted():
    cfg = SensorConfig(camera_outlier_rate=0.2)
    rec, _ = _hover_flight(cfg)
    nis = rec.controller["est_nis"]
    assert np.isfinite(rec.x).all() and not rec.metadata["diverged"]
    assert np.nanmax(nis) > 30  # outliers show up as huge innovations
    clean, _ = _hover_flight(SensorConfig())
    assert np.nanmax(clean.controller["est_nis"]) < np.nanmax(nis)

    def payload_error(r):
        tc = r.controller["t"]
        return np.abs(r.controller["x_hat"][:, X.xL] - r.x[np.searchsorted(r.t, tc)][:, X.xL]).max()

    gated, _ = fly("geometric", "hover", duration=6.0, state="estimated", sensor_config=cfg, seed=3,
                   estimator_options={"outlier_gate": 50.0})
    assert gated.controller["est_rejected"][-1] > 10  # the gate caught outliers
    assert payload_error(gated) < 0.3 * payload_error(rec)  # and kept the payload estimate sane


def test_bad_fault_configuration_is_rejected():
    with pytest.raises(ValueError, match="vio_dropouts"):
        SensorConfig(vio_dropouts=((3.0, 2.0),))
    with pytest.raises(ValueError, match="camera_outlier_rate"):
        SensorConfig(camera_outlier_rate=1.5)
    with pytest.raises(ValueError, match="imu_bias_steps"):
        SensorConfig(imu_bias_steps=((1.0, (0.1, 0.0), (0, 0, 0)),))


def test_injected_solver_failures_and_nans_are_survived_and_counted():
    from eshpc.study.robustness import fault_flights

    res = {r["fault"]: r for r in fault_flights(faults=("none", "NaN solution for 0.1 s", "QP fails for 0.1 s"),
                                               duration=4.0)}
    assert res["none"]["fallbacks"] == 0
    for name in ("NaN solution for 0.1 s", "QP fails for 0.1 s"):
        r = res[name]
        assert r["error"] is None and not r["diverged"]
        assert 14 <= r["fallbacks"] <= 16  # 0.1 s at 150 Hz: every solve in the window fell back
        assert r["hover_fallbacks"] == r["fallbacks"] - 5  # five shifted plans, then hover
        assert np.isfinite(r["payload_rmse_m"])


def test_outcomes_are_classified_by_their_stated_rules():
    from eshpc.study.robustness import classify

    assert classify({"final_error_m": 0.1, "violation": False, "min_quad_height_m": 1.4}) == "ok"
    assert classify({"final_error_m": 0.1, "violation": True, "min_quad_height_m": 1.4}) == "left view"
    assert classify({"final_error_m": 0.7, "violation": True, "min_quad_height_m": 1.4}) == "diverged"
    assert classify({"final_error_m": 0.1, "violation": False, "min_quad_height_m": 0.1}) == "crashed"
    assert classify({"error": "RuntimeError: x", "diverged": True}) == "crashed"


def test_a_long_flight_does_not_drift():
    from eshpc.study.robustness import long_flight

    r = long_flight("geometric", minutes=0.5)
    assert r.duration_s == 30.0
    assert r.max_taut_length_error_m < 1e-12 and r.max_quaternion_norm_error < 1e-12
    assert r.payload_rmse_m < 0.01


def test_the_detector_does_not_chatter_at_its_threshold():
    from eshpc.study.robustness import detector_chatter

    r = detector_chatter(duration=10.0)
    sw = r["switches"]
    assert sw["bare threshold"] > 100  # the raw condition flips with every noise sample
    assert sw["low-pass + hysteresis"] <= 6 < sw["low-pass only"]
