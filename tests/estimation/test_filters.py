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


def _ukf_against_filterpy(params, rng, fused):
    """Run the quadrotor UKF (numpy methods, or the compiled kernels with ``fused``) next to
    filterpy's stock loops on the same filter; yields both after every predict and update."""
    from filterpy.kalman import UnscentedKalmanFilter

    from eshpc.estimation.ukf import QuadrotorUKF
    from eshpc.estimation.sensors import VioSample

    cfg = SensorConfig()
    fast = QuadrotorUKF(params, cfg)
    fast.reset(np.array([0.1, 0.2, 1.0]), np.array([0.5, -0.2, 0.1]), np.array([0.9, 0.1, -0.2, 0.3]) / np.linalg.norm([0.9, 0.1, -0.2, 0.3]))
    u = fast.ukf
    if not fused:
        u._fused_predict = u._fused_update = None
    stock = UnscentedKalmanFilter(dim_x=15, dim_z=9, dt=1.0, hx=fast._hx, points=u.points_fn,
                                  fx=lambda x, dt: fast._fx_batch(np.asarray(x, float)[None, :], dt)[0],
                                  residual_z=fast._residual, residual_x=fast._residual)
    stock.x, stock.P, stock.R = u.x.copy(), u.P.copy(), u.R.copy()
    for k in range(40):
        gyro, accel = rng.normal(0, 0.3, 3), np.array([0, 0, params.g]) + rng.normal(0, 0.5, 3)
        fast.predict(gyro, accel, 1 / 150)
        stock.Q = u.Q.copy()
        stock.predict(dt=1 / 150)
        yield stock, u
        if k % 5 == 4:
            vio = VioSample(k / 150, u.x[0:3] + rng.normal(0, 0.01, 3), u.x[3:6] + rng.normal(0, 0.02, 3),
                            np.array([1.0, 0.01, 0.02, -0.01]) / np.linalg.norm([1.0, 0.01, 0.02, -0.01]))
            fast.update(vio)
            stock.update(u.z.copy())  # the same measurement vector
            yield stock, u


def test_vectorised_ukf_is_bitwise_filterpys(params, rng):
    """The quadrotor UKF's vectorised numpy predict / update (lazy sigma points, batched
    residuals and outer products) against filterpy's stock loops on the same filter: the same bits."""
    for stock, u in _ukf_against_filterpy(params, rng, fused=False):
        assert np.array_equal(stock.x, u.x) and np.array_equal(stock.P, u.P)


def test_compiled_ukf_matches_filterpys_to_rounding(params, rng):
    """The compiled predict / update kernels (the flight's path) against filterpy's stock loops:
    equal to floating-point round-off (the sums run in another order), P exactly symmetric."""
    for stock, u in _ukf_against_filterpy(params, rng, fused=True):
        np.testing.assert_allclose(u.x, stock.x, rtol=1e-12, atol=1e-12)  # the state is O(1)
        np.testing.assert_allclose(u.P, stock.P, rtol=1e-10, atol=1e-18 + 1e-12 * np.abs(stock.P).max())
        if u._sigmas_stale:  # after a predict: the weighted sum of outer products, exactly symmetric
            assert np.array_equal(u.P, u.P.T)


