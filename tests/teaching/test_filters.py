"""The 1-D Kalman toy against its Riccati solution and NEES, and the didactic filters
(eshpc.teaching.filters) against the package's filters on the same inputs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

import eshpc
from eshpc.estimation.ekf import PayloadEKF
from eshpc.estimation.ukf import QuadrotorUKF
from eshpc.estimation.sensors import CameraSample, SensorConfig
from eshpc.model.so3 import quat_to_rot_np
from eshpc.teaching import filters as didactic

PARAMS = eshpc.SystemParams()


def test_kalman_cv_converges_to_the_riccati_solution():
    dt, q, r = 0.1, 0.5, 0.25
    run = didactic.kalman_cv_runs(runs=2, T=20.0, dt=dt, q_true=q, r=r)
    Pm = didactic.cv_steady_state_covariance(dt, q, r)       # predicted (prior) covariance, scipy's DARE
    H = np.array([1.0, 0.0])
    P_post = Pm - np.outer(Pm @ H, H @ Pm) / (H @ Pm @ H + r**2)
    assert np.allclose(run["P"][0, -1], P_post, rtol=1e-6)


def test_kalman_cv_nees_sees_consistency_and_mistuning():
    M = 200
    lo, hi = chi2.ppf([0.001, 0.999], 2 * M) / M
    good = didactic.kalman_cv_runs(runs=M, seed=1)["nees"][:, 30:]
    assert lo < good.mean(axis=0).mean() < hi
    assert didactic.kalman_cv_runs(runs=M, q_filter=0.005, seed=1)["nees"][:, 30:].mean() > 5 * hi
    assert didactic.kalman_cv_runs(runs=M, delay_steps=2, seed=1)["nees"][:, 30:].mean() > 2 * hi


def _cable_state():
    xi = np.array([0.1, -0.05, -1.0])
    xi /= np.linalg.norm(xi)
    xd = np.array([0.3, 0.2, 0.0])
    return xi, xd - (xd @ xi) * xi


Q_ATT = np.array([0.99, 0.05, -0.03, 0.1]) / np.linalg.norm([0.99, 0.05, -0.03, 0.1])


@pytest.mark.parametrize("s", [0, 1])
def test_ekf_predict_matches_the_package(s):
    ekf = PayloadEKF(PARAMS)
    ekf.reset(*_cable_state())
    ekf.ekf.P = ekf.ekf.P + 1e-4 * np.ones((6, 6)) / 6
    x0, P0 = ekf.ekf.x.copy(), ekf.ekf.P.copy()
    ekf.predict(8.2, Q_ATT, 1 / 150, s)
    x, P = didactic.ekf_payload_predict(x0, P0, 8.2, quat_to_rot_np(Q_ATT), s, 1 / 150, PARAMS, q_accel=ekf.q_accel)
    assert np.allclose(x, ekf.ekf.x, rtol=1e-12, atol=1e-14) and np.allclose(P, ekf.ekf.P, rtol=1e-12, atol=1e-16)


def test_ekf_update_matches_the_package():
    rng = np.random.default_rng(3)
    R, omega, f, dt = quat_to_rot_np(Q_ATT), np.array([0.1, -0.2, 0.05]), 8.2, 1 / 150
    R_QC = quat_to_rot_np(PARAMS.camera_quaternion)
    xc_of = lambda xi: R_QC.T @ (R.T @ (PARAMS.l * xi) - PARAMS.camera_position) + rng.normal(size=3) * 3e-3
    Rc, P_att = np.diag([1e-5, 1e-5, 4e-5]), 1e-5 * np.eye(3)
    xi, xd = _cable_state()
    ekf = PayloadEKF(PARAMS)
    ekf.reset(xi, xd)
    xc0, xc1 = xc_of(xi), xc_of(xi + 5 * dt * xd)
    assert ekf.update(CameraSample(0.0, np.zeros(2), 10.0, xc0), Rc, Q_ATT, omega, 0, P_att) is None
    for _ in range(5):
        ekf.predict(f, Q_ATT, dt, 0)
    x_b, P_b = ekf.ekf.x.copy(), ekf.ekf.P.copy()
    nis = ekf.update(CameraSample(5 * dt, np.zeros(2), 10.0, xc1), Rc, Q_ATT, omega, 0, P_att)
    z, R_z = didactic.ekf_payload_detections(xc0, xc1, 5 * dt, Rc, Rc, P_att, PARAMS)
    y, H = didactic.ekf_payload_measurement(x_b, R, omega, PARAMS.l, lag=2.5 * dt,
                                            acc=didactic.cable_acceleration(x_b, f, R, 0, PARAMS))
    x, P, nis_mine = didactic.ekf_payload_update(x_b, P_b, z, y, H, R_z)
    assert np.allclose(x, ekf.ekf.x, atol=1e-12) and np.allclose(P, ekf.ekf.P, atol=1e-14)
    assert nis_mine == pytest.approx(nis, rel=1e-9)


def test_ukf_sigma_point_step_matches_the_package():
    ukf = QuadrotorUKF(PARAMS, SensorConfig())
    ukf.reset(np.array([0.1, 0.2, 1.0]), np.array([0.5, -0.2, 0.1]), Q_ATT)
    x0, P0 = ukf.ukf.x.copy(), ukf.ukf.P.copy()
    gyro, accel = np.array([0.1, -0.3, 0.2]), np.array([0.2, 0.1, 9.9])
    ukf.predict(gyro, accel, 1 / 150)
    x, P = didactic.ukf_predict_strapdown(x0, P0, ukf.ukf.Q, gyro, accel, 1 / 150, PARAMS.g)
    assert np.allclose(x, ukf.ukf.x, atol=1e-13) and np.allclose(P, ukf.ukf.P, rtol=1e-9, atol=1e-16)
    sig, Wm, Wc = didactic.merwe_sigma_points(x0, P0)
    assert np.allclose(Wm, ukf.ukf.Wm) and np.allclose(Wc, ukf.ukf.Wc)
    assert np.allclose(Wm @ sig, x0) and np.allclose((Wc[:, None] * (sig - x0)).T @ (sig - x0), P0)
