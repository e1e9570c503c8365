"""The book's toy examples against closed forms and independent computations, and the didactic
filters against the package's filters on the same inputs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize
from scipy.stats import chi2

import eshpc
from eshpc.estimation.ekf import PayloadEKF
from eshpc.estimation.ukf import QuadrotorUKF
from eshpc.estimation.sensors import CameraSample, SensorConfig
from eshpc.model.so3 import quat_to_rot_np
from eshpc.viz import teaching_examples as te

PARAMS = eshpc.SystemParams()


def test_disc_cbf_filter_is_the_qp_solution():
    rng = np.random.default_rng(0)
    active = 0
    for _ in range(60):
        x = rng.uniform(-0.7, 0.7, 2)
        u_des = rng.normal(size=2) * 2
        u = te.disc_cbf_filter(x, u_des, 1.0, 2.0)
        cons = {"type": "ineq", "fun": lambda w: -2 * x @ w + 2.0 * (1 - x @ x)}
        ref = minimize(lambda w: np.sum((w - u_des) ** 2), u_des * 0, constraints=[cons], method="SLSQP",
                       options={"ftol": 1e-14, "maxiter": 200}).x
        assert np.allclose(u, ref, atol=1e-6)
        active += not np.allclose(u, u_des)
    assert 5 < active < 55  # both branches were exercised


@pytest.mark.parametrize("alpha", [0.5, 2.0, 10.0])
def test_disc_cbf_closed_loop_keeps_h_above_its_exponential_bound(alpha):
    r = te.simulate_disc_cbf(np.array([-0.6, -0.3]), np.array([1.5, 0.8]), 1.0, alpha)
    h0 = r["h"][0]
    assert np.all(r["h"] >= h0 * np.exp(-alpha * r["t"]) - 1e-9)   # comparison lemma
    assert r["h"].min() > -1e-12
    if alpha >= 2.0:   # ends at the boundary point closest to the goal
        assert np.allclose(r["x"][-1], np.array([1.5, 0.8]) / np.hypot(1.5, 0.8), atol=1e-3)


def test_wall_filters_closed_forms():
    # next node: the condition holds with equality at the next (exactly integrated) node when active
    h, v, dt, a = 1.0, 2.0, 0.02, 1.0
    u = te.wall_filters(h, v, 1.0, alpha=a, alpha2=1.0, dt=dt)["next_node"]
    h1, v1 = h - dt * v - 0.5 * dt * dt * u, v + dt * u
    assert abs(-v1 + a * h1) < 1e-12
    assert te.wall_filters(h, v, 1.0, alpha=a, alpha2=1.0, dt=dt)["first_order"] is None
    # the high-order CBF keeps h >= 0 in continuous time from psi_1(0) >= 0
    a1, a2 = 2.0, 3.0
    rhs = lambda t, y: [y[1], te.wall_filters(1.0 - y[0], y[1], 1.0, alpha=a1, alpha2=a2, dt=1e-3)["high_order"]]
    sol = solve_ivp(rhs, (0, 4), [0.0, 2.0], max_step=1e-3, rtol=1e-10, atol=1e-12)
    assert np.all(1.0 - sol.y[0] >= -1e-8)


def test_next_node_braking_grows_as_one_over_dt():
    peaks = [np.abs(te.simulate_wall("next_node", dt=dt).u).max() for dt in (0.04, 0.02, 0.01)]
    assert 1.8 < peaks[1] / peaks[0] < 2.2 and 1.8 < peaks[2] / peaks[1] < 2.2
    assert te.simulate_wall("first_order").h.min() < 0 < te.simulate_wall("next_node").h.min()


def test_kalman_cv_converges_to_the_riccati_solution():
    dt, q, r = 0.1, 0.5, 0.25
    run = te.kalman_cv_runs(runs=2, T=20.0, dt=dt, q_true=q, r=r)
    Pm = te.cv_steady_state_covariance(dt, q, r)       # predicted (prior) covariance, scipy's DARE
    H = np.array([1.0, 0.0])
    P_post = Pm - np.outer(Pm @ H, H @ Pm) / (H @ Pm @ H + r**2)
    assert np.allclose(run["P"][0, -1], P_post, rtol=1e-6)


def test_kalman_cv_nees_sees_consistency_and_mistuning():
    M = 200
    lo, hi = chi2.ppf([0.001, 0.999], 2 * M) / M
    good = te.kalman_cv_runs(runs=M, seed=1)["nees"][:, 30:]
    assert lo < good.mean(axis=0).mean() < hi
    assert te.kalman_cv_runs(runs=M, q_filter=0.005, seed=1)["nees"][:, 30:].mean() > 5 * hi
    assert te.kalman_cv_runs(runs=M, delay_steps=2, seed=1)["nees"][:, 30:].mean() > 2 * hi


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
    x, P = te.ekf_payload_predict(x0, P0, 8.2, quat_to_rot_np(Q_ATT), s, 1 / 150, PARAMS, q_accel=ekf.q_accel)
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
    z, R_z = te.ekf_payload_detections(xc0, xc1, 5 * dt, Rc, Rc, P_att, PARAMS)
    y, H = te.ekf_payload_measurement(x_b, R, omega, PARAMS.l, lag=2.5 * dt,
                                      acc=te.cable_acceleration(x_b, f, R, 0, PARAMS))
    x, P, nis_mine = te.ekf_payload_update(x_b, P_b, z, y, H, R_z)
    assert np.allclose(x, ekf.ekf.x, atol=1e-12) and np.allclose(P, ekf.ekf.P, atol=1e-14)
    assert nis_mine == pytest.approx(nis, rel=1e-9)


def test_ukf_sigma_point_step_matches_the_package():
    ukf = QuadrotorUKF(PARAMS, SensorConfig())
    ukf.reset(np.array([0.1, 0.2, 1.0]), np.array([0.5, -0.2, 0.1]), Q_ATT)
    x0, P0 = ukf.ukf.x.copy(), ukf.ukf.P.copy()
    gyro, accel = np.array([0.1, -0.3, 0.2]), np.array([0.2, 0.1, 9.9])
    ukf.predict(gyro, accel, 1 / 150)
    x, P = te.ukf_predict_strapdown(x0, P0, ukf.ukf.Q, gyro, accel, 1 / 150, PARAMS.g)
    assert np.allclose(x, ukf.ukf.x, atol=1e-13) and np.allclose(P, ukf.ukf.P, rtol=1e-9, atol=1e-16)
    sig, Wm, Wc = te.merwe_sigma_points(x0, P0)
    assert np.allclose(Wm, ukf.ukf.Wm) and np.allclose(Wc, ukf.ukf.Wc)
    assert np.allclose(Wm @ sig, x0) and np.allclose((Wc[:, None] * (sig - x0)).T @ (sig - x0), P0)


def test_ball_on_a_string_slackens_where_the_closed_form_says_and_loses_only_at_the_catch():
    g, l, m = 9.81, 1.0, 1.0
    for cos_s in (-0.5, -0.2):  # choose the slack angle, start with the speed that reaches it
        w0 = np.sqrt(g / l * (2.0 - 3.0 * cos_s))  # T = 0 where l w^2 + g cos = 0, w^2 from energy
        b = te.ball_on_a_string(w0, l=l, m=m, g=g, duration=2.5)
        assert np.cos(b.theta_slack) == pytest.approx(cos_s, abs=1e-3)
        E = b.energy(m, g)
        i_s, i_c = np.searchsorted(b.t, b.t_slack), np.searchsorted(b.t, b.t_catch)
        assert np.ptp(E[:i_s]) < 1e-9 and np.ptp(E[i_s:i_c]) < 1e-9 and np.ptp(E[i_c:]) < 1e-9
        # the catch removes exactly the radial kinetic energy, and the ball is back on the circle
        assert E[i_c - 1] - E[i_c] == pytest.approx(0.5 * m * b.catch_radial_speed ** 2, rel=1e-6)
        assert np.abs(np.linalg.norm(b.r[b.mode == 1], axis=1) - l).max() < 1e-12
        assert (b.tension[b.mode == 0] == 0).all() and (b.tension >= 0).all()
    with pytest.raises(ValueError, match="positive"):
        te.ball_on_a_string(-1.0)