def test_compiled_ukf_falls_back_to_numpy_near_pi_and_across_the_wrap(params):
    """Attitudes whose sigma points reach the rotation angle pi (the log map's scalar routine)
    or spread across the rotation-vector wrap (the SO(3) residual) are redone with the numpy
    methods: the compiled path gives the numpy path's numbers there too."""
    from eshpc.estimation.ukf import QuadrotorUKF

    # at rest 2e-7 from pi (the scalar log routine; exactly numpy's numbers); spread beyond the
    # 0.01 rad^2 residual threshold (the SO(3) residual); an ordinary attitude
    for angle, p_att, gyro in ((np.pi - 2e-7, 1e-16, np.zeros(3)), (0.3, 0.1, np.array([0.1, -0.2, 0.05])),
                               (0.3, 1e-4, np.array([0.1, -0.2, 0.05]))):
        runs = []
        for fused in (False, True):
            f = QuadrotorUKF(params, SensorConfig())
            axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
            f.reset(np.zeros(3), np.zeros(3), np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis]))
            f.ukf.P[6:9, 6:9] = np.eye(3) * p_att
            if not fused:
                f.ukf._fused_predict = None
            f.predict(gyro, np.array([0.0, 0.0, params.g]), 1 / 150)
            runs.append((f.ukf.x.copy(), f.ukf.P.copy()))
        np.testing.assert_allclose(runs[1][0], runs[0][0], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(runs[1][1], runs[0][1], rtol=1e-9, atol=1e-12 * np.abs(runs[0][1]).max())


def test_compiled_attitude_is_rot_to_quat_of_exp(params, rng):
    """QuadrotorUKF.attitude (compiled) against rot_to_quat(exp_so3(phi)) and quat_to_rot_np, over
    every branch of Shepperd's method, tiny angles and angles near pi."""
    from eshpc.estimation.ukf import QuadrotorUKF
    from eshpc.model.so3 import exp_so3, quat_to_rot_np, rot_to_quat

    f = QuadrotorUKF(params, SensorConfig())
    f.reset(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]))
    phis = [rng.normal(size=3) * s for s in (1e-16, 1e-9, 0.1, 1.0, 2.0) for _ in range(50)]
    phis += [a * (np.pi - 1e-4) for a in np.eye(3)] + [np.zeros(3)]
    for phi in phis:
        f.ukf.x = np.concatenate([np.zeros(6), phi, np.zeros(6)])
        q, R = f.attitude()
        q_ref = rot_to_quat(exp_so3(phi))
        np.testing.assert_allclose(q, q_ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(R, quat_to_rot_np(q_ref), rtol=0, atol=1e-14)


def test_compiled_ekf_prediction_is_the_numpy_model(params, rng):
    """PayloadEKF.predict (compiled) against the numpy _step, _jacobian and _project it replaces,
    in both modes."""
    from eshpc.model.so3 import quat_to_rot_np

    ekf = PayloadEKF(params)
    dt = 1 / 150
    G = np.vstack([0.5 * dt * dt * np.eye(3), dt * np.eye(3)])
    GQ = G @ G.T * ekf.q_accel**2
    for s in (1, 0):
        for _ in range(30):
            xi = random_unit(rng)
            ekf.reset(xi, np.cross(rng.normal(size=3), xi))
            A = rng.normal(size=(6, 6)) * 1e-2
            ekf.ekf.P = A @ A.T + np.eye(6) * 1e-4
            x0, P0 = ekf.ekf.x.copy(), ekf.ekf.P.copy()
            q = random_unit(rng, 4)
            f = rng.uniform(2, 15)
            ekf.predict(f, q, dt, s)
            R = quat_to_rot_np(q)
            x_ref = ekf._step(x0, f, R, s, dt)
            F = ekf._jacobian(x0, f, R, s, dt)
            P_ref = F @ P0 @ F.T + GQ
            if s == 1:
                n = np.linalg.norm(x_ref[0:3])
                x_ref = np.concatenate([x_ref[0:3] / n, x_ref[3:6] - (x_ref[0:3] / n @ x_ref[3:6]) * x_ref[0:3] / n])
            np.testing.assert_allclose(ekf.ekf.x, x_ref, rtol=1e-13, atol=1e-15)
            np.testing.assert_allclose(ekf.ekf.P, P_ref, rtol=1e-12, atol=1e-18)


def test_runaway_ekf_prediction_is_held_and_counted(params):
    """A prediction that overflows keeps the last finite estimate, is counted, and the next
    detection restarts the filter."""
    ekf = PayloadEKF(params)
    ekf.reset(np.array([0.0, 0.0, -1.0]), np.array([1e200, 0.0, 0.0]))
    x0 = ekf.ekf.x.copy()
    ekf.predict(8.0, np.array([1.0, 0, 0, 0]), 1 / 150, 1)
    assert ekf.failed_predictions == 1 and ekf._restart
    np.testing.assert_array_equal(ekf.ekf.x, x0)


def test_indefinite_ukf_covariance_is_repaired_and_counted(params):
    from eshpc.estimation.ukf import QuadrotorUKF

    f = QuadrotorUKF(params, SensorConfig())
    f.reset(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]))
    f.ukf.P[0, 0] = -1e-6
    f.predict(np.zeros(3), np.array([0.0, 0.0, params.g]), 1 / 150)
    assert f.ukf.covariance_repairs == 1 and np.all(np.isfinite(f.ukf.P))
    assert np.all(np.linalg.eigvalsh(0.5 * (f.ukf.P + f.ukf.P.T)) > 0)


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


def test_a_non_finite_ekf_update_is_dropped_and_counted(params):
    """A detection that makes the update non-finite is dropped (the prediction kept), counted in
    ``failed_updates``, and the filter goes on."""
    from eshpc.estimation.sensors import CameraSample

    ekf = PayloadEKF(params)
    ekf.reset(np.array([0.0, 0.0, -1.0]), np.zeros(3))
    q, w = np.array([1.0, 0, 0, 0]), np.zeros(3)
    good = np.array([0.0, 0.0, params.l * 0.9])
    assert ekf.update(CameraSample(0.0, np.zeros(2), 10.0, good), np.zeros((3, 3)), q, w, 1) is None  # stored only
    x0 = ekf.ekf.x.copy()
    bad = CameraSample(1 / 30, np.zeros(2), 10.0, np.array([np.nan, 0.0, params.l]))
    nis = ekf.update(bad, 1e-4 * np.eye(3), q, w, 1)
    assert ekf.failed_updates == 1 and np.isnan(nis)
    np.testing.assert_array_equal(ekf.ekf.x, x0)
    assert np.all(np.isfinite(ekf.ekf.P))
