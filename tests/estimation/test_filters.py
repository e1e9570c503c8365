"""The filters (payload EKF, quadrotor UKF, state estimator) and the mode detector."""

import numpy as np
import pytest
from scipy.stats import chi2

import eshpc
from eshpc import SystemParams, X
from eshpc.estimation import ModeDetector, PayloadEKF, StateEstimator
from eshpc.reference.flatness import flat_reference
from eshpc.control.payload_geometric import GeometricPayloadController
from eshpc.verify.lagrangian import rotation_matrix
from eshpc.estimation.sensors import SensorConfig, Sensors

from tests.helpers import random_unit


def test_ekf_measurement_jacobian_matches_finite_differences(params, rng):
    ekf = PayloadEKF(params)
    for _ in range(20):
        x = np.concatenate([random_unit(rng), rng.normal(size=3)])
        R = rotation_matrix(random_unit(rng, 4))
        w = rng.normal(size=3)
        H = ekf._H(x, R, w)
        fd = np.column_stack([(ekf._h(x + h, R, w) - ekf._h(x - h, R, w)) / 2e-6 for h in np.eye(6) * 1e-6])
        np.testing.assert_allclose(H, fd, atol=1e-7)


def test_ekf_process_model_is_the_models_cable_equation(params, rng):
    """The EKF's taut process model against the CasADi model's relative acceleration."""
    f = eshpc.hybrid_dynamics(params)
    ekf = PayloadEKF(params)
    for _ in range(20):
        xi = random_unit(rng)
        x = eshpc.make_state(params, x_Q=[0, 0, 1], x_L=np.array([0, 0, 1]) + params.l * xi,
                             v_L=np.cross(rng.normal(size=3), xi), q=random_unit(rng, 4))
        u = np.array([rng.uniform(2, 15), 0, 0, 0])
        xd = np.asarray(f(x, u, 1)).ravel()
        xi_ddot = (xd[X.vL] - xd[X.vQ]) / params.l
        state = np.concatenate([xi, (x[X.vL] - x[X.vQ]) / params.l])
        np.testing.assert_allclose(ekf._accel(state, u[0], rotation_matrix(x[X.q]), 1), xi_ddot, atol=1e-10)


class _NeesEstimator(StateEstimator):
    def step(self, t, x, xdot, u, s):
        out = super().step(t, x, xdot, u, s)
        e = np.concatenate([(x[X.xL] - x[X.xQ]), (x[X.vL] - x[X.vQ])]) / self.params.l - self.ekf.ekf.x
        self.diagnostics["nees"] = float(e @ np.linalg.solve(self.ekf.ekf.P, e))
        return out


@pytest.mark.slow
def test_payload_ekf_is_consistent_over_monte_carlo_runs(params):
    ref = flat_reference(params, eshpc.Lissajous(peak_speed=2.4, duration=3.0))
    runs = []
    for seed in range(4):
        est = _NeesEstimator(params, Sensors(params, seed=seed))
        rec = eshpc.simulate(GeometricPayloadController(params, ref), ref.state(0.0), 3.0, estimator=est)
        runs.append(rec.controller["est_nees"][75:])
    nees = np.mean(runs)  # average over runs and time
    M = len(runs)
    lo, hi = chi2.ppf([0.0025, 0.9975], 6 * M) / M
    assert lo < nees < hi, (nees, lo, hi)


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


def test_mode_detector_threshold_lowpass_and_hysteresis():
    det = ModeDetector(l=0.481, eps=0.05, tau=0.0, hysteresis=0.02)
    assert det.update(0.481, 0.01) == 1
    assert det.update(0.425, 0.01) == 0  # below l - eps
    assert det.update(0.435, 0.01) == 0  # above the threshold but inside the hysteresis band
    assert det.update(0.455, 0.01) == 1
    noisy = ModeDetector(l=0.481, eps=0.05, tau=0.05, hysteresis=0.02)
    rng = np.random.default_rng(0)
    switches = 0
    s_prev = 1
    for k in range(500):  # jitter around the threshold does not chatter
        s = noisy.update(0.431 + rng.normal(0, 0.01), 1 / 150)
        switches += s != s_prev
        s_prev = s
    assert switches <= 2
    with pytest.raises(ValueError, match="eps"):
        ModeDetector(l=0.481, eps=0.6)


def test_ekf_process_jacobian_matches_finite_differences(params, rng):
    ekf = PayloadEKF(params)
    for s in (1, 0):
        for _ in range(10):
            x = np.concatenate([random_unit(rng), rng.normal(size=3)])
            R = rotation_matrix(random_unit(rng, 4))
            f, dt = rng.uniform(2, 15), 1 / 150
            J = ekf._jacobian(x, f, R, s, dt)
            fd = np.column_stack([(ekf._step(x + h, f, R, s, dt) - ekf._step(x - h, f, R, s, dt)) / 2e-6
                                  for h in np.eye(6) * 1e-6])
            np.testing.assert_allclose(J, fd, atol=1e-6)


@pytest.mark.slow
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


def test_single_quaternion_rotation_is_bitwise_the_batch_one(rng):
    """so3.quat_to_rot_np's fast path for one quaternion (Python floats) gives the same bits as its
    batch path (numpy arrays), so the estimator's speed-up changes no number."""
    from eshpc.model.so3 import quat_to_rot_np

    for _ in range(2000):
        q = rng.normal(size=4) * rng.uniform(0.1, 3.0)
        assert np.array_equal(quat_to_rot_np(q), quat_to_rot_np(q[None])[0])


def test_vectorised_ukf_is_bitwise_filterpys(params, rng):
    """The quadrotor UKF's vectorised predict / update (lazy sigma points, batched residuals and
    outer products) against filterpy's stock loops on the same filter: the same bits."""
    from filterpy.kalman import UnscentedKalmanFilter

    from eshpc.estimation.filters import QuadrotorUKF
    from eshpc.estimation.sensors import VioSample

    cfg = SensorConfig()
    fast = QuadrotorUKF(params, cfg)
    fast.reset(np.array([0.1, 0.2, 1.0]), np.array([0.5, -0.2, 0.1]), np.array([0.9, 0.1, -0.2, 0.3]) / np.linalg.norm([0.9, 0.1, -0.2, 0.3]))
    u = fast.ukf
    stock = UnscentedKalmanFilter(dim_x=15, dim_z=9, dt=1.0, hx=fast._hx, points=u.points_fn,
                                  fx=lambda x, dt: fast._fx_batch(np.asarray(x, float)[None, :], dt)[0],
                                  residual_z=fast._residual, residual_x=fast._residual)
    stock.x, stock.P, stock.R = u.x.copy(), u.P.copy(), u.R.copy()
    for k in range(40):
        gyro, accel = rng.normal(0, 0.3, 3), np.array([0, 0, params.g]) + rng.normal(0, 0.5, 3)
        fast.predict(gyro, accel, 1 / 150)
        stock.Q = u.Q.copy()
        stock.predict(dt=1 / 150)
        assert np.array_equal(stock.x, u.x) and np.array_equal(stock.P, u.P)
        if k % 5 == 4:
            vio = VioSample(k / 150, u.x[0:3] + rng.normal(0, 0.01, 3), u.x[3:6] + rng.normal(0, 0.02, 3),
                            np.array([1.0, 0.01, 0.02, -0.01]) / np.linalg.norm([1.0, 0.01, 0.02, -0.01]))
            fast.update(vio)
            stock.update(u.z.copy())  # the same measurement vector
            assert np.array_equal(stock.x, u.x) and np.array_equal(stock.P, u.P)
