"""The quadrotor UKF (:mod:`eshpc.estimation.ukf`): a learnt bias step, its vectorised and
compiled steps against filterpy's stock loops, the numpy fallbacks and the covariance repair."""

import numpy as np
import pytest

from eshpc import SystemParams
from eshpc.estimation.estimator import StateEstimator
from eshpc.estimation.sensors import SensorConfig, Sensors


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


def test_indefinite_ukf_covariance_is_repaired_and_counted(params):
    from eshpc.estimation.ukf import QuadrotorUKF

    f = QuadrotorUKF(params, SensorConfig())
    f.reset(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]))
    f.ukf.P[0, 0] = -1e-6
    f.predict(np.zeros(3), np.array([0.0, 0.0, params.g]), 1 / 150)
    assert f.ukf.covariance_repairs == 1 and np.all(np.isfinite(f.ukf.P))
    assert np.all(np.linalg.eigvalsh(0.5 * (f.ukf.P + f.ukf.P.T)) > 0)
